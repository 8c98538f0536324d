use crate::common::{assert_close, finite_difference_check, gpu, Rng};
use mechknow::gpu::{DType, Stream};
use mechknow::ops::adam::{self, AdamConfig, AdamState};
use mechknow::ops::loss;

#[test]
fn cross_entropy_matches_cpu_and_finite_differences() {
    let (b, k, n) = (2, 5, 37);
    let mut rng = Rng::new(7);
    let logits = rng.vec(b * k * n, -3.0, 3.0);
    let labels: Vec<u32> = (0..b * n).map(|_| rng.next_u32() % k as u32).collect();
    let g = gpu();
    let lt = g.upload_f32("logits", &logits, &[b, k, n]).unwrap();
    let yt = g.upload_u32("labels", &labels, &[b, n]).unwrap();
    let run = |class_weights: &[f32]| {
        let mut s = Stream::new(g);
        let out = loss::softmax_cross_entropy(&mut s, &lt, &yt, class_weights, 0.9).unwrap();
        s.submit().unwrap();
        (
            g.read_f32(&out.loss).unwrap(),
            g.read_f32(&out.grad).unwrap(),
        )
    };
    // Unweighted, weighted with a zero and unequal weights, and a row per sample.
    let per_sample = [0.5, 1.0, 4.0, 2.0, 0.0, 1.0, 3.0, 0.25, 1.0, 8.0];
    for class_weights in [&[][..], &[0.5, 1.0, 4.0, 2.0, 0.0][..], &per_sample[..]] {
        let (gl, gg) = run(class_weights);
        let (cl, cg) =
            loss::cpu::softmax_cross_entropy(&logits, &labels, class_weights, b, k, n, 0.9);
        assert_close("ce loss", &gl, &[cl], 1e-5, 1e-6);
        assert_close("ce grad", &gg, &cg, 1e-5, 1e-6);
        // The gradient is that of 0.9 * mean loss.
        finite_difference_check(
            "ce",
            &logits,
            &gg,
            |x| {
                0.9 * loss::cpu::softmax_cross_entropy(x, &labels, class_weights, b, k, n, 0.9).0
                    as f64
            },
            1e-2,
            1e-5,
            2e-2,
            60,
        );
    }
    // Weights of 1 are the unweighted loss bit for bit.
    let (ul, ug) = run(&[]);
    let (ol, og) = run(&[1.0; 5]);
    assert_eq!(ul[0].to_bits(), ol[0].to_bits());
    assert!(ug.iter().zip(&og).all(|(a, b)| a.to_bits() == b.to_bits()));
    // A class's weight scales exactly its points' terms.
    let (wl, wg) = run(&[1.0, 1.0, 3.0, 1.0, 1.0]);
    for (i, (a, b)) in ug.iter().zip(&wg).enumerate() {
        let label = labels[(i / (k * n)) * n + i % n];
        let want = if label == 2 { 3.0 * a } else { *a };
        assert!((b - want).abs() <= 1e-7, "element {i}: {b} vs {want}");
    }
    assert!(wl[0] > ul[0]);
    // A row per sample scales each sample's points by its own row.
    let (_, pg) = run(&per_sample);
    for (i, (a, p)) in ug.iter().zip(&pg).enumerate() {
        let sample = i / (k * n);
        let label = labels[sample * n + i % n] as usize;
        let want = per_sample[sample * k + label] * a;
        assert!((p - want).abs() <= 1e-6, "element {i}: {p} vs {want}");
    }
}

/// `share_weights`: a small function part is weighted up to the share of its
/// sample's no-function points, a large one and "no function" are not, and the
/// factor stops at its cap.
#[test]
fn share_weights_raise_small_parts_to_their_share() {
    let (n, k) = (100, 3);
    // Sample 0: 2 points of class 1 among 98 of no function; sample 1: half class 2;
    // sample 2: one point of class 1.
    let mut labels = vec![0u32; 3 * n];
    labels[..2].fill(1);
    labels[n..n + 50].fill(2);
    labels[2 * n] = 1;
    let table = loss::share_weights(&labels, 3, k, &[1.0, 2.0, 1.0], 0.25);
    assert_eq!(table.len(), 3 * k);
    // 0.25 * 98 / 2 = 12.25, on top of class 1's weight 2.
    assert!((table[1] - 2.0 * 12.25).abs() < 1e-5, "{table:?}");
    assert_eq!(table[0], 1.0);
    assert_eq!(table[2], 1.0, "an absent class keeps its weight");
    // 50 of 50: already above the share.
    assert_eq!(&table[k..2 * k], &[1.0, 2.0, 1.0]);
    // 0.25 * 99 / 1 = 24.75 < 64; a share of 1 hits the cap.
    assert!((table[2 * k + 1] - 2.0 * 24.75).abs() < 1e-4, "{table:?}");
    let capped = loss::share_weights(&labels, 3, k, &[], 1.0);
    assert_eq!(capped[2 * k + 1], loss::MAX_SHARE_FACTOR);
    // Share 0: the class weights, repeated.
    assert_eq!(
        loss::share_weights(&labels, 3, k, &[1.0, 2.0, 1.0], 0.0),
        [1.0, 2.0, 1.0].repeat(3)
    );
}

#[test]
fn mse_matches_cpu_and_finite_differences() {
    let mut rng = Rng::new(8);
    let p = rng.vec(4 * 21, -1.0, 1.0);
    let t = rng.vec(4 * 21, -1.0, 1.0);
    let g = gpu();
    let pt = g.upload_f32("pred", &p, &[4, 21]).unwrap();
    let tt = g.upload_f32("target", &t, &[4, 21]).unwrap();
    let mut s = Stream::new(g);
    let out = loss::mean_squared_error(&mut s, &pt, &tt, 0.1).unwrap();
    s.submit().unwrap();
    let (cl, cg) = loss::cpu::mean_squared_error(&p, &t, 0.1);
    let gg = g.read_f32(&out.grad).unwrap();
    assert_close(
        "mse loss",
        &g.read_f32(&out.loss).unwrap(),
        &[cl],
        1e-5,
        1e-6,
    );
    assert_close("mse grad", &gg, &cg, 1e-5, 1e-7);
    finite_difference_check(
        "mse",
        &p,
        &gg,
        |x| 0.1 * loss::cpu::mean_squared_error(x, &t, 0.1).0 as f64,
        1e-2,
        1e-5,
        1e-2,
        84,
    );
}

#[test]
fn reduction_is_deterministic_and_multi_pass() {
    // 50,000 elements: two reduction passes.
    let x = Rng::new(9).vec(50_000, -1.0, 1.0);
    let g = gpu();
    let t = g.upload_f32("x", &x, &[50_000]).unwrap();
    let run = || {
        let mut s = Stream::new(g);
        let r = loss::reduce_sum(&mut s, &t, 1.0).unwrap();
        s.submit().unwrap();
        g.read_f32(&r).unwrap()[0]
    };
    let a = run();
    assert_eq!(a.to_bits(), run().to_bits());
    let want: f64 = x.iter().map(|&v| v as f64).sum();
    assert!((a as f64 - want).abs() < 1e-3, "{a} vs {want}");
}

#[test]
fn losses_reject_bad_shapes() {
    let g = gpu();
    let logits = g.zeros("logits", &[2, 5, 10], DType::F32).unwrap();
    let labels = g.zeros("labels", &[2, 11], DType::U32).unwrap();
    let mut s = Stream::new(g);
    let err = loss::softmax_cross_entropy(&mut s, &logits, &labels, &[], 1.0)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("labels"), "{err}");
    let labels = g.zeros("labels", &[2, 10], DType::U32).unwrap();
    for (class_weights, want) in [
        (&[1.0; 4][..], "4 weights given for 5 classes"),
        (&[1.0, 1.0, f32::NAN, 1.0, 1.0][..], "class 2"),
        (&[1.0, -1.0, 1.0, 1.0, 1.0][..], "class 1"),
    ] {
        let err = loss::softmax_cross_entropy(&mut s, &logits, &labels, class_weights, 1.0)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains(want), "{err}");
    }
    let a = g.zeros("a", &[2, 21], DType::F32).unwrap();
    let b = g.zeros("b", &[2, 20], DType::F32).unwrap();
    assert!(loss::mean_squared_error(&mut s, &a, &b, 1.0).is_err());
    assert!(loss::check_labels(&[0, 4, 5], 5)
        .unwrap_err()
        .to_string()
        .contains("label 5"));
}

#[test]
fn adam_matches_cpu_twin_over_steps() {
    let len = 1000;
    let mut rng = Rng::new(10);
    let mut p = rng.vec(len, -1.0, 1.0);
    let g = gpu();
    let pt = g.upload_f32("param", &p, &[len]).unwrap();
    let state = AdamState::zeros(g, &[len]).unwrap();
    let (m, v) = (&state.moment1, &state.moment2);
    let (mut cm, mut cv) = (vec![0f32; len], vec![0f32; len]);
    let config = AdamConfig::default();
    for step in 1..=5u32 {
        let grad = rng.vec(len, -0.5, 0.5);
        let gt = g.upload_f32("grad", &grad, &[len]).unwrap();
        let mut s = Stream::new(g);
        adam::adam_step(&mut s, &pt, &gt, &state, step, 1e-3, &config).unwrap();
        s.submit().unwrap();
        adam::cpu::adam_step(&mut p, &grad, &mut cm, &mut cv, step, 1e-3, &config);
    }
    assert_close("adam param", &g.read_f32(&pt).unwrap(), &p, 1e-5, 1e-6);
    assert_close("adam m", &g.read_f32(m).unwrap(), &cm, 1e-5, 1e-7);
    assert_close("adam v", &g.read_f32(v).unwrap(), &cv, 1e-5, 1e-9);
    let mut s = Stream::new(g);
    assert!(adam::adam_step(&mut s, &pt, m, &state, 0, 1e-3, &config).is_err());
    assert!(adam::adam_step(&mut s, &pt, m, &state, 1, f32::NAN, &config).is_err());
    let wrong = AdamState::zeros(g, &[len + 1]).unwrap();
    assert!(adam::adam_step(&mut s, &pt, m, &wrong, 1, 1e-3, &config).is_err());
}
