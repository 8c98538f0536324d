//! Mesh importers: round trips through every format, the format quirks (OBJ
//! negative indices, STL detection, ModelNet's OFF glitch, PLY labels and colours),
//! what real files bring (degenerate triangles dropped and counted, non-manifold edges
//! counted, y-up files turned), bad meshes as clear errors, and no panic on mangled
//! bytes (proptest).

use mechknow::data::catalogue::instance;
use mechknow::data::import::{
    decode_mesh, encode_mesh, import_mesh, import_mesh_bytes, load_mesh, parse_mesh, save_mesh,
    ImportOptions, LabelSource, MeshFormat, UpAxis,
};
use mechknow::data::surface::triangle_areas;
use mechknow::data::validate::{self, is_watertight, validate_mesh};
use mechknow::data::{Category, Mesh, Part};
use mechknow::io::ply_mesh::{read_ply_mesh, write_ply_mesh, PlyMeshFormat};
use mechknow::io::stl::{is_binary_stl, write_stl_binary};
use proptest::prelude::*;

const FORMATS: [(MeshFormat, &str); 7] = [
    (MeshFormat::Obj, "obj"),
    (MeshFormat::StlAscii, "stl"),
    (MeshFormat::StlBinary, "stl"),
    (MeshFormat::Off, "off"),
    (MeshFormat::PlyAscii, "ply"),
    (MeshFormat::PlyBinaryLittleEndian, "ply"),
    (MeshFormat::PlyBinaryBigEndian, "ply"),
];

fn corners(mesh: &Mesh) -> Vec<[f32; 3]> {
    mesh.triangles
        .iter()
        .flat_map(|t| t.map(|i| mesh.positions[i as usize]))
        .collect()
}

fn area_agreement(a: &Mesh, b: &Mesh) -> f64 {
    let areas = triangle_areas(a);
    let total: f64 = areas.iter().sum();
    let same: f64 = areas
        .iter()
        .zip(a.triangle_parts.iter().zip(&b.triangle_parts))
        .filter(|(_, (x, y))| x == y)
        .map(|(a, _)| a)
        .sum();
    same / total
}

#[test]
fn catalogue_meshes_round_trip_through_every_format() {
    for (category, index) in [
        (Category::Cup, 0),
        (Category::Hammer, 2),
        (Category::Bottle, 1),
    ] {
        let original = instance(category, index, 5).unwrap();
        for (format, ext) in FORMATS {
            let bytes = encode_mesh(&original, format);
            let back = decode_mesh(&bytes, Some(ext), &original.name, category, 1.0)
                .unwrap_or_else(|e| panic!("{format:?}: {e}"));
            assert_eq!(back.triangles.len(), original.triangles.len(), "{format:?}");
            assert_eq!(
                back.positions.len(),
                original.positions.len(),
                "{format:?}: vertices merged differently"
            );
            assert!(is_watertight(&back), "{format:?}");
            // Same geometry up to the re-centring (float noise of the centroid).
            for (p, q) in corners(&original).iter().zip(corners(&back)) {
                for k in 0..3 {
                    assert!((p[k] - q[k]).abs() < 2e-6, "{format:?}: {p:?} vs {q:?}");
                }
            }
            let agreement = area_agreement(&original, &back);
            let labelled = matches!(
                format,
                MeshFormat::PlyAscii
                    | MeshFormat::PlyBinaryLittleEndian
                    | MeshFormat::PlyBinaryBigEndian
            );
            // PLY keeps labels per vertex, so boundary triangles may change; the other
            // formats go through the rules.
            assert!(
                agreement > if labelled { 0.97 } else { 0.85 },
                "{category} {format:?}: label agreement {agreement}"
            );
        }
    }
}

#[test]
fn files_load_by_extension_and_by_content() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = instance(Category::Plate, 0, 1).unwrap();
    for (format, ext) in FORMATS {
        let path = dir.path().join(format!("plate.{ext}"));
        save_mesh(&mesh, format, &path).unwrap();
        let loaded = load_mesh(&path, Category::Plate, 1.0).unwrap();
        assert_eq!(loaded.name, "plate");
        assert_eq!(loaded.triangles.len(), mesh.triangles.len());
        assert!(
            loaded.triangle_parts.contains(&Part::SupportSurface),
            "{format:?}"
        );
        // Unknown extension: the content decides, except for OBJ, which has no magic.
        let odd = dir.path().join("plate.mesh");
        std::fs::rename(&path, &odd).unwrap();
        let r = load_mesh(&odd, Category::Plate, 1.0);
        if format == MeshFormat::Obj {
            let e = r.unwrap_err().to_string();
            assert!(
                e.contains("unknown mesh format") && e.contains("plate.mesh"),
                "{e}"
            );
        } else {
            assert_eq!(
                r.unwrap().triangles.len(),
                mesh.triangles.len(),
                "{format:?}"
            );
        }
    }
    let entries = std::fs::read_dir(dir.path()).unwrap().count();
    assert_eq!(entries, 1, "temp files left behind");
    let e = load_mesh(&dir.path().join("missing.obj"), Category::Cup, 1.0).unwrap_err();
    assert!(e.to_string().contains("missing.obj"), "{e}");
}

/// A closed tetrahedron, 10 cm.
const TETRA_OBJ: &str = "# tetrahedron\nmtllib x.mtl\no tetra\ng part\nv 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nvt 0 0\nvn 0 0 1\ns off\nf 1/1 3/1 2/1\nf -4//1 -3//1 -1//1\nf 2/1/1 3/1/1 4/1/1\nf 1 4 3\n";

#[test]
fn obj_forms_and_quads() {
    let m = decode_mesh(TETRA_OBJ.as_bytes(), Some("obj"), "t", Category::Food, 1.0).unwrap();
    assert_eq!(m.triangles.len(), 4);
    assert!(is_watertight(&m));
    assert_eq!(m.triangles[1], [0, 1, 3]);
    // A quad becomes two triangles.
    let quad = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n";
    let raw = parse_mesh(quad.as_bytes(), Some("obj")).unwrap();
    assert_eq!(raw.triangles, [[0, 1, 2], [0, 2, 3]]);
    let e = parse_mesh(b"v 0 0 0\nf 1 2 3\n", Some("obj"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("line 2") && e.contains("out of range"), "{e}");
}

#[test]
fn stl_detection_and_merging() {
    let m = decode_mesh(TETRA_OBJ.as_bytes(), Some("obj"), "t", Category::Food, 1.0).unwrap();
    // A binary file whose header starts with "solid" is still binary.
    let mut binary = write_stl_binary(&m.positions, &m.triangles);
    binary[..5].copy_from_slice(b"solid");
    assert!(is_binary_stl(&binary));
    let raw = parse_mesh(&binary, Some("stl")).unwrap();
    assert_eq!(raw.positions.len(), 4, "identical corners are merged");
    assert_eq!(raw.triangles.len(), 4);
    let e = parse_mesh(&binary[..binary.len() - 1], Some("stl"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("declares 4 triangles"), "{e}");
    let ascii = encode_mesh(&m, MeshFormat::StlAscii);
    let cut = &ascii[..ascii.len() / 2];
    let e = parse_mesh(cut, Some("stl")).unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
}

#[test]
fn off_modelnet_glitch_and_colours() {
    let glitch =
        "OFF4 4 0\n0 0 0\n0.1 0 0\n0 0.1 0\n0 0 0.1\n3 0 2 1\n3 0 1 3\n3 1 2 3\n3 0 3 2 255 0 0\n";
    let m = decode_mesh(glitch.as_bytes(), Some("off"), "t", Category::Food, 1.0).unwrap();
    assert_eq!(m.triangles.len(), 4);
    assert!(is_watertight(&m));
    let plain = glitch.replacen("OFF4 4 0", "OFF\n# comment\n4 4 0", 1);
    let m2 = decode_mesh(plain.as_bytes(), None, "t", Category::Food, 1.0).unwrap();
    assert_eq!(m.positions, m2.positions);
    let e = parse_mesh(b"OFF\n4 4 0\n0 0 0\n", Some("off"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated") && e.contains("vertex 1"), "{e}");
}

#[test]
fn ply_labels_colours_and_big_endian() {
    let cup = instance(Category::Cup, 0, 3).unwrap();
    let ids: Vec<u8> = {
        let mut v = vec![Part::Other as u8; cup.positions.len()];
        for (t, p) in cup.triangles.iter().zip(&cup.triangle_parts) {
            for &i in t {
                v[i as usize] = *p as u8;
            }
        }
        v
    };
    for format in [
        PlyMeshFormat::Ascii,
        PlyMeshFormat::BinaryLittleEndian,
        PlyMeshFormat::BinaryBigEndian,
    ] {
        let bytes = write_ply_mesh(&cup.positions, &cup.triangles, Some(&ids), format);
        let raw = read_ply_mesh(&bytes).unwrap();
        assert_eq!(raw.positions, cup.positions, "{format:?}");
        assert_eq!(raw.triangles, cup.triangles, "{format:?}");
    }
    // Colour mask: blue 255 marks the function part (the cup's mouth).
    let mut text = String::from("ply\nformat ascii 1.0\ncomment paper-style colours\n");
    text += &format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n",
        cup.positions.len()
    );
    text += &format!(
        "element face {}\nproperty list uchar uint vertex_index\nend_header\n",
        cup.triangles.len()
    );
    let mut mouth_vertex = vec![false; cup.positions.len()];
    for (t, p) in cup.triangles.iter().zip(&cup.triangle_parts) {
        if *p == Part::Mouth {
            for &i in t {
                mouth_vertex[i as usize] = true;
            }
        }
    }
    for (p, m) in cup.positions.iter().zip(&mouth_vertex) {
        let rgb = if *m { "0 0 255" } else { "200 200 200" };
        text += &format!("{} {} {} {rgb}\n", p[0], p[1], p[2]);
    }
    for t in &cup.triangles {
        text += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    let m = decode_mesh(text.as_bytes(), Some("ply"), "cup", Category::Cup, 1.0).unwrap();
    let areas = triangle_areas(&m);
    let (mut both, mut either) = (0.0, 0.0);
    for ((a, x), y) in areas.iter().zip(&m.triangle_parts).zip(&cup.triangle_parts) {
        let (x, y) = (*x == Part::Mouth, *y == Part::Mouth);
        if x && y {
            both += a;
        }
        if x || y {
            either += a;
        }
    }
    assert!(
        both / either > 0.9,
        "mouth from colours: IoU {}",
        both / either
    );
    assert!(
        m.triangle_parts.contains(&Part::Handle),
        "rules label the rest"
    );
    let e = read_ply_mesh(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("no 'face' element"), "{e}");
}

fn expect_error(text: &str, ext: &str, scale: f32, needles: &[&str]) {
    let e = decode_mesh(text.as_bytes(), Some(ext), "bad", Category::Food, scale)
        .unwrap_err()
        .to_string();
    for n in needles {
        assert!(e.contains(n), "'{n}' not in: {e}");
    }
}

#[test]
fn bad_meshes_are_clear_errors() {
    expect_error("", "obj", 1.0, &["empty mesh"]);
    expect_error(
        "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n",
        "obj",
        1.0,
        &["vertex 1", "non-finite"],
    );
    // Degenerate triangles are dropped; a mesh of nothing else is empty.
    expect_error(
        "v 0 0 0\nv 0.1 0 0\nv 0.2 0 0\nf 1 2 3\n",
        "obj",
        1.0,
        &["all 1 triangles are degenerate"],
    );
    expect_error(
        "OFF\n3 1 0\n0 0 0\n0.1 0 0\n0 0.1 0\n3 0 0 1\n",
        "off",
        1.0,
        &["all 1 triangles are degenerate", "repeated corner"],
    );
    expect_error(
        "OFF\n3 1 0\n0 0 0\n0.1 0 0\n0 0.1 0\n3 0 1 7\n",
        "off",
        1.0,
        &["index 7 out of range"],
    );
    // A 100 mm tetrahedron read as metres is fine; 100 *units* in mm is 100 m.
    let mm = TETRA_OBJ.replace("0.1", "1000");
    expect_error(&mm, "obj", 1.0, &["--scale", "0.001"]);
    assert!(decode_mesh(mm.as_bytes(), Some("obj"), "mm", Category::Food, 0.0001).is_ok());
    let tiny = TETRA_OBJ.replace("0.1", "0.001");
    expect_error(&tiny, "obj", 1.0, &["--scale"]);
    expect_error(TETRA_OBJ, "obj", f32::NAN, &["scale"]);
    let e = parse_mesh(b"hello", Some("3ds")).unwrap_err().to_string();
    assert!(e.contains("unknown mesh format '.3ds'"), "{e}");
    // Validation names the mesh.
    let mut m = instance(Category::Food, 0, 1).unwrap();
    m.triangles[5][1] = m.triangles[5][0];
    assert!(validate_mesh(&m)
        .unwrap_err()
        .to_string()
        .contains("food_000"));
}

fn import(
    text: &str,
    ext: &str,
    category: Category,
    up: UpAxis,
) -> mechknow::data::import::ImportedMesh {
    import_mesh_bytes(
        text.as_bytes(),
        Some(ext),
        "m",
        category,
        &ImportOptions { scale: 1.0, up },
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn real_mesh_defects_are_dropped_or_counted_not_errors() {
    let clean = import(TETRA_OBJ, "obj", Category::Food, UpAxis::PlusZ);
    assert_eq!(clean.report.degenerate_dropped, 0);
    assert_eq!(clean.report.non_manifold_edges, 0);
    assert!(clean.report.warnings().is_empty());
    assert_eq!(clean.report.labels, LabelSource::Rules);
    // One zero-area sliver (corners 1, 2 and the midpoint 5 of their edge), one
    // repeated corner, and a vertex (6) nothing uses.
    let text = format!("{TETRA_OBJ}v 0.05 0 0\nv 5 5 5\nf 1 5 2\nf 3 3 4\n");
    let m = import(&text, "obj", Category::Food, UpAxis::PlusZ);
    assert_eq!(m.mesh.triangles.len(), 4);
    assert_eq!(m.mesh.triangle_parts.len(), 4);
    assert_eq!(m.report.triangles_read, 6);
    assert_eq!(m.report.degenerate_dropped, 2);
    assert_eq!(
        m.report.unused_vertices, 2,
        "the midpoint and the stray vertex"
    );
    assert_eq!(m.mesh.positions.len(), 4);
    assert!(is_watertight(&m.mesh));
    validate_mesh(&m.mesh).unwrap();
    let w = m.report.warnings().join("\n");
    assert!(w.contains("dropped 2 of 6 triangles as degenerate"), "{w}");
    assert!(w.contains("dropped 2 vertices"), "{w}");
    // The stray vertex at 5 m would have failed the size check.
    assert!(validate::bounds(&m.mesh).1.iter().all(|&h| h < 0.1));

    // Three triangles on one edge: kept and counted.
    let fin = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 -0.1 0\nv 0 0 0.1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n";
    let m = import(fin, "obj", Category::Food, UpAxis::PlusZ);
    assert_eq!(m.mesh.triangles.len(), 3);
    assert_eq!(m.report.non_manifold_edges, 1);
    let w = m.report.warnings().join("\n");
    assert!(
        w.contains("1 edge is shared by more than two triangles"),
        "{w}"
    );
    validate_mesh(&m.mesh).unwrap();
    assert_eq!(validate::non_manifold_edges(&m.mesh), 1);

    // `load_mesh` prints the same warnings; `import_mesh` names nothing but returns them.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fin.obj");
    std::fs::write(&path, fin).unwrap();
    let m = import_mesh(&path, Category::Food, &ImportOptions::scale(1.0)).unwrap();
    assert_eq!(m.report.non_manifold_edges, 1);
    assert_eq!(load_mesh(&path, Category::Food, 1.0).unwrap(), m.mesh);
}

#[test]
fn y_up_files_are_turned_to_z_up() {
    // A 10 x 20 x 40 mm box whose 40 mm side is the file's y axis.
    let mut text = String::new();
    for &(x, y, z) in &[
        (0.0, 0.0, 0.0),
        (0.01, 0.0, 0.0),
        (0.0, 0.04, 0.0),
        (0.0, 0.0, 0.02),
    ] {
        text += &format!("v {x} {y} {z}\n");
    }
    text += "f 1 3 2\nf 1 2 4\nf 2 3 4\nf 1 4 3\n";
    let extent = |m: &Mesh| {
        let (lo, hi) = validate::bounds(m);
        [0, 1, 2].map(|k| ((hi[k] - lo[k]) * 1000.0).round())
    };
    let z = import(&text, "obj", Category::Food, UpAxis::PlusZ);
    assert_eq!(extent(&z.mesh), [10.0, 40.0, 20.0]);
    let y = import(&text, "obj", Category::Food, UpAxis::PlusY);
    assert_eq!(extent(&y.mesh), [10.0, 20.0, 40.0]);
    // A rotation: the winding still encloses positive volume.
    assert!(validate::signed_volume(&z.mesh) > 0.0);
    assert!((validate::signed_volume(&y.mesh) - validate::signed_volume(&z.mesh)).abs() < 1e-12);
    assert_eq!(UpAxis::PlusY.to_z_up([1.0, 2.0, 3.0]), [1.0, -3.0, 2.0]);
    for bad in ["-z", "y", "+x", ""] {
        let e = bad.parse::<UpAxis>().unwrap_err().to_string();
        assert!(e.contains("\"+y\""), "{bad}: {e}");
    }
}

#[test]
fn colours_without_marks_leave_the_parts_to_the_rules() {
    let cup = instance(Category::Cup, 0, 3).unwrap();
    let mut text = String::from("ply\nformat ascii 1.0\n");
    text += &format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n",
        cup.positions.len()
    );
    text += &format!(
        "element face {}\nproperty list uchar uint vertex_indices\nend_header\n",
        cup.triangles.len()
    );
    for p in &cup.positions {
        text += &format!("{} {} {} 90 90 200\n", p[0], p[1], p[2]);
    }
    for t in &cup.triangles {
        text += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    let m = import(&text, "ply", Category::Cup, UpAxis::PlusZ);
    assert_eq!(m.report.labels, LabelSource::Rules);
    assert!(m.mesh.triangle_parts.contains(&Part::Mouth));
    // One marked vertex is a mask: it marks no whole triangle, so no mouth is left.
    let marked = text.replacen(" 90 90 200\n", " 0 0 255\n", 1);
    let m = import(&marked, "ply", Category::Cup, UpAxis::PlusZ);
    assert_eq!(m.report.labels, LabelSource::ColourMask);
    assert!(!m.mesh.triangle_parts.contains(&Part::Mouth));
}

/// Small valid files of every format, the seeds of the mutation tests.
fn seeds() -> Vec<(&'static str, Vec<u8>)> {
    let m = decode_mesh(TETRA_OBJ.as_bytes(), Some("obj"), "t", Category::Food, 1.0).unwrap();
    let labels = vec![0u8, 3, 3, 7];
    vec![
        ("obj", TETRA_OBJ.as_bytes().to_vec()),
        ("stl", encode_mesh(&m, MeshFormat::StlAscii)),
        ("stl", encode_mesh(&m, MeshFormat::StlBinary)),
        ("off", encode_mesh(&m, MeshFormat::Off)),
        (
            "ply",
            write_ply_mesh(
                &m.positions,
                &m.triangles,
                Some(&labels),
                PlyMeshFormat::Ascii,
            ),
        ),
        (
            "ply",
            write_ply_mesh(
                &m.positions,
                &m.triangles,
                Some(&labels),
                PlyMeshFormat::BinaryLittleEndian,
            ),
        ),
        (
            "ply",
            write_ply_mesh(
                &m.positions,
                &m.triangles,
                None,
                PlyMeshFormat::BinaryBigEndian,
            ),
        ),
    ]
}

fn mutate(base: &[u8], cut: usize, edits: &[(usize, u8)]) -> Vec<u8> {
    let mut b = base[..cut % (base.len() + 1)].to_vec();
    if !b.is_empty() {
        let len = b.len();
        for &(i, v) in edits {
            b[i % len] = v;
        }
    }
    b
}

/// Bytes that steer mutations into numbers, separators and keywords' letters.
fn edit_byte() -> impl Strategy<Value = u8> {
    prop_oneof![
        any::<u8>(),
        prop::sample::select(b"0123456789 -./e\n\r9fvF#".to_vec())
    ]
}

fn never_panics(seed: usize, cut: usize, edits: &[(usize, u8)]) -> Result<(), TestCaseError> {
    let seeds = seeds();
    let (ext, base) = &seeds[seed];
    let bytes = mutate(base, cut, edits);
    // Either way is fine; an Ok mesh must be consistent.
    for extension in [Some(*ext), None] {
        if let Ok(m) = decode_mesh(&bytes, extension, "fuzz", Category::Cup, 1.0) {
            prop_assert_eq!(m.triangle_parts.len(), m.triangles.len());
            prop_assert!(validate_mesh(&m).is_ok());
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn fuzz_obj(cut in 0usize..400, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
        never_panics(0, cut, &edits)?;
    }

    #[test]
    fn fuzz_stl_ascii(cut in 0usize..1200, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
        never_panics(1, cut, &edits)?;
    }

    #[test]
    fn fuzz_stl_binary(cut in 0usize..300, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
        never_panics(2, cut, &edits)?;
    }

    #[test]
    fn fuzz_off(cut in 0usize..200, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
        never_panics(3, cut, &edits)?;
    }

    #[test]
    fn fuzz_ply_ascii(cut in 0usize..400, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
        never_panics(4, cut, &edits)?;
    }

    #[test]
    fn fuzz_ply_binary_le(cut in 0usize..400, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
        never_panics(5, cut, &edits)?;
    }

    #[test]
    fn fuzz_ply_binary_be(cut in 0usize..400, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
        never_panics(6, cut, &edits)?;
    }
}
