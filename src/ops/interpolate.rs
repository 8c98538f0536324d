//! Feature propagation: 3-nearest-neighbour search from fine to coarse points,
//! inverse-squared-distance weights (TF semantics), and the weighted gather of
//! coarse features into (a channel slice of) a fine-level tensor.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};

use super::{inverse_index, point_clouds};
use crate::error::{shape_error, Result};
use crate::gpu::{shaders, AdapterClass, DType, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    batch: u32,
    n: u32,
    m: u32,
    c: u32,
    ctot: u32,
    offset: u32,
    /// bit 0: add to `out` instead of overwriting it; bit 1: ReLU after the add.
    flags: u32,
    _pad: u32,
}

const WG: usize = shaders::INTERPOLATE_WG as usize;
/// Channels per invocation of the interpolate kernel (`CB` in the shader).
const CHANNEL_BLOCK: usize = 4;
/// Workgroup counts per dimension that every adapter accepts.
const MAX_GROUPS: usize = 65535;

fn check_grid(op: &'static str, b: usize, n: usize) -> Result<()> {
    if b > MAX_GROUPS || n.div_ceil(WG) > MAX_GROUPS {
        return Err(shape_error(
            op,
            format!("B = {b}, N = {n} exceeds the launch grid"),
        ));
    }
    Ok(())
}

/// Kernel variants of [`three_nn`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThreeNnVariant {
    /// One fine point per invocation, scalar loads.
    Simple,
    /// 16 fine points per invocation share each coarse load.
    Blocked,
    /// Blocked, coarse points read as 3 vec4 per 4 points; needs `M % 4 == 0`.
    BlockedVec4,
}

/// Software adapters: the blocked kernels (16 fine points share each coarse
/// load; vec4 loads when aligned) measured ~8x faster than the simple one at
/// N = 2400, M = 512 on lavapipe. Hardware: one point per invocation keeps
/// the GPU full (the blocked kernel launches 16x fewer invocations).
pub fn default_three_nn_variant(class: AdapterClass, m: usize) -> ThreeNnVariant {
    match class {
        AdapterClass::Hardware => ThreeNnVariant::Simple,
        AdapterClass::Software if m.is_multiple_of(4) => ThreeNnVariant::BlockedVec4,
        AdapterClass::Software => ThreeNnVariant::Blocked,
    }
}

/// Fine points per invocation of the blocked kernels (`FP` in the shader).
const FINE_BLOCK: usize = 16;

/// Loop iterations of one [`three_nn`] invocation over `m` coarse points:
/// Simple scans them once; the blocked kernels run the 16 fine points of
/// their block per coarse point (vec4: per 4 coarse points, 4 x (1 + 16)),
/// plus the block's load and store.
pub fn three_nn_iterations(variant: ThreeNnVariant, m: usize) -> usize {
    match variant {
        ThreeNnVariant::Simple => m,
        ThreeNnVariant::Blocked => m * (1 + FINE_BLOCK) + 2 * FINE_BLOCK,
        ThreeNnVariant::BlockedVec4 => (m / 4) * (1 + 4 * (1 + FINE_BLOCK)) + 2 * FINE_BLOCK,
    }
}

/// `preferred`, or Simple where the blocked kernels exceed the loop `budget`:
/// they loop 17x per coarse point, one fine point per invocation once.
pub fn three_nn_variant_within(
    preferred: ThreeNnVariant,
    m: usize,
    budget: Option<usize>,
) -> ThreeNnVariant {
    if budget.is_some_and(|budget| three_nn_iterations(preferred, m) > budget) {
        ThreeNnVariant::Simple
    } else {
        preferred
    }
}

/// Indices `[B, N, 3]` u32 and weights `[B, N, 3]` f32 of the 3 nearest coarse
/// points of every fine point, nearest first (ties: earlier index). Weights are
/// `1 / max(d^2, 1e-10)` normalised to sum 1; with `M < 3` the missing slots
/// get index 0 and weight 0.
pub fn three_nn(stream: &mut Stream, fine: &Tensor, coarse: &Tensor) -> Result<(Tensor, Tensor)> {
    let (_, m) = point_clouds("three_nn", "coarse points", coarse)?;
    let gpu = stream.gpu();
    let preferred = default_three_nn_variant(gpu.class(), m);
    let variant = three_nn_variant_within(preferred, m, gpu.loop_budget());
    three_nn_with(stream, fine, coarse, variant)
}

/// `three_nn` with the variant given.
pub fn three_nn_with(
    stream: &mut Stream,
    fine: &Tensor,
    coarse: &Tensor,
    variant: ThreeNnVariant,
) -> Result<(Tensor, Tensor)> {
    const OP: &str = "three_nn";
    let (b, n) = point_clouds(OP, "fine points", fine)?;
    let (bc, m) = point_clouds(OP, "coarse points", coarse)?;
    if bc != b {
        return Err(shape_error(
            OP,
            format!(
                "batch mismatch: fine {:?}, coarse {:?}",
                fine.shape, coarse.shape
            ),
        ));
    }
    if variant == ThreeNnVariant::BlockedVec4 && !m.is_multiple_of(4) {
        return Err(shape_error(
            OP,
            format!("{variant:?} needs M % 4 == 0, got M = {m}"),
        ));
    }
    check_grid(OP, b, n)?;
    if fine.len() > u32::MAX as usize || coarse.len() > u32::MAX as usize {
        return Err(shape_error(OP, "point clouds too large for u32 indexing"));
    }
    let gpu = stream.gpu();
    gpu.check_loops(
        OP,
        || format!("{variant:?} over M = {m} coarse points"),
        three_nn_iterations(variant, m),
    )?;
    let idx = gpu.output("three_nn.idx", &[b, n, 3], DType::U32)?;
    let weight = gpu.output("three_nn.weight", &[b, n, 3], DType::F32)?;
    let params = Params {
        batch: b as u32,
        n: n as u32,
        m: m as u32,
        c: 0,
        ctot: 0,
        offset: 0,
        flags: 0,
        _pad: 0,
    };
    let (entry, coarse_slot, per) = match variant {
        ThreeNnVariant::Simple => ("three_nn", 2, 1),
        ThreeNnVariant::Blocked => ("three_nn_blocked", 2, FINE_BLOCK),
        ThreeNnVariant::BlockedVec4 => ("three_nn_blocked_vec4", 10, FINE_BLOCK),
    };
    let pipeline = gpu.pipeline(&shaders::INTERPOLATE, entry, &[])?;
    stream.dispatch(
        OP,
        pipeline,
        bytemuck::bytes_of(&params),
        &[(1, fine), (coarse_slot, coarse), (3, &idx), (4, &weight)],
        [n.div_ceil(per).div_ceil(WG) as u32, b as u32, 1],
    )?;
    Ok((idx, weight))
}

/// Checks idx/weight `[B, N, 3]` against batch `b`; returns `N`.
fn neighbours(op: &'static str, idx: &Tensor, weight: &Tensor, b: usize) -> Result<usize> {
    let [bi, n, three] = idx.dims::<3>(op, DType::U32)?;
    if bi != b || three != 3 || n == 0 {
        return Err(shape_error(
            op,
            format!("idx must be [B = {b}, N, 3] u32, got {:?}", idx.shape),
        ));
    }
    weight.expect(op, &[b, n, 3], DType::F32)?;
    Ok(n)
}

/// Kernel variants of [`interpolate`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InterpolateVariant {
    /// One fine point x 4 channels per invocation, scalar gathers; any shape.
    Simple,
    /// Features transposed to `[B, M, C]` first, then 4 fine points x 16
    /// channels per invocation with vec4 gathers and stores; needs
    /// `C % 4 == 0` and `N % 4 == 0`.
    Blocked,
}

/// Blocked where the shape allows: ~2x fewer storage accesses, measured ~2x
/// faster on lavapipe at C = 64, N = 2400, M = 512 (transpose included).
pub fn default_interpolate_variant(c: usize, n: usize) -> InterpolateVariant {
    if c.is_multiple_of(4) && n.is_multiple_of(4) {
        InterpolateVariant::Blocked
    } else {
        InterpolateVariant::Simple
    }
}

/// Channel quads per invocation of the blocked kernel (`CQ` in the shader).
const CHANNEL_QUADS: usize = 4;

/// What [`interpolate_with`] does with the interpolated value `v` at `out`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Store {
    /// `out = v`.
    Write,
    /// `out = out + v`, then ReLU when `relu`: the first layer of a feature
    /// propagation whose interpolated part was multiplied by its weight
    /// columns before interpolating (see `nn::model`), `out` holding the
    /// skip part `W_skip S + b`.
    /// `out = act(out + interpolated)`.
    Accumulate {
        /// ReLU after the sum.
        relu: bool,
    },
}

impl Store {
    fn flags(self) -> u32 {
        match self {
            Store::Write => 0,
            Store::Accumulate { relu } => 1 | if relu { 2 } else { 0 },
        }
    }
}

/// Writes `sum_t weight[b,n,t] * features[b,c,idx[b,n,t]]` into channels
/// `channel_offset .. channel_offset + C` of `out` `[B, Ctot, N]`, so that an
/// FP layer can place `[interpolated, skip]` side by side without a copy.
/// An index `>= M` (never produced by [`three_nn`]) contributes 0, here and in
/// [`interpolate_backward`]; the kernels never read out of range.
pub fn interpolate(
    stream: &mut Stream,
    features: &Tensor,
    idx: &Tensor,
    weight: &Tensor,
    out: &Tensor,
    channel_offset: usize,
) -> Result<()> {
    let variant = default_variant_for(features, idx)?;
    let store = Store::Write;
    interpolate_with(
        stream,
        features,
        (idx, weight),
        out,
        channel_offset,
        store,
        variant,
    )
}

/// [`default_interpolate_variant`] for these features and neighbours.
fn default_variant_for(features: &Tensor, idx: &Tensor) -> Result<InterpolateVariant> {
    let [_, c, _] = features.dims::<3>("interpolate", DType::F32)?;
    let [_, n, _] = idx.dims::<3>("interpolate", DType::U32)?;
    Ok(default_interpolate_variant(c, n))
}

/// `out = act(out + interpolate(features))` in place, `out` `[B, C, N]`
/// (see [`Store::Accumulate`]).
pub fn interpolate_accumulate(
    stream: &mut Stream,
    features: &Tensor,
    idx: &Tensor,
    weight: &Tensor,
    out: &Tensor,
    relu: bool,
) -> Result<()> {
    let variant = default_variant_for(features, idx)?;
    let store = Store::Accumulate { relu };
    interpolate_with(stream, features, (idx, weight), out, 0, store, variant)
}

/// [`interpolate`] or [`interpolate_accumulate`] with the variant and the store
/// given; `(idx, weight)` are [`three_nn`]'s neighbours.
pub fn interpolate_with(
    stream: &mut Stream,
    features: &Tensor,
    (idx, weight): (&Tensor, &Tensor),
    out: &Tensor,
    channel_offset: usize,
    store: Store,
    variant: InterpolateVariant,
) -> Result<()> {
    const OP: &str = "interpolate";
    let [b, c, m] = features.dims::<3>(OP, DType::F32)?;
    if b == 0 || c == 0 || m == 0 {
        return Err(shape_error(
            OP,
            format!(
                "features must be non-empty [B, C, M], got {:?}",
                features.shape
            ),
        ));
    }
    let n = neighbours(OP, idx, weight, b)?;
    let [bo, ctot, no] = out.dims::<3>(OP, DType::F32)?;
    if bo != b || no != n || channel_offset + c > ctot {
        return Err(shape_error(
            OP,
            format!(
                "out {:?} cannot take channels {channel_offset}..{} of [B = {b}, _, N = {n}]",
                out.shape,
                channel_offset + c
            ),
        ));
    }
    if Arc::ptr_eq(&out.buffer, &features.buffer) {
        return Err(shape_error(OP, "out must not alias the features"));
    }
    if variant == InterpolateVariant::Blocked && (!c.is_multiple_of(4) || !n.is_multiple_of(4)) {
        return Err(shape_error(
            OP,
            format!("{variant:?} needs C % 4 == 0 and N % 4 == 0, got C = {c}, N = {n}"),
        ));
    }
    check_grid(OP, b, n)?;
    if m.div_ceil(WG) > MAX_GROUPS
        || c.div_ceil(CHANNEL_BLOCK) > MAX_GROUPS
        || out.len() > u32::MAX as usize
        || features.len() > u32::MAX as usize
        || idx.len() > u32::MAX as usize
    {
        return Err(shape_error(
            OP,
            "tensor too large for the u32-indexed kernel",
        ));
    }
    let gpu = stream.gpu();
    let params = Params {
        batch: b as u32,
        n: n as u32,
        m: m as u32,
        c: c as u32,
        ctot: ctot as u32,
        offset: channel_offset as u32,
        flags: store.flags(),
        _pad: 0,
    };
    let params = bytemuck::bytes_of(&params);
    match variant {
        InterpolateVariant::Simple => {
            let pipeline = gpu.pipeline(
                &shaders::INTERPOLATE,
                "interpolate",
                &[("CB", CHANNEL_BLOCK as f64)],
            )?;
            stream.dispatch(
                OP,
                pipeline,
                params,
                &[(5, features), (6, idx), (7, weight), (8, out)],
                [
                    n.div_ceil(WG) as u32,
                    c.div_ceil(CHANNEL_BLOCK) as u32,
                    b as u32,
                ],
            )
        }
        InterpolateVariant::Blocked => {
            let ft = gpu.zeros("interpolate.features_t", &[b, m, c], DType::F32)?;
            let transpose = gpu.pipeline(&shaders::INTERPOLATE, "transpose_features", &[])?;
            stream.dispatch(
                "interpolate.transpose",
                transpose,
                params,
                &[(5, features), (11, &ft)],
                [m.div_ceil(WG) as u32, (c / 4) as u32, b as u32],
            )?;
            let pipeline = gpu.pipeline(
                &shaders::INTERPOLATE,
                "interpolate_blocked",
                &[("CQ", CHANNEL_QUADS as f64)],
            )?;
            stream.dispatch(
                OP,
                pipeline,
                params,
                &[(12, &ft), (13, idx), (14, weight), (15, out)],
                [
                    (n / 4).div_ceil(WG) as u32,
                    (c / 4).div_ceil(CHANNEL_QUADS) as u32,
                    b as u32,
                ],
            )
        }
    }
}

/// [`interpolate`] into a new `[B, C, N]` tensor.
pub fn interpolate_new(
    stream: &mut Stream,
    features: &Tensor,
    idx: &Tensor,
    weight: &Tensor,
) -> Result<Tensor> {
    const OP: &str = "interpolate";
    let [b, c, _] = features.dims::<3>(OP, DType::F32)?;
    let n = neighbours(OP, idx, weight, b)?;
    let out = stream
        .gpu()
        .output("interpolate.out", &[b, c, n], DType::F32)?;
    interpolate(stream, features, idx, weight, &out, 0)?;
    Ok(out)
}

/// Gradient of [`interpolate`] w.r.t. the coarse features: channels
/// `channel_offset .. channel_offset + channels` of `grad` `[B, Ctot, N]` go back to
/// `[B, channels, coarse_points]`. A gather over the inverse index of `idx`
/// (each coarse point sums its entries in ascending order): deterministic, no atomics.
pub fn interpolate_backward(
    stream: &mut Stream,
    grad: &Tensor,
    channel_offset: usize,
    channels: usize,
    idx: &Tensor,
    weight: &Tensor,
    coarse_points: usize,
) -> Result<Tensor> {
    const OP: &str = "interpolate_backward";
    let [b, ctot, n] = grad.dims::<3>(OP, DType::F32)?;
    let ni = neighbours(OP, idx, weight, b)?;
    if ni != n {
        return Err(shape_error(
            OP,
            format!(
                "grad {:?} and idx {:?} disagree on N",
                grad.shape, idx.shape
            ),
        ));
    }
    if channels == 0 || channel_offset + channels > ctot {
        return Err(shape_error(
            OP,
            format!(
                "channels {channel_offset}..{} out of range for grad {:?}",
                channel_offset + channels,
                grad.shape
            ),
        ));
    }
    if coarse_points == 0 {
        return Err(shape_error(OP, "coarse_points must be at least 1"));
    }
    let inverse = inverse_index::build(stream, idx, coarse_points)?;
    inverse_index::gather_sum(
        stream,
        grad,
        channel_offset,
        channels,
        &inverse,
        Some(weight),
        3,
    )
}

/// CPU twins of the 3-NN, the interpolation and its backward.
pub mod cpu {
    /// CPU twin of `three_nn`: same comparisons, same float operations.
    pub fn three_nn(
        fine: &[f32],
        coarse: &[f32],
        batch: usize,
        n: usize,
        m: usize,
    ) -> (Vec<u32>, Vec<f32>) {
        assert_eq!(fine.len(), batch * n * 3);
        assert_eq!(coarse.len(), batch * m * 3);
        assert!(m > 0);
        const FAR: f32 = 3.0e38;
        let mut idx = Vec::with_capacity(batch * n * 3);
        let mut weight = Vec::with_capacity(batch * n * 3);
        for b in 0..batch {
            let q = &coarse[b * m * 3..(b + 1) * m * 3];
            for p in fine[b * n * 3..(b + 1) * n * 3].chunks_exact(3) {
                let mut d = [FAR; 3];
                let mut i = [0u32; 3];
                for (j, c) in q.chunks_exact(3).enumerate() {
                    let (dx, dy, dz) = (c[0] - p[0], c[1] - p[1], c[2] - p[2]);
                    let dist = dx * dx + dy * dy + dz * dz;
                    if dist < d[0] {
                        d = [dist, d[0], d[1]];
                        i = [j as u32, i[0], i[1]];
                    } else if dist < d[1] {
                        d = [d[0], dist, d[1]];
                        i = [i[0], j as u32, i[1]];
                    } else if dist < d[2] {
                        d[2] = dist;
                        i[2] = j as u32;
                    }
                }
                let r0 = 1.0 / d[0].max(1e-10);
                let r1 = if m > 1 { 1.0 / d[1].max(1e-10) } else { 0.0 };
                let r2 = if m > 2 { 1.0 / d[2].max(1e-10) } else { 0.0 };
                let norm = r0 + r1 + r2;
                idx.extend_from_slice(&i);
                weight.extend_from_slice(&[r0 / norm, r1 / norm, r2 / norm]);
            }
        }
        (idx, weight)
    }

    /// CPU twin of `interpolate_new`: features `[B, C, M]` -> `[B, C, N]`.
    pub fn interpolate(
        features: &[f32],
        idx: &[u32],
        weight: &[f32],
        batch: usize,
        c: usize,
        m: usize,
    ) -> Vec<f32> {
        assert_eq!(features.len(), batch * c * m);
        assert_eq!(idx.len(), weight.len());
        let n = idx.len() / (3 * batch);
        let mut out = vec![0f32; batch * c * n];
        for b in 0..batch {
            for ch in 0..c {
                let f = &features[(b * c + ch) * m..(b * c + ch + 1) * m];
                for p in 0..n {
                    let e = 3 * (b * n + p);
                    let g = |t: usize| f.get(idx[e + t] as usize).copied().unwrap_or(0.0);
                    out[(b * c + ch) * n + p] =
                        weight[e] * g(0) + weight[e + 1] * g(1) + weight[e + 2] * g(2);
                }
            }
        }
        out
    }

    /// CPU twin of `interpolate_accumulate`: `out` `[B, C, N]` becomes
    /// `act(out + interpolate(features))`.
    pub fn interpolate_accumulate(
        out: &mut [f32],
        features: &[f32],
        idx: &[u32],
        weight: &[f32],
        batch: usize,
        m: usize,
        relu: bool,
    ) {
        let c = features.len() / (batch * m);
        let v = interpolate(features, idx, weight, batch, c, m);
        assert_eq!(out.len(), v.len());
        for (o, v) in out.iter_mut().zip(v) {
            let sum = *o + v;
            *o = if relu { sum.max(0.0) } else { sum };
        }
    }

    /// CPU twin of `interpolate_backward`: `grad` `[B, Ctot, N]`, channels
    /// `offset .. offset + c`; returns `[B, c, M]`. Gather order: for each
    /// coarse point, entries `(n, t)` in ascending `3n + t`.
    pub fn interpolate_backward(
        grad: &[f32],
        offset: usize,
        c: usize,
        idx: &[u32],
        weight: &[f32],
        batch: usize,
        m: usize,
    ) -> Vec<f32> {
        assert_eq!(idx.len(), weight.len());
        let e_per_b = idx.len() / batch;
        let n = e_per_b / 3;
        assert!(n > 0 && grad.len().is_multiple_of(batch * n));
        let ctot = grad.len() / (batch * n);
        assert!(offset + c <= ctot);
        let mut out = vec![0f32; batch * c * m];
        for b in 0..batch {
            let mut buckets: Vec<Vec<usize>> = vec![Vec::new(); m];
            for e in 0..e_per_b {
                // Out-of-range indices contribute nothing, as in the forward pass.
                if let Some(bucket) = buckets.get_mut(idx[b * e_per_b + e] as usize) {
                    bucket.push(e);
                }
            }
            for ch in 0..c {
                let g = &grad[(b * ctot + offset + ch) * n..(b * ctot + offset + ch + 1) * n];
                for (j, bucket) in buckets.iter().enumerate() {
                    let mut acc = 0f32;
                    for &e in bucket {
                        acc += weight[b * e_per_b + e] * g[e / 3];
                    }
                    out[(b * c + ch) * m + j] = acc;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::loops::SOFTWARE_LOOP_BUDGET as BUDGET;

    use crate::gpu::loops::assert_budget_edge as edge;

    #[test]
    fn three_nn_blocked_kernels_take_about_17_iterations_per_coarse_point() {
        use ThreeNnVariant::*;
        let at = |v, m| three_nn_iterations(v, m);
        edge("three_nn", at(Blocked, 3_527), at(Blocked, 3_528));
        edge("three_nn", at(BlockedVec4, 3_476), at(BlockedVec4, 3_480));
        edge("three_nn", at(Simple, BUDGET), at(Simple, BUDGET + 1));
        // FP1 of the paper (512 coarse points) is far inside.
        assert!(at(BlockedVec4, 512) < BUDGET / 6);
    }

    #[test]
    fn three_nn_falls_back_to_one_point_per_invocation_past_the_blocked_edge() {
        use ThreeNnVariant::*;
        let within = |v, m| three_nn_variant_within(v, m, Some(BUDGET));
        assert_eq!(within(Blocked, 3_527), Blocked);
        assert_eq!(within(Blocked, 3_528), Simple);
        assert_eq!(within(BlockedVec4, 3_480), Simple);
        // No budget (hardware): the preferred kernel whatever M.
        assert_eq!(three_nn_variant_within(Blocked, 1 << 20, None), Blocked);
    }
}
