#!/usr/bin/env bash
# Stages what tools/device-check.sh needs on a GPU machine that has no
# network and no Rust toolchain: the release binaries and the test binaries
# of the kernels whose hardware variants differ from the software ones,
# stripped and packed as .device/bin.tar.xz (git-ignored; ~16 MB, the device
# call carries at most 64 MiB). Run here, then carry `.device` (and `.gl`,
# the Vulkan/EGL loader packages, where the machine lacks them).
set -euo pipefail
cd "$(dirname "$0")/.."
grep -qx '/.device/' .git/info/exclude 2>/dev/null || echo '/.device/' >> .git/info/exclude
cargo build --release --locked --bins
tests=(ops model)
args=()
for t in "${tests[@]}"; do args+=(--test "$t"); done
log=$(mktemp)
cargo test --release --locked --no-run "${args[@]}" 2>&1 | tee "$log" >&2
stage=$(mktemp -d)
cp target/release/mechknow target/release/gpu-train "$stage/"
for t in "${tests[@]}"; do
  bin=$(grep -o "target/release/deps/$t-[0-9a-f]*" "$log" | tail -1)
  cp "$bin" "$stage/$t"
done
strip "$stage"/*
rm -rf .device
mkdir -p .device
tar -C "$stage" -cJf .device/bin.tar.xz .
rm -rf "$stage" "$log"
du -sh .device/bin.tar.xz
