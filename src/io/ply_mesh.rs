//! PLY triangle meshes: `vertex` (x, y, z, optional `label`/`part` or colours) and
//! `face` (list `vertex_indices` or `vertex_index`), in any encoding, in either
//! order. A thin layer over the one PLY reader in `io::ply`: other elements and
//! properties are parsed past, elements after both are not read, and polygons
//! become triangle fans.

use super::mesh_file::{push_fan, RawMesh, VertexLabels};
use super::ply::{parse_header, read_body, Format, PropKind, PropertyType};
use crate::{Error, Result};

/// Meshes and clouds share the PLY body encodings.
pub type PlyMeshFormat = Format;

fn err(msg: String) -> Error {
    Error::Invalid(format!("PLY: {msg}"))
}

/// Header problems and bad body data are [`Error::Ply`]; a file without what a
/// mesh needs, or with faces that do not index its vertices, is [`Error::Invalid`].
pub fn read_ply_mesh(bytes: &[u8]) -> Result<RawMesh> {
    let header = parse_header(bytes)?;
    let v = header
        .element("vertex")
        .ok_or_else(|| err("no 'vertex' element".into()))?;
    let f = header
        .element("face")
        .ok_or_else(|| err("no 'face' element: this is a point cloud, not a mesh".into()))?;
    let vertex = &header.elements[v].props;
    let scalar = |name: &str| {
        vertex.iter().enumerate().find_map(|(i, p)| match p.kind {
            PropKind::Scalar(ty) if p.name == name => Some((i, ty)),
            _ => None,
        })
    };
    let mut xyz = [0; 3];
    for (slot, axis) in xyz.iter_mut().zip(["x", "y", "z"]) {
        *slot = scalar(axis)
            .ok_or_else(|| err(format!("vertex element has no scalar property '{axis}'")))?
            .0;
    }
    let label = scalar("label").or_else(|| scalar("part"));
    let rgb = match (scalar("red"), scalar("green"), scalar("blue")) {
        (Some(r), Some(g), Some(b)) => Some([r, g, b]),
        _ => None,
    };
    let index = header.elements[f]
        .props
        .iter()
        .position(|p| {
            matches!(p.kind, PropKind::List { .. })
                && (p.name == "vertex_indices" || p.name == "vertex_index")
        })
        .ok_or_else(|| {
            err("face element has no list property 'vertex_indices' or 'vertex_index'".into())
        })?;
    let mut wanted = xyz.to_vec();
    wanted.extend(label.iter().chain(rgb.iter().flatten()).map(|&(i, _)| i));
    let data = read_body(bytes, &header, |e, p| {
        (e == v && wanted.contains(&p)) || (e == f && p == index)
    })?;

    let col = |i: usize| data[v][i].values();
    let (x, y, z) = (col(xyz[0]), col(xyz[1]), col(xyz[2]));
    let positions: Vec<[f32; 3]> = (0..x.len())
        .map(|i| [x[i] as f32, y[i] as f32, z[i] as f32])
        .collect();
    let mut triangles = Vec::new();
    let mut polygon = Vec::new();
    for (row, corners) in data[f][index].lists().enumerate() {
        if corners.len() < 3 {
            return Err(err(format!(
                "face {row} has {} corners, expected at least 3",
                corners.len()
            )));
        }
        polygon.clear();
        for &c in corners {
            polygon.push(face_index(c, row, positions.len())?);
        }
        push_fan(&mut triangles, &polygon);
    }
    let labels = match (label, rgb) {
        _ if positions.is_empty() => None,
        (Some((i, _)), _) => Some(VertexLabels::Parts(
            col(i).iter().map(|&l| l as i64).collect(),
        )),
        (None, Some(rgb)) => {
            let [r, g, b] = rgb.map(|(i, ty)| (col(i), ty));
            let on = |(c, ty): (&[f64], PropertyType), k: usize| channel(ty, c[k]) >= 255.0;
            Some(VertexLabels::FunctionMask(
                (0..positions.len())
                    .map(|k| on(b, k) && !on(r, k) && !on(g, k))
                    .collect(),
            ))
        }
        (None, None) => None,
    };
    Ok(RawMesh {
        positions,
        triangles,
        labels,
    })
}

/// A colour channel on the 0..255 scale (float channels are 0..1).
fn channel(ty: PropertyType, v: f64) -> f64 {
    if ty.is_integer() {
        v
    } else {
        v * 255.0
    }
}

fn face_index(v: f64, row: usize, vertices: usize) -> Result<u32> {
    if v < 0.0 || v >= vertices as f64 || v.fract() != 0.0 {
        return Err(err(format!(
            "face {row}: vertex index {v} out of range ({vertices} vertices)"
        )));
    }
    Ok(v as u32)
}

/// Writes a mesh: float x, y, z, an optional uchar `label` per vertex (0 past
/// the end of `labels`), int `vertex_indices` lists of 3.
pub fn write_ply_mesh(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    labels: Option<&[u8]>,
    format: PlyMeshFormat,
) -> Vec<u8> {
    let mut out = format!(
        "ply\nformat {} 1.0\nelement vertex {}\nproperty float x\nproperty float y\n\
         property float z\n{}element face {}\nproperty list uchar int vertex_indices\n\
         end_header\n",
        format.ply_name(),
        positions.len(),
        if labels.is_some() {
            "property uchar label\n"
        } else {
            ""
        },
        triangles.len()
    )
    .into_bytes();
    for (i, p) in positions.iter().enumerate() {
        let label = labels.map(|l| (PropertyType::U8, l.get(i).map_or(0.0, |&v| v.into())));
        let xyz = p.iter().map(|&v| (PropertyType::F32, v.into()));
        format.write_row(xyz.chain(label), &mut out);
    }
    for t in triangles {
        let corners = t.iter().map(|&i| (PropertyType::I32, i.into()));
        format.write_row(
            [(PropertyType::U8, 3.0)].into_iter().chain(corners),
            &mut out,
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::PlyError;
    use PropertyType::{F32, I32, I8, U8};

    const FORMATS: [Format; 3] = [
        Format::Ascii,
        Format::BinaryLittleEndian,
        Format::BinaryBigEndian,
    ];

    /// A file with `elements` (header lines after the format line) and a body of
    /// typed rows, each an ascii line or its binary bytes, list lengths included.
    fn encode(format: Format, elements: &str, rows: &[Vec<(PropertyType, f64)>]) -> Vec<u8> {
        let name = format.ply_name();
        let mut out = format!("ply\nformat {name} 1.0\n{elements}end_header\n").into_bytes();
        for row in rows {
            format.write_row(row.iter().copied(), &mut out);
        }
        out
    }

    const VERTEX: &str = "element vertex 4\nproperty float x\nproperty float y\n\
        property float z\nproperty uchar label\n";
    const EDGE: &str = "element edge 2\nproperty int v1\nproperty list uchar float w\n\
        property int v2\n";
    const FACE: &str = "element face 2\nproperty list uchar int vertex_index\n\
        property uchar flags\n";

    fn vertex_rows() -> Vec<Vec<(PropertyType, f64)>> {
        [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.5],
        ]
        .iter()
        .enumerate()
        .map(|(i, p)| vec![(F32, p[0]), (F32, p[1]), (F32, p[2]), (U8, i as f64 + 1.0)])
        .collect()
    }

    fn edge_rows() -> Vec<Vec<(PropertyType, f64)>> {
        vec![
            vec![(I32, 0.0), (U8, 2.0), (F32, 0.5), (F32, 2.0), (I32, 1.0)],
            vec![(I32, 2.0), (U8, 0.0), (I32, 3.0)],
        ]
    }

    fn face_rows(quad: [f64; 4]) -> Vec<Vec<(PropertyType, f64)>> {
        let mut q = vec![(U8, 4.0)];
        q.extend(quad.map(|i| (I32, i)));
        q.push((U8, 7.0));
        vec![
            q,
            vec![(U8, 3.0), (I32, 0.0), (I32, 2.0), (I32, 3.0), (U8, 0.0)],
        ]
    }

    fn check_square(m: &RawMesh) {
        assert_eq!(m.positions.len(), 4);
        assert_eq!(m.positions[3], [0.0, 1.0, 0.5]);
        assert_eq!(m.triangles, [[0, 1, 2], [0, 2, 3], [0, 2, 3]]);
        assert_eq!(m.labels, Some(VertexLabels::Parts(vec![1, 2, 3, 4])));
    }

    #[test]
    fn extra_element_between_vertex_and_face_is_parsed_past() {
        for format in FORMATS {
            let mut rows = vertex_rows();
            rows.extend(edge_rows());
            rows.extend(face_rows([0.0, 1.0, 2.0, 3.0]));
            let bytes = encode(format, &format!("{VERTEX}{EDGE}{FACE}"), &rows);
            check_square(&read_ply_mesh(&bytes).unwrap());
            // Data after the faces is never needed.
            let trailing = format!("{VERTEX}{EDGE}{FACE}element tail 1000\nproperty double t\n");
            check_square(&read_ply_mesh(&encode(format, &trailing, &rows)).unwrap());
        }
    }

    #[test]
    fn faces_before_vertices_read() {
        for format in FORMATS {
            let mut rows = face_rows([0.0, 1.0, 2.0, 3.0]);
            rows.extend(edge_rows());
            rows.extend(vertex_rows());
            let bytes = encode(format, &format!("{FACE}{EDGE}{VERTEX}"), &rows);
            check_square(&read_ply_mesh(&bytes).unwrap());
        }
    }

    #[test]
    fn float_colours_mark_the_function_part() {
        let header = "element vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
            property float red\nproperty float green\nproperty float blue\n\
            element face 1\nproperty list uchar uint vertex_indices\nend_header\n";
        let body = "0 0 0 0 0 1\n1 0 0 1 1 1\n0 1 0 0 0 0.5\n3 0 1 2\n";
        let m = read_ply_mesh(format!("ply\nformat ascii 1.0\n{header}{body}").as_bytes()).unwrap();
        assert_eq!(
            m.labels,
            Some(VertexLabels::FunctionMask(vec![true, false, false]))
        );
        assert_eq!(m.triangles, [[0, 1, 2]]);
    }

    fn error(bytes: &[u8]) -> Error {
        read_ply_mesh(bytes).expect_err("bad input must be an error")
    }

    #[test]
    fn bad_faces_are_errors_naming_the_face() {
        for format in FORMATS {
            let mut rows = vertex_rows();
            rows.extend(face_rows([0.0, 1.0, 9.0, 3.0]));
            let e = error(&encode(format, &format!("{VERTEX}{FACE}"), &rows)).to_string();
            assert!(
                e.contains("face 0: vertex index 9 out of range (4 vertices)"),
                "{e}"
            );

            let mut rows = vertex_rows();
            rows.push(vec![(U8, 2.0), (I32, 0.0), (I32, 1.0), (U8, 0.0)]);
            let one = FACE.replace("face 2", "face 1");
            let e = error(&encode(format, &format!("{VERTEX}{one}"), &rows)).to_string();
            assert!(
                e.contains("face 0 has 2 corners, expected at least 3"),
                "{e}"
            );

            // A list length that cannot be.
            let mut rows = vertex_rows();
            rows.push(vec![(I8, -3.0), (U8, 0.0)]);
            let signed = one.replace("list uchar", "list char");
            let e = error(&encode(format, &format!("{VERTEX}{signed}"), &rows)).to_string();
            assert!(e.contains("negative list length"), "{format:?}: {e}");
        }
    }

    #[test]
    fn truncated_and_absurd_bodies_are_errors() {
        for format in FORMATS {
            let mut rows = vertex_rows();
            rows.extend(face_rows([0.0, 1.0, 2.0, 3.0]));
            let full = encode(format, &format!("{VERTEX}{FACE}"), &rows);
            // Cut inside the last face's corners.
            match (format, error(&full[..full.len() - 6])) {
                (Format::Ascii, Error::Ply(PlyError::BadAscii { msg, .. })) => {
                    assert!(msg.contains("'vertex_index'"), "{msg}")
                }
                (
                    _,
                    Error::Ply(PlyError::Truncated {
                        element,
                        row,
                        property,
                    }),
                ) if format != Format::Ascii => {
                    assert_eq!((&*element, row, &*property), ("face", 1, "vertex_index"))
                }
                (_, e) => panic!("{format:?}: {e}"),
            }
            // A count far beyond the body is found short, not allocated.
            let huge = FACE.replace("face 2", "face 4000000000");
            let e = error(&encode(format, &format!("{VERTEX}{huge}"), &rows));
            assert!(
                matches!(&e, Error::Ply(PlyError::Truncated { element, row: 2, .. }) if element == "face"),
                "{format:?}: {e}"
            );
            assert!(e.to_string().contains("truncated"), "{e}");
        }
    }

    #[test]
    fn header_problems_name_what_is_missing() {
        let v = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n";
        let cases = [
            (format!("{v}property float z\nend_header\n0 0 0\n"), "no 'face' element"),
            (
                format!("{v}element face 0\nproperty list uchar int vertex_index\nend_header\n0 0\n"),
                "no scalar property 'z'",
            ),
            (
                format!("{v}property float z\nelement face 1\nproperty int vertex_index\nend_header\n0 0 0\n1\n"),
                "no list property 'vertex_indices' or 'vertex_index'",
            ),
            (
                "ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int vertex_index\nend_header\n".into(),
                "no 'vertex' element",
            ),
            (
                format!("{}end_header\n", v.replace("ascii", "binary_middle_endian")),
                "unsupported PLY format 'binary_middle_endian'",
            ),
            ("solid x\n".into(), "not a PLY file"),
        ];
        for (text, want) in cases {
            let e = error(text.as_bytes()).to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn writer_output_reads_back_in_every_format() {
        let p = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.25]];
        for format in FORMATS {
            let bytes = write_ply_mesh(&p, &[[0, 1, 2]], Some(&[3, 4, 5]), format);
            let m = read_ply_mesh(&bytes).unwrap();
            assert_eq!(m.positions, p);
            assert_eq!(m.triangles, [[0, 1, 2]]);
            assert_eq!(m.labels, Some(VertexLabels::Parts(vec![3, 4, 5])));
        }
    }
}
