//! Losses of the two-branch network: per-point softmax cross-entropy over the
//! function classes and mean squared error of the pose offsets. Each returns
//! the (unweighted) mean loss as a 1-element tensor and the gradient already
//! multiplied by the loss weight, so backward starts from it directly.

use bytemuck::{Pod, Zeroable};

use crate::error::{shape_error, Result};
use crate::gpu::{grid_1d, shaders, DType, Stream, Tensor};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct CeParams {
    batch: u32,
    classes: u32,
    n: u32,
    weight_stride: u32,
    grad_scale: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct MseParams {
    len: u32,
    _pad: [u32; 3],
    grad_scale: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ReduceParams {
    len: u32,
    chunk: u32,
    _pad: [u32; 2],
    scale: f32,
}

/// Elements summed per workgroup in one reduction pass (a multiple of the
/// shader's `REDUCE_WG`: 16 per invocation).
const REDUCE_CHUNK: usize = shaders::LOSS_REDUCE_WG as usize * 16;

/// A loss and its gradient.
pub struct LossOutput {
    /// Mean loss, shape `[1]`.
    pub loss: Tensor,
    /// d(weight * loss) / d(input).
    pub grad: Tensor,
}

/// Deterministic sum of all elements of `x` times `scale`, as a `[1]` tensor:
/// fixed-shape partial sums per workgroup, repeated until one value remains.
pub fn reduce_sum(stream: &mut Stream, x: &Tensor, scale: f32) -> Result<Tensor> {
    if x.dtype != DType::F32 || x.is_empty() {
        return Err(shape_error(
            "reduce_sum",
            format!(
                "needs a non-empty f32 tensor, got '{}' {:?}",
                x.name, x.shape
            ),
        ));
    }
    let gpu = stream.gpu();
    let pipeline = gpu.pipeline(&shaders::LOSS, "reduce_sum", &[])?;
    let mut current = x.clone();
    loop {
        let len = current.len();
        let groups = len.div_ceil(REDUCE_CHUNK);
        let last = groups == 1;
        let out = gpu.output("reduce.partial", &[groups], DType::F32)?;
        let params = ReduceParams {
            len: len as u32,
            chunk: REDUCE_CHUNK as u32,
            _pad: [0; 2],
            scale: if last { scale } else { 1.0 },
        };
        stream.dispatch(
            "reduce_sum",
            pipeline.clone(),
            bytemuck::bytes_of(&params),
            &[(9, &current), (10, &out)],
            [groups as u32, 1, 1],
        )?;
        current = out;
        if last {
            return Ok(current);
        }
    }
}

/// Mean sparse softmax cross-entropy of `logits [B, K, N]` against `labels [B, N]`
/// (values < K; validate them on the host with [`check_labels`]). The gradient is scaled by `weight`.
///
/// `class_weights` (`[K]`, `[B, K]` for a table per sample as [`share_weights`]
/// makes it, or empty for the paper's unweighted loss) multiplies each point's
/// term by the weight of its label. The mean stays over all
/// `B * N` points: PyTorch's weighted mean divides by the sum of the points'
/// weights instead, which would make a micro-batch's share of the loss depend
/// on its labels; this way micro-batches add up exactly and weights of 1 give
/// the unweighted loss bit for bit.
pub fn softmax_cross_entropy(
    stream: &mut Stream,
    logits: &Tensor,
    labels: &Tensor,
    class_weights: &[f32],
    weight: f32,
) -> Result<LossOutput> {
    const OP: &str = "softmax_cross_entropy";
    let [b, k, n] = logits.dims::<3>(OP, DType::F32)?;
    labels.expect(OP, &[b, n], DType::U32)?;
    if b * k * n == 0 || k < 2 {
        return Err(shape_error(
            OP,
            format!(
                "logits {:?} need B, N >= 1 and at least 2 classes",
                logits.shape
            ),
        ));
    }
    // One row for every sample, or a row per sample.
    let per_sample = class_weights.len() == b * k && b > 1;
    if per_sample {
        check_class_weights(class_weights, b * k)?;
    } else {
        check_class_weights(class_weights, k)?;
    }
    let gpu = stream.gpu();
    let ones;
    let class_weights = if class_weights.is_empty() {
        ones = vec![1f32; k];
        &ones[..]
    } else {
        class_weights
    };
    let class_weights =
        gpu.upload_f32("ce.class_weights", class_weights, &[class_weights.len()])?;
    let point_loss = gpu.output("ce.point_loss", &[b, n], DType::F32)?;
    let grad = gpu.output("ce.grad_logits", &[b, k, n], DType::F32)?;
    let params = CeParams {
        batch: b as u32,
        classes: k as u32,
        n: n as u32,
        weight_stride: if per_sample { k as u32 } else { 0 },
        grad_scale: weight / (b * n) as f32,
    };
    stream.dispatch(
        OP,
        gpu.pipeline(&shaders::LOSS, OP, &[])?,
        bytemuck::bytes_of(&params),
        &[
            (1, logits),
            (2, labels),
            (3, &point_loss),
            (4, &grad),
            (11, &class_weights),
        ],
        grid_1d(b * n, shaders::LOSS_WG),
    )?;
    let loss = reduce_sum(stream, &point_loss, 1.0 / (b * n) as f32)?;
    Ok(LossOutput { loss, grad })
}

/// Mean squared error between `prediction` and `target` (same shape); gradient scaled by `weight`.
pub fn mean_squared_error(
    stream: &mut Stream,
    prediction: &Tensor,
    target: &Tensor,
    weight: f32,
) -> Result<LossOutput> {
    const OP: &str = "mean_squared_error";
    target.expect(OP, &prediction.shape, DType::F32)?;
    if prediction.dtype != DType::F32 || prediction.is_empty() {
        return Err(shape_error(
            OP,
            format!(
                "prediction '{}' must be a non-empty f32 tensor",
                prediction.name
            ),
        ));
    }
    let len = prediction.len();
    let gpu = stream.gpu();
    let squared = gpu.output("mse.squared_error", &[len], DType::F32)?;
    let grad = gpu.output("mse.grad", &prediction.shape, DType::F32)?;
    let params = MseParams {
        len: len as u32,
        _pad: [0; 3],
        grad_scale: weight * 2.0 / len as f32,
    };
    stream.dispatch(
        OP,
        gpu.pipeline(&shaders::LOSS, OP, &[])?,
        bytemuck::bytes_of(&params),
        &[(5, prediction), (6, target), (7, &squared), (8, &grad)],
        grid_1d(len, shaders::LOSS_WG),
    )?;
    let loss = reduce_sum(stream, &squared, 1.0 / len as f32)?;
    Ok(LossOutput { loss, grad })
}

/// Host-side check that every label is a valid class (the kernel clamps instead of failing).
pub fn check_labels(labels: &[u32], classes: usize) -> Result<()> {
    match labels.iter().position(|&l| l as usize >= classes) {
        None => Ok(()),
        Some(i) => Err(shape_error(
            "labels",
            format!(
                "label {} at element {i} is not a class in 0..{classes}",
                labels[i]
            ),
        )),
    }
}

/// Most a function class's weight is raised by [`share_weights`] (a part of one
/// point in a scene of thousands would otherwise weigh thousands of times more).
pub const MAX_SHARE_FACTOR: f32 = 64.0;

/// The per-sample weight table `[B, K]` for `labels` `[B, N]`: each function
/// class (every class but 0, "no function") whose points in a sample are fewer
/// than `share` times that sample's no-function points is weighted up so that
/// together they weigh `share` times them (at most [`MAX_SHARE_FACTOR`] times),
/// on top of `class_weights` (`[K]` or empty for all 1). A small part (a
/// drawer's handle, 1.5% of its scene) then weighs in every scene as a large one
/// does, where one class weight would also raise every large part of that class
/// (a case, all of whose points are grasp). `share` 0 gives `class_weights`
/// repeated.
pub fn share_weights(
    labels: &[u32],
    batch: usize,
    classes: usize,
    class_weights: &[f32],
    share: f32,
) -> Vec<f32> {
    let n = labels.len() / batch.max(1);
    let mut table = Vec::with_capacity(batch * classes);
    for sample in labels.chunks(n.max(1)).take(batch) {
        let mut count = vec![0usize; classes];
        for &l in sample {
            count[(l as usize).min(classes - 1)] += 1;
        }
        for (c, &points) in count.iter().enumerate() {
            let base = class_weights.get(c).copied().unwrap_or(1.0);
            let factor = if c == 0 || points == 0 || share <= 0.0 {
                1.0
            } else {
                (share * count[0] as f32 / points as f32).clamp(1.0, MAX_SHARE_FACTOR)
            };
            table.push(base * factor);
        }
    }
    table
}

/// `class_weights` is empty (unweighted) or one finite weight >= 0 per class.
pub fn check_class_weights(class_weights: &[f32], classes: usize) -> Result<()> {
    if class_weights.is_empty() {
        return Ok(());
    }
    if class_weights.len() != classes {
        return Err(shape_error(
            "class_weights",
            format!(
                "{} weights given for {classes} classes",
                class_weights.len()
            ),
        ));
    }
    if let Some((i, w)) = class_weights
        .iter()
        .enumerate()
        .find(|(_, w)| !(w.is_finite() && **w >= 0.0))
    {
        return Err(shape_error(
            "class_weights",
            format!("weight {w} of class {i} must be finite and >= 0"),
        ));
    }
    Ok(())
}

/// CPU twins of the losses, in f64.
pub mod cpu {
    /// (mean loss, gradient scaled by `weight`), accumulated in f64;
    /// `class_weights` as in [`super::softmax_cross_entropy`] (`[K]`, `[B, K]`
    /// or empty: all 1).
    pub fn softmax_cross_entropy(
        logits: &[f32],
        labels: &[u32],
        class_weights: &[f32],
        b: usize,
        k: usize,
        n: usize,
        weight: f32,
    ) -> (f32, Vec<f32>) {
        let mut grad = vec![0f32; b * k * n];
        let mut total = 0f64;
        let scale = weight / (b * n) as f32;
        for bi in 0..b {
            for j in 0..n {
                let at = |c: usize| bi * k * n + c * n + j;
                let label = (labels[bi * n + j] as usize).min(k - 1);
                let row = if class_weights.len() == b * k {
                    bi * k
                } else {
                    0
                };
                let w = class_weights.get(row + label).copied().unwrap_or(1.0);
                let top = (0..k)
                    .map(|c| logits[at(c)])
                    .fold(f32::NEG_INFINITY, f32::max);
                let sum: f32 = (0..k).map(|c| (logits[at(c)] - top).exp()).sum();
                let log_sum = sum.ln();
                total += (w * (log_sum + top - logits[at(label)])) as f64;
                for c in 0..k {
                    let p = (logits[at(c)] - top - log_sum).exp();
                    grad[at(c)] = scale * w * (p - if c == label { 1.0 } else { 0.0 });
                }
            }
        }
        ((total / (b * n) as f64) as f32, grad)
    }

    /// `weight * mean((prediction - target)^2)` and its gradient.
    pub fn mean_squared_error(prediction: &[f32], target: &[f32], weight: f32) -> (f32, Vec<f32>) {
        let len = prediction.len();
        let scale = weight * 2.0 / len as f32;
        let loss: f64 = prediction
            .iter()
            .zip(target)
            .map(|(p, t)| ((p - t) as f64).powi(2))
            .sum();
        let grad = prediction
            .iter()
            .zip(target)
            .map(|(p, t)| scale * (p - t))
            .collect();
        ((loss / len as f64) as f32, grad)
    }
}
