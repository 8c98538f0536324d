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

use crate::error::{shape_error, Result};
use crate::gpu::{DType, Tensor};

/// Checks that `t` is a non-empty batch of clouds `[B, N, 3]` for `op` (`what`
/// names it in errors); returns `(B, N)`.
pub(crate) fn point_clouds(op: &'static str, what: &str, t: &Tensor) -> Result<(usize, usize)> {
    let [b, n, three] = t.dims::<3>(op, DType::F32)?;
    if three != 3 {
        return Err(shape_error(
            op,
            format!("{what} must be [B, N, 3], got {:?}", t.shape),
        ));
    }
    if b == 0 || n == 0 {
        return Err(shape_error(op, format!("{what} is empty: {:?}", t.shape)));
    }
    Ok((b, n))
}
