//! PLY triangle meshes: `vertex` (x, y, z, optional `label`/`part` or colours) and
//! `face` (list `vertex_indices` or `vertex_index`), in ascii, binary little endian
//! or binary big endian. Other elements and properties are parsed past.
//!
//! The point-cloud reader in `io::ply` stays the API for clouds; this reader is
//! separate because it needs the face lists and big-endian bodies.

use super::mesh_file::{push_fan, shorten, RawMesh, VertexLabels};
use super::ply::PropertyType;
use crate::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyMeshFormat {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

enum Kind {
    Scalar(PropertyType),
    List(PropertyType, PropertyType),
}

struct Prop {
    name: String,
    kind: Kind,
}

struct Element {
    name: String,
    count: u64,
    props: Vec<Prop>,
}

fn err(msg: String) -> Error {
    Error::Invalid(format!("PLY: {msg}"))
}

/// Body reader for one encoding.
enum Body<'a> {
    Ascii {
        tokens: std::str::SplitAsciiWhitespace<'a>,
    },
    Binary {
        bytes: &'a [u8],
        pos: usize,
        big_endian: bool,
    },
}

impl Body<'_> {
    fn value(&mut self, ty: PropertyType) -> Option<f64> {
        match self {
            Body::Ascii { tokens } => {
                let tok = tokens.next()?;
                if ty.is_integer() {
                    tok.parse::<i64>().ok().map(|v| v as f64).or_else(|| {
                        tok.parse::<f64>()
                            .ok()
                            .filter(|v| v.is_finite() && v.fract() == 0.0)
                    })
                } else {
                    tok.parse::<f64>().ok()
                }
            }
            Body::Binary {
                bytes,
                pos,
                big_endian,
            } => {
                let size = ty.size();
                let end = pos.checked_add(size)?;
                let raw = bytes.get(*pos..end)?;
                *pos = end;
                let mut b = [0u8; 8];
                b[..size].copy_from_slice(raw);
                if *big_endian {
                    b[..size].reverse();
                }
                Some(match ty {
                    PropertyType::I8 => b[0] as i8 as f64,
                    PropertyType::U8 => b[0] as f64,
                    PropertyType::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
                    PropertyType::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
                    PropertyType::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    PropertyType::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    PropertyType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    PropertyType::F64 => f64::from_le_bytes(b),
                })
            }
        }
    }
}

pub fn read_ply_mesh(bytes: &[u8]) -> Result<RawMesh> {
    // Header: text lines up to `end_header`.
    let mut pos = 0;
    let mut line_no = 0;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        if pos >= bytes.len() {
            return Err(if line_no == 0 {
                err("empty file".into())
            } else {
                err(format!(
                    "header ends without 'end_header' after line {line_no}"
                ))
            });
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let line = String::from_utf8_lossy(&bytes[pos..end]);
        pos = (end + 1).min(bytes.len());
        line_no += 1;
        let bad = |msg: String| err(format!("header line {line_no}: {msg}"));
        let toks: Vec<&str> = line.split_ascii_whitespace().collect();
        if line_no == 1 {
            if toks != ["ply"] {
                return Err(err("not a PLY file: the first line must be 'ply'".into()));
            }
            continue;
        }
        match toks.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _] => {
                format = Some(match *f {
                    "ascii" => PlyMeshFormat::Ascii,
                    "binary_little_endian" => PlyMeshFormat::BinaryLittleEndian,
                    "binary_big_endian" => PlyMeshFormat::BinaryBigEndian,
                    other => return Err(bad(format!("unknown format '{}'", shorten(other)))),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| bad(format!("bad element count '{}'", shorten(count))))?,
                props: Vec::new(),
            }),
            ["property", rest @ ..] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element".into()))?;
                let ty = |t: &str| {
                    PropertyType::from_ply_name(t)
                        .ok_or_else(|| bad(format!("unknown property type '{}'", shorten(t))))
                };
                let (kind, name) = match rest {
                    ["list", count, item, name] => {
                        let count = ty(count)?;
                        if !count.is_integer() {
                            return Err(bad("list count type must be an integer type".into()));
                        }
                        (Kind::List(count, ty(item)?), name)
                    }
                    [t, name] => (Kind::Scalar(ty(t)?), name),
                    _ => return Err(bad("expected 'property <type> <name>'".into())),
                };
                el.props.push(Prop {
                    name: name.to_string(),
                    kind,
                });
            }
            ["end_header"] => break,
            _ => return Err(bad(format!("unexpected line '{}'", shorten(line.trim())))),
        }
    }
    let format = format.ok_or_else(|| err("no 'format' line in the header".into()))?;
    let rest = &bytes[pos..];
    let text;
    let mut body = match format {
        PlyMeshFormat::Ascii => {
            text = String::from_utf8_lossy(rest);
            Body::Ascii {
                tokens: text.split_ascii_whitespace(),
            }
        }
        _ => Body::Binary {
            bytes: rest,
            pos: 0,
            big_endian: format == PlyMeshFormat::BinaryBigEndian,
        },
    };
    // Every row takes at least one byte (binary) or two characters (ascii).
    let cap = |count: u64| usize::try_from(count).unwrap_or(usize::MAX).min(rest.len());
    let mut mesh = RawMesh::default();
    let mut part_ids: Vec<i64> = Vec::new();
    let mut colours: Vec<[f64; 3]> = Vec::new();
    let mut vertex_seen = false;
    let mut face_seen = false;
    for el in &elements {
        let truncated = |row: u64, prop: &str| {
            err(format!(
                "truncated or malformed body: element '{}' row {row}, property '{}'",
                shorten(&el.name),
                shorten(prop)
            ))
        };
        let is_vertex = el.name == "vertex" && !vertex_seen;
        let is_face = el.name == "face" && !face_seen;
        if is_vertex {
            vertex_seen = true;
            for axis in ["x", "y", "z"] {
                if !el
                    .props
                    .iter()
                    .any(|p| p.name == axis && matches!(p.kind, Kind::Scalar(_)))
                {
                    return Err(err(format!(
                        "vertex element has no scalar property '{axis}'"
                    )));
                }
            }
            mesh.positions.reserve(cap(el.count));
        }
        if is_face {
            face_seen = true;
            if !el.props.iter().any(|p| {
                matches!(p.kind, Kind::List(..))
                    && (p.name == "vertex_indices" || p.name == "vertex_index")
            }) {
                return Err(err(
                    "face element has no list property 'vertex_indices' or 'vertex_index'".into(),
                ));
            }
        }
        let has_label = el
            .props
            .iter()
            .any(|p| p.name == "label" || p.name == "part");
        let colour_channels = ["red", "green", "blue"];
        let has_colour = colour_channels
            .iter()
            .all(|c| el.props.iter().any(|p| p.name == *c));
        let mut polygon: Vec<u32> = Vec::new();
        if el.props.is_empty() {
            continue; // rows without properties take no bytes; don't loop over the count
        }
        for row in 0..el.count {
            let mut p = [0.0f32; 3];
            let mut label = 0i64;
            let mut colour = [0.0f64; 3];
            for prop in &el.props {
                match prop.kind {
                    Kind::Scalar(ty) => {
                        let v = body.value(ty).ok_or_else(|| truncated(row, &prop.name))?;
                        if is_vertex {
                            match prop.name.as_str() {
                                "x" => p[0] = v as f32,
                                "y" => p[1] = v as f32,
                                "z" => p[2] = v as f32,
                                "label" | "part" => label = v as i64,
                                "red" => colour[0] = channel(ty, v),
                                "green" => colour[1] = channel(ty, v),
                                "blue" => colour[2] = channel(ty, v),
                                _ => {}
                            }
                        }
                    }
                    Kind::List(count_ty, item) => {
                        let n = body
                            .value(count_ty)
                            .ok_or_else(|| truncated(row, &prop.name))?;
                        if n < 0.0 {
                            return Err(err(format!(
                                "negative list length in element '{}' row {row}",
                                shorten(&el.name)
                            )));
                        }
                        let indices = is_face
                            && (prop.name == "vertex_indices" || prop.name == "vertex_index");
                        polygon.clear();
                        for _ in 0..n as u64 {
                            let v = body.value(item).ok_or_else(|| truncated(row, &prop.name))?;
                            if indices {
                                polygon.push(face_index(v, row, mesh.positions.len())?);
                            }
                        }
                        if indices {
                            if polygon.len() < 3 {
                                return Err(err(format!(
                                    "face {row} has {} corners, expected at least 3",
                                    polygon.len()
                                )));
                            }
                            push_fan(&mut mesh.triangles, &polygon);
                        }
                    }
                }
            }
            if is_vertex {
                mesh.positions.push(p);
                if has_label {
                    part_ids.push(label);
                }
                if has_colour {
                    colours.push(colour);
                }
            }
        }
    }
    if !vertex_seen {
        return Err(err("no 'vertex' element".into()));
    }
    if !face_seen {
        return Err(err(
            "no 'face' element: this is a point cloud, not a mesh".into()
        ));
    }
    mesh.labels = if !part_ids.is_empty() {
        Some(VertexLabels::Parts(part_ids))
    } else if !colours.is_empty() {
        Some(VertexLabels::FunctionMask(
            colours
                .iter()
                .map(|c| c[2] >= 255.0 && c[0] < 255.0 && c[1] < 255.0)
                .collect(),
        ))
    } else {
        None
    };
    Ok(mesh)
}

/// A colour channel on the 0..255 scale (float channels are 0..1).
fn channel(ty: PropertyType, v: f64) -> f64 {
    if ty.is_integer() {
        v
    } else {
        v * 255.0
    }
}

fn face_index(v: f64, row: u64, vertices: usize) -> Result<u32> {
    if v < 0.0 || v >= vertices as f64 || v.fract() != 0.0 {
        return Err(err(format!(
            "face {row}: vertex index {v} out of range ({vertices} vertices)"
        )));
    }
    Ok(v as u32)
}

/// Writes a mesh: float x, y, z, an optional uchar `label` per vertex, int
/// `vertex_indices` lists of 3.
pub fn write_ply_mesh(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    labels: Option<&[u8]>,
    format: PlyMeshFormat,
) -> Vec<u8> {
    let mut out = String::from("ply\n");
    out.push_str(match format {
        PlyMeshFormat::Ascii => "format ascii 1.0\n",
        PlyMeshFormat::BinaryLittleEndian => "format binary_little_endian 1.0\n",
        PlyMeshFormat::BinaryBigEndian => "format binary_big_endian 1.0\n",
    });
    out.push_str(&format!("element vertex {}\n", positions.len()));
    out.push_str("property float x\nproperty float y\nproperty float z\n");
    if labels.is_some() {
        out.push_str("property uchar label\n");
    }
    out.push_str(&format!(
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        triangles.len()
    ));
    let mut bytes = out.into_bytes();
    let be = format == PlyMeshFormat::BinaryBigEndian;
    let f32_bytes = |v: f32| if be { v.to_be_bytes() } else { v.to_le_bytes() };
    let i32_bytes = |v: i32| if be { v.to_be_bytes() } else { v.to_le_bytes() };
    for (i, p) in positions.iter().enumerate() {
        let label = labels.and_then(|l| l.get(i).copied());
        if format == PlyMeshFormat::Ascii {
            let mut line = format!("{} {} {}", p[0], p[1], p[2]);
            if let Some(l) = label {
                line.push_str(&format!(" {l}"));
            }
            line.push('\n');
            bytes.extend_from_slice(line.as_bytes());
        } else {
            for v in p {
                bytes.extend_from_slice(&f32_bytes(*v));
            }
            if labels.is_some() {
                bytes.push(label.unwrap_or(0));
            }
        }
    }
    for t in triangles {
        if format == PlyMeshFormat::Ascii {
            bytes.extend_from_slice(format!("3 {} {} {}\n", t[0], t[1], t[2]).as_bytes());
        } else {
            bytes.push(3);
            for &i in t {
                bytes.extend_from_slice(&i32_bytes(i as i32));
            }
        }
    }
    bytes
}
