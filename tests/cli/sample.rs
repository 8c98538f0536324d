//! `mechknow sample --fps`: end to end through the binary.

use crate::common;
use std::process::Command;

use mechknow::io::ply::{self, Format, PointCloud, PropertyType};
use mechknow::ops::fps;

fn mechknow() -> Command {
    Command::new(env!("CARGO_BIN_EXE_mechknow"))
}

fn cloud(n: usize) -> (PointCloud, Vec<f32>) {
    let xyz = common::Rng::new(3).vec(n * 3, -0.2, 0.2);
    let mut c = PointCloud::from_xyz(&xyz);
    c.push_property(
        "red",
        PropertyType::U8,
        (0..n).map(|i| (i % 256) as f64).collect(),
    )
    .unwrap();
    c.push_property(
        "label",
        PropertyType::I32,
        (0..n).map(|i| i as f64).collect(),
    )
    .unwrap();
    (c, xyz)
}

#[test]
fn sample_keeps_fps_points_and_their_properties() {
    let dir = tempfile::tempdir().unwrap();
    let n = 500;
    let (c, xyz) = cloud(n);
    for (format, name) in [
        (Format::Ascii, "in_ascii.ply"),
        (Format::BinaryLittleEndian, "in_bin.ply"),
    ] {
        let input = dir.path().join(name);
        ply::write_ply_file(&c, format, &input).unwrap();
        let output = dir.path().join(format!("out_{name}"));
        let out = mechknow()
            .args(["sample", "--fps", "64"])
            .arg(&input)
            .arg(&output)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{stderr}");
        assert!(
            stderr.contains("adapter: "),
            "the adapter is printed: {stderr}"
        );
        let bytes = std::fs::read(&output).unwrap();
        let header = String::from_utf8_lossy(&bytes[..40]);
        let want_fmt = if format == Format::Ascii {
            "format ascii"
        } else {
            "format binary_little_endian"
        };
        assert!(
            header.contains(want_fmt),
            "output keeps the input format: {header}"
        );
        let got = ply::read_ply(&bytes).unwrap();
        assert_eq!(got.len(), 64);
        let want = fps::cpu::farthest_point_sampling(&xyz, 1, n, 64);
        let labels: Vec<u32> = got
            .column("label")
            .unwrap()
            .iter()
            .map(|&v| v as u32)
            .collect();
        assert_eq!(
            labels, want,
            "kept rows are the FPS picks, in order, index 0 first"
        );
        let red = got.column("red").unwrap();
        for (r, &i) in red.iter().zip(&want) {
            assert_eq!(*r as usize, i as usize % 256);
        }
    }
}

#[test]
fn sample_reports_bad_input_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let (c, _) = cloud(10);
    let good = dir.path().join("good.ply");
    ply::write_ply_file(&c, Format::BinaryLittleEndian, &good).unwrap();
    let out_path = dir.path().join("out.ply");

    let run = |args: &[&std::ffi::OsStr]| {
        let out = mechknow().args(args).output().unwrap();
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let err = run(&[
        "sample".as_ref(),
        "--fps".as_ref(),
        "11".as_ref(),
        good.as_os_str(),
        out_path.as_os_str(),
    ]);
    assert!(
        err.contains("--fps 11") && err.contains("10 points"),
        "{err}"
    );
    assert!(!out_path.exists());

    let missing = dir.path().join("missing.ply");
    let err = run(&[
        "sample".as_ref(),
        "--fps".as_ref(),
        "4".as_ref(),
        missing.as_os_str(),
        out_path.as_os_str(),
    ]);
    assert!(err.contains("missing.ply"), "{err}");

    let truncated = dir.path().join("truncated.ply");
    let bytes = std::fs::read(&good).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() - 7]).unwrap();
    let err = run(&[
        "sample".as_ref(),
        "--fps".as_ref(),
        "4".as_ref(),
        truncated.as_os_str(),
        out_path.as_os_str(),
    ]);
    assert!(
        err.contains("truncated.ply") && err.to_lowercase().contains("truncated"),
        "{err}"
    );

    let nan = dir.path().join("nan.ply");
    std::fs::write(&nan, "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\nnan 1 2\n").unwrap();
    let err = run(&[
        "sample".as_ref(),
        "--fps".as_ref(),
        "1".as_ref(),
        nan.as_os_str(),
        out_path.as_os_str(),
    ]);
    assert!(err.contains("nan.ply") && err.contains("1"), "{err}");
    assert!(!out_path.exists(), "no output on error");
}

#[test]
fn every_command_has_help() {
    for args in [
        vec!["--help"],
        vec!["sample", "--help"],
        vec!["bench", "--help"],
        vec!["adapters", "--help"],
    ] {
        let out = mechknow().args(&args).output().unwrap();
        assert!(out.status.success(), "{args:?}");
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("Usage"),
            "{args:?}"
        );
    }
    let out = Command::new(env!("CARGO_BIN_EXE_gpu-train"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
}
