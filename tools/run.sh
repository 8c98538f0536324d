#!/usr/bin/env bash
# The main job on a small default, end to end on this machine's adapter:
# generate a small pose-varied dataset and preview it, evaluate the shipped
# model (assets/models/lite.safetensors) on its test split, run inference with
# it and the shipped grasp network (assets/models/lite-grasp.safetensors) on a pour,
# a pound and a support scene of that split, then train the lite network for one
# short demonstration epoch.
# Everything lands in runs/main/. Extra arguments go to gpu-train.
set -euo pipefail
cd "$(dirname "$0")/.."
fallback=$(tools/setup.sh)
if [ -n "$fallback" ]; then export "$fallback"; fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

model=assets/models/lite.safetensors
grasp=assets/models/lite-grasp.safetensors
for f in "$model" "$grasp"; do
  if [ ! -f "$f" ]; then
    echo "run.sh: the shipped model $f is missing; assets/models/README.md gives the command that trains it" >&2
    exit 1
  fi
done
cargo build --release --locked
bin=./target/release
out=runs/main
rm -rf "$out"
mkdir -p "$out"

echo "== dataset (assets/configs/data-small.toml)"
"$bin/mechknow" generate --config assets/configs/data-small.toml --out "$out/data"
"$bin/mechknow" preview "$out/data" --out "$out/preview.png" --count 16 --seed 1

echo "== evaluation of the shipped model ($model, test split: held-out instances)"
"$bin/mechknow" eval --model "$model" --data "$out/data" --split test

# Scene i of a split has pair type i mod 24: 4 is pour(bottle,cup), 7 pound(hammer,cup),
# 11 support(plate,cup).
for job in pour:4 pound:7 support:11; do
  task=${job%%:*}
  index=${job##*:}
  echo "== inference with the shipped models on test scene $index (a $task pair)"
  "$bin/mechknow" export-scene "$out/data" --split test --index "$index" --out "$out/scene"
  "$bin/mechknow" infer --model "$model" --grasp-model "$grasp" \
    --cloud "$out/scene/scene${index}_activated.ply" --cloud "$out/scene/scene${index}_associated.ply" \
    --out "$out/infer-$task.json" --png "$out/infer-$task.png"
  echo "true labels and states: $out/scene/scene$index.json; result: $out/infer-$task.json, $out/infer-$task.png"
done

echo "== training demonstration (lite preset, one short epoch, batch 16)"
"$bin/gpu-train" --config assets/configs/lite.toml --data "$out/data" --out "$out/train" \
  --epochs 1 --set batch=16 --set model.center_input=true --set best_by=function_accuracy \
  --set "class_weights=[0.5,1,8,1,1]" --no-progress "$@"
echo "preview: $out/preview.png; training curves: $out/train/curves.png"
