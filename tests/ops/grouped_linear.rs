//! The grouped first shared-MLP layer (`ops::grouped_linear`): the fused
//! kernel against its CPU twin in both variants, the decomposed layer against
//! the dense `group_points` + `linear_forward` / `linear_backward`, finite
//! differences, determinism and shape errors.

use crate::common::{
    assert_close, expect_uniform_64k, expected_variants, finite_difference_check, gpu, read, run,
    up, up_u32, Expect, Rng,
};
use mechknow::gpu::{Stream, Tensor};
use mechknow::nn::elementwise::relu_mask;
use mechknow::ops::grouped_linear::{self, cpu, GroupedLinearVariant};
use mechknow::ops::{ball_query, fps, group, inverse_index, mlp};
use mechknow::Result;

fn err_text<T: std::fmt::Debug>(r: Result<T>) -> String {
    r.unwrap_err().to_string()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Both variants for `N <= 4096` on every listed adapter (64 KiB uniform
/// bindings), the storage one alone past it.
fn variants(n: usize) -> Vec<GroupedLinearVariant> {
    use GroupedLinearVariant::*;
    let uniform = if (1..=4096).contains(&n) {
        expect_uniform_64k()
    } else {
        Expect::Lacks(format!("N = {n} exceeds one 64 KiB block of H"))
    };
    expected_variants(
        "grouped_linear",
        &[(StorageH, Expect::Runs), (UniformH, uniform)],
        |v| v == StorageH || grouped_linear::uniform_h_supported(gpu(), n),
    )
}

/// Relative tolerance 1e-5 as the other op tests; the floor of 0.1 covers
/// outputs that cancel to near zero (rounding is relative to the sum of
/// |terms|, ~1 here; fused or unfused multiply-adds differ by that much).
const REL: f32 = 1e-5;
const FLOOR: f32 = 0.1;

// ---------------------------------------------------------------- fused kernel

#[test]
fn fused_kernel_matches_cpu_twin() {
    // (B, N, S, K, Cout): S * K = 40 takes the four-column kernel, 35 the
    // one-column one; Cout = 10 and 50 end in a partial channel quad; N = 600
    // makes UniformH use chunks of 24 channels (3 chunks for 50), Cout = 1030
    // two chunks in both variants.
    for (b, n, s, k, cout) in [
        (2, 37, 5, 8, 10),
        (2, 37, 5, 7, 6),
        (3, 600, 4, 8, 50),
        (1, 5, 2, 4, 1030),
    ] {
        let cols = s * k;
        let mut rng = Rng::new((n * cout) as u64);
        let h = rng.vec(b * cout * n, -1.0, 1.0);
        let mut idx: Vec<u32> = (0..b * cols).map(|_| rng.next_u32() % n as u32).collect();
        idx[1] = n as u32 + 7; // out of range: clamped to N - 1 on both sides
        let rel = rng.vec(b * 3 * cols, -0.5, 0.5);
        let w = rng.vec(cout * 3, -1.0, 1.0);
        let (ht, it, rt, wt) = (
            up(&h, &[b, cout, n]),
            up_u32(&idx, &[b, s, k]),
            up(&rel, &[b, 3, cols]),
            up(&w, &[cout, 3]),
        );
        let mut first: Option<Vec<f32>> = None;
        for relu in [false, true] {
            let want = cpu::grouped_linear(
                &h,
                &idx,
                &rel,
                &w,
                cpu::GroupedDims {
                    batch: b,
                    n,
                    cols,
                    cout,
                },
                relu,
            );
            if relu {
                let zeros = want.iter().filter(|&&v| v == 0.0).count();
                assert!(zeros > want.len() / 4, "the ReLU clamps little");
            }
            for variant in variants(n) {
                let got = run(|st| {
                    grouped_linear::GroupedLinear::new(&ht, &it, &rt, &wt)
                        .relu(relu)
                        .variant(variant)
                        .record(st)
                });
                assert_eq!(got.shape, [b, cout, cols]);
                let got = read(&got);
                let what = format!("B {b} N {n} cols {cols} Cout {cout} relu {relu} {variant:?}");
                assert_close(&what, &got, &want, REL, FLOOR);
                // Both variants do the same arithmetic: bit-identical.
                match (&first, relu) {
                    (Some(f), true) => assert_eq!(bits(f), bits(&got), "{what}: variants differ"),
                    (None, true) => first = Some(got),
                    _ => {}
                }
            }
        }
    }
}

#[test]
fn uniform_variant_needs_few_enough_points() {
    let n = 4097;
    assert!(!grouped_linear::uniform_h_supported(gpu(), n));
    let mut rng = Rng::new(2);
    let (h_host, idx_host) = (rng.vec(n * 4, -1.0, 1.0), [0, 4096, 5000, 17]);
    let (rel_host, w_host) = (rng.vec(12, -1.0, 1.0), rng.vec(12, -1.0, 1.0));
    let (h, idx) = (up(&h_host, &[1, 4, n]), up_u32(&idx_host, &[1, 1, 4]));
    let (rel, w) = (up(&rel_host, &[1, 3, 4]), up(&w_host, &[4, 3]));
    let mut s = Stream::new(gpu());
    let e = err_text(
        grouped_linear::GroupedLinear::new(&h, &idx, &rel, &w)
            .relu(true)
            .variant(GroupedLinearVariant::UniformH)
            .record(&mut s),
    );
    assert!(e.contains("N <= 4096"), "{e}");
    // The default variant falls back to StorageH.
    let got = run(|st| {
        grouped_linear::GroupedLinear::new(&h, &idx, &rel, &w)
            .relu(false)
            .record(st)
    });
    let want = cpu::grouped_linear(
        &h_host,
        &idx_host,
        &rel_host,
        &w_host,
        cpu::GroupedDims {
            batch: 1,
            n,
            cols: 4,
            cout: 4,
        },
        false,
    );
    assert_close("N = 4097", &read(&got), &want, REL, FLOOR);
}

#[test]
fn split_and_merge_weights_round_trip() {
    let (cout, c) = (7, 5);
    let w = Rng::new(3).vec(cout * (3 + c), -1.0, 1.0);
    let wt = up(&w, &[cout, 3 + c]);
    let split = run(|s| grouped_linear::split_weight(s, &wt));
    assert_eq!(split.xyz.shape, [cout, 3]);
    assert_eq!(split.features.shape, [cout, c]);
    let (xyz, f) = cpu::split_weight(&w, cout, c);
    assert_eq!(read(&split.xyz), xyz);
    assert_eq!(read(&split.features), f);
    assert_eq!(&xyz[3..6], &w[8..11], "row 1, columns 0..3");
    assert_eq!(&f[..5], &w[3..8], "row 0, columns 3..8");
    let merged = run(|s| grouped_linear::merge_weight_grads(s, &split.xyz, &split.features));
    assert_eq!(read(&merged), w, "merge(split(W)) == W");
    assert_eq!(cpu::merge_weight_grads(&xyz, &f, cout, c), w);
}

// ---------------------------------------------------------------- whole layer

/// SA2-like groups: N source points (FPS centres of a cloud in a unit cube),
/// S centres among them, K neighbours by ball query; features, the weight
/// `[Cout, 3 + C]` (scaled like the initialisation) and the bias.
struct Layer {
    b: usize,
    n: usize,
    s: usize,
    k: usize,
    c: usize,
    cout: usize,
    xyz: Vec<f32>,
    centers: Vec<f32>,
    idx: Vec<u32>,
    f: Vec<f32>,
    w: Vec<f32>,
    bias: Vec<f32>,
}

impl Layer {
    fn new(seed: u64, s: usize, k: usize) -> Layer {
        let (b, n, c, cout) = (2, 96, 9, 12);
        let mut rng = Rng::new(seed);
        let xyz = rng.vec(b * n * 3, -1.0, 1.0);
        let picked = fps::cpu::farthest_point_sampling(&xyz, b, n, s);
        let centers = group::cpu::gather_points(&xyz, &picked, b, n, s);
        let idx = ball_query::cpu::ball_query(&xyz, &centers, b, n, s, 0.6, k);
        let scale = 1.0 / (3.0 + c as f32).sqrt();
        Layer {
            b,
            n,
            s,
            k,
            c,
            cout,
            xyz,
            centers,
            idx,
            f: rng.vec(b * c * n, -1.0, 1.0),
            w: rng.vec(cout * (3 + c), -scale, scale),
            bias: rng.vec(cout, -0.1, 0.2),
        }
    }

    fn cols(&self) -> usize {
        self.s * self.k
    }

    /// The dense formulation on the CPU: group_points, then the MLP layer.
    fn dense_cpu(&self, w: &[f32], bias: &[f32], f: &[f32], relu: bool) -> Vec<f32> {
        let (b, n, s, k, c) = (self.b, self.n, self.s, self.k, self.c);
        let g = group::cpu::group_points(
            &self.xyz,
            &self.centers,
            f,
            &self.idx,
            group::cpu::GroupDims {
                batch: b,
                n,
                s,
                k,
                c,
            },
        );
        mlp::cpu::linear_forward(
            &g,
            w,
            bias,
            mlp::cpu::LinearDims {
                batch: b,
                cin: 3 + c,
                cout: self.cout,
                p: s * k,
            },
            relu,
        )
    }
}

/// GPU tensors of a layer.
struct Gpu {
    xyz: Tensor,
    centers: Tensor,
    idx: Tensor,
    f: Tensor,
    w: Tensor,
    bias: Tensor,
}

fn upload(l: &Layer) -> Gpu {
    Gpu {
        xyz: up(&l.xyz, &[l.b, l.n, 3]),
        centers: up(&l.centers, &[l.b, l.s, 3]),
        idx: up_u32(&l.idx, &[l.b, l.s, l.k]),
        f: up(&l.f, &[l.b, l.c, l.n]),
        w: up(&l.w, &[l.cout, 3 + l.c]),
        bias: up(&l.bias, &[l.cout]),
    }
}

/// Decomposed forward and backward on the GPU for upstream `dy`:
/// (y, dF, dW, db, rel).
fn decomposed(l: &Layer, t: &Gpu, dy: &Tensor, relu: bool) -> [Vec<f32>; 5] {
    let mut s = Stream::new(gpu());
    let rel = group::group_points(&mut s, &t.xyz, &t.centers, None, &t.idx).unwrap();
    let w = grouped_linear::split_weight(&mut s, &t.w).unwrap();
    let y = grouped_linear::GroupedLayer {
        features: &t.f,
        idx: &t.idx,
        rel: &rel,
        w: &w,
        compact: None,
    }
    .forward(&mut s, &t.bias, relu)
    .unwrap();
    let dz = if relu {
        relu_mask(&mut s, dy, &y).unwrap()
    } else {
        dy.clone()
    };
    let inv = inverse_index::build(&mut s, &t.idx, l.n).unwrap();
    let g = grouped_linear::GroupedLayer {
        features: &t.f,
        idx: &t.idx,
        rel: &rel,
        w: &w,
        compact: None,
    }
    .backward(&mut s, &inv, &dz, true)
    .unwrap();
    s.submit().unwrap();
    assert_eq!(g.dx.shape, [l.b, l.c, l.n]);
    assert_eq!(g.dw.shape, [l.cout, 3 + l.c]);
    assert_eq!(g.db.shape, [l.cout]);
    [read(&y), read(&g.dx), read(&g.dw), read(&g.db), read(&rel)]
}

#[test]
fn decomposed_layer_equals_dense_group_and_linear() {
    // S * K = 384: four columns per invocation, 115: one.
    for (s, k) in [(24, 16), (23, 5)] {
        let l = Layer::new(21 + k as u64, s, k);
        let t = upload(&l);
        let cols = l.cols();
        let dy_host = Rng::new(5).vec(l.b * l.cout * cols, -1.0, 1.0);
        let dy = up(&dy_host, &[l.b, l.cout, cols]);
        for relu in [true, false] {
            let [y, df, dw, db, rel] = decomposed(&l, &t, &dy, relu);
            // Dense on the GPU: the grouped tensor, linear forward / backward,
            // then the grouping backward.
            let mut s = Stream::new(gpu());
            let g = group::group_points(&mut s, &t.xyz, &t.centers, Some(&t.f), &t.idx).unwrap();
            let yd = mlp::Linear::new(&g, &t.w)
                .bias(&t.bias)
                .relu(relu)
                .forward(&mut s)
                .unwrap();
            let gd = mlp::Linear::new(&g, &t.w)
                .relu(relu)
                .backward(&mut s, &yd, &dy, mlp::Dx::Plain)
                .unwrap();
            let inv = inverse_index::build(&mut s, &t.idx, l.n).unwrap();
            let dfd = group::group_points_backward(&mut s, &gd.dx, &inv, l.c).unwrap();
            s.submit().unwrap();
            let what = |x: &str| format!("K {k} relu {relu}: {x}");
            // y sums 3 + C products in another order; the gradients sum
            // hundreds of columns (dW, db) or group members (dF).
            assert_close(&what("y"), &y, &read(&yd), REL, FLOOR);
            assert_close(&what("dW"), &dw, &read(&gd.dw), 1e-4, 1.0);
            assert_close(&what("db"), &db, &read(&gd.db), 1e-4, 1.0);
            assert_close(&what("dF"), &df, &read(&dfd), 1e-4, 0.1);
            if relu {
                let dead = y.iter().filter(|&&v| v == 0.0).count();
                assert!(
                    dead > y.len() / 10 && dead < y.len() * 9 / 10,
                    "{dead} of {}",
                    y.len()
                );
            }

            // The CPU twins of the decomposed layer.
            let (b, n, cout) = (l.b, l.n, l.cout);
            let want_rel = group::cpu::group_points(
                &l.xyz,
                &l.centers,
                &[],
                &l.idx,
                group::cpu::GroupDims {
                    batch: b,
                    n,
                    s: l.s,
                    k,
                    c: 0,
                },
            );
            assert_close(&what("rel"), &rel, &want_rel, REL, 1e-6);
            let want_y = cpu::forward(
                &l.f,
                &l.idx,
                &rel,
                &l.w,
                &l.bias,
                cpu::GroupedDims {
                    batch: b,
                    n,
                    cols,
                    cout,
                },
                relu,
            );
            assert_close(&what("y (twin)"), &y, &want_y, REL, FLOOR);
            let dz = if relu {
                mechknow::nn::elementwise::cpu::relu_mask(&dy_host, &y)
            } else {
                dy_host.clone()
            };
            let (want_df, want_dw, want_db) = cpu::backward(
                &l.f,
                &l.idx,
                &rel,
                &l.w,
                &dz,
                cpu::GroupedDims {
                    batch: b,
                    n,
                    cols,
                    cout,
                },
            );
            assert_close(&what("dF (twin)"), &df, &want_df, 1e-5, 0.1);
            assert_close(&what("dW (twin)"), &dw, &want_dw, 1e-4, 1.0);
            assert_close(&what("db (twin)"), &db, &want_db, 1e-4, 1.0);
        }
    }
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum()
}

#[test]
fn decomposed_gradients_match_finite_differences_of_the_dense_layer() {
    // Without the ReLU the layer is linear in each input, so central
    // differences are exact up to rounding; the ReLU mask is checked above.
    let l = Layer::new(31, 24, 16);
    let t = upload(&l);
    let r = Rng::new(32).vec(l.b * l.cout * l.cols(), -1.0, 1.0);
    let [_, df, dw, db, _] = decomposed(&l, &t, &up(&r, &[l.b, l.cout, l.cols()]), false);
    let loss_w = |w: &[f32]| dot(&l.dense_cpu(w, &l.bias, &l.f, false), &r);
    // Every column of W, the xyz ones included.
    finite_difference_check("dW", &l.w, &dw, loss_w, 1e-2, 1e-3, 1e-3, l.w.len());
    let loss_b = |bias: &[f32]| dot(&l.dense_cpu(&l.w, bias, &l.f, false), &r);
    finite_difference_check("db", &l.bias, &db, loss_b, 1e-2, 1e-3, 1e-3, l.cout);
    let loss_f = |f: &[f32]| dot(&l.dense_cpu(&l.w, &l.bias, f, false), &r);
    finite_difference_check("dF", &l.f, &df, loss_f, 1e-2, 1e-3, 1e-3, 300);
}

#[test]
fn decomposed_layer_is_bit_deterministic() {
    let l = Layer::new(41, 24, 16);
    let t = upload(&l);
    let dy = up(
        &Rng::new(42).vec(l.b * l.cout * l.cols(), -1.0, 1.0),
        &[l.b, l.cout, l.cols()],
    );
    let first = decomposed(&l, &t, &dy, true);
    let again = decomposed(&l, &t, &dy, true);
    for (i, (a, b)) in first.iter().zip(&again).enumerate() {
        assert_eq!(bits(a), bits(b), "output {i} differs between runs");
    }
}

#[test]
fn grouped_linear_rejects_bad_shapes() {
    let mut s = Stream::new(gpu());
    let (b, cout, n, sk) = (2, 4, 10, (3, 4));
    let cols = sk.0 * sk.1;
    let h = up(&vec![0.0; b * cout * n], &[b, cout, n]);
    let idx = up_u32(&vec![0; b * cols], &[b, sk.0, sk.1]);
    let rel = up(&vec![0.0; b * 3 * cols], &[b, 3, cols]);
    let w = up(&vec![0.0; cout * 3], &[cout, 3]);
    let mut gl = |h: &Tensor, idx: &Tensor, rel: &Tensor, w: &Tensor| {
        err_text(
            grouped_linear::GroupedLinear::new(h, idx, rel, w)
                .relu(true)
                .record(&mut s),
        )
    };
    let idx_b1 = up_u32(&vec![0; cols], &[1, sk.0, sk.1]);
    assert!(gl(&h, &idx_b1, &rel, &w).contains("differ in B"));
    let idx_f = up(&vec![0.0; b * cols], &[b, sk.0, sk.1]);
    assert!(gl(&h, &idx_f, &rel, &w).contains("U32"));
    let rel_bad = up(&vec![0.0; b * 4 * cols], &[b, 4, cols]);
    assert!(gl(&h, &idx, &rel_bad, &w).contains("expected F32 [2, 3, 12]"));
    let w_bad = up(&vec![0.0; cout * 4], &[cout, 4]);
    assert!(gl(&h, &idx, &rel, &w_bad).contains("expected F32 [4, 3]"));
    let h_2d = up(&vec![0.0; cout * n], &[cout, n]);
    assert!(gl(&h_2d, &idx, &rel, &w).contains("rank-3"));
    let idx_empty = up_u32(&[], &[b, 0, 4]);
    assert!(gl(&h, &idx_empty, &rel, &w).contains("empty"));

    let mut s = Stream::new(gpu());
    let w3 = up(&vec![0.0; cout * 3], &[cout, 3]);
    assert!(err_text(grouped_linear::split_weight(&mut s, &w3)).contains("C > 0"));
    let f5 = up(&[0.0; 3 * 5], &[3, 5]);
    assert!(err_text(grouped_linear::merge_weight_grads(&mut s, &w, &f5)).contains("[Cout, 3]"));

    // Backward: dz and the inverse index must match the layer.
    let f = up(&vec![0.0; b * 5 * n], &[b, 5, n]);
    let w8 = up(&vec![0.0; cout * 8], &[cout, 8]);
    let split = grouped_linear::split_weight(&mut s, &w8).unwrap();
    let inv = inverse_index::build(&mut s, &idx, n).unwrap();
    let dz = up(&vec![0.0; b * cout * cols], &[b, cout, cols]);
    let dz_bad = up(&vec![0.0; b * cout * (cols + 1)], &[b, cout, cols + 1]);
    let layer = grouped_linear::GroupedLayer {
        features: &f,
        idx: &idx,
        rel: &rel,
        w: &split,
        compact: None,
    };
    let e = err_text(layer.backward(&mut s, &inv, &dz_bad, true).map(drop));
    assert!(e.contains("expected F32 [2, 4, 12]"), "{e}");
    let inv_small = inverse_index::build(&mut s, &idx, n - 1).unwrap();
    let e = err_text(layer.backward(&mut s, &inv_small, &dz, true).map(drop));
    assert!(e.contains("inverse index"), "{e}");
    assert!(layer.backward(&mut s, &inv, &dz, true).is_ok());
}

#[test]
fn relu_mask_matches_cpu_twin() {
    use mechknow::nn::elementwise::cpu;
    // 4096 takes the vec4 kernel, 1001 the scalar one.
    for len in [4096, 1001] {
        let mut rng = Rng::new(len as u64);
        let (dy, y) = (rng.vec(len, -2.0, 2.0), rng.vec(len, -1.0, 1.0));
        let mut y = y.into_iter().map(|v| v.max(0.0)).collect::<Vec<_>>();
        y[0] = f32::NAN; // masked out on both sides
        let (dyt, yt) = (up(&dy, &[len]), up(&y, &[len]));
        let got = read(&run(|s| relu_mask(s, &dyt, &yt)));
        let want = cpu::relu_mask(&dy, &y);
        assert_eq!(want[0], 0.0);
        assert!(want.iter().filter(|&&v| v == 0.0).count() > len / 3);
        assert_eq!(bits(&got), bits(&want), "len {len}: bit-exact");
        let mut s = Stream::new(gpu());
        let short = up(&y[..8], &[8]);
        assert!(relu_mask(&mut s, &dyt, &short).is_err(), "shape mismatch");
        let u = gpu().upload_u32("u", &vec![0; len], &[len]).unwrap();
        assert!(relu_mask(&mut s, &u, &yt).is_err(), "u32 gradient");
    }
}

/// A compacted stage (`ops::compact`): the layer stored straight into the
/// flat layout equals the padded layer gathered there, bit for bit, and the
/// backward from the flat gradient equals the padded backward from that
/// gradient scattered back (zeros in the dropped columns).
#[test]
fn compacted_layer_equals_the_padded_one() {
    use mechknow::ops::compact::{self, CompactPlan, Compaction};
    let l = Layer::new(33, 24, 16);
    let t = upload(&l);
    let lengths = compact::cpu::group_lengths(&l.idx, l.k);
    let plan = CompactPlan::new(&lengths, l.b, l.s, l.k, 4).unwrap();
    assert!(
        plan.saving() > 0.1 && plan.ranges.len() > 1,
        "{:?}",
        plan.ranges
    );
    let k = Compaction::upload(gpu(), plan).unwrap();
    let p = k.plan.columns;
    let dz_host = Rng::new(6).vec(l.cout * p, -1.0, 1.0);
    let dz = up(&dz_host, &[1, l.cout, p]);
    for variant in variants(l.n) {
        let mut s = Stream::new(gpu());
        let rel = group::group_points(&mut s, &t.xyz, &t.centers, None, &t.idx).unwrap();
        let w = grouped_linear::split_weight(&mut s, &t.w).unwrap();
        let h = mlp::Linear::new(&t.f, &w.features)
            .bias(&t.bias)
            .forward(&mut s)
            .unwrap();
        let y = grouped_linear::GroupedLinear::new(&h, &t.idx, &rel, &w.xyz)
            .relu(true)
            .variant(variant)
            .record(&mut s)
            .unwrap();
        let want = compact::gather_columns_with(&mut s, &y, &k.flat_from_padded, true).unwrap();
        let flat = grouped_linear::GroupedLinear::new(&h, &t.idx, &rel, &w.xyz)
            .relu(true)
            .compact(&k)
            .record(&mut s)
            .unwrap();
        let inv = inverse_index::build(&mut s, &t.idx, l.n).unwrap();
        let g = grouped_linear::GroupedLayer {
            features: &t.f,
            idx: &t.idx,
            rel: &rel,
            w: &w,
            compact: Some(&k),
        }
        .backward(&mut s, &inv, &dz, true)
        .unwrap();
        let dz_padded =
            compact::gather_columns_with(&mut s, &dz, &k.padded_from_flat, true).unwrap();
        let gp = grouped_linear::GroupedLayer {
            features: &t.f,
            idx: &t.idx,
            rel: &rel,
            w: &w,
            compact: None,
        }
        .backward(&mut s, &inv, &dz_padded, true)
        .unwrap();
        s.submit().unwrap();
        assert_eq!(flat.shape, [1, l.cout, p]);
        assert_eq!(bits(&read(&flat)), bits(&read(&want)), "{variant:?}");
        // dF: the same sums in the same order (dropped columns add zeros).
        assert_eq!(bits(&read(&g.dx)), bits(&read(&gp.dx)), "dF {variant:?}");
        assert_close("dW", &read(&g.dw), &read(&gp.dw), 1e-5, 0.1);
        assert_close("db", &read(&g.db), &read(&gp.db), 1e-5, 0.1);
    }
}
