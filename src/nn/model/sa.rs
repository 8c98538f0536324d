//! The set abstractions: a shared MLP with its max-pool, and SA2's first
//! layer through `ops::grouped_linear`.

use super::layers::InputGrad;
use super::passes::{SaRecord, Tape};
use super::Model;
use crate::error::Result;
use crate::gpu::{Stream, Tensor};
use crate::ops::compact::{gather_columns, Compaction};
use crate::ops::grouped_linear::{self, SplitWeight};
use crate::ops::mlp::Dx;
use crate::ops::pooled_linear::{PooledLayer, PooledLinear};
use crate::ops::{inverse_index, pool};

/// A set abstraction's forward outputs (see `Model::set_abstraction_forward`).
pub(super) struct SaOutputs {
    pub(super) hidden: Vec<Tensor>,
    pub(super) last: Option<Tensor>,
    /// `[B, C, S]` in every layout.
    pub(super) pooled: Tensor,
    /// Flat `[1, C, G]` in a compacted stage.
    pub(super) argmax: Tensor,
    /// A compacted stage's pooled output, flat `[1, C, G]`.
    pub(super) flat_pooled: Option<Tensor>,
}

impl Model {
    /// A set abstraction's shared MLP over `layers` and its max-pool over
    /// groups of `nsample` columns: the outputs of the layers but the last,
    /// the last one where kept, and (pooled, arg-max). The last layer and the
    /// pool go through `pooled_linear`, which on software adapters never
    /// stores the full last-layer output.
    ///
    /// With `compact`, `x` is the stage's flat `[1, C, P]` input and the last
    /// layer pools class by class; `pooled` comes back as `[B, C, S]`.
    pub(super) fn set_abstraction_forward(
        &self,
        s: &mut Stream,
        x: &Tensor,
        layers: std::ops::Range<usize>,
        nsample: usize,
        compact: Option<&Compaction>,
    ) -> Result<SaOutputs> {
        let last = layers.end - 1;
        let hidden = self.mlp_forward(s, x, layers.start..last)?;
        let (w, b) = self.wb(last);
        let input = hidden.last().unwrap_or(x);
        let relu = self.specs[last].relu;
        if let Some(k) = compact {
            let groups = k.plan.batch * k.plan.groups;
            let (flat, argmax) = PooledLinear::new(input, w, b).relu(relu).forward_ranges(
                s,
                &k.plan.ranges,
                groups,
            )?;
            let pooled = gather_columns(s, &flat, &k.groups_from_flat)?;
            return Ok(SaOutputs {
                hidden,
                last: None,
                pooled,
                argmax,
                flat_pooled: Some(flat),
            });
        }
        let out = PooledLinear::new(input, w, b)
            .relu(relu)
            .forward(s, nsample)?;
        Ok(SaOutputs {
            hidden,
            last: out.y,
            pooled: out.pooled,
            argmax: out.argmax,
            flat_pooled: None,
        })
    }

    /// Backward of a set abstraction's shared MLP and max-pool (`stage`, as its
    /// forward recorded it): the last layer and the pool together by the sparse
    /// kernel (only arg-max columns carry gradient), the others by
    /// [`Self::mlp_backward`]; returns the gradient w.r.t. the stage's input as
    /// `input` asks. A compacted stage takes `d_pooled` `[B, C, S]` and works on
    /// and returns flat tensors.
    pub(super) fn set_abstraction_backward(
        &self,
        s: &mut Stream,
        stage: &SaRecord<'_>,
        d_pooled: &Tensor,
        input: InputGrad,
        grads: &mut [Option<Tensor>],
    ) -> Result<Tensor> {
        let SaRecord {
            x,
            outs,
            last_out,
            pooled,
            ref layers,
            compact,
        } = *stage;
        let last = layers.end - 1;
        // Layers of the stage; `outs` holds all outputs but the last.
        let n = outs.len() + 1;
        let mut layer = PooledLayer {
            x: outs.last().unwrap_or(x),
            w: self.wb(last).0,
            y: last_out,
            pooled: pooled.0,
            argmax: pooled.1,
            nsample: pooled.2,
            relu: self.specs[last].relu,
        };
        // dX leaves with the ReLU derivative of the layer below (or of the
        // stage input) applied, as in `mlp_backward`.
        let mask_below = if n > 1 {
            self.specs[last - 1].relu
        } else {
            input == InputGrad::ReluMasked
        };
        let need_dx = input != InputGrad::Skip || n > 1;
        let dx = if mask_below {
            Dx::Masked(layer.x, 1.0)
        } else {
            Dx::plain_if(need_dx)
        };
        let g = if let Some(c) = compact {
            let d_flat = gather_columns(s, d_pooled, &c.maps.flat_groups)?;
            layer.pooled = &c.flat_pooled;
            layer.backward_ranges(s, &d_flat, &c.maps.plan.ranges, dx)?
        } else {
            layer.backward(s, d_pooled, dx, None)?
        };
        grads[2 * last] = Some(g.dw);
        grads[2 * last + 1] = Some(g.db);
        if n == 1 {
            return Ok(g.dx);
        }
        let dy = (g.dx, mask_below);
        self.mlp_backward(s, (x, outs), layers.start..last, dy, input, grads)
    }

    /// SA2's shared MLP on the groups `nb2` of the SA1 points (features `f1`,
    /// `rel2` = their `xyz - centre`): the split first-layer weight and the
    /// output of every layer. The first layer goes through `grouped_linear`,
    /// which multiplies the SA1 features once per SA1 point instead of once per
    /// group member (~32x fewer products in the paper network): an
    /// implementation deviation (README, operators) with the dense layer's
    /// math up to float summation order; the CPU reference (`nn::cpu`) keeps
    /// the dense formulation.
    ///
    /// With `compact`, the first layer stores its output in the flat layout
    /// (`GroupedLinear::compact`) and the rest of the stage runs compacted.
    pub(super) fn sa2_forward(
        &self,
        s: &mut Stream,
        f1: &Tensor,
        nb2: &Tensor,
        rel2: &Tensor,
        compact: Option<&Compaction>,
    ) -> Result<(SplitWeight, SaOutputs)> {
        let layers = self.stages.sa2.clone();
        let (w, b) = self.wb(layers.start);
        let split = grouped_linear::split_weight(s, w)?;
        let relu = self.specs[layers.start].relu;
        // A one-layer SA2 is never compacted (see record_forward).
        let flat = compact.filter(|_| layers.len() > 1);
        let y0 = grouped_linear::GroupedLayer {
            features: f1,
            idx: nb2,
            rel: rel2,
            w: &split,
            compact: flat,
        }
        .forward(s, b, relu)?;
        let nsample = self.config.sa2.nsample;
        if layers.len() == 1 {
            // The first layer is the last: the plain pool (its backward too).
            let (pooled, argmax) = pool::max_pool(s, &y0, nsample)?;
            let hidden = vec![y0];
            return Ok((
                split,
                SaOutputs {
                    hidden,
                    last: None,
                    pooled,
                    argmax,
                    flat_pooled: None,
                },
            ));
        }
        let rest = layers.start + 1..layers.end;
        let mut rest = self.set_abstraction_forward(s, &y0, rest, nsample, compact)?;
        rest.hidden.insert(0, y0);
        Ok((split, rest))
    }

    /// Backward of SA2's first layer from the gradient w.r.t. its output, with
    /// the layer's ReLU derivative already applied when it has one: stores its
    /// (dW, db) and returns the gradient w.r.t. the SA1 features.
    pub(super) fn sa2_first_layer_backward(
        &self,
        s: &mut Stream,
        t: &Tape,
        dz: Tensor,
        grads: &mut [Option<Tensor>],
    ) -> Result<Tensor> {
        let first = self.stages.sa2.start;
        let inverse = inverse_index::build(s, &t.nb2, self.config.sa1.npoint)?;
        let compact = t.compact2.as_ref().map(|c| &c.maps);
        let g = grouped_linear::GroupedLayer {
            features: &t.f1,
            idx: &t.nb2,
            rel: &t.rel2,
            w: &t.w2,
            compact,
        }
        .backward(s, &inverse, &dz, true)?;
        grads[2 * first] = Some(g.dw);
        grads[2 * first + 1] = Some(g.db);
        Ok(g.dx)
    }
}
