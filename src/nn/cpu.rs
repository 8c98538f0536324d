//! CPU reference of the network, composed from the ops' CPU twins with the
//! GPU model's data flow (src/nn/model/), forward and backward. It runs the
//! whole batch at once: with dropout it matches the GPU when the GPU uses a
//! single micro-batch (the mask depends on the chunk, see
//! `model::chunk_dropout_seed`).

use super::config::ModelConfig;
use super::elementwise::cpu::add_assign;
use super::input::{prepare_points, turn_poses, HostInputs, Turn};
use super::model::{check_targets, Batch, LossValues, LossWeights, Outputs};
use super::params::{layer_specs, LayerSpec, Parameters};
use crate::error::Result;
use crate::ops::{ball_query, dropout, fps, group, interpolate, loss, mlp, pool, tensor};

/// A set abstraction's grouped input, its MLP's layer outputs and the pool's arg-max.
struct SaTape {
    grouped: Vec<f32>,
    outs: Vec<Vec<f32>>,
    argmax: Vec<u32>,
}

/// A feature propagation's neighbours, `[interpolated, skip]` input and MLP outputs.
struct FpTape {
    nn: (Vec<u32>, Vec<f32>),
    cat: Vec<f32>,
    outs: Vec<Vec<f32>>,
}

struct Tape {
    batch: usize,
    sa1: SaTape,
    nb2: Vec<u32>,
    sa2: SaTape,
    sa3: SaTape,
    f3: Vec<f32>,
    fp3: FpTape,
    fp2: FpTape,
    fp1: FpTape,
    hidden: Vec<f32>,
    hidden_dropped: Vec<f32>,
    logits: Vec<f32>,
    pose: Vec<Vec<f32>>,
}

struct Net<'a> {
    config: &'a ModelConfig,
    specs: Vec<LayerSpec>,
    params: &'a Parameters,
}

impl Net<'_> {
    fn range(&self, prefix: &str) -> std::ops::Range<usize> {
        let first = self
            .specs
            .iter()
            .position(|l| l.name.starts_with(prefix))
            .expect("stage");
        let count = self
            .specs
            .iter()
            .filter(|l| l.name.starts_with(prefix))
            .count();
        first..first + count
    }

    fn w(&self, l: usize) -> &[f32] {
        &self.params.tensors[2 * l].data
    }

    fn b(&self, l: usize) -> &[f32] {
        &self.params.tensors[2 * l + 1].data
    }

    fn layer(&self, x: &[f32], batch: usize, p: usize, l: usize) -> Vec<f32> {
        let s = &self.specs[l];
        mlp::cpu::linear_forward(
            x,
            self.w(l),
            self.b(l),
            mlp::cpu::LinearDims::new(batch, s.cin, s.cout, p),
            s.relu,
        )
    }

    fn mlp(&self, x: &[f32], batch: usize, p: usize, prefix: &str) -> Vec<Vec<f32>> {
        let mut outs: Vec<Vec<f32>> = Vec::new();
        for l in self.range(prefix) {
            let y = self.layer(outs.last().map_or(x, |v| v), batch, p, l);
            outs.push(y);
        }
        outs
    }

    /// Backward of [`Self::mlp`]: dX, and (dW, db) stored in `grads`.
    fn mlp_backward(
        &self,
        (x, outs): (&[f32], &[Vec<f32>]),
        batch: usize,
        p: usize,
        prefix: &str,
        dy: Vec<f32>,
        grads: &mut [Vec<f32>],
    ) -> Vec<f32> {
        let mut d = dy;
        for (i, l) in self.range(prefix).enumerate().rev() {
            let s = &self.specs[l];
            let input = if i == 0 { x } else { &outs[i - 1] };
            let dims = mlp::cpu::LinearDims::new(batch, s.cin, s.cout, p);
            d = self.layer_backward(l, (input, &outs[i]), &d, dims, s.relu, grads);
        }
        d
    }

    /// Backward of layer `l` (input `x`, output `y`): dX, and (dW, db) stored in `grads`.
    fn layer_backward(
        &self,
        l: usize,
        (x, y): (&[f32], &[f32]),
        dy: &[f32],
        dims: mlp::cpu::LinearDims,
        relu: bool,
        grads: &mut [Vec<f32>],
    ) -> Vec<f32> {
        let (dx, dw, db) = mlp::cpu::linear_backward(x, self.w(l), y, dy, dims, relu);
        grads[2 * l] = dw;
        grads[2 * l + 1] = db;
        dx
    }

    /// A set abstraction's MLP over `grouped` (`cols` columns per cloud) and the
    /// max-pool over groups of `k`: the tape and the pooled features.
    fn abstraction(
        &self,
        grouped: Vec<f32>,
        batch: usize,
        (cols, k): (usize, usize),
        prefix: &str,
    ) -> (SaTape, Vec<f32>) {
        let outs = self.mlp(&grouped, batch, cols, prefix);
        let (pooled, argmax) = pool::cpu::max_pool(outs.last().expect("layer"), k);
        let tape = SaTape {
            grouped,
            outs,
            argmax,
        };
        (tape, pooled)
    }

    /// Backward of [`Self::abstraction`] for the pooled gradient `d_pooled`.
    fn abstraction_backward(
        &self,
        sa: &SaTape,
        batch: usize,
        (cols, k): (usize, usize),
        prefix: &str,
        d_pooled: &[f32],
        grads: &mut [Vec<f32>],
    ) -> Vec<f32> {
        let d = pool::cpu::max_pool_backward(d_pooled, &sa.argmax, k);
        self.mlp_backward((&sa.grouped, &sa.outs), batch, cols, prefix, d, grads)
    }

    /// Backward of [`Self::propagate`] (`n`, `s`, `cu` as there) for the
    /// outputs' gradient `d_out`: the gradients of the `[interpolated, skip]`
    /// input and of `up`.
    fn propagate_backward(
        &self,
        fp: &FpTape,
        batch: usize,
        (n, s, cu): (usize, usize, usize),
        prefix: &str,
        d_out: Vec<f32>,
        grads: &mut [Vec<f32>],
    ) -> (Vec<f32>, Vec<f32>) {
        let d_cat = self.mlp_backward((&fp.cat, &fp.outs), batch, n, prefix, d_out, grads);
        let (idx, weight) = (&fp.nn.0, &fp.nn.1);
        let d_up = interpolate::cpu::interpolate_backward(&d_cat, 0, cu, idx, weight, batch, s);
        (d_cat, d_up)
    }

    /// A feature propagation onto the `n` points `dense`: `up` (`cu` channels at
    /// the `s` points `sparse`) interpolated, beside `skip` (`cs` channels), then
    /// the `prefix` MLP.
    fn propagate(
        &self,
        batch: usize,
        (dense, n): (&[f32], usize),
        (sparse, s): (&[f32], usize),
        (up, cu): (&[f32], usize),
        (skip, cs): (&[f32], usize),
        prefix: &str,
    ) -> FpTape {
        let nn = interpolate::cpu::three_nn(dense, sparse, batch, n, s);
        let mut cat = vec![0f32; batch * (cu + cs) * n];
        let up = interpolate::cpu::interpolate(up, &nn.0, &nn.1, batch, cu, s);
        tensor::cpu::copy_channels(&up, 0, &mut cat, 0, cu, batch, n);
        tensor::cpu::copy_channels(skip, 0, &mut cat, cu, cs, batch, n);
        let outs = self.mlp(&cat, batch, n, prefix);
        FpTape { nn, cat, outs }
    }

    fn forward(&self, inp: &HostInputs, dropout_seed: Option<u32>) -> Tape {
        let c = self.config;
        let w = c.widths();
        let (b, n) = (inp.batch, c.num_points);
        let (s1, k1, s2, k2) = (c.sa1.npoint, c.sa1.nsample, c.sa2.npoint, c.sa2.nsample);
        let i1 = fps::cpu::farthest_point_sampling(&inp.xyz, b, n, s1);
        let c1 = group::cpu::gather_points(&inp.xyz, &i1, b, n, s1);
        let nb1 =
            ball_query::cpu::ball_query(&inp.xyz, &c1, b, n, s1, c.network_radius(&c.sa1), k1);
        let g1 = group::cpu::group_points(
            &inp.xyz,
            &c1,
            &inp.features,
            &nb1,
            group::cpu::GroupDims {
                batch: b,
                n,
                s: s1,
                k: k1,
                c: c.point_features(),
            },
        );
        let (sa1, f1) = self.abstraction(g1, b, (s1 * k1, k1), "sa1.");

        let i2 = fps::cpu::farthest_point_sampling(&c1, b, s1, s2);
        let c2 = group::cpu::gather_points(&c1, &i2, b, s1, s2);
        let nb2 = ball_query::cpu::ball_query(&c1, &c2, b, s1, s2, c.network_radius(&c.sa2), k2);
        let g2 = group::cpu::group_points(
            &c1,
            &c2,
            &f1,
            &nb2,
            group::cpu::GroupDims {
                batch: b,
                n: s1,
                s: s2,
                k: k2,
                c: w.sa1,
            },
        );
        let (sa2, f2) = self.abstraction(g2, b, (s2 * k2, k2), "sa2.");

        let g3 = group::cpu::group_all(&c2, &f2, b, s2, w.sa2);
        let (sa3, f3) = self.abstraction(g3, b, (s2, s2), "sa3.");

        let origin = vec![0f32; b * 3];
        let fp3 = self.propagate(
            b,
            (&c2, s2),
            (&origin, 1),
            (&f3, w.sa3),
            (&f2, w.sa2),
            "fp3.",
        );
        let up = fp3.outs.last().expect("layer");
        let fp2 = self.propagate(b, (&c1, s1), (&c2, s2), (up, w.fp3), (&f1, w.sa1), "fp2.");
        let skip = 3 + c.point_features();
        let up = fp2.outs.last().expect("layer");
        let fp1 = self.propagate(
            b,
            (&inp.xyz, n),
            (&c1, s1),
            (up, w.fp2),
            (&inp.l0, skip),
            "fp1.",
        );

        let head = self.range("head.");
        let hidden = self.layer(fp1.outs.last().expect("layer"), b, n, head.start);
        let hidden_dropped = match dropout_seed {
            Some(seed) if c.dropout > 0.0 => dropout::cpu::dropout(&hidden, c.dropout, seed),
            _ => hidden.clone(),
        };
        let logits = self.layer(&hidden_dropped, b, n, head.start + 1);
        let pose = self.mlp(&f3, b, 1, "pose.");
        Tape {
            batch: b,
            sa1,
            nb2,
            sa2,
            sa3,
            f3,
            fp3,
            fp2,
            fp1,
            hidden,
            hidden_dropped,
            logits,
            pose,
        }
    }

    fn backward(
        &self,
        t: &Tape,
        labels: &[u32],
        targets: &[f32],
        weights: &LossWeights,
        seed: u32,
    ) -> (f32, f32, Vec<Vec<f32>>) {
        let c = self.config;
        let w = c.widths();
        let (b, n) = (t.batch, c.num_points);
        let (s1, k1, s2, k2) = (c.sa1.npoint, c.sa1.nsample, c.sa2.npoint, c.sa2.nsample);
        let mut grads = vec![Vec::new(); self.params.tensors.len()];
        let class = weights.table(labels, b, c.classes);
        let (ce, d_logits) = loss::cpu::softmax_cross_entropy(
            &t.logits, labels, &class, b, c.classes, n, weights.ce,
        );
        let (mse, d_pose) =
            loss::cpu::mean_squared_error(t.pose.last().expect("layer"), targets, weights.mse);

        let head = self.range("head.");
        let (h1, h0) = (head.start + 1, head.start);
        let dims = mlp::cpu::LinearDims::new(b, c.head_hidden, c.classes, n);
        let io = (&t.hidden_dropped[..], &t.logits[..]);
        let dx = self.layer_backward(h1, io, &d_logits, dims, false, &mut grads);
        let d_hidden = if c.dropout > 0.0 {
            dropout::cpu::dropout(&dx, c.dropout, seed)
        } else {
            dx
        };
        let dims = mlp::cpu::LinearDims::new(b, w.fp1, c.head_hidden, n);
        let io = (&t.fp1.outs.last().expect("layer")[..], &t.hidden[..]);
        let d_u0 = self.layer_backward(h0, io, &d_hidden, dims, true, &mut grads);

        let (_, d_fp2) =
            self.propagate_backward(&t.fp1, b, (n, s1, w.fp2), "fp1.", d_u0, &mut grads);
        let (d_cat2, d_fp3) =
            self.propagate_backward(&t.fp2, b, (s1, s2, w.fp3), "fp2.", d_fp2, &mut grads);
        let mut d_f1 = vec![0f32; b * w.sa1 * s1];
        tensor::cpu::copy_channels(&d_cat2, w.fp3, &mut d_f1, 0, w.sa1, b, s1);
        let (d_cat3, mut d_f3) =
            self.propagate_backward(&t.fp3, b, (s2, 1, w.sa3), "fp3.", d_fp3, &mut grads);
        let mut d_f2 = vec![0f32; b * w.sa2 * s2];
        tensor::cpu::copy_channels(&d_cat3, w.sa3, &mut d_f2, 0, w.sa2, b, s2);
        let d_f3_pose = self.mlp_backward((&t.f3, &t.pose), b, 1, "pose.", d_pose, &mut grads);
        add_assign(&mut d_f3, &d_f3_pose);

        let d_g3 = self.abstraction_backward(&t.sa3, b, (s2, s2), "sa3.", &d_f3, &mut grads);
        add_assign(
            &mut d_f2,
            &group::cpu::group_all_backward(&d_g3, b, s2, w.sa2),
        );
        let cols = (s2 * k2, k2);
        let d_g2 = self.abstraction_backward(&t.sa2, b, cols, "sa2.", &d_f2, &mut grads);
        add_assign(
            &mut d_f1,
            &group::cpu::group_points_backward(&d_g2, &t.nb2, b, s1, s2 * k2, w.sa1),
        );
        let cols = (s1 * k1, k1);
        self.abstraction_backward(&t.sa1, b, cols, "sa1.", &d_f1, &mut grads);
        (ce, mse, grads)
    }
}

fn net<'a>(config: &'a ModelConfig, params: &'a Parameters) -> Result<Net<'a>> {
    config.validate()?;
    params.check(config)?;
    Ok(Net {
        config,
        specs: layer_specs(config),
        params,
    })
}

/// CPU twin of `Model::forward`.
pub fn forward(
    config: &ModelConfig,
    params: &Parameters,
    points: &[f32],
    batch: usize,
) -> Result<Outputs> {
    let net = net(config, params)?;
    let inp = prepare_points(config, points, batch)?;
    let t = net.forward(&inp, None);
    let (n, k) = (config.num_points, config.classes);
    let mut logits = Vec::with_capacity(batch * n * k);
    for bi in 0..batch {
        for j in 0..n {
            logits.extend((0..k).map(|c| t.logits[(bi * k + c) * n + j]));
        }
    }
    let mut poses = t.pose.last().expect("layer").clone();
    turn_poses(&mut poses, &inp.yaw, &inp.single, Turn::Back);
    Ok(Outputs { logits, poses })
}

/// CPU twin of `Model::loss_and_gradients` (one chunk): losses and the
/// gradients in parameter order.
pub fn loss_and_gradients(
    config: &ModelConfig,
    params: &Parameters,
    batch: &Batch,
    weights: &LossWeights,
    dropout_seed: u32,
) -> Result<(LossValues, Vec<Vec<f32>>)> {
    let net = net(config, params)?;
    let inp = prepare_points(config, batch.points, batch.batch)?;
    check_targets(config, batch)?;
    let mut pose_targets = batch.pose_targets.to_vec();
    turn_poses(&mut pose_targets, &inp.yaw, &inp.single, Turn::In);
    let t = net.forward(&inp, Some(dropout_seed));
    let (ce, mse, grads) = net.backward(&t, batch.labels, &pose_targets, weights, dropout_seed);
    let (ce, mse) = (ce as f64, mse as f64);
    Ok((
        LossValues {
            ce,
            mse,
            total: weights.ce as f64 * ce + weights.mse as f64 * mse,
        },
        grads,
    ))
}
