//! PointNet++ operators. Each file holds the GPU launch code, forward and
//! backward, next to its plain-Rust CPU twin (`cpu` submodule) with the same semantics.
//!
//! Layouts: coordinates are `[B, N, 3]` (point-major, xyz interleaved);
//! features are channel-major `[B, C, N]`, so that consecutive invocations
//! (SIMD lanes on software adapters) touch consecutive points.

pub mod adam;
pub mod ball_query;
pub mod compact;
pub mod dropout;
pub mod fps;
pub mod group;
pub mod grouped_linear;
pub mod interpolate;
pub mod inverse_index;
pub mod loss;
pub mod mlp;
pub mod pool;
pub mod pooled_linear;
pub mod tensor;
