//! Gathering and grouping (forward), and the grouping backward passes.
//!
//! Grouped tensors are channel-major `[B, 3 + C, S * K]`: channels
//! `[xyz - centroid (3), features (C)]`, column `s * K + k`.
//! Indices past the cloud (>= N) are clamped to N - 1 on the GPU and in the
//! CPU twins alike: kernels cannot return errors, and reading back to check
//! would stall the stream. The backward passes go through the inverse index,
//! which ignores such indices instead; valid input (ball query, FPS) meets
//! neither rule.

use bytemuck::{Pod, Zeroable};

use super::inverse_index::{self, InverseIndex};
use super::point_clouds;
use super::tensor::copy_channels;
use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, DType, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    batch: u32,
    n: u32,
    s: u32,
    k: u32,
    c: u32,
    _pad: [u32; 3],
}

const WG: u32 = shaders::GROUP_WG;

/// `[B, C, N]` features matching `b`, `n`; returns C (0 without features).
fn feature_channels(
    op: &'static str,
    features: Option<&Tensor>,
    b: usize,
    n: usize,
) -> Result<usize> {
    let Some(f) = features else { return Ok(0) };
    let [fb, c, fn_] = f.dims::<3>(op, DType::F32)?;
    if fb != b || fn_ != n {
        return Err(shape_error(
            op,
            format!("features must be [B = {b}, C, N = {n}], got {:?}", f.shape),
        ));
    }
    Ok(c)
}

fn dispatch(
    stream: &mut Stream,
    entry: &'static str,
    params: Params,
    bindings: &[(u32, &Tensor)],
    invocations: usize,
) -> Result<()> {
    let pipeline = stream.gpu().pipeline(&shaders::GROUP, entry, &[])?;
    stream.dispatch(
        entry,
        pipeline,
        bytemuck::bytes_of(&params),
        bindings,
        grid_1d(invocations, WG),
    )
}

/// `xyz [B, N, 3]`, `idx [B, S]` u32 -> `[B, S, 3]`: the coordinates of the picked points.
pub fn gather_points(stream: &mut Stream, xyz: &Tensor, idx: &Tensor) -> Result<Tensor> {
    const OP: &str = "gather_points";
    let (b, n) = point_clouds(OP, "points", xyz)?;
    let [ib, s] = idx.dims::<2>(OP, DType::U32)?;
    if ib != b || s == 0 {
        return Err(shape_error(
            OP,
            format!("indices must be [B = {b}, S > 0], got {:?}", idx.shape),
        ));
    }
    let out = stream
        .gpu()
        .zeros("gather_points.xyz", &[b, s, 3], DType::F32)?;
    let params = Params {
        batch: b as u32,
        n: n as u32,
        s: s as u32,
        k: 1,
        c: 0,
        _pad: [0; 3],
    };
    dispatch(
        stream,
        "gather_points",
        params,
        &[(1, xyz), (4, idx), (5, &out)],
        b * s,
    )?;
    Ok(out)
}

/// Loop iterations of one `group_points` / `group_all` invocation (one grouped
/// column): its 3 coordinates and `channels` features.
pub fn iterations(channels: usize) -> usize {
    3 + channels
}

/// Each neighbour's position relative to its centre, then its features:
/// `xyz [B, N, 3]`, `centers [B, S, 3]`, `features [B, C, N]` (optional),
/// `idx [B, S, K]` -> `[B, 3 + C, S * K]`.
pub fn group_points(
    stream: &mut Stream,
    xyz: &Tensor,
    centers: &Tensor,
    features: Option<&Tensor>,
    idx: &Tensor,
) -> Result<Tensor> {
    const OP: &str = "group_points";
    let (b, n) = point_clouds(OP, "points", xyz)?;
    let (cb, s) = point_clouds(OP, "centers", centers)?;
    if cb != b {
        return Err(shape_error(
            OP,
            format!(
                "centers {:?} and points {:?} differ in B",
                centers.shape, xyz.shape
            ),
        ));
    }
    let c = feature_channels(OP, features, b, n)?;
    stream
        .gpu()
        .check_loops(OP, || format!("C = {c} feature channels"), iterations(c))?;
    let [ib, is, k] = idx.dims::<3>(OP, DType::U32)?;
    if ib != b || is != s || k == 0 {
        return Err(shape_error(
            OP,
            format!(
                "indices must be [B = {b}, S = {s}, K > 0], got {:?}",
                idx.shape
            ),
        ));
    }
    let out = stream
        .gpu()
        .output("group_points.grouped", &[b, 3 + c, s * k], DType::F32)?;
    let params = Params {
        batch: b as u32,
        n: n as u32,
        s: s as u32,
        k: k as u32,
        c: c as u32,
        _pad: [0; 3],
    };
    // Without features the (unread) feature slot gets the points buffer.
    let feat = features.unwrap_or(xyz);
    if k % 4 == 0 {
        // Four columns of one centre per invocation, vec4 stores.
        dispatch(
            stream,
            "group_points4",
            params,
            &[(1, xyz), (2, centers), (3, feat), (6, idx), (7, &out)],
            b * s * k / 4,
        )?;
    } else {
        dispatch(
            stream,
            "group_points",
            params,
            &[(1, xyz), (2, centers), (3, feat), (4, idx), (5, &out)],
            b * s * k,
        )?;
    }
    Ok(out)
}

/// `xyz [B, N, 3]`, `features [B, C, N]` (optional) -> `[B, 3 + C, N]`:
/// one group of all points around (0, 0, 0), so xyz stays absolute.
pub fn group_all(stream: &mut Stream, xyz: &Tensor, features: Option<&Tensor>) -> Result<Tensor> {
    const OP: &str = "group_all";
    let (b, n) = point_clouds(OP, "points", xyz)?;
    let c = feature_channels(OP, features, b, n)?;
    stream
        .gpu()
        .check_loops(OP, || format!("C = {c} feature channels"), iterations(c))?;
    let out = stream
        .gpu()
        .output("group_all.grouped", &[b, 3 + c, n], DType::F32)?;
    let params = Params {
        batch: b as u32,
        n: n as u32,
        s: 1,
        k: n as u32,
        c: c as u32,
        _pad: [0; 3],
    };
    let feat = features.unwrap_or(xyz);
    dispatch(
        stream,
        "group_all",
        params,
        &[(1, xyz), (3, feat), (5, &out)],
        b * n,
    )?;
    Ok(out)
}

/// `[B, columns]` of a gradient `[B, 3 + channels, columns]` of grouped
/// coordinates and features.
fn grouped_grad_dims(op: &'static str, grad: &Tensor, channels: usize) -> Result<[usize; 2]> {
    let [b, ctot, cols] = grad.dims::<3>(op, DType::F32)?;
    if ctot != 3 + channels {
        return Err(shape_error(
            op,
            format!(
                "grad {:?} must have 3 + C = {} channels",
                grad.shape,
                3 + channels
            ),
        ));
    }
    Ok([b, cols])
}

/// Gradient of `group_points` with respect to the features:
/// `grad_grouped [B, 3 + C, S * K]`, `inverse` = `inverse_index::build(idx, N)`
/// -> `[B, C, N]`. Each point sums, in ascending column order, the gradient of
/// the columns that gathered it (deterministic; no float atomics).
pub fn group_points_backward(
    stream: &mut Stream,
    grad_grouped: &Tensor,
    inverse: &InverseIndex,
    channels: usize,
) -> Result<Tensor> {
    const OP: &str = "group_points_backward";
    let [b, q] = grouped_grad_dims(OP, grad_grouped, channels)?;
    if inverse.entries_per_batch != q || inverse.batch != b {
        return Err(shape_error(
            OP,
            format!(
                "inverse index of [{}, {}] entries does not match grad {:?} (needs [B, S * K])",
                inverse.batch, inverse.entries_per_batch, grad_grouped.shape
            ),
        ));
    }
    inverse_index::gather_sum(stream, grad_grouped, 3, channels, inverse, None, 1)
}

/// Gradient of `group_all` with respect to the features: `grad [B, 3 + C, N]` -> `[B, C, N]`.
pub fn group_all_backward(stream: &mut Stream, grad: &Tensor, channels: usize) -> Result<Tensor> {
    const OP: &str = "group_all_backward";
    let [b, n] = grouped_grad_dims(OP, grad, channels)?;
    let out = stream
        .gpu()
        .output("group_all.grad_features", &[b, channels, n], DType::F32)?;
    copy_channels(stream, grad, 3, &out, 0, channels)?;
    Ok(out)
}

/// CPU twins of the gathers and groupings.
pub mod cpu {
    /// The shapes of a grouping: `batch` clouds of `n` points with `c` feature
    /// channels, `s` centres, `k` neighbours each.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct GroupDims {
        /// Clouds.
        pub batch: usize,
        /// Points per cloud.
        pub n: usize,
        /// Centres per cloud.
        pub s: usize,
        /// Neighbours per centre.
        pub k: usize,
        /// Feature channels (0: coordinates only).
        pub c: usize,
    }

    /// CPU twin of `gather_points`: `[B, S, 3]`.
    pub fn gather_points(xyz: &[f32], idx: &[u32], batch: usize, n: usize, s: usize) -> Vec<f32> {
        assert_eq!(xyz.len(), batch * n * 3);
        assert_eq!(idx.len(), batch * s);
        let mut out = Vec::with_capacity(batch * s * 3);
        for (i, &j) in idx.iter().enumerate() {
            let p = 3 * ((i / s) * n + (j as usize).min(n - 1));
            out.extend_from_slice(&xyz[p..p + 3]);
        }
        out
    }

    /// CPU twin of `group_points`: `[B, 3 + C, S * K]` (`features` is `[B, C, N]`, empty for C = 0):
    /// each neighbour's position relative to its centre, then its features.
    ///
    /// ```
    /// use mechknow::ops::group::cpu::{group_points, GroupDims};
    /// // Two points, one centre at (1, 0, 0), both points as its K = 2 neighbours.
    /// let xyz = [0.0, 0.0, 0.0, 2.0, 1.0, 0.0];
    /// let dims = GroupDims { batch: 1, n: 2, s: 1, k: 2, c: 1 };
    /// let g = group_points(&xyz, &[1.0, 0.0, 0.0], &[5.0, 6.0], &[1, 0], dims);
    /// // Rows x, y, z, feature; columns the neighbours in index order.
    /// assert_eq!(g, [1.0, -1.0, 1.0, 0.0, 0.0, 0.0, 6.0, 5.0]);
    /// ```
    pub fn group_points(
        xyz: &[f32],
        centers: &[f32],
        features: &[f32],
        idx: &[u32],
        dims: GroupDims,
    ) -> Vec<f32> {
        let GroupDims { batch, n, s, k, c } = dims;
        assert_eq!(xyz.len(), batch * n * 3);
        assert_eq!(centers.len(), batch * s * 3);
        assert_eq!(features.len(), batch * c * n);
        assert_eq!(idx.len(), batch * s * k);
        let cols = s * k;
        let mut out = vec![0f32; batch * (3 + c) * cols];
        for b in 0..batch {
            let o = &mut out[b * (3 + c) * cols..(b + 1) * (3 + c) * cols];
            for col in 0..cols {
                let j = (idx[b * cols + col] as usize).min(n - 1);
                let centre = 3 * (b * s + col / k);
                for d in 0..3 {
                    o[d * cols + col] = xyz[3 * (b * n + j) + d] - centers[centre + d];
                }
                for ch in 0..c {
                    o[(3 + ch) * cols + col] = features[(b * c + ch) * n + j];
                }
            }
        }
        out
    }

    /// CPU twin of `group_all`: `[B, 3 + C, N]`.
    pub fn group_all(xyz: &[f32], features: &[f32], batch: usize, n: usize, c: usize) -> Vec<f32> {
        assert_eq!(xyz.len(), batch * n * 3);
        assert_eq!(features.len(), batch * c * n);
        let mut out = vec![0f32; batch * (3 + c) * n];
        for b in 0..batch {
            let o = &mut out[b * (3 + c) * n..(b + 1) * (3 + c) * n];
            for j in 0..n {
                for d in 0..3 {
                    o[d * n + j] = xyz[3 * (b * n + j) + d];
                }
            }
            o[3 * n..].copy_from_slice(&features[b * c * n..(b + 1) * c * n]);
        }
        out
    }

    /// CPU twin of `group_points_backward`: `[B, C, N]`, summing in ascending column order.
    pub fn group_points_backward(
        grad: &[f32],
        idx: &[u32],
        batch: usize,
        n: usize,
        cols: usize,
        c: usize,
    ) -> Vec<f32> {
        let inv = super::inverse_index::cpu::build(idx, batch, cols, n);
        super::inverse_index::cpu::gather_sum(grad, 3, c, &inv, None, 1)
    }

    /// CPU twin of `group_all_backward`: `[B, C, N]`.
    pub fn group_all_backward(grad: &[f32], batch: usize, n: usize, c: usize) -> Vec<f32> {
        let mut out = vec![0f32; batch * c * n];
        super::super::tensor::cpu::copy_channels(grad, 3, &mut out, 0, c, batch, n);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::loops::SOFTWARE_LOOP_BUDGET as BUDGET;

    use crate::gpu::loops::assert_budget_edge as edge;

    #[test]
    fn grouping_accepts_channels_up_to_the_loop_budget() {
        edge(
            "group_points",
            iterations(BUDGET - 3),
            iterations(BUDGET - 2),
        );
    }
}
