//! The trainer's view of the network's `TrainState`: owned host batches, and
//! conversion to and from checkpoints.

use super::checkpoint::Checkpoint;
use super::config::{Freeze, TrainConfig};
use crate::gpu::Gpu;
use crate::nn::{Batch, GroupCompaction, LossValues, LossWeights, Model, NamedTensor, TrainState};
use crate::ops::adam::AdamConfig;
use crate::{Error, Result};

/// One batch copied out of a `SceneSet`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HostBatch {
    pub batch: usize,
    /// [B, N, 4]
    pub points: Vec<f32>,
    /// [B, N]
    pub labels: Vec<u32>,
    /// [B, 21]
    pub pose_targets: Vec<f32>,
}

impl HostBatch {
    pub fn as_batch(&self) -> Batch<'_> {
        Batch {
            points: &self.points,
            labels: &self.labels,
            pose_targets: &self.pose_targets,
            batch: self.batch,
        }
    }
}

pub struct TrainingState {
    inner: TrainState,
}

fn adam_config(config: &TrainConfig) -> AdamConfig {
    AdamConfig {
        beta1: config.adam_beta1,
        beta2: config.adam_beta2,
        eps: config.adam_epsilon,
    }
}

impl TrainingState {
    pub fn new(gpu: &Gpu, model: Model, config: &TrainConfig) -> Result<TrainingState> {
        Ok(TrainingState {
            inner: TrainState::new(gpu, model, adam_config(config))?,
        })
    }

    /// Parameters, Adam moments and the step counter of `ckpt`, uploaded.
    pub fn from_checkpoint(gpu: &Gpu, ckpt: &Checkpoint) -> Result<TrainingState> {
        if ckpt.adam_m.is_empty() {
            return Err(Error::Invalid(
                "the checkpoint holds weights only (no Adam state); it cannot be resumed".into(),
            ));
        }
        let model = Model::new(gpu, &ckpt.config.model, &ckpt.params)?;
        let mut inner = TrainState::new(gpu, model, adam_config(&ckpt.config))?;
        let mut moments = Vec::with_capacity(2 * ckpt.params.tensors.len());
        for ((p, m), v) in ckpt
            .params
            .tensors
            .iter()
            .zip(&ckpt.adam_m)
            .zip(&ckpt.adam_v)
        {
            for (kind, data) in [("m", m), ("v", v)] {
                moments.push(NamedTensor {
                    name: format!("adam.{kind}.{}", p.name),
                    shape: p.shape.clone(),
                    data: data.clone(),
                });
            }
        }
        inner.adam_moments_from_host(gpu, &moments)?;
        inner.step = u32::try_from(ckpt.step)
            .map_err(|_| Error::Invalid(format!("checkpoint step {} is too large", ckpt.step)))?;
        Ok(TrainingState { inner })
    }

    pub fn step(
        &mut self,
        gpu: &Gpu,
        batch: &HostBatch,
        weights: &LossWeights,
        lr: f32,
        dropout_seed: u32,
    ) -> Result<LossValues> {
        self.inner
            .step(gpu, &batch.as_batch(), weights, lr, dropout_seed)
    }

    /// Freezes the parameters `freeze` names (they and their Adam moments stay as
    /// they are); returns how many tensors are frozen.
    pub fn set_freeze(&mut self, freeze: Freeze) -> usize {
        self.inner.frozen = crate::nn::parameter_shapes(&self.inner.model.config)
            .iter()
            .map(|(name, _)| freeze.freezes(name))
            .collect();
        self.inner.frozen.iter().filter(|f| **f).count()
    }

    /// Sets the model's group compaction (not stored in checkpoints).
    pub fn set_compaction(&mut self, compaction: GroupCompaction) {
        self.inner.model.compaction = compaction;
    }

    pub fn model(&self) -> &Model {
        &self.inner.model
    }

    /// The weights and Adam moments as a checkpoint of `config`; the run's counters
    /// (epoch, step, samples, validation figures) are zero and for the caller to set.
    pub fn to_checkpoint(&self, gpu: &Gpu, config: &TrainConfig) -> Result<Checkpoint> {
        let params = self.inner.params_to_host(gpu)?;
        let moments = self.inner.adam_moments_to_host(gpu)?;
        let find = |name: String| -> Result<Vec<f32>> {
            moments
                .iter()
                .find(|t| t.name == name)
                .map(|t| t.data.clone())
                .ok_or_else(|| Error::Invalid(format!("Adam moment '{name}' missing")))
        };
        let mut adam_m = Vec::with_capacity(params.tensors.len());
        let mut adam_v = Vec::with_capacity(params.tensors.len());
        for p in &params.tensors {
            adam_m.push(find(format!("adam.m.{}", p.name))?);
            adam_v.push(find(format!("adam.v.{}", p.name))?);
        }
        Ok(Checkpoint {
            config: config.clone(),
            params,
            adam_m,
            adam_v,
            epoch: 0,
            step: 0,
            samples_seen: 0,
            val_loss: None,
            best_val_loss: None,
            best_val_accuracy: None,
            dataset: None,
            parent: None,
            vocabulary: None,
        })
    }
}

/// The best validation figures of a run so far.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Best {
    pub loss: Option<f64>,
    pub accuracy: Option<f64>,
}
