//! Inference inputs: PCD/PLY cloud files, instance splitting, RGB-D unprojection,
//! scan import, candidate pairs, and every bad-input error of inference inputs.

use std::path::{Path, PathBuf};

use mechknow::data::resample::{resample_indices, Padding};
use mechknow::data::scan::load_scan;
use mechknow::data::{Category, Part};
use mechknow::infer::candidates::{candidates, pair_input, transform_points, Candidate};
use mechknow::infer::input::{
    load_scene, load_scene_with_report, objects_from_clouds, objects_from_instance_cloud,
    objects_from_rgbd, ObjectCloud, Pinhole, SceneInput, SceneObjects, MIN_OBJECT_POINTS,
};
use mechknow::infer::{Pose, BASE_FRAME, CAMERA_FRAME};
use mechknow::io::cloud::{read_cloud, PointCloud};
use mechknow::io::pcd::{
    lzf_compress, lzf_decompress, read_pcd, write_pcd, write_pcd_file, PcdData,
};
use mechknow::io::ply;
use proptest::prelude::*;

const KINDS: [PcdData; 3] = [PcdData::Ascii, PcdData::Binary, PcdData::BinaryCompressed];

fn sample_cloud(n: usize, seed: u32) -> PointCloud {
    let f = |i: usize, k: u32| {
        (((i as u32).wrapping_mul(2654435761) ^ seed.wrapping_add(k)) % 10_000) as f32 / 997.0 - 5.0
    };
    PointCloud {
        xyz: (0..n).map(|i| [f(i, 1), f(i, 2), f(i, 3)]).collect(),
        rgb: Some(
            (0..n)
                .map(|i| [(i * 7) as u8, (i * 13) as u8, 255 - i as u8])
                .collect(),
        ),
        label: Some((0..n).map(|i| i as i64 % 5 - 1).collect()),
        label_name: Some("label".into()),
        skipped_non_finite: 0,
    }
}

fn pcd_bytes(cloud: &PointCloud, kind: PcdData) -> Vec<u8> {
    let mut out = Vec::new();
    write_pcd(cloud, kind, &mut out).unwrap();
    out
}

fn err_text<T: std::fmt::Debug>(r: mechknow::Result<T>) -> String {
    r.expect_err("expected an error").to_string()
}

#[test]
fn pcd_round_trip_each_data_kind() {
    let dir = tempfile::tempdir().unwrap();
    let cloud = sample_cloud(300, 9);
    for kind in KINDS {
        let path = dir.path().join(format!("c_{}.pcd", kind.name()));
        write_pcd_file(&cloud, kind, &path).unwrap();
        let back = read_cloud(&path).unwrap();
        assert_eq!(back, cloud, "{kind:?}");
        // Without colour and label too.
        let bare = PointCloud {
            xyz: cloud.xyz.clone(),
            ..Default::default()
        };
        assert_eq!(
            read_pcd(&pcd_bytes(&bare, kind)).unwrap().cloud,
            bare,
            "{kind:?}"
        );
    }
    // Non-finite points are written, then skipped (and counted) on reading.
    let mut holes = sample_cloud(5, 2);
    holes.xyz[1] = [f32::NAN, 0.0, 0.0];
    holes.xyz[3][2] = f32::INFINITY;
    for kind in KINDS {
        let back = read_pcd(&pcd_bytes(&holes, kind)).unwrap().cloud;
        assert_eq!(back.skipped_non_finite, 2, "{kind:?}");
        assert_eq!(
            back.xyz,
            [holes.xyz[0], holes.xyz[2], holes.xyz[4]],
            "{kind:?}"
        );
        let want_rgb = holes.rgb.as_ref().map(|c| vec![c[0], c[2], c[4]]);
        assert_eq!(back.rgb, want_rgb, "{kind:?}");
    }
    // Compressed bodies really are compressed for repetitive data.
    let flat = PointCloud {
        xyz: vec![[0.5, 0.25, 1.0]; 1000],
        ..Default::default()
    };
    assert!(pcd_bytes(&flat, PcdData::BinaryCompressed).len() < 1000);
}

#[test]
fn lzf_known_vectors() {
    // Hand-encoded per the liblzf format: literal run "abc" (ctrl 2), then a back
    // reference of length 9 (ctrl 7 << 5 plus extension byte 0) at distance 3 (byte 2).
    let stream = [0x02, b'a', b'b', b'c', 0xE0, 0x00, 0x02];
    assert_eq!(lzf_decompress(&stream, 12).unwrap(), b"abcabcabcabc");
    // Short form: "a" then a length-3 reference at distance 1 (overlapping run).
    assert_eq!(
        lzf_decompress(&[0x00, b'a', 0x20, 0x00], 4).unwrap(),
        b"aaaa"
    );
    // Corrupt streams: reference before the start, truncated literal, wrong size.
    assert!(lzf_decompress(&[0x00, b'a', 0x20, 0x05], 4).is_err());
    assert!(lzf_decompress(&[0x05, b'a', b'b'], 6).is_err());
    assert!(lzf_decompress(&stream, 11).is_err());
    assert!(lzf_decompress(&stream, 13).is_err());
    assert!(lzf_decompress(&[0xE0], 12).is_err());
    assert!(lzf_decompress(&stream, usize::MAX).is_err());
    let data: Vec<u8> = (0..3000u32)
        .flat_map(|i| ((i / 3) % 50).to_le_bytes())
        .collect();
    assert_eq!(
        lzf_decompress(&lzf_compress(&data), data.len()).unwrap(),
        data
    );
}

#[test]
fn organised_pcd_with_nan_points_and_old_headers() {
    let text =
        "# organised\nVERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
        WIDTH 3\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 6\nDATA ascii\n\
        1 2 3 255\nnan nan nan 0\n4 5 6 16711680\nNaN 1 2 0\n7 8 9 65280\n0 0 0 4.2108e6\n";
    let p = read_pcd(text.as_bytes()).unwrap();
    assert_eq!((p.header.width, p.header.height), (3, 2));
    assert_eq!(p.cloud.skipped_non_finite, 2);
    assert_eq!(
        p.cloud.xyz,
        vec![[1., 2., 3.], [4., 5., 6.], [7., 8., 9.], [0.; 3]]
    );
    // Integer tokens are the packed u32 (PCL's ascii writer); a float token's f32 bits.
    let bits = 4.2108e6f32.to_bits();
    let packed = [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8];
    assert_eq!(
        p.cloud.rgb.unwrap(),
        vec![[0, 0, 255], [255, 0, 0], [0, 255, 0], packed]
    );
    // Headers as hand-written by other tools: indented lines, trailing spaces, VIEWPOINT
    // before WIDTH, packed colour as a signed integer type or as a `%e` float.
    let tools = "  # written by a script\n  VERSION 0.7\n  FIELDS x y z rgb\n  SIZE 4 4 4 4\n  TYPE F F F I\n  \
        COUNT 1 1 1 1\n  VIEWPOINT 0.5 0 0 1 0 0 0\n  WIDTH 2 \n  HEIGHT 1\n  POINTS 2 \n  DATA ascii\n\
        0.100000 0.200000 0.300000 16711935\n1 1 1 -1\n";
    let p = read_pcd(tools.as_bytes()).unwrap();
    assert_eq!(p.cloud.rgb.unwrap(), vec![[255, 0, 255], [255, 255, 255]]);
    assert_eq!(
        p.header.viewpoint,
        Some([0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    );
    let bits = 1.0e-39f32.to_bits();
    let e_float = "FIELDS x y z rgb\nPOINTS 1\nDATA ascii\n1 2 3 1.000000e-39\n";
    let p = read_pcd(e_float.as_bytes()).unwrap();
    assert_eq!(
        p.cloud.rgb.unwrap(),
        vec![[(bits >> 16) as u8, (bits >> 8) as u8, bits as u8]]
    );
    // v0.5 style: COLUMNS, no SIZE/TYPE/COUNT/WIDTH/HEIGHT (all float32, unorganised).
    let old = "COLUMNS x y z\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n";
    let p = read_pcd(old.as_bytes()).unwrap();
    assert_eq!(p.cloud.xyz, vec![[1., 2., 3.], [4., 5., 6.]]);
    assert_eq!((p.header.width, p.header.height), (2, 1));
    // Extra fields of any size and count are skipped; integer label types; float labels.
    let mixed = "VERSION 0.7\nFIELDS normal x _ y z instance\nSIZE 4 8 1 4 2 8\nTYPE F F U F I F\n\
        COUNT 3 1 5 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n\
        0 0 1 1.5 1 2 3 4 5 2.5 -3 7\n0 0 1 -1 0 0 0 0 0 0 4 2\n";
    let p = read_pcd(mixed.as_bytes()).unwrap().cloud;
    assert_eq!(p.xyz, vec![[1.5, 2.5, -3.0], [-1.0, 0.0, 4.0]]);
    assert_eq!(p.label, Some(vec![7, 2]));
    assert_eq!(p.label_name.as_deref(), Some("instance"));
}

#[test]
fn pcd_binary_packed_float_rgb_and_integer_xyz() {
    // Hand-built binary body: x y z as I 2, rgb as F 4 holding packed bits, label U 1.
    let mut bytes = b"VERSION 0.7\nFIELDS x y z rgb label\nSIZE 2 2 2 4 1\nTYPE I I I F U\nCOUNT 1 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n".to_vec();
    for (xyz, rgb, label) in [
        ([1i16, -2, 3], 0x00FF_8001u32, 4u8),
        ([5, 6, -7], 0x0001_0203, 200),
    ] {
        for v in xyz {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&f32::from_bits(rgb).to_le_bytes());
        bytes.push(label);
    }
    let p = read_pcd(&bytes).unwrap().cloud;
    assert_eq!(p.xyz, vec![[1., -2., 3.], [5., 6., -7.]]);
    assert_eq!(p.rgb, Some(vec![[255, 128, 1], [1, 2, 3]]));
    assert_eq!(p.label, Some(vec![4, 200]));
}

#[test]
fn pcd_errors_name_the_header_line_point_and_file() {
    let bad = |text: &str| read_pcd(text.as_bytes()).unwrap_err().to_string();
    let e = bad("FIELDS x y z\nWIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA ascii\n");
    assert!(e.contains("line 4") && e.contains("POINTS 3"), "{e}");
    let e = bad("FIELDS x y z\nSIZE 4 4\nPOINTS 1\nDATA ascii\n1 2 3\n");
    assert!(
        e.contains("line 2") && e.contains("SIZE has 2 values"),
        "{e}"
    );
    let e = bad("FIELDS x y\nPOINTS 1\nDATA ascii\n1 2\n");
    assert!(e.contains("line 1") && e.contains("'z'"), "{e}");
    let e = bad("FIELDS x y z\nPOINTS 2\nDATA ascii\n1 2 3\n1 2\n");
    assert!(e.contains("point 1") && e.contains("line 5"), "{e}");
    let e = bad("FIELDS x y z\nPOINTS 3\nDATA ascii\n1 2 3\n");
    assert!(e.contains("point 1") && e.contains("ends after 1"), "{e}");
    let e = bad("FIELDS x y z label\nTYPE F F F F\nPOINTS 1\nDATA ascii\n1 2 3 0.5\n");
    assert!(e.contains("point 0") && e.contains("label = 0.5"), "{e}");
    let e = bad("FIELDS x y z\nPOINTS 1\nDATA lzma\n");
    assert!(e.contains("line 3"), "{e}");
    let e = bad("FIELDS x y z\nPOINTS 1\n");
    assert!(e.contains("no DATA"), "{e}");
    let mut bin = pcd_bytes(&sample_cloud(20, 1), PcdData::Binary);
    bin.truncate(bin.len() - 30);
    let e = read_pcd(&bin).unwrap_err().to_string();
    assert!(e.contains("point 18") && e.contains("truncated"), "{e}");

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("broken.pcd");
    std::fs::write(
        &path,
        "FIELDS x y z\nWIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA ascii\n",
    )
    .unwrap();
    let e = err_text(read_cloud(&path));
    assert!(e.contains("broken.pcd") && e.contains("line 4"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn pcd_round_trip_random(n in 0usize..60, seed in any::<u32>(), kind in 0usize..3, colour in any::<bool>()) {
        let mut cloud = sample_cloud(n, seed);
        if !colour {
            cloud.rgb = None;
        }
        let back = read_pcd(&pcd_bytes(&cloud, KINDS[kind])).unwrap().cloud;
        prop_assert_eq!(back, cloud);
    }
}

/// Byte overwrites, an optional removed range and an optional truncation.
type Damage = (
    Vec<(prop::sample::Index, u8)>,
    Option<(prop::sample::Index, usize)>,
    Option<prop::sample::Index>,
);

fn damage_strategy() -> impl Strategy<Value = Damage> {
    (
        prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
        prop::option::of((any::<prop::sample::Index>(), 1usize..16)),
        prop::option::of(any::<prop::sample::Index>()),
    )
}

/// Damages a valid file; the reader must return Ok or Err, and an undamaged file
/// must read back exactly.
fn damage_and_read(
    kind: PcdData,
    n: usize,
    (flips, removal, cut): Damage,
) -> Result<(), TestCaseError> {
    let cloud = sample_cloud(n, 3);
    let mut bytes = pcd_bytes(&cloud, kind);
    let intact = flips.is_empty() && removal.is_none() && cut.is_none();
    for (at, value) in flips {
        let i = at.index(bytes.len());
        bytes[i] = value;
    }
    if let Some((at, len)) = removal {
        let start = at.index(bytes.len());
        bytes.drain(start..(start + len).min(bytes.len()));
    }
    if let Some(cut) = cut {
        bytes.truncate(cut.index(bytes.len() + 1));
    }
    let result = read_pcd(&bytes);
    if intact {
        prop_assert_eq!(result.unwrap().cloud, cloud);
    }
    Ok(())
}

// Thousands of damaged files per DATA kind: the reader returns Ok or Err, never panics.
proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn pcd_ascii_never_panics_on_damaged_files(n in 0usize..24, damage in damage_strategy()) {
        damage_and_read(PcdData::Ascii, n, damage)?;
    }

    #[test]
    fn pcd_binary_never_panics_on_damaged_files(n in 0usize..24, damage in damage_strategy()) {
        damage_and_read(PcdData::Binary, n, damage)?;
    }

    #[test]
    fn pcd_compressed_never_panics_on_damaged_files(n in 0usize..24, damage in damage_strategy()) {
        damage_and_read(PcdData::BinaryCompressed, n, damage)?;
    }

    #[test]
    fn pcd_reader_never_panics_on_header_edits(
        kind in 0usize..3,
        line in 0usize..11,
        replacement in "[A-Z]{0,6} ?[-0-9a-z_.]{0,12}( [0-9]{1,3}){0,4}",
    ) {
        let bytes = pcd_bytes(&sample_cloud(8, 5), KINDS[kind]);
        let header_end = bytes.windows(5).position(|w| w == b"DATA ").unwrap();
        let body_start = header_end + bytes[header_end..].iter().position(|&b| b == b'\n').unwrap() + 1;
        let head = std::str::from_utf8(&bytes[..body_start]).unwrap();
        let mut lines: Vec<String> = head.lines().map(str::to_string).collect();
        let k = line % lines.len();
        lines[k] = replacement;
        let mut edited = lines.join("\n").into_bytes();
        edited.push(b'\n');
        edited.extend_from_slice(&bytes[body_start..]);
        let _ = read_pcd(&edited);
    }

    #[test]
    fn lzf_decompress_never_panics(data in prop::collection::vec(any::<u8>(), 0..200), len in 0usize..600) {
        let _ = lzf_decompress(&data, len);
    }
}

fn write_ply_xyz(path: &Path, xyz: &[[f32; 3]]) {
    let flat: Vec<f32> = xyz.iter().flatten().copied().collect();
    ply::write_ply_file(
        &ply::PointCloud::from_xyz(&flat),
        ply::Format::BinaryLittleEndian,
        path,
    )
    .unwrap();
}

fn grid(n: usize, offset: f32) -> Vec<[f32; 3]> {
    (0..n)
        .map(|i| [offset + (i % 4) as f32 * 0.01, (i / 4) as f32 * 0.01, 1.0])
        .collect()
}

#[test]
fn clouds_per_object_and_ply_pcd_dispatch() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("cup.ply");
    let b = dir.path().join("bowl.pcd");
    // A PCD file with a .ply-less name is recognised by its header.
    let c = dir.path().join("plate.cloud");
    write_ply_xyz(&a, &grid(12, 0.0));
    let pcd = PointCloud {
        xyz: grid(15, 1.0),
        ..Default::default()
    };
    write_pcd_file(&pcd, PcdData::BinaryCompressed, &b).unwrap();
    write_pcd_file(&pcd, PcdData::Ascii, &c).unwrap();
    let scene = objects_from_clouds(&[a.clone(), b.clone(), c]).unwrap();
    assert_eq!(scene.frame, CAMERA_FRAME);
    let names: Vec<&str> = scene.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["cup.ply", "bowl.pcd", "plate.cloud"]);
    assert_eq!(scene.objects[0].points, grid(12, 0.0));
    assert_eq!(scene.objects[1].points, grid(15, 1.0));
    assert_eq!(
        load_scene(&SceneInput::Clouds(vec![a, b]))
            .unwrap()
            .objects
            .len(),
        2
    );
}

#[test]
fn instance_cloud_is_split_and_background_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene.pcd");
    let mut xyz = Vec::new();
    let mut label = Vec::new();
    for (id, n) in [(0i64, 7usize), (2, 11), (-1, 3), (1, 10), (2, 4)] {
        for i in 0..n {
            xyz.push([id as f32, i as f32, 1.0]);
            label.push(id);
        }
    }
    let cloud = PointCloud {
        xyz,
        label: Some(label),
        label_name: Some("instance".into()),
        ..Default::default()
    };
    write_pcd_file(&cloud, PcdData::Binary, &path).unwrap();
    let scene = objects_from_instance_cloud(&path).unwrap();
    let summary: Vec<(&str, usize)> = scene
        .objects
        .iter()
        .map(|o| (o.name.as_str(), o.points.len()))
        .collect();
    assert_eq!(
        summary,
        [("scene.pcd:instance 1", 10), ("scene.pcd:instance 2", 15)]
    );
    assert!(scene.objects[0].points.iter().all(|p| p[0] == 1.0));
    assert!(scene.objects[1].points.iter().all(|p| p[0] == 2.0));

    // An instance below the minimum is a stray fragment: skipped and reported, and
    // a NaN point is dropped and counted.
    let mut small = cloud.clone();
    small.xyz.push([9.0, 0.0, 1.0]);
    small.label.as_mut().unwrap().push(9);
    small.xyz.push([f32::NAN, 0.0, 1.0]);
    small.label.as_mut().unwrap().push(1);
    write_pcd_file(&small, PcdData::Ascii, &path).unwrap();
    let (scene, report) = load_scene_with_report(&SceneInput::InstanceCloud(path.clone())).unwrap();
    assert_eq!(scene.objects.len(), 2);
    assert_eq!(report.dropped_points, 1);
    assert_eq!(
        report.skipped_objects,
        ["scene.pcd:instance 9 (1 point, fewer than 10)"]
    );
    // Only fragments: an error naming the first and its count.
    let fragments = PointCloud {
        xyz: grid(5, 0.0),
        label: Some(vec![3; 5]),
        label_name: Some("instance".into()),
        ..Default::default()
    };
    write_pcd_file(&fragments, PcdData::Ascii, &path).unwrap();
    let e = err_text(objects_from_instance_cloud(&path));
    assert!(
        e.contains("scene.pcd:instance 3") && e.contains("has 5 finite points;"),
        "{e}"
    );
    // Only background.
    let bg = PointCloud {
        label: Some(vec![0; 20]),
        xyz: grid(20, 0.0),
        label_name: Some("label".into()),
        ..Default::default()
    };
    write_pcd_file(&bg, PcdData::Ascii, &path).unwrap();
    assert!(err_text(objects_from_instance_cloud(&path)).contains("background"));
    // No label property at all.
    write_ply_xyz(&path.with_extension("ply"), &grid(20, 0.0));
    assert!(
        err_text(objects_from_instance_cloud(&path.with_extension("ply")))
            .contains("no instance label")
    );
}

fn save_depth(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> u16) {
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |u, v| image::Luma([f(u, v)]))
        .save(path)
        .unwrap();
}

fn save_mask8(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> bool) {
    image::ImageBuffer::<image::Luma<u8>, Vec<u8>>::from_fn(w, h, |u, v| {
        image::Luma([if f(u, v) { 255 } else { 0 }])
    })
    .save(path)
    .unwrap();
}

#[test]
fn rgbd_plane_at_one_metre_unprojects_with_intrinsics() {
    let dir = tempfile::tempdir().unwrap();
    let depth = dir.path().join("depth.png");
    let mask = dir.path().join("cup_mask.png");
    let mask16 = dir.path().join("bowl_mask.png");
    save_depth(&depth, 640, 480, |_, _| 1000);
    let in_box = |u: u32, v: u32| (100..110).contains(&u) && (200..204).contains(&v);
    save_mask8(&mask, 640, 480, in_box);
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(640, 480, |u, v| {
        image::Luma([if u == 320 && v < 20 { 1 } else { 0 }])
    })
    .save(&mask16)
    .unwrap();
    let scene = objects_from_rgbd(&depth, &[mask.clone(), mask16.clone()], None).unwrap();
    assert_eq!(scene.frame, CAMERA_FRAME);
    let cup = &scene.objects[0];
    assert_eq!(cup.name, "cup_mask.png");
    assert_eq!(cup.points.len(), 40);
    let hsr = mechknow::data::views::Intrinsics::default();
    for (k, p) in cup.points.iter().enumerate() {
        let (u, v) = (100.0 + (k % 10) as f32, 200.0 + (k / 10) as f32);
        assert_eq!(p[2], 1.0);
        assert!((p[0] - (u - hsr.cx) / hsr.fx).abs() < 1e-6, "{p:?}");
        assert!((p[1] - (v - hsr.cy) / hsr.fy).abs() < 1e-6, "{p:?}");
    }
    // Top-left of the box is left of and above the optical centre: x < 0, y < 0.
    assert!(cup.points[0][0] < 0.0 && cup.points[0][1] < 0.0);
    assert_eq!(scene.objects[1].points.len(), 20);

    // Custom intrinsics for a small image, depth 2.5 m.
    let small = dir.path().join("small.png");
    let small_mask = dir.path().join("small_mask.png");
    save_depth(&small, 8, 6, |u, _| if u == 0 { 0 } else { 2500 });
    save_mask8(&small_mask, 8, 6, |_, _| true);
    let pin: Pinhole = "100, 50, 4, 3".parse().unwrap();
    let scene = objects_from_rgbd(&small, &[small_mask], Some(pin)).unwrap();
    let pts = &scene.objects[0].points;
    assert_eq!(pts.len(), 7 * 6, "zero depth is missing");
    assert_eq!(
        pts[0],
        [(1.0 - 4.0) * 2.5 / 100.0, (0.0 - 3.0) * 2.5 / 50.0, 2.5]
    );
    let last = pts.last().unwrap();
    assert_eq!(
        *last,
        [(7.0 - 4.0) * 2.5 / 100.0, (5.0 - 3.0) * 2.5 / 50.0, 2.5]
    );
}

#[test]
fn bad_inputs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name);

    // Empty cloud.
    write_ply_xyz(&d("empty.ply"), &[]);
    let e = err_text(objects_from_clouds(&[d("empty.ply")]));
    assert!(e.contains("empty.ply") && e.contains("no points"), "{e}");
    // All-NaN cloud.
    std::fs::write(
        d("nan.pcd"),
        "FIELDS x y z\nPOINTS 3\nDATA ascii\nnan nan nan\nnan 0 0\n0 inf 0\n",
    )
    .unwrap();
    let e = err_text(objects_from_clouds(&[d("nan.pcd")]));
    assert!(e.contains("nan.pcd") && e.contains("all 3 points"), "{e}");
    // A single point.
    write_ply_xyz(&d("one.ply"), &[[0.0, 0.0, 1.0]]);
    let e = err_text(objects_from_clouds(&[d("one.ply")]));
    assert!(
        e.contains("'one.ply' has 1 finite point;")
            && e.contains(&format!("at least {MIN_OBJECT_POINTS}")),
        "{e}"
    );
    // Missing file.
    let e = objects_from_clouds(&[d("missing.pcd")]).unwrap_err();
    assert!(matches!(e, mechknow::Error::Io { .. }), "{e}");
    assert!(e.to_string().contains("missing.pcd"), "{e}");
    // Unknown format.
    std::fs::write(d("notes.txt"), "hello").unwrap();
    assert!(err_text(read_cloud(&d("notes.txt"))).contains("not a PLY or PCD"));

    save_depth(
        &d("depth.png"),
        640,
        480,
        |u, _| if u < 320 { 0 } else { 800 },
    );
    // Mask with no valid depth (left half has depth 0).
    save_mask8(&d("left.png"), 640, 480, |u, _| u < 10);
    let e = err_text(objects_from_rgbd(&d("depth.png"), &[d("left.png")], None));
    assert!(
        e.contains("left.png") && e.contains("valid (nonzero) depth"),
        "{e}"
    );
    // Empty mask.
    save_mask8(&d("none.png"), 640, 480, |_, _| false);
    let e = err_text(objects_from_rgbd(&d("depth.png"), &[d("none.png")], None));
    assert!(
        e.contains("none.png") && e.contains("selects no pixel"),
        "{e}"
    );
    // Mask covering too few valid pixels.
    save_mask8(&d("tiny.png"), 640, 480, |u, v| u == 400 && v < 3);
    let e = err_text(objects_from_rgbd(&d("depth.png"), &[d("tiny.png")], None));
    assert!(e.contains("'tiny.png' has 3 finite points"), "{e}");
    // Mask / depth size mismatch.
    save_mask8(&d("small_mask.png"), 320, 240, |_, _| true);
    let e = err_text(objects_from_rgbd(
        &d("depth.png"),
        &[d("small_mask.png")],
        None,
    ));
    assert!(
        e.contains("small_mask.png") && e.contains("320x240") && e.contains("640x480"),
        "{e}"
    );
    // Depth size differs from the default camera.
    save_depth(&d("depth_small.png"), 320, 240, |_, _| 900);
    let e = err_text(objects_from_rgbd(
        &d("depth_small.png"),
        &[d("small_mask.png")],
        None,
    ));
    assert!(
        e.contains("depth_small.png") && e.contains("default HSR camera"),
        "{e}"
    );
    // 8-bit depth.
    save_mask8(&d("depth8.png"), 640, 480, |_, _| true);
    let e = err_text(objects_from_rgbd(&d("depth8.png"), &[d("left.png")], None));
    assert!(
        e.contains("depth8.png") && e.contains("16-bit") && e.contains("L8"),
        "{e}"
    );
    // Missing depth and missing mask files.
    let e = objects_from_rgbd(&d("nodepth.png"), &[d("left.png")], None).unwrap_err();
    assert!(
        matches!(e, mechknow::Error::Io { .. }) && e.to_string().contains("nodepth.png"),
        "{e}"
    );
    let e = objects_from_rgbd(&d("depth.png"), &[d("nomask.png")], None).unwrap_err();
    assert!(e.to_string().contains("nomask.png"), "{e}");
    // Not an image at all.
    std::fs::write(d("garbage.png"), b"\x89PNG\r\n\x1a\nnot really").unwrap();
    let e = err_text(objects_from_rgbd(&d("garbage.png"), &[d("left.png")], None));
    assert!(e.contains("garbage.png"), "{e}");
    // Bad intrinsics strings.
    for s in ["1,2,3", "0,1,2,3", "a,b,c,d", "1,1,nan,2"] {
        assert!(s.parse::<Pinhole>().is_err(), "{s}");
    }
    assert!(objects_from_rgbd(&d("depth.png"), &[], None).is_err());
    assert!(objects_from_clouds(&[]).is_err());
}

fn scene_of(sizes: &[usize]) -> SceneObjects {
    SceneObjects {
        objects: sizes
            .iter()
            .enumerate()
            .map(|(k, &n)| ObjectCloud {
                name: format!("o{k}"),
                points: (0..n).map(|i| [k as f32, i as f32, 0.5]).collect(),
            })
            .collect(),
        frame: CAMERA_FRAME,
    }
}

#[test]
fn candidates_are_ordered_pairs_then_singles() {
    let c = candidates(3);
    let pairs: Vec<(usize, Option<usize>)> =
        c.iter().map(|c| (c.activated, c.associated)).collect();
    assert_eq!(
        pairs,
        [
            (0, Some(1)),
            (0, Some(2)),
            (1, Some(0)),
            (1, Some(2)),
            (2, Some(0)),
            (2, Some(1)),
            (0, None),
            (1, None),
            (2, None)
        ]
    );
    assert_eq!(
        candidates(1),
        [Candidate {
            activated: 0,
            associated: None
        }]
    );
    assert_eq!(candidates(4).len(), 4 * 3 + 4);
}

#[test]
fn pair_input_matches_training_resampling() {
    let scene = scene_of(&[30, 50, 12]);
    // Downsampling: the same indices as resample_indices over the concatenation.
    let got = pair_input(&scene, 1, Some(0), 40, Padding::Repeat, 7).unwrap();
    let idx = resample_indices(80, 40, Padding::Repeat, 7).unwrap();
    for (p, i) in got.iter().zip(&idx) {
        let i = i.unwrap();
        let expect = if i < 50 {
            [1.0, i as f32, 0.5, 1.0]
        } else {
            [0.0, (i - 50) as f32, 0.5, 0.0]
        };
        assert_eq!(*p, expect);
    }
    // Padding with zeros: real points first (activated then associated), then zeros.
    let got = pair_input(&scene, 2, Some(0), 50, Padding::Zeros, 1).unwrap();
    assert_eq!(got.len(), 50);
    assert!(got[..12].iter().all(|p| p[0] == 2.0 && p[3] == 1.0));
    assert!(got[12..42]
        .iter()
        .all(|p| p[0] == 0.0 && p[3] == 0.0 && p[2] == 0.5));
    assert!(got[42..].iter().all(|p| *p == [0.0; 4]));
    // Single object: all activated.
    let single = pair_input(&scene, 0, None, 64, Padding::Repeat, 3).unwrap();
    assert!(single.iter().all(|p| p[0] == 0.0 && p[3] == 1.0));
    assert_eq!(
        single,
        pair_input(&scene, 0, None, 64, Padding::Repeat, 3).unwrap()
    );
    // Bad indices and targets.
    assert!(pair_input(&scene, 3, None, 10, Padding::Repeat, 0).is_err());
    assert!(pair_input(&scene, 0, Some(0), 10, Padding::Repeat, 0).is_err());
    assert!(pair_input(&scene, 0, Some(5), 10, Padding::Repeat, 0).is_err());
    assert!(pair_input(&scene, 0, Some(1), 0, Padding::Repeat, 0).is_err());
}

#[test]
fn transform_points_applies_a_rigid_pose() {
    let pose = Pose::new(
        glam::Vec3::new(1.0, 2.0, 3.0),
        glam::Quat::from_rotation_z(std::f32::consts::FRAC_PI_2),
        "test",
    )
    .unwrap();
    let out = transform_points(&[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], &pose);
    for (got, want) in out.iter().zip([[1.0, 3.0, 3.0], [1.0, 2.0, 4.0]]) {
        for k in 0..3 {
            assert!((got[k] - want[k]).abs() < 1e-6, "{got:?} vs {want:?}");
        }
    }
    let scene = scene_of(&[10]).transformed(&pose, BASE_FRAME);
    assert_eq!(scene.frame, BASE_FRAME);
    assert_eq!(
        scene.objects[0].points[0],
        transform_points(&[[0.0, 0.0, 0.5]], &pose)[0]
    );
}

#[test]
fn scans_load_with_colour_marks_or_part_labels() {
    let dir = tempfile::tempdir().unwrap();
    // PLY with uchar colours: two blue-marked points on a cup.
    let xyz: Vec<f32> = vec![0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 2.0, 2.0, 4.0];
    let mut table = ply::PointCloud::from_xyz(&xyz);
    for (name, vals) in [
        ("red", [0.0, 255.0, 10.0, 0.0]),
        ("green", [0.0, 255.0, 10.0, 0.0]),
        ("blue", [255.0, 255.0, 255.0, 0.0]),
    ] {
        table
            .push_property(name, ply::PropertyType::U8, vals.to_vec())
            .unwrap();
    }
    let path = dir.path().join("cup_scan.ply");
    ply::write_ply_file(&table, ply::Format::Ascii, &path).unwrap();
    let scan = load_scan(&path, Category::Cup).unwrap();
    assert_eq!(
        scan.parts,
        [Part::Mouth, Part::Body, Part::Mouth, Part::Body]
    );
    assert_eq!(scan.points[0], [-1.0, -1.0, -1.0], "zero-centred");

    // PCD with a part label.
    let pcd = PointCloud {
        xyz: vec![[0.0; 3], [1.0; 3], [2.0; 3]],
        label: Some(vec![5, 4, 4]),
        label_name: Some("part".into()),
        ..Default::default()
    };
    let path = dir.path().join("hammer.pcd");
    write_pcd_file(&pcd, PcdData::Binary, &path).unwrap();
    let scan = load_scan(&path, Category::Hammer).unwrap();
    assert_eq!(scan.parts, [Part::Head, Part::Handle, Part::Handle]);
    assert_eq!(scan.points[1], [0.0; 3]);

    // An invalid part id names the file and point.
    let mut bad = pcd.clone();
    bad.label = Some(vec![5, 4, 42]);
    write_pcd_file(&bad, PcdData::Ascii, &path).unwrap();
    let e = err_text(load_scan(&path, Category::Hammer));
    assert!(
        e.contains("hammer.pcd") && e.contains("point 2") && e.contains("42"),
        "{e}"
    );

    // No marks: all body.
    let path: PathBuf = dir.path().join("plain.ply");
    write_ply_xyz(&path, &grid(5, 0.0));
    assert_eq!(
        load_scan(&path, Category::Plate).unwrap().parts,
        vec![Part::Body; 5]
    );
}
