//! The first shared-MLP layer of a set-abstraction stage, applied to grouped
//! features without materialising the grouped tensor.
//!
//! `group_points` followed by `linear_forward` computes, per column
//! `col = s * K + k` gathering source point `j = nb[b, col]`,
//! `z = W [xyz_j - centre_s; F[:, j]] + b`. With `W = [Wxyz | Wf]` (its first 3
//! and last C columns) that is exactly
//! `z[b, o, col] = Wxyz[o, :] . rel[b, :, col] + H[b, o, j]`, `H = Wf F + b`,
//! where `rel [B, 3, S * K]` is `group_points` without features. Each source
//! point appears in about `S * K / N` groups (SA2 of the paper network: 32), so
//! computing `Wf F` once per source point instead of once per column removes
//! that redundancy; only the 3 relative coordinates are multiplied per column.
//!
//! Backward, for `dz = dy * act'(z)` (the caller applies the ReLU mask):
//! `dWxyz = sum_col dz rel^T`, `dH[b, :, m] = sum of dz over the columns that
//! gathered m` (the inverse index, as `group_points_backward` does), and
//! `(dF, dWf, db)` = the backward of `H = Wf F + b` for `dH`. The math equals
//! the dense formulation up to float summation order; the parameter keeps its
//! `[Cout, 3 + C]` shape.
//!
//! Indices `>= N` are clamped to `N - 1` in the forward pass (as
//! `group_points` does) and skipped by the inverse index in the backward pass.

use bytemuck::{Pod, Zeroable};

use super::compact::{self, Compaction};
use super::inverse_index::{self, InverseIndex};
use super::mlp::{self, LinearGrads};
use super::tensor::{join_columns, split_columns};
use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, AdapterClass, Binding, DType, Gpu, Stream, Tensor};

const OP: &str = "grouped_linear";
const WG: u32 = shaders::GROUPED_LINEAR_WG;
/// vec4s of the kernel's `hu` (64 KiB) and `wu` (3 rows of CH_MAX / 4) uniforms.
const HU_VEC4: usize = 4096;
const WU_VEC4: usize = 768;
/// Output channels per dispatch at most (one chunk's Wxyz fills `wu`).
const CH_MAX: usize = 1024;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    b0: u32,
    batches: u32,
    n: u32,
    cols: u32,
    cout: u32,
    chunks: u32,
    ch: u32,
    chunk: u32,
    relu: u32,
    total: u32,
    q0: u32,
    pq: u32,
}

/// Where the fused kernel gathers H from (identical results).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GroupedLinearVariant {
    /// One batch's chunk of H in a 64 KiB uniform buffer, one dispatch per
    /// batch and chunk: software adapters, where uniform gathers are ~10x
    /// cheaper than storage ones. Needs 64 KiB uniform bindings and N <= 4096.
    UniformH,
    /// H gathered from a storage buffer, one dispatch per chunk: hardware
    /// GPUs (divergent uniform reads serialise there) and the fallback.
    StorageH,
}

/// Whether [`GroupedLinearVariant::UniformH`] can run with `n` source points.
pub fn uniform_h_supported(gpu: &Gpu, n: usize) -> bool {
    (1..=HU_VEC4).contains(&n)
        && gpu.limits.max_uniform_buffer_binding_size as usize >= HU_VEC4 * 16
}

/// The variant for the adapter and `n` source points.
pub fn default_variant(stream: &Stream, n: usize) -> GroupedLinearVariant {
    let gpu = stream.gpu();
    if gpu.info.class == AdapterClass::Software && uniform_h_supported(gpu, n) {
        GroupedLinearVariant::UniformH
    } else {
        GroupedLinearVariant::StorageH
    }
}

/// A `[Cout, 3 + C]` weight split by columns.
#[derive(Clone, Debug)]
pub struct SplitWeight {
    /// `[Cout, 3]`: the columns of the relative coordinates.
    pub xyz: Tensor,
    /// `[Cout, C]`: the columns of the features.
    pub features: Tensor,
}

/// Records the split of `w` `[Cout, 3 + C]` (C >= 1) into `[Cout, 3]` and `[Cout, C]`.
pub fn split_weight(stream: &mut Stream, w: &Tensor) -> Result<SplitWeight> {
    let [cout, cin] = w.dims::<2>(OP, DType::F32)?;
    if cout == 0 || cin <= 3 {
        return Err(shape_error(
            OP,
            format!("weight {:?} must be [Cout > 0, 3 + C] with C > 0", w.shape),
        ));
    }
    let (xyz, features) = split_columns(stream, w, 3)?;
    Ok(SplitWeight { xyz, features })
}

/// Records `[dw_xyz | dw_features]`: `[Cout, 3]` and `[Cout, C]` -> `[Cout, 3 + C]`.
pub fn merge_weight_grads(
    stream: &mut Stream,
    dw_xyz: &Tensor,
    dw_features: &Tensor,
) -> Result<Tensor> {
    let [cout, three] = dw_xyz.dims::<2>(OP, DType::F32)?;
    let [fcout, c] = dw_features.dims::<2>(OP, DType::F32)?;
    if three != 3 || fcout != cout || cout == 0 || c == 0 {
        return Err(shape_error(
            OP,
            format!(
                "weight gradients {:?} and {:?} must be [Cout, 3] and [Cout, C > 0]",
                dw_xyz.shape, dw_features.shape
            ),
        ));
    }
    join_columns(stream, dw_xyz, dw_features, "grouped_linear.dw")
}

/// Shapes of the fused kernel's inputs.
#[derive(Debug, Clone, Copy)]
struct Dims {
    batch: usize,
    n: usize,
    cols: usize,
    cout: usize,
}

fn validate(h: &Tensor, idx: &Tensor, rel: &Tensor, w_xyz: &Tensor) -> Result<Dims> {
    let [batch, cout, n] = h.dims::<3>(OP, DType::F32)?;
    let [ib, s, k] = idx.dims::<3>(OP, DType::U32)?;
    let cols = s * k;
    if batch == 0 || cout == 0 || n == 0 || cols == 0 {
        return Err(shape_error(
            OP,
            format!(
                "empty layer: H is {:?} [B, Cout, N], indices {:?} [B, S, K]",
                h.shape, idx.shape
            ),
        ));
    }
    if ib != batch {
        return Err(shape_error(
            OP,
            format!("indices {:?} and H {:?} differ in B", idx.shape, h.shape),
        ));
    }
    rel.expect(OP, &[batch, 3, cols], DType::F32)?;
    w_xyz.expect(OP, &[cout, 3], DType::F32)?;
    Ok(Dims {
        batch,
        n,
        cols,
        cout,
    })
}

/// The fused kernel on a precomputed `H`: records
/// `y[b, o, col] = act(H[b, o, idx[b, col]] + sum_d w_xyz[o, d] rel[b, d, col])`
/// for `h [B, Cout, N]`, `idx [B, S, K]` u32, `rel [B, 3, S * K]`,
/// `w_xyz [Cout, 3]` -> `[B, Cout, S * K]`. With [`Self::compact`] (a compacted
/// stage, `ops::compact`): the same values at the kept columns only, in the
/// flat `[1, Cout, P]` layout.
#[derive(Clone, Copy)]
pub struct GroupedLinear<'a> {
    h: &'a Tensor,
    idx: &'a Tensor,
    rel: &'a Tensor,
    w_xyz: &'a Tensor,
    relu: bool,
    variant: Option<GroupedLinearVariant>,
    compact: Option<&'a Compaction>,
}

impl<'a> GroupedLinear<'a> {
    /// No activation, the adapter's default variant for H's N, not compacted.
    pub fn new(h: &'a Tensor, idx: &'a Tensor, rel: &'a Tensor, w_xyz: &'a Tensor) -> Self {
        GroupedLinear {
            h,
            idx,
            rel,
            w_xyz,
            relu: false,
            variant: None,
            compact: None,
        }
    }

    /// ReLU on the output when `relu`.
    pub fn relu(self, relu: bool) -> Self {
        GroupedLinear { relu, ..self }
    }

    /// This variant instead of [`default_variant`].
    pub fn variant(self, variant: GroupedLinearVariant) -> Self {
        GroupedLinear {
            variant: Some(variant),
            ..self
        }
    }

    /// The flat layout of this compaction's kept columns.
    pub fn compact(self, compact: &'a Compaction) -> Self {
        GroupedLinear {
            compact: Some(compact),
            ..self
        }
    }

    /// Records the kernel; returns the output.
    pub fn record(&self, stream: &mut Stream) -> Result<Tensor> {
        let n = self.h.shape.get(2).copied().unwrap_or(0);
        let variant = self.variant.unwrap_or_else(|| default_variant(stream, n));
        record(
            stream,
            self.h,
            (self.idx, self.rel),
            self.w_xyz,
            self.relu,
            variant,
            self.compact,
        )
    }
}

/// `grouping` = (`idx`, `rel`): the neighbours' indices and relative coordinates.
fn record(
    stream: &mut Stream,
    h: &Tensor,
    (idx, rel): (&Tensor, &Tensor),
    w_xyz: &Tensor,
    relu: bool,
    variant: GroupedLinearVariant,
    flat: Option<&Compaction>,
) -> Result<Tensor> {
    let d = validate(h, idx, rel, w_xyz)?;
    if let Some(k) = flat {
        let p = &k.plan;
        if p.batch != d.batch || p.groups * p.nsample != d.cols || !d.cols.is_multiple_of(4) {
            return Err(shape_error(
                OP,
                format!(
                    "a compaction of B = {}, S * K = {} does not fit indices {:?} (S * K % 4 == 0)",
                    p.batch,
                    p.groups * p.nsample,
                    idx.shape
                ),
            ));
        }
    }
    let flat_quads = flat.map_or(0, |k| k.plan.columns / 4);
    let gpu = stream.gpu();
    let uniform_h = variant == GroupedLinearVariant::UniformH;
    if uniform_h && !uniform_h_supported(gpu, d.n) {
        return Err(shape_error(
            OP,
            format!(
                "the UniformH variant needs N <= {HU_VEC4} (got {}) and 64 KiB uniform bindings (adapter '{}' has {} bytes)",
                d.n, gpu.info.name, gpu.limits.max_uniform_buffer_binding_size
            ),
        ));
    }
    // Channels per chunk: a multiple of 4 whose Wxyz fits `wu` and, for
    // UniformH, whose H quads of all N points fit `hu`.
    let mut ch = d.cout.div_ceil(4).min(CH_MAX / 4);
    if uniform_h {
        ch = ch.min(HU_VEC4 / d.n);
    }
    let ch = 4 * ch;
    let chunks = d.cout.div_ceil(ch);
    let params = |b0: usize, batches: usize, chunk: usize, total: usize| Params {
        b0: b0 as u32,
        batches: batches as u32,
        n: d.n as u32,
        cols: d.cols as u32,
        cout: d.cout as u32,
        chunks: chunks as u32,
        ch: ch as u32,
        chunk: chunk as u32,
        relu: relu as u32,
        total: total as u32,
        q0: 0,
        pq: flat_quads as u32,
    };
    let pipe = |entry: &str, uniform: bool| {
        gpu.pipeline(
            &shaders::GROUPED_LINEAR,
            entry,
            &[("UNIFORM_H", uniform as u8 as f64)],
        )
    };

    // The layout passes: one invocation per output value (or quad).
    let relayout = |stream: &mut Stream, label, entry, total: usize, buffers: &[Binding<'_>]| {
        let params = params(0, 0, 0, total);
        let kernel = pipe(entry, false)?;
        stream.dispatch(
            label,
            kernel,
            bytemuck::bytes_of(&params),
            buffers,
            grid_1d(total, WG),
        )
    };
    // Wxyz as [chunks, 3, CH], zero past Cout.
    let w_chunks = gpu.output("grouped_linear.w_xyz_chunks", &[chunks, 3, ch], DType::F32)?;
    let buffers = [(12, w_xyz), (13, &w_chunks)];
    relayout(
        stream,
        "grouped_linear.prep_w",
        "prep_w",
        chunks * 3 * ch,
        &buffers,
    )?;
    // H as [B, chunks, N, CH] (point-major channel quads), zero past Cout.
    let ht = gpu.output(
        "grouped_linear.h_quads",
        &[d.batch, chunks, d.n, ch],
        DType::F32,
    )?;
    let total = d.batch * chunks * (ch / 4) * d.n;
    let buffers = [(10, h), (11, &ht)];
    relayout(
        stream,
        "grouped_linear.transpose_h",
        "transpose_h",
        total,
        &buffers,
    )?;

    let out = match flat {
        Some(k) => gpu.output("grouped_linear.y", &[1, d.cout, k.plan.columns], DType::F32)?,
        None => gpu.output("grouped_linear.y", &[d.batch, d.cout, d.cols], DType::F32)?,
    };
    let (entry, per_batch, bindings) = match flat {
        Some(k) => (
            "grouped_linear4_flat",
            0,
            vec![
                (4, idx),
                (5, rel),
                (6, &out),
                (14, &k.cloud_quads),
                (15, &k.flat_from_padded),
            ],
        ),
        None if d.cols.is_multiple_of(4) => (
            "grouped_linear4",
            d.cols / 4,
            vec![(4, idx), (5, rel), (6, &out)],
        ),
        None => (
            "grouped_linear1",
            d.cols,
            vec![(1, idx), (2, rel), (3, &out)],
        ),
    };
    // Invocations and first flat quad of cloud b's dispatch.
    let cloud = |b: usize| match flat {
        Some(k) => {
            let o = &k.plan.cloud_quad_offsets;
            (o[b + 1] - o[b], o[b])
        }
        None => (per_batch, 0),
    };
    let pipeline = pipe(entry, uniform_h)?;
    // Copies first, so that the dispatches share one compute pass.
    let wus = (0..chunks)
        .map(|j| {
            let wu = gpu.uniform_f32("grouped_linear.w_uniform", WU_VEC4);
            stream.copy(&w_chunks, j * 3 * ch, &wu, 0, 3 * ch)?;
            Ok(wu)
        })
        .collect::<Result<Vec<_>>>()?;
    if uniform_h {
        let mut hus = Vec::with_capacity(d.batch * chunks);
        for b in 0..d.batch {
            for j in 0..chunks {
                let hu = gpu.uniform_f32("grouped_linear.h_uniform", HU_VEC4);
                stream.copy(&ht, (b * chunks + j) * d.n * ch, &hu, 0, d.n * ch)?;
                hus.push(hu);
            }
        }
        for b in 0..d.batch {
            let (count, q0) = cloud(b);
            if count == 0 {
                continue;
            }
            for (j, wu) in wus.iter().enumerate() {
                let hu = &hus[b * chunks + j];
                let mut bind = bindings.to_vec();
                bind.extend([(7, &ht), (8, hu), (9, wu)]);
                let p = Params {
                    q0: q0 as u32,
                    ..params(b, 1, j, count)
                };
                stream.dispatch(
                    OP,
                    pipeline.clone(),
                    bytemuck::bytes_of(&p),
                    &bind,
                    grid_1d(count, WG),
                )?;
            }
        }
    } else {
        // The kernel never reads `hu` here, but the layout has the slot.
        let dummy = gpu.uniform_f32("grouped_linear.h_uniform (unused)", HU_VEC4);
        let total = if flat.is_some() {
            flat_quads
        } else {
            d.batch * per_batch
        };
        for (j, wu) in wus.iter().enumerate() {
            let mut bind = bindings.to_vec();
            bind.extend([(7, &ht), (8, &dummy), (9, wu)]);
            stream.dispatch(
                OP,
                pipeline.clone(),
                bytemuck::bytes_of(&params(0, d.batch, j, total)),
                &bind,
                grid_1d(total, WG),
            )?;
        }
    }
    Ok(out)
}

/// A whole grouped layer (SA2's first layer): the source features
/// `features` `[B, C, N]`, the groups `idx` `[B, S, K]` (u32) with their
/// `rel` = `xyz - centre` `[B, 3, S * K]`, the split weight, and the stage's
/// compaction where it runs compacted. [`GroupedLayer::forward`] and
/// [`GroupedLayer::backward`] are the entry points; [`GroupedLinear`] is the
/// kernel on a precomputed `H`.
#[derive(Clone, Copy)]
pub struct GroupedLayer<'a> {
    /// `[B, C, N]` at the source points.
    pub features: &'a Tensor,
    /// `[B, S, K]` neighbour indices (u32).
    pub idx: &'a Tensor,
    /// `[B, 3, S * K]` neighbour positions relative to their centres.
    pub rel: &'a Tensor,
    /// The layer's weight, split into its coordinate and feature columns.
    pub w: &'a SplitWeight,
    /// The compaction of this stage, if it runs compacted.
    pub compact: Option<&'a Compaction>,
}

impl GroupedLayer<'_> {
    /// `act(W [rel; F[idx]] + bias)` `[B, Cout, S * K]` (flat `[1, Cout, P]`
    /// when compacted), with `act` ReLU where `relu`.
    pub fn forward(&self, stream: &mut Stream, bias: &Tensor, relu: bool) -> Result<Tensor> {
        forward(stream, self, bias, relu)
    }

    /// The gradients for `dz` (see the private `backward` for the layouts);
    /// `inverse` = `inverse_index::build(idx, N)`.
    pub fn backward(
        &self,
        stream: &mut Stream,
        inverse: &InverseIndex,
        dz: &Tensor,
        need_dx: bool,
    ) -> Result<LinearGrads> {
        backward(stream, self, inverse, dz, need_dx)
    }
}

/// Records the whole layer: `H = w.features F + bias` at the source points,
/// then [`GroupedLinear`]. `features [B, C, N]`, `idx [B, S, K]`,
/// `rel [B, 3, S * K]` -> `[B, Cout, S * K]`.
/// With `compact`, the output is flat `[1, Cout, P]` (see [`GroupedLinear::compact`]).
fn forward(stream: &mut Stream, layer: &GroupedLayer, bias: &Tensor, relu: bool) -> Result<Tensor> {
    let GroupedLayer {
        features,
        idx,
        rel,
        w,
        compact,
    } = *layer;
    let h = mlp::Linear::new(features, &w.features)
        .bias(bias)
        .forward(stream)?;
    let kernel = GroupedLinear::new(&h, idx, rel, &w.xyz).relu(relu);
    match compact {
        Some(k) => kernel.compact(k).record(stream),
        None => kernel.record(stream),
    }
}

/// Records the gradients of [`forward`] for `dz` `[B, Cout, S * K]`, the
/// gradient w.r.t. the pre-activation (`dy * (y > 0)` after a ReLU).
/// `inverse` = `inverse_index::build(idx, N)`. Returns `dx` = dF `[B, C, N]`
/// (a dummy without `need_dx`), `dw` `[Cout, 3 + C]` and `db` `[Cout]`.
///
/// With `compact`, `dz` is the flat `[1, Cout, P]` of [`GroupedLinear::compact`]
/// (the index and `rel` stay padded).
fn backward(
    stream: &mut Stream,
    layer: &GroupedLayer,
    inverse: &InverseIndex,
    dz: &Tensor,
    need_dx: bool,
) -> Result<LinearGrads> {
    let GroupedLayer {
        features,
        rel,
        w,
        compact,
        ..
    } = *layer;
    let [b, _, n] = features.dims::<3>(OP, DType::F32)?;
    let [cout, _] = w.features.dims::<2>(OP, DType::F32)?;
    let [_, _, cols] = rel.dims::<3>(OP, DType::F32)?;
    match compact {
        Some(k) => dz.expect(OP, &[1, cout, k.plan.columns], DType::F32)?,
        None => dz.expect(OP, &[b, cout, cols], DType::F32)?,
    }
    if inverse.batch != b || inverse.targets != n || inverse.entries_per_batch != cols {
        return Err(shape_error(
            OP,
            format!(
                "inverse index of [{}, {}] entries over {} targets does not match B = {b}, S * K = {cols}, N = {n}",
                inverse.batch, inverse.entries_per_batch, inverse.targets
            ),
        ));
    }
    // dWxyz = dz rel^T: the dW of a [Cout, 3] layer on rel (its db, the same
    // sum as below, is dropped).
    let (g_xyz, dh) = match compact {
        Some(k) => {
            let rel = compact::gather_columns_with(stream, rel, &k.flat_from_padded, true)?;
            let g = mlp::Linear::new(&rel, &w.xyz).backward(stream, dz, dz, mlp::Dx::Skip)?;
            let map = &k.padded_from_flat;
            (
                g,
                inverse_index::gather_sum_compacted(stream, dz, inverse, map)?,
            )
        }
        None => (
            mlp::Linear::new(rel, &w.xyz).backward(stream, dz, dz, mlp::Dx::Skip)?,
            inverse_index::gather_sum(stream, dz, 0, cout, inverse, None, 1)?,
        ),
    };
    let g = mlp::Linear::new(features, &w.features).backward(
        stream,
        &dh,
        &dh,
        mlp::Dx::plain_if(need_dx),
    )?;
    let dw = merge_weight_grads(stream, &g_xyz.dw, &g.dw)?;
    Ok(LinearGrads {
        dx: g.dx,
        dw,
        db: g.db,
    })
}

pub mod cpu {
    //! CPU twins, same semantics and (the fused kernel) summation order.

    use crate::ops::{inverse_index, mlp, tensor};

    /// The shapes of a grouped layer: `batch` clouds of `n` points, `cols` grouped
    /// columns (S * K) each, `cout` output channels. The feature channels C follow
    /// from W `[cout, 3 + C]`.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct GroupedDims {
        /// Clouds.
        pub batch: usize,
        /// Source points per cloud.
        pub n: usize,
        /// Grouped columns per cloud (S * K).
        pub cols: usize,
        /// Output channels.
        pub cout: usize,
    }

    impl GroupedDims {
        /// C of W `[cout, 3 + C]`.
        fn feature_channels(&self, w: &[f32]) -> usize {
            assert!(self.cout > 0 && w.len().is_multiple_of(self.cout) && w.len() >= 3 * self.cout);
            w.len() / self.cout - 3
        }

        /// The dims of a linear layer of `cin` inputs over `p` columns per cloud.
        fn linear(&self, cin: usize, p: usize) -> mlp::cpu::LinearDims {
            mlp::cpu::LinearDims::new(self.batch, cin, self.cout, p)
        }
    }

    /// CPU twin of `grouped_linear`: `h [B, Cout, N]`, `idx [B, cols]`,
    /// `rel [B, 3, cols]`, `w_xyz [Cout, 3]` -> `[B, Cout, cols]`, each value
    /// `act(((h + wx rx) + wy ry) + wz rz)` in f32.
    pub fn grouped_linear(
        h: &[f32],
        idx: &[u32],
        rel: &[f32],
        w_xyz: &[f32],
        dims: GroupedDims,
        relu: bool,
    ) -> Vec<f32> {
        let (batch, n, cols, cout) = (dims.batch, dims.n, dims.cols, dims.cout);
        assert_eq!(h.len(), batch * cout * n);
        assert_eq!(idx.len(), batch * cols);
        assert_eq!(rel.len(), batch * 3 * cols);
        assert_eq!(w_xyz.len(), cout * 3);
        let mut y = vec![0f32; batch * cout * cols];
        for b in 0..batch {
            let r = &rel[b * 3 * cols..][..3 * cols];
            for o in 0..cout {
                let w = &w_xyz[3 * o..3 * o + 3];
                let hrow = &h[(b * cout + o) * n..][..n];
                let yrow = &mut y[(b * cout + o) * cols..][..cols];
                for (col, out) in yrow.iter_mut().enumerate() {
                    let j = (idx[b * cols + col] as usize).min(n - 1);
                    let z =
                        hrow[j] + w[0] * r[col] + w[1] * r[cols + col] + w[2] * r[2 * cols + col];
                    *out = if relu { z.max(0.0) } else { z };
                }
            }
        }
        y
    }

    /// CPU twin of `split_weight`: `[Cout, 3 + C]` -> (`[Cout, 3]`, `[Cout, C]`).
    pub fn split_weight(w: &[f32], cout: usize, c: usize) -> (Vec<f32>, Vec<f32>) {
        let mut xyz = vec![0f32; cout * 3];
        let mut f = vec![0f32; cout * c];
        tensor::cpu::copy_channels(w, 0, &mut xyz, 0, 3, cout, 1);
        tensor::cpu::copy_channels(w, 3, &mut f, 0, c, cout, 1);
        (xyz, f)
    }

    /// CPU twin of `merge_weight_grads`.
    pub fn merge_weight_grads(dw_xyz: &[f32], dw_f: &[f32], cout: usize, c: usize) -> Vec<f32> {
        let mut dw = vec![0f32; cout * (3 + c)];
        tensor::cpu::copy_channels(dw_xyz, 0, &mut dw, 0, 3, cout, 1);
        tensor::cpu::copy_channels(dw_f, 0, &mut dw, 3, c, cout, 1);
        dw
    }

    /// CPU twin of `forward`: `features [B, C, N]`, `w [Cout, 3 + C]`.
    pub fn forward(
        features: &[f32],
        idx: &[u32],
        rel: &[f32],
        w: &[f32],
        bias: &[f32],
        dims: GroupedDims,
        relu: bool,
    ) -> Vec<f32> {
        let GroupedDims { n, cout, .. } = dims;
        let c = dims.feature_channels(w);
        let (w_xyz, w_f) = split_weight(w, cout, c);
        let h = mlp::cpu::linear_forward(features, &w_f, bias, dims.linear(c, n), false);
        grouped_linear(&h, idx, rel, &w_xyz, dims, relu)
    }

    /// CPU twin of `backward`: (dF `[B, C, N]`, dW `[Cout, 3 + C]`, db `[Cout]`).
    pub fn backward(
        features: &[f32],
        idx: &[u32],
        rel: &[f32],
        w: &[f32],
        dz: &[f32],
        dims: GroupedDims,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let (batch, n, cols, cout) = (dims.batch, dims.n, dims.cols, dims.cout);
        let c = dims.feature_channels(w);
        let (w_xyz, w_f) = split_weight(w, cout, c);
        let (_, dw_xyz, _) =
            mlp::cpu::linear_backward(rel, &w_xyz, dz, dz, dims.linear(3, cols), false);
        let inv = inverse_index::cpu::build(idx, batch, cols, n);
        let dh = inverse_index::cpu::gather_sum(dz, 0, cout, &inv, None, 1);
        let (df, dw_f, db) =
            mlp::cpu::linear_backward(features, &w_f, &dh, &dh, dims.linear(c, n), false);
        (df, merge_weight_grads(&dw_xyz, &dw_f, cout, c), db)
    }
}
