//! A shared MLP (a chain of 1x1 convolutions) forward and backward: the
//! building block of every stage and of the pose head.

use super::Model;
use crate::error::Result;
use crate::gpu::{Stream, Tensor};
use crate::ops::mlp;

/// The gradient a stage's backward returns w.r.t. its input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum InputGrad {
    /// None (the network input).
    Skip,
    Plain,
    /// The input is a ReLU output: its gradient leaves multiplied by
    /// `(input > 0)`, ready as the dZ of the layer that produced it.
    ReluMasked,
}

impl Model {
    /// Shared MLP over `layers`: the output of every layer.
    pub(super) fn mlp_forward(
        &self,
        s: &mut Stream,
        x: &Tensor,
        layers: std::ops::Range<usize>,
    ) -> Result<Vec<Tensor>> {
        let mut outs: Vec<Tensor> = Vec::with_capacity(layers.len());
        for l in layers {
            let (w, b) = self.wb(l);
            let input = outs.last().unwrap_or(x);
            let y = mlp::Linear::new(input, w)
                .bias(b)
                .relu(self.specs[l].relu)
                .forward(s)?;
            outs.push(y);
        }
        Ok(outs)
    }

    /// Backward of [`Self::mlp_forward`]: stores each layer's (dW, db) in
    /// `grads` and returns the gradient w.r.t. `x` as `input` asks. `dy` is the
    /// gradient w.r.t. the last output, with that layer's ReLU derivative
    /// already applied when `dy_masked`. Each dX leaves multiplied by the ReLU
    /// derivative of the layer below (`mlp::Dx::Masked`), so no
    /// layer reads its mask twice.
    pub(super) fn mlp_backward(
        &self,
        s: &mut Stream,
        (x, outs): (&Tensor, &[Tensor]),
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
                mlp::Linear::new(below, w)
                    .relu(relu)
                    .variant(variant)
                    .backward(s, &outs[i], &d, mlp::Dx::Masked(below, 1.0))?
            } else {
                let need_dx = i > 0 || input != InputGrad::Skip;
                mlp::Linear::new(below, w)
                    .relu(relu)
                    .variant(variant)
                    .backward(s, &outs[i], &d, mlp::Dx::plain_if(need_dx))?
            };
            grads[2 * l] = Some(g.dw);
            grads[2 * l + 1] = Some(g.db);
            (d, d_masked) = (g.dx, mask_below);
        }
        Ok(d)
    }
}
