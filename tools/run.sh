#!/usr/bin/env bash
# The main job on a small default, end to end on this machine's adapter:
# generate a small dataset, preview it, train the lite network for a few
# epochs, evaluate it, and run inference on one validation scene.
# Everything lands in runs/main/. Extra arguments go to gpu-train
# (e.g. `tools/run.sh --epochs 12` for the README's quick run).
set -euo pipefail
cd "$(dirname "$0")/.."
fallback=$(tools/setup.sh)
if [ -n "$fallback" ]; then export "$fallback"; fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

cargo build --release --locked
bin=./target/release
out=runs/main
rm -rf "$out"
mkdir -p "$out"

echo "== dataset (assets/configs/data-small.toml)"
"$bin/mechknow" generate --config assets/configs/data-small.toml --out "$out/data"
"$bin/mechknow" preview "$out/data" --out "$out/preview.png" --count 16 --seed 1

echo "== training (lite preset, batch 16)"
"$bin/gpu-train" --config assets/configs/lite.toml --data "$out/data" --out "$out/train" \
  --epochs 3 --set batch=16 --no-progress "$@"

echo "== evaluation (validation split)"
"$bin/mechknow" eval --model "$out/train/checkpoint-best.safetensors" --data "$out/data" --split val

echo "== inference on validation scene 4 (a pour pair)"
"$bin/mechknow" export-scene "$out/data" --split val --index 4 --out "$out/scene"
"$bin/mechknow" infer --model "$out/train/checkpoint-best.safetensors" \
  --cloud "$out/scene/scene4_activated.ply" --cloud "$out/scene/scene4_associated.ply" \
  --out "$out/infer.json" --png "$out/infer.png"
echo "true labels and states: $out/scene/scene4.json; preview: $out/preview.png"
