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
//! `mlp::Linear::backward`) spends K-1 of every K multiply-adds on zeros. The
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
/// Lanes per workgroup.
const WG: usize = shaders::POOLED_LINEAR_WG as usize;

/// Kernel variants.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PooledVariant {
    /// The sparse kernels (backward) and the fused forward: `K % 4 == 0`,
    /// `K <= 512`; the fused forward also needs the RegisterBlocked MLP
    /// kernels (subgroups).
    Sparse,
    /// `pool::max_pool_backward` + `mlp::Linear::backward` on the full layer output.
    Dense,
}

/// Whether [`PooledVariant::Sparse`] can run these shapes on this adapter.
pub fn sparse_supported(stream: &Stream, nsample: usize) -> bool {
    let gpu = stream.gpu();
    gpu.limits.max_compute_workgroup_storage_size as usize >= WG * PER * 4 && sparse_shape(nsample)
}

/// Whether groups of `nsample` columns suit the sparse kernels and the fused
/// forward (`K % 4 == 0`, `4 <= K <= 512`), whatever the adapter.
pub fn sparse_shape(nsample: usize) -> bool {
    nsample.is_multiple_of(4) && (4..=PER).contains(&nsample)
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

/// Output of [`PooledLinear::forward`].
pub struct PooledForward {
    /// `[B, Cout, S]` and the arg-max `k` of each (u32).
    pub pooled: Tensor,
    /// `[B, Cout, S]` u32.
    pub argmax: Tensor,
    /// The full layer output `[B, Cout, S*K]`: only the dense variant
    /// computes it (its backward reads it).
    pub y: Option<Tensor>,
}

/// One pooled layer `F = max_k act(W X + b)` over groups of K columns of X
/// `[B, Cin, S*K]` (W `[Cout, Cin]`, b `[Cout]`): the one entry point of the
/// pooled kernels' forward; the backward is [`PooledLayer::backward`].
///
/// ```ignore
/// let out = PooledLinear::new(&x, &w, &b).relu(true).forward(&mut stream, k)?;
/// ```
#[derive(Clone, Copy)]
pub struct PooledLinear<'a> {
    x: &'a Tensor,
    w: &'a Tensor,
    b: &'a Tensor,
    relu: bool,
    variant: Option<PooledVariant>,
}

impl<'a> PooledLinear<'a> {
    /// No activation, the default variant.
    pub fn new(x: &'a Tensor, w: &'a Tensor, b: &'a Tensor) -> Self {
        PooledLinear {
            x,
            w,
            b,
            relu: false,
            variant: None,
        }
    }

    /// ReLU before the pool when `on`.
    pub fn relu(mut self, on: bool) -> Self {
        self.relu = on;
        self
    }

    /// The kernels to use; without it, the adapter's default (see
    /// [`default_variant`]), and the dense forward where the fused kernel
    /// cannot run (its output either backward accepts).
    pub fn variant(mut self, variant: PooledVariant) -> Self {
        self.variant = Some(variant);
        self
    }

    /// Groups of `nsample` (K) consecutive columns: pooled and arg-max
    /// `[B, Cout, S]`, and the full output where the dense variant ran.
    pub fn forward(&self, stream: &mut Stream, nsample: usize) -> Result<PooledForward> {
        match self.variant {
            Some(variant) => self.forward_with(stream, nsample, variant),
            None => self.default_forward(stream, nsample),
        }
    }

    /// A compacted stage: X `[1, Cin, P]` whose `ranges` tile P -> (pooled,
    /// arg-max) `[1, Cout, G]` (arg-max `k` within each group's range). The
    /// fused kernel only (see [`compact_supported`]).
    pub fn forward_ranges(
        &self,
        stream: &mut Stream,
        ranges: &[GroupRange],
        total_groups: usize,
    ) -> Result<(Tensor, Tensor)> {
        let (x, w, b, relu) = (self.x, self.w, self.b, self.relu);
        let cin = x.shape.get(1).copied().unwrap_or(0);
        if let Some(r) = ranges
            .iter()
            .find(|r| !compact_supported(stream, r.nsample, cin))
        {
            return Err(shape_error(
                "pooled_linear_forward",
                format!(
                    "a compacted stage needs the fused and sparse kernels for K = {} and Cin = {cin} on adapter '{}'",
                    r.nsample,
                    stream.gpu().info.name
                ),
            ));
        }
        mlp::linear_max_pool_ranges(stream, x, w, b, relu, ranges, total_groups)
    }

    /// [`PooledLinear::forward`] with the adapter's default variant.
    fn default_forward(&self, stream: &mut Stream, nsample: usize) -> Result<PooledForward> {
        let (batch, cin, cols) = match self.x.shape[..] {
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
        self.forward_with(stream, nsample, variant)
    }

    fn forward_with(
        &self,
        stream: &mut Stream,
        nsample: usize,
        variant: PooledVariant,
    ) -> Result<PooledForward> {
        const OP_FWD: &str = "pooled_linear_forward";
        let (x, w, b, relu) = (self.x, self.w, self.b, self.relu);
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
                let y = mlp::Linear::new(x, w).bias(b).relu(relu).forward(stream)?;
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
    col0: u32,
    stride: u32,
    g0: u32,
    gstride: u32,
    split0: u32,
    _pad: [u32; 3],
}

/// Defined beside the `mlp` kernels that also read it.
pub use super::mlp::GroupRange;

/// Whether a compacted stage's pooled layer (fused forward, sparse backward)
/// can run groups of `nsample` columns and `cin` input channels here.
pub fn compact_supported(stream: &Stream, nsample: usize, cin: usize) -> bool {
    fused_forward_supported(stream, nsample, cin)
}

/// The backward of [`PooledLinear::forward_ranges`] by the sparse kernels:
/// `layer.x` `[1, Cin, P]`, `layer.pooled` / `argmax` / `grad_pooled`
/// `[1, Cout, G]` (`layer.nsample` and `layer.y` unused). dX `[1, Cin, P]`
/// leaves multiplied by `(dx_mask > 0)` when given; dW and db sum over all
/// ranges (one reduction).
fn backward_ranges(
    stream: &mut Stream,
    layer: &PooledLayer,
    grad_pooled: &Tensor,
    ranges: &[GroupRange],
    dx_mask: Option<&Tensor>,
    need_dx: bool,
) -> Result<LinearGrads> {
    let [_, cin, cols] = layer.x.dims::<3>(OP, DType::F32)?;
    let [cout, wcin] = layer.w.dims::<2>(OP, DType::F32)?;
    let total_groups = layer.pooled.shape.get(2).copied().unwrap_or(0);
    mlp::check_ranges(OP, layer.x.shape[0], cols, ranges, total_groups)?;
    if wcin != cin || cin == 0 || cout == 0 {
        return Err(shape_error(
            OP,
            format!(
                "X {:?} needs W [Cout, Cin]; got {:?}",
                layer.x.shape, layer.w.shape
            ),
        ));
    }
    for t in [layer.pooled, grad_pooled] {
        t.expect(OP, &[1, cout, total_groups], DType::F32)?;
    }
    layer
        .argmax
        .expect(OP, &[1, cout, total_groups], DType::U32)?;
    if let Some(m) = dx_mask {
        m.expect(OP, &[1, cin, cols], DType::F32)?;
    }
    if let Some(r) = ranges.iter().find(|r| !sparse_supported(stream, r.nsample)) {
        return Err(shape_error(
            OP,
            format!("the sparse kernels cannot run K = {} here", r.nsample),
        ));
    }
    if (cin * cols).max(cout * total_groups) > u32::MAX as usize {
        return Err(shape_error(OP, "tensors of more than 2^32 elements"));
    }
    let dx = match (dx_mask, need_dx) {
        (Some(m), _) => Dx::Masked(m),
        (None, true) => Dx::Plain,
        (None, false) => Dx::Skip,
    };
    let blocks: Vec<RangeDims> = ranges
        .iter()
        .filter(|r| r.groups > 0)
        .map(|r| RangeDims {
            batch: 1,
            s: r.groups,
            k: r.nsample,
            col0: r.col0,
            stride: cols,
            g0: r.g0,
            gstride: total_groups,
        })
        .collect();
    sparse(stream, layer, grad_pooled, dx, &blocks)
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
    /// `[B, Cout, S]` u32.
    pub argmax: &'a Tensor,
    /// Columns per group (K).
    pub nsample: usize,
    /// Whether the forward applied ReLU.
    pub relu: bool,
}

impl PooledLayer<'_> {
    /// Gradients of the layer for `grad_pooled` `[B, Cout, S]`, the gradient
    /// of the pooled output, by `variant` (the adapter's default where
    /// `None`). [`mlp::Dx::Skip`] leaves a dummy `dx` (1 element dense, 4
    /// sparse); [`mlp::Dx::Masked`] (scale 1 only) multiplies dX by
    /// `(mask > 0)`, with the mask `[B, Cin, S*K]` the ReLU output of the
    /// layer below (the layer's input X, in a network): that layer's
    /// backward then takes the result as a ready dZ and reads no mask,
    /// bit-identical to masking on load.
    pub fn backward(
        &self,
        stream: &mut Stream,
        grad_pooled: &Tensor,
        dx: mlp::Dx,
        variant: Option<PooledVariant>,
    ) -> Result<LinearGrads> {
        let variant = variant.unwrap_or_else(|| default_variant(stream, self.nsample));
        backward(stream, self, grad_pooled, pooled_dx(dx)?, variant)
    }

    /// The backward of [`PooledLinear::forward_ranges`] by the sparse kernels.
    pub fn backward_ranges(
        &self,
        stream: &mut Stream,
        grad_pooled: &Tensor,
        ranges: &[GroupRange],
        dx: mlp::Dx,
    ) -> Result<LinearGrads> {
        let (mask, need_dx) = match pooled_dx(dx)? {
            Dx::Skip => (None, false),
            Dx::Plain => (None, true),
            Dx::Masked(m) => (Some(m), true),
        };
        backward_ranges(stream, self, grad_pooled, ranges, mask, need_dx)
    }
}

/// The pooled kernels' dX options: a masked dX with a scale other than 1 is
/// refused (no pooled kernel scales dX).
fn pooled_dx(dx: mlp::Dx) -> Result<Dx> {
    Ok(match dx {
        mlp::Dx::Skip => Dx::Skip,
        mlp::Dx::Plain => Dx::Plain,
        mlp::Dx::Masked(m, 1.0) => Dx::Masked(m),
        mlp::Dx::Masked(_, scale) => {
            return Err(shape_error(
                OP,
                format!("a pooled layer's dX takes a mask with scale 1, not {scale}"),
            ))
        }
    })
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
            let dx = match dx {
                Dx::Skip => mlp::Dx::Skip,
                Dx::Plain => mlp::Dx::Plain,
                Dx::Masked(m) => mlp::Dx::Masked(m, 1.0),
            };
            mlp::Linear::new(x, w)
                .relu(relu)
                .variant(mlp_variant)
                .backward(stream, y, &dy, dx)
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
            let whole = RangeDims {
                batch: b,
                s,
                k,
                col0: 0,
                stride: cols,
                g0: 0,
                gstride: s,
            };
            sparse(stream, layer, grad_pooled, dx, &[whole])
        }
    }
}

/// Groups per dW split of `groups` groups: about 64 splits per block
/// (workgroups enough for every core, x Cout/8 x Cin/32) and a partial buffer
/// of only 64 rows to reduce.
fn dw_steps(groups: usize) -> usize {
    groups.div_ceil(64).max(16)
}

/// Loop iterations of one `pooled_linear_dw` invocation: the groups of its
/// split, then the 8 x 4 stores of its block.
pub fn dw_iterations(groups: usize) -> usize {
    dw_steps(groups) + 8 * (1 + 4)
}

/// Input channels per lane of the dX kernels for groups of `k` columns, and
/// whether the vec4 kernel runs (block rows of whole vec4s, W in one uniform
/// block).
fn dx_block(k: usize, cin: usize, cout: usize) -> (usize, bool) {
    let ib4 = cin.div_ceil(4).min(PER / k / 4) * 4;
    if ib4 > 0 && mlp::fits_uniform(cout, cin) {
        (ib4, true)
    } else {
        (cin.min(PER / k), false)
    }
}

/// Loop iterations of one dX invocation (one group) with `ib` input channels
/// per lane: clearing its `ib x k` block, per output channel the `ib`
/// updates (vec4 kernel: `ib / 4`), then storing the block.
fn dx_iterations_of(vec4: bool, k: usize, ib: usize, cout: usize) -> usize {
    let (rows, k4) = (if vec4 { ib / 4 } else { ib }, k / 4);
    rows * k + cout * (1 + rows) + rows * (1 + k4)
}

/// Loop iterations of one dX invocation of the sparse backward for groups of
/// `k` columns of a `cin -> cout` layer.
pub fn dx_iterations(k: usize, cin: usize, cout: usize) -> usize {
    let (ib, vec4) = dx_block(k, cin, cout);
    dx_iterations_of(vec4, k, ib, cout)
}

/// Groups the sparse kernels run in one pair of dispatches: `batch` clouds
/// of `s` groups of `k` columns from column `col0` (rows of `stride`
/// columns), pooled at `g0` in rows of `gstride` groups.
struct RangeDims {
    batch: usize,
    s: usize,
    k: usize,
    col0: usize,
    stride: usize,
    g0: usize,
    gstride: usize,
}

/// The sparse kernels: dW/db partials per split of groups (all blocks into
/// one partial buffer, one reduction), then dX (when needed) per group and
/// block of input channels into one output shaped like `layer.x` (the callers
/// have checked X `[B, Cin, cols]` and W `[Cout, Cin]`).
fn sparse(
    stream: &mut Stream,
    layer: &PooledLayer,
    grad_pooled: &Tensor,
    dx: Dx,
    blocks: &[RangeDims],
) -> Result<LinearGrads> {
    let (cin, cout) = (layer.x.shape[1], layer.w.shape[0]);
    let dx_shape = &layer.x.shape[..];
    let need_dx = !matches!(dx, Dx::Skip);
    let gpu = stream.gpu();
    let steps: Vec<usize> = blocks.iter().map(|d| dw_steps(d.batch * d.s)).collect();
    let splits: Vec<usize> = blocks
        .iter()
        .zip(&steps)
        .map(|(d, st)| (d.batch * d.s).div_ceil(*st))
        .collect();
    let total_splits: usize = splits.iter().sum();
    let part = gpu.output(
        "pooled_linear.partials",
        &[total_splits, cout, cin + 1],
        DType::F32,
    )?;
    // dX by the vec4 kernel (2.3x faster at sa2.2 on lavapipe) where its
    // block rows can be whole vec4s and W fits one uniform block, else by
    // the scalar one; `ib` = input channels per lane.
    let ib4 = |k: usize| cin.div_ceil(4).min(PER / k / 4) * 4;
    let wu = if need_dx && blocks.iter().any(|d| ib4(d.k) > 0) {
        mlp::weights_uniform(stream, layer.w)?
    } else {
        None
    };
    let params_of = |d: &RangeDims, steps: usize, split0: usize| {
        let ib = if wu.is_some() && ib4(d.k) > 0 {
            ib4(d.k)
        } else {
            cin.min(PER / d.k)
        };
        Params {
            groups: (d.batch * d.s) as u32,
            s: d.s as u32,
            cin: cin as u32,
            cout: cout as u32,
            flags: layer.relu as u32,
            k: d.k as u32,
            ib: ib as u32,
            steps: steps as u32,
            col0: d.col0 as u32,
            stride: d.stride as u32,
            g0: d.g0 as u32,
            gstride: d.gstride as u32,
            split0: split0 as u32,
            _pad: [0; 3],
        }
    };
    let pipeline = gpu.pipeline(&shaders::POOLED_LINEAR, "pooled_linear_dw", &[])?;
    for d in blocks {
        let groups = d.batch * d.s;
        gpu.check_loops(
            "pooled_linear_dw",
            || format!("{groups} groups ({cin} -> {cout} channels)"),
            dw_iterations(groups),
        )?;
    }
    let mut split0 = 0;
    for ((d, &st), &sp) in blocks.iter().zip(&steps).zip(&splits) {
        let params = params_of(d, st, split0);
        stream.dispatch(
            OP,
            pipeline.clone(),
            bytemuck::bytes_of(&params),
            &[
                (1, layer.x),
                (3, layer.pooled),
                (4, layer.argmax),
                (5, grad_pooled),
                (7, &part),
            ],
            [sp as u32, cout.div_ceil(8) as u32, cin.div_ceil(32) as u32],
        )?;
        split0 += sp;
    }
    let dx = if need_dx {
        let out = gpu.output("pooled_linear.dx", dx_shape, DType::F32)?;
        let (out_mask, omask) = match dx {
            Dx::Masked(m) => (1.0, m),
            // Never read: any buffer of at least a vec4 fills the binding.
            _ => (0.0, layer.x),
        };
        for (d, &st) in blocks.iter().zip(&steps) {
            let params = params_of(d, st, 0);
            let (entry, w) = match &wu {
                Some(wu) if ib4(d.k) > 0 => ("pooled_linear_dx4", (8, wu)),
                _ => ("pooled_linear_dx", (2, layer.w)),
            };
            let ib = params.ib as usize;
            gpu.check_loops(
                entry,
                || format!("K = {}, {ib} input channels per lane, Cout = {cout}", d.k),
                dx_iterations_of(entry == "pooled_linear_dx4", d.k, ib, cout),
            )?;
            let pipeline =
                gpu.pipeline(&shaders::POOLED_LINEAR, entry, &[("OUT_MASK", out_mask)])?;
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
                [
                    (d.batch * d.s).div_ceil(WG) as u32,
                    cin.div_ceil(params.ib as usize) as u32,
                    1,
                ],
            )?;
        }
        out
    } else {
        // One vec4, never written; returned as the dummy.
        gpu.zeros("pooled_linear.dx (not needed)", &[4], DType::F32)?
    };
    let (dw, db) = mlp::reduce_weight_partials(stream, &part, total_splits, cout, cin)?;
    Ok(LinearGrads { dx, dw, db })
}

pub mod cpu {
    //! CPU twins of the fused forward and the sparse backward, same semantics.

    use crate::ops::mlp::cpu as mlp;

    /// The shapes of a pooled layer: X `[batch, cin, s * k]` (K columns per group),
    /// W `[cout, cin]`, the pooled output `[batch, cout, s]`.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct PooledDims {
        /// Clouds.
        pub batch: usize,
        /// Input channels.
        pub cin: usize,
        /// Output channels.
        pub cout: usize,
        /// Groups per cloud (S).
        pub s: usize,
        /// Columns per group (K).
        pub k: usize,
    }

    /// `(pooled, argmax)`, `[B, Cout, S]` each, of `max_k act(W X + b)` for
    /// X `[B, Cin, S*K]`: the layer's twin then the pool's (ties: first k).
    pub fn pooled_linear_forward(
        x: &[f32],
        w: &[f32],
        bias: &[f32],
        dims: PooledDims,
        relu: bool,
    ) -> (Vec<f32>, Vec<u32>) {
        let (batch, cin, cout, s, k) = (dims.batch, dims.cin, dims.cout, dims.s, dims.k);
        let p = s * k;
        let y = mlp::linear_forward(x, w, bias, mlp::LinearDims::new(batch, cin, cout, p), relu);
        crate::ops::pool::cpu::max_pool(&y, k)
    }

    /// `(dx [B, Cin, S*K], dw [Cout, Cin], db [Cout])` of `F = max_k act(W X + b)`
    /// from the pooled output `pooled`, its arg-max and `grad` (all `[B, Cout, S]`):
    /// dz = grad * (pooled > 0 under ReLU); dX sums over o ascending in f32
    /// (like the kernel), dW and db in f64.
    pub fn pooled_linear_backward(
        x: &[f32],
        w: &[f32],
        pooled: &[f32],
        argmax: &[u32],
        grad: &[f32],
        dims: PooledDims,
        relu: bool,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let (batch, cin, cout, s, k) = (dims.batch, dims.cin, dims.cout, dims.s, dims.k);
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
        (dx, mlp::to_f32(dw), mlp::to_f32(db))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::loops::SOFTWARE_LOOP_BUDGET as BUDGET;

    use crate::gpu::loops::assert_budget_edge as edge;

    #[test]
    fn dw_accepts_groups_up_to_the_loop_budget() {
        let most = (BUDGET - 40) * 64;
        edge(
            "pooled_linear_dw",
            dw_iterations(most),
            dw_iterations(most + 1),
        );
    }

    #[test]
    fn dx_accepts_output_channels_up_to_the_loop_budget() {
        // K = 32, Cin = 64: W of more than 256 rows leaves the uniform block, so
        // the scalar kernel runs 16 input channels per lane, 17 steps per output.
        assert_eq!(dx_block(32, 64, 3_490), (16, false));
        edge(
            "pooled_linear_dx",
            dx_iterations(32, 64, 3_490),
            dx_iterations(32, 64, 3_491),
        );
        // Where W fits the uniform block the vec4 kernel runs: 1/4 the rows.
        assert_eq!(dx_block(32, 64, 128), (16, true));
        assert_eq!(dx_iterations(32, 64, 128), 4 * 32 + 128 * 5 + 4 * 9);
    }
}
