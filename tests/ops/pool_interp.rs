use crate::common;
use crate::common::{assert_close, finite_difference_check, gpu, Rng};
use mechknow::gpu::{DType, Stream, Tensor};
use mechknow::ops::{dropout, interpolate, pool};

fn read_f32(t: &Tensor) -> Vec<f32> {
    gpu().read_f32(t).unwrap()
}

fn read_u32(t: &Tensor) -> Vec<u32> {
    gpu().read_u32(t).unwrap()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// `sum(a * r)` in f64: the loss whose gradient w.r.t. `a` is `r`.
fn dot(a: &[f32], r: &[f32]) -> f64 {
    assert_eq!(a.len(), r.len());
    a.iter().zip(r).map(|(&x, &y)| x as f64 * y as f64).sum()
}

/// Distinct values at least 0.01 apart, shuffled: no near-ties for finite differences.
fn distinct(len: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let mut v: Vec<f32> = (0..len)
        .map(|i| i as f32 * 0.01 - len as f32 * 0.005)
        .collect();
    for i in (1..len).rev() {
        v.swap(i, rng.next_u32() as usize % (i + 1));
    }
    v
}

fn run_max_pool(x: &Tensor, k: usize, variant: pool::PoolVariant) -> (Vec<f32>, Vec<u32>) {
    let mut s = Stream::new(gpu());
    let (out, arg) = pool::max_pool_with(&mut s, x, k, variant).unwrap();
    s.submit().unwrap();
    (read_f32(&out), read_u32(&arg))
}

fn pool_variants(k: usize) -> Vec<pool::PoolVariant> {
    let mut v = vec![pool::PoolVariant::Scalar];
    if k.is_multiple_of(4) {
        v.push(pool::PoolVariant::Vec4);
    }
    v
}

fn backward_variants(k: usize) -> Vec<pool::PoolBackwardVariant> {
    let mut v = vec![pool::PoolBackwardVariant::PerElement];
    if k.is_multiple_of(4) {
        v.push(pool::PoolBackwardVariant::PerGroupVec4);
    }
    v
}

#[test]
fn max_pool_matches_cpu_twin() {
    let g = gpu();
    for &(b, c, s, k) in &[(2, 5, 7, 8), (1, 3, 9, 5), (3, 2, 4, 1), (2, 4, 33, 12)] {
        let x = Rng::new(k as u64).vec(b * c * s * k, -1.0, 1.0);
        let (want, want_arg) = pool::cpu::max_pool(&x, k);
        let t = g.upload_f32("x", &x, &[b, c, s * k]).unwrap();
        for variant in pool_variants(k) {
            let (out, arg) = run_max_pool(&t, k, variant);
            assert_eq!(arg, want_arg, "{variant:?} K={k}");
            assert_eq!(bits(&out), bits(&want), "{variant:?} K={k}");
        }
        let mut st = Stream::new(g);
        let (out, _) = pool::max_pool(&mut st, &t, k).unwrap();
        st.submit().unwrap();
        assert_eq!(out.shape, vec![b, c, s]);
    }
}

#[test]
fn max_pool_ties_take_first_max() {
    let k = 8;
    // Group 0: max 3 at k = 2 and 5; group 1: all equal; group 2: max at k = 7 and 4.
    let x = [
        [0.0f32, 1.0, 3.0, -1.0, 2.0, 3.0, 0.5, 3.0],
        [2.0; 8],
        [-5.0, -4.0, -3.0, -2.0, -1.0, -2.0, -3.0, -1.0],
        [-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 0.0],
    ];
    let flat: Vec<f32> = x.iter().flatten().copied().collect();
    let (want, want_arg) = pool::cpu::max_pool(&flat, k);
    assert_eq!(want_arg, vec![2, 0, 4, 7]);
    assert_eq!(want, vec![3.0, 2.0, -1.0, 0.0]);
    let t = gpu().upload_f32("x", &flat, &[1, 2, 2 * k]).unwrap();
    for variant in pool_variants(k) {
        let (out, arg) = run_max_pool(&t, k, variant);
        assert_eq!(arg, want_arg, "{variant:?}");
        assert_eq!(out, want, "{variant:?}");
    }
}

fn run_max_pool_backward(
    grad: &[f32],
    arg: &Tensor,
    k: usize,
    variant: pool::PoolBackwardVariant,
) -> Vec<f32> {
    let g = gpu();
    let gt = g.upload_f32("grad", grad, &arg.shape).unwrap();
    let mut s = Stream::new(g);
    let gi = pool::max_pool_backward_with(&mut s, &gt, arg, k, variant).unwrap();
    s.submit().unwrap();
    assert_eq!(gi.shape, vec![arg.shape[0], arg.shape[1], arg.shape[2] * k]);
    read_f32(&gi)
}

#[test]
fn max_pool_backward_matches_twin_and_finite_differences() {
    let g = gpu();
    for &(b, c, s, k) in &[(2, 3, 6, 8), (1, 2, 5, 3)] {
        let x = distinct(b * c * s * k, 11);
        let t = g.upload_f32("x", &x, &[b, c, s * k]).unwrap();
        let mut st = Stream::new(g);
        let (_, arg) = pool::max_pool(&mut st, &t, k).unwrap();
        st.submit().unwrap();
        let r = Rng::new(12).vec(b * c * s, -1.0, 1.0);
        let want = pool::cpu::max_pool_backward(&r, &read_u32(&arg), k);
        for variant in backward_variants(k) {
            let analytic = run_max_pool_backward(&r, &arg, k, variant);
            assert_eq!(bits(&analytic), bits(&want), "{variant:?}");
            // Exactly one non-zero per group.
            for (grp, chunk) in analytic.chunks_exact(k).enumerate() {
                assert_eq!(
                    chunk.iter().filter(|v| **v != 0.0).count(),
                    1,
                    "group {grp}"
                );
            }
            let loss = |x: &[f32]| dot(&pool::cpu::max_pool(x, k).0, &r);
            finite_difference_check("max_pool", &x, &analytic, loss, 1e-3, 1e-3, 1e-3, 200);
            // Determinism: bit-identical on a second run.
            assert_eq!(
                bits(&run_max_pool_backward(&r, &arg, k, variant)),
                bits(&analytic)
            );
        }
    }
}

#[test]
fn max_pool_rejects_bad_shapes() {
    let g = gpu();
    let t = g.upload_f32("x", &[0.0; 24], &[1, 2, 12]).unwrap();
    let mut s = Stream::new(g);
    let err = pool::max_pool(&mut s, &t, 5).unwrap_err().to_string();
    assert!(err.contains("nsample = 5"), "{err}");
    assert!(pool::max_pool(&mut s, &t, 0).is_err());
    assert!(pool::max_pool_with(&mut s, &t, 6, pool::PoolVariant::Vec4).is_err());
    assert!(pool::max_pool_with(&mut s, &t, 4, pool::PoolVariant::Vec4).is_ok());
    let flat = g.upload_f32("x", &[0.0; 24], &[2, 12]).unwrap();
    assert!(pool::max_pool(&mut s, &flat, 4).is_err());
    let ints = g.upload_u32("x", &[0; 24], &[1, 2, 12]).unwrap();
    assert!(pool::max_pool(&mut s, &ints, 4).is_err());
    let grad = g.upload_f32("g", &[0.0; 6], &[1, 2, 3]).unwrap();
    let arg = g.zeros("a", &[1, 3, 2], DType::U32).unwrap();
    assert!(pool::max_pool_backward(&mut s, &grad, &arg, 4).is_err());
    let arg = g.zeros("a", &[1, 2, 3], DType::F32).unwrap();
    assert!(pool::max_pool_backward(&mut s, &grad, &arg, 4).is_err());
    let arg = g.zeros("a", &[1, 2, 3], DType::U32).unwrap();
    assert!(pool::max_pool_backward(&mut s, &grad, &arg, 0).is_err());
    assert!(pool::max_pool_backward(&mut s, &grad, &arg, 4).is_ok());
    assert!(pool::max_pool_backward_with(
        &mut s,
        &grad,
        &arg,
        3,
        pool::PoolBackwardVariant::PerGroupVec4
    )
    .is_err());
    s.submit().unwrap();
}

/// three_nn with every variant the shape allows; asserts they agree bit for bit.
fn run_three_nn(fine: &[f32], coarse: &[f32], b: usize) -> (Vec<u32>, Vec<f32>) {
    use interpolate::ThreeNnVariant::*;
    let g = gpu();
    let m = coarse.len() / (3 * b);
    let f = g
        .upload_f32("fine", fine, &[b, fine.len() / (3 * b), 3])
        .unwrap();
    let c = g.upload_f32("coarse", coarse, &[b, m, 3]).unwrap();
    let mut results = Vec::new();
    for variant in [Simple, Blocked, BlockedVec4] {
        if variant == BlockedVec4 && !m.is_multiple_of(4) {
            continue;
        }
        let mut s = Stream::new(g);
        let (idx, w) = interpolate::three_nn_with(&mut s, &f, &c, variant).unwrap();
        s.submit().unwrap();
        assert_eq!(idx.shape, f.shape);
        results.push((variant, read_u32(&idx), read_f32(&w)));
    }
    let (_, idx, w) = results.pop().unwrap();
    for (variant, i, ws) in results {
        assert_eq!(i, idx, "{variant:?} indices");
        assert_eq!(bits(&ws), bits(&w), "{variant:?} weights");
    }
    (idx, w)
}

#[test]
fn three_nn_matches_cpu_twin() {
    for &(b, n, m) in &[(2, 300, 40), (1, 65, 3), (3, 17, 130), (2, 6, 8)] {
        let mut rng = Rng::new(n as u64);
        let fine = rng.vec(b * n * 3, -1.0, 1.0);
        let coarse = rng.vec(b * m * 3, -1.0, 1.0);
        let (want_idx, want_w) = interpolate::cpu::three_nn(&fine, &coarse, b, n, m);
        let (idx, w) = run_three_nn(&fine, &coarse, b);
        assert_eq!(idx, want_idx, "B={b} N={n} M={m}");
        assert_close("three_nn weights", &w, &want_w, 1e-5, 1e-6);
        for (t, ws) in w.chunks_exact(3).enumerate() {
            assert!(
                (ws.iter().sum::<f32>() - 1.0).abs() < 1e-5,
                "weights of {t} sum to {ws:?}"
            );
            assert!(ws[0] >= ws[1] && ws[1] >= ws[2], "nearest first: {ws:?}");
        }
        // The nearest really is the nearest (brute force on the CPU).
        for bi in 0..b {
            for p in 0..n {
                let f = &fine[3 * (bi * n + p)..][..3];
                let d = |j: usize| {
                    let q = &coarse[3 * (bi * m + j)..][..3];
                    (0..3).map(|a| (q[a] - f[a]) * (q[a] - f[a])).sum::<f32>()
                };
                let best = (0..m)
                    .min_by(|&x, &y| d(x).partial_cmp(&d(y)).unwrap())
                    .unwrap();
                assert_eq!(idx[3 * (bi * n + p)] as usize, best);
            }
        }
    }
}

#[test]
fn three_nn_with_one_or_two_coarse_points() {
    let fine = [0.0f32, 0.0, 0.0, 1.0, 2.0, 3.0, -0.5, 0.25, 0.0];
    // M = 1: every fine point takes that point, weights [1, 0, 0].
    let (idx, w) = run_three_nn(&fine, &[0.3, 0.1, -0.2], 1);
    assert_eq!(idx, vec![0; 9]);
    assert_eq!(w, vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
    // M = 2: third slot index 0, weight 0; the two real weights ~ 1/d^2.
    let coarse = [1.0f32, 0.0, 0.0, 0.0, 2.0, 0.0];
    let (idx, w) = run_three_nn(&fine, &coarse, 1);
    let (want_idx, want_w) = interpolate::cpu::three_nn(&fine, &coarse, 1, 3, 2);
    assert_eq!(idx, want_idx);
    assert_close("M = 2", &w, &want_w, 1e-5, 1e-6);
    // Point 0 at the origin: d^2 = 1 and 4 -> weights 0.8, 0.2.
    assert_eq!(&idx[..3], &[0, 1, 0]);
    assert_close("origin", &w[..3], &[0.8, 0.2, 0.0], 1e-6, 1e-6);
    for t in 0..3 {
        assert_eq!(w[3 * t + 2], 0.0);
    }
}

#[test]
fn three_nn_ties_prefer_earlier_index_and_coincident_points_dominate() {
    // Fine point at the origin; coarse 1, 2, 4 at distance 1, coarse 0 and 3 farther.
    let coarse = [
        2.0f32, 0.0, 0.0, // 0: d^2 = 4
        0.0, 1.0, 0.0, // 1: d^2 = 1
        -1.0, 0.0, 0.0, // 2: d^2 = 1
        0.0, 0.0, 3.0, // 3: d^2 = 9
        0.0, 0.0, 1.0, // 4: d^2 = 1
        0.0, -1.0, 0.0, // 5: d^2 = 1
        0.0, 1.0, 0.0, // 6: duplicate of 1
    ];
    // Second fine point coincides with coarse 3.
    let fine = [0.0f32, 0.0, 0.0, 0.0, 0.0, 3.0];
    let (idx, w) = run_three_nn(&fine, &coarse, 1);
    assert_eq!(&idx[..3], &[1, 2, 4]);
    assert_close("ties", &w[..3], &[1.0 / 3.0; 3], 1e-6, 1e-6);
    assert_eq!(idx[3], 3);
    assert!(
        w[3] > 1.0 - 1e-6 && w[4] < 1e-6 && w[5] < 1e-6,
        "{:?}",
        &w[3..]
    );
    let (want_idx, want_w) = interpolate::cpu::three_nn(&fine, &coarse, 1, 2, 7);
    assert_eq!(idx, want_idx);
    assert_close("ties vs twin", &w, &want_w, 1e-5, 1e-6);
}

/// Random features `[B, C, M]`, and neighbours from three_nn of random clouds.
struct InterpCase {
    b: usize,
    c: usize,
    m: usize,
    n: usize,
    features: Vec<f32>,
    idx: Vec<u32>,
    weight: Vec<f32>,
}

fn interp_case(b: usize, c: usize, m: usize, n: usize, seed: u64) -> InterpCase {
    let mut rng = Rng::new(seed);
    let fine = rng.vec(b * n * 3, -1.0, 1.0);
    let coarse = rng.vec(b * m * 3, -1.0, 1.0);
    let (idx, weight) = interpolate::cpu::three_nn(&fine, &coarse, b, n, m);
    InterpCase {
        b,
        c,
        m,
        n,
        features: rng.vec(b * c * m, -2.0, 2.0),
        idx,
        weight,
    }
}

impl InterpCase {
    fn upload(&self) -> (Tensor, Tensor, Tensor) {
        let g = gpu();
        (
            g.upload_f32("features", &self.features, &[self.b, self.c, self.m])
                .unwrap(),
            g.upload_u32("idx", &self.idx, &[self.b, self.n, 3])
                .unwrap(),
            g.upload_f32("weight", &self.weight, &[self.b, self.n, 3])
                .unwrap(),
        )
    }
}

#[test]
fn interpolate_matches_cpu_twin_and_writes_only_its_channels() {
    let g = gpu();
    for &(b, c, m, n) in &[
        (2, 6, 20, 150),
        (1, 1, 1, 10),
        (3, 9, 2, 70),
        (2, 20, 7, 36),
        (1, 8, 1, 12),
    ] {
        let case = interp_case(b, c, m, n, (b * c + m) as u64);
        let want = interpolate::cpu::interpolate(&case.features, &case.idx, &case.weight, b, c, m);
        let (f, i, w) = case.upload();
        let mut s = Stream::new(g);
        let out = interpolate::interpolate_new(&mut s, &f, &i, &w).unwrap();
        s.submit().unwrap();
        assert_eq!(out.shape, vec![b, c, n]);
        assert_close("interpolate", &read_f32(&out), &want, 1e-5, 1e-6);

        for variant in interp_variants(c, n) {
            // Into channels 2..2+c of a [B, c+5, N] tensor pre-filled with a sentinel.
            let (offset, ctot) = (2, c + 5);
            let wide = g
                .upload_f32("wide", &vec![7.5; b * ctot * n], &[b, ctot, n])
                .unwrap();
            let mut s = Stream::new(g);
            let write = interpolate::Store::Write;
            interpolate::interpolate_with(&mut s, &f, (&i, &w), &wide, offset, write, variant)
                .unwrap();
            s.submit().unwrap();
            let got = read_f32(&wide);
            for bi in 0..b {
                for ch in 0..ctot {
                    let row = &got[(bi * ctot + ch) * n..][..n];
                    if (offset..offset + c).contains(&ch) {
                        let want_row = &want[(bi * c + ch - offset) * n..][..n];
                        assert_close("interpolate slice", row, want_row, 1e-5, 1e-6);
                    } else {
                        assert!(
                            row.iter().all(|&v| v == 7.5),
                            "{variant:?}: channel {ch} of batch {bi} was touched"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn interpolate_accumulate_matches_cpu_twin() {
    let g = gpu();
    // Both variants (C and N multiples of 4), the Simple one alone, M = 1 (FP3).
    for &(b, c, m, n) in &[(2, 8, 20, 152), (3, 5, 7, 70), (2, 12, 1, 36)] {
        let case = interp_case(b, c, m, n, (7 * b + c + m) as u64);
        let (f, i, w) = case.upload();
        let base = Rng::new(n as u64).vec(b * c * n, -3.0, 3.0);
        for relu in [false, true] {
            let mut want = base.clone();
            interpolate::cpu::interpolate_accumulate(
                &mut want,
                &case.features,
                &case.idx,
                &case.weight,
                b,
                m,
                relu,
            );
            if relu {
                // The clamp is exercised on both sides.
                assert!(want.contains(&0.0) && want.iter().any(|&v| v > 0.0));
            }
            for variant in interp_variants(c, n) {
                let out = g.upload_f32("out", &base, &[b, c, n]).unwrap();
                let mut s = Stream::new(g);
                let store = interpolate::Store::Accumulate { relu };
                interpolate::interpolate_with(&mut s, &f, (&i, &w), &out, 0, store, variant)
                    .unwrap();
                s.submit().unwrap();
                let name = format!("accumulate {variant:?} relu {relu} {b}x{c}x{n} from {m}");
                assert_close(&name, &read_f32(&out), &want, 1e-5, 1e-6);
            }
        }
    }
}

fn interp_variants(c: usize, n: usize) -> Vec<interpolate::InterpolateVariant> {
    let mut v = vec![interpolate::InterpolateVariant::Simple];
    if c.is_multiple_of(4) && n.is_multiple_of(4) {
        v.push(interpolate::InterpolateVariant::Blocked);
    }
    v
}

#[test]
fn interpolate_rejects_bad_shapes() {
    let g = gpu();
    let case = interp_case(2, 3, 5, 8, 3);
    let (f, i, w) = case.upload();
    let mut s = Stream::new(g);
    let out = g.zeros("out", &[2, 6, 8], DType::F32).unwrap();
    assert!(interpolate::interpolate(&mut s, &f, &i, &w, &out, 3).is_ok());
    let err = interpolate::interpolate(&mut s, &f, &i, &w, &out, 4)
        .unwrap_err()
        .to_string();
    assert!(err.contains("channels 4..7"), "{err}");
    let short = g.zeros("out", &[2, 6, 7], DType::F32).unwrap();
    assert!(interpolate::interpolate(&mut s, &f, &i, &w, &short, 0).is_err());
    // Aliasing: features [2, 3, 8] and out [2, 3, 8] on one buffer.
    let square = interp_case(2, 3, 8, 8, 4);
    let (sf, si, sw) = square.upload();
    let err = interpolate::interpolate(&mut s, &sf, &si, &sw, &sf.clone(), 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("alias"), "{err}");
    // idx/weight swapped, wrong batch, wrong last dimension.
    assert!(interpolate::interpolate_new(&mut s, &f, &w, &i).is_err());
    let i1 = g.zeros("idx", &[1, 8, 3], DType::U32).unwrap();
    assert!(interpolate::interpolate_new(&mut s, &f, &i1, &w).is_err());
    let w4 = g.zeros("w", &[2, 8, 4], DType::F32).unwrap();
    assert!(interpolate::interpolate_new(&mut s, &f, &i, &w4).is_err());
    // three_nn: batch mismatch, not xyz, empty coarse level.
    let fine = g.zeros("fine", &[2, 8, 3], DType::F32).unwrap();
    let coarse = g.zeros("coarse", &[1, 4, 3], DType::F32).unwrap();
    assert!(interpolate::three_nn(&mut s, &fine, &coarse)
        .unwrap_err()
        .to_string()
        .contains("batch"));
    let coarse4 = g.zeros("coarse", &[2, 4, 4], DType::F32).unwrap();
    assert!(interpolate::three_nn(&mut s, &fine, &coarse4).is_err());
    let empty = g.zeros("coarse", &[2, 0, 3], DType::F32).unwrap();
    assert!(interpolate::three_nn(&mut s, &fine, &empty).is_err());
    let coarse5 = g.zeros("coarse", &[2, 5, 3], DType::F32).unwrap();
    let vec4 = interpolate::ThreeNnVariant::BlockedVec4;
    assert!(interpolate::three_nn_with(&mut s, &fine, &coarse5, vec4).is_err());
    assert!(interpolate::three_nn(&mut s, &fine, &coarse5).is_ok());
    // Blocked needs C % 4 == 0 and N % 4 == 0 (here C = 3).
    let blocked = interpolate::InterpolateVariant::Blocked;
    let write = interpolate::Store::Write;
    assert!(interpolate::interpolate_with(&mut s, &f, (&i, &w), &out, 0, write, blocked).is_err());
    s.submit().unwrap();
}

fn run_dropout(x: &Tensor, rate: f32, seed: u32, backward: bool) -> Vec<f32> {
    let mut s = Stream::new(gpu());
    let y = if backward {
        dropout::dropout_backward(&mut s, x, rate, seed).unwrap()
    } else {
        dropout::dropout(&mut s, x, rate, seed).unwrap()
    };
    s.submit().unwrap();
    assert_eq!(y.shape, x.shape);
    read_f32(&y)
}

#[test]
fn dropout_mask_matches_cpu_twin_bit_for_bit() {
    let g = gpu();
    let x = Rng::new(5).vec(4 * 3 * 1001, -3.0, 3.0);
    let t = g.upload_f32("x", &x, &[4, 3, 1001]).unwrap();
    for &(rate, seed) in &[(0.5f32, 0u32), (0.1, 7), (0.9, 0xdead_beef), (0.0, 3)] {
        let want = dropout::cpu::dropout(&x, rate, seed);
        assert_eq!(
            bits(&run_dropout(&t, rate, seed, false)),
            bits(&want),
            "rate {rate} seed {seed}"
        );
        assert_eq!(
            bits(&run_dropout(&t, rate, seed, true)),
            bits(&want),
            "backward, rate {rate}"
        );
    }
    assert_eq!(run_dropout(&t, 0.0, 9, false), x, "rate 0 is the identity");
    // An odd length takes the scalar kernel.
    let odd = g.upload_f32("x", &x[..1001], &[7, 143]).unwrap();
    assert_eq!(
        bits(&run_dropout(&odd, 0.4, 5, false)),
        bits(&dropout::cpu::dropout(&x[..1001], 0.4, 5))
    );
}

#[test]
fn dropout_keep_fraction_and_seeds() {
    let g = gpu();
    let len = 1 << 20;
    let ones = g.upload_f32("ones", &vec![1.0; len], &[len]).unwrap();
    let empty = g.zeros("empty", &[0, 4], DType::F32).unwrap();
    assert!(run_dropout(&empty, 0.5, 1, false).is_empty());
    for &rate in &[0.5f32, 0.2] {
        let y = run_dropout(&ones, rate, 42, false);
        let kept = y.iter().filter(|&&v| v != 0.0).count() as f64 / len as f64;
        assert!(
            (kept - (1.0 - rate as f64)).abs() < 0.003,
            "rate {rate}: kept {kept}"
        );
        let scale = 1.0 / (1.0 - rate);
        assert!(y.iter().all(|&v| v == 0.0 || (v - scale).abs() < 1e-6));
        // Same seed, same mask; another seed, another mask (about rate*(1-rate)*2 differ).
        assert_eq!(bits(&run_dropout(&ones, rate, 42, false)), bits(&y));
        let other = run_dropout(&ones, rate, 43, false);
        let differ = y
            .iter()
            .zip(&other)
            .filter(|(a, b)| (**a == 0.0) != (**b == 0.0))
            .count() as f64
            / len as f64;
        let expect = 2.0 * rate as f64 * (1.0 - rate as f64);
        assert!(
            (differ - expect).abs() < 0.005,
            "seed 42 vs 43 differ in {differ}, expected {expect}"
        );
    }
}

#[test]
fn dropout_backward_finite_differences() {
    let g = gpu();
    let (rate, seed) = (0.3, 1234);
    let x = Rng::new(8).vec(2 * 5 * 40, -1.0, 1.0);
    let r = Rng::new(9).vec(x.len(), -1.0, 1.0);
    let rt = g.upload_f32("r", &r, &[2, 5, 40]).unwrap();
    let analytic = run_dropout(&rt, rate, seed, true);
    let loss = |x: &[f32]| dot(&dropout::cpu::dropout(x, rate, seed), &r);
    finite_difference_check("dropout", &x, &analytic, loss, 1e-2, 1e-4, 1e-3, 100);
    assert_eq!(
        bits(&run_dropout(&rt, rate, seed, true)),
        bits(&analytic),
        "deterministic"
    );
}

#[test]
fn dropout_rejects_bad_rates() {
    let g = gpu();
    let t = g.upload_f32("x", &[1.0; 8], &[2, 4]).unwrap();
    let mut s = Stream::new(g);
    for rate in [1.0f32, 1.5, -0.1, f32::NAN] {
        let err = dropout::dropout(&mut s, &t, rate, 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("[0, 1)"), "{err}");
        assert!(dropout::dropout_backward(&mut s, &t, rate, 0).is_err());
    }
    let ints = g.upload_u32("i", &[1; 8], &[2, 4]).unwrap();
    assert!(dropout::dropout(&mut s, &ints, 0.5, 0).is_err());
}

fn run_interpolate_backward(
    grad: &Tensor,
    offset: usize,
    case: &InterpCase,
    i: &Tensor,
    w: &Tensor,
) -> Vec<f32> {
    let mut s = Stream::new(gpu());
    let gf = interpolate::interpolate_backward(&mut s, grad, offset, case.c, i, w, case.m).unwrap();
    s.submit().unwrap();
    assert_eq!(gf.shape, vec![case.b, case.c, case.m]);
    read_f32(&gf)
}

#[test]
fn interpolate_backward_matches_twin_finite_differences_and_is_deterministic() {
    let g = gpu();
    for &(b, c, m, n, offset, ctot) in &[
        (2, 5, 12, 60, 3, 10),
        (1, 3, 1, 20, 0, 3),
        (2, 2, 2, 9, 1, 4),
    ] {
        let case = interp_case(b, c, m, n, (m * n) as u64);
        let (_, i, w) = case.upload();
        let r = Rng::new(77).vec(b * ctot * n, -1.0, 1.0);
        let rt = g.upload_f32("r", &r, &[b, ctot, n]).unwrap();
        let analytic = run_interpolate_backward(&rt, offset, &case, &i, &w);
        let want =
            interpolate::cpu::interpolate_backward(&r, offset, c, &case.idx, &case.weight, b, m);
        assert_close("interpolate_backward", &analytic, &want, 1e-5, 1e-5);
        // L = sum(out[:, offset..offset+c] * R[:, offset..offset+c]).
        let loss = |f: &[f32]| {
            let out = interpolate::cpu::interpolate(f, &case.idx, &case.weight, b, c, m);
            (0..b)
                .map(|bi| {
                    dot(
                        &out[bi * c * n..][..c * n],
                        &r[(bi * ctot + offset) * n..][..c * n],
                    )
                })
                .sum::<f64>()
        };
        finite_difference_check(
            "interpolate",
            &case.features,
            &analytic,
            loss,
            1e-2,
            1e-4,
            1e-3,
            60,
        );
        for _ in 0..2 {
            let again = run_interpolate_backward(&rt, offset, &case, &i, &w);
            assert_eq!(bits(&again), bits(&analytic), "bit-identical rerun");
        }
    }
}

#[test]
fn out_of_range_indices_contribute_nothing() {
    let g = gpu();
    let (b, c, m, n) = (1, 4, 4, 4);
    let features: Vec<f32> = (0..b * c * m).map(|v| v as f32 + 1.0).collect();
    let idx = [0u32, 9, 3, 4, 1, 1, 2, 2, 100, 3, 2, 1];
    let weight = [
        0.5f32, 0.25, 0.25, 1.0, 0.5, 0.5, 0.1, 0.2, 0.7, 0.2, 0.3, 0.5,
    ];
    let want = interpolate::cpu::interpolate(&features, &idx, &weight, b, c, m);
    assert_eq!(
        want[..3],
        [
            0.5 * 1.0 + 0.25 * 4.0,
            0.5 * 2.0 + 0.5 * 2.0,
            0.1 * 3.0 + 0.2 * 3.0
        ]
    );
    let f = g.upload_f32("f", &features, &[b, c, m]).unwrap();
    let i = g.upload_u32("i", &idx, &[b, n, 3]).unwrap();
    let w = g.upload_f32("w", &weight, &[b, n, 3]).unwrap();
    for variant in interp_variants(c, n) {
        let out = g.zeros("out", &[b, c, n], DType::F32).unwrap();
        let mut s = Stream::new(g);
        interpolate::interpolate_with(
            &mut s,
            &f,
            (&i, &w),
            &out,
            0,
            interpolate::Store::Write,
            variant,
        )
        .unwrap();
        s.submit().unwrap();
        assert_close(
            &format!("forward {variant:?}"),
            &read_f32(&out),
            &want,
            1e-6,
            1e-6,
        );
    }
    let grad: Vec<f32> = (0..b * c * n).map(|v| v as f32 * 0.5 - 2.0).collect();
    let gt = g.upload_f32("g", &grad, &[b, c, n]).unwrap();
    let mut s = Stream::new(g);
    let gf = interpolate::interpolate_backward(&mut s, &gt, 0, c, &i, &w, m).unwrap();
    s.submit().unwrap();
    let want_grad = interpolate::cpu::interpolate_backward(&grad, 0, c, &idx, &weight, b, m);
    assert_close("backward", &read_f32(&gf), &want_grad, 1e-6, 1e-6);
}

#[test]
fn interpolate_backward_rejects_bad_shapes() {
    let g = gpu();
    let case = interp_case(2, 3, 5, 8, 6);
    let (_, i, w) = case.upload();
    let grad = g.zeros("grad", &[2, 6, 8], DType::F32).unwrap();
    let mut s = Stream::new(g);
    assert!(interpolate::interpolate_backward(&mut s, &grad, 3, 3, &i, &w, 5).is_ok());
    assert!(interpolate::interpolate_backward(&mut s, &grad, 4, 3, &i, &w, 5).is_err());
    assert!(interpolate::interpolate_backward(&mut s, &grad, 0, 0, &i, &w, 5).is_err());
    assert!(interpolate::interpolate_backward(&mut s, &grad, 0, 3, &i, &w, 0).is_err());
    let short = g.zeros("grad", &[2, 6, 7], DType::F32).unwrap();
    assert!(interpolate::interpolate_backward(&mut s, &short, 0, 3, &i, &w, 5).is_err());
    assert!(interpolate::interpolate_backward(&mut s, &grad, 0, 3, &w, &i, 5).is_err());
    s.submit().unwrap();
}

/// On a software adapter the blocked 3-NN kernels refuse coarse clouds past
/// the loop budget (17 iterations per coarse point), and the default falls
/// back to one fine point per invocation, which matches the CPU twin.
#[test]
fn three_nn_past_the_blocked_loop_budget_falls_back_to_the_simple_kernel() {
    use interpolate::ThreeNnVariant::*;
    let g = gpu();
    if common::loop_budget_or_skip("software loop budget").is_none() {
        return;
    }
    let (n, m) = (40, 3600);
    let fine = distinct(n * 3, 3);
    let coarse = distinct(m * 3, 4);
    let f = g.upload_f32("fine", &fine, &[1, n, 3]).unwrap();
    let c = g.upload_f32("coarse", &coarse, &[1, m, 3]).unwrap();
    for variant in [Blocked, BlockedVec4] {
        let mut s = Stream::new(g);
        let err = interpolate::three_nn_with(&mut s, &f, &c, variant).unwrap_err();
        assert!(
            matches!(
                err,
                mechknow::Error::LoopBudget {
                    kernel: "three_nn",
                    ..
                }
            ),
            "{variant:?}: {err}"
        );
    }
    let mut s = Stream::new(g);
    let (idx, w) = interpolate::three_nn(&mut s, &f, &c).unwrap();
    s.submit().unwrap();
    let (want_idx, want_w) = interpolate::cpu::three_nn(&fine, &coarse, 1, n, m);
    assert_eq!(read_u32(&idx), want_idx);
    assert_eq!(bits(&read_f32(&w)), bits(&want_w));
}
