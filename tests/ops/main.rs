//! Kernels against their CPU twins, finite differences and the runtime: one test binary, one adapter.

#[path = "../common/mod.rs"]
mod common;

mod chain_gradient;
mod fps;
mod gpu_runtime;
mod group;
mod grouped_linear;
mod loss_adam;
mod mlp;
mod pool_interp;
mod pooled_linear;
mod shaders;
