mod common;

use common::{gpu, Rng};
use mechknow::gpu::{AdapterClass, Stream};
use mechknow::ops::fps::{self, FpsVariant};

fn variants() -> Vec<FpsVariant> {
    let mut v = vec![FpsVariant::Workgroup];
    if gpu().info.subgroups {
        v.push(FpsVariant::Subgroup);
    }
    v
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
