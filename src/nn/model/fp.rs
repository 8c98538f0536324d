//! The feature propagations: a shared MLP on `[interpolated; skip]` whose
//! first layer is computed without the concatenation.

use super::layers::InputGrad;
use super::Model;
use crate::error::Result;
use crate::gpu::{DType, Stream, Tensor};
use crate::nn::elementwise::relu_mask;
use crate::ops::tensor::{join_columns, split_columns};
use crate::ops::{interpolate, mlp};

/// What the backward of one feature propagation needs.
pub(super) struct FpTape {
    /// The coarse features interpolated `[B, Ca, M]` and the skip features
    /// `[B, Cb, N]` (the layer input is `[interpolated; skip]`).
    pub(super) coarse: Tensor,
    pub(super) skip: Tensor,
    /// The first layer's weight split by columns: `[Cout, Ca]`, `[Cout, Cb]`.
    pub(super) w_coarse: Tensor,
    pub(super) w_skip: Tensor,
    /// Three nearest coarse points of each fine point and their weights.
    pub(super) nn: (Tensor, Tensor),
    /// Every layer's output.
    pub(super) outs: Vec<Tensor>,
}

impl FpTape {
    pub(super) fn last(&self) -> &Tensor {
        self.outs.last().expect("a stage has at least one layer")
    }
}

impl Model {
    /// A feature propagation over `layers`: the first layer's input is
    /// `[interpolate(coarse); skip]`, computed as
    /// `interpolate(W_coarse coarse) + W_skip skip + b` before its activation.
    /// Interpolation is linear, so that is the same layer (up to float
    /// rounding) with its interpolated part multiplied at the M coarse
    /// points instead of the N fine ones, and no concatenated input is
    /// stored: FP3's 512 global channels are multiplied once per cloud, not
    /// at each of its 256 points (pointnet2-ops.md concatenates first).
    pub(super) fn feature_propagation_forward(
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
        let z = mlp::Linear::new(coarse, &w_coarse).forward(s)?;
        let y0 = mlp::Linear::new(skip, &w_skip).bias(b).forward(s)?;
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
    pub(super) fn feature_propagation_backward(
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
            self.mlp_backward(s, (&t.outs[0], &t.outs[1..]), rest, upper, input, grads)?
        } else if relu && !dy_masked {
            relu_mask(s, &dy, &t.outs[0])?
        } else {
            dy
        };
        let variant = mlp::default_variant(s);
        // The skip part at the fine points: dW_skip, db and d(skip).
        let y0 = &t.outs[0];
        let g_skip = mlp::Linear::new(&t.skip, &t.w_skip)
            .variant(variant)
            .backward(s, y0, &dz, mlp::Dx::plain_if(skip_grad))?;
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
            mlp::Linear::new(x, w).variant(variant).backward(
                s,
                &dz_coarse,
                &dz_coarse,
                mlp::Dx::Masked(mask.0, mask.1),
            )?
        } else {
            mlp::Linear::new(x, w).variant(variant).backward(
                s,
                &dz_coarse,
                &dz_coarse,
                mlp::Dx::Plain,
            )?
        };
        let name = format!("{}.grad", self.specs[first].name);
        grads[2 * first] = Some(join_columns(s, &g_coarse.dw, &g_skip.dw, &name)?);
        grads[2 * first + 1] = Some(g_skip.db);
        Ok((g_coarse.dx, skip_grad.then_some(g_skip.dx)))
    }
}
