//! Adam optimiser step as a kernel; the host passes the step number and learning rate.

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, DType, Stream, Tensor};

/// Adam's constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdamConfig {
    /// Decay of the first moment.
    pub beta1: f32,
    /// Decay of the second moment.
    pub beta2: f32,
    /// Added to the root of the second moment.
    pub eps: f32,
}

impl Default for AdamConfig {
    /// The paper trains with TensorFlow's defaults (beta1 0.9, beta2 0.999, eps 1e-8).
    fn default() -> Self {
        AdamConfig {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    len: u32,
    step: u32,
    _pad: [u32; 2],
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    correction1: f32,
    correction2: f32,
}

/// Bias corrections 1 - beta^step in f64 (f32 powers lose digits after ~10^4 steps).
fn corrections(config: &AdamConfig, step: u32) -> (f32, f32) {
    (
        (1.0 - (config.beta1 as f64).powi(step as i32)) as f32,
        (1.0 - (config.beta2 as f64).powi(step as i32)) as f32,
    )
}

/// Adam's first and second moments of one parameter tensor.
pub struct AdamState {
    /// The first moment (mean of the gradients).
    pub moment1: Tensor,
    /// The second moment (mean of the squared gradients).
    pub moment2: Tensor,
}

impl AdamState {
    /// Zero moments for a parameter of `shape`.
    pub fn zeros(gpu: &crate::gpu::Gpu, shape: &[usize]) -> Result<AdamState> {
        Ok(AdamState {
            moment1: gpu.zeros("adam.m", shape, DType::F32)?,
            moment2: gpu.zeros("adam.v", shape, DType::F32)?,
        })
    }
}

/// One in-place Adam update of `param` with `grad`; `step` counts from 1.
pub fn adam_step(
    stream: &mut Stream,
    param: &Tensor,
    grad: &Tensor,
    state: &AdamState,
    step: u32,
    lr: f32,
    config: &AdamConfig,
) -> Result<()> {
    const OP: &str = "adam";
    let (moment1, moment2) = (&state.moment1, &state.moment2);
    for t in [grad, moment1, moment2] {
        t.expect(OP, &param.shape, DType::F32)?;
    }
    if param.dtype != DType::F32 {
        return Err(shape_error(
            OP,
            format!("parameter '{}' is not f32", param.name),
        ));
    }
    if step == 0 || step > i32::MAX as u32 {
        return Err(shape_error(
            OP,
            format!("step {step} must be in 1..=2^31-1 (it counts from 1)"),
        ));
    }
    let beta_ok = |b: f32| (0.0..1.0).contains(&b);
    let valid = beta_ok(config.beta1)
        && beta_ok(config.beta2)
        && config.eps > 0.0
        && config.eps.is_finite();
    if !valid {
        return Err(shape_error(
            OP,
            format!("betas must be in [0, 1) and eps > 0, got {config:?}"),
        ));
    }
    if !(lr.is_finite() && lr >= 0.0) {
        return Err(shape_error(
            OP,
            format!("learning rate {lr} must be finite and >= 0"),
        ));
    }
    let (correction1, correction2) = corrections(config, step);
    let params = Params {
        len: param.len() as u32,
        step,
        _pad: [0; 2],
        lr,
        beta1: config.beta1,
        beta2: config.beta2,
        eps: config.eps,
        correction1,
        correction2,
    };
    let gpu = stream.gpu();
    stream.dispatch(
        OP,
        gpu.pipeline(&shaders::ADAM, OP, &[])?,
        bytemuck::bytes_of(&params),
        &[(1, param), (2, grad), (3, moment1), (4, moment2)],
        grid_1d(param.len(), shaders::ADAM_WG),
    )
}

/// CPU twin of the Adam update.
pub mod cpu {
    use super::AdamConfig;

    /// CPU twin of the Adam kernel, same f32 arithmetic.
    pub fn adam_step(
        param: &mut [f32],
        grad: &[f32],
        m: &mut [f32],
        v: &mut [f32],
        step: u32,
        lr: f32,
        config: &AdamConfig,
    ) {
        let (c1, c2) = super::corrections(config, step);
        for i in 0..param.len() {
            let g = grad[i];
            m[i] = config.beta1 * m[i] + (1.0 - config.beta1) * g;
            v[i] = config.beta2 * v[i] + (1.0 - config.beta2) * g * g;
            let m_hat = m[i] / c1;
            let v_hat = v[i] / c2;
            param[i] -= lr * m_hat / (v_hat.sqrt() + config.eps);
        }
    }
}
