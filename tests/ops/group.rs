//! Ball query, gathering/grouping, inverse index, gather-sum and channel copies:
//! GPU against the CPU twins, edge cases, finite-difference gradients,
//! determinism and parameter errors.

use crate::common;
use crate::common::{assert_close, finite_difference_check, gpu, read, run, up, up_u32, Rng};
use mechknow::gpu::{DType, Stream, Tensor};
use mechknow::ops::ball_query::BallQueryVariant;
use mechknow::ops::inverse_index::{BuildVariant, InverseIndex};
use mechknow::ops::tensor::CopyVariant;
use mechknow::ops::{ball_query, fps, group, inverse_index, tensor};
use mechknow::Result;

fn read_u32(t: &Tensor) -> Vec<u32> {
    gpu().read_u32(t).unwrap()
}

fn err_text<T: std::fmt::Debug>(r: Result<T>) -> String {
    r.unwrap_err().to_string()
}

/// A small scene: B clouds of N points in [-1, 1]^3, their FPS centres and
/// a few centres far from every point (empty balls).
struct Scene {
    b: usize,
    n: usize,
    s: usize,
    xyz: Vec<f32>,
    centers: Vec<f32>,
}

fn scene(b: usize, n: usize, s_fps: usize, seed: u64) -> Scene {
    let xyz = Rng::new(seed).vec(b * n * 3, -1.0, 1.0);
    let picked = fps::cpu::farthest_point_sampling(&xyz, b, n, s_fps);
    let mut fps_centres = group::cpu::gather_points(&xyz, &picked, b, n, s_fps);
    let far = [[3.0f32, 0.0, 0.0], [0.0, -2.5, 0.5], [1.7, 1.7, 1.7]];
    let s = s_fps + far.len();
    let mut centers = Vec::with_capacity(b * s * 3);
    for bi in 0..b {
        centers.extend(fps_centres.drain(..s_fps * 3));
        centers.extend(far.iter().flatten().map(|v| v + 0.01 * bi as f32));
    }
    Scene {
        b,
        n,
        s,
        xyz,
        centers,
    }
}

const BALL_QUERY_VARIANTS: [BallQueryVariant; 2] =
    [BallQueryVariant::Simple, BallQueryVariant::Blocked];

fn gpu_ball_query(sc: &Scene, radius: f32, k: usize, variant: BallQueryVariant) -> Vec<u32> {
    let xyz = up(&sc.xyz, &[sc.b, sc.n, 3]);
    let centers = up(&sc.centers, &[sc.b, sc.s, 3]);
    read_u32(&run(|s| {
        ball_query::ball_query_with(s, &xyz, &centers, radius, k, variant)
    }))
}

// ---------------------------------------------------------------- ball query

#[test]
fn ball_query_matches_cpu_twin_exactly() {
    // N = 301: not a multiple of 4 (the blocked kernel pads); S = 43 + 3: a partial block.
    for (n, s_fps) in [(300, 40), (301, 43)] {
        let sc = scene(2, n, s_fps, 11);
        for (radius, k) in [(0.25f32, 8usize), (0.5, 32), (0.12, 5), (4.0, 16)] {
            let want =
                ball_query::cpu::ball_query(&sc.xyz, &sc.centers, sc.b, sc.n, sc.s, radius, k);
            for variant in BALL_QUERY_VARIANTS {
                assert_eq!(
                    gpu_ball_query(&sc, radius, k, variant),
                    want,
                    "N {n} r {radius} k {k} {variant:?}"
                );
            }
            if radius < 1.0 {
                // Padding repeats the first index: the data exercises it.
                let padded = want.chunks(k).filter(|g| g[k - 1] == g[0]).count();
                assert!(padded > 0, "r {radius} k {k}: no padded ball");
            }
        }
    }
}

#[test]
fn ball_query_rounds_like_the_cpu_twin_at_the_boundary() {
    // Points within a few ulps of the sphere |p - c| = r: any difference in
    // rounding (e.g. fused multiply-adds) would flip some of them.
    let (b, n, s) = (1, 1024, 4);
    let r = 0.5f32;
    let mut rng = Rng::new(12);
    let centres: Vec<f32> = vec![
        0.0, 0.0, 0.0, 0.1, -0.2, 0.3, 0.25, 0.0, 0.0, -0.3, 0.1, 0.05,
    ];
    let mut xyz = Vec::with_capacity(n * 3);
    for i in 0..n {
        let c = &centres[3 * (i % s)..3 * (i % s) + 3];
        let d = [
            rng.uniform(-1.0, 1.0),
            rng.uniform(-1.0, 1.0),
            rng.uniform(-1.0, 1.0),
        ];
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let scale = r * (1.0 + rng.uniform(-4e-7, 4e-7)) / len;
        xyz.extend((0..3).map(|a| c[a] + d[a] * scale));
    }
    let want = ball_query::cpu::ball_query(&xyz, &centres, b, n, s, r, 64);
    let inside = want
        .chunks(64)
        .map(|g| g.iter().filter(|&&j| j != g[0]).count())
        .sum::<usize>();
    assert!(
        inside > 20,
        "only {inside} boundary points inside: the test proves little"
    );
    let (xt, ct) = (up(&xyz, &[b, n, 3]), up(&centres, &[b, s, 3]));
    for variant in BALL_QUERY_VARIANTS {
        let got = read_u32(&run(|st| {
            ball_query::ball_query_with(st, &xt, &ct, r, 64, variant)
        }));
        assert_eq!(got, want, "{variant:?}");
    }
}

#[test]
fn empty_balls_of_large_clouds_find_their_nearest_points() {
    // 3000 points and 70 centres far from all of them: every ball is empty.
    // One scan per empty centre ran 32 x 3000 loop iterations in one
    // invocation of the blocked kernel, past lavapipe's 65535 (after which
    // every loop ends silently); the shared scan runs 750.
    let (b, n, s) = (2, 3000, 70);
    let xyz = Rng::new(71).vec(b * n * 3, -1.0, 1.0);
    let centres = Rng::new(72).vec(b * s * 3, 4.0, 9.0);
    let want = ball_query::cpu::ball_query(&xyz, &centres, b, n, s, 0.5, 16);
    // All padded with one point, and not all the same one.
    assert!(want.chunks(16).all(|g| g.iter().all(|&j| j == g[0])));
    assert!(want.chunks(16).any(|g| g[0] != want[0]));
    let (xt, ct) = (up(&xyz, &[b, n, 3]), up(&centres, &[b, s, 3]));
    for variant in BALL_QUERY_VARIANTS {
        let got = read_u32(&run(|st| {
            ball_query::ball_query_with(st, &xt, &ct, 0.5, 16, variant)
        }));
        assert_eq!(got, want, "{variant:?}");
    }
}

#[test]
fn ball_query_edge_cases() {
    // Point 1 lies exactly on the sphere (d2 = 0.25 = r2 in f32): excluded.
    let pts: Vec<f32> = [
        [0.0f32, 0.0, 0.0],
        [0.5, 0.0, 0.0],
        [0.25, 0.0, 0.0],
        [0.0, 0.125, 0.0],
        [9.0, 0.0, 0.0],
        [0.0, 9.0, 0.0], // as far from (6, 6, 0) as point 4
        [-0.25, 0.0, 0.0],
    ]
    .iter()
    .flatten()
    .copied()
    .collect();
    let centres: Vec<f32> = [
        [0.0f32, 0.0, 0.0], // 0, 2, 3, 6 inside, then padded with 0
        [0.0, 0.0, 0.0],    // nsample cut: first 2 in index order
        [6.0, 6.0, 0.0],    // empty ball, tie between 4 and 5 -> 4
        [-0.25, 0.0, 1.0],  // empty ball -> nearest is point 6
    ]
    .iter()
    .flatten()
    .copied()
    .collect();
    let n = 7;
    let xyz = up(&pts, &[1, n, 3]);
    let c = up(&centres, &[1, 4, 3]);
    let want: Vec<u32> = [[0, 2, 3, 6, 0, 0], [0, 2, 3, 6, 0, 0], [4; 6], [6; 6]].concat();
    assert_eq!(
        ball_query::cpu::ball_query(&pts, &centres, 1, n, 4, 0.5, 6),
        want
    );
    let want2 = [0, 2, 0, 2, 4, 4, 6, 6];
    assert_eq!(
        ball_query::cpu::ball_query(&pts, &centres, 1, n, 4, 0.5, 2),
        want2
    );
    for variant in BALL_QUERY_VARIANTS {
        let got = read_u32(&run(|s| {
            ball_query::ball_query_with(s, &xyz, &c, 0.5, 6, variant)
        }));
        assert_eq!(got, want, "{variant:?}");
        let got = read_u32(&run(|s| {
            ball_query::ball_query_with(s, &xyz, &c, 0.5, 2, variant)
        }));
        assert_eq!(got, want2, "{variant:?}");
    }
}

#[test]
fn ball_query_rejects_bad_parameters() {
    let g = gpu();
    let xyz = up(&[0.0; 30], &[1, 10, 3]);
    let c = up(&[0.0; 6], &[1, 2, 3]);
    let mut s = Stream::new(g);
    assert!(err_text(ball_query::ball_query(&mut s, &xyz, &c, 0.1, 0)).contains("nsample = 0"));
    for r in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        assert!(
            err_text(ball_query::ball_query(&mut s, &xyz, &c, r, 4)).contains("radius"),
            "{r}"
        );
    }
    let c2 = up(&[0.0; 12], &[2, 2, 3]);
    assert!(err_text(ball_query::ball_query(&mut s, &xyz, &c2, 0.1, 4)).contains("centers"));
    let bad = up(&[0.0; 40], &[1, 10, 4]);
    assert!(err_text(ball_query::ball_query(&mut s, &bad, &c, 0.1, 4)).contains("[B, N, 3]"));
    let none = up(&[], &[1, 0, 3]);
    assert!(err_text(ball_query::ball_query(&mut s, &xyz, &none, 0.1, 4)).contains("empty"));
    assert!(err_text(ball_query::ball_query(&mut s, &none, &c, 0.1, 4)).contains("empty"));
}

// ---------------------------------------------------------------- grouping

#[test]
fn gather_points_matches_cpu_twin() {
    let (b, n, s) = (2, 300, 50);
    let xyz = Rng::new(3).vec(b * n * 3, -1.0, 1.0);
    let mut rng = Rng::new(4);
    let mut idx: Vec<u32> = (0..b * s).map(|_| rng.next_u32() % n as u32).collect();
    idx[7] = 5000; // out of range: clamped to N - 1 on both sides
    let want = group::cpu::gather_points(&xyz, &idx, b, n, s);
    assert_eq!(&want[21..24], &xyz[3 * (n - 1)..3 * n]);
    let (t, i) = (up(&xyz, &[b, n, 3]), up_u32(&idx, &[b, s]));
    let got = read(&run(|st| group::gather_points(st, &t, &i)));
    assert_eq!(got, want);
}

#[test]
fn group_points_matches_cpu_twin() {
    let sc = scene(2, 300, 40, 5);
    // K = 16: four columns per invocation; K = 5: one.
    for (k, c) in [(16, 0usize), (16, 1), (16, 5), (5, 0), (5, 3)] {
        let mut idx = ball_query::cpu::ball_query(&sc.xyz, &sc.centers, sc.b, sc.n, sc.s, 0.3, k);
        idx[3] = 1000; // out of range: clamped to N - 1 on both sides
        let (xyz, centers, it) = (
            up(&sc.xyz, &[sc.b, sc.n, 3]),
            up(&sc.centers, &[sc.b, sc.s, 3]),
            up_u32(&idx, &[sc.b, sc.s, k]),
        );
        let feats = Rng::new(6 + c as u64).vec(sc.b * c * sc.n, -2.0, 2.0);
        let ft = up(&feats, &[sc.b, c, sc.n]);
        let f = (c > 0).then_some(&ft);
        let got = run(|s| group::group_points(s, &xyz, &centers, f, &it));
        assert_eq!(got.shape, [sc.b, 3 + c, sc.s * k]);
        let want = group::cpu::group_points(
            &sc.xyz,
            &sc.centers,
            &feats,
            &idx,
            group::cpu::GroupDims {
                batch: sc.b,
                n: sc.n,
                s: sc.s,
                k,
                c,
            },
        );
        assert_close(
            &format!("group_points K={k} C={c}"),
            &read(&got),
            &want,
            1e-5,
            1e-6,
        );
    }
}

#[test]
fn group_all_matches_cpu_twin() {
    let (b, n) = (2, 300);
    let xyz = Rng::new(8).vec(b * n * 3, -1.0, 1.0);
    let t = up(&xyz, &[b, n, 3]);
    for c in [0usize, 3] {
        let feats = Rng::new(9).vec(b * c * n, -1.0, 1.0);
        let ft = up(&feats, &[b, c, n]);
        let got = run(|s| group::group_all(s, &t, (c > 0).then_some(&ft)));
        assert_eq!(got.shape, [b, 3 + c, n]);
        assert_eq!(
            read(&got),
            group::cpu::group_all(&xyz, &feats, b, n, c),
            "C={c}"
        );
    }
}

#[test]
fn grouping_rejects_bad_shapes() {
    let mut s = Stream::new(gpu());
    let xyz = up(&[0.0; 60], &[2, 10, 3]);
    let centers = up(&[0.0; 24], &[2, 4, 3]);
    let idx = up_u32(&[0; 2 * 4 * 5], &[2, 4, 5]);
    let feats = up(&[0.0; 2 * 3 * 9], &[2, 3, 9]);
    assert!(err_text(group::group_points(
        &mut s,
        &xyz,
        &centers,
        Some(&feats),
        &idx
    ))
    .contains("features"));
    let idx_bad = up_u32(&[0; 2 * 3 * 5], &[2, 3, 5]);
    assert!(
        err_text(group::group_points(&mut s, &xyz, &centers, None, &idx_bad)).contains("indices")
    );
    let idx_f = up(&[0.0; 2 * 4 * 5], &[2, 4, 5]);
    assert!(err_text(group::group_points(&mut s, &xyz, &centers, None, &idx_f)).contains("U32"));
    let c1 = up(&[0.0; 12], &[1, 4, 3]);
    assert!(err_text(group::group_points(&mut s, &xyz, &c1, None, &idx)).contains("differ in B"));
    assert!(err_text(group::gather_points(
        &mut s,
        &xyz,
        &up_u32(&[0; 4], &[1, 4])
    ))
    .contains("indices"));
    assert!(err_text(group::group_all(&mut s, &xyz, Some(&feats))).contains("features"));
    let grad = up(&[0.0; 2 * 6 * 10], &[2, 6, 10]);
    assert!(err_text(group::group_all_backward(&mut s, &grad, 4)).contains("3 + C = 7"));
}

// ---------------------------------------------------------------- inverse index

fn gpu_inverse(
    idx: &[u32],
    shape: &[usize],
    targets: usize,
    variant: BuildVariant,
) -> (InverseIndex, Vec<u32>, Vec<u32>) {
    let t = up_u32(idx, shape);
    let inv = run(|s| inverse_index::build_with(s, &t, targets, variant));
    let (o, e) = (read_u32(&inv.offsets), read_u32(&inv.entries));
    (inv, o, e)
}

fn check_inverse(what: &str, idx: &[u32], shape: &[usize], targets: usize) {
    let b = shape[0];
    let e = idx.len() / b;
    let want = inverse_index::cpu::build(idx, b, e, targets);
    for variant in [BuildVariant::Serial, BuildVariant::Atomic] {
        let (inv, offsets, entries) = gpu_inverse(idx, shape, targets, variant);
        assert_eq!(
            (inv.batch, inv.targets, inv.entries_per_batch),
            (b, targets, e),
            "{what}"
        );
        assert_eq!(offsets, want.offsets, "{what} {variant:?}: offsets");
        assert_eq!(entries, want.entries, "{what} {variant:?}: entries");
    }
}

#[test]
fn inverse_index_matches_cpu_twin_exactly() {
    // Ball-query indices: heavy repetition from padding.
    let sc = scene(2, 300, 40, 21);
    let k = 32;
    let idx = ball_query::cpu::ball_query(&sc.xyz, &sc.centers, sc.b, sc.n, sc.s, 0.2, k);
    let want = inverse_index::cpu::build(&idx, sc.b, sc.s * k, sc.n);
    let biggest = (0..sc.n)
        .map(|m| want.offsets[m + 1] - want.offsets[m])
        .max()
        .unwrap();
    assert!(
        biggest > 32,
        "largest bucket {biggest}: the heapsort path is not exercised"
    );
    check_inverse("ball query", &idx, &[sc.b, sc.s, k], sc.n);

    // 3-NN style [B, Q, 3] with out-of-range indices (ignored) and more targets than scan threads.
    let (b, q, m) = (3, 500, 1000);
    let mut rng = Rng::new(22);
    let idx: Vec<u32> = (0..b * q * 3)
        .map(|_| match rng.next_u32() % 10 {
            0 => m as u32 + rng.next_u32() % 7,
            1 => u32::MAX,
            2 => 7, // one busy target
            _ => rng.next_u32() % m as u32,
        })
        .collect();
    check_inverse("random", &idx, &[b, q, 3], m);
    let cpu = inverse_index::cpu::build(&idx, b, q * 3, m);
    assert!(cpu.offsets[m] < (q * 3) as u32, "no index was ignored");

    // Everything in one bucket (a single coarse point), and a single target.
    let ones = vec![0u32; 2 * 700];
    check_inverse("one bucket", &ones, &[2, 700], 1);
    check_inverse("one bucket of many", &ones, &[2, 700], 5);
}

#[test]
fn bucket_sort_handles_adversarial_orders() {
    // The fill usually lands in ascending order on a 2-core adapter; feed the
    // sort reversed and shuffled buckets on both sides of the heapsort threshold.
    let sizes = [0usize, 1, 2, 3, 17, 32, 33, 34, 100, 257, 1000];
    let targets = sizes.len();
    let e: usize = sizes.iter().sum::<usize>() + 5; // 5 ignored entries at the end
    let mut rng = Rng::new(23);
    let (mut offsets, mut entries, mut want) = (Vec::new(), Vec::new(), Vec::new());
    for b in 0..2 {
        let mut off = vec![0u32];
        let mut pool: Vec<u32> = (0..e as u32).collect();
        for i in (1..pool.len()).rev() {
            pool.swap(i, rng.next_u32() as usize % (i + 1));
        }
        let mut taken = 0;
        for (t, &k) in sizes.iter().enumerate() {
            let mut bucket = pool[taken..taken + k].to_vec();
            taken += k;
            bucket.sort_unstable();
            want.extend(&bucket);
            if (t + b) % 2 == 0 {
                bucket.reverse();
            } else {
                for i in (1..bucket.len()).rev() {
                    bucket.swap(i, rng.next_u32() as usize % (i + 1));
                }
            }
            entries.extend(bucket);
            off.push(taken as u32);
        }
        want.extend([0; 5]);
        entries.extend([0; 5]);
        offsets.extend(off);
    }
    let inv = InverseIndex {
        offsets: up_u32(&offsets, &[2, targets + 1]),
        entries: up_u32(&entries, &[2, e]),
        batch: 2,
        targets,
        entries_per_batch: e,
    };
    run(|s| inverse_index::sort_buckets(s, &inv));
    assert_eq!(read_u32(&inv.entries), want);
    assert_eq!(read_u32(&inv.offsets), offsets);
}

#[test]
fn inverse_index_rejects_bad_input() {
    let mut s = Stream::new(gpu());
    let idx = up_u32(&[0; 8], &[2, 4]);
    assert!(err_text(inverse_index::build(&mut s, &idx, 0)).contains("targets = 0"));
    assert!(err_text(inverse_index::build(&mut s, &up_u32(&[0; 8], &[8]), 4)).contains("[B, ...]"));
    assert!(err_text(inverse_index::build(&mut s, &up(&[0.0; 8], &[2, 4]), 4)).contains("u32"));
    assert!(err_text(inverse_index::build(&mut s, &up_u32(&[], &[2, 0]), 4)).contains("empty"));
}

// ---------------------------------------------------------------- backward passes

fn dot(a: &[f32], r: &[f32]) -> f64 {
    a.iter().zip(r).map(|(&x, &y)| x as f64 * y as f64).sum()
}

#[test]
fn group_points_backward_matches_cpu_gradient_and_is_deterministic() {
    let sc = scene(2, 300, 40, 31);
    let (k, c) = (16, 5);
    let cols = sc.s * k;
    let idx = ball_query::cpu::ball_query(&sc.xyz, &sc.centers, sc.b, sc.n, sc.s, 0.3, k);
    let feats = Rng::new(32).vec(sc.b * c * sc.n, -1.0, 1.0);
    let r = Rng::new(33).vec(sc.b * (3 + c) * cols, -1.0, 1.0);
    let (it, rt) = (up_u32(&idx, &[sc.b, sc.s, k]), up(&r, &[sc.b, 3 + c, cols]));
    let backward = || {
        read(&run(|s| {
            let inv = inverse_index::build(s, &it, sc.n)?;
            group::group_points_backward(s, &rt, &inv, c)
        }))
    };
    let got = backward();
    let want = group::cpu::group_points_backward(&r, &idx, sc.b, sc.n, cols, c);
    assert_close("group_points_backward", &got, &want, 1e-5, 1e-6);
    let again = backward();
    assert!(
        got.iter()
            .zip(&again)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "not bit-identical over two runs"
    );

    let loss = |f: &[f32]| {
        dot(
            &group::cpu::group_points(
                &sc.xyz,
                &sc.centers,
                f,
                &idx,
                group::cpu::GroupDims {
                    batch: sc.b,
                    n: sc.n,
                    s: sc.s,
                    k,
                    c,
                },
            ),
            &r,
        )
    };
    finite_difference_check(
        "group_points_backward",
        &feats,
        &got,
        loss,
        1e-2,
        1e-3,
        1e-3,
        300,
    );
}

#[test]
fn group_all_backward_matches_finite_differences() {
    let (b, n, c) = (2, 300, 4);
    let xyz = Rng::new(41).vec(b * n * 3, -1.0, 1.0);
    let feats = Rng::new(42).vec(b * c * n, -1.0, 1.0);
    let r = Rng::new(43).vec(b * (3 + c) * n, -1.0, 1.0);
    let rt = up(&r, &[b, 3 + c, n]);
    let got = read(&run(|s| group::group_all_backward(s, &rt, c)));
    assert_eq!(got, group::cpu::group_all_backward(&r, b, n, c));
    let loss = |f: &[f32]| dot(&group::cpu::group_all(&xyz, f, b, n, c), &r);
    finite_difference_check(
        "group_all_backward",
        &feats,
        &got,
        loss,
        1e-2,
        1e-3,
        1e-3,
        200,
    );
}

/// 3-NN style forward: out[b, c, q] = sum_j w[b, q, j] * f[b, c, idx[b, q, j]].
fn interpolate_cpu(
    f: &[f32],
    idx: &[u32],
    w: &[f32],
    b: usize,
    c: usize,
    m: usize,
    q: usize,
) -> Vec<f32> {
    let mut out = vec![0f32; b * c * q];
    for bi in 0..b {
        for ch in 0..c {
            for qi in 0..q {
                let e = (bi * q + qi) * 3;
                out[(bi * c + ch) * q + qi] = (0..3)
                    .map(|j| w[e + j] * f[(bi * c + ch) * m + idx[e + j] as usize])
                    .sum();
            }
        }
    }
    out
}

#[test]
fn gather_sum_with_weights_matches_cpu_and_finite_differences() {
    // Interpolation backward: grad [B, Ctot, Q] with the wanted block at channel 2.
    let (b, q, m, c, ctot, off) = (2, 300, 40, 11, 14, 2); // 11 channels: a full and a partial block
    let mut rng = Rng::new(51);
    let idx: Vec<u32> = (0..b * q * 3).map(|_| rng.next_u32() % m as u32).collect();
    let w = Rng::new(52).vec(b * q * 3, 0.0, 1.0);
    let f = Rng::new(53).vec(b * c * m, -1.0, 1.0);
    let r = Rng::new(54).vec(b * ctot * q, -1.0, 1.0);
    let (it, wt, rt) = (
        up_u32(&idx, &[b, q, 3]),
        up(&w, &[b, q, 3]),
        up(&r, &[b, ctot, q]),
    );
    let backward = |weights: Option<&Tensor>| {
        read(&run(|s| {
            let inv = inverse_index::build(s, &it, m)?;
            inverse_index::gather_sum(s, &rt, off, c, &inv, weights, 3)
        }))
    };
    let got = backward(Some(&wt));
    let inv = inverse_index::cpu::build(&idx, b, q * 3, m);
    let want = inverse_index::cpu::gather_sum(&r, off, c, &inv, Some(&w), 3);
    assert_close("gather_sum weighted", &got, &want, 1e-5, 1e-6);
    let again = backward(Some(&wt));
    assert!(
        got.iter()
            .zip(&again)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "not bit-identical over two runs"
    );
    let unweighted = backward(None);
    let want = inverse_index::cpu::gather_sum(&r, off, c, &inv, None, 3);
    assert_close("gather_sum unweighted", &unweighted, &want, 1e-5, 1e-6);

    let r_block: Vec<f32> = (0..b)
        .flat_map(|bi| r[(bi * ctot + off) * q..(bi * ctot + off + c) * q].to_vec())
        .collect();
    let loss = |f: &[f32]| dot(&interpolate_cpu(f, &idx, &w, b, c, m, q), &r_block);
    finite_difference_check("gather_sum weighted", &f, &got, loss, 1e-2, 1e-3, 1e-3, 240);
}

#[test]
fn gather_sum_rejects_bad_shapes() {
    let mut s = Stream::new(gpu());
    let it = up_u32(&[0; 2 * 10 * 3], &[2, 10, 3]);
    let inv = inverse_index::build(&mut s, &it, 4).unwrap();
    let grad = up(&[0.0; 2 * 5 * 10], &[2, 5, 10]);
    assert!(err_text(inverse_index::gather_sum(
        &mut s, &grad, 3, 3, &inv, None, 3
    ))
    .contains("out of range"));
    assert!(err_text(inverse_index::gather_sum(
        &mut s, &grad, 0, 2, &inv, None, 1
    ))
    .contains("entries per column"));
    let w = up(&[0.0; 2 * 10 * 2], &[2, 10, 2]);
    assert!(err_text(inverse_index::gather_sum(
        &mut s,
        &grad,
        0,
        2,
        &inv,
        Some(&w),
        3
    ))
    .contains("weights"));
    let grad1 = up(&[0.0; 5 * 10], &[1, 5, 10]);
    assert!(err_text(inverse_index::gather_sum(
        &mut s, &grad1, 0, 2, &inv, None, 3
    ))
    .contains("B = 1"));
    let grouped = up(&[0.0; 2 * 5 * 30], &[2, 5, 30]);
    assert!(
        err_text(group::group_points_backward(&mut s, &grouped, &inv, 3)).contains("3 + C = 6")
    );
    let mut broken = inv.clone();
    broken.targets = 5;
    assert!(err_text(inverse_index::gather_sum(
        &mut s, &grad, 0, 2, &broken, None, 3
    ))
    .contains("offsets"));
}

// ---------------------------------------------------------------- channel copies

#[test]
fn copy_channels_concat_and_slice() {
    let (b, n, ca, cb) = (2, 300, 3, 5);
    let a = Rng::new(61).vec(b * ca * n, -1.0, 1.0);
    let bm = Rng::new(62).vec(b * cb * n, -1.0, 1.0);
    let (at, bt) = (up(&a, &[b, ca, n]), up(&bm, &[b, cb, n]));
    let concat_cpu = |a: &[f32]| {
        let mut out = vec![0f32; b * (ca + cb) * n];
        tensor::cpu::copy_channels(a, 0, &mut out, 0, ca, b, n);
        tensor::cpu::copy_channels(&bm, 0, &mut out, ca, cb, b, n);
        out
    };
    let want = concat_cpu(&a);
    let r = Rng::new(63).vec(b * (ca + cb) * n, -1.0, 1.0);
    let rt = up(&r, &[b, ca + cb, n]);
    for variant in [CopyVariant::Kernel, CopyVariant::Copies] {
        let out = gpu().zeros("concat", &[b, ca + cb, n], DType::F32).unwrap();
        run(|s| {
            tensor::copy_channels_with(s, &at, 0, &out, 0, ca, variant)?;
            tensor::copy_channels_with(s, &bt, 0, &out, ca, cb, variant)
        });
        assert_eq!(read(&out), want, "{variant:?}");

        // Backward of the concat: slice the gradient back.
        let ga = gpu().zeros("grad_a", &[b, ca, n], DType::F32).unwrap();
        let gb = gpu().zeros("grad_b", &[b, cb, n], DType::F32).unwrap();
        run(|s| {
            tensor::copy_channels_with(s, &rt, 0, &ga, 0, ca, variant)?;
            tensor::copy_channels_with(s, &rt, ca, &gb, 0, cb, variant)
        });
        let ga = read(&ga);
        finite_difference_check(
            "copy_channels backward",
            &a,
            &ga,
            |a| dot(&concat_cpu(a), &r),
            1e-2,
            1e-3,
            1e-3,
            200,
        );
        let mut want_gb = vec![0f32; b * cb * n];
        tensor::cpu::copy_channels(&r, ca, &mut want_gb, 0, cb, b, n);
        assert_eq!(read(&gb), want_gb, "{variant:?}");
    }
    // u32 tensors copy bit-exactly too.
    let src = up_u32(&(0..2 * 4 * 7).collect::<Vec<u32>>(), &[2, 4, 7]);
    let dst = gpu().zeros("u32 dst", &[2, 2, 7], DType::U32).unwrap();
    run(|s| tensor::copy_channels_with(s, &src, 1, &dst, 0, 2, CopyVariant::Kernel));
    let want: Vec<u32> = [7..21, 35..49].into_iter().flatten().collect();
    assert_eq!(read_u32(&dst), want);
}

#[test]
fn weight_columns_split_and_join_like_the_twins() {
    let (rows, cols, at) = (7, 10, 3);
    let w = Rng::new(64).vec(rows * cols, -1.0, 1.0);
    let (want_l, want_r) = tensor::cpu::split_columns(&w, rows, at);
    assert_eq!(want_l[..at], w[..at]);
    assert_eq!(want_r[..cols - at], w[at..cols]);
    assert_eq!(tensor::cpu::join_columns(&want_l, &want_r, rows), w);
    let wt = up(&w, &[rows, cols]);
    let mut s = Stream::new(gpu());
    let (l, r) = tensor::split_columns(&mut s, &wt, at).unwrap();
    let joined = tensor::join_columns(&mut s, &l, &r, "joined").unwrap();
    s.submit().unwrap();
    assert_eq!(
        (l.shape.clone(), r.shape.clone()),
        (vec![rows, at], vec![rows, cols - at])
    );
    assert_eq!(read(&l), want_l);
    assert_eq!(read(&r), want_r);
    assert_eq!(read(&joined), w);
    // Split points outside the matrix, rank and row mismatches are errors.
    let mut s = Stream::new(gpu());
    for bad in [0, cols, cols + 1] {
        assert!(err_text(tensor::split_columns(&mut s, &wt, bad)).contains("cannot split"));
    }
    let flat = up(&w, &[rows * cols]);
    assert!(tensor::split_columns(&mut s, &flat, 1).is_err());
    let short = up(&w[..(rows - 1) * 2], &[rows - 1, 2]);
    assert!(err_text(tensor::join_columns(&mut s, &l, &short, "x")).contains("same rows"));
}

#[test]
fn copy_channels_rejects_bad_ranges() {
    let mut s = Stream::new(gpu());
    let src = up(&[0.0; 2 * 4 * 5], &[2, 4, 5]);
    let dst = gpu().zeros("dst", &[2, 3, 5], DType::F32).unwrap();
    assert!(
        err_text(tensor::copy_channels(&mut s, &src, 2, &dst, 0, 3)).contains("src channels 2..5")
    );
    assert!(
        err_text(tensor::copy_channels(&mut s, &src, 0, &dst, 1, 3)).contains("dst channels 1..4")
    );
    let other = gpu().zeros("dst", &[2, 3, 6], DType::F32).unwrap();
    assert!(
        err_text(tensor::copy_channels(&mut s, &src, 0, &other, 0, 1)).contains("differ in B or N")
    );
    let ints = gpu().zeros("dst", &[2, 3, 5], DType::U32).unwrap();
    assert!(err_text(tensor::copy_channels(&mut s, &src, 0, &ints, 0, 1)).contains("U32"));
    assert!(err_text(tensor::copy_channels(&mut s, &src, 0, &src, 2, 1)).contains("same buffer"));
    assert!(tensor::copy_channels(&mut s, &src, 4, &dst, 3, 0).is_ok());
}

#[test]
fn group_compaction_kernels_match_cpu_twins() {
    use mechknow::ops::compact::{self, CompactPlan, NONE};
    let sc = scene(2, 96, 10, 41);
    let (b, k) = (sc.b, 16);
    for radius in [0.4f32, 0.6] {
        let nb = ball_query::cpu::ball_query(&sc.xyz, &sc.centers, b, sc.n, sc.s, radius, k);
        let lengths = compact::cpu::group_lengths(&nb, k);
        let gpu_lengths = run(|s| compact::group_lengths(s, &up_u32(&nb, &[b, sc.s, k])));
        assert_eq!(read_u32(&gpu_lengths), lengths, "radius {radius}");
        // Every dropped column repeats the group's first.
        for (g, &len) in lengths.iter().enumerate() {
            let row = &nb[g * k..(g + 1) * k];
            assert!(len >= 1 && row[len as usize..].iter().all(|&j| j == row[0]));
        }
        let plan = CompactPlan::new(&lengths, b, sc.s, k, 4).unwrap();
        assert!(
            plan.saving() > 0.0 && plan.ranges.len() > 1,
            "{:?}",
            plan.ranges
        );
        // The maps are inverse to each other and keep every group's first len columns.
        for (flat, &padded) in plan.flat_from_padded.iter().enumerate() {
            assert_eq!(plan.padded_from_flat[padded as usize], flat as u32);
        }
        for (padded, &flat) in plan.padded_from_flat.iter().enumerate() {
            let keep = (padded % k) < lengths[padded / k] as usize;
            assert!(!keep || flat != NONE, "column {padded} dropped");
        }
        for (g, &gp) in plan.groups_from_flat.iter().enumerate() {
            assert_eq!(plan.flat_groups[gp as usize], g as u32);
        }
        // Padded [B, C, S*K] -> flat -> padded, by both kernels.
        let c = 3;
        let x = Rng::new(42).vec(b * c * sc.s * k, -1.0, 1.0);
        let xt = up(&x, &[b, c, sc.s * k]);
        let to_flat = up_u32(&plan.flat_from_padded, &[1, plan.columns]);
        let to_padded = up_u32(&plan.padded_from_flat, &[b, sc.s * k]);
        let want_flat =
            compact::cpu::gather_columns(&x, c, sc.s * k, &plan.flat_from_padded, plan.columns);
        let want_back = compact::cpu::gather_columns(
            &want_flat,
            c,
            plan.columns,
            &plan.padded_from_flat,
            sc.s * k,
        );
        for quads in [false, true] {
            let flat = run(|s| compact::gather_columns_with(s, &xt, &to_flat, quads));
            assert_eq!(flat.shape, [1, c, plan.columns]);
            assert_eq!(read(&flat), want_flat, "quads {quads}");
            let back = run(|s| compact::gather_columns_with(s, &flat, &to_padded, quads));
            assert_eq!(read(&back), want_back, "quads {quads}");
        }
        // The round trip keeps the kept columns and zeroes the dropped ones.
        for (i, (&v, &orig)) in want_back.iter().zip(&x).enumerate() {
            let col = i % (sc.s * k);
            let kept = plan.padded_from_flat[(i / (c * sc.s * k)) * sc.s * k + col] != NONE;
            assert_eq!(v, if kept { orig } else { 0.0 });
        }
    }
    // Errors: wrong shapes and a plan whose unit is not a multiple of 4.
    let mut s = Stream::new(gpu());
    let bad = err_text(compact::group_lengths(&mut s, &up_u32(&[0; 4], &[4])));
    assert!(bad.contains("group_lengths"), "{bad}");
    let src = up(&[0.0; 24], &[1, 2, 12]);
    let map = up_u32(&[0; 6], &[1, 6]);
    let bad = err_text(compact::gather_columns_with(&mut s, &src, &map, true));
    assert!(bad.contains("multiples of 4"), "{bad}");
    assert!(CompactPlan::new(&[1, 2], 1, 2, 8, 6).is_err());
    assert!(CompactPlan::new(&[1, 2, 3], 1, 2, 8, 4).is_err());
}

/// On a software adapter the serial inverse index and the blocked ball query
/// refuse shapes past the loop budget before anything is recorded (the budget
/// would end their loops silently), and the default ball query falls back to
/// one centre per invocation where only that fits. No-ops on hardware.
#[test]
fn shapes_past_the_software_loop_budget_are_refused_or_rerouted() {
    let g = gpu();
    let Some(budget) = common::loop_budget_or_skip("software loop budget") else {
        return;
    };
    // 2E + M: 30000 entries over 2400 targets is 62400.
    let e = 30_000;
    let idx = up_u32(
        &(0..e as u32).map(|i| i % 2400).collect::<Vec<_>>(),
        &[1, e],
    );
    let mut s = Stream::new(g);
    let err = inverse_index::build_with(&mut s, &idx, 2400, BuildVariant::Serial).unwrap_err();
    assert!(
        matches!(
            err,
            mechknow::Error::LoopBudget {
                kernel: "inverse_index.build_serial",
                iterations: 62_400,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains(&budget.to_string()), "{err}");
    // 32 balls of 1900 slots alone take 60832 iterations in the blocked kernel.
    let sc = scene(1, 2000, 40, 5);
    let (xt, ct) = (up(&sc.xyz, &[1, sc.n, 3]), up(&sc.centers, &[1, sc.s, 3]));
    let mut st = Stream::new(g);
    let blocked = BallQueryVariant::Blocked;
    let err = err_text(ball_query::ball_query_with(
        &mut st, &xt, &ct, 0.3, 1900, blocked,
    ));
    assert!(
        err.contains("ball_query") && err.contains("nsample = 1900"),
        "{err}"
    );
    let got = read_u32(&run(|st| ball_query::ball_query(st, &xt, &ct, 0.3, 1900)));
    let want = ball_query::cpu::ball_query(&sc.xyz, &sc.centers, 1, sc.n, sc.s, 0.3, 1900);
    assert_eq!(got, want);
}
