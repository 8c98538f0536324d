use crate::common::{expect_subgroups, expected_variants, gpu, Expect, Rng};
use mechknow::gpu::{AdapterClass, Stream};
use mechknow::ops::fps::{self, FpsVariant};

/// Both variants wherever there are subgroups (lavapipe), the workgroup one
/// alone on GL; see `tests/common` for the adapter table.
fn variants() -> Vec<FpsVariant> {
    expected_variants(
        "fps",
        &[
            (FpsVariant::Workgroup, Expect::Runs),
            (FpsVariant::Subgroup, expect_subgroups()),
        ],
        |v| v == FpsVariant::Workgroup || gpu().info.subgroups,
    )
}

#[test]
fn fps_matches_cpu_twin_exactly() {
    let (b, n, npoint) = (3, 700, 64);
    let xyz = Rng::new(1).vec(b * n * 3, -1.0, 1.0);
    let want = fps::cpu::farthest_point_sampling(&xyz, b, n, npoint);
    assert_eq!(want[0], 0);
    let g = gpu();
    let t = g.upload_f32("xyz", &xyz, &[b, n, 3]).unwrap();
    for variant in variants() {
        let mut s = Stream::new(g);
        let idx = fps::farthest_point_sampling_with(&mut s, &t, npoint, variant).unwrap();
        s.submit().unwrap();
        assert_eq!(g.read_u32(&idx).unwrap(), want, "{variant:?}");
    }
}

#[test]
fn fps_ties_go_to_lowest_index() {
    // Duplicated points: every tie must resolve to the first copy.
    let base = [
        [0.0f32, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 2.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 2.0, 0.0],
    ];
    let xyz: Vec<f32> = base.iter().flatten().copied().collect();
    let want = fps::cpu::farthest_point_sampling(&xyz, 1, 5, 5);
    assert_eq!(&want[..3], &[0, 2, 1]);
    let g = gpu();
    let t = g.upload_f32("xyz", &xyz, &[1, 5, 3]).unwrap();
    for variant in variants() {
        let mut s = Stream::new(g);
        let idx = fps::farthest_point_sampling_with(&mut s, &t, 5, variant).unwrap();
        s.submit().unwrap();
        assert_eq!(g.read_u32(&idx).unwrap(), want, "{variant:?}");
    }
}

#[test]
fn fps_rejects_bad_shapes() {
    let g = gpu();
    let t = g.upload_f32("xyz", &[0.0; 30], &[1, 10, 3]).unwrap();
    let mut s = Stream::new(g);
    let err = fps::farthest_point_sampling(&mut s, &t, 11)
        .unwrap_err()
        .to_string();
    assert!(err.contains("npoint = 11"), "{err}");
    assert!(fps::farthest_point_sampling(&mut s, &t, 0).is_err());
    let bad = g.upload_f32("xyz", &[0.0; 40], &[1, 10, 4]).unwrap();
    assert!(fps::farthest_point_sampling(&mut s, &bad, 4)
        .unwrap_err()
        .to_string()
        .contains("[B, N, 3]"));
}

#[test]
fn adapter_class_picks_the_measured_fps_variant() {
    let g = gpu();
    let info = &g.info;
    assert!(!info.name.is_empty() && !info.backend.is_empty());
    if info.device_type == "Cpu" {
        assert_eq!(info.class, AdapterClass::Software);
    }
    let want = if info.class == AdapterClass::Software && info.subgroups {
        FpsVariant::Subgroup
    } else {
        FpsVariant::Workgroup
    };
    assert_eq!(fps::default_variant(&Stream::new(g)), want);
}

#[test]
fn fps_large_clouds_use_the_global_path_and_still_match() {
    // 5000 points exceed the per-lane register arrays (512 x 8) of the private variant.
    let (b, n, npoint) = (1, 5000, 40);
    let xyz = Rng::new(2).vec(b * n * 3, -1.0, 1.0);
    let want = fps::cpu::farthest_point_sampling(&xyz, b, n, npoint);
    let g = gpu();
    let t = g.upload_f32("xyz", &xyz, &[b, n, 3]).unwrap();
    for variant in variants() {
        let mut s = Stream::new(g);
        let idx = fps::farthest_point_sampling_with(&mut s, &t, npoint, variant).unwrap();
        s.submit().unwrap();
        assert_eq!(g.read_u32(&idx).unwrap(), want, "{variant:?}");
    }
}

#[test]
fn fps_at_the_network_shapes_and_past_the_software_loop_budget() {
    // lavapipe and llvmpipe end a shader invocation's loops after 65535
    // iterations in all: one subgroup per cloud of 2400 points (300 per lane)
    // ran out after 217 steps and then picked index 0 over and over. The
    // paper's SA1 (2400 -> 512), the lite one (2400 -> 256) and a cloud of
    // 30000 points (about 16 steps per dispatch in the subgroup variant)
    // must all match the twin, with every pick distinct.
    let g = gpu();
    for (b, n, npoint) in [(2, 2400, 512), (1, 2400, 256), (1, 30_000, 600)] {
        let xyz = Rng::new(n as u64).vec(b * n * 3, -1.0, 1.0);
        let want = fps::cpu::farthest_point_sampling(&xyz, b, n, npoint);
        for cloud in want.chunks(npoint) {
            let mut distinct = cloud.to_vec();
            distinct.sort_unstable();
            distinct.dedup();
            assert_eq!(distinct.len(), npoint);
        }
        let t = g.upload_f32("xyz", &xyz, &[b, n, 3]).unwrap();
        for variant in variants() {
            let mut s = Stream::new(g);
            let idx = fps::farthest_point_sampling_with(&mut s, &t, npoint, variant).unwrap();
            s.submit().unwrap();
            assert_eq!(
                g.read_u32(&idx).unwrap(),
                want,
                "{variant:?} N {n} -> {npoint}"
            );
        }
    }
}
