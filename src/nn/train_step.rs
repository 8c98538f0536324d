//! One training step on the GPU: forward, backward and Adam for every parameter.

use super::model::{Batch, LossValues, LossWeights, Model};
use super::params::{parameter_shapes, NamedTensor, Parameters};
use crate::error::{Error, Result};
use crate::gpu::{Gpu, Stream};
use crate::ops::adam::{adam_step, AdamConfig, AdamState};

/// The model, one Adam state per parameter and the number of steps taken.
pub struct TrainState {
    pub model: Model,
    pub adam: Vec<AdamState>,
    pub adam_config: AdamConfig,
    /// Steps taken so far (the next step is `step + 1`, Adam counts from 1).
    pub step: u32,
    /// Per parameter (in parameter order): `true` leaves it and its Adam moments
    /// untouched by [`Self::step`] (fine-tuning the heads only). Empty: none frozen.
    pub frozen: Vec<bool>,
}

impl TrainState {
    /// Zero moments, step 0.
    pub fn new(gpu: &Gpu, model: Model, adam_config: AdamConfig) -> Result<TrainState> {
        let adam = model
            .params
            .iter()
            .map(|p| AdamState::zeros(gpu, &p.shape))
            .collect::<Result<Vec<_>>>()?;
        Ok(TrainState {
            model,
            adam,
            adam_config,
            step: 0,
            frozen: Vec::new(),
        })
    }

    /// Forward, backward and one Adam update at learning rate `lr`. A
    /// non-finite loss is an error and leaves parameters, moments and the
    /// step counter unchanged.
    pub fn step(
        &mut self,
        gpu: &Gpu,
        batch: &Batch,
        weights: &LossWeights,
        lr: f32,
        dropout_seed: u32,
    ) -> Result<LossValues> {
        let (values, grads) = self
            .model
            .loss_and_gradients(gpu, batch, weights, dropout_seed)?;
        if !values.total.is_finite() {
            return Err(Error::Invalid(format!(
                "training step {}: loss is not finite (ce {}, mse {}); parameters not updated",
                self.step + 1,
                values.ce,
                values.mse
            )));
        }
        let step = self
            .step
            .checked_add(1)
            .ok_or_else(|| Error::Invalid("training step counter overflow".into()))?;
        let mut s = Stream::new(gpu);
        for (i, ((p, g), state)) in self
            .model
            .params
            .iter()
            .zip(&grads)
            .zip(&self.adam)
            .enumerate()
        {
            if self.frozen.get(i).copied().unwrap_or(false) {
                continue;
            }
            adam_step(&mut s, p, g, state, step, lr, &self.adam_config)?;
        }
        s.submit()?;
        self.step = step;
        Ok(values)
    }

    pub fn params_to_host(&self, gpu: &Gpu) -> Result<Parameters> {
        self.model.params_to_host(gpu)
    }

    /// Adam moments as `adam.m.{parameter}` and `adam.v.{parameter}`, in parameter order.
    pub fn adam_moments_to_host(&self, gpu: &Gpu) -> Result<Vec<NamedTensor>> {
        let mut out = Vec::with_capacity(2 * self.adam.len());
        for ((name, shape), state) in parameter_shapes(&self.model.config)
            .into_iter()
            .zip(&self.adam)
        {
            out.push(NamedTensor {
                name: format!("adam.m.{name}"),
                shape: shape.clone(),
                data: gpu.read_f32(&state.moment1)?,
            });
            out.push(NamedTensor {
                name: format!("adam.v.{name}"),
                shape,
                data: gpu.read_f32(&state.moment2)?,
            });
        }
        Ok(out)
    }

    /// Restores moments written by [`Self::adam_moments_to_host`] (any order;
    /// every moment must be present with its parameter's shape).
    pub fn adam_moments_from_host(&mut self, gpu: &Gpu, moments: &[NamedTensor]) -> Result<()> {
        let find = |name: &str, shape: &[usize]| -> Result<&NamedTensor> {
            let t = moments
                .iter()
                .find(|t| t.name == name)
                .ok_or_else(|| Error::Invalid(format!("Adam state: tensor '{name}' is missing")))?;
            if t.shape != shape || t.data.len() != shape.iter().product::<usize>() {
                return Err(Error::Invalid(format!(
                    "Adam state: tensor '{name}' has shape {:?}, the parameter has {shape:?}",
                    t.shape
                )));
            }
            if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "Adam state: tensor '{name}' element {i} is not finite"
                )));
            }
            Ok(t)
        };
        let shapes = parameter_shapes(&self.model.config);
        let mut pairs = Vec::with_capacity(shapes.len());
        for (name, shape) in &shapes {
            pairs.push((
                find(&format!("adam.m.{name}"), shape)?,
                find(&format!("adam.v.{name}"), shape)?,
            ));
        }
        for ((m, v), state) in pairs.into_iter().zip(&self.adam) {
            gpu.write_f32(&state.moment1, &m.data)?;
            gpu.write_f32(&state.moment2, &v.data)?;
        }
        Ok(())
    }
}
