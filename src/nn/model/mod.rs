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
//!
//! Files by stage: `sa` (set abstractions), `fp` (feature propagations),
//! `heads` (the function head), `layers` (the shared MLP of every stage and
//! the pose head), `passes` (one micro-batch's forward tape and backward),
//! `compaction` (SA1/SA2 without padding copies), `batching` (micro-batch
//! sizes) and `recorder` (streams and per-stage timing).

mod batching;
mod compaction;
mod fp;
mod heads;
mod layers;
mod passes;
mod recorder;
mod sa;

pub use batching::chunk_dropout_seed;
pub use compaction::{GroupCompaction, COMPACTION_MIN_SAVING};
pub(crate) use recorder::Recorder;
pub use recorder::StageTimes;

use super::config::ModelConfig;
use super::elementwise::add_assign;
use super::input::{prepare_points, slice_inputs, turn_poses, Turn};
use super::params::{layer_specs, LayerSpec, NamedTensor, Parameters};
use crate::error::{Error, Result};
use crate::gpu::{Gpu, Tensor};
use crate::ops::loss::{self, check_labels};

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
    /// Each sample's small function parts weighted up to this share of its
    /// no-function points (`ops::loss::share_weights`); 0: off.
    pub share: f32,
}

impl LossWeights {
    /// The cross-entropy's weight table for `labels` of `batch` samples: `class`,
    /// or with a `share`, a row per sample.
    pub fn table(&self, labels: &[u32], batch: usize, classes: usize) -> Vec<f32> {
        if self.share > 0.0 {
            loss::share_weights(labels, batch, classes, &self.class, self.share)
        } else {
            self.class.clone()
        }
    }
}

impl Default for LossWeights {
    /// The paper's 0.9 cross-entropy + 0.1 MSE, unweighted classes.
    fn default() -> Self {
        LossWeights {
            ce: 0.9,
            mse: 0.1,
            class: Vec::new(),
            share: 0.0,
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
pub(super) struct Stages {
    sa1: std::ops::Range<usize>,
    sa2: std::ops::Range<usize>,
    sa3: std::ops::Range<usize>,
    fp3: std::ops::Range<usize>,
    fp2: std::ops::Range<usize>,
    fp1: std::ops::Range<usize>,
    head: std::ops::Range<usize>,
    pose: std::ops::Range<usize>,
}

pub(super) fn stages(specs: &[LayerSpec]) -> Stages {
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

    pub(super) fn wb(&self, layer: usize) -> (&Tensor, &Tensor) {
        (&self.params[2 * layer], &self.params[2 * layer + 1])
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
        for (what, v) in [
            ("ce", weights.ce),
            ("mse", weights.mse),
            ("share", weights.share),
        ] {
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
            let chunk_labels = &batch.labels[range.start * n..range.end * n];
            let class = weights.table(chunk_labels, part.batch, self.config.classes);
            let targets = (&labels, &targets);
            let (ce, mse, grads) =
                self.record_backward(&mut rec, &tape, targets, &class, weights, share)?;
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
}
