//! The readers of src/io on files written by other programs (PCL, Open3D,
//! MeshLab, Blender, CAD exporters), not by this project: tests/data/real,
//! whose README names each file's source and writer. The expected counts,
//! bounds and colours were computed by a separate parser of the formats
//! (Python, `struct` only), not by these readers.

use std::path::{Path, PathBuf};

use mechknow::io::cloud::read_cloud;
use mechknow::io::mesh_file::{RawMesh, VertexLabels};
use mechknow::io::pcd::{self, FieldKind, PcdData};
use mechknow::io::{obj, off, ply, ply_mesh, stl};

fn path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/real")
        .join(name)
}

fn bytes(name: &str) -> Vec<u8> {
    std::fs::read(path(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Axis-aligned bounds of the points, exactly (they are f32 values of the file).
fn bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (lo, hi)
}

#[track_caller]
fn assert_bounds(what: &str, points: &[[f32; 3]], lo: [f64; 3], hi: [f64; 3]) {
    let (got_lo, got_hi) = bounds(points);
    // The reference values are the files' f32 values printed as f64.
    let f = |v: [f64; 3]| v.map(|x| x as f32);
    assert_eq!((got_lo, got_hi), (f(lo), f(hi)), "{what}: bounds");
}

#[track_caller]
fn assert_mesh(what: &str, m: &RawMesh, vertices: usize, triangles: usize) {
    assert_eq!(m.positions.len(), vertices, "{what}: vertices");
    assert_eq!(m.triangles.len(), triangles, "{what}: triangles");
    let n = m.positions.len() as u32;
    assert!(
        m.triangles.iter().flatten().all(|&i| i < n),
        "{what}: a triangle index past the vertices"
    );
}

#[test]
fn pcl_version_05_ascii_bunny() {
    let p = pcd::read_pcd(&bytes("pcl_bunny_v05.pcd")).unwrap();
    assert_eq!(p.header.version.as_deref(), Some(".5"));
    assert_eq!(
        (p.header.width, p.header.height, p.header.points),
        (397, 1, 397)
    );
    // Version .5 headers have no VIEWPOINT line.
    assert_eq!(p.header.viewpoint, None);
    assert_eq!(p.header.data, PcdData::Ascii);
    assert_eq!(p.cloud.len(), 397);
    assert_eq!(
        (p.cloud.rgb.as_ref(), p.cloud.skipped_non_finite),
        (None, 0)
    );
    assert_bounds(
        "bunny",
        &p.cloud.xyz,
        [
            -0.09393800050020218,
            0.03742000088095665,
            -0.05502599850296974,
        ],
        [
            0.05956200137734413,
            0.18449999392032623,
            0.05780300125479698,
        ],
    );
    assert_eq!(p.cloud.xyz[0], [0.0054216, 0.11349, 0.040749]);
}

#[test]
fn pcl_binary_organised_cloud_with_normals_and_unsigned_rgb() {
    let p = pcd::read_pcd(&bytes("pcl_colored_cloud.pcd")).unwrap();
    let h = &p.header;
    let names: Vec<&str> = h.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "x",
            "y",
            "z",
            "rgb",
            "normal_x",
            "normal_y",
            "normal_z",
            "curvature"
        ]
    );
    assert_eq!(h.fields[3].kind, FieldKind::Unsigned);
    assert_eq!(
        (h.width, h.height, h.points, h.data),
        (1, 1000, 1000, PcdData::Binary)
    );
    assert_eq!(h.viewpoint, Some([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]));
    assert_eq!(p.cloud.len(), 1000);
    assert_bounds(
        "colored_cloud",
        &p.cloud.xyz,
        [-0.8871009945869446, -0.6507353186607361, 0.8820000290870667],
        [0.4887999892234802, -0.37548959255218506, 1.531999945640564],
    );
    let rgb = p.cloud.rgb.as_ref().expect("rgb field read as colour");
    assert_eq!(rgb[0], [108, 109, 105]);
    let distinct: std::collections::HashSet<_> = rgb.iter().collect();
    assert_eq!(distinct.len(), 634);
}

#[test]
fn pcl_binary_compressed_cloud_with_rgba() {
    let p = pcd::read_pcd(&bytes("pcl_milk_color.pcd")).unwrap();
    assert_eq!(p.header.data, PcdData::BinaryCompressed);
    assert_eq!(p.header.points, 13704);
    assert_eq!(p.cloud.len(), 13704);
    assert_bounds(
        "milk_color",
        &p.cloud.xyz,
        [
            -0.14008289575576782,
            -0.26377999782562256,
            0.7139999866485596,
        ],
        [
            0.013806669972836971,
            -0.011728569865226746,
            0.890999972820282,
        ],
    );
    let rgb = p.cloud.rgb.as_ref().expect("rgba field read as colour");
    assert_eq!(rgb[0], [103, 90, 85]);
    // The same cloud through the format-detecting entry point.
    assert_eq!(read_cloud(&path("pcl_milk_color.pcd")).unwrap(), p.cloud);
}

/// Open3D's PCD writer of 2017 (normals before a float `rgb`, no
/// curvature). It packed red into the lowest byte, where PCL keeps blue; the
/// reader follows PCL, so such files come back with red and blue swapped.
#[test]
fn open3d_binary_cloud_with_float_rgb() {
    let p = pcd::read_pcd(&bytes("open3d_cloud_bin_0.pcd")).unwrap();
    let h = &p.header;
    let names: Vec<&str> = h.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(
        names,
        ["x", "y", "z", "normal_x", "normal_y", "normal_z", "rgb"]
    );
    assert_eq!(h.fields[6].kind, FieldKind::Float);
    assert_eq!((h.points, h.data), (3903, PcdData::Binary));
    assert_eq!(p.cloud.len(), 3903);
    assert_bounds(
        "cloud_bin_0",
        &p.cloud.xyz,
        [
            1.2316981554031372,
            -0.00485198013484478,
            -2.2900137901306152,
        ],
        [2.9490368366241455, 2.0860655307769775, -0.8089951872825623],
    );
    let rgb = p.cloud.rgb.as_ref().expect("rgb field read as colour");
    // Point 18's bytes are 1, 0, 2 from the lowest: PCL order gives r = 2, b = 1.
    assert_eq!(rgb[18], [2, 0, 1]);
    assert_eq!(rgb[0], [0, 0, 0]);
}

#[test]
fn meshlab_binary_ply_with_normals_and_rgba_as_cloud_and_mesh() {
    let b = bytes("meshlab_color.ply");
    let table = ply::read_ply(&b).unwrap();
    assert_eq!(table.comments, ["VCGLIB generated"]);
    assert_eq!(table.len(), 3017);
    let names: Vec<&str> = table.properties.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        ["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha"]
    );
    let cloud = read_cloud(&path("meshlab_color.ply")).unwrap();
    assert_eq!(cloud.len(), 3017);
    let (lo, hi) = (
        [
            0.38593751192092896,
            0.29912346601486206,
            0.41484376788139343,
        ],
        [0.408203125, 0.30589330196380615, 0.4347206950187683],
    );
    assert_bounds("color.ply cloud", &cloud.xyz, lo, hi);
    let rgb = cloud.rgb.as_ref().expect("colours");
    assert_eq!((rgb[0], rgb[3016]), ([34, 33, 35], [233, 46, 43]));
    let mesh = ply_mesh::read_ply_mesh(&b).unwrap();
    assert_mesh("color.ply mesh", &mesh, 3017, 5537);
    assert_bounds("color.ply mesh", &mesh.positions, lo, hi);
    // Colours without blue-255 marks: a function mask with nothing marked.
    match &mesh.labels {
        Some(VertexLabels::FunctionMask(m)) => {
            assert_eq!((m.len(), m.iter().filter(|&&x| x).count()), (3017, 0))
        }
        other => panic!("color.ply labels: {other:?}"),
    }
}

#[test]
fn meshlab_binary_ply_cube() {
    let mesh = ply_mesh::read_ply_mesh(&bytes("meshlab_cube.ply")).unwrap();
    assert_mesh("cube.ply", &mesh, 24, 12);
    assert_bounds("cube.ply", &mesh.positions, [-1.0; 3], [1.0; 3]);
    assert_eq!(mesh.labels, None);
}

#[test]
fn blender_ascii_ply_meshes() {
    // Blender 2.82: quads, normals and `s t` texture coordinates.
    let b = bytes("blender_cube_uv.ply");
    let mesh = ply_mesh::read_ply_mesh(&b).unwrap();
    assert_mesh("cube_uv", &mesh, 24, 12);
    assert_bounds("cube_uv", &mesh.positions, [-0.5; 3], [0.5; 3]);
    assert_eq!(
        ply::read_ply(&b).unwrap().comments,
        ["Created by Blender 2.82 (sub 7) - www.blender.org, source file: ''"]
    );
    // Blender 4.3: uchar colours after the texture coordinates, one quad.
    let mesh = ply_mesh::read_ply_mesh(&bytes("blender_multi.ply")).unwrap();
    assert_mesh("multi", &mesh, 4, 2);
    assert_bounds("multi", &mesh.positions, [-1.0, -1.0, 0.0], [1.0, 1.0, 0.0]);
    // Vertex 2 is pure blue (0, 0, 255), the only function-marked one.
    assert_eq!(
        mesh.labels,
        Some(VertexLabels::FunctionMask(vec![false, false, true, false]))
    );
    let cloud = read_cloud(&path("blender_multi.ply")).unwrap();
    assert_eq!(
        cloud.rgb,
        Some(vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]])
    );
}

#[test]
fn blender_and_rhino_obj() {
    // Blender 2.67: mtllib, o, vt, vn, usemtl, s off, quads as v/vt/vn.
    let mesh = obj::read_obj(&bytes("blender_crate.obj")).unwrap();
    assert_mesh("crate", &mesh, 8, 12);
    assert_bounds("crate", &mesh.positions, [-1.0; 3], [1.0; 3]);
    // Rhino: CRLF line ends, an empty `usemtl`, polygons of up to 11 corners,
    // the long ones continued on the next line after a `\`.
    let mesh = obj::read_obj(&bytes("rhino_wallhole.obj")).unwrap();
    assert_mesh("wallhole", &mesh, 92, 66);
    assert_bounds(
        "wallhole",
        &mesh.positions,
        [0.0, 0.0, -10.0],
        [10.0, 15.0, 0.0],
    );
}

#[test]
fn binary_stl_from_blender_and_one_whose_header_starts_with_solid() {
    let b = bytes("blender_teapot.stl");
    assert!(b.starts_with(b"Binary STL output from Blender"));
    let mesh = stl::read_stl(&b).unwrap();
    // Corners are welded by exact position: 894 triangles share 480 vertices.
    assert_mesh("teapot", &mesh, 480, 894);
    assert_bounds(
        "teapot",
        &mesh.positions,
        [-28.859180450439453, -19.654176712036133, 0.8701074123382568],
        [34.310523986816406, 19.654176712036133, 30.351411819458008],
    );
    // A binary file whose 80-byte header begins "solid angle_block": the
    // triangle count and file size decide, not the word.
    let b = bytes("angle_block.STL");
    assert!(b.starts_with(b"solid angle_block"));
    let mesh = stl::read_stl(&b).unwrap();
    assert_mesh("angle_block", &mesh, 398, 704);
    assert_bounds(
        "angle_block",
        &mesh.positions,
        [
            -0.6692913770675659,
            -5.1222150271998924e-17,
            -1.3519835472106934,
        ],
        [0.6692913770675659, 1.0, 3.0616168005906746e-17],
    );
}

#[test]
fn ascii_stl_with_two_solids_and_crlf() {
    let b = bytes("multibody.stl");
    assert!(b.starts_with(b"solid bodyB\r\n"));
    let mesh = stl::read_stl(&b).unwrap();
    assert_mesh("multibody", &mesh, 20, 32);
    assert_bounds(
        "multibody",
        &mesh.positions,
        [
            -0.5107895731925964,
            -0.7188097834587097,
            -0.05193212255835533,
        ],
        [0.12524236738681793, 0.36962196230888367, 0.2879955768585205],
    );
}

#[test]
fn off_mesh() {
    let mesh = off::read_off(&bytes("ballA.off")).unwrap();
    assert_mesh("ballA", &mesh, 1900, 3796);
    assert_bounds(
        "ballA",
        &mesh.positions,
        [-10.912799835205078, -6.919919967651367, -6.9277801513671875],
        [2.914599895477295, 6.922609806060791, 6.926509857177734],
    );
}
