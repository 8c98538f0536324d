//! Shared MLP layer (1x1 convolution) on channel-major features, forward and
//! backward: `Y[B, Cout, P] = act(W[Cout, Cin] X[B, Cin, P] + b)`, act = ReLU
//! or identity. The same kernels serve 1-D convolutions and fully connected
//! layers (a `[B, C]` vector is `P = 1`).
//!
//! Backward is deterministic: dW and db are split-K partial sums over fixed
//! point ranges, reduced in a fixed order (no atomics), so repeated runs are
//! bit-identical.

use bytemuck::{Pod, Zeroable};

use super::dropout::Mask;
use crate::error::{shape_error, Error, Result};
use crate::gpu::{grid_1d, shaders, AdapterClass, DType, Gpu, Stream, Tensor};

const OP: &str = "linear";

/// Groups of one class of a compacted stage (`ops::compact`): `groups`
/// groups of `nsample` columns each from column `col0` of the flat
/// `[1, C, P]` input, pooled into groups `g0 .. g0 + groups` of the flat
/// `[1, Cout, G]` output.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GroupRange {
    /// The first input column of the range.
    pub col0: usize,
    /// Groups in the range.
    pub groups: usize,
    /// Columns per group (K).
    pub nsample: usize,
    /// The first output group.
    pub g0: usize,
}

/// Kernel variants; `benches/mlp.rs` measures both on the adapter in use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MlpVariant {
    /// For software adapters (shaders/mlp.wgsl): each lane owns 4 points and up
    /// to 64 output channels; weight rows come from a uniform buffer, one per
    /// lane, shared by `subgroupBroadcast`; no workgroup memory or barriers.
    /// Needs subgroups whose size is a multiple of 8 and 64 KiB uniform
    /// bindings (see [`register_blocked_supported`]).
    RegisterBlocked,
    /// For hardware GPUs (shaders/mlp_tiled.wgsl): 64 x 64 output tiles with
    /// 16-deep reduction tiles in workgroup memory.
    Tiled,
}

/// Whether the adapter can run [`MlpVariant::RegisterBlocked`].
pub fn register_blocked_supported(gpu: &Gpu) -> bool {
    let sg = gpu.info.subgroup_size;
    gpu.info.subgroups
        && sg.is_multiple_of(8)
        && (8..=64).contains(&sg)
        && gpu.limits.max_uniform_buffer_binding_size as usize >= UBO_VEC4 * 16
}

/// RegisterBlocked on software adapters (on lavapipe ~2x a plain vec4 kernel
/// and 6-10x the tiled one, benches/mlp.rs), Tiled on hardware and on
/// software adapters without usable subgroups (e.g. llvmpipe on GL).
pub fn default_variant(stream: &Stream) -> MlpVariant {
    let gpu = stream.gpu();
    if gpu.info.class == AdapterClass::Software && register_blocked_supported(gpu) {
        MlpVariant::RegisterBlocked
    } else {
        MlpVariant::Tiled
    }
}

/// Multiply-adds of one forward pass, counted as 2 flops each.
pub fn flops_forward(b: usize, cin: usize, cout: usize, p: usize) -> f64 {
    2.0 * b as f64 * cin as f64 * cout as f64 * p as f64
}

/// Gradients of one layer. `dx` is a 1-element dummy when it was not asked for.
pub struct LinearGrads {
    /// `[B, Cin, P]` (a 1-element dummy with [`Dx::Skip`]).
    pub dx: Tensor,
    /// `[Cout, Cin]`.
    pub dw: Tensor,
    /// `[Cout]`.
    pub db: Tensor,
}

#[derive(Debug, Clone, Copy)]
struct Dims {
    batch: usize,
    cin: usize,
    cout: usize,
    p: usize,
}

/// Checks X `[B, Cin, P]`, W `[Cout, Cin]` and (forward) the bias `[Cout]`.
fn validate(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Dims> {
    let [batch, cin, p] = x.dims::<3>(OP, DType::F32)?;
    let [cout, wcin] = w.dims::<2>(OP, DType::F32)?;
    if batch == 0 || cin == 0 || p == 0 || cout == 0 {
        return Err(shape_error(
            OP,
            format!(
                "empty layer: X is {:?} [B, Cin, P], W is {:?} [Cout, Cin]",
                x.shape, w.shape
            ),
        ));
    }
    if wcin != cin {
        return Err(shape_error(
            OP,
            format!(
                "W is {:?} [Cout, Cin] but X {:?} has Cin = {cin}",
                w.shape, x.shape
            ),
        ));
    }
    if let Some(b) = b {
        let [nb] = b.dims::<1>(OP, DType::F32)?;
        if nb != cout {
            return Err(shape_error(
                OP,
                format!("bias has {nb} values but W has Cout = {cout}"),
            ));
        }
    }
    Ok(Dims {
        batch,
        cin,
        cout,
        p,
    })
}

/// One layer `Y = act(W X + b)` (X `[B, Cin, P]`, W `[Cout, Cin]`): the one
/// entry point of the linear kernels, forward and backward. Built with the
/// options that apply, then recorded:
///
/// ```ignore
/// let y = Linear::new(&x, &w).bias(&b).relu(true).forward(&mut stream)?;
/// let g = Linear::new(&x, &w).relu(true).backward(&mut stream, &y, &dy, Dx::Plain)?;
/// ```
///
/// Without [`Linear::bias`] the layer is `Y = act(W X)` (a part of a layer
/// whose bias comes later); without [`Linear::variant`] the adapter's default
/// ([`default_variant`]).
#[derive(Clone, Copy)]
pub struct Linear<'a> {
    x: &'a Tensor,
    w: &'a Tensor,
    bias: Option<&'a Tensor>,
    relu: bool,
    dropout: Option<(f32, u32)>,
    variant: Option<MlpVariant>,
}

/// Which input gradient [`Linear::backward`] computes.
#[derive(Clone, Copy)]
pub enum Dx<'a> {
    /// None (the first layer): `dx` is a 1-element dummy.
    Skip,
    /// `W^T dZ`.
    Plain,
    /// `scale * W^T dZ`, multiplied by `(mask > 0)` as it is stored, with
    /// `mask` `[B, Cin, P]` the ReLU output of the layer below: that layer's
    /// backward then takes the result as a ready dZ (`relu(false)`), which is
    /// bit-identical to masking on load, and reads no mask. Saves one load
    /// of the mask per layer, and the whole `relu_mask` pass where a layer's
    /// input gradient would otherwise be masked separately (SA2's first
    /// layer). With a dropout between the layers (`mask` its output, `scale`
    /// its `1 / (1 - rate)`) it also replaces `dropout_backward`:
    /// bit-identical where the scale is a power of two.
    Masked(&'a Tensor, f32),
}

impl Dx<'_> {
    /// [`Dx::Plain`] where the input gradient is needed, else [`Dx::Skip`].
    pub fn plain_if(need: bool) -> Self {
        if need {
            Dx::Plain
        } else {
            Dx::Skip
        }
    }
}

impl<'a> Linear<'a> {
    /// `Y = W X`: no bias, no activation, the default variant.
    pub fn new(x: &'a Tensor, w: &'a Tensor) -> Self {
        Linear {
            x,
            w,
            bias: None,
            relu: false,
            dropout: None,
            variant: None,
        }
    }

    /// Adds the bias `[Cout]` (forward; the backward always returns db).
    pub fn bias(mut self, b: &'a Tensor) -> Self {
        self.bias = Some(b);
        self
    }

    /// ReLU after the product; in the backward, the ReLU derivative taken
    /// from the forward output `y` (leave it off where dY comes masked).
    pub fn relu(mut self, on: bool) -> Self {
        self.relu = on;
        self
    }

    /// `dropout::dropout(act(W X + b), rate, seed)` in the same pass
    /// (forward only): the mask is applied as the outputs are stored,
    /// bit-identical to the two kernels, and a load and a store of Y cheaper.
    /// `rate` in `[0, 1)`; 0 is the identity.
    pub fn dropout(mut self, rate: f32, seed: u32) -> Self {
        self.dropout = Some((rate, seed));
        self
    }

    /// This variant instead of the adapter's default.
    pub fn variant(mut self, variant: MlpVariant) -> Self {
        self.variant = Some(variant);
        self
    }

    fn variant_for(&self, stream: &Stream) -> MlpVariant {
        self.variant.unwrap_or_else(|| default_variant(stream))
    }

    /// The product of the forward pass, after validating the shapes.
    fn forward_gemm(&self) -> Result<Gemm<'a>> {
        let d = validate(self.x, self.w, self.bias)?;
        let dropout = match self.dropout {
            // Validates the rate; rate 0 is the identity (no epilogue).
            Some((rate, seed)) => Some(Mask::new(OP, rate, seed)?).filter(|_| rate > 0.0),
            None => None,
        };
        Ok(Gemm {
            input: self.x,
            mask: None,
            w: self.w,
            transposed: false,
            bias: self.bias,
            relu: self.relu,
            dropout,
            out_mask: None,
            w_scale: 1.0,
            logits: None,
            batch: d.batch,
            k: d.cin,
            n: d.cout,
            p: d.p,
        })
    }

    /// Records the forward pass into a new `[B, Cout, P]` tensor.
    pub fn forward(&self, stream: &mut Stream) -> Result<Tensor> {
        let g = self.forward_gemm()?;
        let label = if g.dropout.is_some() {
            "mlp.y_dropped"
        } else {
            "mlp.y"
        };
        gemm(stream, &g, self.variant_for(stream), label)
    }

    /// [`Self::forward`] into an existing `out` (`[B, Cout, P]` f32), for
    /// callers that reuse activation buffers: on lavapipe a fresh 128 MiB
    /// output costs ~90 ms of page faults and zero-fill, a third of a 32->64
    /// SA1 layer.
    pub fn forward_into(&self, stream: &mut Stream, out: &Tensor) -> Result<()> {
        let g = self.forward_gemm()?;
        out.expect(OP, &[g.batch, g.n, g.p], DType::F32)?;
        gemm_into(stream, &g, self.variant_for(stream), out)
    }

    /// Records the gradients of the layer: `y` is the forward output (the
    /// ReLU mask when [`Self::relu`]), `dy` the upstream gradient, `dx` which
    /// input gradient to compute.
    pub fn backward(
        &self,
        stream: &mut Stream,
        y: &Tensor,
        dy: &Tensor,
        dx: Dx,
    ) -> Result<LinearGrads> {
        let variant = self.variant_for(stream);
        backward(stream, self, y, dy, dx, variant)
    }
}

fn backward(
    stream: &mut Stream,
    layer: &Linear,
    y: &Tensor,
    dy: &Tensor,
    dx: Dx,
    variant: MlpVariant,
) -> Result<LinearGrads> {
    let (x, w, relu) = (layer.x, layer.w, layer.relu);
    let d = validate(x, w, None)?;
    y.expect(OP, &[d.batch, d.cout, d.p], DType::F32)?;
    dy.expect(OP, &[d.batch, d.cout, d.p], DType::F32)?;
    if let Dx::Masked(m, scale) = dx {
        m.expect(OP, &[d.batch, d.cin, d.p], DType::F32)?;
        if !scale.is_finite() {
            return Err(shape_error(OP, format!("dX scale {scale} is not finite")));
        }
    }
    let mask = relu.then_some(y);
    let dx = if let Dx::Plain | Dx::Masked(..) = dx {
        // dX = W^T dZ: the forward GEMM with K = Cout, N = Cin.
        let g = Gemm {
            input: dy,
            mask,
            w,
            transposed: true,
            bias: None,
            relu: false,
            dropout: None,
            out_mask: match dx {
                Dx::Masked(m, _) => Some(m),
                _ => None,
            },
            w_scale: match dx {
                Dx::Masked(_, scale) => scale,
                _ => 1.0,
            },
            logits: None,
            batch: d.batch,
            k: d.cout,
            n: d.cin,
            p: d.p,
        };
        gemm(stream, &g, variant, "mlp.dx")?
    } else {
        stream
            .gpu()
            .zeros("mlp.dx (not needed)", &[1], DType::F32)?
    };
    let (dw, db) = weight_grads(stream, x, dy, mask, d, variant, None)?;
    Ok(LinearGrads { dx, dw, db })
}

/// Most classes of [`head_backward`]'s fused path (V rows of 8 values).
const HEAD_CLASSES_MAX: usize = 8;

/// The two layers of a function head for [`head_backward`]: `x` `[B, Cin, P]`
/// and `w0` `[H, Cin]` the hidden layer's input and weight, `hidden` its
/// output `h = D(relu(W0 x + b0))` `[B, H, P]`, `w1` `[C, H]` the output
/// layer's weight.
#[derive(Clone, Copy)]
pub struct HeadLayers<'a> {
    /// The hidden layer's input `[B, Cin, P]`.
    pub x: &'a Tensor,
    /// The hidden layer's weight `[H, Cin]`.
    pub w0: &'a Tensor,
    /// The hidden layer's output `[B, H, P]`.
    pub hidden: &'a Tensor,
    /// The output layer's weight `[C, H]`.
    pub w1: &'a Tensor,
    /// The scale of D's kept values (1 without dropout).
    pub dropout_scale: f32,
    /// Where given, the hidden layer's dX leaves multiplied by `(dx_mask > 0)`.
    pub dx_mask: Option<&'a Tensor>,
    /// The kernel variant of both layers.
    pub variant: MlpVariant,
}

/// The backward of a function head `logits = W1 h + b1` (`W1` `[C, H]`) on
/// a hidden layer `h = D(relu(W0 X + b0))` `[B, H, P]`, D a dropout whose
/// kept values are scaled by `dropout_scale` (1 without dropout), given
/// `dlogits` `[B, C, P]`. Returns the output layer's gradients (dX not
/// computed: a 1-element dummy) and the hidden layer's, whose dX leaves
/// multiplied by `(dx_mask > 0)` where given (the ReLU of the layer below).
///
/// The hidden layer's dZ = `dropout_scale * (h > 0) * W1^T dlogits` is the
/// size of h (128 channels at every point); rather than storing it and
/// reading it back in the hidden layer's dX and dW kernels, those kernels
/// compute it as they load it (the `*_logits` entry points of
/// shaders/mlp.wgsl) from the C rows of `dlogits`, with the same operations
/// in the same order, so the results are bit-identical to
/// [`Linear::backward`] with [`Dx::Masked`] of both layers. Where that path cannot run
/// (Tiled variant, P % 4 != 0, C > 8, H > 2048) it is that composition.
pub fn head_backward(
    stream: &mut Stream,
    head: &HeadLayers,
    dlogits: &Tensor,
) -> Result<(LinearGrads, LinearGrads)> {
    let HeadLayers {
        x,
        w0,
        hidden,
        w1,
        dropout_scale,
        dx_mask,
        variant,
    } = *head;
    let d1 = validate(hidden, w1, None)?;
    let d0 = validate(x, w0, None)?;
    hidden.expect(OP, &[d0.batch, d0.cout, d0.p], DType::F32)?;
    dlogits.expect(OP, &[d1.batch, d1.cout, d1.p], DType::F32)?;
    if let Some(m) = dx_mask {
        m.expect(OP, &[d0.batch, d0.cin, d0.p], DType::F32)?;
    }
    if !dropout_scale.is_finite() {
        return Err(shape_error(
            OP,
            format!("dX scale {dropout_scale} is not finite"),
        ));
    }
    let fused = variant == MlpVariant::RegisterBlocked
        && register_blocked_supported(stream.gpu())
        && d0.p.is_multiple_of(4)
        && d1.cout <= HEAD_CLASSES_MAX
        // V (2 vec4 per hidden channel) fits one uniform block; then so do 8
        // rows of head.0's W^T, as the register-blocked dX needs.
        && 2 * d1.cin <= UBO_VEC4;
    if !fused {
        let out = Linear::new(hidden, w1).variant(variant);
        let g1 = out.backward(stream, dlogits, dlogits, Dx::Masked(hidden, dropout_scale))?;
        let dx0 = match dx_mask {
            Some(m) => Dx::Masked(m, 1.0),
            None => Dx::Plain,
        };
        let g0 = Linear::new(x, w0)
            .variant(variant)
            .backward(stream, hidden, &g1.dx, dx0)?;
        return Ok((g1, g0));
    }
    let gpu = stream.gpu();
    let (dw1, db1) = weight_grads(stream, hidden, dlogits, None, d1, variant, None)?;
    // V = scale * W1^T, rows of 8 (classes zero-padded), in a uniform block.
    let prep = Prep {
        cols4: 8,
        ..Prep::new(d1.cin, d1.cout, true, dropout_scale)
    };
    let vu = prepped_uniform(stream, w1, prep)?
        .ok_or_else(|| shape_error(OP, "the head's W1^T does not fit a uniform block"))?;
    let logits = Logits {
        grad: dlogits,
        v: &vu,
        classes: d1.cout,
    };
    let g = Gemm {
        input: hidden,
        mask: None,
        w: w0,
        transposed: true,
        bias: None,
        relu: false,
        dropout: None,
        out_mask: dx_mask,
        w_scale: 1.0,
        logits: Some(logits),
        batch: d0.batch,
        k: d0.cout,
        n: d0.cin,
        p: d0.p,
    };
    let dx0 = gemm(stream, &g, variant, "mlp.dx")?;
    let (dw0, db0) = weight_grads(stream, x, hidden, None, d0, variant, Some(&logits))?;
    let dummy = gpu.zeros("mlp.dx (not needed)", &[1], DType::F32)?;
    Ok((
        LinearGrads {
            dx: dummy,
            dw: dw1,
            db: db1,
        },
        LinearGrads {
            dx: dx0,
            dw: dw0,
            db: db0,
        },
    ))
}

/// A head's dZ computed on load: the logits' gradient `[B, C, P]`
/// and V `[H, 8]` (scaled W1^T) in a uniform block.
#[derive(Clone, Copy)]
struct Logits<'a> {
    grad: &'a Tensor,
    v: &'a Tensor,
    classes: usize,
}

/// One `out[B, N, P] = act(W' in[B, K, P] + bias)` with `W'` = W or W^T and
/// the input optionally multiplied by `(mask > 0)`.
struct Gemm<'a> {
    input: &'a Tensor,
    mask: Option<&'a Tensor>,
    /// `[N, K]`, or `[K, N]` when `transposed`.
    w: &'a Tensor,
    transposed: bool,
    bias: Option<&'a Tensor>,
    relu: bool,
    /// Dropout applied to the output as it is stored (after the activation).
    dropout: Option<Mask>,
    /// `[B, N, P]`: the output is multiplied by `(out_mask > 0)` as it is stored.
    out_mask: Option<&'a Tensor>,
    /// W is multiplied by this (1 but where a dropout's scale rides on dX).
    w_scale: f32,
    /// The input is a head's dZ, computed on load (mlp_v4 only).
    logits: Option<Logits<'a>>,
    batch: usize,
    k: usize,
    n: usize,
    p: usize,
}

impl Gemm<'_> {
    /// The MASK, OUT_MASK and DROPOUT pipeline constants of both MLP shaders.
    fn pipeline_constants(&self) -> [(&'static str, f64); 3] {
        [
            ("MASK", self.mask.is_some() as u8 as f64),
            ("OUT_MASK", self.out_mask.is_some() as u8 as f64),
            ("DROPOUT", self.dropout.is_some() as u8 as f64),
        ]
    }

    /// The params' flags of both MLP shaders (ReLU, bias).
    fn flags(&self) -> u32 {
        let relu = if self.relu { FLAG_RELU } else { 0 };
        relu | if self.bias.is_some() { FLAG_BIAS } else { 0 }
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct BlockedParams {
    batch: u32,
    k: u32,
    n: u32,
    p: u32,
    p4: u32,
    k4: u32,
    flags: u32,
    o_base: u32,
    o_end: u32,
    groups: u32,
    nsample: u32,
    drop_key: u32,
    drop_threshold: u32,
    drop_scale: f32,
    classes: u32,
    g_base: u32,
    g_stride: u32,
    p_base: u32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct TiledParams {
    batch: u32,
    k: u32,
    n: u32,
    p: u32,
    flags: u32,
    drop_key: u32,
    drop_threshold: u32,
    drop_scale: f32,
    w_scale: f32,
    _pad: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PrepParams {
    rows: u32,
    cols: u32,
    cols4: u32,
    trans: u32,
    total: u32,
    scale: f32,
    _pad: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct DwParams {
    batch: u32,
    k: u32,
    n: u32,
    p: u32,
    /// RegisterBlocked: p4, steps, total (vec4 units); Tiled: steps, total, 0 (points).
    a: u32,
    b: u32,
    c: u32,
    /// mlp_dw_v4_logits: the head's classes.
    classes: u32,
}

impl DwParams {
    /// `abc`: the variant's `a`, `b`, `c` with their names for the range errors.
    fn new(d: Dims, abc: [(usize, &str); 3], classes: u32) -> Result<Self> {
        let [a, b, c] = abc;
        Ok(DwParams {
            batch: u32_of(d.batch, "B")?,
            k: u32_of(d.cin, "Cin")?,
            n: u32_of(d.cout, "Cout")?,
            p: u32_of(d.p, "P")?,
            a: u32_of(a.0, a.1)?,
            b: u32_of(b.0, b.1)?,
            c: u32_of(c.0, c.1)?,
            classes,
        })
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RedParams {
    n: u32,
    k: u32,
    splits: u32,
    total: u32,
}

/// The params of a kernel without dropout.
const NO_DROPOUT: Mask = Mask {
    key: 0,
    threshold: 0,
    scale: 1.0,
};

const FLAG_RELU: u32 = 1;
const FLAG_BIAS: u32 = 2;
const FLAG_TRANS: u32 = 4;

/// Output channel blocks of 8 per RegisterBlocked invocation: 64 channels
/// (256 accumulators per lane, spilled) load X once for layers up to 64
/// outputs; measured ~5% faster than 32 at 32->64 and 64->128.
const NB_MAX: usize = 8;
/// mlp_max_pool: output channel blocks of 8 per invocation (8 measured
/// 1.1-1.8x faster than 4 and 2 at sa1.2 and sa2.2).
const FUSED_NB_MAX: usize = 8;
/// RegisterBlocked dW: most blocks of 8 channels per lane, for both the rows
/// (NBO) and the columns (NBI) of dW. (2 x 4, once measured fastest of
/// {1, 2, 4} x {2, 4} at 32 -> 64, is 1.3-1.8x slower than 8 x 8 with today's
/// kernel.)
const DW_BLOCKS_MAX: usize = 8;

/// NBO (or NBI) for `channels` rows (columns) of dW: as many blocks as the
/// kernel holds, balanced so that the last workgroup's block is not mostly
/// empty (130 rows: 3 x 48, not 2 x 64 + 1 x 2). Every X chunk a lane
/// broadcasts feeds NBO rows and every dZ chunk 8 NBI columns, so larger
/// blocks do more multiply-adds per load and broadcast: on lavapipe 8 x 8
/// measured 1.3-1.8x faster than 2 x 4 (paper sa2.1 189 -> 129 ms, head.0
/// 120 -> 67 ms), the whole training step 1.08x.
fn dw_blocks(channels: usize) -> usize {
    let groups = channels.div_ceil(8);
    groups.div_ceil(groups.div_ceil(DW_BLOCKS_MAX))
}
/// Tiled kernels: 64 x 64 tiles (`T` of shaders/mlp_tiled.wgsl), each of a
/// workgroup's `MLP_TILED_SIDE` x `MLP_TILED_SIDE` invocations owning 4 x 4
/// outputs.
const TILE: usize = 64;
const _: () = assert!(TILE == 4 * shaders::MLP_TILED_SIDE as usize);

/// vec4s in one 64 KiB uniform block of W (the kernel's `wu`).
const UBO_VEC4: usize = 4096;

/// Whether W `[rows, cols]`, rows padded to whole vec4s, fits one uniform
/// block ([`weights_uniform`] returns `Some`).
pub(crate) fn fits_uniform(rows: usize, cols: usize) -> bool {
    rows * cols.div_ceil(4) * 4 <= UBO_VEC4 * 4
}

/// Loop iterations of one `mlp_max_pool` invocation (one group): per 4 of its
/// `nsample` columns, the `cin / 4` reduction steps.
pub fn max_pool_iterations(nsample: usize, cin: usize) -> usize {
    (nsample / 4) * (1 + cin.div_ceil(4))
}

/// Loop iterations of one RegisterBlocked dW invocation (`mlp_dw_v4`,
/// `mlp_dw_v1`): the vec4 point steps of its split of the `batch * p`
/// points, on an adapter whose storage bindings hold `max_binding` bytes.
pub fn dw_iterations(batch: usize, p: usize, cout: usize, cin: usize, max_binding: u64) -> usize {
    let total = batch * p.div_ceil(4);
    total.div_ceil(dw_splits_for(batch * p, cout, cin, max_binding))
}

fn unsupported(gpu: &Gpu) -> Error {
    Error::Invalid(format!(
        "{OP}: the RegisterBlocked kernels need subgroups of a multiple of 8 lanes and 64 KiB uniform bindings; adapter '{}' has {}",
        gpu.info.name,
        if gpu.info.subgroups { format!("subgroups of {}", gpu.info.subgroup_size) } else { "no subgroups".into() }
    ))
}

/// A 64 KiB uniform buffer for one block of W rows (filled by a copy).
fn uniform_block(gpu: &Gpu) -> Tensor {
    gpu.uniform_f32("mlp.w_uniform", UBO_VEC4)
}

fn u32_of(v: usize, what: &str) -> Result<u32> {
    u32::try_from(v).map_err(|_| {
        shape_error(
            OP,
            format!("{what} = {v} does not fit the kernels' u32 indices"),
        )
    })
}

fn gemm(stream: &mut Stream, g: &Gemm, variant: MlpVariant, name: &str) -> Result<Tensor> {
    // Every element is written by the kernel, so a recycled buffer will do.
    let out = stream
        .gpu()
        .output(name, &[g.batch, g.n, g.p], DType::F32)?;
    gemm_into(stream, g, variant, &out)?;
    Ok(out)
}

/// Which RegisterBlocked kernel to record, and how.
struct BlockedKernel<'a> {
    /// The entry point of shaders/mlp.wgsl.
    entry: &'a str,
    /// At most this many blocks of 8 rows of W per invocation.
    nb_max: usize,
    /// mlp_max_pool's params (zeros otherwise).
    pool: PoolParams,
    /// The WG pipeline constant.
    lanes: usize,
}

/// Records a RegisterBlocked kernel over the rows of W in 64 KiB uniform
/// blocks, one dispatch per block: `bindings` = every binding but the params
/// (0) and W (2), `grid` = the workgroups for (rows of the block, NB).
fn register_blocked(
    stream: &mut Stream,
    g: &Gemm,
    kernel: BlockedKernel,
    bindings: &[(u32, &Tensor)],
    grid: impl Fn(usize, usize) -> Result<[u32; 3]>,
) -> Result<()> {
    let BlockedKernel {
        entry,
        nb_max,
        pool,
        lanes,
    } = kernel;
    let gpu = stream.gpu();
    if !register_blocked_supported(gpu) {
        return Err(unsupported(gpu));
    }
    let flags = g.flags();
    let [mask, out_mask, dropout] = g.pipeline_constants();
    let drop = g.dropout.unwrap_or(NO_DROPOUT);
    let k4 = g.k.div_ceil(4);
    // The kernel reads W rows as vec4s: pad K to a multiple of 4 (and transpose).
    let w4 = if g.transposed || !g.k.is_multiple_of(4) || g.w_scale != 1.0 {
        prep_weights(stream, g.w, Prep::new(g.n, g.k, g.transposed, g.w_scale))?
    } else {
        g.w.clone()
    };
    // Rows of W per 64 KiB uniform block, in whole invocation blocks of 8 NB.
    let nb = g.n.div_ceil(8).min(nb_max).min(UBO_VEC4 / (8 * k4));
    let rows = (UBO_VEC4 / k4) / (8 * nb) * (8 * nb);
    let pipeline = gpu.pipeline(
        &shaders::MLP,
        entry,
        &[
            ("NB", nb as f64),
            mask,
            out_mask,
            dropout,
            ("WG", lanes as f64),
        ],
    )?;
    for o_base in (0..g.n).step_by(rows) {
        let o_end = (o_base + rows).min(g.n);
        let wu = uniform_block(gpu);
        stream.copy(&w4, o_base * k4 * 4, &wu, 0, (o_end - o_base) * k4 * 4)?;
        let params = BlockedParams {
            batch: u32_of(g.batch, "B")?,
            k: u32_of(g.k, "K")?,
            n: u32_of(g.n, "N")?,
            p: u32_of(g.p, "P")?,
            p4: u32_of(g.p.div_ceil(4), "P/4")?,
            k4: u32_of(k4, "K/4")?,
            flags,
            o_base: o_base as u32,
            o_end: o_end as u32,
            groups: pool.groups,
            nsample: pool.nsample,
            drop_key: drop.key,
            drop_threshold: drop.threshold,
            drop_scale: drop.scale,
            classes: g.logits.map_or(0, |l| l.classes as u32),
            g_base: pool.g_base,
            g_stride: pool.g_stride,
            p_base: pool.p_base,
            _pad: [0; 2],
        };
        let mut all: Vec<(u32, &Tensor)> = vec![(2, &wu)];
        all.extend_from_slice(bindings);
        stream.dispatch(
            "mlp",
            pipeline.clone(),
            bytemuck::bytes_of(&params),
            &all,
            grid(o_end - o_base, nb)?,
        )?;
    }
    Ok(())
}

/// `pooled[B, Cout, S], argmax[B, Cout, S] = max_pool(act(W X + b), K)` for
/// X `[B, Cin, S*K]` without storing the layer output (shaders/mlp.wgsl
/// `mlp_max_pool`; RegisterBlocked adapters, `K % 4 == 0`). The values are
/// bit-identical to [`Linear::forward`] (RegisterBlocked) followed by
/// `pool::max_pool`.
pub(crate) fn linear_max_pool(
    stream: &mut Stream,
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    relu: bool,
    nsample: usize,
) -> Result<(Tensor, Tensor)> {
    let g = Linear::new(x, w).bias(b).relu(relu).forward_gemm()?;
    if nsample == 0 || !nsample.is_multiple_of(4) || !g.p.is_multiple_of(nsample) {
        return Err(shape_error(
            OP,
            format!(
                "fused max-pool needs K % 4 == 0 columns per group and P = S * K; got K = {nsample}, P = {}",
                g.p
            ),
        ));
    }
    let s = g.p / nsample;
    let gpu = stream.gpu();
    let pooled = gpu.output("mlp.pooled", &[g.batch, g.n, s], DType::F32)?;
    let argmax = gpu.output("mlp.argmax", &[g.batch, g.n, s], DType::U32)?;
    let pool = PoolParams {
        groups: u32_of(s, "S")?,
        nsample: u32_of(nsample, "K")?,
        g_base: 0,
        g_stride: u32_of(s, "S")?,
        p_base: 0,
    };
    max_pool_dispatch(stream, &g, pool, x, b, (&pooled, &argmax))?;
    Ok((pooled, argmax))
}

/// [`linear_max_pool`] on the ranges of a compacted stage (`ops::compact`):
/// X `[1, Cin, P]`, each range pooling `groups` groups of its `nsample`
/// columns from `col0` into groups `g0..` of the `[1, Cout, G]` outputs.
pub(crate) fn linear_max_pool_ranges(
    stream: &mut Stream,
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    relu: bool,
    ranges: &[GroupRange],
    total_groups: usize,
) -> Result<(Tensor, Tensor)> {
    let g = Linear::new(x, w).bias(b).relu(relu).forward_gemm()?;
    check_ranges(OP, g.batch, g.p, ranges, total_groups)?;
    let gpu = stream.gpu();
    let pooled = gpu.output("mlp.pooled", &[1, g.n, total_groups], DType::F32)?;
    let argmax = gpu.output("mlp.argmax", &[1, g.n, total_groups], DType::U32)?;
    for r in ranges.iter().filter(|r| r.groups > 0) {
        let pool = PoolParams {
            groups: u32_of(r.groups, "groups")?,
            nsample: u32_of(r.nsample, "K")?,
            g_base: u32_of(r.g0, "g0")?,
            g_stride: u32_of(total_groups, "G")?,
            p_base: u32_of(r.col0 / 4, "col0")?,
        };
        max_pool_dispatch(stream, &g, pool, x, b, (&pooled, &argmax))?;
    }
    Ok((pooled, argmax))
}

/// Checks that `ranges` tile the `p` columns and `total_groups` groups of a
/// batch-1 flat tensor in order, with widths K % 4 == 0.
pub(crate) fn check_ranges(
    op: &'static str,
    batch: usize,
    p: usize,
    ranges: &[GroupRange],
    total_groups: usize,
) -> Result<()> {
    let (mut col, mut grp) = (0, 0);
    for r in ranges {
        if r.col0 != col || r.g0 != grp || r.nsample == 0 || !r.nsample.is_multiple_of(4) {
            return Err(shape_error(
                op,
                format!(
                    "group range {r:?} does not follow column {col}, group {grp} with K % 4 == 0"
                ),
            ));
        }
        col += r.groups * r.nsample;
        grp += r.groups;
    }
    if batch != 1 || col != p || grp != total_groups {
        return Err(shape_error(
            op,
            format!(
                "group ranges cover {col} columns and {grp} groups; the flat input has B = {batch} (needs 1), P = {p}, and G = {total_groups}"
            ),
        ));
    }
    Ok(())
}

/// mlp_max_pool's share of [`BlockedParams`].
#[derive(Debug, Clone, Copy, Default)]
struct PoolParams {
    groups: u32,
    nsample: u32,
    g_base: u32,
    g_stride: u32,
    p_base: u32,
}

fn max_pool_dispatch(
    stream: &mut Stream,
    g: &Gemm,
    pool: PoolParams,
    x: &Tensor,
    b: &Tensor,
    (pooled, argmax): (&Tensor, &Tensor),
) -> Result<()> {
    let groups = g.batch as u32 * pool.groups;
    let (k, cin) = (pool.nsample as usize, g.k);
    stream.gpu().check_loops(
        "mlp_max_pool",
        || format!("K = {k} columns per group, Cin = {cin}"),
        max_pool_iterations(k, cin),
    )?;
    let bindings = [(1, x), (3, b), (4, x), (5, pooled), (6, argmax)];
    let kernel = BlockedKernel {
        entry: "mlp_max_pool",
        nb_max: FUSED_NB_MAX,
        pool,
        lanes: shaders::MLP_POOL_WG as usize,
    };
    register_blocked(stream, g, kernel, &bindings, |rows, nb| {
        Ok([
            groups.div_ceil(shaders::MLP_POOL_WG),
            u32_of(rows.div_ceil(8 * nb), "N/8")?,
            1,
        ])
    })
}

/// Lanes per mlp_v4 / mlp_v1 workgroup for `p4` vec4s of points: the
/// smallest power of two >= p4 in 8..=64 and not below the subgroup size, so
/// that subgroups stay full and few lanes compute past the last point.
fn lanes_for(gpu: &Gpu, p4: usize) -> usize {
    let sg = (gpu.info.subgroup_size as usize).clamp(8, 64);
    p4.next_power_of_two().clamp(sg, 64)
}

fn gemm_into(stream: &mut Stream, g: &Gemm, variant: MlpVariant, out: &Tensor) -> Result<()> {
    let gpu = stream.gpu();
    if variant == MlpVariant::RegisterBlocked && 8 * g.k.div_ceil(4) > UBO_VEC4 {
        // K > 2048: not even 8 rows of W fit one uniform block.
        return gemm_into(stream, g, MlpVariant::Tiled, out);
    }
    // Unused bindings still need a buffer; the kernels never read them.
    let bias = g.bias.unwrap_or(g.w);
    let mask = g.mask.unwrap_or(g.input);
    let out_mask = g.out_mask.unwrap_or(g.input);
    match variant {
        MlpVariant::RegisterBlocked => {
            let entry = match (g.logits, g.p.is_multiple_of(4)) {
                (Some(_), true) => "mlp_v4_logits",
                (None, true) => "mlp_v4",
                (None, false) => "mlp_v1",
                (Some(_), false) => {
                    return Err(shape_error(OP, "a head's dZ on load needs P % 4 == 0"));
                }
            };
            let p4 = g.p.div_ceil(4);
            let lanes = lanes_for(gpu, p4);
            let mut bindings = vec![(3, bias), (4, mask), (5, out), (7, out_mask)];
            match g.logits {
                // mlp_v4_logits computes its input from these (no binding 1).
                Some(l) => bindings.extend([(8, l.grad), (10, l.v)]),
                None => bindings.push((1, g.input)),
            }
            let kernel = BlockedKernel {
                entry,
                nb_max: NB_MAX,
                pool: PoolParams::default(),
                lanes,
            };
            register_blocked(stream, g, kernel, &bindings, |rows, nb| {
                Ok([
                    u32_of(p4.div_ceil(lanes), "P/4 / lanes")?,
                    u32_of(rows.div_ceil(8 * nb), "N/8")?,
                    u32_of(g.batch, "B")?,
                ])
            })?;
        }
        MlpVariant::Tiled => {
            if g.logits.is_some() {
                return Err(shape_error(OP, "a head's dZ on load needs RegisterBlocked"));
            }
            let constants = g.pipeline_constants();
            let flags = g.flags();
            let drop = g.dropout.unwrap_or(NO_DROPOUT);
            let params = TiledParams {
                batch: u32_of(g.batch, "B")?,
                k: u32_of(g.k, "K")?,
                n: u32_of(g.n, "N")?,
                p: u32_of(g.p, "P")?,
                flags: flags | if g.transposed { FLAG_TRANS } else { 0 },
                drop_key: drop.key,
                drop_threshold: drop.threshold,
                drop_scale: drop.scale,
                w_scale: g.w_scale,
                _pad: [0; 3],
            };
            let pipeline = gpu.pipeline(&shaders::MLP_TILED, "mlp_tiled", &constants)?;
            let groups = [
                u32_of(g.p.div_ceil(TILE), "P/64")?,
                u32_of(g.n.div_ceil(TILE), "N/64")?,
                u32_of(g.batch, "B")?,
            ];
            stream.dispatch(
                "mlp_tiled",
                pipeline,
                bytemuck::bytes_of(&params),
                &[
                    (1, g.input),
                    (2, g.w),
                    (3, bias),
                    (4, mask),
                    (5, out),
                    (7, out_mask),
                ],
                groups,
            )?;
        }
    }
    Ok(())
}

/// How [`prep_weights`] lays out W `[rows, cols]` (or `[cols, rows]` when
/// `transposed`): rows of `cols4` values (>= cols, a multiple of 4), scaled.
#[derive(Clone, Copy)]
struct Prep {
    rows: usize,
    cols: usize,
    transposed: bool,
    scale: f32,
    cols4: usize,
}

impl Prep {
    /// Rows padded to whole vec4s.
    fn new(rows: usize, cols: usize, transposed: bool, scale: f32) -> Self {
        Prep {
            rows,
            cols,
            transposed,
            scale,
            cols4: cols.div_ceil(4) * 4,
        }
    }
}

/// `[rows, cols4]` copy of `scale * w` laid out by `prep`, zero padding columns.
fn prep_weights(stream: &mut Stream, w: &Tensor, prep: Prep) -> Result<Tensor> {
    let Prep {
        rows,
        cols,
        transposed,
        scale,
        cols4,
    } = prep;
    let gpu = stream.gpu();
    let out = gpu.zeros("mlp.w_padded", &[rows, cols4], DType::F32)?;
    let total = rows * cols4;
    let params = PrepParams {
        rows: u32_of(rows, "rows")?,
        cols: u32_of(cols, "cols")?,
        cols4: u32_of(cols4, "cols")?,
        trans: transposed as u32,
        total: u32_of(total, "W size")?,
        scale,
        _pad: [0; 2],
    };
    let pipeline = gpu.pipeline(&shaders::MLP_BACKWARD, "mlp_prep_w", &[])?;
    stream.dispatch(
        "mlp_prep_w",
        pipeline,
        bytemuck::bytes_of(&params),
        &[(1, w), (5, &out)],
        grid_1d(total, shaders::MLP_BACKWARD_WG),
    )?;
    Ok(out)
}

/// W `[rows, cols]` with its rows padded to whole vec4s, in a 64 KiB
/// uniform block (the layout of the kernels' `wu`), or `None` when it does
/// not fit one. lavapipe compiles uniform-block loads to straight-line
/// gathers, where a storage load runs a branchy loop over the SIMD lanes.
pub(crate) fn weights_uniform(stream: &mut Stream, w: &Tensor) -> Result<Option<Tensor>> {
    let [rows, cols] = w.dims::<2>(OP, DType::F32)?;
    prepped_uniform(stream, w, Prep::new(rows, cols, false, 1.0))
}

/// [`prep_weights`]'s `[rows, cols4]` in a 64 KiB uniform block, or
/// `None` when it does not fit one (no prep pass where W already has that
/// layout).
fn prepped_uniform(stream: &mut Stream, w: &Tensor, prep: Prep) -> Result<Option<Tensor>> {
    let size = prep.rows * prep.cols4;
    if size > UBO_VEC4 * 4 {
        return Ok(None);
    }
    let padded = if !prep.transposed && prep.scale == 1.0 && prep.cols4 == prep.cols {
        w.clone()
    } else {
        prep_weights(stream, w, prep)?
    };
    let wu = uniform_block(stream.gpu());
    stream.copy(&padded, 0, &wu, 0, size)?;
    Ok(Some(wu))
}

/// Number of split-K partial sums for dW: a function of the shape (and the
/// binding limit) only, so results are reproducible.
fn dw_splits(gpu: &Gpu, d: Dims) -> usize {
    dw_splits_for(
        d.batch * d.p,
        d.cout,
        d.cin,
        gpu.info.max_storage_binding_bytes,
    )
}

fn dw_splits_for(points: usize, cout: usize, cin: usize, max_binding: u64) -> usize {
    let mut splits = points.div_ceil(4096).clamp(1, 64);
    let row_bytes = (cout * (cin + 1) * 4) as u64;
    while splits > 1 && splits as u64 * row_bytes > max_binding {
        splits /= 2;
    }
    splits
}

fn weight_grads(
    stream: &mut Stream,
    x: &Tensor,
    dy: &Tensor,
    mask: Option<&Tensor>,
    d: Dims,
    variant: MlpVariant,
    logits: Option<&Logits>,
) -> Result<(Tensor, Tensor)> {
    let gpu = stream.gpu();
    let splits = dw_splits(gpu, d);
    let part = gpu.zeros("mlp.dw_partials", &[splits, d.cout, d.cin + 1], DType::F32)?;
    let mask_t = mask.unwrap_or(dy);
    let mask_const = if mask.is_some() { 1.0 } else { 0.0 };
    match variant {
        MlpVariant::RegisterBlocked => {
            if !register_blocked_supported(gpu) {
                return Err(unsupported(gpu));
            }
            let p4 = d.p.div_ceil(4);
            let total = d.batch * p4;
            let steps = total.div_ceil(splits);
            gpu.check_loops(
                "mlp_dw",
                || {
                    format!(
                        "B = {}, P = {} points over {splits} splits ({} -> {} channels)",
                        d.batch, d.p, d.cin, d.cout
                    )
                },
                steps,
            )?;
            let params = DwParams::new(
                d,
                [(p4, "P/4"), (steps, "steps"), (total, "B*P/4")],
                logits.map_or(0, |l| l.classes as u32),
            )?;
            let (nbo, nbi) = (dw_blocks(d.cout), dw_blocks(d.cin));
            let entry = match (logits, d.p.is_multiple_of(4)) {
                (Some(_), true) => "mlp_dw_v4_logits",
                (None, true) => "mlp_dw_v4",
                (None, false) => "mlp_dw_v1",
                (Some(_), false) => {
                    return Err(shape_error(OP, "a head's dZ on load needs P % 4 == 0"));
                }
            };
            let pipeline = gpu.pipeline(
                &shaders::MLP,
                entry,
                &[
                    ("NBO", nbo as f64),
                    ("NBI", nbi as f64),
                    ("MASK", mask_const),
                ],
            )?;
            // One workgroup (`MLP_DW_WG` lanes) per split and block of
            // 8 NBO x 8 NBI channels of dW: the grid counts blocks, not lanes.
            let groups = [
                splits as u32,
                u32_of(d.cout.div_ceil(8 * nbo), "Cout/8")?,
                u32_of(d.cin.div_ceil(8 * nbi), "Cin/8")?,
            ];
            let mut bindings = vec![(1, x), (4, mask_t), (5, &part)];
            match logits {
                // mlp_dw_v4_logits computes dZ from these (no binding 2).
                Some(l) => bindings.extend([(8, l.grad), (10, l.v)]),
                None => bindings.push((2, dy)),
            }
            stream.dispatch(
                "mlp_dw",
                pipeline,
                bytemuck::bytes_of(&params),
                &bindings,
                groups,
            )?;
        }
        MlpVariant::Tiled => {
            if logits.is_some() {
                return Err(shape_error(OP, "a head's dZ on load needs RegisterBlocked"));
            }
            let total = d.batch * d.p;
            let steps = total.div_ceil(splits);
            let params = DwParams::new(d, [(steps, "steps"), (total, "B*P"), (0, "")], 0)?;
            let pipeline =
                gpu.pipeline(&shaders::MLP_TILED, "mlp_dw_tiled", &[("MASK", mask_const)])?;
            let groups = [
                u32_of((d.cin + 1).div_ceil(TILE), "Cin/64")?,
                u32_of(d.cout.div_ceil(TILE), "Cout/64")?,
                splits as u32,
            ];
            stream.dispatch(
                "mlp_dw_tiled",
                pipeline,
                bytemuck::bytes_of(&params),
                &[(1, x), (2, dy), (4, mask_t), (5, &part)],
                groups,
            )?;
        }
    }
    reduce_weight_partials(stream, &part, splits, d.cout, d.cin)
}

/// `(dW [cout, cin], db [cout])` from split-K partials `part [splits, cout, cin + 1]`
/// (column `cin` holds db), summed in split order: bit-reproducible.
pub(crate) fn reduce_weight_partials(
    stream: &mut Stream,
    part: &Tensor,
    splits: usize,
    cout: usize,
    cin: usize,
) -> Result<(Tensor, Tensor)> {
    part.expect(OP, &[splits, cout, cin + 1], DType::F32)?;
    let gpu = stream.gpu();
    let dw = gpu.zeros("mlp.dw", &[cout, cin], DType::F32)?;
    let db = gpu.zeros("mlp.db", &[cout], DType::F32)?;
    let total = cout * (cin + 1);
    let params = RedParams {
        n: u32_of(cout, "Cout")?,
        k: u32_of(cin, "Cin")?,
        splits: u32_of(splits, "splits")?,
        total: u32_of(total, "dW size")?,
    };
    let pipeline = gpu.pipeline(&shaders::MLP_BACKWARD, "mlp_reduce", &[])?;
    stream.dispatch(
        "mlp_reduce",
        pipeline,
        bytemuck::bytes_of(&params),
        &[(1, part), (5, &dw), (6, &db)],
        grid_1d(total, shaders::MLP_BACKWARD_WG),
    )?;
    Ok((dw, db))
}

pub mod cpu {
    //! CPU twins of the MLP kernels, same semantics.

    /// The shapes of a pointwise linear layer: X `[batch, cin, p]`, W `[cout, cin]`,
    /// b `[cout]`, Y `[batch, cout, p]`.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct LinearDims {
        /// Clouds.
        pub batch: usize,
        /// Input channels.
        pub cin: usize,
        /// Output channels.
        pub cout: usize,
        /// Points (columns) per cloud.
        pub p: usize,
    }

    impl LinearDims {
        /// X `[batch, cin, p]` into `cout` output channels.
        pub fn new(batch: usize, cin: usize, cout: usize, p: usize) -> Self {
            LinearDims {
                batch,
                cin,
                cout,
                p,
            }
        }
    }

    /// `Y = act(W X + b)`; each output sums in the kernels' order: bias first,
    /// then input channels ascending, in f32.
    ///
    /// ```
    /// use mechknow::ops::mlp::cpu::{linear_forward, LinearDims};
    /// // One sample, 2 input channels of 3 points, 1 output: relu(x0 - x1 + 0.5).
    /// let x = [1.0, 2.0, 3.0, 3.0, 1.0, 0.0];
    /// let dims = LinearDims { batch: 1, cin: 2, cout: 1, p: 3 };
    /// let y = linear_forward(&x, &[1.0, -1.0], &[0.5], dims, true);
    /// assert_eq!(y, [0.0, 1.5, 3.5]);
    /// ```
    pub fn linear_forward(
        x: &[f32],
        w: &[f32],
        b: &[f32],
        dims: LinearDims,
        relu: bool,
    ) -> Vec<f32> {
        let (batch, cin, cout, p) = (dims.batch, dims.cin, dims.cout, dims.p);
        assert_eq!(x.len(), batch * cin * p);
        assert_eq!(w.len(), cout * cin);
        assert_eq!(b.len(), cout);
        let mut y = vec![0f32; batch * cout * p];
        for bi in 0..batch {
            for o in 0..cout {
                let row = &mut y[(bi * cout + o) * p..][..p];
                row.fill(b[o]);
                for i in 0..cin {
                    let wv = w[o * cin + i];
                    let xr = &x[(bi * cin + i) * p..][..p];
                    for (acc, &xv) in row.iter_mut().zip(xr) {
                        *acc += wv * xv;
                    }
                }
                if relu {
                    for v in row.iter_mut() {
                        *v = v.max(0.0);
                    }
                }
            }
        }
        y
    }

    /// f64 sums (dW, db) as the f32 the kernels return.
    pub(crate) fn to_f32(sums: Vec<f64>) -> Vec<f32> {
        sums.into_iter().map(|v| v as f32).collect()
    }

    /// Returns `(dx [B, Cin, P], dw [Cout, Cin], db [Cout])` for upstream `dy`
    /// and forward output `y`: dZ = dY * (Y > 0) when `relu`; dX = W^T dZ
    /// (f32, output channels ascending, like the kernels); dW and db in f64.
    pub fn linear_backward(
        x: &[f32],
        w: &[f32],
        y: &[f32],
        dy: &[f32],
        dims: LinearDims,
        relu: bool,
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let (batch, cin, cout, p) = (dims.batch, dims.cin, dims.cout, dims.p);
        assert_eq!(x.len(), batch * cin * p);
        assert_eq!(w.len(), cout * cin);
        assert_eq!(y.len(), batch * cout * p);
        assert_eq!(dy.len(), batch * cout * p);
        let dz: Vec<f32> = dy
            .iter()
            .zip(y)
            .map(|(&g, &v)| if !relu || v > 0.0 { g } else { 0.0 })
            .collect();
        let mut dx = vec![0f32; batch * cin * p];
        let mut dw = vec![0f64; cout * cin];
        let mut db = vec![0f64; cout];
        for bi in 0..batch {
            for o in 0..cout {
                let dzr = &dz[(bi * cout + o) * p..][..p];
                db[o] += dzr.iter().map(|&v| v as f64).sum::<f64>();
                for i in 0..cin {
                    let xr = &x[(bi * cin + i) * p..][..p];
                    dw[o * cin + i] += dzr
                        .iter()
                        .zip(xr)
                        .map(|(&a, &b)| a as f64 * b as f64)
                        .sum::<f64>();
                    let wv = w[o * cin + i];
                    let dxr = &mut dx[(bi * cin + i) * p..][..p];
                    for (acc, &g) in dxr.iter_mut().zip(dzr) {
                        *acc += wv * g;
                    }
                }
            }
        }
        (dx, to_f32(dw), to_f32(db))
    }
}

#[cfg(test)]
mod loop_tests {
    use super::*;
    use crate::gpu::loops::SOFTWARE_LOOP_BUDGET as BUDGET;

    use crate::gpu::loops::assert_budget_edge as edge;

    #[test]
    fn fused_max_pool_accepts_k_x_cin_up_to_the_loop_budget() {
        // K = 512 (the fused kernel's largest): Cin = 1868 is the most it takes.
        edge(
            "mlp_max_pool",
            max_pool_iterations(512, 1_868),
            max_pool_iterations(512, 1_869),
        );
        assert!(max_pool_iterations(64, 128) < 1_000);
    }

    #[test]
    fn dw_accepts_point_steps_up_to_the_loop_budget() {
        let binding = 128 << 20;
        // 64 splits of 60000 vec4 steps: 15.36 million points.
        let at = dw_iterations(1, 4 * 64 * BUDGET, 8, 8, binding);
        edge(
            "mlp_dw",
            at,
            dw_iterations(1, 4 * 64 * BUDGET + 4, 8, 8, binding),
        );
        // W too large for 64 partial copies in one binding: fewer splits, more steps.
        assert_eq!(
            dw_iterations(1, 4 * 64 * 100, 8192, 8192, binding),
            64 * 100
        );
    }
}
