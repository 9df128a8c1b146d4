#!/bin/sh
# Run here, before a GPU check on a lent device machine: copies what that machine lacks into
# .device_kit/ (git-ignored; name it in the run's `carry`). The machine gets the working tree but not
# ../shared, and its image already holds PyTorch (CUDA) and every package that training needs.
set -eu
cd "$(dirname "$0")/.."
src=../shared/data/fork_yarn
test -f "$src/train.npz" || { echo "device_kit: $src/train.npz not found (the fork demonstrations)" >&2; exit 2; }
mkdir -p .device_kit/fork_yarn
cp "$src/train.npz" "$src/README.md" "$src/LICENCE.txt" .device_kit/fork_yarn/
du -sh .device_kit
echo "device_kit: ready; run on the device: bash scripts/device_gpu_check.sh [gpu_check.py arguments], carry .device_kit"
