//! Max pooling over the `nsample` neighbours of each group:
//! `[B, C, S*K]` -> `[B, C, S]` values and `[B, C, S]` arg-max (`k` index, first max on ties).

use std::fmt::Debug;

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, DType, Gpu, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    outputs: u32,
    inputs: u32,
    _pad: [u32; 2],
}

const WG: u32 = shaders::POOL_WG;

/// Kernel variants of the forward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoolVariant {
    /// Scalar loads, one group per invocation; any `nsample`.
    Scalar,
    /// vec4 loads, one group per invocation; `nsample % 4 == 0`.
    Vec4,
}

/// Kernel variants of the backward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoolBackwardVariant {
    /// One invocation per input element; any `nsample`.
    PerElement,
    /// One invocation per group writing `nsample / 4` vec4; `nsample % 4 == 0`.
    PerGroupVec4,
}

/// vec4 loads where `nsample` allows. On lavapipe every storage access is a
/// loop over the SIMD lanes whatever its width, so the vec4 kernels measured
/// ~1.8x (forward) and ~5x (backward) faster at [32, 64, 512*32]. (Four groups
/// per invocation with vec4 stores measured slower than one.)
pub fn default_variant(nsample: usize) -> PoolVariant {
    if nsample.is_multiple_of(4) {
        PoolVariant::Vec4
    } else {
        PoolVariant::Scalar
    }
}

/// The backward variant for `nsample` columns per group.
pub fn default_backward_variant(nsample: usize) -> PoolBackwardVariant {
    if nsample.is_multiple_of(4) {
        PoolBackwardVariant::PerGroupVec4
    } else {
        PoolBackwardVariant::PerElement
    }
}

/// Checks `[B, C, S*K]` and returns `(B, C, S)`.
pub fn validate(op: &'static str, x: &Tensor, nsample: usize) -> Result<(usize, usize, usize)> {
    let [b, c, cols] = x.dims::<3>(op, DType::F32)?;
    if nsample == 0 {
        return Err(shape_error(op, "nsample must be at least 1"));
    }
    if b == 0 || c == 0 || cols == 0 {
        return Err(shape_error(op, format!("empty input {:?}", x.shape)));
    }
    if !cols.is_multiple_of(nsample) {
        return Err(shape_error(
            op,
            format!(
                "input must be [B, C, S*K] with K = nsample = {nsample}, got {:?}",
                x.shape
            ),
        ));
    }
    // The kernels index with u32.
    if x.len() > u32::MAX as usize {
        return Err(shape_error(
            op,
            format!("input {:?} has more than 2^32 elements", x.shape),
        ));
    }
    Ok((b, c, cols / nsample))
}

/// Max over the `nsample` neighbours of each group: values `[B, C, S]` f32 and
/// arg-max `[B, C, S]` u32 (`k`, first max on ties). Uses the default variant.
/// Loop iterations of one `max_pool` invocation (one group of `nsample`
/// columns; SA3 pools all of SA2's points in one group).
pub fn iterations(variant: PoolVariant, nsample: usize) -> usize {
    match variant {
        PoolVariant::Scalar => nsample,
        PoolVariant::Vec4 => nsample / 4,
    }
}

/// Loop iterations of one `max_pool_backward` invocation.
pub fn backward_iterations(variant: PoolBackwardVariant, nsample: usize) -> usize {
    match variant {
        PoolBackwardVariant::PerElement => 0,
        PoolBackwardVariant::PerGroupVec4 => nsample / 4,
    }
}

/// Max over each group of `nsample` columns: `(pooled, argmax)`.
pub fn max_pool(stream: &mut Stream, x: &Tensor, nsample: usize) -> Result<(Tensor, Tensor)> {
    max_pool_with(stream, x, nsample, default_variant(nsample))
}

/// Refuses a `vec4` variant for groups of K % 4 != 0 columns.
fn check_quads(op: &'static str, variant: impl Debug, vec4: bool, nsample: usize) -> Result<()> {
    if vec4 && !nsample.is_multiple_of(4) {
        return Err(shape_error(
            op,
            format!("{variant:?} needs nsample % 4 == 0, got {nsample}"),
        ));
    }
    Ok(())
}

/// The loop budget of `variant`'s `iterations` per invocation over groups of K columns.
fn check_group_loops(
    gpu: &Gpu,
    op: &'static str,
    variant: impl Debug,
    nsample: usize,
    iterations: usize,
) -> Result<()> {
    let shape = || format!("{variant:?} over K = {nsample} columns per group");
    gpu.check_loops(op, shape, iterations)
}

/// [`max_pool`] with the variant given.
pub fn max_pool_with(
    stream: &mut Stream,
    x: &Tensor,
    nsample: usize,
    variant: PoolVariant,
) -> Result<(Tensor, Tensor)> {
    const OP: &str = "max_pool";
    let (b, c, s) = validate(OP, x, nsample)?;
    let outputs = b * c * s;
    check_quads(OP, variant, variant == PoolVariant::Vec4, nsample)?;
    let gpu = stream.gpu();
    check_group_loops(gpu, OP, variant, nsample, iterations(variant, nsample))?;
    let out = gpu.output("max_pool.out", &[b, c, s], DType::F32)?;
    let argmax = gpu.output("max_pool.argmax", &[b, c, s], DType::U32)?;
    let params = Params {
        outputs: outputs as u32,
        inputs: x.len() as u32,
        _pad: [0; 2],
    };
    let constants = [("K", nsample as f64)];
    let (entry, input_slot) = match variant {
        PoolVariant::Scalar => ("max_pool", 1),
        PoolVariant::Vec4 => ("max_pool_vec4", 4),
    };
    let pipeline = gpu.pipeline(&shaders::POOL, entry, &constants)?;
    stream.dispatch(
        OP,
        pipeline,
        bytemuck::bytes_of(&params),
        &[(input_slot, x), (2, &out), (3, &argmax)],
        grid_1d(outputs, WG),
    )?;
    Ok((out, argmax))
}

/// Gradient of [`max_pool`]: `grad_out` `[B, C, S]` goes to the arg-max
/// neighbour of each group, zeros elsewhere; returns `[B, C, S*K]`.
pub fn max_pool_backward(
    stream: &mut Stream,
    grad_out: &Tensor,
    argmax: &Tensor,
    nsample: usize,
) -> Result<Tensor> {
    max_pool_backward_with(
        stream,
        grad_out,
        argmax,
        nsample,
        default_backward_variant(nsample),
    )
}

/// `max_pool_backward` with the variant given.
pub fn max_pool_backward_with(
    stream: &mut Stream,
    grad_out: &Tensor,
    argmax: &Tensor,
    nsample: usize,
    variant: PoolBackwardVariant,
) -> Result<Tensor> {
    const OP: &str = "max_pool_backward";
    let [b, c, s] = grad_out.dims::<3>(OP, DType::F32)?;
    argmax.expect(OP, &[b, c, s], DType::U32)?;
    if nsample == 0 {
        return Err(shape_error(OP, "nsample must be at least 1"));
    }
    let vec4 = variant == PoolBackwardVariant::PerGroupVec4;
    check_quads(OP, variant, vec4, nsample)?;
    let outputs = b * c * s;
    if outputs == 0 {
        return Err(shape_error(
            OP,
            format!("empty gradient {:?}", grad_out.shape),
        ));
    }
    let inputs = outputs * nsample;
    if inputs > u32::MAX as usize {
        return Err(shape_error(
            OP,
            format!("gradient [{b}, {c}, {s}*{nsample}] has more than 2^32 elements"),
        ));
    }
    let gpu = stream.gpu();
    let steps = backward_iterations(variant, nsample);
    check_group_loops(gpu, OP, variant, nsample, steps)?;
    let grad_in = gpu.output("max_pool.grad_in", &[b, c, s * nsample], DType::F32)?;
    let params = Params {
        outputs: outputs as u32,
        inputs: inputs as u32,
        _pad: [0; 2],
    };
    let (entry, slot, invocations) = match variant {
        PoolBackwardVariant::PerElement => ("max_pool_backward", 7, inputs),
        PoolBackwardVariant::PerGroupVec4 => ("max_pool_backward_vec4", 8, outputs),
    };
    let pipeline = gpu.pipeline(&shaders::POOL, entry, &[("K", nsample as f64)])?;
    stream.dispatch(
        OP,
        pipeline,
        bytemuck::bytes_of(&params),
        &[(5, grad_out), (6, argmax), (slot, &grad_in)],
        grid_1d(invocations, WG),
    )?;
    Ok(grad_in)
}

/// CPU twins of the pool and its backward.
pub mod cpu {
    /// CPU twin of `max_pool`: `x` is `[rows, S*K]` flattened (`rows = B*C`);
    /// returns values and arg-max, `[rows, S]` each.
    pub fn max_pool(x: &[f32], nsample: usize) -> (Vec<f32>, Vec<u32>) {
        assert!(nsample > 0 && x.len().is_multiple_of(nsample));
        let groups = x.len() / nsample;
        let mut out = Vec::with_capacity(groups);
        let mut argmax = Vec::with_capacity(groups);
        for g in x.chunks_exact(nsample) {
            let (mut best, mut arg) = (g[0], 0u32);
            for (k, &v) in g.iter().enumerate().skip(1) {
                if v > best {
                    best = v;
                    arg = k as u32;
                }
            }
            out.push(best);
            argmax.push(arg);
        }
        (out, argmax)
    }

    /// CPU twin of `max_pool_backward`.
    pub fn max_pool_backward(grad_out: &[f32], argmax: &[u32], nsample: usize) -> Vec<f32> {
        assert_eq!(grad_out.len(), argmax.len());
        let mut grad_in = vec![0f32; grad_out.len() * nsample];
        for (o, (&g, &a)) in grad_out.iter().zip(argmax).enumerate() {
            if (a as usize) < nsample {
                grad_in[o * nsample + a as usize] = g;
            }
        }
        grad_in
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::loops::SOFTWARE_LOOP_BUDGET as BUDGET;

    use crate::gpu::loops::assert_budget_edge as edge;

    #[test]
    fn max_pool_accepts_groups_up_to_the_loop_budget() {
        // SA3 pools all of SA2's points in one group.
        edge(
            "max_pool",
            iterations(PoolVariant::Scalar, BUDGET),
            iterations(PoolVariant::Scalar, BUDGET + 1),
        );
        let v4 = |k| iterations(PoolVariant::Vec4, k);
        edge("max_pool", v4(4 * BUDGET), v4(4 * BUDGET + 4));
        let back = |k| backward_iterations(PoolBackwardVariant::PerGroupVec4, k);
        edge("max_pool_backward", back(4 * BUDGET), back(4 * BUDGET + 4));
        assert_eq!(
            backward_iterations(PoolBackwardVariant::PerElement, 1 << 30),
            0
        );
    }
}
