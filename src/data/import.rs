//! Mesh importers (OBJ, STL ascii/binary, OFF, PLY) (owner: catalogue work, issue 3).
//!
//! `load_mesh` picks the parser by extension, falling back to the file's first bytes
//! (`ply`, `OFF`, `solid`, binary STL size) when the extension is unknown; multiplies
//! by the unit scale; validates (`validate::validate_mesh`, which also catches wrong
//! units); moves the origin to the surface centroid; and labels parts: per-vertex
//! `label`/`part` ids from a PLY file (a triangle takes the id two or three of its
//! corners share, else its first corner's), else the category rules
//! (`rules::label_parts`). A PLY colour mask (blue 255, red and green below) marks the
//! category's function part (`catalogue::function_parts`) on triangles whose three
//! corners are all marked (two would also take the ring of triangles around the
//! marked region); the rules label the rest,
//! and rule-found function triangles outside the mask become `Other`.

use std::path::Path;

use super::catalogue::function_parts;
use super::rules::label_parts;
use super::surface::surface_centroid;
use super::validate::validate_mesh;
use super::{Category, Mesh, Part};
use crate::io::mesh_file::{RawMesh, VertexLabels};
use crate::io::ply_mesh::{read_ply_mesh, write_ply_mesh, PlyMeshFormat};
use crate::io::{obj, off, stl};
use crate::{Error, Result};

/// File formats the importer reads and `encode_mesh` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    Obj,
    StlAscii,
    StlBinary,
    Off,
    PlyAscii,
    PlyBinaryLittleEndian,
    PlyBinaryBigEndian,
}

/// Loads a mesh, multiplies coordinates by `scale` (file units -> metres), moves the
/// origin to the surface centroid and labels parts (file labels, else category rules).
pub fn load_mesh(path: &Path, category: Category, scale: f32) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "mesh".into());
    let extension = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    decode_mesh(&bytes, extension.as_deref(), &name, category, scale)
        .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
}

/// `load_mesh` on bytes: `extension` (lower case, no dot) picks the parser, else
/// the bytes do.
pub fn decode_mesh(
    bytes: &[u8],
    extension: Option<&str>,
    name: &str,
    category: Category,
    scale: f32,
) -> Result<Mesh> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::Invalid(format!(
            "scale must be a positive number, got {scale}"
        )));
    }
    let raw = parse_mesh(bytes, extension)?;
    let RawMesh {
        positions,
        triangles,
        labels,
    } = raw;
    let mut mesh = Mesh {
        name: name.to_string(),
        category,
        triangle_parts: vec![Part::Other; triangles.len()],
        positions: positions.iter().map(|p| p.map(|v| v * scale)).collect(),
        triangles,
    };
    validate_mesh(&mesh)?;
    let c = surface_centroid(&mesh)?;
    for p in &mut mesh.positions {
        for k in 0..3 {
            p[k] -= c[k];
        }
    }
    // Centring rounds: a mesh exactly at a limit (e.g. a 3 m side) can cross
    // it, and the mesh returned is the one that must be valid (fuzz_obj found it).
    validate_mesh(&mesh)?;
    match labels {
        Some(VertexLabels::Parts(ids)) => {
            let mut parts = Vec::with_capacity(ids.len());
            for (v, &id) in ids.iter().enumerate() {
                let part = u8::try_from(id)
                    .ok()
                    .and_then(Part::from_id)
                    .ok_or_else(|| {
                        Error::Invalid(format!(
                            "mesh '{name}': vertex {v} has part label {id}, expected 0..={}",
                            Part::ALL.len() - 1
                        ))
                    })?;
                parts.push(part);
            }
            mesh.triangle_parts = mesh
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| parts[i as usize]);
                    if b == c {
                        b
                    } else {
                        a
                    }
                })
                .collect();
        }
        Some(VertexLabels::FunctionMask(mask)) => {
            label_parts(&mut mesh)?;
            let function = function_parts(category)[0];
            if category != Category::Food {
                for (t, part) in mesh.triangles.iter().zip(&mut mesh.triangle_parts) {
                    let marked = t.iter().all(|&i| mask[i as usize]);
                    if marked {
                        *part = function;
                    } else if *part == function {
                        *part = Part::Other;
                    }
                }
            }
        }
        None => label_parts(&mut mesh)?,
    }
    Ok(mesh)
}

/// Parses bytes into vertices and triangles (file units, no checks beyond syntax).
pub fn parse_mesh(bytes: &[u8], extension: Option<&str>) -> Result<RawMesh> {
    let kind = match extension {
        Some("obj") => "obj",
        Some("stl") => "stl",
        Some("off") => "off",
        Some("ply") => "ply",
        _ => sniff(bytes).ok_or_else(|| {
            Error::Invalid(format!(
                "unknown mesh format{}: expected .obj, .stl, .off or .ply",
                extension.map(|e| format!(" '.{e}'")).unwrap_or_default()
            ))
        })?,
    };
    match kind {
        "obj" => obj::read_obj(bytes),
        "stl" => stl::read_stl(bytes),
        "off" => off::read_off(bytes),
        _ => read_ply_mesh(bytes),
    }
}

/// Format from the first bytes, for files without a known extension.
fn sniff(bytes: &[u8]) -> Option<&'static str> {
    let start = bytes.trim_ascii_start();
    if start.starts_with(b"ply") {
        Some("ply")
    } else if ["OFF", "COFF", "NOFF", "CNOFF"]
        .iter()
        .any(|k| start.starts_with(k.as_bytes()))
    {
        Some("off")
    } else if stl::is_binary_stl(bytes) || start.starts_with(b"solid") {
        Some("stl")
    } else {
        None
    }
}

/// The mesh in `format`; PLY keeps the part labels as a per-vertex `label`
/// (the part of the first triangle using the vertex).
pub fn encode_mesh(mesh: &Mesh, format: MeshFormat) -> Vec<u8> {
    let (p, t) = (&mesh.positions, &mesh.triangles);
    let vertex_labels = || {
        let mut labels = vec![Part::Other as u8; p.len()];
        let mut set = vec![false; p.len()];
        for (tri, part) in t.iter().zip(&mesh.triangle_parts) {
            for &i in tri {
                if let Some(s) = set.get_mut(i as usize).filter(|s| !**s) {
                    *s = true;
                    labels[i as usize] = *part as u8;
                }
            }
        }
        labels
    };
    match format {
        MeshFormat::Obj => obj::write_obj(p, t),
        MeshFormat::StlAscii => stl::write_stl_ascii(p, t),
        MeshFormat::StlBinary => stl::write_stl_binary(p, t),
        MeshFormat::Off => off::write_off(p, t),
        MeshFormat::PlyAscii => write_ply_mesh(p, t, Some(&vertex_labels()), PlyMeshFormat::Ascii),
        MeshFormat::PlyBinaryLittleEndian => write_ply_mesh(
            p,
            t,
            Some(&vertex_labels()),
            PlyMeshFormat::BinaryLittleEndian,
        ),
        MeshFormat::PlyBinaryBigEndian => {
            write_ply_mesh(p, t, Some(&vertex_labels()), PlyMeshFormat::BinaryBigEndian)
        }
    }
}

/// Writes `mesh` atomically (temp file in the same directory, then rename).
pub fn save_mesh(mesh: &Mesh, format: MeshFormat, path: &Path) -> Result<()> {
    crate::io::atomic::write_bytes(path, &encode_mesh(mesh, format))
}
