//! A shared-MLP layer followed by max-pooling over the neighbours of each
//! group, `F = max_k act(W X + b)`: the last layer of every set abstraction.
//!
//! Forward (sparse variant): `mlp_max_pool` in shaders/mlp.wgsl computes the
//! layer group by group and keeps only the running maximum, so the
//! `[B, Cout, S*K]` output is never stored (on lavapipe those stores are
//! 35-50% of the layer) nor read again by `pool::max_pool`; the values are
//! bit-identical to the unfused pair.
//!
//! Backward: only the arg-max neighbour of each (sample, channel, group)
//! gets gradient, so the dense backward (`pool::max_pool_backward` then
//! `mlp::linear_backward`) spends K-1 of every K multiply-adds on zeros. The
//! sparse kernels (shaders/pooled_linear.wgsl) do `Cout * Cin` per group
//! instead of `K * Cout * Cin`; the results are the same gradients up to
//! float summation order. See the shader for the layout.

use bytemuck::{Pod, Zeroable};

use super::mlp::{self, LinearGrads};
use super::pool;
use crate::error::{shape_error, Result};
use crate::gpu::{shaders, AdapterClass, DType, Stream, Tensor};

const OP: &str = "pooled_linear_backward";

/// Workgroup-memory floats per lane for one input-channel block (`PER` in the shader).
const PER: usize = 512;
/// Lanes per workgroup (`WG` in the shader).
const WG: usize = 8;

/// Kernel variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PooledVariant {
    /// The sparse kernels (backward) and the fused forward: `K % 4 == 0`,
    /// `K <= 512`; the fused forward also needs the RegisterBlocked MLP
    /// kernels (subgroups).
    Sparse,
    /// `pool::max_pool_backward` + `mlp::linear_backward` on the full layer output.
    Dense,
}

/// Whether [`PooledVariant::Sparse`] can run these shapes on this adapter.
pub fn sparse_supported(stream: &Stream, nsample: usize) -> bool {
    let gpu = stream.gpu();
    gpu.limits.max_compute_workgroup_storage_size as usize >= WG * PER * 4
        && nsample.is_multiple_of(4)
        && (4..=PER).contains(&nsample)
}

/// Sparse on software adapters, where its first (single-kernel) version
/// measured 1.3-4.7x faster than the dense pair at the paper's shapes and the
/// current two kernels 1.1-1.34x faster again (`mechknow bench --filter
/// pooled`); dense on
/// hardware GPUs (unmeasured), whose tiled GEMMs do not mind the zeros and
/// whose occupancy would suffer from 16 KiB of workgroup memory per 8 lanes.
pub fn default_variant(stream: &Stream, nsample: usize) -> PooledVariant {
    if stream.gpu().info.class == AdapterClass::Software && sparse_supported(stream, nsample) {
        PooledVariant::Sparse
    } else {
        PooledVariant::Dense
    }
}

/// Whether the sparse variant's fused forward can run: the RegisterBlocked
/// MLP kernels and `Cin <= 2048` (8 rows of W per 64 KiB uniform block).
pub fn fused_forward_supported(stream: &Stream, nsample: usize, cin: usize) -> bool {
    sparse_supported(stream, nsample)
        && mlp::register_blocked_supported(stream.gpu())
        && cin <= 2048
}

/// Whether the default forward fuses a layer with `groups` groups per cloud.
/// The fused kernel runs one lane per group, so a `group_all` stage (one
/// group of all points per cloud) leaves it a lane per cloud looping over
/// every point: the paper's SA3 (32 groups of 256) measured 3x slower fused
/// than the dense pair (538 vs 176 ms per batch of 32, lavapipe).
pub fn fuses_groups(groups: usize) -> bool {
    groups > 1
}

/// Output of [`pooled_linear_forward`].
pub struct PooledForward {
    /// `[B, Cout, S]` and the arg-max `k` of each (u32).
    pub pooled: Tensor,
    pub argmax: Tensor,
    /// The full layer output `[B, Cout, S*K]`: only the dense variant
    /// computes it (its backward reads it).
    pub y: Option<Tensor>,
}

/// `F = max_k act(W X + b)` for X `[B, Cin, S*K]` with K = `nsample`, with
/// the adapter's default variant (see [`default_variant`]); where the fused
/// kernel cannot run, the dense forward, whose output either backward accepts.
pub fn pooled_linear_forward(
    stream: &mut Stream,
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    nsample: usize,
    relu: bool,
) -> Result<PooledForward> {
    let (batch, cin, cols) = match x.shape[..] {
        [b, cin, cols] => (b, cin, cols),
        _ => (0, 0, 0),
    };
    let groups = cols / nsample.max(1);
    let variant = match default_variant(stream, nsample) {
        PooledVariant::Sparse
            if batch > 0
                && fuses_groups(groups)
                && fused_forward_supported(stream, nsample, cin) =>
        {
            PooledVariant::Sparse
        }
        _ => PooledVariant::Dense,
    };
    pooled_linear_forward_with(stream, x, w, b, nsample, relu, variant)
}

pub fn pooled_linear_forward_with(
    stream: &mut Stream,
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    nsample: usize,
    relu: bool,
    variant: PooledVariant,
) -> Result<PooledForward> {
    const OP_FWD: &str = "pooled_linear_forward";
    let [_, cin, cols] = x.dims::<3>(OP_FWD, DType::F32)?;
    let [cout, wcin] = w.dims::<2>(OP_FWD, DType::F32)?;
    if wcin != cin || b.shape != [cout] {
        return Err(shape_error(
            OP_FWD,
            format!(
                "X {:?} [B, Cin, S*K] needs W [Cout, Cin] and bias [Cout]; got W {:?}, bias {:?}",
                x.shape, w.shape, b.shape
            ),
        ));
    }
    if nsample == 0 || !cols.is_multiple_of(nsample) {
        return Err(shape_error(
            OP_FWD,
            format!(
                "X {:?} must have S * K columns with K = {nsample} >= 1",
                x.shape
            ),
        ));
    }
    match variant {
        PooledVariant::Dense => {
            let y = mlp::linear_forward(stream, x, w, b, relu)?;
            let (pooled, argmax) = pool::max_pool(stream, &y, nsample)?;
            Ok(PooledForward {
                pooled,
                argmax,
                y: Some(y),
            })
        }
        PooledVariant::Sparse => {
            if !fused_forward_supported(stream, nsample, cin) {
                return Err(shape_error(
                    OP_FWD,
                    format!(
                        "the fused kernel needs the RegisterBlocked MLP kernels, K % 4 == 0, K <= {PER} and Cin <= 2048; adapter '{}', K = {nsample}, Cin = {cin}",
                        stream.gpu().info.name
                    ),
                ));
            }
            let (pooled, argmax) = mlp::linear_max_pool(stream, x, w, b, relu, nsample)?;
            Ok(PooledForward {
                pooled,
                argmax,
                y: None,
            })
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    groups: u32,
    s: u32,
    cin: u32,
    cout: u32,
    flags: u32,
    k: u32,
    ib: u32,
    steps: u32,
}

/// The layer and its pooling, as recorded by the forward pass.
pub struct PooledLayer<'a> {
    /// Layer input `[B, Cin, S * K]`.
    pub x: &'a Tensor,
    /// `[Cout, Cin]`.
    pub w: &'a Tensor,
    /// Layer output `[B, Cout, S * K]`: needed by the dense variant only.
    pub y: Option<&'a Tensor>,
    /// Pooled output `[B, Cout, S]` and its arg-max (`k`, u32).
    pub pooled: &'a Tensor,
    pub argmax: &'a Tensor,
    pub nsample: usize,
    pub relu: bool,
}

/// Gradients of the layer for `grad_pooled` `[B, Cout, S]`, the gradient of
/// the pooled output. Without `need_dx`, `dx` is a dummy (1 element dense,
/// 4 sparse).
pub fn pooled_linear_backward(
    stream: &mut Stream,
    layer: &PooledLayer,
    grad_pooled: &Tensor,
    need_dx: bool,
) -> Result<LinearGrads> {
    let variant = default_variant(stream, layer.nsample);
    pooled_linear_backward_with(stream, layer, grad_pooled, need_dx, variant)
}

pub fn pooled_linear_backward_with(
    stream: &mut Stream,
    layer: &PooledLayer,
    grad_pooled: &Tensor,
    need_dx: bool,
    variant: PooledVariant,
) -> Result<LinearGrads> {
    let dx = if need_dx { Dx::Plain } else { Dx::Skip };
    backward(stream, layer, grad_pooled, dx, variant)
}

/// [`pooled_linear_backward_with`] whose dX leaves multiplied by
/// `(dx_mask > 0)`, with `dx_mask` `[B, Cin, S*K]` the ReLU output of the
/// layer below (the layer's input X, in a network): that layer's backward
/// then takes the result as a ready dZ and reads no mask, bit-identical to
/// masking on load (see `mlp::linear_backward_masking_dx`).
pub fn pooled_linear_backward_masking_dx(
    stream: &mut Stream,
    layer: &PooledLayer,
    grad_pooled: &Tensor,
    dx_mask: &Tensor,
    variant: PooledVariant,
) -> Result<LinearGrads> {
    backward(stream, layer, grad_pooled, Dx::Masked(dx_mask), variant)
}

/// Which input gradient a backward pass computes.
#[derive(Clone, Copy)]
enum Dx<'a> {
    /// None: a dummy.
    Skip,
    Plain,
    /// Multiplied by `(mask > 0)` as it is stored.
    Masked(&'a Tensor),
}

fn backward(
    stream: &mut Stream,
    layer: &PooledLayer,
    grad_pooled: &Tensor,
    dx: Dx,
    variant: PooledVariant,
) -> Result<LinearGrads> {
    let k = layer.nsample;
    if k == 0 {
        return Err(shape_error(OP, "nsample must be at least 1"));
    }
    let [b, cin, cols] = layer.x.dims::<3>(OP, DType::F32)?;
    let [cout, wcin] = layer.w.dims::<2>(OP, DType::F32)?;
    if wcin != cin || b == 0 || cin == 0 || cout == 0 || cols == 0 || !cols.is_multiple_of(k) {
        return Err(shape_error(
            OP,
            format!(
                "X must be [B, Cin, S*K] with K = {k} and W [Cout, Cin]; got X {:?}, W {:?}",
                layer.x.shape, layer.w.shape
            ),
        ));
    }
    let s = cols / k;
    if let Some(y) = layer.y {
        y.expect(OP, &[b, cout, cols], DType::F32)?;
    }
    if let Dx::Masked(m) = dx {
        m.expect(OP, &[b, cin, cols], DType::F32)?;
    }
    layer.pooled.expect(OP, &[b, cout, s], DType::F32)?;
    layer.argmax.expect(OP, &[b, cout, s], DType::U32)?;
    grad_pooled.expect(OP, &[b, cout, s], DType::F32)?;
    if layer.x.len().max(b * cout * cols) > u32::MAX as usize {
        return Err(shape_error(OP, "tensors of more than 2^32 elements"));
    }
    match variant {
        PooledVariant::Dense => {
            let y = layer.y.ok_or_else(|| {
                shape_error(OP, "the dense variant needs the layer output (a sparse-variant forward does not keep it)")
            })?;
            let dy = pool::max_pool_backward(stream, grad_pooled, layer.argmax, k)?;
            let (x, w, relu) = (layer.x, layer.w, layer.relu);
            let mlp_variant = mlp::default_variant(stream);
            match dx {
                Dx::Masked(m) => mlp::linear_backward_masking_dx(
                    stream,
                    x,
                    w,
                    y,
                    &dy,
                    relu,
                    (m, 1.0),
                    mlp_variant,
                ),
                _ => {
                    let need_dx = matches!(dx, Dx::Plain);
                    mlp::linear_backward_with(stream, x, w, y, &dy, relu, need_dx, mlp_variant)
                }
            }
        }
        PooledVariant::Sparse => {
            if !sparse_supported(stream, k) {
                return Err(shape_error(
                    OP,
                    format!(
                        "the sparse kernels need 16 KiB of workgroup memory and K % 4 == 0, K <= {PER}; adapter '{}', K = {k}",
                        stream.gpu().info.name
                    ),
                ));
            }
            sparse(stream, layer, grad_pooled, dx, [b, cin, cout, s])
        }
    }
}

/// The sparse kernels: dW/db partials per split of groups, then dX (when
/// needed) per group and block of input channels.
fn sparse(
    stream: &mut Stream,
    layer: &PooledLayer,
    grad_pooled: &Tensor,
    dx: Dx,
    [b, cin, cout, s]: [usize; 4],
) -> Result<LinearGrads> {
    let need_dx = !matches!(dx, Dx::Skip);
    let gpu = stream.gpu();
    let groups = b * s;
    // About 64 splits: workgroups enough for every core (x Cout/8 x Cin/32),
    // and a partial buffer of only 64 rows to reduce.
    let steps = groups.div_ceil(64).max(16);
    let splits = groups.div_ceil(steps);
    let part = gpu.output(
        "pooled_linear.partials",
        &[splits, cout, cin + 1],
        DType::F32,
    )?;
    let k = layer.nsample;
    // dX by the vec4 kernel (2.3x faster at sa2.2 on lavapipe) where its
    // block rows can be whole vec4s and W fits one uniform block, else by
    // the scalar one; `ib` = input channels per lane.
    let ib4 = cin.div_ceil(4).min(PER / k / 4) * 4;
    let wu = if need_dx && ib4 > 0 {
        mlp::weights_uniform(stream, layer.w)?
    } else {
        None
    };
    let ib = if wu.is_some() { ib4 } else { cin.min(PER / k) };
    let params = Params {
        groups: groups as u32,
        s: s as u32,
        cin: cin as u32,
        cout: cout as u32,
        flags: layer.relu as u32,
        k: k as u32,
        ib: ib as u32,
        steps: steps as u32,
    };
    let pipeline = gpu.pipeline(&shaders::POOLED_LINEAR, "pooled_linear_dw", &[])?;
    stream.dispatch(
        OP,
        pipeline,
        bytemuck::bytes_of(&params),
        &[
            (1, layer.x),
            (3, layer.pooled),
            (4, layer.argmax),
            (5, grad_pooled),
            (7, &part),
        ],
        [
            splits as u32,
            cout.div_ceil(8) as u32,
            cin.div_ceil(32) as u32,
        ],
    )?;
    let dx = if need_dx {
        let out = gpu.output("pooled_linear.dx", &[b, cin, s * k], DType::F32)?;
        let (entry, w) = match &wu {
            Some(wu) => ("pooled_linear_dx4", (8, wu)),
            None => ("pooled_linear_dx", (2, layer.w)),
        };
        let (out_mask, omask) = match dx {
            Dx::Masked(m) => (1.0, m),
            // Never read: any buffer of at least a vec4 fills the binding.
            _ => (0.0, layer.x),
        };
        let pipeline = gpu.pipeline(&shaders::POOLED_LINEAR, entry, &[("OUT_MASK", out_mask)])?;
        stream.dispatch(
            OP,
            pipeline,
            bytemuck::bytes_of(&params),
            &[
                w,
                (3, layer.pooled),
                (4, layer.argmax),
                (5, grad_pooled),
                (6, &out),
                (9, omask),
            ],
            [groups.div_ceil(WG) as u32, cin.div_ceil(ib) as u32, 1],
        )?;
        out
    } else {
        // One vec4, never written; returned as the dummy.
        gpu.zeros("pooled_linear.dx (not needed)", &[4], DType::F32)?
    };
    let (dw, db) = mlp::reduce_weight_partials(stream, &part, splits, cout, cin)?;
    Ok(LinearGrads { dx, dw, db })
}

pub mod cpu {
    //! CPU twins of the fused forward and the sparse backward, same semantics.

    /// `(pooled, argmax)`, `[B, Cout, S]` each, of `max_k act(W X + b)` for
    /// X `[B, Cin, S*K]`: the layer's twin then the pool's (ties: first k).
    #[allow(clippy::too_many_arguments)]
    pub fn pooled_linear_forward(
        x: &[f32],
        w: &[f32],
        bias: &[f32],
        batch: usize,
        cin: usize,
        cout: usize,
        s: usize,
        k: usize,
        relu: bool,
    ) -> (Vec<f32>, Vec<u32>) {
        let y = crate::ops::mlp::cpu::linear_forward(x, w, bias, batch, cin, cout, s * k, relu);
        crate::ops::pool::cpu::max_pool(&y, k)
    }

    /// `(dx [B, Cin, S*K], dw [Cout, Cin], db [Cout])` of `F = max_k act(W X + b)`
    /// from the pooled output `pooled`, its arg-max and `grad` (all `[B, Cout, S]`):
    /// dz = grad * (pooled > 0 under ReLU); dX sums over o ascending in f32
    /// (like the kernel), dW and db in f64.
    #[allow(clippy::too_many_arguments)]
    pub fn pooled_linear_backward(
        x: &[f32],
        w: &[f32],
        pooled: &[f32],
        argmax: &[u32],
        grad: &[f32],
        batch: usize,
        cin: usize,
        cout: usize,
        s: usize,
        k: usize,
        relu: bool,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let cols = s * k;
        assert_eq!(x.len(), batch * cin * cols);
        assert_eq!(w.len(), cout * cin);
        for t in [pooled.len(), argmax.len(), grad.len()] {
            assert_eq!(t, batch * cout * s);
        }
        let mut dx = vec![0f32; batch * cin * cols];
        let mut dw = vec![0f64; cout * cin];
        let mut db = vec![0f64; cout];
        for b in 0..batch {
            for q in 0..s {
                for o in 0..cout {
                    let idx = (b * cout + o) * s + q;
                    let a = (argmax[idx] as usize).min(k - 1);
                    let dz = if relu && pooled[idx] <= 0.0 {
                        0.0
                    } else {
                        grad[idx]
                    };
                    db[o] += dz as f64;
                    let col = q * k + a;
                    for i in 0..cin {
                        let e = (b * cin + i) * cols + col;
                        dw[o * cin + i] += dz as f64 * x[e] as f64;
                        dx[e] += w[o * cin + i] * dz;
                    }
                }
            }
        }
        (
            dx,
            dw.into_iter().map(|v| v as f32).collect(),
            db.into_iter().map(|v| v as f32).collect(),
        )
    }
}
