//! A composed set-abstraction -> feature-propagation -> loss chain, run
//! forward and backward on the GPU, checked against finite differences of the
//! same chain built from the CPU twins. This is the network's gradient path
//! in miniature: FPS, ball query, grouping, shared MLP, max-pool, 3-NN
//! interpolation, concat, shared MLP, softmax cross-entropy.

use crate::common::{assert_close, finite_difference_check, gpu, Rng};
use mechknow::gpu::{DType, Stream, Tensor};
use mechknow::ops::{ball_query, fps, group, interpolate, inverse_index, loss, mlp, pool, tensor};

const B: usize = 2;
const N: usize = 96;
const S: usize = 24;
const K: usize = 8;
const RADIUS: f32 = 0.5;
const H: usize = 8; // SA feature width
const CLASSES: usize = 5;

struct Scene {
    xyz: Vec<f32>,
    flag: Vec<f32>,
    labels: Vec<u32>,
}

fn scene() -> Scene {
    let mut rng = Rng::new(21);
    let xyz = rng.vec(B * N * 3, -1.0, 1.0);
    let flag = (0..B * N)
        .map(|i| if i % N < N / 2 { 1.0 } else { 0.0 })
        .collect();
    let labels = (0..B * N)
        .map(|_| rng.next_u32() % CLASSES as u32)
        .collect();
    Scene { xyz, flag, labels }
}

/// Weights: w1 [H, 4], b1 [H], w2 [CLASSES, H + 1], b2 [CLASSES], concatenated.
const W1: usize = H * 4;
const W2: usize = CLASSES * (H + 1);
const PARAMS: usize = W1 + H + W2 + CLASSES;

fn split(p: &[f32]) -> (&[f32], &[f32], &[f32], &[f32]) {
    let (w1, rest) = p.split_at(W1);
    let (b1, rest) = rest.split_at(H);
    let (w2, b2) = rest.split_at(W2);
    (w1, b1, w2, b2)
}

/// The chain's loss from the CPU twins (weights vary, geometry is fixed).
fn cpu_loss(sc: &Scene, p: &[f32]) -> f64 {
    cpu_loss_with_flag(sc, p, &sc.flag)
}

/// The same with the activated-flag input replaced (to differentiate by it).
fn cpu_loss_with_flag(sc: &Scene, p: &[f32], flag: &[f32]) -> f64 {
    let (w1, b1, w2, b2) = split(p);
    let centers_idx = fps::cpu::farthest_point_sampling(&sc.xyz, B, N, S);
    let centers = group::cpu::gather_points(&sc.xyz, &centers_idx, B, N, S);
    let nb = ball_query::cpu::ball_query(&sc.xyz, &centers, B, N, S, RADIUS, K);
    let grouped = group::cpu::group_points(
        &sc.xyz,
        &centers,
        flag,
        &nb,
        group::cpu::GroupDims {
            batch: B,
            n: N,
            s: S,
            k: K,
            c: 1,
        },
    );
    let h = mlp::cpu::linear_forward(
        &grouped,
        w1,
        b1,
        mlp::cpu::LinearDims {
            batch: B,
            cin: 4,
            cout: H,
            p: S * K,
        },
        true,
    );
    let (pooled, _) = pool::cpu::max_pool(&h, K);
    let (nn_idx, nn_w) = interpolate::cpu::three_nn(&sc.xyz, &centers, B, N, S);
    let interp = interpolate::cpu::interpolate(&pooled, &nn_idx, &nn_w, B, H, S);
    let mut cat = vec![0f32; B * (H + 1) * N];
    tensor::cpu::copy_channels(&interp, 0, &mut cat, 0, H, B, N);
    tensor::cpu::copy_channels(flag, 0, &mut cat, H, 1, B, N);
    let logits = mlp::cpu::linear_forward(
        &cat,
        w2,
        b2,
        mlp::cpu::LinearDims {
            batch: B,
            cin: H + 1,
            cout: CLASSES,
            p: N,
        },
        false,
    );
    loss::cpu::softmax_cross_entropy(&logits, &sc.labels, &[], B, CLASSES, N, 1.0).0 as f64
}

struct GpuRun {
    loss: f32,
    /// d loss / d (w1, b1, w2, b2).
    grads: Vec<f32>,
    /// d loss / d flag: through grouping (SA) and the skip concat (FP).
    flag_grad: Vec<f32>,
}

fn gpu_forward_backward(sc: &Scene, p: &[f32]) -> GpuRun {
    let g = gpu();
    let (w1, b1, w2, b2) = split(p);
    let up = |name: &str, data: &[f32], shape: &[usize]| g.upload_f32(name, data, shape).unwrap();
    let xyz = up("xyz", &sc.xyz, &[B, N, 3]);
    let flag = up("flag", &sc.flag, &[B, 1, N]);
    let labels = g.upload_u32("labels", &sc.labels, &[B, N]).unwrap();
    let (w1, b1) = (up("w1", w1, &[H, 4]), up("b1", b1, &[H]));
    let (w2, b2) = (up("w2", w2, &[CLASSES, H + 1]), up("b2", b2, &[CLASSES]));

    let mut s = Stream::new(g);
    // Forward.
    let centers_idx = fps::farthest_point_sampling(&mut s, &xyz, S).unwrap();
    let centers = group::gather_points(&mut s, &xyz, &centers_idx).unwrap();
    let nb = ball_query::ball_query(&mut s, &xyz, &centers, RADIUS, K).unwrap();
    let grouped = group::group_points(&mut s, &xyz, &centers, Some(&flag), &nb).unwrap();
    let h = mlp::Linear::new(&grouped, &w1)
        .bias(&b1)
        .relu(true)
        .forward(&mut s)
        .unwrap();
    let (pooled, argmax) = pool::max_pool(&mut s, &h, K).unwrap();
    let (nn_idx, nn_w) = interpolate::three_nn(&mut s, &xyz, &centers).unwrap();
    let cat = g.zeros("cat", &[B, H + 1, N], DType::F32).unwrap();
    interpolate::interpolate(&mut s, &pooled, &nn_idx, &nn_w, &cat, 0).unwrap();
    tensor::copy_channels(&mut s, &flag, 0, &cat, H, 1).unwrap();
    let logits = mlp::Linear::new(&cat, &w2)
        .bias(&b2)
        .forward(&mut s)
        .unwrap();
    let ce = loss::softmax_cross_entropy(&mut s, &logits, &labels, &[], 1.0).unwrap();
    // Backward.
    let g2 = mlp::Linear::new(&cat, &w2)
        .backward(&mut s, &logits, &ce.grad, mlp::Dx::Plain)
        .unwrap();
    let d_pooled =
        interpolate::interpolate_backward(&mut s, &g2.dx, 0, H, &nn_idx, &nn_w, S).unwrap();
    let d_h = pool::max_pool_backward(&mut s, &d_pooled, &argmax, K).unwrap();
    let g1 = mlp::Linear::new(&grouped, &w1)
        .relu(true)
        .backward(&mut s, &h, &d_h, mlp::Dx::Plain)
        .unwrap();
    // The flag feeds the grouped features (channel 3) and the skip channel H of the concat.
    let inv = inverse_index::build(&mut s, &nb, N).unwrap();
    let d_flag_sa = group::group_points_backward(&mut s, &g1.dx, &inv, 1).unwrap();
    let d_flag_fp = g.zeros("d_flag_fp", &[B, 1, N], DType::F32).unwrap();
    tensor::copy_channels(&mut s, &g2.dx, H, &d_flag_fp, 0, 1).unwrap();
    s.submit().unwrap();

    let read = |t: &Tensor| g.read_f32(t).unwrap();
    let mut grads = read(&g1.dw);
    grads.extend(read(&g1.db));
    grads.extend(read(&g2.dw));
    grads.extend(read(&g2.db));
    let flag_grad = read(&d_flag_sa)
        .iter()
        .zip(read(&d_flag_fp))
        .map(|(a, b)| a + b)
        .collect();
    GpuRun {
        loss: read(&ce.loss)[0],
        grads,
        flag_grad,
    }
}

fn params() -> Vec<f32> {
    let mut rng = Rng::new(22);
    let mut p = rng.vec(PARAMS, -0.6, 0.6);
    // Positive first-layer biases keep most ReLUs active, so few FD probes sit on a kink.
    for b in &mut p[W1..W1 + H] {
        *b = b.abs() + 0.2;
    }
    p
}

#[test]
fn composed_chain_gradient_matches_finite_differences() {
    let sc = scene();
    let p = params();
    let run = gpu_forward_backward(&sc, &p);
    assert_close(
        "chain loss",
        &[run.loss],
        &[cpu_loss(&sc, &p) as f32],
        1e-5,
        1e-6,
    );
    assert_eq!(run.grads.len(), PARAMS);
    // Tolerances: the CPU chain is f32 with ReLU/max kinks; central
    // differences at eps 1e-3 carry ~1e-5 absolute noise, a wrong gradient is
    // off by O(|g|) (a 5 % error in any term fails this check).
    finite_difference_check(
        "chain dW",
        &p,
        &run.grads,
        |q| cpu_loss(&sc, q),
        1e-3,
        5e-5,
        1e-2,
        PARAMS,
    );
    finite_difference_check(
        "chain d flag (grouping backward + concat slice)",
        &sc.flag,
        &run.flag_grad,
        |f| cpu_loss_with_flag(&sc, &p, f),
        // Flag gradients are ~1e-4..1e-2: a step of 3e-3 keeps the f32 rounding
        // of the loss (~2e-5) below atol while rarely crossing a ReLU/max kink.
        3e-3,
        3e-5,
        1e-2,
        B * N,
    );
}

#[test]
fn composed_chain_is_bit_deterministic() {
    let sc = scene();
    let p = params();
    let a = gpu_forward_backward(&sc, &p);
    let b = gpu_forward_backward(&sc, &p);
    assert_eq!(a.loss.to_bits(), b.loss.to_bits());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.grads), bits(&b.grads));
    assert_eq!(bits(&a.flag_grad), bits(&b.flag_grad));
}
