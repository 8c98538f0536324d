//! "Shared-MLP layer then max-pool": the fused forward and the sparse
//! backward against their CPU twins, the dense pair they replace, and finite
//! differences.

use crate::common::{
    assert_close, check_expected, expect_register_blocked, expected_variants,
    finite_difference_check, gpu, Expect, Rng,
};
use mechknow::gpu::{Stream, Tensor};
use mechknow::ops::pooled_linear::{self, cpu, PooledLayer, PooledVariant};
use mechknow::ops::{mlp, pool};

const REL: f32 = 1e-5;
const FLOOR: f32 = 0.1;
/// Sparse vs dense: two f32 summation orders of dW (each within REL of its f64 twin).
const REL_DENSE: f32 = 1e-4;

struct Case {
    b: usize,
    cin: usize,
    cout: usize,
    s: usize,
    k: usize,
    x: Vec<f32>,
    w: Vec<f32>,
    bias: Vec<f32>,
}

impl Case {
    fn new(seed: u64, b: usize, cin: usize, cout: usize, s: usize, k: usize) -> Case {
        let mut rng = Rng::new(seed);
        Case {
            b,
            cin,
            cout,
            s,
            k,
            x: rng.vec(b * cin * s * k, -1.0, 1.0),
            w: rng.vec(cout * cin, -0.5, 0.5),
            bias: rng.vec(cout, -0.2, 0.2),
        }
    }
}

/// GPU forward (layer + pool) and the gradients by `variant`: (y, pooled, argmax, dx, dw, db).
#[allow(clippy::type_complexity)]
fn run(
    c: &Case,
    grad: &[f32],
    relu: bool,
    need_dx: bool,
    variant: PooledVariant,
) -> (Vec<f32>, Vec<f32>, Vec<u32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    run_masking(c, grad, relu, (need_dx, None), variant)
}

/// [`run`], with dX masked as it is stored by `(dx_mask > 0)` when given.
#[allow(clippy::type_complexity)]
fn run_masking(
    c: &Case,
    grad: &[f32],
    relu: bool,
    (need_dx, dx_mask): (bool, Option<&[f32]>),
    variant: PooledVariant,
) -> (Vec<f32>, Vec<f32>, Vec<u32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let g = gpu();
    let x = g.upload_f32("x", &c.x, &[c.b, c.cin, c.s * c.k]).unwrap();
    let w = g.upload_f32("w", &c.w, &[c.cout, c.cin]).unwrap();
    let bias = g.upload_f32("b", &c.bias, &[c.cout]).unwrap();
    let dp = g.upload_f32("grad", grad, &[c.b, c.cout, c.s]).unwrap();
    let mut st = Stream::new(g);
    let y = mlp::Linear::new(&x, &w)
        .bias(&bias)
        .relu(relu)
        .forward(&mut st)
        .unwrap();
    let (pooled, argmax) = pool::max_pool(&mut st, &y, c.k).unwrap();
    let layer = PooledLayer {
        x: &x,
        w: &w,
        y: Some(&y),
        pooled: &pooled,
        argmax: &argmax,
        nsample: c.k,
        relu,
    };
    let grads = match dx_mask {
        Some(m) => {
            let m = g
                .upload_f32("dx_mask", m, &[c.b, c.cin, c.s * c.k])
                .unwrap();
            layer.backward(&mut st, &dp, mlp::Dx::Masked(&m, 1.0), Some(variant))
        }
        None => layer.backward(&mut st, &dp, mlp::Dx::plain_if(need_dx), Some(variant)),
    }
    .unwrap();
    st.submit().unwrap();
    let read = |t: &Tensor| g.read_f32(t).unwrap();
    (
        read(&y),
        read(&pooled),
        g.read_u32(&argmax).unwrap(),
        read(&grads.dx),
        read(&grads.dw),
        read(&grads.db),
    )
}

/// (B, Cin, Cout, S, K): SA1-, SA2- and SA3-like shapes, small; tails of the
/// 64-lane workgroups, several input-channel blocks (K * Cin > 4096), K = 4.
/// The vec4 dX kernel runs all but two: K = 256 (blocks of 2 channels) and
/// a W too large for one uniform block (300 x 64) take the scalar one.
const SHAPES: &[(usize, usize, usize, usize, usize)] = &[
    (2, 8, 12, 37, 8),
    (3, 16, 24, 5, 64),
    (2, 40, 20, 1, 256),
    (1, 3, 5, 70, 4),
    (2, 33, 9, 3, 128),
    (1, 64, 300, 2, 8),
];

#[test]
fn sparse_matches_cpu_twin_and_dense_pair() {
    let mut masked = 0;
    for (seed, &(b, cin, cout, s, k)) in SHAPES.iter().enumerate() {
        let c = Case::new(seed as u64 + 1, b, cin, cout, s, k);
        let grad = Rng::new(seed as u64 + 50).vec(b * cout * s, -1.0, 1.0);
        for (relu, need_dx) in [(true, true), (false, true), (true, false)] {
            let what = format!("B={b} {cin}->{cout} S={s} K={k} relu={relu} dx={need_dx}");
            // The twin takes the GPU's pooled output and arg-max (same in both variants).
            let mut first: Option<(Vec<f32>, Vec<f32>, Vec<f32>)> = None;
            for variant in variants(k) {
                let (_, pooled, argmax, dx, dw, db) = run(&c, &grad, relu, need_dx, variant);
                let (wdx, wdw, wdb) = cpu::pooled_linear_backward(
                    &c.x,
                    &c.w,
                    &pooled,
                    &argmax,
                    &grad,
                    cpu::PooledDims {
                        batch: b,
                        cin,
                        cout,
                        s,
                        k,
                    },
                    relu,
                );
                let what = format!("{variant:?} {what}");
                // Dense sums dW in another f32 order than the twin's f64.
                let rel = if variant == PooledVariant::Dense {
                    REL_DENSE
                } else {
                    REL
                };
                if need_dx {
                    assert_close(&format!("dx {what}"), &dx, &wdx, REL, FLOOR);
                }
                assert_close(&format!("dw {what}"), &dw, &wdw, rel, FLOOR);
                assert_close(&format!("db {what}"), &db, &wdb, rel, FLOOR);
                if relu {
                    masked += pooled.iter().filter(|&&v| v <= 0.0).count();
                }
                match &first {
                    None => first = Some((dx, dw, db)),
                    Some((sdx, sdw, sdb)) => {
                        if need_dx {
                            assert_close(
                                &format!("vs sparse dx {what}"),
                                &dx,
                                sdx,
                                REL_DENSE,
                                FLOOR,
                            );
                        }
                        assert_close(&format!("vs sparse dw {what}"), &dw, sdw, REL_DENSE, FLOOR);
                        assert_close(&format!("vs sparse db {what}"), &db, sdb, REL_DENSE, FLOOR);
                    }
                }
            }
        }
    }
    assert!(masked > 0, "the ReLU mask should matter somewhere");
}

/// GPU forward by `variant`: (pooled, argmax).
fn forward(c: &Case, relu: bool, variant: PooledVariant) -> (Vec<f32>, Vec<u32>) {
    let g = gpu();
    let x = g.upload_f32("x", &c.x, &[c.b, c.cin, c.s * c.k]).unwrap();
    let w = g.upload_f32("w", &c.w, &[c.cout, c.cin]).unwrap();
    let bias = g.upload_f32("b", &c.bias, &[c.cout]).unwrap();
    let mut st = Stream::new(g);
    let out = pooled_linear::PooledLinear::new(&x, &w, &bias)
        .relu(relu)
        .variant(variant)
        .forward(&mut st, c.k)
        .unwrap();
    assert_eq!(
        out.y.is_some(),
        variant == PooledVariant::Dense,
        "which variant keeps Y"
    );
    st.submit().unwrap();
    (
        g.read_f32(&out.pooled).unwrap(),
        g.read_u32(&out.argmax).unwrap(),
    )
}

/// Whether the fused forward runs this case: wherever the register-blocked
/// MLP kernels do (see `tests/common`), for shapes it takes.
fn fused_runs(c: &Case) -> bool {
    let runs = pooled_linear::fused_forward_supported(&Stream::new(gpu()), c.k, c.cin);
    if pooled_linear::sparse_shape(c.k) && c.cin <= 2048 {
        check_expected(
            "pooled_linear fused forward",
            &expect_register_blocked(),
            runs,
        )
    } else {
        assert!(!runs, "fused forward accepted K = {}, Cin = {}", c.k, c.cin);
        false
    }
}

#[test]
fn fused_forward_matches_cpu_twin_and_dense_pair() {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    // Plus several uniform blocks of W rows (Cout = 400 > 384 rows of K = 40).
    let shapes = SHAPES.iter().copied().chain([(1, 40, 400, 3, 4)]);
    let (mut near_ties, mut total) = (0, 0);
    for (seed, (b, cin, cout, s, k)) in shapes.enumerate() {
        let c = Case::new(seed as u64 + 200, b, cin, cout, s, k);
        for relu in [true, false] {
            let what = format!("B={b} {cin}->{cout} S={s} K={k} relu={relu}");
            let (pooled, argmax) = forward(&c, relu, PooledVariant::Dense);
            let (want, want_arg) = cpu::pooled_linear_forward(
                &c.x,
                &c.w,
                &c.bias,
                cpu::PooledDims {
                    batch: b,
                    cin,
                    cout,
                    s,
                    k,
                },
                relu,
            );
            assert_close(&format!("pooled {what}"), &pooled, &want, REL, FLOOR);
            // The twin sums without FMA: an arg-max may differ only where the
            // twin's own values at both indices tie within REL.
            let y = mlp::cpu::linear_forward(
                &c.x,
                &c.w,
                &c.bias,
                mlp::cpu::LinearDims {
                    batch: b,
                    cin,
                    cout,
                    p: s * k,
                },
                relu,
            );
            for (i, (&a, &wa)) in argmax.iter().zip(&want_arg).enumerate() {
                total += 1;
                if a != wa {
                    let (va, vw) = (y[i * k + a as usize], y[i * k + wa as usize]);
                    assert!(
                        (va - vw).abs() <= REL * vw.abs().max(FLOOR),
                        "argmax {what} at {i}: GPU {a} ({va}), twin {wa} ({vw})"
                    );
                    near_ties += 1;
                }
            }
            if fused_runs(&c) {
                let (fp, fa) = forward(&c, relu, PooledVariant::Sparse);
                // Same sums in the same order as the dense layer: identical bits.
                assert_eq!(bits(&fp), bits(&pooled), "fused pooled {what}");
                assert_eq!(fa, argmax, "fused argmax {what}");
            }
        }
    }
    assert!(
        near_ties * 100 <= total,
        "{near_ties} of {total} arg-max near-ties"
    );
}

#[test]
fn fused_forward_is_bit_identical_across_runs_and_checks_shapes() {
    let c = Case::new(91, 3, 16, 24, 9, 32);
    if fused_runs(&c) {
        let first = forward(&c, true, PooledVariant::Sparse);
        let second = forward(&c, true, PooledVariant::Sparse);
        assert_eq!(first.1, second.1);
        assert!(first
            .0
            .iter()
            .zip(&second.0)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
    }
    let g = gpu();
    let t = |shape: &[usize]| g.zeros("t", shape, mechknow::gpu::DType::F32).unwrap();
    let (x, w, bias) = (t(&[2, 8, 5 * 6]), t(&[6, 8]), t(&[6]));
    for (variant, k, want) in [
        (PooledVariant::Sparse, 6, "K = 6"),
        (PooledVariant::Dense, 7, "K = 7"),
        (PooledVariant::Sparse, 0, "K = 0"),
    ] {
        let mut st = Stream::new(g);
        match pooled_linear::PooledLinear::new(&x, &w, &bias)
            .relu(true)
            .variant(variant)
            .forward(&mut st, k)
        {
            Ok(_) => panic!("accepted K = {k} for {variant:?}"),
            Err(e) => assert!(e.to_string().contains(want), "{e}"),
        }
    }
    // A channel mismatch is the layer's error, named by either variant.
    let w7 = t(&[6, 7]);
    for variant in [PooledVariant::Sparse, PooledVariant::Dense] {
        let mut st = Stream::new(g);
        match pooled_linear::PooledLinear::new(&x, &w7, &bias)
            .relu(true)
            .variant(variant)
            .forward(&mut st, 5)
        {
            Ok(_) => panic!("accepted W [6, 7] for X with 8 channels"),
            Err(e) => assert!(e.to_string().contains("[6, 7]"), "{e}"),
        }
    }
}

/// Sparse then dense for every K the sparse kernels take, on every adapter
/// (their 16 KiB of workgroup memory is a limit `Gpu::new` demands).
fn variants(k: usize) -> Vec<PooledVariant> {
    let sparse = if pooled_linear::sparse_shape(k) {
        Expect::Runs
    } else {
        Expect::Lacks(format!("K = {k} is not a multiple of 4 in 4..=512"))
    };
    expected_variants(
        "pooled_linear",
        &[
            (PooledVariant::Sparse, sparse),
            (PooledVariant::Dense, Expect::Runs),
        ],
        |v| v == PooledVariant::Dense || pooled_linear::sparse_supported(&Stream::new(gpu()), k),
    )
}

/// f64 forward: L = sum over (b, o, s) of R * max_k act(W X + b).
fn loss(c: &Case, x: &[f32], w: &[f32], bias: &[f32], r: &[f32]) -> f64 {
    let cols = c.s * c.k;
    let mut total = 0.0;
    for b in 0..c.b {
        for o in 0..c.cout {
            for q in 0..c.s {
                let mut best = f64::NEG_INFINITY;
                for k in 0..c.k {
                    let mut z = bias[o] as f64;
                    for i in 0..c.cin {
                        z += w[o * c.cin + i] as f64
                            * x[(b * c.cin + i) * cols + q * c.k + k] as f64;
                    }
                    best = best.max(z.max(0.0));
                }
                total += best * r[(b * c.cout + o) * c.s + q] as f64;
            }
        }
    }
    total
}

#[test]
fn gradients_match_finite_differences() {
    const EPS: f32 = 1e-3;
    // A case whose pre-activations keep clear of the ReLU kink and whose pooled
    // maxima keep clear of the runner-up, so no step changes the arg-max.
    let cols = |c: &Case| c.s * c.k;
    let margin_ok = |c: &Case| {
        let z = mlp::cpu::linear_forward(
            &c.x,
            &c.w,
            &c.bias,
            mlp::cpu::LinearDims {
                batch: c.b,
                cin: c.cin,
                cout: c.cout,
                p: cols(c),
            },
            false,
        );
        if z.iter().any(|v| v.abs() < 4.0 * EPS * c.cin as f32) {
            return false;
        }
        z.chunks(c.k).all(|g| {
            let mut v: Vec<f32> = g.iter().map(|z| z.max(0.0)).collect();
            v.sort_by(|a, b| b.total_cmp(a));
            v[0] == 0.0 || v[0] - v[1] > 8.0 * EPS * c.cin as f32
        })
    };
    let c = (0..2000)
        .map(|seed| Case::new(900 + seed, 2, 3, 4, 3, 4))
        .find(margin_ok)
        .expect("a seed without near-ties");
    let r = Rng::new(5).vec(c.b * c.cout * c.s, -1.0, 1.0);
    let variant = variants(c.k)[0];
    let (_, pooled, _, dx, dw, db) = run(&c, &r, true, true, variant);
    assert!(pooled.contains(&0.0), "ReLU must mask something");
    assert!(pooled.iter().any(|&v| v > 0.0));
    finite_difference_check(
        "dx",
        &c.x,
        &dx,
        |x| loss(&c, x, &c.w, &c.bias, &r),
        EPS,
        1e-4,
        1e-3,
        72,
    );
    finite_difference_check(
        "dw",
        &c.w,
        &dw,
        |w| loss(&c, &c.x, w, &c.bias, &r),
        EPS,
        1e-4,
        1e-3,
        12,
    );
    finite_difference_check(
        "db",
        &c.bias,
        &db,
        |b| loss(&c, &c.x, &c.w, b, &r),
        EPS,
        1e-4,
        1e-3,
        4,
    );
}

#[test]
fn masked_dx_is_bit_identical_to_masking_afterwards() {
    // The vec4 dX kernel (with a channel tail), the scalar one (K = 256) and
    // the scalar one for a W past one uniform block, each variant.
    for (seed, (b, cin, cout, s, k)) in [
        (3, 16, 24, 5, 64),
        (2, 33, 9, 3, 128),
        (2, 40, 20, 1, 256),
        (1, 64, 300, 2, 8),
    ]
    .into_iter()
    .enumerate()
    {
        let c = Case::new(seed as u64 + 300, b, cin, cout, s, k);
        let grad = Rng::new(seed as u64 + 310).vec(b * cout * s, -1.0, 1.0);
        let mask = Rng::new(seed as u64 + 320).vec(b * cin * s * k, -1.0, 1.0);
        for variant in variants(k) {
            let what = format!("{variant:?} B={b} {cin}->{cout} S={s} K={k}");
            let plain = run(&c, &grad, true, true, variant);
            let masked = run_masking(&c, &grad, true, (true, Some(&mask)), variant);
            let want: Vec<u32> = plain
                .3
                .iter()
                .zip(&mask)
                .map(|(&d, &m)| if m > 0.0 { d } else { 0.0 }.to_bits())
                .collect();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&masked.3), want, "dx {what}");
            assert!(want.iter().any(|&v| v != 0), "dx {what} is all zero");
            assert_eq!(bits(&masked.4), bits(&plain.4), "dw {what}");
            assert_eq!(bits(&masked.5), bits(&plain.5), "db {what}");
        }
    }
    // A mask of the wrong shape is named.
    let g = gpu();
    let c = Case::new(330, 2, 8, 12, 3, 8);
    let x = g.upload_f32("x", &c.x, &[2, 8, 24]).unwrap();
    let w = g.upload_f32("w", &c.w, &[12, 8]).unwrap();
    let t = |shape: &[usize]| g.zeros("t", shape, mechknow::gpu::DType::F32).unwrap();
    let (y, p, dp) = (t(&[2, 12, 24]), t(&[2, 12, 3]), t(&[2, 12, 3]));
    let a = g
        .zeros("a", &[2, 12, 3], mechknow::gpu::DType::U32)
        .unwrap();
    let layer = PooledLayer {
        x: &x,
        w: &w,
        y: Some(&y),
        pooled: &p,
        argmax: &a,
        nsample: 8,
        relu: true,
    };
    for variant in [PooledVariant::Sparse, PooledVariant::Dense] {
        let mut st = Stream::new(g);
        let bad = t(&[2, 8, 23]);
        match layer.backward(&mut st, &dp, mlp::Dx::Masked(&bad, 1.0), Some(variant)) {
            Ok(_) => panic!("{variant:?} accepted a mask of the wrong shape"),
            Err(e) => assert!(e.to_string().contains("[2, 8, 23]"), "{e}"),
        }
    }
}

#[test]
fn results_are_bit_identical_across_runs() {
    let c = Case::new(77, 3, 16, 24, 9, 32);
    let grad = Rng::new(78).vec(c.b * c.cout * c.s, -1.0, 1.0);
    let variant = variants(c.k)[0];
    let first = run(&c, &grad, true, true, variant);
    let second = run(&c, &grad, true, true, variant);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&first.3), bits(&second.3), "dx");
    assert_eq!(bits(&first.4), bits(&second.4), "dw");
    assert_eq!(bits(&first.5), bits(&second.5), "db");
}

#[test]
fn bad_shapes_are_named() {
    let g = gpu();
    let t = |shape: &[usize]| g.zeros("t", shape, mechknow::gpu::DType::F32).unwrap();
    let u = |shape: &[usize]| g.zeros("a", shape, mechknow::gpu::DType::U32).unwrap();
    let (x, w, y) = (t(&[2, 8, 5 * 4]), t(&[6, 8]), t(&[2, 6, 5 * 4]));
    let (p, a, dp) = (t(&[2, 6, 5]), u(&[2, 6, 5]), t(&[2, 6, 5]));
    let err = |layer: PooledLayer, dp: &Tensor, variant| {
        let mut st = Stream::new(g);
        match layer.backward(&mut st, dp, mlp::Dx::Plain, Some(variant)) {
            Ok(_) => panic!("accepted a bad shape"),
            Err(e) => e.to_string(),
        }
    };
    let layer = |x, w, nsample| PooledLayer {
        x,
        w,
        y: Some(&y),
        pooled: &p,
        argmax: &a,
        nsample,
        relu: true,
    };
    let w7 = t(&[6, 7]);
    for variant in [PooledVariant::Sparse, PooledVariant::Dense] {
        // Shape errors come first, whatever the adapter supports.
        let e = err(layer(&x, &w7, 4), &dp, variant);
        assert!(e.contains("[6, 7]"), "{e}");
        let e = err(layer(&x, &w, 3), &dp, variant);
        assert!(e.contains("K = 3"), "{e}");
        let e = err(layer(&x, &w, 0), &dp, variant);
        assert!(e.contains("nsample"), "{e}");
        let e = err(layer(&x, &w, 4), &t(&[2, 6, 4]), variant);
        assert!(e.contains("[2, 6, 4]"), "{e}");
    }
    // K not a multiple of 4: only the dense variant.
    let (x6, y6) = (t(&[2, 8, 5 * 6]), t(&[2, 6, 5 * 6]));
    let l6 = PooledLayer {
        x: &x6,
        w: &w,
        y: Some(&y6),
        pooled: &p,
        argmax: &a,
        nsample: 6,
        relu: true,
    };
    let e = err(l6, &dp, PooledVariant::Sparse);
    assert!(e.contains("K % 4") || e.contains("subgroups"), "{e}");
}

#[test]
fn software_adapters_default_to_sparse() {
    let g = gpu();
    let st = Stream::new(g);
    let want = if g.info.class == mechknow::gpu::AdapterClass::Software {
        PooledVariant::Sparse
    } else {
        PooledVariant::Dense
    };
    assert_eq!(pooled_linear::default_variant(&st, 64), want);
    assert_eq!(pooled_linear::default_variant(&st, 6), PooledVariant::Dense);
}

/// The class ranges of a compacted stage (`ops::compact`): three ranges of
/// widths 4, 8 and 12 in one flat `[1, Cin, P]` tensor, against each range
/// run as a whole stage of its own (bit for bit: the same kernels with
/// offsets) and the CPU twin (dW and db summed over the ranges).
#[test]
fn group_ranges_match_whole_stages_and_the_twin() {
    use pooled_linear::GroupRange;
    let s0 = Stream::new(gpu());
    let runs =
        pooled_linear::compact_supported(&s0, 4, 24) && pooled_linear::sparse_supported(&s0, 12);
    // Skipped (printed) only where the adapter table says the register-blocked
    // kernels cannot run; a listed adapter that should run them fails here.
    if !check_expected(
        "pooled_linear group ranges",
        &expect_register_blocked(),
        runs,
    ) {
        return;
    }
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let (cin, cout) = (24, 40);
    let widths = [(3, 4), (2, 8), (5, 12)];
    let mut ranges = Vec::new();
    let (mut col, mut grp) = (0, 0);
    for (groups, k) in widths {
        ranges.push(GroupRange {
            col0: col,
            groups,
            nsample: k,
            g0: grp,
        });
        col += groups * k;
        grp += groups;
    }
    let (p, g) = (col, grp);
    let mut rng = Rng::new(77);
    let x = rng.vec(cin * p, -1.0, 1.0);
    let w = rng.vec(cout * cin, -0.5, 0.5);
    let bias = rng.vec(cout, -0.2, 0.2);
    let grad = rng.vec(cout * g, -1.0, 1.0);
    let mask = rng.vec(cin * p, -1.0, 1.0);
    let gpu = gpu();
    let up = |v: &[f32], shape: &[usize]| gpu.upload_f32("t", v, shape).unwrap();
    let (xt, wt, bt) = (
        up(&x, &[1, cin, p]),
        up(&w, &[cout, cin]),
        up(&bias, &[cout]),
    );
    let (gt, mt) = (up(&grad, &[1, cout, g]), up(&mask, &[1, cin, p]));
    // Columns [c0, c0 + n) of a [rows, total] matrix.
    let cols = |v: &[f32], rows: usize, total: usize, c0: usize, n: usize| -> Vec<f32> {
        (0..rows)
            .flat_map(|r| v[r * total + c0..r * total + c0 + n].to_vec())
            .collect()
    };
    for relu in [true, false] {
        for masked in [false, true] {
            let mut s = Stream::new(gpu);
            let (pooled, argmax) = pooled_linear::PooledLinear::new(&xt, &wt, &bt)
                .relu(relu)
                .forward_ranges(&mut s, &ranges, g)
                .unwrap();
            let layer = PooledLayer {
                x: &xt,
                w: &wt,
                y: None,
                pooled: &pooled,
                argmax: &argmax,
                nsample: 0,
                relu,
            };
            let m = masked.then_some(&mt);
            let grads = layer
                .backward_ranges(
                    &mut s,
                    &gt,
                    &ranges,
                    match m {
                        Some(m) => mlp::Dx::Masked(m, 1.0),
                        None => mlp::Dx::Plain,
                    },
                )
                .unwrap();
            s.submit().unwrap();
            let (pooled, argmax) = (
                gpu.read_f32(&pooled).unwrap(),
                gpu.read_u32(&argmax).unwrap(),
            );
            let dx = gpu.read_f32(&grads.dx).unwrap();
            let (dw, db) = (
                gpu.read_f32(&grads.dw).unwrap(),
                gpu.read_f32(&grads.db).unwrap(),
            );
            let (mut want_dw, mut want_db) = (vec![0f32; cout * cin], vec![0f32; cout]);
            for r in &ranges {
                let what = format!("range {r:?} relu={relu} masked={masked}");
                let n = r.groups * r.nsample;
                let sub = cols(&x, cin, p, r.col0, n);
                let sub_grad = cols(&grad, cout, g, r.g0, r.groups);
                // The range as a whole stage on the GPU.
                let mut s = Stream::new(gpu);
                let st = up(&sub, &[1, cin, n]);
                let f = pooled_linear::PooledLinear::new(&st, &wt, &bt)
                    .relu(relu)
                    .forward(&mut s, r.nsample)
                    .unwrap();
                let whole = PooledLayer {
                    x: &st,
                    w: &wt,
                    y: None,
                    pooled: &f.pooled,
                    argmax: &f.argmax,
                    nsample: r.nsample,
                    relu,
                };
                let sgt = up(&sub_grad, &[1, cout, r.groups]);
                let sub_mask = up(&cols(&mask, cin, p, r.col0, n), &[1, cin, n]);
                let wg = if masked {
                    whole.backward(
                        &mut s,
                        &sgt,
                        mlp::Dx::Masked(&sub_mask, 1.0),
                        Some(PooledVariant::Sparse),
                    )
                } else {
                    whole.backward(&mut s, &sgt, mlp::Dx::Plain, Some(PooledVariant::Sparse))
                }
                .unwrap();
                s.submit().unwrap();
                let wp = gpu.read_f32(&f.pooled).unwrap();
                assert_eq!(
                    bits(&cols(&pooled, cout, g, r.g0, r.groups)),
                    bits(&wp),
                    "pooled {what}"
                );
                let wa = gpu.read_u32(&f.argmax).unwrap();
                let got_a: Vec<u32> = (0..cout)
                    .flat_map(|o| argmax[o * g + r.g0..o * g + r.g0 + r.groups].to_vec())
                    .collect();
                assert_eq!(got_a, wa, "argmax {what}");
                let wdx = gpu.read_f32(&wg.dx).unwrap();
                assert_eq!(bits(&cols(&dx, cin, p, r.col0, n)), bits(&wdx), "dx {what}");
                // The twin's dW and db of this range, summed over the ranges.
                let (_, tdw, tdb) = cpu::pooled_linear_backward(
                    &sub,
                    &w,
                    &wp,
                    &wa,
                    &sub_grad,
                    cpu::PooledDims {
                        batch: 1,
                        cin,
                        cout,
                        s: r.groups,
                        k: r.nsample,
                    },
                    relu,
                );
                for (a, v) in want_dw.iter_mut().zip(tdw) {
                    *a += v;
                }
                for (a, v) in want_db.iter_mut().zip(tdb) {
                    *a += v;
                }
            }
            assert_close("ranges dw", &dw, &want_dw, REL_DENSE, FLOOR);
            assert_close("ranges db", &db, &want_db, REL_DENSE, FLOOR);
        }
    }
    // Ranges that do not tile the columns are an error naming them.
    let mut s = Stream::new(gpu);
    let bad = [GroupRange {
        col0: 4,
        groups: 1,
        nsample: 4,
        g0: 0,
    }];
    let e = pooled_linear::PooledLinear::new(&xt, &wt, &bt)
        .relu(true)
        .forward_ranges(&mut s, &bad, 1)
        .map(drop)
        .unwrap_err()
        .to_string();
    assert!(e.contains("group range"), "{e}");
}
