use crate::common::{
    assert_close, expect_register_blocked, expected_variants, finite_difference_check, gpu, Expect,
    Rng,
};
use mechknow::gpu::{DType, Stream, Tensor};
use mechknow::ops::dropout;
use mechknow::ops::mlp::{self, cpu, MlpVariant};

/// Both variants on lavapipe with 8-lane (or wider) subgroups, the tiled one
/// alone on GL; see `tests/common` for the adapter table.
fn variants() -> Vec<MlpVariant> {
    expected_variants(
        "mlp",
        &[
            (MlpVariant::Tiled, Expect::Runs),
            (MlpVariant::RegisterBlocked, expect_register_blocked()),
        ],
        |v| v == MlpVariant::Tiled || mlp::register_blocked_supported(gpu()),
    )
}

/// Relative tolerance 1e-5; the floor of 0.1 (absolute 1e-6) covers outputs
/// that cancel to near zero: f32 rounding of a sum is relative to the sum of
/// |terms| (~1 here), and fused or unfused multiply-adds differ by that much.
const REL: f32 = 1e-5;
const FLOOR: f32 = 0.1;

struct Layer {
    b: usize,
    cin: usize,
    cout: usize,
    p: usize,
    x: Vec<f32>,
    w: Vec<f32>,
    bias: Vec<f32>,
}

impl Layer {
    fn new(seed: u64, b: usize, cin: usize, cout: usize, p: usize) -> Layer {
        let mut rng = Rng::new(seed);
        Layer {
            b,
            cin,
            cout,
            p,
            x: rng.vec(b * cin * p, -1.0, 1.0),
            w: rng.vec(cout * cin, -1.0, 1.0),
            bias: rng.vec(cout, -0.5, 0.5),
        }
    }
    fn upload(&self) -> (Tensor, Tensor, Tensor) {
        let g = gpu();
        (
            g.upload_f32("x", &self.x, &[self.b, self.cin, self.p])
                .unwrap(),
            g.upload_f32("w", &self.w, &[self.cout, self.cin]).unwrap(),
            g.upload_f32("b", &self.bias, &[self.cout]).unwrap(),
        )
    }
    fn cpu_forward(&self, relu: bool) -> Vec<f32> {
        cpu::linear_forward(
            &self.x,
            &self.w,
            &self.bias,
            cpu::LinearDims {
                batch: self.b,
                cin: self.cin,
                cout: self.cout,
                p: self.p,
            },
            relu,
        )
    }
}

fn forward(l: &Layer, relu: bool, variant: MlpVariant) -> Vec<f32> {
    let (x, w, b) = l.upload();
    let mut s = Stream::new(gpu());
    let y = mlp::Linear::new(&x, &w)
        .bias(&b)
        .relu(relu)
        .variant(variant)
        .forward(&mut s)
        .unwrap();
    s.submit().unwrap();
    assert_eq!(y.shape, vec![l.b, l.cout, l.p]);
    gpu().read_f32(&y).unwrap()
}

/// GPU gradients `(dx, dw, db)` for upstream `dy` at the GPU forward output.
fn backward(
    l: &Layer,
    dy: &[f32],
    relu: bool,
    need_dx: bool,
    variant: MlpVariant,
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let g = gpu();
    let (x, w, b) = l.upload();
    let dyt = g.upload_f32("dy", dy, &[l.b, l.cout, l.p]).unwrap();
    let mut s = Stream::new(g);
    let y = mlp::Linear::new(&x, &w)
        .bias(&b)
        .relu(relu)
        .variant(variant)
        .forward(&mut s)
        .unwrap();
    let grads = mlp::Linear::new(&x, &w)
        .relu(relu)
        .variant(variant)
        .backward(&mut s, &y, &dyt, mlp::Dx::plain_if(need_dx))
        .unwrap();
    s.submit().unwrap();
    assert_eq!(grads.dw.shape, vec![l.cout, l.cin]);
    assert_eq!(grads.db.shape, vec![l.cout]);
    if need_dx {
        assert_eq!(grads.dx.shape, vec![l.b, l.cin, l.p]);
    }
    (
        g.read_f32(&y).unwrap(),
        g.read_f32(&grads.dx).unwrap(),
        g.read_f32(&grads.dw).unwrap(),
        g.read_f32(&grads.db).unwrap(),
    )
}

// (B, Cin, Cout, P): vec4 path; P % 4 != 0 with Cin and Cout off every block
// size; a fully connected layer (P = 1); Cout past one 64-channel invocation;
// W too large for one 64 KiB uniform block (3 dispatches); Cin > 2048 (the
// register-blocked variant falls back to tiles).
const SHAPES: &[(usize, usize, usize, usize)] = &[
    (2, 8, 16, 64),
    (2, 67, 21, 37),
    (3, 5, 5, 1),
    (1, 32, 72, 100),
    (1, 640, 50, 12),
    (1, 2100, 9, 4),
];

#[test]
fn forward_matches_cpu_twin() {
    for (seed, &(b, cin, cout, p)) in SHAPES.iter().enumerate() {
        let l = Layer::new(seed as u64 + 1, b, cin, cout, p);
        for relu in [false, true] {
            let want = l.cpu_forward(relu);
            for variant in variants() {
                let got = forward(&l, relu, variant);
                let what = format!("{variant:?} relu={relu} B={b} {cin}->{cout} P={p}");
                assert_close(&what, &got, &want, REL, FLOOR);
            }
        }
    }
}

#[test]
fn forward_without_bias_matches_the_twin_with_zero_bias() {
    for (seed, &(b, cin, cout, p)) in SHAPES.iter().enumerate().take(4) {
        let l = Layer::new(seed as u64 + 20, b, cin, cout, p);
        let zero = vec![0.0; cout];
        let want = cpu::linear_forward(
            &l.x,
            &l.w,
            &zero,
            cpu::LinearDims {
                batch: b,
                cin,
                cout,
                p,
            },
            false,
        );
        let (x, w, _) = l.upload();
        let mut s = Stream::new(gpu());
        let y = mlp::Linear::new(&x, &w).forward(&mut s).unwrap();
        s.submit().unwrap();
        assert_eq!(y.shape, vec![b, cout, p]);
        let got = gpu().read_f32(&y).unwrap();
        assert_close(
            &format!("B={b} {cin}->{cout} P={p}"),
            &got,
            &want,
            REL,
            FLOOR,
        );
        // Negative outputs stay (no activation).
        assert!(got.iter().any(|&v| v < 0.0));
    }
}

#[test]
fn forward_into_reuses_the_output() {
    let l = Layer::new(50, 2, 12, 20, 36);
    let want = l.cpu_forward(true);
    let g = gpu();
    let (x, w, b) = l.upload();
    for variant in variants() {
        let out = g.zeros("y", &[2, 20, 36], DType::F32).unwrap();
        let mut s = Stream::new(g);
        mlp::Linear::new(&x, &w)
            .bias(&b)
            .relu(true)
            .variant(variant)
            .forward_into(&mut s, &out)
            .unwrap();
        mlp::Linear::new(&x, &w)
            .bias(&b)
            .relu(true)
            .variant(variant)
            .forward_into(&mut s, &out)
            .unwrap();
        s.submit().unwrap();
        assert_close(
            &format!("{variant:?}"),
            &g.read_f32(&out).unwrap(),
            &want,
            REL,
            FLOOR,
        );
        let wrong = g.zeros("y", &[2, 20, 35], DType::F32).unwrap();
        let mut s = Stream::new(g);
        let e = mlp::Linear::new(&x, &w)
            .bias(&b)
            .relu(true)
            .variant(variant)
            .forward_into(&mut s, &wrong)
            .unwrap_err()
            .to_string();
        assert!(e.contains("[2, 20, 36]"), "{e}");
    }
}

#[test]
fn backward_matches_cpu_twin() {
    // vec4 path with ReLU, scalar path with ReLU, identity, first layer;
    // dW blocks of up to 64 x 64 channels with partial last blocks (130 rows:
    // 3 blocks of 48, 70 columns: 2 blocks of 40), on both paths.
    let cases = [
        (2, 12, 20, 36, true, true),
        (2, 67, 21, 37, true, true),
        (3, 9, 6, 16, false, true),
        (2, 4, 32, 24, true, false),
        (1, 70, 130, 24, true, true),
        (2, 70, 130, 13, true, false),
    ];
    for (seed, &(b, cin, cout, p, relu, need_dx)) in cases.iter().enumerate() {
        let l = Layer::new(100 + seed as u64, b, cin, cout, p);
        let dy = Rng::new(200 + seed as u64).vec(b * cout * p, -1.0, 1.0);
        for variant in variants() {
            let (y, dx, dw, db) = backward(&l, &dy, relu, need_dx, variant);
            // The twin takes the GPU's y so that both see the same ReLU mask.
            let (wdx, wdw, wdb) = cpu::linear_backward(
                &l.x,
                &l.w,
                &y,
                &dy,
                cpu::LinearDims {
                    batch: b,
                    cin,
                    cout,
                    p,
                },
                relu,
            );
            let what = format!("{variant:?} relu={relu} B={b} {cin}->{cout} P={p}");
            if need_dx {
                assert_close(&format!("dx {what}"), &dx, &wdx, REL, FLOOR);
            } else {
                assert_eq!(dx.len(), 1, "dx dummy");
            }
            assert_close(&format!("dw {what}"), &dw, &wdw, REL, FLOOR);
            assert_close(&format!("db {what}"), &db, &wdb, REL, FLOOR);
        }
    }
}

/// f64 forward for finite differences: L = sum(Y * R).
fn loss(x: &[f32], w: &[f32], bias: &[f32], r: &[f32], l: &Layer) -> f64 {
    let mut total = 0.0;
    for bi in 0..l.b {
        for o in 0..l.cout {
            for pi in 0..l.p {
                let mut z = bias[o] as f64;
                for i in 0..l.cin {
                    z += w[o * l.cin + i] as f64 * x[(bi * l.cin + i) * l.p + pi] as f64;
                }
                total += z.max(0.0) * r[(bi * l.cout + o) * l.p + pi] as f64;
            }
        }
    }
    total
}

#[test]
fn gradients_match_finite_differences() {
    const EPS: f32 = 1e-3;
    // First seed whose pre-activations all keep 2 * EPS from the ReLU kink, so
    // no finite-difference step (which moves each by at most EPS) crosses it.
    let l = (0..1000)
        .map(|seed| Layer::new(300 + seed, 2, 6, 5, 9))
        .find(|l| l.cpu_forward(false).iter().all(|z| z.abs() > 2.0 * EPS))
        .expect("a seed without near-kink pre-activations");
    let r = Rng::new(7).vec(l.b * l.cout * l.p, -1.0, 1.0);
    assert!(
        l.cpu_forward(false).iter().any(|&z| z < 0.0),
        "ReLU must mask something"
    );
    for variant in variants() {
        let (_, dx, dw, db) = backward(&l, &r, true, true, variant);
        let v = format!("{variant:?}");
        finite_difference_check(
            &format!("dx {v}"),
            &l.x,
            &dx,
            |x| loss(x, &l.w, &l.bias, &r, &l),
            EPS,
            1e-4,
            1e-3,
            40,
        );
        finite_difference_check(
            &format!("dw {v}"),
            &l.w,
            &dw,
            |w| loss(&l.x, w, &l.bias, &r, &l),
            EPS,
            1e-4,
            1e-3,
            30,
        );
        finite_difference_check(
            &format!("db {v}"),
            &l.bias,
            &db,
            |b| loss(&l.x, &l.w, b, &r, &l),
            EPS,
            1e-4,
            1e-3,
            5,
        );
    }
}

#[test]
fn results_are_bit_identical_across_runs() {
    // 8200 points: several split-K partial sums for dW.
    let (b, cin, cout, p) = (2, 12, 20, 4100);
    let l = Layer::new(400, b, cin, cout, p);
    let dy = Rng::new(401).vec(b * cout * p, -1.0, 1.0);
    for variant in variants() {
        let first = backward(&l, &dy, true, true, variant);
        let second = backward(&l, &dy, true, true, variant);
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        for (name, a, c) in [
            ("y", &first.0, &second.0),
            ("dx", &first.1, &second.1),
            ("dw", &first.2, &second.2),
            ("db", &first.3, &second.3),
        ] {
            assert!(
                bits(a) == bits(c),
                "{variant:?}: {name} differs between runs"
            );
        }
        // Long sums (4100 points per split): f32 vs the twin's f64, looser.
        let (wdx, wdw, wdb) = cpu::linear_backward(
            &l.x,
            &l.w,
            &first.0,
            &dy,
            cpu::LinearDims {
                batch: b,
                cin,
                cout,
                p,
            },
            true,
        );
        assert_close(&format!("dx {variant:?}"), &first.1, &wdx, REL, FLOOR);
        assert_close(&format!("dw {variant:?}"), &first.2, &wdw, 1e-4, 1.0);
        assert_close(&format!("db {variant:?}"), &first.3, &wdb, 1e-4, 1.0);
    }
}

/// Two layers `A: cin -> hidden (ReLU)`, `B: hidden -> cout`: B's dX stored
/// with A's ReLU mask, then A's backward on that ready dZ (relu = false), must
/// equal B's plain dX masked afterwards and A's backward masking on load,
/// bit for bit (both are the same select of the same sums).
#[test]
fn masked_dx_is_bit_identical_to_masking_afterwards() {
    let g = gpu();
    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
    // vec4 path (P % 4 == 0) and scalar path, channels off the block sizes.
    for (seed, &(b, cin, hidden, cout, p)) in
        [(2, 6, 20, 12, 36), (2, 5, 13, 9, 37)].iter().enumerate()
    {
        let a = Layer::new(600 + seed as u64, b, cin, hidden, p);
        let lb = Layer::new(700 + seed as u64, b, hidden, cout, p);
        let dy = Rng::new(800 + seed as u64).vec(b * cout * p, -1.0, 1.0);
        for variant in variants() {
            let what = format!("{variant:?} B={b} {cin}->{hidden}->{cout} P={p}");
            let (xa, wa, ba) = a.upload();
            let (_, wb, bb) = lb.upload();
            let dyt = g.upload_f32("dy", &dy, &[b, cout, p]).unwrap();
            let mut s = Stream::new(g);
            let ya = mlp::Linear::new(&xa, &wa)
                .bias(&ba)
                .relu(true)
                .variant(variant)
                .forward(&mut s)
                .unwrap();
            let yb = mlp::Linear::new(&ya, &wb)
                .bias(&bb)
                .variant(variant)
                .forward(&mut s)
                .unwrap();
            let plain_b = mlp::Linear::new(&ya, &wb)
                .variant(variant)
                .backward(&mut s, &yb, &dyt, mlp::Dx::Plain)
                .unwrap();
            let plain_a = mlp::Linear::new(&xa, &wa)
                .relu(true)
                .variant(variant)
                .backward(&mut s, &ya, &plain_b.dx, mlp::Dx::Plain)
                .unwrap();
            let masked_b = mlp::Linear::new(&ya, &wb)
                .variant(variant)
                .backward(&mut s, &yb, &dyt, mlp::Dx::Masked(&ya, 1.0))
                .unwrap();
            let ready_a = mlp::Linear::new(&xa, &wa)
                .variant(variant)
                .backward(&mut s, &ya, &masked_b.dx, mlp::Dx::Plain)
                .unwrap();
            s.submit().unwrap();
            let read = |t: &Tensor| g.read_f32(t).unwrap();
            let mask = read(&ya);
            assert!(
                mask.iter().any(|&v| v > 0.0) && mask.iter().any(|&v| v <= 0.0),
                "{what}: the ReLU must mask some but not all"
            );
            let want: Vec<f32> = read(&plain_b.dx)
                .iter()
                .zip(&mask)
                .map(|(&d, &m)| if m > 0.0 { d } else { 0.0 })
                .collect();
            assert!(
                bits(&read(&masked_b.dx)) == bits(&want),
                "{what}: masked dX"
            );
            for (name, x, y) in [
                ("B dW", &masked_b.dw, &plain_b.dw),
                ("B db", &masked_b.db, &plain_b.db),
                ("A dX", &ready_a.dx, &plain_a.dx),
                ("A dW", &ready_a.dw, &plain_a.dw),
                ("A db", &ready_a.db, &plain_a.db),
            ] {
                assert!(bits(&read(x)) == bits(&read(y)), "{what}: {name}");
            }
            // The mask must have dX's shape.
            let mut s = Stream::new(g);
            let e = mlp::Linear::new(&ya, &wb)
                .variant(variant)
                .backward(&mut s, &yb, &dyt, mlp::Dx::Masked(&yb, 1.0))
                .map(|_| ())
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("[{b}, {hidden}, {p}]")), "{e}");
        }
    }
}

/// The forward with dropout on its stores equals the layer followed by the
/// dropout kernel bit for bit (and the CPU twins within tolerance); rate 0
/// is the plain layer; a bad rate is an error.
#[test]
fn forward_dropout_is_bit_identical_to_forward_then_dropout() {
    let g = gpu();
    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
    for (seed, &(b, cin, cout, p)) in [(2, 8, 20, 36), (2, 7, 13, 37)].iter().enumerate() {
        let l = Layer::new(900 + seed as u64, b, cin, cout, p);
        let (x, w, bias) = l.upload();
        for variant in variants() {
            for (rate, dseed) in [(0.5, 3), (0.3, 11), (0.0, 5)] {
                let what = format!("{variant:?} rate={rate} B={b} {cin}->{cout} P={p}");
                let mut s = Stream::new(g);
                let fused = mlp::Linear::new(&x, &w)
                    .bias(&bias)
                    .relu(true)
                    .dropout(rate, dseed)
                    .variant(variant)
                    .forward(&mut s)
                    .unwrap();
                let y = mlp::Linear::new(&x, &w)
                    .bias(&bias)
                    .relu(true)
                    .variant(variant)
                    .forward(&mut s)
                    .unwrap();
                let two = dropout::dropout(&mut s, &y, rate, dseed).unwrap();
                s.submit().unwrap();
                let fused = g.read_f32(&fused).unwrap();
                assert!(bits(&fused) == bits(&g.read_f32(&two).unwrap()), "{what}");
                let want = dropout::cpu::dropout(&l.cpu_forward(true), rate, dseed);
                assert_close(&what, &fused, &want, REL, FLOOR);
                if rate > 0.0 {
                    let zeros = fused.iter().filter(|&&v| v == 0.0).count();
                    let relu_zeros = want.iter().filter(|&&v| v == 0.0).count();
                    assert!(zeros == relu_zeros && zeros < fused.len(), "{what}: mask");
                }
            }
            let mut s = Stream::new(g);
            let e = mlp::Linear::new(&x, &w)
                .bias(&bias)
                .relu(true)
                .dropout(1.0, 1)
                .variant(variant)
                .forward(&mut s)
                .map(|_| ())
                .unwrap_err()
                .to_string();
            assert!(e.contains("rate = 1"), "{e}");
        }
    }
}

/// `A: ReLU -> dropout -> B`. B's dX with the dropout scale and masked by the
/// dropout output, then A's backward on that ready dZ, must equal B's plain
/// dX through `dropout_backward` and A masking on load: bit for bit at rate
/// 0.5 (scale 2, exact), within rounding at rate 0.3.
#[test]
fn dropout_scale_on_dx_matches_dropout_backward() {
    let g = gpu();
    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
    let (b, cin, hidden, cout, p) = (2, 6, 24, 5, 40);
    let a = Layer::new(1000, b, cin, hidden, p);
    let lb = Layer::new(1001, b, hidden, cout, p);
    let dy = Rng::new(1002).vec(b * cout * p, -1.0, 1.0);
    for variant in variants() {
        for (rate, dseed) in [(0.5f32, 7u32), (0.3, 8)] {
            let what = format!("{variant:?} rate={rate}");
            let scale = dropout::mask_params("dropout", rate).unwrap().1;
            let (xa, wa, ba) = a.upload();
            let (_, wb, bb) = lb.upload();
            let dyt = g.upload_f32("dy", &dy, &[b, cout, p]).unwrap();
            let mut s = Stream::new(g);
            // Reference: separate kernels.
            let ya = mlp::Linear::new(&xa, &wa)
                .bias(&ba)
                .relu(true)
                .variant(variant)
                .forward(&mut s)
                .unwrap();
            let hd = dropout::dropout(&mut s, &ya, rate, dseed).unwrap();
            let yb = mlp::Linear::new(&hd, &wb)
                .bias(&bb)
                .variant(variant)
                .forward(&mut s)
                .unwrap();
            let gb = mlp::Linear::new(&hd, &wb)
                .variant(variant)
                .backward(&mut s, &yb, &dyt, mlp::Dx::Plain)
                .unwrap();
            let dh = dropout::dropout_backward(&mut s, &gb.dx, rate, dseed).unwrap();
            let ga = mlp::Linear::new(&xa, &wa)
                .relu(true)
                .variant(variant)
                .backward(&mut s, &ya, &dh, mlp::Dx::Plain)
                .unwrap();
            // Folded.
            let hd2 = mlp::Linear::new(&xa, &wa)
                .bias(&ba)
                .relu(true)
                .dropout(rate, dseed)
                .variant(variant)
                .forward(&mut s)
                .unwrap();
            let gb2 = mlp::Linear::new(&hd2, &wb)
                .variant(variant)
                .backward(&mut s, &yb, &dyt, mlp::Dx::Masked(&hd2, scale))
                .unwrap();
            let ga2 = mlp::Linear::new(&xa, &wa)
                .variant(variant)
                .backward(&mut s, &hd2, &gb2.dx, mlp::Dx::Plain)
                .unwrap();
            s.submit().unwrap();
            let read = |t: &Tensor| g.read_f32(t).unwrap();
            let alive = |v: Vec<f32>| v.iter().filter(|&&v| v > 0.0).count();
            let (kept, relu_kept) = (alive(read(&hd)), alive(read(&ya)));
            assert!(
                0 < kept && kept < relu_kept,
                "{what}: dropout must drop some of the ReLU's survivors"
            );
            // The reference applies A's ReLU derivative on load.
            let dz: Vec<f32> = read(&dh)
                .iter()
                .zip(read(&ya))
                .map(|(&d, y)| if y > 0.0 { d } else { 0.0 })
                .collect();
            let hidden_dz = g.upload_f32("dz", &dz, &[b, hidden, p]).unwrap();
            for (name, x, y) in [
                ("B dW", &gb2.dw, &gb.dw),
                ("B db", &gb2.db, &gb.db),
                ("hidden dZ", &gb2.dx, &hidden_dz),
                ("A dX", &ga2.dx, &ga.dx),
                ("A dW", &ga2.dw, &ga.dw),
                ("A db", &ga2.db, &ga.db),
            ] {
                let (x, y) = (read(x), read(y));
                if rate == 0.5 {
                    assert!(bits(&x) == bits(&y), "{what}: {name}");
                } else {
                    assert_close(&format!("{what}: {name}"), &x, &y, REL, FLOOR);
                }
            }
        }
    }
}

#[test]
fn bad_shapes_are_named() {
    let g = gpu();
    let x = g.upload_f32("x", &[0.5; 2 * 3 * 8], &[2, 3, 8]).unwrap();
    let w = g.upload_f32("w", &[0.5; 4 * 3], &[4, 3]).unwrap();
    let b = g.upload_f32("b", &[0.0; 4], &[4]).unwrap();
    let mut s = Stream::new(g);
    let err = |r: mechknow::Result<Tensor>| r.map(|_| ()).unwrap_err().to_string();

    let w_bad = g.upload_f32("w", &[0.5; 4 * 5], &[4, 5]).unwrap();
    let e = err(mlp::Linear::new(&x, &w_bad)
        .bias(&b)
        .relu(true)
        .forward(&mut s));
    assert!(e.contains("Cin = 3"), "{e}");
    let b_bad = g.upload_f32("b", &[0.0; 5], &[5]).unwrap();
    let e = err(mlp::Linear::new(&x, &w)
        .bias(&b_bad)
        .relu(true)
        .forward(&mut s));
    assert!(e.contains("bias has 5 values"), "{e}");
    let x2 = g.upload_f32("x", &[0.5; 24], &[3, 8]).unwrap();
    let e = err(mlp::Linear::new(&x2, &w)
        .bias(&b)
        .relu(true)
        .forward(&mut s));
    assert!(e.contains("rank-3"), "{e}");
    let xu = g.upload_u32("x", &[0; 48], &[2, 3, 8]).unwrap();
    let e = err(mlp::Linear::new(&xu, &w)
        .bias(&b)
        .relu(true)
        .forward(&mut s));
    assert!(e.contains("U32"), "{e}");
    let x0 = g.zeros("x", &[2, 3, 0], DType::F32).unwrap();
    let e = err(mlp::Linear::new(&x0, &w)
        .bias(&b)
        .relu(true)
        .forward(&mut s));
    assert!(e.contains("empty"), "{e}");

    // Output larger than the adapter's binding limit.
    let limit = g.info.max_storage_binding_bytes as usize;
    let p = 1 << 20;
    let cout = limit / (4 * p) + 1;
    let xb = g.zeros("x", &[1, 1, p], DType::F32).unwrap();
    let wb = g.zeros("w", &[cout, 1], DType::F32).unwrap();
    let bb = g.zeros("b", &[cout], DType::F32).unwrap();
    let e = err(mlp::Linear::new(&xb, &wb)
        .bias(&bb)
        .relu(true)
        .forward(&mut s));
    assert!(e.contains("allows at most"), "{e}");

    let y = mlp::Linear::new(&x, &w)
        .bias(&b)
        .relu(true)
        .forward(&mut s)
        .unwrap();
    let dy_bad = g.zeros("dy", &[2, 4, 7], DType::F32).unwrap();
    let e = mlp::Linear::new(&x, &w)
        .relu(true)
        .backward(&mut s, &y, &dy_bad, mlp::Dx::Plain)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("'dy'") && e.contains("[2, 4, 8]"), "{e}");
    let e = mlp::Linear::new(&x, &w)
        .relu(true)
        .backward(&mut s, &dy_bad, &y, mlp::Dx::Plain)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("'dy'"), "{e}");
    let e = mlp::Linear::new(&x, &w_bad)
        .relu(true)
        .backward(&mut s, &y, &y, mlp::Dx::Plain)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("Cin = 3"), "{e}");
}

#[test]
fn software_adapters_default_to_register_blocked() {
    let g = gpu();
    let s = Stream::new(g);
    let want = if g.info.class == mechknow::gpu::AdapterClass::Software
        && mlp::register_blocked_supported(g)
    {
        MlpVariant::RegisterBlocked
    } else {
        MlpVariant::Tiled
    };
    assert_eq!(mlp::default_variant(&s), want);
    assert_eq!(
        mlp::flops_forward(32, 32, 64, 16384),
        2.0 * 32.0 * 32.0 * 64.0 * 16384.0
    );
}

/// `head_backward` (the hidden layer's dZ computed on load, never stored)
/// against the two layers' backward through a stored dZ: bit for bit, and
/// against the CPU twin. Shapes: 5 classes (two vec4 steps) with a dropout
/// scale and the layer below's mask; 3 classes (one step) without either;
/// 8 classes with 130 hidden channels (a channel tail, dW blocks of 48);
/// P % 4 != 0 (the composed path).
#[test]
fn head_backward_matches_the_stored_dz_path() {
    let g = gpu();
    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
    let cases = [
        (2, 6, 24, 5, 40, 2.0f32, true),
        (1, 9, 20, 3, 16, 1.0, false),
        (2, 4, 130, 8, 12, 2.0, true),
        (2, 5, 12, 5, 13, 2.0, true),
    ];
    for (seed, &(b, cin, hidden, classes, p, scale, masked)) in cases.iter().enumerate() {
        let mut rng = Rng::new(1100 + seed as u64);
        let x = rng.vec(b * cin * p, -1.0, 1.0);
        let w0 = rng.vec(hidden * cin, -1.0, 1.0);
        let w1 = rng.vec(classes * hidden, -1.0, 1.0);
        // A dropped-out ReLU output: about half the values zero.
        let h: Vec<f32> = rng
            .vec(b * hidden * p, -1.0, 1.0)
            .iter()
            .map(|&v| v.max(0.0) * scale)
            .collect();
        let dl = rng.vec(b * classes * p, -1.0, 1.0);
        let below = rng.vec(b * cin * p, -1.0, 1.0);
        let up = |v: &[f32], shape: &[usize]| g.upload_f32("t", v, shape).unwrap();
        let (xt, w0t, w1t) = (
            up(&x, &[b, cin, p]),
            up(&w0, &[hidden, cin]),
            up(&w1, &[classes, hidden]),
        );
        let (ht, dlt, bt) = (
            up(&h, &[b, hidden, p]),
            up(&dl, &[b, classes, p]),
            up(&below, &[b, cin, p]),
        );
        let mask = masked.then_some(&bt);
        for variant in variants() {
            let what = format!("{variant:?} B={b} {cin}->{hidden}->{classes} P={p}");
            let mut s = Stream::new(g);
            let (f1, f0) = mlp::head_backward(
                &mut s,
                &mlp::HeadLayers {
                    x: &xt,
                    w0: &w0t,
                    hidden: &ht,
                    w1: &w1t,
                    dropout_scale: scale,
                    dx_mask: mask,
                    variant,
                },
                &dlt,
            )
            .unwrap();
            let r1 = mlp::Linear::new(&ht, &w1t)
                .variant(variant)
                .backward(&mut s, &dlt, &dlt, mlp::Dx::Masked(&ht, scale))
                .unwrap();
            let r0 = match mask {
                Some(m) => mlp::Linear::new(&xt, &w0t).variant(variant).backward(
                    &mut s,
                    &ht,
                    &r1.dx,
                    mlp::Dx::Masked(m, 1.0),
                ),
                None => mlp::Linear::new(&xt, &w0t).variant(variant).backward(
                    &mut s,
                    &ht,
                    &r1.dx,
                    mlp::Dx::Plain,
                ),
            }
            .unwrap();
            s.submit().unwrap();
            let read = |t: &Tensor| g.read_f32(t).unwrap();
            for (name, a, r) in [
                ("dW1", &f1.dw, &r1.dw),
                ("db1", &f1.db, &r1.db),
                ("dX0", &f0.dx, &r0.dx),
                ("dW0", &f0.dw, &r0.dw),
                ("db0", &f0.db, &r0.db),
            ] {
                assert!(
                    bits(&read(a)) == bits(&read(r)),
                    "{what}: {name} differs from the stored-dZ path"
                );
            }
            // CPU twin: dZ1 = scale * W1^T dl * (h > 0), then layer 0's backward.
            let (dh, dw1, db1) = cpu::linear_backward(
                &h,
                &w1,
                &dl,
                &dl,
                cpu::LinearDims {
                    batch: b,
                    cin: hidden,
                    cout: classes,
                    p,
                },
                false,
            );
            let dz: Vec<f32> = dh
                .iter()
                .zip(&h)
                .map(|(&d, &hv)| if hv > 0.0 { scale * d } else { 0.0 })
                .collect();
            let (mut dx0, dw0, db0) = cpu::linear_backward(
                &x,
                &w0,
                &h,
                &dz,
                cpu::LinearDims {
                    batch: b,
                    cin,
                    cout: hidden,
                    p,
                },
                false,
            );
            if masked {
                for (d, &m) in dx0.iter_mut().zip(&below) {
                    if m <= 0.0 {
                        *d = 0.0;
                    }
                }
            }
            for (name, gpu_v, cpu_v) in [
                ("dW1", read(&f1.dw), dw1),
                ("db1", read(&f1.db), db1),
                ("dX0", read(&f0.dx), dx0),
                ("dW0", read(&f0.dw), dw0),
                ("db0", read(&f0.db), db0),
            ] {
                assert_close(
                    &format!("{what}: {name} vs CPU"),
                    &gpu_v,
                    &cpu_v,
                    REL,
                    FLOOR * hidden as f32,
                );
            }
        }
    }
    // Wrong shapes are named.
    let t = |shape: &[usize]| g.zeros("t", shape, DType::F32).unwrap();
    let mut s = Stream::new(g);
    let v = MlpVariant::RegisterBlocked;
    let (x, w0, h, w1) = (t(&[2, 3, 8]), t(&[6, 3]), t(&[2, 6, 8]), t(&[5, 6]));
    let mut err = |hidden: &Tensor, dlogits: &Tensor, scale: f32| match mlp::head_backward(
        &mut s,
        &mlp::HeadLayers {
            x: &x,
            w0: &w0,
            hidden,
            w1: &w1,
            dropout_scale: scale,
            dx_mask: None,
            variant: v,
        },
        dlogits,
    ) {
        Ok(_) => panic!("bad head_backward input accepted"),
        Err(e) => e.to_string(),
    };
    let e = err(&h, &t(&[2, 4, 8]), 2.0);
    assert!(e.contains("[2, 5, 8]"), "{e}");
    let e = err(&t(&[2, 7, 8]), &t(&[2, 5, 8]), 2.0);
    assert!(e.contains("linear"), "{e}");
    let e = err(&h, &t(&[2, 5, 8]), f32::NAN);
    assert!(e.contains("not finite"), "{e}");
}
