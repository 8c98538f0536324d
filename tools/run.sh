#!/usr/bin/env bash
# The main job on a small default, end to end on this machine's adapter.
# Until the dataset and training issues land, the main job is the kernel
# benchmark at the paper network's shapes. Extra arguments go to `mechknow bench`.
set -euo pipefail
cd "$(dirname "$0")/.."
fallback=$(tools/setup.sh)
if [ -n "$fallback" ]; then export "$fallback"; fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

cargo build --release --locked
./target/release/mechknow bench --iterations 3 "$@"
