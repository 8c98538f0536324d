#!/usr/bin/env bash
# The test suite, as CI runs it: installs a software Vulkan driver if needed,
# checks formatting and lints, runs every test, reruns the kernel tests with
# shader bounds checks on, the network's end-to-end tests with the kernels
# meant for hardware GPUs, and the kernel tests once more on wgpu's GL backend
# when one exists (the fallback path of machines without Vulkan).
set -euo pipefail
cd "$(dirname "$0")/.."
fallback=$(tools/setup.sh)
if [ -n "$fallback" ]; then export "$fallback"; fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-/tmp}"

cargo fmt --all -- --check
cargo clippy --all-targets --locked -- -D warnings
# Doc links are checked (lib.rs denies broken and private ones); any rustdoc warning fails.
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --locked
cargo test --locked
# Shaders ship without runtime bounds checks, and outputs are recycled buffers:
# prove the kernels never needed checks and write every output element.
MECHKNOW_SHADER_CHECKS=1 MECHKNOW_POISON_OUTPUTS=1 cargo test --locked --test ops
# Real GPUs get other kernel variants (tiled MLP, workgroup FPS, dense pooled
# layers, atomic inverse index, ...) that the default run never composes into
# the network: run them end to end here too, against the CPU twin, finite
# differences and the training loop (tests/common checks the class took effect).
MECHKNOW_KERNELS=hardware cargo test --locked --test model -- nn_model:: train::
MECHKNOW_KERNELS=hardware cargo test --locked --test ops -- chain_gradient::
gl_adapters=$(./target/debug/mechknow adapters --backend gl 2>/dev/null || true)
if [ -z "$fallback" ] && [[ "$gl_adapters" == *"(Gl,"* ]]; then
  # One test at a time: wgpu's GL backend shares one EGL context per adapter and panics
  # when a thread waits more than a second for it, as parallel tests on 2 busy cores do.
  export WGPU_BACKEND=gl
  cargo test --locked --test ops -- --skip gpu_runtime:: --skip shaders:: --test-threads=1
  cargo test --locked --test model -- nn_model:: --test-threads=1
  cargo test --locked --test dataset -- views:: --test-threads=1
  cargo test --locked --test infer -- render:: --test-threads=1
fi
