//! The function head (conv + ReLU, dropout in training, conv -> logits) on
//! FP1's output; the pose head is a shared MLP on the global feature
//! (`layers`).

use super::passes::Tape;
use super::Model;
use crate::error::Result;
use crate::gpu::{Stream, Tensor};
use crate::ops::{dropout, mlp};

impl Model {
    /// The hidden layer (after ReLU, and the dropout seeded by `dropout_seed`
    /// where the model has one) and the logits `[B, classes, N]`.
    pub(super) fn function_head_forward(
        &self,
        s: &mut Stream,
        fp1_out: &Tensor,
        dropout_seed: Option<u32>,
    ) -> Result<(Tensor, Tensor)> {
        let head = self.stages.head.clone();
        let (w0, b0) = self.wb(head.start);
        // Dropout rides on head.0's output stores (bit-identical to the
        // separate kernel, one pass over the hidden layer fewer).
        let rate = self.config.dropout;
        let hidden = match dropout_seed {
            Some(seed) if rate > 0.0 => {
                let variant = mlp::default_variant(s);
                mlp::Linear::new(fp1_out, w0)
                    .bias(b0)
                    .relu(true)
                    .dropout(rate, seed)
                    .variant(variant)
                    .forward(s)?
            }
            _ => mlp::Linear::new(fp1_out, w0)
                .bias(b0)
                .relu(true)
                .forward(s)?,
        };
        let (w1, b1) = self.wb(head.start + 1);
        let logits = mlp::Linear::new(&hidden, w1).bias(b1).forward(s)?;
        Ok((hidden, logits))
    }

    /// Backward of [`Self::function_head_forward`] from the logits' gradient:
    /// stores both layers' (dW, db) and returns the gradient w.r.t. FP1's
    /// output, multiplied by `(fp1_out > 0)` when `fp1_relu`.
    pub(super) fn function_head_backward(
        &self,
        s: &mut Stream,
        t: &Tape,
        dlogits: &Tensor,
        fp1_relu: bool,
        grads: &mut [Option<Tensor>],
    ) -> Result<Tensor> {
        let head = self.stages.head.clone();
        let variant = mlp::default_variant(s);
        // head.0's dZ is the dropout scale times (head_hidden > 0) times
        // W1^T dlogits: head.0's ReLU derivative and the dropout mask at once
        // (no dropout_backward pass), computed where head.0's kernels load it
        // instead of being stored (mlp::head_backward).
        let rate = self.config.dropout;
        let dropout_scale = if rate > 0.0 {
            dropout::mask_params("dropout", rate)?.1
        } else {
            1.0
        };
        let (w1, w0) = (self.wb(head.start + 1).0, self.wb(head.start).0);
        let fp1_out = t.fp1.last();
        // FP1's last layer takes its ReLU derivative from head.0's dX store.
        let dx_mask = fp1_relu.then_some(fp1_out);
        let layers = mlp::HeadLayers {
            x: fp1_out,
            w0,
            hidden: &t.head_hidden,
            w1,
            dropout_scale,
            dx_mask,
            variant,
        };
        let (g1, g0) = mlp::head_backward(s, &layers, dlogits)?;
        grads[2 * (head.start + 1)] = Some(g1.dw);
        grads[2 * (head.start + 1) + 1] = Some(g1.db);
        grads[2 * head.start] = Some(g0.dw);
        grads[2 * head.start + 1] = Some(g0.db);
        Ok(g0.dx)
    }
}
