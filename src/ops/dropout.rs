//! Inverted dropout with a counter-based hash mask, so that the backward pass
//! regenerates the mask from `(seed, element index)` instead of storing it.
//!
//! Mask, exactly: element `i` (flat index over the whole tensor) is kept iff
//! `pcg(i ^ pcg(seed)) >= floor(rate * 2^32)`, with `pcg` the PCG-RXS-M-XS
//! hash of [`cpu::pcg`]; kept elements are multiplied by
//! `(1 / (1 - rate as f64)) as f32`, dropped ones are 0.

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, DType, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    len: u32,
    seed_key: u32,
    threshold: u32,
    scale: f32,
}

const WG: u32 = shaders::DROPOUT_WG;

/// `(threshold, scale)` for `rate`, or `Err` unless `0 <= rate < 1`.
pub fn mask_params(op: &'static str, rate: f32) -> Result<(u32, f32)> {
    if !(0.0..1.0).contains(&rate) {
        return Err(shape_error(op, format!("rate = {rate} must be in [0, 1)")));
    }
    let threshold = (rate as f64 * 4294967296.0).floor() as u32;
    let scale = (1.0 / (1.0 - rate as f64)) as f32;
    Ok((threshold, scale))
}

/// A dropout call's mask constants, as the kernels take them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Mask {
    /// `pcg(seed)`.
    pub key: u32,
    pub threshold: u32,
    pub scale: f32,
}

impl Mask {
    pub(crate) fn new(op: &'static str, rate: f32, seed: u32) -> Result<Mask> {
        let (threshold, scale) = mask_params(op, rate)?;
        Ok(Mask {
            key: cpu::pcg(seed),
            threshold,
            scale,
        })
    }
}

fn apply(
    op: &'static str,
    stream: &mut Stream,
    x: &Tensor,
    rate: f32,
    seed: u32,
) -> Result<Tensor> {
    let mask = Mask::new(op, rate, seed)?;
    if x.dtype != DType::F32 {
        return Err(shape_error(op, format!("tensor '{}' must be f32", x.name)));
    }
    if x.len() > u32::MAX as usize {
        return Err(shape_error(
            op,
            format!("tensor {:?} has more than 2^32 elements", x.shape),
        ));
    }
    let gpu = stream.gpu();
    let y = gpu.output(op, &x.shape, DType::F32)?;
    if x.is_empty() {
        return Ok(y);
    }
    if rate == 0.0 {
        // Identity: a copy is exact and cheaper than the kernel.
        stream.copy(x, 0, &y, 0, x.len())?;
        return Ok(y);
    }
    let params = Params {
        len: x.len() as u32,
        seed_key: mask.key,
        threshold: mask.threshold,
        scale: mask.scale,
    };
    // vec4 accesses where the length allows: 4x fewer storage accesses (what costs on lavapipe).
    let (entry, bindings, invocations) = if x.len().is_multiple_of(4) {
        ("dropout_vec4", [(3, x), (4, &y)], x.len() / 4)
    } else {
        ("dropout", [(1, x), (2, &y)], x.len())
    };
    let pipeline = gpu.pipeline(&shaders::DROPOUT, entry, &[])?;
    stream.dispatch(
        op,
        pipeline,
        bytemuck::bytes_of(&params),
        &bindings,
        grid_1d(invocations, WG),
    )?;
    Ok(y)
}

/// `y = x * keep / (1 - rate)`, any shape; `rate` in `[0, 1)`, 0 is the identity.
pub fn dropout(stream: &mut Stream, x: &Tensor, rate: f32, seed: u32) -> Result<Tensor> {
    apply("dropout", stream, x, rate, seed)
}

/// Gradient of [`dropout`] with the same `rate` and `seed`: the same mask and scale.
pub fn dropout_backward(
    stream: &mut Stream,
    grad: &Tensor,
    rate: f32,
    seed: u32,
) -> Result<Tensor> {
    apply("dropout_backward", stream, grad, rate, seed)
}

/// CPU twin of the dropout mask.
pub mod cpu {
    /// PCG-RXS-M-XS hash (Jarzynski & Olano 2020), as in dropout.wgsl.
    pub fn pcg(v: u32) -> u32 {
        let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
        let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
        (word >> 22) ^ word
    }

    /// Whether element `i` survives; `threshold` from `mask_params`.
    pub fn keep(seed: u32, i: u32, threshold: u32) -> bool {
        pcg(i ^ pcg(seed)) >= threshold
    }

    /// CPU twin of `dropout` (and `dropout_backward`); panics on a bad rate.
    pub fn dropout(x: &[f32], rate: f32, seed: u32) -> Vec<f32> {
        let (threshold, scale) = super::mask_params("dropout", rate).expect("rate in [0, 1)");
        if rate == 0.0 {
            return x.to_vec();
        }
        x.iter()
            .enumerate()
            .map(|(i, &v)| {
                if keep(seed, i as u32, threshold) {
                    v * scale
                } else {
                    0.0
                }
            })
            .collect()
    }
}
