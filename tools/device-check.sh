#!/usr/bin/env bash
# Runs on a GPU machine from the binaries
# that tools/device-stage.sh packed into .device/bin.tar.xz: the adapter report, the kernel
# tests of the hardware variants against their CPU twins, `mechknow bench`,
# and a few epochs of the `paper` preset on a generated dataset. Results go
# to $OUT (or out/ when unset). About 5 minutes on an H100.
set -uo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-out}
mkdir -p "$out"
# Loader packages staged as .gl/*.deb (see the device README), if any.
for f in .gl/*.deb; do [ -e "$f" ] && dpkg -x "$f" /; done
ldconfig 2>/dev/null || true
icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -e "$icd" ] && [ -z "${VK_DRIVER_FILES:-}" ]; then export VK_DRIVER_FILES=$icd; fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"
# Binaries, dataset and run in one scratch directory of the machine's temp dir.
work=$(mktemp -d) || exit 1
bin=$work/bin
mkdir -p "$bin" && tar -C "$bin" -xJf .device/bin.tar.xz || exit 1
{
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv || true
  "$bin/mechknow" adapters
} 2>&1 | tee "$out/adapters.txt"
# Kernel tests on the hardware adapter (tests reading repo paths are skipped).
{
  echo "== ops"
  "$bin/ops" --skip toml_configs 2>&1
  echo "== model (nn_model)"
  "$bin/model" nn_model:: --skip toml_configs 2>&1
} > "$out/tests.txt" 2>&1
grep -E "^== |^test result:|FAILED|panicked" "$out/tests.txt"
"$bin/mechknow" bench --iterations 5 2>&1 | tee "$out/bench.md"
data=$work/data
"$bin/mechknow" generate --config assets/configs/data-small.toml --out "$data" > "$out/generate.txt" 2>&1
"$bin/gpu-train" --config assets/configs/paper.toml --data "$data" --out "$work/paper" \
  --epochs 3 --no-progress 2>&1 | tee "$out/train-paper.txt"
cp "$work/paper/metrics.csv" "$out/" 2>/dev/null || true
"$bin/mechknow" eval --model "$work/paper/checkpoint-best.safetensors" --data "$data" \
  --split val 2>&1 | tee "$out/eval-paper.md"
