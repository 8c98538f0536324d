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

struct Tape {
    batch: usize,
    g1: Vec<f32>,
    sa1: Vec<Vec<f32>>,
    argmax1: Vec<u32>,
    nb2: Vec<u32>,
    g2: Vec<f32>,
    sa2: Vec<Vec<f32>>,
    argmax2: Vec<u32>,
    g3: Vec<f32>,
    sa3: Vec<Vec<f32>>,
    argmax3: Vec<u32>,
    f3: Vec<f32>,
    nn3: (Vec<u32>, Vec<f32>),
    cat3: Vec<f32>,
    fp3: Vec<Vec<f32>>,
    nn2: (Vec<u32>, Vec<f32>),
    cat2: Vec<f32>,
    fp2: Vec<Vec<f32>>,
    nn1: (Vec<u32>, Vec<f32>),
    cat1: Vec<f32>,
    fp1: Vec<Vec<f32>>,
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
            mlp::cpu::LinearDims {
                batch,
                cin: s.cin,
                cout: s.cout,
                p,
            },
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
    #[allow(clippy::too_many_arguments)]
    fn mlp_backward(
        &self,
        x: &[f32],
        outs: &[Vec<f32>],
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
            let (dx, dw, db) = mlp::cpu::linear_backward(
                input,
                self.w(l),
                &outs[i],
                &d,
                mlp::cpu::LinearDims {
                    batch,
                    cin: s.cin,
                    cout: s.cout,
                    p,
                },
                s.relu,
            );
            grads[2 * l] = dw;
            grads[2 * l + 1] = db;
            d = dx;
        }
        d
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
        let sa1 = self.mlp(&g1, b, s1 * k1, "sa1.");
        let (f1, argmax1) = pool::cpu::max_pool(sa1.last().expect("layer"), k1);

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
        let sa2 = self.mlp(&g2, b, s2 * k2, "sa2.");
        let (f2, argmax2) = pool::cpu::max_pool(sa2.last().expect("layer"), k2);

        let g3 = group::cpu::group_all(&c2, &f2, b, s2, w.sa2);
        let sa3 = self.mlp(&g3, b, s2, "sa3.");
        let (f3, argmax3) = pool::cpu::max_pool(sa3.last().expect("layer"), s2);

        let origin = vec![0f32; b * 3];
        let nn3 = interpolate::cpu::three_nn(&c2, &origin, b, s2, 1);
        let mut cat3 = vec![0f32; b * (w.sa3 + w.sa2) * s2];
        let up = interpolate::cpu::interpolate(&f3, &nn3.0, &nn3.1, b, w.sa3, 1);
        tensor::cpu::copy_channels(&up, 0, &mut cat3, 0, w.sa3, b, s2);
        tensor::cpu::copy_channels(&f2, 0, &mut cat3, w.sa3, w.sa2, b, s2);
        let fp3 = self.mlp(&cat3, b, s2, "fp3.");

        let nn2 = interpolate::cpu::three_nn(&c1, &c2, b, s1, s2);
        let mut cat2 = vec![0f32; b * (w.fp3 + w.sa1) * s1];
        let up =
            interpolate::cpu::interpolate(fp3.last().expect("layer"), &nn2.0, &nn2.1, b, w.fp3, s2);
        tensor::cpu::copy_channels(&up, 0, &mut cat2, 0, w.fp3, b, s1);
        tensor::cpu::copy_channels(&f1, 0, &mut cat2, w.fp3, w.sa1, b, s1);
        let fp2 = self.mlp(&cat2, b, s1, "fp2.");

        let nn1 = interpolate::cpu::three_nn(&inp.xyz, &c1, b, n, s1);
        let skip = 3 + c.point_features();
        let mut cat1 = vec![0f32; b * (w.fp2 + skip) * n];
        let up =
            interpolate::cpu::interpolate(fp2.last().expect("layer"), &nn1.0, &nn1.1, b, w.fp2, s1);
        tensor::cpu::copy_channels(&up, 0, &mut cat1, 0, w.fp2, b, n);
        tensor::cpu::copy_channels(&inp.l0, 0, &mut cat1, w.fp2, skip, b, n);
        let fp1 = self.mlp(&cat1, b, n, "fp1.");

        let head = self.range("head.");
        let hidden = self.layer(fp1.last().expect("layer"), b, n, head.start);
        let hidden_dropped = match dropout_seed {
            Some(seed) if c.dropout > 0.0 => dropout::cpu::dropout(&hidden, c.dropout, seed),
            _ => hidden.clone(),
        };
        let logits = self.layer(&hidden_dropped, b, n, head.start + 1);
        let pose = self.mlp(&f3, b, 1, "pose.");
        Tape {
            batch: b,
            g1,
            sa1,
            argmax1,
            nb2,
            g2,
            sa2,
            argmax2,
            g3,
            sa3,
            argmax3,
            f3,
            nn3,
            cat3,
            fp3,
            nn2,
            cat2,
            fp2,
            nn1,
            cat1,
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
        let (dx, dw, db) = mlp::cpu::linear_backward(
            &t.hidden_dropped,
            self.w(h1),
            &t.logits,
            &d_logits,
            mlp::cpu::LinearDims {
                batch: b,
                cin: c.head_hidden,
                cout: c.classes,
                p: n,
            },
            false,
        );
        grads[2 * h1] = dw;
        grads[2 * h1 + 1] = db;
        let d_hidden = if c.dropout > 0.0 {
            dropout::cpu::dropout(&dx, c.dropout, seed)
        } else {
            dx
        };
        let (d_u0, dw, db) = mlp::cpu::linear_backward(
            t.fp1.last().expect("layer"),
            self.w(h0),
            &t.hidden,
            &d_hidden,
            mlp::cpu::LinearDims {
                batch: b,
                cin: w.fp1,
                cout: c.head_hidden,
                p: n,
            },
            true,
        );
        grads[2 * h0] = dw;
        grads[2 * h0 + 1] = db;

        let d_cat1 = self.mlp_backward(&t.cat1, &t.fp1, b, n, "fp1.", d_u0, &mut grads);
        let d_fp2 =
            interpolate::cpu::interpolate_backward(&d_cat1, 0, w.fp2, &t.nn1.0, &t.nn1.1, b, s1);
        let d_cat2 = self.mlp_backward(&t.cat2, &t.fp2, b, s1, "fp2.", d_fp2, &mut grads);
        let d_fp3 =
            interpolate::cpu::interpolate_backward(&d_cat2, 0, w.fp3, &t.nn2.0, &t.nn2.1, b, s2);
        let mut d_f1 = vec![0f32; b * w.sa1 * s1];
        tensor::cpu::copy_channels(&d_cat2, w.fp3, &mut d_f1, 0, w.sa1, b, s1);
        let d_cat3 = self.mlp_backward(&t.cat3, &t.fp3, b, s2, "fp3.", d_fp3, &mut grads);
        let mut d_f3 =
            interpolate::cpu::interpolate_backward(&d_cat3, 0, w.sa3, &t.nn3.0, &t.nn3.1, b, 1);
        let mut d_f2 = vec![0f32; b * w.sa2 * s2];
        tensor::cpu::copy_channels(&d_cat3, w.sa3, &mut d_f2, 0, w.sa2, b, s2);
        let d_f3_pose = self.mlp_backward(&t.f3, &t.pose, b, 1, "pose.", d_pose, &mut grads);
        add_assign(&mut d_f3, &d_f3_pose);

        let d = pool::cpu::max_pool_backward(&d_f3, &t.argmax3, s2);
        let d_g3 = self.mlp_backward(&t.g3, &t.sa3, b, s2, "sa3.", d, &mut grads);
        add_assign(
            &mut d_f2,
            &group::cpu::group_all_backward(&d_g3, b, s2, w.sa2),
        );
        let d = pool::cpu::max_pool_backward(&d_f2, &t.argmax2, k2);
        let d_g2 = self.mlp_backward(&t.g2, &t.sa2, b, s2 * k2, "sa2.", d, &mut grads);
        add_assign(
            &mut d_f1,
            &group::cpu::group_points_backward(&d_g2, &t.nb2, b, s1, s2 * k2, w.sa1),
        );
        let d = pool::cpu::max_pool_backward(&d_f1, &t.argmax1, k1);
        self.mlp_backward(&t.g1, &t.sa1, b, s1 * k1, "sa1.", d, &mut grads);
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
