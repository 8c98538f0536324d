#!/usr/bin/env bash
# The test suite, as CI runs it: installs a software Vulkan driver if needed,
# checks formatting and lints, runs every test, reruns the kernel tests with
# shader bounds checks on, and once more on wgpu's GL backend when one exists
# (the fallback path of machines without Vulkan).
set -euo pipefail
cd "$(dirname "$0")/.."
fallback=$(tools/setup.sh)
if [ -n "$fallback" ]; then export "$fallback"; fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

cargo fmt --all -- --check
cargo clippy --all-targets --locked -- -D warnings
cargo test --locked
# Shaders ship without runtime bounds checks, and outputs are recycled buffers:
# prove the kernels never needed checks and write every output element.
MECHKNOW_SHADER_CHECKS=1 MECHKNOW_POISON_OUTPUTS=1 cargo test --locked --test 'ops_*' --test chain_gradient
gl_adapters=$(./target/debug/mechknow adapters --backend gl 2>/dev/null || true)
if [ -z "$fallback" ] && [[ "$gl_adapters" == *"(Gl,"* ]]; then
  WGPU_BACKEND=gl cargo test --locked --test 'ops_*' --test chain_gradient --test nn_model --test data_views --test render
fi
