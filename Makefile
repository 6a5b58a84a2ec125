# The two commands a researcher needs: `make run` (the default study) and `make test` (the checks CI runs).
# Both install libtorch on first use (see scripts/setup-libtorch.sh); your own LIBTORCH is respected.

SPEC ?= experiments/loss_study.yaml
CARGO ?= cargo
MOLDY := target/release/moldy

.PHONY: setup build run test hil fmt clippy unit clean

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

# The hardware-in-the-loop study on the emulated grub (experiments/hil_grub.yaml): collect, learn, control live.
hil: build
	@bash scripts/hil-study.sh

clean:
	$(CARGO) clean
