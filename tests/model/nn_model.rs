//! The two-branch network on the tiny preset (B = 2): GPU against the CPU
//! reference composed from the ops' twins, finite differences of the total
//! loss in every layer, micro-batching, determinism, Adam, checkpoints and
//! input errors. Config presets and their TOML files are checked here too.

use std::collections::HashMap;

use crate::common::{assert_close, finite_difference_check, gpu, Rng};
use mechknow::nn::{
    cpu, parameter_shapes, Batch, GroupCompaction, InputYaw, LossWeights, Model, ModelConfig,
    Parameters, TrainState,
};
use mechknow::ops::adam::AdamConfig;

const B: usize = 2;

struct Data {
    points: Vec<f32>,
    labels: Vec<u32>,
    poses: Vec<f32>,
}

fn data(config: &ModelConfig, batch: usize, seed: u64) -> Data {
    let n = config.num_points;
    let mut rng = Rng::new(seed);
    let mut points = Vec::with_capacity(batch * n * 4);
    for _ in 0..batch {
        for j in 0..n {
            points.extend(rng.vec(3, -1.0, 1.0));
            points.push(if j < n / 2 { 1.0 } else { 0.0 });
        }
    }
    let labels = (0..batch * n)
        .map(|_| rng.next_u32() % config.classes as u32)
        .collect();
    let poses = rng.vec(batch * config.pose_outputs(), -0.5, 0.5);
    Data {
        points,
        labels,
        poses,
    }
}

fn batch<'a>(d: &'a Data, b: usize) -> Batch<'a> {
    Batch {
        points: &d.points,
        labels: &d.labels,
        pose_targets: &d.poses,
        batch: b,
    }
}

fn tiny() -> ModelConfig {
    ModelConfig::preset("tiny").unwrap()
}

/// Initialised parameters with small positive biases, so few finite-difference
/// probes sit on a ReLU kink and few units are dead.
fn params(config: &ModelConfig) -> Parameters {
    let mut p = Parameters::init(config, 7);
    let mut rng = Rng::new(8);
    for t in &mut p.tensors {
        if t.name.ends_with(".bias") {
            t.data = rng.vec(t.data.len(), 0.02, 0.1);
        }
    }
    p
}

/// The largest absolute difference of two equally long slices.
fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max)
}

fn read_grads(g: &[mechknow::gpu::Tensor]) -> Vec<Vec<f32>> {
    g.iter().map(|t| gpu().read_f32(t).unwrap()).collect()
}

#[test]
fn gpu_forward_matches_cpu_reference() {
    let config = tiny();
    let p = params(&config);
    let d = data(&config, B, 1);
    let model = Model::new(gpu(), &config, &p).unwrap();
    let out = model.forward(gpu(), &d.points, B).unwrap();
    let reference = cpu::forward(&config, &p, &d.points, B).unwrap();
    assert_eq!(out.logits.len(), B * config.num_points * config.classes);
    assert_eq!(out.poses.len(), B * 21);
    // Same float operations up to summation order in the kernels: 1e-4
    // relative. SA2's first layer adds its terms in another order than the
    // dense reference (ops::grouped_linear: features and bias first), so
    // outputs that cancel to near zero carry rounding of the order of the
    // terms (~1e-7 here, outputs ~1): a floor of 1e-2, i.e. 1e-6 absolute.
    assert_close("logits", &out.logits, &reference.logits, 1e-4, 1e-2);
    assert_close("poses", &out.poses, &reference.poses, 1e-4, 1e-2);
}

#[test]
fn centred_input_makes_the_outputs_translation_invariant() {
    let mut config = tiny();
    let p = params(&config);
    let d = data(&config, B, 3);
    let shifted: Vec<f32> = d
        .points
        .chunks_exact(4)
        .flat_map(|q| [q[0] + 0.7, q[1] - 1.3, q[2] + 0.4, q[3]])
        .collect();
    // Raw coordinates (the paper): a translated scene gives other outputs.
    let model = Model::new(gpu(), &config, &p).unwrap();
    let a = model.forward(gpu(), &d.points, B).unwrap();
    let b = model.forward(gpu(), &shifted, B).unwrap();
    let diff = max_abs_diff(&a.poses, &b.poses);
    assert!(
        diff > 1e-3,
        "raw input is not translation invariant: {diff}"
    );
    // Centred: the same outputs, on the GPU and in the CPU twin.
    config.center_input = true;
    let model = Model::new(gpu(), &config, &p).unwrap();
    let a = model.forward(gpu(), &d.points, B).unwrap();
    let b = model.forward(gpu(), &shifted, B).unwrap();
    assert_close("logits", &b.logits, &a.logits, 1e-4, 1e-3);
    assert_close("poses", &b.poses, &a.poses, 1e-4, 1e-3);
    let reference = cpu::forward(&config, &p, &shifted, B).unwrap();
    assert_close("twin logits", &b.logits, &reference.logits, 1e-4, 1e-2);
    assert_close("twin poses", &b.poses, &reference.poses, 1e-4, 1e-2);
}

#[test]
fn input_scale_turns_metres_into_network_units() {
    // At input_scale k the network sees k x and balls of k r: the outputs of a
    // unit-scale network with radii k r fed k x, on the GPU and in the CPU twin.
    let k = 2.5;
    let mut scaled = tiny();
    scaled.input_scale = k;
    let mut unit = tiny();
    unit.sa1.radius *= k;
    unit.sa2.radius *= k;
    let p = params(&scaled);
    let d = data(&scaled, B, 4);
    let stretched: Vec<f32> = d
        .points
        .chunks_exact(4)
        .flat_map(|q| [k * q[0], k * q[1], k * q[2], q[3]])
        .collect();
    let a = Model::new(gpu(), &scaled, &p)
        .unwrap()
        .forward(gpu(), &d.points, B)
        .unwrap();
    let b = Model::new(gpu(), &unit, &p)
        .unwrap()
        .forward(gpu(), &stretched, B)
        .unwrap();
    assert_close("logits", &a.logits, &b.logits, 1e-4, 1e-2);
    assert_close("poses", &a.poses, &b.poses, 1e-4, 1e-2);
    let reference = cpu::forward(&scaled, &p, &d.points, B).unwrap();
    assert_close("twin logits", &a.logits, &reference.logits, 1e-4, 1e-2);
    assert_close("twin poses", &a.poses, &reference.poses, 1e-4, 1e-2);
    // The metre network on the same points is another function.
    let m = Model::new(gpu(), &tiny(), &p)
        .unwrap()
        .forward(gpu(), &d.points, B)
        .unwrap();
    let diff = max_abs_diff(&m.logits, &a.logits);
    assert!(diff > 1e-3, "input_scale changed nothing: {diff}");
}

/// `d`'s samples turned by `angle` about +z through (0.3, -0.2), and its poses turned
/// as the scene frame turns them: positions as vectors, quaternions conjugated (pairs)
/// or, with `single`, multiplied from the left (a hand's orientation).
fn turned(d: &Data, angle: f32, single: bool) -> (Vec<f32>, Vec<f32>) {
    let (sin, cos) = angle.sin_cos();
    let turn = |x: f32, y: f32| (cos * x - sin * y, sin * x + cos * y);
    let points = d
        .points
        .chunks_exact(4)
        .flat_map(|q| {
            let (x, y) = turn(q[0] - 0.3, q[1] + 0.2);
            [x + 0.3, y - 0.2, q[2], q[3]]
        })
        .collect();
    let mut poses = d.poses.clone();
    let r = glam::Quat::from_rotation_z(angle);
    for p in poses.chunks_exact_mut(7) {
        let (x, y) = turn(p[0], p[1]);
        p[0] = x;
        p[1] = y;
        if single {
            let q = r * glam::Quat::from_xyzw(p[3], p[4], p[5], p[6]);
            p[3..].copy_from_slice(&q.to_array());
        } else {
            let (x, y) = turn(p[3], p[4]);
            p[3] = x;
            p[4] = y;
        }
    }
    (points, poses)
}

/// [`assert_close`] on poses, each quaternion up to its sign (q and -q are one turn).
fn assert_poses_close(what: &str, got: &[f32], want: &[f32]) {
    let mut flipped = want.to_vec();
    for (g, w) in got.chunks_exact(7).zip(flipped.chunks_exact_mut(7)) {
        let dot: f32 = (3..7).map(|i| g[i] * w[i]).sum();
        if dot < 0.0 {
            w[3..].iter_mut().for_each(|v| *v = -*v);
        }
    }
    assert_close(what, got, &flipped, 1e-4, 1e-2);
}

#[test]
fn principal_axis_input_makes_the_outputs_yaw_equivariant() {
    let mut config = tiny();
    config.center_input = true;
    let p = params(&config);
    let mut d = data(&config, B, 5);
    // An elongated, one-sided activated object (x^2 skews it), so its axis and the
    // axis's sign are well defined.
    for q in d.points.chunks_exact_mut(4) {
        if q[3] > 0.5 {
            q[0] = 2.0 * q[0] * q[0] - 0.5;
            q[1] *= 0.3;
        }
    }
    let angle = 2.1f32;
    let (points, poses) = turned(&d, angle, false);
    let rotated = Data {
        points,
        labels: d.labels.clone(),
        poses,
    };
    // The scene frame (the paper): a turned scene gives other logits.
    let model = Model::new(gpu(), &config, &p).unwrap();
    let a = model.forward(gpu(), &d.points, B).unwrap();
    let b = model.forward(gpu(), &rotated.points, B).unwrap();
    let diff = max_abs_diff(&a.logits, &b.logits);
    assert!(diff > 1e-3, "scene-frame input is yaw invariant: {diff}");
    // The principal-axis frame: the same logits, and the poses turned with the scene.
    config.input_yaw = InputYaw::PrincipalAxis;
    let model = Model::new(gpu(), &config, &p).unwrap();
    let a = model.forward(gpu(), &d.points, B).unwrap();
    let b = model.forward(gpu(), &rotated.points, B).unwrap();
    // The turned input carries coordinate rounding (~1e-7): 1e-6 absolute at the floor.
    assert_close("logits", &b.logits, &a.logits, 1e-4, 1e-2);
    let expected = Data {
        points: Vec::new(),
        labels: Vec::new(),
        poses: a.poses.clone(),
    };
    let (_, expected_poses) = turned(&expected, angle, false);
    assert_poses_close("poses", &b.poses, &expected_poses);
    let reference = cpu::forward(&config, &p, &rotated.points, B).unwrap();
    assert_close("twin logits", &b.logits, &reference.logits, 1e-4, 1e-2);
    assert_close("twin poses", &b.poses, &reference.poses, 1e-4, 1e-2);
    // The loss sees targets turned into the same frame: equal for the turned batch
    // (GPU and twin), and not for the turned points with unturned targets.
    let weights = LossWeights::default();
    let (l0, _) = model
        .loss_and_gradients(gpu(), &batch(&d, B), &weights, 3)
        .unwrap();
    let (l1, _) = model
        .loss_and_gradients(gpu(), &batch(&rotated, B), &weights, 3)
        .unwrap();
    let (r1, _) = cpu::loss_and_gradients(&config, &p, &batch(&rotated, B), &weights, 3).unwrap();
    assert!((l0.mse - l1.mse).abs() <= 1e-4 * l0.mse, "{l0:?} vs {l1:?}");
    assert!((l1.mse - r1.mse).abs() <= 1e-4 * l1.mse, "{l1:?} vs {r1:?}");
    assert!((l0.ce - l1.ce).abs() <= 1e-4 * l0.ce, "{l0:?} vs {l1:?}");
    let wrong = Batch {
        pose_targets: &d.poses,
        ..batch(&rotated, B)
    };
    let (lw, _) = model
        .loss_and_gradients(gpu(), &wrong, &weights, 3)
        .unwrap();
    assert!(
        (lw.mse - l0.mse).abs() > 1e-3 * l0.mse,
        "unturned targets give the same loss: {lw:?} vs {l0:?}"
    );

    // One object alone (every point activated: a grasp pass): the hand's orientation
    // turns from the left, in the outputs and in the targets (stored with w >= 0).
    for q in d.points.chunks_exact_mut(4) {
        q[3] = 1.0;
    }
    for p in d.poses.chunks_exact_mut(7) {
        if p[6] < 0.0 {
            p[3..].iter_mut().for_each(|v| *v = -*v);
        }
    }
    let (points, poses) = turned(&d, angle, true);
    let rotated = Data {
        points,
        labels: d.labels.clone(),
        poses,
    };
    let a = model.forward(gpu(), &d.points, B).unwrap();
    let b = model.forward(gpu(), &rotated.points, B).unwrap();
    assert_close("single logits", &b.logits, &a.logits, 1e-4, 1e-2);
    let expected = Data {
        points: Vec::new(),
        labels: Vec::new(),
        poses: a.poses.clone(),
    };
    let (_, expected_poses) = turned(&expected, angle, true);
    assert_poses_close("single poses", &b.poses, &expected_poses);
    let reference = cpu::forward(&config, &p, &rotated.points, B).unwrap();
    assert_close("single twin poses", &b.poses, &reference.poses, 1e-4, 1e-2);
    let (l0, _) = model
        .loss_and_gradients(gpu(), &batch(&d, B), &weights, 3)
        .unwrap();
    let (l1, _) = model
        .loss_and_gradients(gpu(), &batch(&rotated, B), &weights, 3)
        .unwrap();
    assert!((l0.mse - l1.mse).abs() <= 1e-4 * l0.mse, "{l0:?} vs {l1:?}");
    // Conjugated like a pair's, the same targets would give another loss.
    let (_, conjugated) = turned(&d, angle, false);
    let wrong = Batch {
        pose_targets: &conjugated,
        ..batch(&rotated, B)
    };
    let (lw, _) = model
        .loss_and_gradients(gpu(), &wrong, &weights, 3)
        .unwrap();
    assert!(
        (lw.mse - l0.mse).abs() > 1e-3 * l0.mse,
        "conjugated hand targets give the same loss: {lw:?} vs {l0:?}"
    );
}

#[test]
fn principal_axis_yaw_points_the_long_tail_along_x() {
    // A T: a bar along +y from the origin with a cross piece at its far end, so
    // the long tail is the bar's free end (negative third moment along +y).
    let mut sample = Vec::new();
    for i in 0..40 {
        sample.extend([0.0, i as f32 * 0.01, 0.0, 1.0]);
    }
    for i in -10..=10 {
        sample.extend([i as f32 * 0.01, 0.4, 0.0, 1.0]);
    }
    // Unflagged points do not count.
    sample.extend([5.0, 5.0, 0.0, 0.0]);
    let yaw = mechknow::nn::input::principal_axis_yaw(&sample);
    // The axis is +-y; the tail (the free end near y = 0) lies at -y, so -y turns to +x.
    let (sin, cos) = yaw.sin_cos();
    // (0, -1) turned by yaw.
    let (x, y) = (sin, -cos);
    assert!(
        (x - 1.0).abs() < 1e-3 && y.abs() < 1e-3,
        "yaw {yaw}: -y goes to ({x}, {y})"
    );
    // Too few activated points: no turn.
    assert_eq!(
        mechknow::nn::input::principal_axis_yaw(&[1.0, 2.0, 0.0, 1.0]),
        0.0
    );
}

#[test]
fn radial_distances_are_per_object_and_yaw_invariant() {
    use mechknow::nn::input::radial_distances;
    // Activated: a ring of radius 0.1 about (1, 2) with a point 0.2 out (a handle);
    // the other object: two points 0.6 apart; one zero pad point.
    let mut sample = Vec::new();
    for i in 0..8 {
        let a = i as f32 * std::f32::consts::FRAC_PI_4;
        sample.extend([
            1.0 + 0.1 * a.cos(),
            2.0 + 0.1 * a.sin(),
            0.3 * i as f32,
            1.0,
        ]);
    }
    sample.extend([-1.0, 0.0, 0.0, 0.0, -0.4, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let r = radial_distances(&sample);
    assert_eq!(r.len(), 11);
    for (j, &d) in r[..8].iter().enumerate() {
        assert!((d - 0.1).abs() < 1e-5, "ring point {j}: {d}");
    }
    assert!(
        (r[8] - 0.3).abs() < 1e-5 && (r[9] - 0.3).abs() < 1e-5,
        "{r:?}"
    );
    assert_eq!(r[10], 0.0, "a pad point");
    // A sideways point lies farther out than the body, at every yaw and shift.
    let mut handled = sample[..32].to_vec();
    handled.extend([1.25, 2.0, 0.5, 1.0]);
    for yaw in [0.0f32, 1.0, 2.5, 4.0] {
        let (sin, cos) = yaw.sin_cos();
        let turned: Vec<f32> = handled
            .chunks_exact(4)
            .flat_map(|p| {
                [
                    cos * p[0] - sin * p[1] + 3.0,
                    sin * p[0] + cos * p[1],
                    p[2],
                    p[3],
                ]
            })
            .collect();
        let got = radial_distances(&turned);
        assert_close("turned", &got, &radial_distances(&handled), 1e-4, 1e-5);
        let body = got[..8].iter().fold(0f32, |m, &v| m.max(v));
        assert!(
            got[8] > 1.5 * body,
            "yaw {yaw}: handle {} body {body}",
            got[8]
        );
    }
}

#[test]
fn radial_feature_twins_and_reaches_the_outputs() {
    let mut config = tiny();
    config.radial_feature = true;
    config.center_input = true;
    config.input_scale = 2.0;
    let p = params(&config);
    let d = data(&config, B, 5);
    let model = Model::new(gpu(), &config, &p).unwrap();
    let out = model.forward(gpu(), &d.points, B).unwrap();
    let reference = cpu::forward(&config, &p, &d.points, B).unwrap();
    assert_close("logits", &out.logits, &reference.logits, 1e-4, 1e-2);
    assert_close("poses", &out.poses, &reference.poses, 1e-4, 1e-2);
    assert_gradients_match_twin(&model, &p, &d, &LossWeights::default(), 3);
    let shapes: HashMap<_, _> = parameter_shapes(&config).into_iter().collect();
    assert_eq!(shapes["sa1.mlp.0.weight"], vec![8, 5]);
    assert_eq!(shapes["fp1.mlp.0.weight"], vec![16, 16 + 5]);
    // The radial column is read: zeroing its weights changes the logits.
    let mut cut = p.clone();
    for t in &mut cut.tensors {
        if t.name == "sa1.mlp.0.weight" || t.name == "fp1.mlp.0.weight" {
            let cin = t.shape[1];
            t.data
                .chunks_exact_mut(cin)
                .for_each(|row| row[cin - 1] = 0.0);
        }
    }
    let blind = cpu::forward(&config, &cut, &d.points, B).unwrap();
    let diff = max_abs_diff(&blind.logits, &reference.logits);
    assert!(diff > 1e-3, "the radial feature changed nothing: {diff}");
}

/// The GPU loss and every gradient against the CPU twin's, at `seed`'s dropout.
fn assert_gradients_match_twin(
    model: &Model,
    p: &Parameters,
    d: &Data,
    weights: &LossWeights,
    seed: u32,
) {
    let config = &model.config;
    let (loss, grads) = model
        .loss_and_gradients(gpu(), &batch(d, B), weights, seed)
        .unwrap();
    let (ref_loss, ref_grads) =
        cpu::loss_and_gradients(config, p, &batch(d, B), weights, seed).unwrap();
    assert!(
        (loss.ce - ref_loss.ce).abs() <= 1e-5 * ref_loss.ce.abs().max(1.0),
        "{loss:?} vs {ref_loss:?}"
    );
    assert!(
        (loss.mse - ref_loss.mse).abs() <= 1e-5 * ref_loss.mse.abs().max(1e-3),
        "{loss:?} vs {ref_loss:?}"
    );
    let names = parameter_shapes(config);
    assert_eq!(grads.len(), names.len());
    // dW: GPU split-K f32 sums vs CPU f64 sums of f32 products.
    for ((g, r), (name, _)) in read_grads(&grads).iter().zip(&ref_grads).zip(&names) {
        assert_close(name, g, r, 1e-3, 1e-5);
    }
}

#[test]
fn gpu_gradients_match_cpu_reference() {
    let config = tiny();
    let p = params(&config);
    let mut d = data(&config, B, 2);
    // Sample 0 is a small part (3 grasp points) on no function, so that the
    // share weights its grasp points up and its row differs from the others.
    let n = config.num_points;
    for (j, l) in d.labels[..n].iter_mut().enumerate() {
        *l = u32::from(j < 3);
    }
    let model = Model::new(gpu(), &config, &p).unwrap();
    // Unequal class weights and a function point share (a weight row per
    // sample): the GPU and the twin must both apply them.
    let weights = LossWeights {
        class: vec![0.5, 1.0, 3.0, 2.0, 1.5],
        share: 0.5,
        ..LossWeights::default()
    };
    assert_gradients_match_twin(&model, &p, &d, &weights, 11);
}

/// Central differences of the CPU loss at several steps for `probes` spread
/// coordinates of `x`; a probe passes when one step agrees with the analytic
/// gradient within `atol + rtol * |numeric|`. Max-pool and ReLU kinks are
/// dense in this network: a large step crosses one (the difference drifts
/// off), a small one drowns in f32 rounding, and which step is clean varies
/// per coordinate; a wrong gradient disagrees at every step.
fn kink_robust_fd_check(
    what: &str,
    x: &[f32],
    analytic: &[f32],
    loss: impl Fn(&[f32]) -> f64,
    probes: usize,
) -> usize {
    const STEPS: [f32; 4] = [3e-3, 1e-3, 3e-4, 1e-4];
    // 10 %: SA1 biases move every max-pool and ReLU of the network, and even
    // the 3e-4 step crosses kinks there (5-6 % off while converging).
    let (atol, rtol) = (2e-5, 1e-1);
    let stride = (x.len() / probes).max(1);
    let mut probe = x.to_vec();
    let mut nonzero = 0;
    for i in (0..x.len()).step_by(stride) {
        let a = analytic[i] as f64;
        let mut numerics = Vec::new();
        for eps in STEPS {
            probe[i] = x[i] + eps;
            let up = loss(&probe);
            probe[i] = x[i] - eps;
            let down = loss(&probe);
            probe[i] = x[i];
            numerics.push((up - down) / (2.0 * eps as f64));
        }
        assert!(
            numerics.iter().any(|n| (n - a).abs() <= atol + rtol * n.abs()),
            "{what}: d/dx[{i}] analytic {a:.6e}, central differences at steps {STEPS:?}: {numerics:?}"
        );
        if a.abs() > 1e-6 {
            nonzero += 1;
        }
    }
    nonzero
}

#[test]
fn total_loss_gradient_matches_finite_differences_in_every_layer() {
    let config = tiny();
    let p = params(&config);
    let d = data(&config, B, 3);
    let weights = LossWeights::default();
    // A fixed seed fixes the dropout mask, so the loss is a function of the weights.
    let seed = 5;
    let model = Model::new(gpu(), &config, &p).unwrap();
    let (_, grads) = model
        .loss_and_gradients(gpu(), &batch(&d, B), &weights, seed)
        .unwrap();
    let grads = read_grads(&grads);
    let mut nonzero_tensors = 0;
    for (i, t) in p.tensors.iter().enumerate() {
        let loss = |x: &[f32]| {
            let mut q = p.clone();
            q.tensors[i].data = x.to_vec();
            cpu::loss_and_gradients(&config, &q, &batch(&d, B), &weights, seed)
                .unwrap()
                .0
                .total
        };
        // The output layers are smooth in their own weights (no kink after
        // them): there the plain single-step check applies, tightly.
        if t.name.starts_with("head.conv.1") || t.name.starts_with("pose.fc.2") {
            finite_difference_check(&t.name, &t.data, &grads[i], loss, 3e-3, 2e-5, 2e-3, 8);
            nonzero_tensors += 1;
        } else if kink_robust_fd_check(&t.name, &t.data, &grads[i], loss, 5) > 0 {
            nonzero_tensors += 1;
        }
    }
    // Nearly every tensor must have a probed non-zero gradient, or the check proves little.
    assert!(
        nonzero_tensors + 2 >= p.tensors.len(),
        "{nonzero_tensors} of {} tensors",
        p.tensors.len()
    );
}

#[test]
fn micro_batches_equal_the_full_batch() {
    let mut config = tiny();
    // The dropout mask depends on the chunk; compare without it.
    config.dropout = 0.0;
    let p = params(&config);
    let d = data(&config, 3, 4);
    let mut model = Model::new(gpu(), &config, &p).unwrap();
    let weights = LossWeights::default();
    let (full, g_full) = model
        .loss_and_gradients(gpu(), &batch(&d, 3), &weights, 1)
        .unwrap();
    let out_full = model.forward(gpu(), &d.points, 3).unwrap();
    model.micro_batch = Some(2);
    assert_eq!(model.chunks(gpu(), 3).len(), 2);
    let (chunked, g_chunked) = model
        .loss_and_gradients(gpu(), &batch(&d, 3), &weights, 1)
        .unwrap();
    let out_chunked = model.forward(gpu(), &d.points, 3).unwrap();
    assert!(
        (full.total - chunked.total).abs() <= 1e-6 * full.total.abs(),
        "{full:?} vs {chunked:?}"
    );
    for ((a, b), (name, _)) in read_grads(&g_full)
        .iter()
        .zip(read_grads(&g_chunked))
        .zip(parameter_shapes(&config))
    {
        assert_close(&name, a, &b, 1e-4, 1e-5);
    }
    assert_eq!(
        out_full, out_chunked,
        "inference does not depend on the chunking"
    );
}

#[test]
fn training_is_bit_deterministic() {
    let config = tiny();
    let p = params(&config);
    let d = data(&config, 3, 5);
    let mut model = Model::new(gpu(), &config, &p).unwrap();
    model.micro_batch = Some(2);
    let run = || {
        let (l, g) = model
            .loss_and_gradients(gpu(), &batch(&d, 3), &LossWeights::default(), 9)
            .unwrap();
        let bits: Vec<Vec<u32>> = read_grads(&g)
            .iter()
            .map(|v| v.iter().map(|x| x.to_bits()).collect())
            .collect();
        (l.total.to_bits(), bits)
    };
    assert_eq!(run(), run());
}

#[test]
fn adam_steps_reduce_the_loss() {
    let config = tiny();
    let d = data(&config, B, 6);
    let model = Model::new(gpu(), &config, &params(&config)).unwrap();
    let mut state = TrainState::new(gpu(), model, AdamConfig::default()).unwrap();
    let b = batch(&d, B);
    let weights = LossWeights::default();
    let first = state.step(gpu(), &b, &weights, 3e-3, 1).unwrap();
    let mut last = first;
    for _ in 0..14 {
        // A fixed dropout seed makes the objective fixed.
        last = state.step(gpu(), &b, &weights, 3e-3, 1).unwrap();
    }
    assert_eq!(state.step, 15);
    assert!(
        last.total < 0.9 * first.total,
        "loss {} -> {}",
        first.total,
        last.total
    );
    // The moments round-trip through the host.
    let moments = state.adam_moments_to_host(gpu()).unwrap();
    assert_eq!(moments.len(), 2 * parameter_shapes(&config).len());
    assert!(moments.iter().any(|m| m.data.iter().any(|&v| v != 0.0)));
    let model = Model::new(gpu(), &config, &state.params_to_host(gpu()).unwrap()).unwrap();
    let mut restored = TrainState::new(gpu(), model, AdamConfig::default()).unwrap();
    restored.adam_moments_from_host(gpu(), &moments).unwrap();
    restored.step = state.step;
    let a = state.step(gpu(), &b, &weights, 3e-3, 2).unwrap();
    let r = restored.step(gpu(), &b, &weights, 3e-3, 2).unwrap();
    assert_eq!(a.total.to_bits(), r.total.to_bits());
    assert_eq!(
        state.params_to_host(gpu()).unwrap(),
        restored.params_to_host(gpu()).unwrap()
    );
}

#[test]
fn safetensors_round_trip_and_architecture_check() {
    let config = tiny();
    let p = Parameters::init(&config, 3);
    let meta = HashMap::from([("preset".to_string(), "tiny".to_string())]);
    let bytes = p.to_safetensors_bytes(&meta).unwrap();
    let back = Parameters::from_safetensors_bytes(&bytes, &config).unwrap();
    assert_eq!(back, p);
    let (_, read_meta) = mechknow::nn::params::tensors_from_safetensors(&bytes).unwrap();
    assert_eq!(read_meta, meta);

    let lite = ModelConfig::preset("lite").unwrap();
    let err = Parameters::from_safetensors_bytes(&bytes, &lite)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("sa1.mlp.0.weight") && err.contains("another architecture"),
        "{err}"
    );
    let err = Parameters::from_safetensors_bytes(b"not a checkpoint", &config)
        .unwrap_err()
        .to_string();
    assert!(err.contains("safetensors"), "{err}");
    // A NaN in a checkpoint is refused.
    let mut bad = p.clone();
    bad.tensors[3].data[0] = f32::NAN;
    assert!(bad
        .to_safetensors_bytes(&meta)
        .unwrap_err()
        .to_string()
        .contains("sa1.mlp.1.bias"));
}

#[test]
fn bad_inputs_are_clear_errors() {
    let config = tiny();
    let d = data(&config, B, 7);
    let model = Model::init(gpu(), &config, 1).unwrap();
    let err = model
        .forward(gpu(), &d.points[..d.points.len() - 4], B)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("points") && err.contains("[B = 2, N = 64, 4]"),
        "{err}"
    );
    let mut nan = d.points.clone();
    nan[4 * 70 + 1] = f32::NAN;
    let err = model.forward(gpu(), &nan, B).unwrap_err().to_string();
    assert!(err.contains("sample 1, point 6, channel 1"), "{err}");
    let mut labels = d.labels.clone();
    labels[5] = 9;
    let b = Batch {
        labels: &labels,
        ..batch(&d, B)
    };
    let err = model
        .loss_and_gradients(gpu(), &b, &LossWeights::default(), 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("label 9 at element 5"), "{err}");
    let b = Batch {
        pose_targets: &d.poses[..20],
        ..batch(&d, B)
    };
    let err = model
        .loss_and_gradients(gpu(), &b, &LossWeights::default(), 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("pose_targets"), "{err}");
    assert!(model.forward(gpu(), &[], 0).is_err());
}

#[test]
fn toml_configs_equal_the_presets() {
    for name in ["paper", "lite", "tiny"] {
        let path = format!(
            "{}/assets/configs/model-{name}.toml",
            env!("CARGO_MANIFEST_DIR")
        );
        let from_file = ModelConfig::from_file(std::path::Path::new(&path)).unwrap();
        assert_eq!(from_file, ModelConfig::preset(name).unwrap(), "{path}");
        let again =
            ModelConfig::from_toml_str(&from_file.to_toml_string().unwrap(), "round trip").unwrap();
        assert_eq!(again, from_file);
    }
    assert!(ModelConfig::preset("huge")
        .unwrap_err()
        .to_string()
        .contains("huge"));
}

#[test]
fn invalid_configs_name_the_key() {
    let text = std::fs::read_to_string(format!(
        "{}/assets/configs/model-tiny.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let cases = [
        (text.replace("npoint = 16", "npoint = 100"), "sa1.npoint"),
        (text.replace("radius = 0.4", "radius = 0.0"), "sa1.radius"),
        (text.replace("mlp = [16, 32]", "mlp = []"), "sa3.mlp"),
        (text.replace("dropout = 0.5", "dropout = 1.5"), "dropout"),
        (
            text.replace("classes = 5", "classes = 5\ncolour = 1"),
            "colour",
        ),
        (text.replace("classes = 5", "classes = \"five\""), "classes"),
    ];
    for (bad, key) in cases {
        let err = ModelConfig::from_toml_str(&bad, "bad.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("bad.toml") && err.contains(key),
            "{key}: {err}"
        );
    }
}

#[test]
fn paper_parameter_names_and_shapes() {
    let config = ModelConfig::preset("paper").unwrap();
    let shapes = parameter_shapes(&config);
    assert_eq!(shapes[0], ("sa1.mlp.0.weight".to_string(), vec![32, 4]));
    assert_eq!(shapes[6], ("sa2.mlp.0.weight".to_string(), vec![64, 67]));
    let find = |n: &str| shapes.iter().find(|(name, _)| name == n).unwrap().1.clone();
    assert_eq!(find("sa3.mlp.0.weight"), vec![128, 131]);
    assert_eq!(find("fp3.mlp.0.weight"), vec![128, 640]);
    assert_eq!(find("fp2.mlp.0.weight"), vec![128, 192]);
    assert_eq!(find("fp1.mlp.0.weight"), vec![64, 68]);
    assert_eq!(find("head.conv.1.weight"), vec![5, 128]);
    assert_eq!(find("pose.fc.0.weight"), vec![256, 512]);
    assert_eq!(find("pose.fc.2.weight"), vec![21, 128]);
    assert_eq!(shapes.len(), 2 * 21);
    let table = mechknow::nn::parameter_table(&config);
    assert!(
        table.contains("| `pose.fc.2.bias` | [21] | 21 |"),
        "{table}"
    );
    // Seeded: the same seed gives the same values, another seed others.
    assert_eq!(Parameters::init(&config, 1), Parameters::init(&config, 1));
    assert_ne!(Parameters::init(&config, 1), Parameters::init(&config, 2));
}

#[test]
fn add_assign_matches_cpu_twin() {
    use mechknow::gpu::Stream;
    use mechknow::nn::elementwise::{add_assign, cpu};
    // 4096 takes the vec4 kernel, 1001 the scalar one.
    for len in [4096, 1001] {
        let mut rng = Rng::new(len as u64);
        let (a, x) = (rng.vec(len, -2.0, 2.0), rng.vec(len, -2.0, 2.0));
        let acc = gpu().upload_f32("acc", &a, &[len]).unwrap();
        let xt = gpu().upload_f32("x", &x, &[len]).unwrap();
        let mut s = Stream::new(gpu());
        add_assign(&mut s, &acc, &xt).unwrap();
        s.submit().unwrap();
        let mut expected = a.clone();
        cpu::add_assign(&mut expected, &x);
        assert_eq!(
            gpu().read_f32(&acc).unwrap(),
            expected,
            "len {len}: bit-exact"
        );
        let mut s = Stream::new(gpu());
        assert!(
            add_assign(&mut s, &acc, &acc).is_err(),
            "aliasing is refused"
        );
        let short = gpu().upload_f32("short", &x[..8], &[8]).unwrap();
        assert!(
            add_assign(&mut s, &acc, &short).is_err(),
            "shape mismatch is refused"
        );
    }
}

/// The padded-group savings of SA1 and SA2 on `d` (CPU twins of FPS, ball
/// query and the group lengths), so the compaction test knows it drops
/// columns, in two classes per stage.
fn compaction_savings(config: &ModelConfig, d: &Data, b: usize) -> (f64, f64) {
    use mechknow::ops::{ball_query, compact, fps};
    let n = config.num_points;
    let xyz: Vec<f32> = d
        .points
        .chunks_exact(4)
        .flat_map(|p| p[..3].to_vec())
        .collect();
    let (s1, s2) = (&config.sa1, &config.sa2);
    let i1 = fps::cpu::farthest_point_sampling(&xyz, b, n, s1.npoint);
    let gather = |pts: &[f32], idx: &[u32], m: usize, s: usize| -> Vec<f32> {
        (0..idx.len())
            .flat_map(|i| {
                let at = ((i / s) * m + idx[i] as usize) * 3;
                pts[at..at + 3].to_vec()
            })
            .collect()
    };
    let c1 = gather(&xyz, &i1, n, s1.npoint);
    let nb1 = ball_query::cpu::ball_query(&xyz, &c1, b, n, s1.npoint, s1.radius, s1.nsample);
    let i2 = fps::cpu::farthest_point_sampling(&c1, b, s1.npoint, s2.npoint);
    let c2 = gather(&c1, &i2, s1.npoint, s2.npoint);
    let nb2 = ball_query::cpu::ball_query(&c1, &c2, b, s1.npoint, s2.npoint, s2.radius, s2.nsample);
    let saving = |nb: &[u32], s: usize, k: usize| {
        let lengths = compact::cpu::group_lengths(nb, k);
        let unit = compact::unit_for(k).unwrap();
        let plan = compact::CompactPlan::new(&lengths, b, s, k, unit).unwrap();
        // Groups of both widths (4 and 8), so that a range starts past 0.
        assert_eq!(plan.ranges.len(), 2, "{:?}", plan.ranges);
        plan.saving()
    };
    (
        saving(&nb1, s1.npoint, s1.nsample),
        saving(&nb2, s2.npoint, s2.nsample),
    )
}

#[test]
fn group_compaction_matches_the_padded_stages() {
    let mut config = tiny();
    // Sparser balls than the preset's, so that both stages drop columns.
    config.sa1.radius = 0.5;
    config.sa2.radius = 1.1;
    let p = params(&config);
    let d = data(&config, 3, 5);
    let (save1, save2) = compaction_savings(&config, &d, 3);
    assert!(save1 > 0.1 && save2 > 0.1, "savings {save1} {save2}");
    let weights = LossWeights::default();
    let mut model = Model::new(gpu(), &config, &p).unwrap();
    let mut run = |mode| {
        model.compaction = mode;
        let (loss, grads) = model
            .loss_and_gradients(gpu(), &batch(&d, 3), &weights, 3)
            .unwrap();
        let out = model.forward(gpu(), &d.points, 3).unwrap();
        (loss, read_grads(&grads), out)
    };
    let (loss_p, g_p, out_p) = run(GroupCompaction::Never);
    let (loss_c, g_c, out_c) = run(GroupCompaction::Always);
    // Every column is computed alike and the dropped ones never win a pool:
    // the same features, bit for bit.
    assert_eq!(out_p, out_c, "compaction changed the forward pass");
    assert_eq!(loss_p.total, loss_c.total);
    // The weight gradients are the same sums in another order.
    for ((a, b), (name, _)) in g_p.iter().zip(&g_c).zip(parameter_shapes(&config)) {
        assert_close(&name, b, a, 1e-4, 1e-5);
    }
    // (Where the adapter cannot run the compacted kernels, the hardware
    // GPUs' dense pooled variant or no subgroups, both runs are padded.)
}
