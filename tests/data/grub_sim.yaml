# The spec make-grub-bags.py simulates to make the grub "recordings" in grub-bags/; used only by `moldy simulate`.
name: grub_fixture
plant: {kind: grub}
data: {source: simulate, samples: 1000, dt: 0.002}
