//! The two-branch PointNet++ on the GPU: forward (inference), and the loss
//! with every parameter gradient (training), recorded on streams; the host
//! only prepares inputs and reads back the results.
//!
//! Data flow (channel-major features `[B, C, points]`):
//! - SA1: FPS(xyz) -> ball query -> group `[xyz_rel, flag]` -> shared MLP -> max-pool;
//! - SA2: the same on the SA1 centres with the SA1 features (its first layer
//!   through `ops::grouped_linear`, without the grouped tensor);
//! - SA3: group_all -> shared MLP -> max over all points: the global feature `[B, C3, 1]`;
//! - FP3 / FP2 / FP1: a shared MLP on `[interpolated, skip]` (FP1's skip is
//!   `[xyz, flag]`), its first layer computed without the concatenation as
//!   `interp(W_coarse coarse) + W_skip skip + b` (see `feature_propagation_forward`);
//! - function head: conv + ReLU, dropout (training), conv -> logits `[B, classes, N]`;
//! - pose head from the global feature: FC + ReLU ..., FC -> `[B, states * 7]`.
//!
//! Batches are processed in micro-batches whose largest tensor fits the
//! adapter's storage-binding limit (lavapipe: 128 MiB) and whose activations
//! stay within a memory budget; each chunk's losses are weighted by its share
//! of the batch and the gradients summed in chunk order, which is the
//! full-batch math (up to float summation order) and bit-reproducible.

use std::time::Instant;

use super::config::ModelConfig;
use super::elementwise::{add_assign, relu_mask};
use super::input::{prepare_points, slice_inputs, turn_poses, HostInputs, Turn};
use super::params::{layer_specs, LayerSpec, NamedTensor, Parameters};
use crate::error::{Error, Result};
use crate::gpu::{DType, Gpu, Stream, Tensor};
use crate::ops::compact::{self, gather_columns, gather_columns_with, CompactPlan, Compaction};
use crate::ops::grouped_linear::{self, SplitWeight};
use crate::ops::loss::check_labels;
use crate::ops::pooled_linear::{
    self, pooled_linear_backward_masking_dx, pooled_linear_backward_ranges,
    pooled_linear_backward_with, pooled_linear_forward, pooled_linear_forward_ranges, PooledLayer,
};
use crate::ops::tensor::{join_columns, split_columns};
use crate::ops::{ball_query, dropout, fps, group, interpolate, inverse_index, loss, mlp, pool};

/// Activation memory a micro-batch may hold (forward tape and gradients), so
/// that paper-preset training stays well under 4 GB.
const CHUNK_MEMORY_BUDGET: u64 = 2 << 30;

/// Share of a stage's padded columns that group compaction must drop before
/// [`GroupCompaction::Auto`] uses it. Set, not tuned: lite's SA1 at 12-17%
/// measured within the VM's noise of the padded stage (an A/B against a
/// 20% threshold: 0.985x, 0.77-1.51), lite's SA2 at 33-43% 1.11x per step.
pub const COMPACTION_MIN_SAVING: f64 = 0.1;

/// Whether SA1 and SA2 run without the ball query's padding copies
/// (`ops::compact`): same pooled features, gradients up to summation order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GroupCompaction {
    /// Where the adapter runs the sparse pooled kernels (software adapters)
    /// and the stage drops at least [`COMPACTION_MIN_SAVING`] of its columns.
    #[default]
    Auto,
    /// Wherever the kernels allow (tests).
    Always,
    Never,
}

/// One training batch on the host.
pub struct Batch<'a> {
    /// `[B, N, 4]`: x, y, z, activated flag.
    pub points: &'a [f32],
    /// `[B, N]` class per point.
    pub labels: &'a [u32],
    /// `[B, states * 7]`.
    pub pose_targets: &'a [f32],
    pub batch: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct LossWeights {
    pub ce: f32,
    pub mse: f32,
    /// Per-class factors of the cross-entropy's point terms (empty: the
    /// paper's unweighted loss; see `ops::loss::softmax_cross_entropy`).
    pub class: Vec<f32>,
}

impl Default for LossWeights {
    /// The paper's 0.9 cross-entropy + 0.1 MSE, unweighted classes.
    fn default() -> Self {
        LossWeights {
            ce: 0.9,
            mse: 0.1,
            class: Vec::new(),
        }
    }
}

/// Batch means: `total = ce_weight * ce + mse_weight * mse`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossValues {
    pub ce: f64,
    pub mse: f64,
    pub total: f64,
}

/// Network outputs on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    /// `[B, N, classes]`.
    pub logits: Vec<f32>,
    /// `[B, states * 7]`.
    pub poses: Vec<f32>,
}

/// Layer index ranges of each stage in [`layer_specs`] order.
#[derive(Debug, Clone)]
struct Stages {
    sa1: std::ops::Range<usize>,
    sa2: std::ops::Range<usize>,
    sa3: std::ops::Range<usize>,
    fp3: std::ops::Range<usize>,
    fp2: std::ops::Range<usize>,
    fp1: std::ops::Range<usize>,
    head: std::ops::Range<usize>,
    pose: std::ops::Range<usize>,
}

fn stages(specs: &[LayerSpec]) -> Stages {
    let range = |prefix: &str| {
        let first = specs.iter().position(|l| l.name.starts_with(prefix));
        let first = first.expect("every stage has a layer");
        let count = specs.iter().filter(|l| l.name.starts_with(prefix)).count();
        first..first + count
    };
    Stages {
        sa1: range("sa1."),
        sa2: range("sa2."),
        sa3: range("sa3."),
        fp3: range("fp3."),
        fp2: range("fp2."),
        fp1: range("fp1."),
        head: range("head."),
        pose: range("pose."),
    }
}

/// Checks labels and pose targets of a batch.
pub(crate) fn check_targets(config: &ModelConfig, batch: &Batch) -> Result<()> {
    let n = config.num_points;
    let b = batch.batch;
    if batch.labels.len() != b * n {
        return Err(Error::Invalid(format!(
            "labels: expected [B = {b}, N = {n}] = {} values, got {}",
            b * n,
            batch.labels.len()
        )));
    }
    check_labels(batch.labels, config.classes).map_err(|e| Error::Invalid(e.to_string()))?;
    let k = config.pose_outputs();
    if batch.pose_targets.len() != b * k {
        return Err(Error::Invalid(format!(
            "pose_targets: expected [B = {b}, {k}] = {} values, got {}",
            b * k,
            batch.pose_targets.len()
        )));
    }
    if let Some(i) = batch.pose_targets.iter().position(|v| !v.is_finite()) {
        return Err(Error::Invalid(format!(
            "pose_targets: sample {}, value {} is {} (not finite)",
            i / k,
            i % k,
            batch.pose_targets[i]
        )));
    }
    Ok(())
}

/// The dropout seed of the micro-batch that starts at sample `first`: the
/// mask indexes elements within a chunk, so chunks need distinct seeds (the
/// first chunk keeps `seed`, so an unchunked batch uses it as given).
pub fn chunk_dropout_seed(seed: u32, first: usize) -> u32 {
    seed.wrapping_add((first as u32).wrapping_mul(0x9E37_79B9))
}

/// Wall milliseconds per stage, in first-seen order.
pub type StageTimes = Vec<(String, f64)>;

/// Records streams, optionally cutting them at stage boundaries to time each stage.
pub(crate) struct Recorder<'g> {
    gpu: &'g Gpu,
    stream: Option<Stream<'g>>,
    /// Per-stage wall milliseconds (submit and wait at every mark) when profiling.
    profile: Option<Vec<(String, f64)>>,
    since: Instant,
}

impl<'g> Recorder<'g> {
    pub fn new(gpu: &'g Gpu, profile: bool) -> Self {
        Recorder {
            gpu,
            stream: Some(Stream::new(gpu)),
            profile: profile.then(Vec::new),
            since: Instant::now(),
        }
    }

    pub fn s(&mut self) -> &mut Stream<'g> {
        self.stream.get_or_insert_with(|| Stream::new(self.gpu))
    }

    /// Ends stage `name`: when profiling, runs what was recorded and adds its time.
    pub fn mark(&mut self, name: &str) -> Result<()> {
        let Some(profile) = self.profile.as_mut() else {
            return Ok(());
        };
        if let Some(s) = self.stream.take() {
            s.submit_and_wait()?;
        }
        let ms = self.since.elapsed().as_secs_f64() * 1e3;
        match profile.iter_mut().find(|(n, _)| n == name) {
            Some(slot) => slot.1 += ms,
            None => profile.push((name.to_string(), ms)),
        }
        self.since = Instant::now();
        Ok(())
    }

    /// Submits what is left and waits (bounds memory: one chunk in flight).
    pub fn flush(&mut self) -> Result<()> {
        if let Some(s) = self.stream.take() {
            s.submit()?;
        }
        self.gpu.wait()?;
        self.since = Instant::now();
        Ok(())
    }

    pub fn take_profile(&mut self) -> Vec<(String, f64)> {
        self.profile.take().unwrap_or_default()
    }
}

/// Forward tensors kept for the backward pass.
struct Tape {
    g1: Tensor,
    /// Each set abstraction's layer outputs but the last, and the last one
    /// where the forward kept it (the dense pooled_linear variant).
    sa1: Vec<Tensor>,
    sa1_last: Option<Tensor>,
    /// Pooled SA1 features `[B, C1, S1]` and their arg-max.
    f1: Tensor,
    argmax1: Tensor,
    /// SA1 and SA2 where they ran compacted (then `g1`, `sa*` and `argmax*`
    /// are flat; SA2's first output `sa2[0]` too).
    compact1: Option<CompactedStage>,
    /// SA2's first layer (the SA1 features `f1` are its input): its groups,
    /// their `xyz - centre` `[B, 3, S2 * K2]` and the split weight.
    nb2: Tensor,
    rel2: Tensor,
    w2: SplitWeight,
    sa2: Vec<Tensor>,
    sa2_last: Option<Tensor>,
    f2: Tensor,
    argmax2: Tensor,
    compact2: Option<CompactedStage>,
    g3: Tensor,
    sa3: Vec<Tensor>,
    sa3_last: Option<Tensor>,
    argmax3: Tensor,
    /// Global feature `[B, C3, 1]`.
    f3: Tensor,
    fp3: FpTape,
    fp2: FpTape,
    fp1: FpTape,
    /// Head hidden layer after ReLU and dropout (training) or ReLU alone.
    head_hidden: Tensor,
    logits: Tensor,
    pose: Vec<Tensor>,
}

/// What the backward of one feature propagation needs.
struct FpTape {
    /// The coarse features interpolated `[B, Ca, M]` and the skip features
    /// `[B, Cb, N]` (the layer input is `[interpolated; skip]`).
    coarse: Tensor,
    skip: Tensor,
    /// The first layer's weight split by columns: `[Cout, Ca]`, `[Cout, Cb]`.
    w_coarse: Tensor,
    w_skip: Tensor,
    /// Three nearest coarse points of each fine point and their weights.
    nn: (Tensor, Tensor),
    /// Every layer's output.
    outs: Vec<Tensor>,
}

impl FpTape {
    fn last(&self) -> &Tensor {
        self.outs.last().expect("a stage has at least one layer")
    }
}

fn compacted(maps: Option<Compaction>, flat_pooled: Option<Tensor>) -> Option<CompactedStage> {
    Some(CompactedStage {
        maps: maps?,
        flat_pooled: flat_pooled?,
    })
}

/// The gradient a stage's backward returns w.r.t. its input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum InputGrad {
    /// None (the network input).
    Skip,
    Plain,
    /// The input is a ReLU output: its gradient leaves multiplied by
    /// `(input > 0)`, ready as the dZ of the layer that produced it.
    ReluMasked,
}

/// A set abstraction's forward outputs (see `Model::set_abstraction_forward`).
struct SaOutputs {
    hidden: Vec<Tensor>,
    last: Option<Tensor>,
    /// `[B, C, S]` in every layout.
    pooled: Tensor,
    /// Flat `[1, C, G]` in a compacted stage.
    argmax: Tensor,
    /// A compacted stage's pooled output, flat `[1, C, G]`.
    flat_pooled: Option<Tensor>,
}

/// A compacted stage as its backward needs it: the maps and the flat pooled output.
struct CompactedStage {
    maps: Compaction,
    flat_pooled: Tensor,
}

/// The network: its configuration and the parameters on the GPU.
pub struct Model {
    pub config: ModelConfig,
    specs: Vec<LayerSpec>,
    stages: Stages,
    /// In [`super::params::parameter_shapes`] order.
    pub params: Vec<Tensor>,
    /// Samples per micro-batch; `None`: the largest that [`Model::auto_micro_batch`] allows.
    pub micro_batch: Option<usize>,
    pub compaction: GroupCompaction,
}

impl Model {
    /// Uploads `params` (checked against `config`).
    pub fn new(gpu: &Gpu, config: &ModelConfig, params: &Parameters) -> Result<Model> {
        config.validate()?;
        config.check_adapter(gpu)?;
        params.check(config)?;
        let specs = layer_specs(config);
        let tensors = params
            .tensors
            .iter()
            .map(|t| gpu.upload_f32(&t.name, &t.data, &t.shape))
            .collect::<Result<Vec<_>>>()?;
        Ok(Model {
            config: config.clone(),
            stages: stages(&specs),
            specs,
            params: tensors,
            micro_batch: None,
            compaction: GroupCompaction::default(),
        })
    }

    /// A freshly initialised model (see `params` for the scheme).
    pub fn init(gpu: &Gpu, config: &ModelConfig, seed: u64) -> Result<Model> {
        Model::new(gpu, config, &Parameters::init(config, seed))
    }

    /// Reads every parameter back.
    pub fn params_to_host(&self, gpu: &Gpu) -> Result<Parameters> {
        let names = super::params::parameter_shapes(&self.config);
        let tensors = names
            .into_iter()
            .zip(&self.params)
            .map(|((name, shape), t)| {
                Ok(NamedTensor {
                    name,
                    shape,
                    data: gpu.read_f32(t)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Parameters { tensors })
    }

    /// Overwrites the GPU parameters (checked against the config).
    pub fn load_params(&self, gpu: &Gpu, params: &Parameters) -> Result<()> {
        params.check(&self.config)?;
        for (t, host) in self.params.iter().zip(&params.tensors) {
            gpu.write_f32(t, &host.data)?;
        }
        Ok(())
    }

    pub fn layer_specs(&self) -> &[LayerSpec] {
        &self.specs
    }

    /// Elements per sample of the largest tensor and of all activations a
    /// training micro-batch holds (forward tape plus gradients, approximately).
    fn per_sample_elements(&self) -> (usize, usize) {
        let c = &self.config;
        let w = c.widths();
        let q1 = c.sa1.npoint * c.sa1.nsample;
        let q2 = c.sa2.npoint * c.sa2.nsample;
        fn widths(cin: usize, mlp: &[usize]) -> impl Iterator<Item = usize> + '_ {
            std::iter::once(cin).chain(mlp.iter().copied())
        }
        let levels = [
            (q1, widths(4, &c.sa1.mlp).collect::<Vec<_>>()),
            (q2, widths(3 + w.sa1, &c.sa2.mlp).collect()),
            (c.sa2.npoint, widths(3 + w.sa2, &c.sa3.mlp).collect()),
            // FP stages store their layer outputs only (no concatenated input).
            (c.sa2.npoint, c.fp3.clone()),
            (c.sa1.npoint, c.fp2.clone()),
            (c.num_points, c.fp1.clone()),
            (
                c.num_points,
                vec![w.fp1, c.head_hidden, c.head_hidden, c.classes],
            ),
        ];
        let largest = levels
            .iter()
            .map(|(p, ws)| p * ws.iter().max().copied().unwrap_or(0))
            .max()
            .unwrap_or(1);
        // Activations and their gradients: twice the tape.
        let total = 2 * levels
            .iter()
            .map(|(p, ws)| p * ws.iter().sum::<usize>())
            .sum::<usize>();
        (largest, total)
    }

    /// The largest micro-batch whose tensors fit the binding limit and the memory budget.
    pub fn auto_micro_batch(&self, gpu: &Gpu) -> usize {
        let (largest, total) = self.per_sample_elements();
        let binding = gpu
            .info
            .max_storage_binding_bytes
            .min(gpu.limits.max_buffer_size);
        let by_binding = binding / (largest as u64 * 4).max(1);
        let by_memory = CHUNK_MEMORY_BUDGET / (total as u64 * 4).max(1);
        by_binding.min(by_memory).max(1) as usize
    }

    /// Equal chunks (the last may be smaller) of at most the micro-batch size.
    pub fn chunks(&self, gpu: &Gpu, batch: usize) -> Vec<std::ops::Range<usize>> {
        let fit = self
            .micro_batch
            .unwrap_or_else(|| self.auto_micro_batch(gpu))
            .clamp(1, batch.max(1));
        let count = batch.div_ceil(fit);
        let size = batch.div_ceil(count.max(1));
        (0..batch)
            .step_by(size.max(1))
            .map(|s| s..(s + size).min(batch))
            .collect()
    }

    fn wb(&self, layer: usize) -> (&Tensor, &Tensor) {
        (&self.params[2 * layer], &self.params[2 * layer + 1])
    }

    /// Shared MLP over `layers`: the output of every layer.
    fn mlp_forward(
        &self,
        s: &mut Stream,
        x: &Tensor,
        layers: std::ops::Range<usize>,
    ) -> Result<Vec<Tensor>> {
        let mut outs: Vec<Tensor> = Vec::with_capacity(layers.len());
        for l in layers {
            let (w, b) = self.wb(l);
            let input = outs.last().unwrap_or(x);
            let y = mlp::linear_forward(s, input, w, b, self.specs[l].relu)?;
            outs.push(y);
        }
        Ok(outs)
    }

    /// A set abstraction's shared MLP over `layers` and its max-pool over
    /// groups of `nsample` columns: the outputs of the layers but the last,
    /// the last one where kept, and (pooled, arg-max). The last layer and the
    /// pool go through `pooled_linear`, which on software adapters never
    /// stores the full last-layer output.
    ///
    /// With `compact`, `x` is the stage's flat `[1, C, P]` input and the last
    /// layer pools class by class; `pooled` comes back as `[B, C, S]`.
    fn set_abstraction_forward(
        &self,
        s: &mut Stream,
        x: &Tensor,
        layers: std::ops::Range<usize>,
        nsample: usize,
        compact: Option<&Compaction>,
    ) -> Result<SaOutputs> {
        let last = layers.end - 1;
        let hidden = self.mlp_forward(s, x, layers.start..last)?;
        let (w, b) = self.wb(last);
        let input = hidden.last().unwrap_or(x);
        let relu = self.specs[last].relu;
        if let Some(k) = compact {
            let groups = k.plan.batch * k.plan.groups;
            let (flat, argmax) =
                pooled_linear_forward_ranges(s, input, w, b, relu, &k.plan.ranges, groups)?;
            let pooled = gather_columns(s, &flat, &k.groups_from_flat)?;
            return Ok(SaOutputs {
                hidden,
                last: None,
                pooled,
                argmax,
                flat_pooled: Some(flat),
            });
        }
        let out = pooled_linear_forward(s, input, w, b, nsample, relu)?;
        Ok(SaOutputs {
            hidden,
            last: out.y,
            pooled: out.pooled,
            argmax: out.argmax,
            flat_pooled: None,
        })
    }

    /// Whether a stage of `layers` (the last pooling `nsample` columns) may
    /// run compacted here at all.
    fn compaction_supported(
        &self,
        s: &Stream,
        layers: &std::ops::Range<usize>,
        nsample: usize,
    ) -> bool {
        let cin = self.specs[layers.end - 1].cin;
        self.compaction != GroupCompaction::Never
            && compact::unit_for(nsample).is_some()
            && pooled_linear::default_variant(s, nsample) == pooled_linear::PooledVariant::Sparse
            && pooled_linear::compact_supported(s, nsample, cin)
    }

    /// The compaction of each ball-query stage in `stages` (groups `nb`
    /// `[B, S, K]`, layers, K) that may and should run compacted: one
    /// read-back of the group lengths of all of them (it submits and waits
    /// for what `rec` holds).
    fn plan_compactions(
        &self,
        rec: &mut Recorder,
        gpu: &Gpu,
        stages: &[(&Tensor, std::ops::Range<usize>, usize)],
    ) -> Result<Vec<Option<Compaction>>> {
        // Every eligible stage's lengths go into one tensor: one read-back.
        let mut at = Vec::with_capacity(stages.len());
        let mut parts = Vec::new();
        let mut total = 0;
        for (nb, layers, k) in stages {
            let s = rec.s();
            if self.compaction_supported(s, layers, *k) {
                let len = compact::group_lengths(s, nb)?;
                at.push(Some(total));
                total += len.len();
                parts.push(len);
            } else {
                at.push(None);
            }
        }
        if parts.is_empty() {
            return Ok(stages.iter().map(|_| None).collect());
        }
        let all = gpu.output("group_lengths.all", &[total], DType::U32)?;
        let s = rec.s();
        let mut offset = 0;
        for len in &parts {
            s.copy(len, 0, &all, offset, len.len())?;
            offset += len.len();
        }
        rec.flush()?;
        let lengths = gpu.read_u32(&all)?;
        let mut out = Vec::with_capacity(stages.len());
        for ((nb, _, k), at) in stages.iter().zip(at) {
            let Some(at) = at else {
                out.push(None);
                continue;
            };
            let [b, groups, _] = nb.dims::<3>("plan_compactions", DType::U32)?;
            let unit = compact::unit_for(*k).ok_or_else(|| {
                Error::Invalid(format!("internal: no compaction unit for K = {k}"))
            })?;
            let plan = CompactPlan::new(&lengths[at..at + b * groups], b, groups, *k, unit)?;
            let worth = match self.compaction {
                GroupCompaction::Always => true,
                _ => plan.saving() >= COMPACTION_MIN_SAVING,
            };
            out.push(if worth {
                Some(Compaction::upload(gpu, plan)?)
            } else {
                None
            });
        }
        Ok(out)
    }

    /// Backward of [`Self::mlp_forward`]: stores each layer's (dW, db) in
    /// `grads` and returns the gradient w.r.t. `x` as `input` asks. `dy` is the
    /// gradient w.r.t. the last output, with that layer's ReLU derivative
    /// already applied when `dy_masked`. Each dX leaves multiplied by the ReLU
    /// derivative of the layer below (`linear_backward_masking_dx`), so no
    /// layer reads its mask twice.
    #[allow(clippy::too_many_arguments)]
    fn mlp_backward(
        &self,
        s: &mut Stream,
        x: &Tensor,
        outs: &[Tensor],
        layers: std::ops::Range<usize>,
        (dy, dy_masked): (Tensor, bool),
        input: InputGrad,
        grads: &mut [Option<Tensor>],
    ) -> Result<Tensor> {
        let variant = mlp::default_variant(s);
        let (mut d, mut d_masked) = (dy, dy_masked);
        for (i, l) in layers.clone().enumerate().rev() {
            let below = if i == 0 { x } else { &outs[i - 1] };
            let (w, _) = self.wb(l);
            let relu = self.specs[l].relu && !d_masked;
            let mask_below = if i == 0 {
                input == InputGrad::ReluMasked
            } else {
                self.specs[l - 1].relu
            };
            let g = if mask_below {
                mlp::linear_backward_masking_dx(
                    s,
                    below,
                    w,
                    &outs[i],
                    &d,
                    relu,
                    (below, 1.0),
                    variant,
                )?
            } else {
                let need_dx = i > 0 || input != InputGrad::Skip;
                mlp::linear_backward_with(s, below, w, &outs[i], &d, relu, need_dx, variant)?
            };
            grads[2 * l] = Some(g.dw);
            grads[2 * l + 1] = Some(g.db);
            (d, d_masked) = (g.dx, mask_below);
        }
        Ok(d)
    }

    /// Backward of a set abstraction's shared MLP and max-pool: the last layer
    /// and the pool together by the sparse kernel (only arg-max columns carry
    /// gradient), the others by [`Self::mlp_backward`]. `pooled` is (pooled
    /// output, arg-max, neighbours per group); returns the gradient w.r.t. `x`
    /// as `input` asks. A compacted stage (`compact`) takes `d_pooled`
    /// `[B, C, S]` and works on and returns flat tensors.
    #[allow(clippy::too_many_arguments)]
    fn set_abstraction_backward(
        &self,
        s: &mut Stream,
        x: &Tensor,
        (outs, last_out): (&[Tensor], Option<&Tensor>),
        pooled: (&Tensor, &Tensor, usize),
        layers: std::ops::Range<usize>,
        d_pooled: &Tensor,
        input: InputGrad,
        grads: &mut [Option<Tensor>],
        compact: Option<&CompactedStage>,
    ) -> Result<Tensor> {
        let last = layers.end - 1;
        // Layers of the stage; `outs` holds all outputs but the last.
        let n = outs.len() + 1;
        let mut layer = PooledLayer {
            x: outs.last().unwrap_or(x),
            w: self.wb(last).0,
            y: last_out,
            pooled: pooled.0,
            argmax: pooled.1,
            nsample: pooled.2,
            relu: self.specs[last].relu,
        };
        // dX leaves with the ReLU derivative of the layer below (or of the
        // stage input) applied, as in `mlp_backward`.
        let mask_below = if n > 1 {
            self.specs[last - 1].relu
        } else {
            input == InputGrad::ReluMasked
        };
        let need_dx = input != InputGrad::Skip || n > 1;
        let variant = pooled_linear::default_variant(s, layer.nsample);
        let g = if let Some(c) = compact {
            let d_flat = gather_columns(s, d_pooled, &c.maps.flat_groups)?;
            layer.pooled = &c.flat_pooled;
            let mask = mask_below.then_some(layer.x);
            let ranges = &c.maps.plan.ranges;
            pooled_linear_backward_ranges(s, &layer, &d_flat, ranges, mask, need_dx)?
        } else if mask_below {
            pooled_linear_backward_masking_dx(s, &layer, d_pooled, layer.x, variant)?
        } else {
            pooled_linear_backward_with(s, &layer, d_pooled, need_dx, variant)?
        };
        grads[2 * last] = Some(g.dw);
        grads[2 * last + 1] = Some(g.db);
        if n == 1 {
            return Ok(g.dx);
        }
        let dy = (g.dx, mask_below);
        self.mlp_backward(s, x, outs, layers.start..last, dy, input, grads)
    }

    /// SA2's shared MLP on the groups `nb2` of the SA1 points (features `f1`,
    /// `rel2` = their `xyz - centre`): the split first-layer weight and the
    /// output of every layer. The first layer goes through `grouped_linear`,
    /// which multiplies the SA1 features once per SA1 point instead of once per
    /// group member (~32x fewer products in the paper network): an
    /// implementation deviation (README, operators) with the dense layer's
    /// math up to float summation order; the CPU reference (`nn::cpu`) keeps
    /// the dense formulation.
    ///
    /// With `compact`, the first layer stores its output in the flat layout
    /// (`grouped_linear_compacted`) and the rest of the stage runs compacted.
    fn sa2_forward(
        &self,
        s: &mut Stream,
        f1: &Tensor,
        nb2: &Tensor,
        rel2: &Tensor,
        compact: Option<&Compaction>,
    ) -> Result<(SplitWeight, SaOutputs)> {
        let layers = self.stages.sa2.clone();
        let (w, b) = self.wb(layers.start);
        let split = grouped_linear::split_weight(s, w)?;
        let relu = self.specs[layers.start].relu;
        // A one-layer SA2 is never compacted (see record_forward).
        let flat = compact.filter(|_| layers.len() > 1);
        let y0 = grouped_linear::forward(s, f1, nb2, rel2, &split, b, relu, flat)?;
        let nsample = self.config.sa2.nsample;
        if layers.len() == 1 {
            // The first layer is the last: the plain pool (its backward too).
            let (pooled, argmax) = pool::max_pool(s, &y0, nsample)?;
            let hidden = vec![y0];
            return Ok((
                split,
                SaOutputs {
                    hidden,
                    last: None,
                    pooled,
                    argmax,
                    flat_pooled: None,
                },
            ));
        }
        let rest = layers.start + 1..layers.end;
        let mut rest = self.set_abstraction_forward(s, &y0, rest, nsample, compact)?;
        rest.hidden.insert(0, y0);
        Ok((split, rest))
    }

    /// Backward of SA2's first layer from the gradient w.r.t. its output, with
    /// the layer's ReLU derivative already applied when it has one: stores its
    /// (dW, db) and returns the gradient w.r.t. the SA1 features.
    fn sa2_first_layer_backward(
        &self,
        s: &mut Stream,
        t: &Tape,
        dz: Tensor,
        grads: &mut [Option<Tensor>],
    ) -> Result<Tensor> {
        let first = self.stages.sa2.start;
        let inverse = inverse_index::build(s, &t.nb2, self.config.sa1.npoint)?;
        let compact = t.compact2.as_ref().map(|c| &c.maps);
        let g = grouped_linear::backward(s, &t.f1, &t.rel2, &inverse, &t.w2, &dz, true, compact)?;
        grads[2 * first] = Some(g.dw);
        grads[2 * first + 1] = Some(g.db);
        Ok(g.dx)
    }

    /// A feature propagation over `layers`: the first layer's input is
    /// `[interpolate(coarse); skip]`, computed as
    /// `interpolate(W_coarse coarse) + W_skip skip + b` before its activation.
    /// Interpolation is linear, so that is the same layer (up to float
    /// rounding) with its interpolated part multiplied at the M coarse
    /// points instead of the N fine ones, and no concatenated input is
    /// stored: FP3's 512 global channels are multiplied once per cloud, not
    /// at each of its 256 points (pointnet2-ops.md concatenates first).
    fn feature_propagation_forward(
        &self,
        s: &mut Stream,
        coarse: &Tensor,
        skip: &Tensor,
        nn: (Tensor, Tensor),
        layers: std::ops::Range<usize>,
    ) -> Result<FpTape> {
        let first = layers.start;
        let (w, b) = self.wb(first);
        let [_, ca, _] = coarse.dims::<3>("feature_propagation", DType::F32)?;
        let (w_coarse, w_skip) = split_columns(s, w, ca)?;
        let z = mlp::linear_forward_no_bias(s, coarse, &w_coarse)?;
        let y0 = mlp::linear_forward(s, skip, &w_skip, b, false)?;
        let relu = self.specs[first].relu;
        interpolate::interpolate_accumulate(s, &z, &nn.0, &nn.1, &y0, relu)?;
        let rest = self.mlp_forward(s, &y0, first + 1..layers.end)?;
        let mut outs = vec![y0];
        outs.extend(rest);
        Ok(FpTape {
            coarse: coarse.clone(),
            skip: skip.clone(),
            w_coarse,
            w_skip,
            nn,
            outs,
        })
    }

    /// Backward of [`Self::feature_propagation_forward`] from `dy`, the
    /// gradient w.r.t. the last output (its ReLU derivative applied when
    /// `dy_masked`): stores the stage's (dW, db) and returns the gradient
    /// w.r.t. the coarse features, multiplied by `(coarse > 0)` when
    /// `mask_coarse`, and w.r.t. the skip features when `skip_grad`.
    fn feature_propagation_backward(
        &self,
        s: &mut Stream,
        t: &FpTape,
        layers: std::ops::Range<usize>,
        (dy, dy_masked): (Tensor, bool),
        (mask_coarse, skip_grad): (bool, bool),
        grads: &mut [Option<Tensor>],
    ) -> Result<(Tensor, Option<Tensor>)> {
        let first = layers.start;
        let relu = self.specs[first].relu;
        // dZ of the first layer: the gradient w.r.t. its output, masked.
        let dz = if layers.len() > 1 {
            let input = if relu {
                InputGrad::ReluMasked
            } else {
                InputGrad::Plain
            };
            let rest = first + 1..layers.end;
            let upper = (dy, dy_masked);
            self.mlp_backward(s, &t.outs[0], &t.outs[1..], rest, upper, input, grads)?
        } else if relu && !dy_masked {
            relu_mask(s, &dy, &t.outs[0])?
        } else {
            dy
        };
        let variant = mlp::default_variant(s);
        // The skip part at the fine points: dW_skip, db and d(skip).
        let y0 = &t.outs[0];
        let g_skip =
            mlp::linear_backward_with(s, &t.skip, &t.w_skip, y0, &dz, false, skip_grad, variant)?;
        // The interpolated part: dZ gathered back to the coarse points, then
        // dW_coarse and d(coarse) there. Without a ReLU the `y` argument
        // only gives the shape, which dz_coarse has.
        let [_, cout, _] = dz.dims::<3>("feature_propagation", DType::F32)?;
        let m = t.coarse.shape[2];
        let (idx, weight) = (&t.nn.0, &t.nn.1);
        let dz_coarse = interpolate::interpolate_backward(s, &dz, 0, cout, idx, weight, m)?;
        let (x, w) = (&t.coarse, &t.w_coarse);
        let g_coarse = if mask_coarse {
            let mask = (x, 1.0);
            mlp::linear_backward_masking_dx(s, x, w, &dz_coarse, &dz_coarse, false, mask, variant)?
        } else {
            mlp::linear_backward_with(s, x, w, &dz_coarse, &dz_coarse, false, true, variant)?
        };
        let name = format!("{}.grad", self.specs[first].name);
        grads[2 * first] = Some(join_columns(s, &g_coarse.dw, &g_skip.dw, &name)?);
        grads[2 * first + 1] = Some(g_skip.db);
        Ok((g_coarse.dx, skip_grad.then_some(g_skip.dx)))
    }

    /// Records the forward pass of one micro-batch; `dropout_seed` enables dropout.
    fn record_forward(
        &self,
        rec: &mut Recorder,
        gpu: &Gpu,
        inp: &HostInputs,
        dropout_seed: Option<u32>,
    ) -> Result<Tape> {
        let c = &self.config;
        let (b, n) = (inp.batch, c.num_points);
        let xyz = gpu.upload_f32("input.xyz", &inp.xyz, &[b, n, 3])?;
        let flag = gpu.upload_f32("input.flag", &inp.flag, &[b, 1, n])?;
        let l0 = gpu.upload_f32("input.xyz_flag", &inp.l0, &[b, 4, n])?;

        // Sampling and grouping of SA1 and SA2 (they depend on xyz only),
        // then the stages' compaction plans.
        let s = rec.s();
        let i1 = fps::farthest_point_sampling(s, &xyz, c.sa1.npoint)?;
        let c1 = group::gather_points(s, &xyz, &i1)?;
        let nb1 = ball_query::ball_query(s, &xyz, &c1, c.network_radius(&c.sa1), c.sa1.nsample)?;
        let i2 = fps::farthest_point_sampling(s, &c1, c.sa2.npoint)?;
        let c2 = group::gather_points(s, &c1, &i2)?;
        let nb2 = ball_query::ball_query(s, &c1, &c2, c.network_radius(&c.sa2), c.sa2.nsample)?;
        // SA2's first layer runs padded; compacting a one-layer SA2 would save nothing.
        let sa2_layers = self.stages.sa2.clone();
        let sa2_compactable = if sa2_layers.len() > 1 {
            sa2_layers.start + 1..sa2_layers.end
        } else {
            0..0
        };
        let mut plans = if sa2_compactable.is_empty() {
            self.plan_compactions(rec, gpu, &[(&nb1, self.stages.sa1.clone(), c.sa1.nsample)])?
        } else {
            self.plan_compactions(
                rec,
                gpu,
                &[
                    (&nb1, self.stages.sa1.clone(), c.sa1.nsample),
                    (&nb2, sa2_compactable, c.sa2.nsample),
                ],
            )?
        };
        plans.resize_with(2, || None);
        let k2 = plans.pop().flatten();
        let k1 = plans.pop().flatten();
        rec.mark("forward sampling")?;
        // SA1.
        let s = rec.s();
        let g1 = group::group_points(s, &xyz, &c1, Some(&flag), &nb1)?;
        let g1 = match &k1 {
            Some(k) => gather_columns_with(s, &g1, &k.flat_from_padded, true)?,
            None => g1,
        };
        let sa1 = self.set_abstraction_forward(
            s,
            &g1,
            self.stages.sa1.clone(),
            c.sa1.nsample,
            k1.as_ref(),
        )?;
        let f1 = sa1.pooled;
        rec.mark("forward sa1")?;
        // SA2.
        let s = rec.s();
        let rel2 = group::group_points(s, &c1, &c2, None, &nb2)?;
        let (w2, sa2) = self.sa2_forward(s, &f1, &nb2, &rel2, k2.as_ref())?;
        let f2 = sa2.pooled;
        rec.mark("forward sa2")?;
        // SA3: one group of all SA2 points.
        let s = rec.s();
        let g3 = group::group_all(s, &c2, Some(&f2))?;
        let sa3 =
            self.set_abstraction_forward(s, &g3, self.stages.sa3.clone(), c.sa2.npoint, None)?;
        let f3 = sa3.pooled;
        rec.mark("forward sa3")?;
        // FP3: the single global point (at the origin) spreads to every SA2 point.
        let s = rec.s();
        let origin = gpu.zeros("sa3.centre", &[b, 1, 3], DType::F32)?;
        let nn3 = interpolate::three_nn(s, &c2, &origin)?;
        let fp3 = self.feature_propagation_forward(s, &f3, &f2, nn3, self.stages.fp3.clone())?;
        rec.mark("forward fp3")?;
        // FP2.
        let s = rec.s();
        let nn2 = interpolate::three_nn(s, &c1, &c2)?;
        let fp2 =
            self.feature_propagation_forward(s, fp3.last(), &f1, nn2, self.stages.fp2.clone())?;
        rec.mark("forward fp2")?;
        // FP1: skip features [xyz, flag].
        let s = rec.s();
        let nn1 = interpolate::three_nn(s, &xyz, &c1)?;
        let fp1 =
            self.feature_propagation_forward(s, fp2.last(), &l0, nn1, self.stages.fp1.clone())?;
        rec.mark("forward fp1")?;
        // Function head.
        let s = rec.s();
        let head = self.stages.head.clone();
        let (w0, b0) = self.wb(head.start);
        let fp1_out = fp1.last();
        // Dropout rides on head.0's output stores (bit-identical to the
        // separate kernel, one pass over the hidden layer fewer).
        let head_hidden = match dropout_seed {
            Some(seed) if c.dropout > 0.0 => {
                let variant = mlp::default_variant(s);
                let rate = (c.dropout, seed);
                mlp::linear_forward_dropout_with(s, fp1_out, w0, b0, true, rate, variant)?
            }
            _ => mlp::linear_forward(s, fp1_out, w0, b0, true)?,
        };
        let (w1, b1) = self.wb(head.start + 1);
        let logits = mlp::linear_forward(s, &head_hidden, w1, b1, false)?;
        rec.mark("forward head")?;
        // Pose head on the global feature (P = 1).
        let s = rec.s();
        let pose = self.mlp_forward(s, &f3, self.stages.pose.clone())?;
        rec.mark("forward pose")?;
        Ok(Tape {
            g1,
            sa1: sa1.hidden,
            sa1_last: sa1.last,
            f1,
            argmax1: sa1.argmax,
            compact1: compacted(k1, sa1.flat_pooled),
            nb2,
            rel2,
            w2,
            sa2: sa2.hidden,
            sa2_last: sa2.last,
            f2,
            argmax2: sa2.argmax,
            compact2: compacted(k2, sa2.flat_pooled),
            g3,
            sa3: sa3.hidden,
            sa3_last: sa3.last,
            argmax3: sa3.argmax,
            f3,
            fp3,
            fp2,
            fp1,
            head_hidden,
            logits,
            pose,
        })
    }

    /// Inference (no dropout): logits `[B, N, classes]` and poses `[B, states * 7]`.
    pub fn forward(&self, gpu: &Gpu, points: &[f32], batch: usize) -> Result<Outputs> {
        let inp = prepare_points(&self.config, points, batch)?;
        let (n, k, p) = (
            self.config.num_points,
            self.config.classes,
            self.config.pose_outputs(),
        );
        let mut logits = Vec::with_capacity(batch * n * k);
        let mut poses = Vec::with_capacity(batch * p);
        for range in self.chunks(gpu, batch) {
            let part = slice_inputs(&inp, n, range);
            let mut rec = Recorder::new(gpu, false);
            let tape = self.record_forward(&mut rec, gpu, &part, None)?;
            rec.flush()?;
            let l = gpu.read_f32(&tape.logits)?;
            // [b, K, N] -> [b, N, K].
            for bi in 0..part.batch {
                for j in 0..n {
                    logits.extend((0..k).map(|c| l[(bi * k + c) * n + j]));
                }
            }
            poses.extend(gpu.read_f32(tape.pose.last().expect("non-empty"))?);
        }
        turn_poses(&mut poses, &inp.yaw, &inp.single, Turn::Back);
        Ok(Outputs { logits, poses })
    }

    /// Loss of `batch` and the gradient of the weighted total w.r.t. every
    /// parameter (in parameter order), with dropout seeded by `dropout_seed`.
    pub fn loss_and_gradients(
        &self,
        gpu: &Gpu,
        batch: &Batch,
        weights: &LossWeights,
        dropout_seed: u32,
    ) -> Result<(LossValues, Vec<Tensor>)> {
        self.loss_and_gradients_profiled(gpu, batch, weights, dropout_seed, false)
            .map(|(l, g, _)| (l, g))
    }

    /// [`Self::loss_and_gradients`]; with `profile`, every stage is submitted
    /// and waited for separately and its wall time returned (slower overall).
    pub fn loss_and_gradients_profiled(
        &self,
        gpu: &Gpu,
        batch: &Batch,
        weights: &LossWeights,
        dropout_seed: u32,
        profile: bool,
    ) -> Result<(LossValues, Vec<Tensor>, StageTimes)> {
        for (what, v) in [("ce", weights.ce), ("mse", weights.mse)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::Invalid(format!(
                    "loss weight {what} = {v} must be finite and >= 0"
                )));
            }
        }
        loss::check_class_weights(&weights.class, self.config.classes)?;
        let inp = prepare_points(&self.config, batch.points, batch.batch)?;
        check_targets(&self.config, batch)?;
        let mut pose_targets = batch.pose_targets.to_vec();
        turn_poses(&mut pose_targets, &inp.yaw, &inp.single, Turn::In);
        let (n, k) = (self.config.num_points, self.config.pose_outputs());
        let mut rec = Recorder::new(gpu, profile);
        let mut acc: Option<Vec<Tensor>> = None;
        let mut losses = Vec::new();
        for range in self.chunks(gpu, batch.batch) {
            let share = range.len() as f32 / batch.batch as f32;
            let part = slice_inputs(&inp, n, range.clone());
            let labels = gpu.upload_u32(
                "labels",
                &batch.labels[range.start * n..range.end * n],
                &[part.batch, n],
            )?;
            let targets = gpu.upload_f32(
                "pose_targets",
                &pose_targets[range.start * k..range.end * k],
                &[part.batch, k, 1],
            )?;
            let seed = chunk_dropout_seed(dropout_seed, range.start);
            let tape = self.record_forward(&mut rec, gpu, &part, Some(seed))?;
            let (ce, mse, grads) =
                self.record_backward(&mut rec, &tape, &labels, &targets, weights, share)?;
            match acc.as_mut() {
                None => acc = Some(grads),
                Some(acc) => {
                    for (a, g) in acc.iter().zip(&grads) {
                        add_assign(rec.s(), a, g)?;
                    }
                    rec.mark("gradient accumulation")?;
                }
            }
            rec.flush()?;
            losses.push((share as f64, ce, mse));
        }
        let (mut ce_mean, mut mse_mean) = (0f64, 0f64);
        for (share, ce, mse) in losses {
            ce_mean += share * gpu.read_f32(&ce)?[0] as f64;
            mse_mean += share * gpu.read_f32(&mse)?[0] as f64;
        }
        let values = LossValues {
            ce: ce_mean,
            mse: mse_mean,
            total: weights.ce as f64 * ce_mean + weights.mse as f64 * mse_mean,
        };
        let profile = rec.take_profile();
        Ok((values, acc.expect("at least one chunk"), profile))
    }

    /// Records losses and the backward pass of one micro-batch: (CE, MSE, gradients).
    #[allow(clippy::too_many_arguments)]
    fn record_backward(
        &self,
        rec: &mut Recorder,
        t: &Tape,
        labels: &Tensor,
        targets: &Tensor,
        weights: &LossWeights,
        share: f32,
    ) -> Result<(Tensor, Tensor, Vec<Tensor>)> {
        let c = &self.config;
        let w = c.widths();
        let mut grads: Vec<Option<Tensor>> = vec![None; self.params.len()];
        let s = rec.s();
        let ce =
            loss::softmax_cross_entropy(s, &t.logits, labels, &weights.class, weights.ce * share)?;
        let pose_out = t.pose.last().expect("non-empty");
        let mse = loss::mean_squared_error(s, pose_out, targets, weights.mse * share)?;
        rec.mark("backward loss")?;
        // Function head.
        let s = rec.s();
        let head = self.stages.head.clone();
        let variant = mlp::default_variant(s);
        // head.0's dZ is the dropout scale times (head_hidden > 0) times
        // W1^T dlogits: head.0's ReLU derivative and the dropout mask at once
        // (no dropout_backward pass), computed where head.0's kernels load it
        // instead of being stored (mlp::head_backward).
        let dropout_scale = if c.dropout > 0.0 {
            dropout::mask_params("dropout", c.dropout)?.1
        } else {
            1.0
        };
        let hh = &t.head_hidden;
        let (w1, w0) = (self.wb(head.start + 1).0, self.wb(head.start).0);
        let fp1_out = t.fp1.last();
        // FP1's last layer takes its ReLU derivative from head.0's dX store.
        let fp1_relu = self.specs[self.stages.fp1.end - 1].relu;
        let dx_mask = fp1_relu.then_some(fp1_out);
        let (g1, g0) = mlp::head_backward(
            s,
            fp1_out,
            w0,
            hh,
            w1,
            &ce.grad,
            dropout_scale,
            dx_mask,
            variant,
        )?;
        grads[2 * (head.start + 1)] = Some(g1.dw);
        grads[2 * (head.start + 1) + 1] = Some(g1.db);
        grads[2 * head.start] = Some(g0.dw);
        grads[2 * head.start + 1] = Some(g0.db);
        rec.mark("backward head")?;
        // FP1 (no gradient w.r.t. its skip input, the network input). The
        // gradients w.r.t. FP2's and FP3's outputs leave with those layers'
        // ReLU derivative applied.
        let s = rec.s();
        let fp2_relu = self.specs[self.stages.fp2.end - 1].relu;
        let (d_fp2, _) = self.feature_propagation_backward(
            s,
            &t.fp1,
            self.stages.fp1.clone(),
            (g0.dx, fp1_relu),
            (fp2_relu, false),
            &mut grads,
        )?;
        rec.mark("backward fp1")?;
        // FP2.
        let s = rec.s();
        let fp3_relu = self.specs[self.stages.fp3.end - 1].relu;
        let (d_fp3, d_f1) = self.feature_propagation_backward(
            s,
            &t.fp2,
            self.stages.fp2.clone(),
            (d_fp2, fp2_relu),
            (fp3_relu, true),
            &mut grads,
        )?;
        let d_f1 = d_f1.expect("asked for");
        rec.mark("backward fp2")?;
        // FP3: the gradient w.r.t. the global feature stays unmasked, as the
        // pose head's joins it.
        let s = rec.s();
        let (d_f3, d_f2) = self.feature_propagation_backward(
            s,
            &t.fp3,
            self.stages.fp3.clone(),
            (d_fp3, fp3_relu),
            (false, true),
            &mut grads,
        )?;
        let d_f2 = d_f2.expect("asked for");
        rec.mark("backward fp3")?;
        // Pose head; its gradient joins FP3's at the global feature.
        let s = rec.s();
        let d_f3_pose = self.mlp_backward(
            s,
            &t.f3,
            &t.pose,
            self.stages.pose.clone(),
            (mse.grad, false),
            InputGrad::Plain,
            &mut grads,
        )?;
        add_assign(s, &d_f3, &d_f3_pose)?;
        rec.mark("backward pose")?;
        // SA3.
        let s = rec.s();
        let d_g3 = self.set_abstraction_backward(
            s,
            &t.g3,
            (&t.sa3, t.sa3_last.as_ref()),
            (&t.f3, &t.argmax3, c.sa2.npoint),
            self.stages.sa3.clone(),
            &d_f3,
            InputGrad::Plain,
            &mut grads,
            None,
        )?;
        let d_f2_sa3 = group::group_all_backward(s, &d_g3, w.sa2)?;
        add_assign(s, &d_f2, &d_f2_sa3)?;
        rec.mark("backward sa3")?;
        // SA2.
        let s = rec.s();
        let sa2 = self.stages.sa2.clone();
        // The last layer goes with the pool (sparse), the first through
        // grouped_linear; a one-layer SA2 takes the dense pool backward. The
        // gradient w.r.t. the first layer's output comes with its ReLU
        // derivative applied.
        let sa2_relu = self.specs[sa2.start].relu;
        let dz0 = if sa2.len() > 1 {
            let input = if sa2_relu {
                InputGrad::ReluMasked
            } else {
                InputGrad::Plain
            };
            self.set_abstraction_backward(
                s,
                &t.sa2[0],
                (&t.sa2[1..], t.sa2_last.as_ref()),
                (&t.f2, &t.argmax2, c.sa2.nsample),
                sa2.start + 1..sa2.end,
                &d_f2,
                input,
                &mut grads,
                t.compact2.as_ref(),
            )?
            // (Flat where SA2 is compacted: grouped_linear's backward reads it so.)
        } else {
            let d_y0 = pool::max_pool_backward(s, &d_f2, &t.argmax2, c.sa2.nsample)?;
            if sa2_relu {
                relu_mask(s, &d_y0, &t.sa2[0])?
            } else {
                d_y0
            }
        };
        let d_f1_sa2 = self.sa2_first_layer_backward(s, t, dz0, &mut grads)?;
        add_assign(s, &d_f1, &d_f1_sa2)?;
        rec.mark("backward sa2")?;
        // SA1: no gradient w.r.t. the input.
        let s = rec.s();
        self.set_abstraction_backward(
            s,
            &t.g1,
            (&t.sa1, t.sa1_last.as_ref()),
            (&t.f1, &t.argmax1, c.sa1.nsample),
            self.stages.sa1.clone(),
            &d_f1,
            InputGrad::Skip,
            &mut grads,
            t.compact1.as_ref(),
        )?;
        rec.mark("backward sa1")?;
        let grads = grads
            .into_iter()
            .enumerate()
            .map(|(i, g)| {
                g.ok_or_else(|| Error::Invalid(format!("internal: no gradient for parameter {i}")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((ce.loss, mse.loss, grads))
    }
}
