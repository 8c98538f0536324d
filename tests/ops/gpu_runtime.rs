//! The runtime: adapter selection errors, tensor limits, timing.

use crate::common;
use crate::common::gpu;
use mechknow::gpu::{ceiling, grid_1d, AdapterChoice, DType, Gpu, Stream};
use mechknow::ops::{fps, loss};
use mechknow::Error;

#[test]
fn unknown_adapter_name_is_a_clear_error() {
    let choice = AdapterChoice {
        name: Some("no-such-adapter-xyz".into()),
        ..AdapterChoice::default()
    };
    let err = Gpu::new(&choice).err().expect("must fail");
    let text = err.to_string();
    assert!(matches!(err, Error::NoAdapter { .. }), "{text}");
    assert!(
        text.contains("no-such-adapter-xyz") && text.contains("tried"),
        "{text}"
    );
}

#[test]
fn tensors_larger_than_the_adapter_allows_are_refused() {
    let g = gpu();
    let err = g
        .zeros("huge", &[1 << 31, 4], DType::F32)
        .expect_err("must fail");
    assert!(matches!(err, Error::BufferTooLarge { .. }), "{err}");
    assert!(err.to_string().contains("huge"));
}

#[test]
fn uploads_and_reads_check_shape_and_dtype() {
    let g = gpu();
    assert!(g.upload_f32("x", &[1.0, 2.0, 3.0], &[2, 2]).is_err());
    let t = g.upload_f32("x", &[1.0, 2.0, 3.0, 4.0], &[2, 2]).unwrap();
    assert_eq!(g.read_f32(&t).unwrap(), vec![1.0, 2.0, 3.0, 4.0]);
    assert!(g.read_u32(&t).is_err());
    assert!(g.write_f32(&t, &[0.0; 3]).is_err());
    g.write_f32(&t, &[5.0; 4]).unwrap();
    assert_eq!(g.read_f32(&t).unwrap(), vec![5.0; 4]);
    let empty = g.zeros("empty", &[0, 3], DType::F32).unwrap();
    assert!(g.read_f32(&empty).unwrap().is_empty());
}

#[test]
fn stream_copy_and_clear_are_ordered() {
    let g = gpu();
    let a = g.upload_f32("a", &[1.0, 2.0, 3.0, 4.0], &[4]).unwrap();
    let b = g.zeros("b", &[6], DType::F32).unwrap();
    let mut s = Stream::new(g);
    s.copy(&a, 1, &b, 2, 3).unwrap();
    assert!(
        s.copy(&a, 2, &b, 0, 3).is_err(),
        "source range past the end"
    );
    s.submit().unwrap();
    assert_eq!(g.read_f32(&b).unwrap(), vec![0.0, 0.0, 2.0, 3.0, 4.0, 0.0]);
    let mut s = Stream::new(g);
    s.clear(&b);
    s.submit().unwrap();
    assert_eq!(g.read_f32(&b).unwrap(), vec![0.0; 6]);
}

/// Every dispatch's parameters are a range of a shared buffer per stream:
/// more dispatches than one such buffer holds (64 KiB, 16 bytes each at the
/// least alignment) must each still read their own.
#[test]
fn every_dispatch_reads_its_own_parameters() {
    let g = gpu();
    let x = g.upload_f32("x", &[1.0, 2.0, 3.0, 4.0], &[4]).unwrap();
    let count = 5000;
    let mut s = Stream::new(g);
    let sums: Vec<_> = (0..count)
        .map(|i| loss::reduce_sum(&mut s, &x, i as f32).unwrap())
        .collect();
    s.submit().unwrap();
    for (i, sum) in sums.iter().enumerate() {
        let got = g.read_f32(sum).unwrap()[0];
        assert_eq!(
            got,
            10.0 * i as f32,
            "dispatch {i} read another's parameters"
        );
    }
}

/// Each dispatch is checked against what its WGSL entry point declares (naga's
/// reflection) before wgpu sees it: a drifted slot or parameter struct is an error
/// naming the op, not a validation panic.
#[test]
fn dispatches_are_checked_against_the_shaders_bindings() {
    use mechknow::gpu::reflect::SlotKind;
    let g = gpu();
    let kernel = g
        .pipeline(&mechknow::gpu::shaders::TENSOR, "copy_channels", &[])
        .unwrap();
    // tensor.wgsl's copy_channels: Params (8 u32 = 32 bytes), src read, dst written.
    let slots: Vec<_> = kernel.slots().iter().map(|s| (s.binding, s.kind)).collect();
    assert_eq!(
        slots,
        vec![
            (0, SlotKind::Uniform { bytes: 32 }),
            (1, SlotKind::Storage { writable: false }),
            (2, SlotKind::Storage { writable: true }),
        ]
    );
    let src = g.upload_f32("src", &[1.0; 8], &[8]).unwrap();
    let dst = g.upload_f32("dst", &[0.0; 8], &[8]).unwrap();
    let params = [0u8; 32];
    let mut s = Stream::new(g);
    let mut dispatch = |params: &[u8], buffers: &[mechknow::gpu::Binding<'_>]| {
        s.dispatch("test::copy", kernel.clone(), params, buffers, [1, 1, 1])
            .map_err(|e| e.to_string())
    };
    assert_eq!(dispatch(&params, &[(1, &src), (2, &dst)]), Ok(()));
    for (params, buffers, want) in [
        (&params[..], vec![(1, &src), (3, &dst)], "binding 3"),
        (&params[..], vec![(1, &src)], "binding 2 is given no buffer"),
        (&params[..16], vec![(1, &src), (2, &dst)], "16 bytes"),
        (&params[..], vec![(1, &src), (2, &src)], "bound at 1 and 2"),
    ] {
        let e = dispatch(params, &buffers).unwrap_err();
        assert!(
            e.contains("test::copy") && e.contains("copy_channels") && e.contains(want),
            "{want}: {e}"
        );
    }
}

#[test]
fn timed_streams_report_each_dispatch() {
    let g = gpu();
    let xyz = g
        .upload_f32(
            "xyz",
            &common::Rng::new(4).vec(2 * 100 * 3, -1.0, 1.0),
            &[2, 100, 3],
        )
        .unwrap();
    let mut s = Stream::timed(g);
    fps::farthest_point_sampling(&mut s, &xyz, 10).unwrap();
    fps::farthest_point_sampling(&mut s, &xyz, 20).unwrap();
    let timing = s.submit_and_wait().unwrap();
    if g.info.timestamps {
        assert_eq!(timing.entries.len(), 2);
        assert!(
            timing
                .entries
                .iter()
                .all(|(l, ms)| *l == "farthest_point_sampling" && *ms > 0.0 && *ms < 60_000.0),
            "{:?}",
            timing.entries
        );
        assert_eq!(timing.by_label().len(), 1);
    } else {
        assert!(timing.entries.is_empty());
    }
}

#[test]
fn grid_spills_into_y_past_the_dimension_limit() {
    assert_eq!(grid_1d(64 * 10, 64), [10, 1, 1]);
    assert_eq!(grid_1d(0, 64), [1, 1, 1]);
    let [x, y, z] = grid_1d(64 * 70_000, 64);
    assert_eq!((x, z), (65535, 1));
    assert!(x as u64 * y as u64 >= 70_000);
}

#[test]
fn outputs_are_recycled_only_when_no_tensor_holds_them() {
    let g = gpu();
    let a = g.output("a", &[1234, 3], DType::F32).unwrap();
    let held = a.clone();
    drop(a);
    let b = g.output("b", &[1234, 3], DType::F32).unwrap();
    assert!(
        !std::sync::Arc::ptr_eq(&held.buffer, &b.buffer),
        "a held buffer is never handed out again"
    );
    let ptr = std::sync::Arc::as_ptr(&b.buffer);
    drop(b);
    let c = g.output("c", &[3, 1234], DType::F32).unwrap();
    assert_eq!(
        std::sync::Arc::as_ptr(&c.buffer),
        ptr,
        "an idle buffer of the same size is reused"
    );
    assert_eq!(c.shape, vec![3, 1234]);
}

#[test]
fn recycled_garbage_never_leaks_into_mlp_outputs() {
    use mechknow::ops::mlp;
    let g = gpu();
    let (b, cin, cout, p) = (2, 5, 7, 37);
    let mut rng = common::Rng::new(5);
    let (x, w, bias) = (
        rng.vec(b * cin * p, -1.0, 1.0),
        rng.vec(cout * cin, -1.0, 1.0),
        rng.vec(cout, -1.0, 1.0),
    );
    // Leave an idle pooled buffer of exactly the output's size, full of NaN.
    let poison = g.output("poison", &[b, cout, p], DType::F32).unwrap();
    g.write_f32(&poison, &vec![f32::NAN; b * cout * p]).unwrap();
    let poisoned = std::sync::Arc::as_ptr(&poison.buffer);
    drop(poison);
    let xt = g.upload_f32("x", &x, &[b, cin, p]).unwrap();
    let wt = g.upload_f32("w", &w, &[cout, cin]).unwrap();
    let bt = g.upload_f32("b", &bias, &[cout]).unwrap();
    let mut s = Stream::new(g);
    let y = mlp::Linear::new(&xt, &wt)
        .bias(&bt)
        .forward(&mut s)
        .unwrap();
    s.submit().unwrap();
    assert_eq!(
        std::sync::Arc::as_ptr(&y.buffer),
        poisoned,
        "the test must exercise a recycled buffer"
    );
    let want = mlp::cpu::linear_forward(
        &x,
        &w,
        &bias,
        mlp::cpu::LinearDims {
            batch: b,
            cin,
            cout,
            p,
        },
        false,
    );
    common::assert_close(
        "recycled mlp output",
        &g.read_f32(&y).unwrap(),
        &want,
        1e-5,
        1e-1,
    );
}

#[test]
fn fma_ceiling_kernel_matches_its_twin() {
    let g = gpu();
    let out = g.zeros("ceiling", &[128, 4], DType::F32).unwrap();
    let mut s = Stream::new(g);
    ceiling::record(&mut s, &out, 50).unwrap();
    s.submit().unwrap();
    let got = g.read_f32(&out).unwrap();
    for i in [0u32, 1, 63, 64, 127] {
        let want = ceiling::cpu::fma_chains(i, 50);
        for (lane, (&a, &b)) in got[4 * i as usize..][..4].iter().zip(&want).enumerate() {
            // 50 rounded steps of a contraction: fused or not, within 1e-5.
            assert!(
                (a - b).abs() <= 1e-5 * b.abs(),
                "invocation {i} lane {lane}: {a} vs {b}"
            );
        }
    }
    // The chains moved (towards 1) and differ by invocation.
    assert!(got[0] != ceiling::cpu::fma_chains(0, 0)[0] && got[0] != got[4]);
    assert!(ceiling::measure(g, 1).unwrap() > 0.0);
    let wrong = g.zeros("ceiling", &[100, 4], DType::F32).unwrap();
    let e = ceiling::record(&mut Stream::new(g), &wrong, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("[64 k, 4]"), "{e}");
}
