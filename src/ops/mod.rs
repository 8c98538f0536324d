//! PointNet++ operators. Each file holds the GPU launch code, forward and
//! backward, next to its plain-Rust CPU twin (`cpu` submodule) with the same semantics.
//!
//! Layouts: coordinates are `[B, N, 3]` (point-major, xyz interleaved);
//! features are channel-major `[B, C, N]`, so that consecutive invocations
//! (SIMD lanes on software adapters) touch consecutive points.

pub mod adam;
pub mod ball_query;
pub mod dropout;
pub mod fps;
pub mod group;
pub mod interpolate;
pub mod inverse_index;
pub mod loss;
pub mod mlp;
pub mod pool;
pub mod tensor;

use crate::error::{shape_error, Result};

/// Rejects NaN/inf in host data before it reaches a kernel.
pub fn check_finite(op: &'static str, what: &str, data: &[f32]) -> Result<()> {
    match data.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(shape_error(
            op,
            format!("{what} has a non-finite value at element {i}"),
        )),
    }
}
