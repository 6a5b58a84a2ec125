# The two commands a researcher needs: `make run` (the default study) and `make test` (the checks CI runs).
# Both install libtorch and MuJoCo on first use (see scripts/setup-libtorch.sh); your own LIBTORCH and
# MUJOCO_DYNAMIC_LINK_DIR are respected.

SPEC ?= experiments/loss_study.yaml
CARGO ?= cargo
MOLDY := target/release/moldy

.PHONY: setup build run test test-aarch64 hil fmt clippy unit clean

setup:
	@bash scripts/setup-libtorch.sh

build: setup
	$(CARGO) build --release

run: build
	$(MOLDY) run $(SPEC)

test: setup
	@bash scripts/timed.sh "test tools (rosbags, cyclonedds)" bash scripts/setup-test-tools.sh
	@bash scripts/timed.sh "cargo fmt --check" $(CARGO) fmt --all --check
	@bash scripts/timed.sh "cargo clippy" $(CARGO) clippy --workspace --all-targets --quiet -- -D warnings
	@CARGO='$(CARGO)' bash scripts/test.sh

# The kernels crate for aarch64 under qemu-user: NEON and portable paths, tests and their rates (also make test's
# last pass).
test-aarch64:
	@bash scripts/test-aarch64.sh

# The hardware-in-the-loop study on the emulated grub (experiments/hil_grub.yaml): collect, learn, control live.
hil: build
	@bash scripts/hil-study.sh

clean:
	$(CARGO) clean
