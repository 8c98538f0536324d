//! One micro-batch's forward pass (its tape) and backward pass, stage by stage.

use super::compaction::{compacted, CompactedStage};
use super::fp::FpTape;
use super::layers::InputGrad;
use super::{LossWeights, Model, Recorder};
use crate::error::{Error, Result};
use crate::gpu::{DType, Gpu, Tensor};
use crate::nn::elementwise::{add_assign, relu_mask};
use crate::nn::input::HostInputs;
use crate::ops::compact::gather_columns_with;
use crate::ops::grouped_linear::SplitWeight;
use crate::ops::{ball_query, fps, group, interpolate, loss, pool};

/// What a set abstraction's forward pass recorded, for its backward
/// (`Model::set_abstraction_backward`).
pub(super) struct SaRecord<'a> {
    /// The stage's input.
    pub(super) x: &'a Tensor,
    /// Its layers' outputs but the last, and the last where it was kept.
    pub(super) outs: &'a [Tensor],
    pub(super) last_out: Option<&'a Tensor>,
    /// (pooled output, arg-max, neighbours per group).
    pub(super) pooled: (&'a Tensor, &'a Tensor, usize),
    /// The stage's layers.
    pub(super) layers: std::ops::Range<usize>,
    /// The compacted layout, where the stage ran compacted.
    pub(super) compact: Option<&'a CompactedStage>,
}

/// Forward tensors kept for the backward pass.
pub(super) struct Tape {
    pub(super) g1: Tensor,
    /// Each set abstraction's layer outputs but the last, and the last one
    /// where the forward kept it (the dense pooled_linear variant).
    pub(super) sa1: Vec<Tensor>,
    pub(super) sa1_last: Option<Tensor>,
    /// Pooled SA1 features `[B, C1, S1]` and their arg-max.
    pub(super) f1: Tensor,
    pub(super) argmax1: Tensor,
    /// SA1 and SA2 where they ran compacted (then `g1`, `sa*` and `argmax*`
    /// are flat; SA2's first output `sa2[0]` too).
    pub(super) compact1: Option<CompactedStage>,
    /// SA2's first layer (the SA1 features `f1` are its input): its groups,
    /// their `xyz - centre` `[B, 3, S2 * K2]` and the split weight.
    pub(super) nb2: Tensor,
    pub(super) rel2: Tensor,
    pub(super) w2: SplitWeight,
    pub(super) sa2: Vec<Tensor>,
    pub(super) sa2_last: Option<Tensor>,
    pub(super) f2: Tensor,
    pub(super) argmax2: Tensor,
    pub(super) compact2: Option<CompactedStage>,
    pub(super) g3: Tensor,
    pub(super) sa3: Vec<Tensor>,
    pub(super) sa3_last: Option<Tensor>,
    pub(super) argmax3: Tensor,
    /// Global feature `[B, C3, 1]`.
    pub(super) f3: Tensor,
    pub(super) fp3: FpTape,
    pub(super) fp2: FpTape,
    pub(super) fp1: FpTape,
    /// Head hidden layer after ReLU and dropout (training) or ReLU alone.
    pub(super) head_hidden: Tensor,
    pub(super) logits: Tensor,
    pub(super) pose: Vec<Tensor>,
}

impl Model {
    /// Records the forward pass of one micro-batch; `dropout_seed` enables dropout.
    pub(super) fn record_forward(
        &self,
        rec: &mut Recorder,
        gpu: &Gpu,
        inp: &HostInputs,
        dropout_seed: Option<u32>,
    ) -> Result<Tape> {
        let c = &self.config;
        let (b, n) = (inp.batch, c.num_points);
        let xyz = gpu.upload_f32("input.xyz", &inp.xyz, &[b, n, 3])?;
        let f = c.point_features();
        let features = gpu.upload_f32("input.features", &inp.features, &[b, f, n])?;
        let l0 = gpu.upload_f32("input.xyz_features", &inp.l0, &[b, 3 + f, n])?;

        // Sampling and grouping of SA1 and SA2 (they depend on xyz only),
        // then the stages' compaction plans.
        let s = rec.s();
        let i1 = fps::farthest_point_sampling(s, &xyz, c.sa1.npoint)?;
        let c1 = group::gather_points(s, &xyz, &i1)?;
        let nb1 = ball_query::ball_query(s, &xyz, &c1, c.network_radius(&c.sa1), c.sa1.nsample)?;
        let i2 = fps::farthest_point_sampling(s, &c1, c.sa2.npoint)?;
        let c2 = group::gather_points(s, &c1, &i2)?;
        let nb2 = ball_query::ball_query(s, &c1, &c2, c.network_radius(&c.sa2), c.sa2.nsample)?;
        // SA2's first layer runs padded; compacting a one-layer SA2 would save nothing.
        let sa2_layers = self.stages.sa2.clone();
        let sa2_compactable = if sa2_layers.len() > 1 {
            sa2_layers.start + 1..sa2_layers.end
        } else {
            0..0
        };
        let mut plans = if sa2_compactable.is_empty() {
            self.plan_compactions(rec, gpu, &[(&nb1, self.stages.sa1.clone(), c.sa1.nsample)])?
        } else {
            self.plan_compactions(
                rec,
                gpu,
                &[
                    (&nb1, self.stages.sa1.clone(), c.sa1.nsample),
                    (&nb2, sa2_compactable, c.sa2.nsample),
                ],
            )?
        };
        plans.resize_with(2, || None);
        let k2 = plans.pop().flatten();
        let k1 = plans.pop().flatten();
        rec.mark("forward sampling")?;
        // SA1.
        let s = rec.s();
        let g1 = group::group_points(s, &xyz, &c1, Some(&features), &nb1)?;
        let g1 = match &k1 {
            Some(k) => gather_columns_with(s, &g1, &k.flat_from_padded, true)?,
            None => g1,
        };
        let sa1 = self.set_abstraction_forward(
            s,
            &g1,
            self.stages.sa1.clone(),
            c.sa1.nsample,
            k1.as_ref(),
        )?;
        let f1 = sa1.pooled;
        rec.mark("forward sa1")?;
        // SA2.
        let s = rec.s();
        let rel2 = group::group_points(s, &c1, &c2, None, &nb2)?;
        let (w2, sa2) = self.sa2_forward(s, &f1, &nb2, &rel2, k2.as_ref())?;
        let f2 = sa2.pooled;
        rec.mark("forward sa2")?;
        // SA3: one group of all SA2 points.
        let s = rec.s();
        let g3 = group::group_all(s, &c2, Some(&f2))?;
        let sa3 =
            self.set_abstraction_forward(s, &g3, self.stages.sa3.clone(), c.sa2.npoint, None)?;
        let f3 = sa3.pooled;
        rec.mark("forward sa3")?;
        // FP3: the single global point (at the origin) spreads to every SA2 point.
        let s = rec.s();
        let origin = gpu.zeros("sa3.centre", &[b, 1, 3], DType::F32)?;
        let nn3 = interpolate::three_nn(s, &c2, &origin)?;
        let fp3 = self.feature_propagation_forward(s, &f3, &f2, nn3, self.stages.fp3.clone())?;
        rec.mark("forward fp3")?;
        // FP2.
        let s = rec.s();
        let nn2 = interpolate::three_nn(s, &c1, &c2)?;
        let fp2 =
            self.feature_propagation_forward(s, fp3.last(), &f1, nn2, self.stages.fp2.clone())?;
        rec.mark("forward fp2")?;
        // FP1: skip features [xyz, point features].
        let s = rec.s();
        let nn1 = interpolate::three_nn(s, &xyz, &c1)?;
        let fp1 =
            self.feature_propagation_forward(s, fp2.last(), &l0, nn1, self.stages.fp1.clone())?;
        rec.mark("forward fp1")?;
        // Function head.
        let s = rec.s();
        let (head_hidden, logits) = self.function_head_forward(s, fp1.last(), dropout_seed)?;
        rec.mark("forward head")?;
        // Pose head on the global feature (P = 1).
        let s = rec.s();
        let pose = self.mlp_forward(s, &f3, self.stages.pose.clone())?;
        rec.mark("forward pose")?;
        Ok(Tape {
            g1,
            sa1: sa1.hidden,
            sa1_last: sa1.last,
            f1,
            argmax1: sa1.argmax,
            compact1: compacted(k1, sa1.flat_pooled),
            nb2,
            rel2,
            w2,
            sa2: sa2.hidden,
            sa2_last: sa2.last,
            f2,
            argmax2: sa2.argmax,
            compact2: compacted(k2, sa2.flat_pooled),
            g3,
            sa3: sa3.hidden,
            sa3_last: sa3.last,
            argmax3: sa3.argmax,
            f3,
            fp3,
            fp2,
            fp1,
            head_hidden,
            logits,
            pose,
        })
    }

    /// Records losses and the backward pass of one micro-batch: (CE, MSE, gradients).
    pub(super) fn record_backward(
        &self,
        rec: &mut Recorder,
        t: &Tape,
        (labels, targets): (&Tensor, &Tensor),
        class: &[f32],
        weights: &LossWeights,
        share: f32,
    ) -> Result<(Tensor, Tensor, Vec<Tensor>)> {
        let c = &self.config;
        let w = c.widths();
        let mut grads: Vec<Option<Tensor>> = vec![None; self.params.len()];
        let s = rec.s();
        let ce = loss::softmax_cross_entropy(s, &t.logits, labels, class, weights.ce * share)?;
        let pose_out = t.pose.last().expect("non-empty");
        let mse = loss::mean_squared_error(s, pose_out, targets, weights.mse * share)?;
        rec.mark("backward loss")?;
        // Function head.
        let s = rec.s();
        let fp1_relu = self.specs[self.stages.fp1.end - 1].relu;
        let d_fp1 = self.function_head_backward(s, t, &ce.grad, fp1_relu, &mut grads)?;
        rec.mark("backward head")?;
        // FP1 (no gradient w.r.t. its skip input, the network input). The
        // gradients w.r.t. FP2's and FP3's outputs leave with those layers'
        // ReLU derivative applied.
        let s = rec.s();
        let fp2_relu = self.specs[self.stages.fp2.end - 1].relu;
        let (d_fp2, _) = self.feature_propagation_backward(
            s,
            &t.fp1,
            self.stages.fp1.clone(),
            (d_fp1, fp1_relu),
            (fp2_relu, false),
            &mut grads,
        )?;
        rec.mark("backward fp1")?;
        // FP2.
        let s = rec.s();
        let fp3_relu = self.specs[self.stages.fp3.end - 1].relu;
        let (d_fp3, d_f1) = self.feature_propagation_backward(
            s,
            &t.fp2,
            self.stages.fp2.clone(),
            (d_fp2, fp2_relu),
            (fp3_relu, true),
            &mut grads,
        )?;
        let d_f1 = d_f1.expect("asked for");
        rec.mark("backward fp2")?;
        // FP3: the gradient w.r.t. the global feature stays unmasked, as the
        // pose head's joins it.
        let s = rec.s();
        let (d_f3, d_f2) = self.feature_propagation_backward(
            s,
            &t.fp3,
            self.stages.fp3.clone(),
            (d_fp3, fp3_relu),
            (false, true),
            &mut grads,
        )?;
        let d_f2 = d_f2.expect("asked for");
        rec.mark("backward fp3")?;
        // Pose head; its gradient joins FP3's at the global feature.
        let s = rec.s();
        let d_f3_pose = self.mlp_backward(
            s,
            (&t.f3, &t.pose),
            self.stages.pose.clone(),
            (mse.grad, false),
            InputGrad::Plain,
            &mut grads,
        )?;
        add_assign(s, &d_f3, &d_f3_pose)?;
        rec.mark("backward pose")?;
        // SA3.
        let s = rec.s();
        let sa3 = SaRecord {
            x: &t.g3,
            outs: &t.sa3,
            last_out: t.sa3_last.as_ref(),
            pooled: (&t.f3, &t.argmax3, c.sa2.npoint),
            layers: self.stages.sa3.clone(),
            compact: None,
        };
        let d_g3 = self.set_abstraction_backward(s, &sa3, &d_f3, InputGrad::Plain, &mut grads)?;
        let d_f2_sa3 = group::group_all_backward(s, &d_g3, w.sa2)?;
        add_assign(s, &d_f2, &d_f2_sa3)?;
        rec.mark("backward sa3")?;
        // SA2.
        let s = rec.s();
        let sa2 = self.stages.sa2.clone();
        // The last layer goes with the pool (sparse), the first through
        // grouped_linear; a one-layer SA2 takes the dense pool backward. The
        // gradient w.r.t. the first layer's output comes with its ReLU
        // derivative applied.
        let sa2_relu = self.specs[sa2.start].relu;
        let dz0 = if sa2.len() > 1 {
            let input = if sa2_relu {
                InputGrad::ReluMasked
            } else {
                InputGrad::Plain
            };
            let rest = SaRecord {
                x: &t.sa2[0],
                outs: &t.sa2[1..],
                last_out: t.sa2_last.as_ref(),
                pooled: (&t.f2, &t.argmax2, c.sa2.nsample),
                layers: sa2.start + 1..sa2.end,
                compact: t.compact2.as_ref(),
            };
            self.set_abstraction_backward(s, &rest, &d_f2, input, &mut grads)?
            // (Flat where SA2 is compacted: grouped_linear's backward reads it so.)
        } else {
            let d_y0 = pool::max_pool_backward(s, &d_f2, &t.argmax2, c.sa2.nsample)?;
            if sa2_relu {
                relu_mask(s, &d_y0, &t.sa2[0])?
            } else {
                d_y0
            }
        };
        let d_f1_sa2 = self.sa2_first_layer_backward(s, t, dz0, &mut grads)?;
        add_assign(s, &d_f1, &d_f1_sa2)?;
        rec.mark("backward sa2")?;
        // SA1: no gradient w.r.t. the input.
        let s = rec.s();
        let sa1 = SaRecord {
            x: &t.g1,
            outs: &t.sa1,
            last_out: t.sa1_last.as_ref(),
            pooled: (&t.f1, &t.argmax1, c.sa1.nsample),
            layers: self.stages.sa1.clone(),
            compact: t.compact1.as_ref(),
        };
        self.set_abstraction_backward(s, &sa1, &d_f1, InputGrad::Skip, &mut grads)?;
        rec.mark("backward sa1")?;
        let grads = grads
            .into_iter()
            .enumerate()
            .map(|(i, g)| {
                g.ok_or_else(|| Error::Invalid(format!("internal: no gradient for parameter {i}")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok((ce.loss, mse.loss, grads))
    }
}
