name: grub_from_bags
description: found by the spec fuzz test
seed: