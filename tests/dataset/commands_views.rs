//! `write_views` and `mechknow views`: files, sidecars, re-projection.

use crate::common;
use mechknow::commands::views::write_views;
use mechknow::data::surface::sample_surface;
use mechknow::data::views::{fixtures, ViewConfig};
use mechknow::io::ply::read_ply_file;

#[test]
fn write_views_writes_ply_and_sidecars_whose_points_reproject_into_the_image() {
    let g = common::gpu();
    let mesh = fixtures::uv_sphere("test sphere", 0.1, 16, 24);
    let cloud = sample_surface(&mesh, 4000, 2).unwrap();
    let config = ViewConfig {
        views: 3,
        ..ViewConfig::default()
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("views");
    let paths = write_views(g, &mesh, &cloud, &config, 4, &out).unwrap();
    assert_eq!(paths.len(), 6);
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        [
            "test_sphere_view00.json",
            "test_sphere_view00.ply",
            "test_sphere_view01.json",
            "test_sphere_view01.ply",
            "test_sphere_view02.json",
            "test_sphere_view02.ply"
        ]
    );
    for v in 0..3 {
        let ply = read_ply_file(&out.join(format!("test_sphere_view{v:02}.ply"))).unwrap();
        let text =
            std::fs::read_to_string(out.join(format!("test_sphere_view{v:02}.json"))).unwrap();
        let side: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(side["mesh"], "test sphere");
        assert_eq!(side["points"].as_u64().unwrap() as usize, ply.len());
        assert!(ply.len() > 100 && ply.len() < cloud.len());
        assert!(ply
            .column("part")
            .is_some_and(|p| p.iter().all(|&x| x == 0.0)));
        let k = &side["intrinsics"];
        let f = |v: &serde_json::Value| v.as_f64().unwrap();
        let (fx, fy, cx, cy) = (f(&k["fx"]), f(&k["fy"]), f(&k["cx"]), f(&k["cy"]));
        let (w, h) = (f(&side["image_size"][0]), f(&side["image_size"][1]));
        let m = &side["camera_to_mesh"]["matrix"];
        let r = |i: usize, j: usize| f(&m[i][j]);
        let q = &side["camera_to_mesh"]["quaternion_xyzw"];
        let norm: f64 = (0..4).map(|i| f(&q[i]) * f(&q[i])).sum();
        assert!((norm - 1.0).abs() < 1e-5);
        let xyz = ply.xyz_f32().unwrap();
        for p in xyz.chunks(3) {
            // p_cam = R^T (p - t), R and t from the camera -> mesh matrix.
            let d: Vec<f64> = (0..3).map(|i| p[i] as f64 - r(i, 3)).collect();
            let c: Vec<f64> = (0..3)
                .map(|j| (0..3).map(|i| r(i, j) * d[i]).sum())
                .collect();
            assert!(c[2] > 0.05, "point behind the camera: {c:?}");
            let u = fx * c[0] / c[2] + cx;
            let vv = fy * c[1] / c[2] + cy;
            assert!(
                (-0.5..w - 0.5).contains(&u) && (-0.5..h - 0.5).contains(&vv),
                "({u}, {vv}) outside the image"
            );
        }
    }
}

#[test]
fn views_command_reports_a_missing_mesh_and_a_bad_category() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.obj");
    let run = |category: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_mechknow"))
            .args([
                "views",
                missing.to_str().unwrap(),
                "--category",
                category,
                "--out",
            ])
            .arg(dir.path().join("out"))
            .output()
            .unwrap()
    };
    let out = run("cup");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("nope.obj"), "{stderr}");
    let out = run("spaceship");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("spaceship"),
        "{stderr}"
    );
}

#[test]
fn views_command_takes_a_mesh_with_defects_and_warns() {
    // 64 box triangles, a fin on one edge, a zero-area sliver, a repeated corner.
    let mesh = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/defects_potato.obj");
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_mechknow"))
        .args(["views", mesh, "--category", "food", "--views", "2"])
        .args(["--points", "2000", "--out"])
        .arg(dir.path().join("out"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    for needle in [
        "defects_potato.obj: dropped 2 of 67 triangles as degenerate",
        "dropped 1 vertex that no triangle uses",
        "1 edge is shared by more than two triangles",
    ] {
        assert!(stderr.contains(needle), "'{needle}' not in: {stderr}");
    }
    let written = std::fs::read_dir(dir.path().join("out")).unwrap().count();
    assert_eq!(written, 4, "two PLY views and two sidecars");
}
