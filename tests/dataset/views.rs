//! Partial views: GPU z-buffer vs its CPU twin (bit for bit), vs ray casting
//! (agreement), camera convention, config validation, empty views.

use crate::common::gpu;
use mechknow::data::surface::sample_surface;
use mechknow::data::views::{
    self, cpu, fixtures, partial_views, partial_views_of_points, sample_cameras, CameraPose,
    Intrinsics, ViewConfig,
};
use mechknow::data::{LabelledCloud, Mesh, Part};
use mechknow::gpu::Stream;
use mechknow::raster::zbuffer::{self, Camera, Raster};

fn cube() -> Mesh {
    fixtures::voxel_mesh("cube", &[[0, 0, 0]], 0.2, [-0.1, -0.1, -0.1])
}

/// A 5 x 5 x 5-voxel open box (walls and floor): a concavity that hides its inside.
fn open_box() -> Mesh {
    let mut voxels = Vec::new();
    for i in 0..5 {
        for j in 0..5 {
            for k in 0..5 {
                if i == 0 || i == 4 || j == 0 || j == 4 || k == 0 {
                    voxels.push([i, j, k]);
                }
            }
        }
    }
    fixtures::voxel_mesh("open_box", &voxels, 0.04, [-0.1, -0.1, -0.1])
}

/// Two separate boxes along x: cameras on the +x side see the near one hide the far one.
fn two_boxes() -> Mesh {
    let mut voxels = Vec::new();
    for j in 0..2 {
        for k in 0..2 {
            voxels.push([0, j, k]);
            voxels.push([3, j, k]);
        }
    }
    fixtures::voxel_mesh("two_boxes", &voxels, 0.06, [-0.12, -0.06, -0.06])
}

fn sphere() -> Mesh {
    fixtures::uv_sphere("sphere", 0.1, 24, 32)
}

fn small_config(views: usize) -> ViewConfig {
    ViewConfig {
        views,
        intrinsics: Intrinsics {
            width: 80,
            height: 60,
            fx: 70.0,
            fy: 70.0,
            cx: 40.5,
            cy: 30.5,
        },
        ..ViewConfig::default()
    }
}

fn cameras(poses: &[CameraPose], config: &ViewConfig) -> Vec<Camera> {
    let k = config.raster_intrinsics();
    poses.iter().map(|p| p.zbuffer_camera(&k)).collect()
}

fn raster(config: &ViewConfig) -> Raster {
    config.raster()
}

/// Per pixel of a `[V, H, W]` buffer: inside its view's rectangle.
fn inside_rects(rects: &[[u32; 4]], r: Raster) -> Vec<bool> {
    let (w, h) = (r.width, r.height);
    let mut out = Vec::with_capacity(rects.len() * (w * h) as usize);
    for rect in rects {
        for y in 0..h {
            for x in 0..w {
                out.push(
                    x >= rect[0] && y >= rect[1] && x < rect[0] + rect[2] && y < rect[1] + rect[3],
                );
            }
        }
    }
    out
}

/// Distance in units in the last place between two depth bit patterns.
fn ulps(a: u32, b: u32) -> u32 {
    if a == zbuffer::EMPTY || b == zbuffer::EMPTY {
        return if a == b { 0 } else { u32::MAX };
    }
    a.abs_diff(b)
}

#[test]
fn gpu_depth_buffers_and_masks_equal_the_cpu_twin() {
    let g = gpu();
    let config = small_config(4);
    for (seed, mesh) in [cube(), open_box(), two_boxes(), sphere()]
        .into_iter()
        .enumerate()
    {
        let cloud = sample_surface(&mesh, 3000, seed as u64).unwrap();
        let poses = sample_cameras(&config, seed as u64).unwrap();
        let cams = cameras(&poses, &config);
        let r = raster(&config);
        let setup = zbuffer::setup_jobs(&mesh.positions, &mesh.triangles, &cams, r).unwrap();
        let jobs = &setup.jobs;
        let cams_t = zbuffer::upload_cameras(g, &cams).unwrap();
        let jobs_t = zbuffer::upload_jobs(g, jobs).unwrap();
        let planes_t = zbuffer::upload_planes(g, &setup.planes).unwrap();
        let pts = zbuffer::upload_points(g, &cloud.points).unwrap();
        let rects = zbuffer::upload_rects(g, &setup.rects).unwrap();
        let mut s = Stream::new(g);
        let depth = zbuffer::rasterize(&mut s, &cams_t, &jobs_t, jobs.len(), &rects, r).unwrap();
        let ids = zbuffer::resolve(&mut s, &jobs_t, jobs.len(), &depth, &rects, r).unwrap();
        let mask =
            zbuffer::visibility_mesh(&mut s, &cams_t, &pts, &ids, &planes_t, &rects, 0.004, r)
                .unwrap();
        s.submit().unwrap();
        let cpu_depth = zbuffer::cpu::rasterize(jobs, cams.len(), r);
        // Only each view's rectangle is cleared and used; the CPU twin is EMPTY outside it.
        let in_rect = inside_rects(&setup.rects, r);
        assert!(
            cpu_depth
                .iter()
                .zip(&in_rect)
                .all(|(&d, &inside)| inside || d == zbuffer::EMPTY),
            "{}: a pixel outside the rectangles was drawn",
            mesh.name
        );
        let keep = |buf: Vec<u32>| -> Vec<u32> {
            buf.into_iter()
                .zip(&in_rect)
                .map(|(d, &inside)| if inside { d } else { zbuffer::EMPTY })
                .collect()
        };
        let gpu_depth = keep(g.read_u32(&depth).unwrap());
        let drawn = cpu_depth.iter().filter(|&&d| d != zbuffer::EMPTY).count();
        assert!(drawn > 100, "{}: only {drawn} pixels drawn", mesh.name);
        let worst = gpu_depth
            .iter()
            .zip(&cpu_depth)
            .map(|(&a, &b)| ulps(a, b))
            .max()
            .unwrap();
        let differing = gpu_depth
            .iter()
            .zip(&cpu_depth)
            .filter(|(a, b)| a != b)
            .count();
        eprintln!(
            "{}: {} jobs, {drawn} pixels drawn, {differing} differ, worst {worst} ulp",
            mesh.name,
            jobs.len()
        );
        assert_eq!(worst, 0, "{}: depth buffers differ", mesh.name);
        let cpu_ids = zbuffer::cpu::resolve(jobs, &cpu_depth, r);
        assert_eq!(
            keep(g.read_u32(&ids).unwrap()),
            cpu_ids,
            "{}: front triangles",
            mesh.name
        );
        let cpu_mask =
            zbuffer::cpu::visibility_mesh(&cams, &cloud.points, &cpu_ids, &setup.planes, 0.004, r);
        let gpu_mask = g.read_u32(&mask).unwrap();
        let differing: u32 = gpu_mask
            .iter()
            .zip(&cpu_mask)
            .map(|(a, b)| (a ^ b).count_ones())
            .sum();
        assert_eq!(
            differing, 0,
            "{}: {differing} visibility bits differ",
            mesh.name
        );
    }
}

#[test]
fn splatting_matches_its_cpu_twin() {
    let g = gpu();
    let config = small_config(3);
    let mesh = open_box();
    let cloud = sample_surface(&mesh, 4000, 3).unwrap();
    let poses = sample_cameras(&config, 5).unwrap();
    let cams = cameras(&poses, &config);
    let r = raster(&config);
    let cams_t = zbuffer::upload_cameras(g, &cams).unwrap();
    let pts = zbuffer::upload_points(g, &cloud.points).unwrap();
    let rects = zbuffer::upload_rects(g, &zbuffer::full_rects(cams.len(), r)).unwrap();
    let mut s = Stream::new(g);
    let depth = zbuffer::splat(&mut s, &cams_t, &pts, 0.003, &rects, r).unwrap();
    let mask = zbuffer::visibility(&mut s, &cams_t, &pts, &depth, &rects, 0.004, r).unwrap();
    s.submit().unwrap();
    let cpu_depth = zbuffer::cpu::splat(&cams, &cloud.points, 0.003, r);
    assert_eq!(g.read_u32(&depth).unwrap(), cpu_depth);
    let cpu_mask = zbuffer::cpu::visibility(&cams, &cloud.points, &cpu_depth, 0.004, r);
    assert_eq!(g.read_u32(&mask).unwrap(), cpu_mask);
}

/// Fraction of (view, point) decisions on which two visibility sets agree.
fn agreement(points: usize, a: &[Vec<u32>], b: &[Vec<u32>]) -> f64 {
    let mut same = 0usize;
    let (mut only_a, mut only_b) = (0usize, 0usize);
    for (x, y) in a.iter().zip(b) {
        let mut in_x = vec![false; points];
        for &i in x {
            in_x[i as usize] = true;
        }
        let mut in_y = vec![false; points];
        for &i in y {
            in_y[i as usize] = true;
        }
        same += in_x.iter().zip(&in_y).filter(|(p, q)| p == q).count();
        only_a += in_x.iter().zip(&in_y).filter(|(p, q)| **p && !**q).count();
        only_b += in_x.iter().zip(&in_y).filter(|(p, q)| !**p && **q).count();
    }
    eprintln!("  disagreements: {only_a} visible only to the first, {only_b} only to the second");
    same as f64 / (points * a.len()) as f64
}

#[test]
fn zbuffer_visibility_agrees_with_ray_casting() {
    let g = gpu();
    let mut config = ViewConfig {
        views: 5,
        ..ViewConfig::default()
    };
    for (seed, mesh) in [sphere(), open_box(), two_boxes(), cube()]
        .into_iter()
        .enumerate()
    {
        if mesh.name == "two_boxes" {
            config.azimuth_deg = [-25.0, 25.0]; // the near box hides part of the far one
            config.elevation_deg = [0.0, 20.0];
        }
        let cloud = sample_surface(&mesh, 20_000, seed as u64).unwrap();
        let views = partial_views(g, &mesh, &cloud, &config, seed as u64).unwrap();
        let poses: Vec<CameraPose> = views.iter().map(|v| v.camera).collect();
        let gpu_sets: Vec<Vec<u32>> = views.iter().map(|v| v.visible.clone()).collect();
        let rays = cpu::ray_cast_visibility(&mesh, &cloud.points, &poses, &config).unwrap();
        let a = agreement(cloud.len(), &gpu_sets, &rays);
        let fractions: Vec<String> = gpu_sets
            .iter()
            .map(|s| format!("{:.2}", s.len() as f64 / cloud.len() as f64))
            .collect();
        eprintln!(
            "{}: z-buffer vs ray casting agreement {:.4} over {} views x {} points; visible fractions {fractions:?}",
            mesh.name,
            a,
            views.len(),
            cloud.len()
        );
        assert!(a >= 0.99, "{}: agreement {a}", mesh.name);
    }
}

#[test]
fn point_splatting_agrees_with_ray_casting() {
    let g = gpu();
    let config = ViewConfig {
        views: 4,
        ..ViewConfig::default()
    };
    let mesh = sphere();
    let cloud = sample_surface(&mesh, 20_000, 9).unwrap();
    let views = partial_views_of_points(g, &cloud, &config, 2).unwrap();
    let poses: Vec<CameraPose> = views.iter().map(|v| v.camera).collect();
    let sets: Vec<Vec<u32>> = views.iter().map(|v| v.visible.clone()).collect();
    let rays = cpu::ray_cast_visibility(&mesh, &cloud.points, &poses, &config).unwrap();
    let a = agreement(cloud.len(), &sets, &rays);
    eprintln!("sphere: splatting vs ray casting agreement {a:.4}");
    // Splats are discs at one depth (pushed back by twice their radius): on
    // surfaces seen at grazing angles a neighbour's disc still lies more than the
    // tolerance in front of a point (measured 0.908 here).
    assert!(a >= 0.88, "agreement {a}");
}

#[test]
fn views_are_never_empty_or_total_and_are_deterministic() {
    let g = gpu();
    let config = ViewConfig::default();
    for mesh in [sphere(), open_box(), cube()] {
        let cloud = sample_surface(&mesh, 5000, 1).unwrap();
        let views = partial_views(g, &mesh, &cloud, &config, 7).unwrap();
        assert_eq!(views.len(), 10);
        for (v, view) in views.iter().enumerate() {
            let n = view.visible.len();
            assert!(
                n > 0 && n < cloud.len(),
                "{} view {v}: {n} visible",
                mesh.name
            );
            assert!(view.visible.windows(2).all(|w| w[0] < w[1]), "ascending");
            let part = view.extract(&cloud);
            assert_eq!(part.len(), n);
        }
        assert_eq!(views, partial_views(g, &mesh, &cloud, &config, 7).unwrap());
        assert_ne!(views, partial_views(g, &mesh, &cloud, &config, 8).unwrap());
    }
}

#[test]
fn a_view_that_sees_nothing_is_an_error_naming_mesh_and_view() {
    let g = gpu();
    let mesh = cube();
    // Cameras at +x (azimuth 0, elevation 0) look towards -x; these points lie behind them.
    let cloud = LabelledCloud {
        points: vec![[5.0, 0.0, 0.0], [6.0, 0.1, 0.0]],
        parts: vec![Part::Body; 2],
    };
    let config = ViewConfig {
        views: 2,
        azimuth_deg: [0.0, 0.0],
        elevation_deg: [0.0, 0.0],
        ..ViewConfig::default()
    };
    let err = partial_views(g, &mesh, &cloud, &config, 0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("'cube'") && err.contains("view 0"), "{err}");
}

#[test]
fn a_camera_inside_the_object_is_an_error_naming_mesh_and_view() {
    let g = gpu();
    let big = fixtures::voxel_mesh("big_box", &[[0, 0, 0]], 4.0, [-2.0, -2.0, -2.0]);
    let cloud = sample_surface(&big, 1000, 0).unwrap();
    let err = partial_views(g, &big, &cloud, &ViewConfig::default(), 0)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("'big_box'") && err.contains("view 0") && err.contains("inside"),
        "{err}"
    );
    assert!(views::is_inside(&big, [0.5, 0.2, 0.1]));
    assert!(!views::is_inside(&big, [2.5, 0.2, 0.1]));
    // Outside an open box, and inside its cavity (which is outside the solid).
    assert!(!views::is_inside(&open_box(), [0.0, 0.0, 0.3]));
    assert!(!views::is_inside(&open_box(), [0.0, 0.0, 0.0]));
    assert!(views::is_inside(&cube(), [0.01, 0.02, -0.03]));
}

#[test]
fn camera_convention_is_opencv_looking_at_the_origin() {
    let config = ViewConfig::default();
    let k = config.intrinsics;
    for pose in sample_cameras(&config, 3).unwrap() {
        let cam = pose.zbuffer_camera(&k);
        // The origin is straight ahead, at the principal point.
        let o = cam.to_camera([0.0, 0.0, 0.0]);
        let dist = pose.position.iter().map(|c| c * c).sum::<f32>().sqrt();
        assert!((o[2] - dist).abs() < 1e-5 && o[0].abs() < 1e-5 && o[1].abs() < 1e-5);
        assert!((0.6..=1.2).contains(&dist));
        // Object +z is up in the image: smaller v.
        let up = cam.to_camera([0.0, 0.0, 0.05]);
        assert!(
            up[1] < -0.01,
            "object +z must point to image up, got y = {}",
            up[1]
        );
        // The matrix is camera -> object: it maps the camera origin to the position
        // and the optical axis towards the object origin.
        let m = pose.matrix();
        for (i, (row, position)) in m.iter().zip(pose.position).enumerate() {
            assert_eq!(row[3], position);
            let ahead = row[2] * dist + row[3];
            assert!(ahead.abs() < 1e-5, "row {i}: {ahead}");
        }
        let q = pose.rotation;
        let norm = q.iter().map(|c| c * c).sum::<f32>();
        assert!((norm - 1.0).abs() < 1e-5);
    }
}

#[test]
fn bad_configs_are_clear_errors() {
    let cases: Vec<(ViewConfig, &str)> = vec![
        (
            ViewConfig {
                views: 0,
                ..Default::default()
            },
            "views = 0",
        ),
        (
            ViewConfig {
                azimuth_deg: [10.0, 0.0],
                ..Default::default()
            },
            "azimuth_deg",
        ),
        (
            ViewConfig {
                distance_m: [1.0, 0.5],
                ..Default::default()
            },
            "distance_m",
        ),
        (
            ViewConfig {
                elevation_deg: [0.0, 90.0],
                ..Default::default()
            },
            "elevation_deg",
        ),
        (
            ViewConfig {
                depth_tolerance_m: 0.0,
                ..Default::default()
            },
            "depth_tolerance_m",
        ),
        (
            ViewConfig {
                depth_tolerance_m: f32::NAN,
                ..Default::default()
            },
            "depth_tolerance_m",
        ),
        (
            ViewConfig {
                intrinsics: Intrinsics {
                    fx: -1.0,
                    ..Default::default()
                },
                ..Default::default()
            },
            "fx",
        ),
        (
            ViewConfig {
                intrinsics: Intrinsics {
                    width: 0,
                    ..Default::default()
                },
                ..Default::default()
            },
            "empty",
        ),
        (
            ViewConfig {
                near_m: 0.0,
                ..Default::default()
            },
            "near_m",
        ),
    ];
    for (config, needle) in cases {
        let err = config.validate().unwrap_err().to_string();
        assert!(err.contains(needle), "expected '{needle}' in: {err}");
        assert!(sample_cameras(&config, 0).is_err());
    }
    ViewConfig::default().validate().unwrap();
    // New fields have serde defaults: an old config without them still parses.
    let old: ViewConfig = serde_json::from_str(r#"{"views": 3}"#).unwrap();
    assert_eq!(old.near_m, ViewConfig::default().near_m);
}

#[test]
fn bad_meshes_are_clear_errors() {
    let g = gpu();
    let mut mesh = cube();
    let cloud = sample_surface(&mesh, 100, 0).unwrap();
    mesh.positions[3][1] = f32::NAN;
    let err = partial_views(g, &mesh, &cloud, &ViewConfig::default(), 0).unwrap_err();
    assert!(err.to_string().contains("vertex 3"), "{err}");
    let mut mesh = cube();
    mesh.triangles[5][2] = 999;
    let err = views::check_mesh(&mesh).unwrap_err();
    assert!(err.to_string().contains("triangle 5"), "{err}");
}

/// The issue's check on the real inputs: one catalogue instance per category,
/// GPU z-buffer visibility vs parry3d ray casting, never empty or total.
#[test]
fn catalogue_views_agree_with_ray_casting() {
    let g = gpu();
    let config = ViewConfig {
        views: 3,
        ..ViewConfig::default()
    };
    for (k, category) in mechknow::data::Category::ALL.into_iter().enumerate() {
        let mesh = mechknow::data::catalogue::instance(category, 1, 3).unwrap();
        let cloud = sample_surface(&mesh, 8_000, k as u64).unwrap();
        let views = partial_views(g, &mesh, &cloud, &config, k as u64).unwrap();
        let poses: Vec<CameraPose> = views.iter().map(|v| v.camera).collect();
        let gpu_sets: Vec<Vec<u32>> = views.iter().map(|v| v.visible.clone()).collect();
        for s in &gpu_sets {
            assert!(
                !s.is_empty() && s.len() < cloud.len(),
                "{}: empty or total view",
                mesh.name
            );
        }
        let rays = cpu::ray_cast_visibility(&mesh, &cloud.points, &poses, &config).unwrap();
        let a = agreement(cloud.len(), &gpu_sets, &rays);
        eprintln!("{}: z-buffer vs ray casting agreement {a:.4}", mesh.name);
        assert!(a >= 0.99, "{}: agreement {a}", mesh.name);
    }
}
