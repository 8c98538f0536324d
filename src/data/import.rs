//! Mesh importers (OBJ, STL ascii/binary, OFF, PLY).
//!
//! `load_mesh` picks the parser by extension, falling back to the file's first bytes
//! (`ply`, `OFF`, `solid`, binary STL size) when the extension is unknown; multiplies
//! by the unit scale and turns the file's up axis to +z ([`ImportOptions`]); drops
//! degenerate triangles and vertices no triangle uses (counted in [`ImportReport`]:
//! real files often hold a few, and partial views need neither); validates
//! (`validate::validate_mesh`, which also catches wrong units); moves the origin to
//! the surface centroid; and labels parts: per-vertex `label`/`part` ids from a PLY
//! file (a triangle takes the id two or three of its corners share, else its first
//! corner's), else the category rules (`rules::label_parts`). A PLY colour mask
//! (blue 255, red and green below) marks the category's function part
//! (`catalogue::function_parts`) on triangles whose three corners are all marked (two
//! would also take the ring of triangles around the marked region); the rules label
//! the rest, and rule-found function triangles outside the mask become `Other`. A
//! coloured file without any marked vertex is labelled by the rules alone, as scans
//! are (`data::scan`). Edges shared by more than two triangles are counted, not
//! rejected.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::catalogue::function_parts;
use super::rules::label_parts;
use super::surface::surface_centroid;
use super::validate::{drop_degenerate, non_manifold_edges, validate_mesh};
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

/// The axis that points up in a file; imports turn it to +z, the frame of the
/// catalogue and of the part rules.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum UpAxis {
    #[default]
    #[serde(rename = "+z")]
    PlusZ,
    /// Y-up files (many OBJ exports, ModelNet).
    #[serde(rename = "+y")]
    PlusY,
}

impl UpAxis {
    pub fn name(self) -> &'static str {
        match self {
            UpAxis::PlusZ => "+z",
            UpAxis::PlusY => "+y",
        }
    }

    /// `p` in the file's axes, in a +z-up frame. +y up turns by +90 degrees about x,
    /// `(x, y, z) -> (x, -z, y)`: a rotation, so handedness and winding are kept.
    pub fn to_z_up(self, p: [f32; 3]) -> [f32; 3] {
        match self {
            UpAxis::PlusZ => p,
            UpAxis::PlusY => [p[0], -p[2], p[1]],
        }
    }
}

impl std::str::FromStr for UpAxis {
    type Err = Error;
    fn from_str(s: &str) -> Result<UpAxis> {
        match s.trim() {
            "+z" => Ok(UpAxis::PlusZ),
            "+y" => Ok(UpAxis::PlusY),
            _ => Err(Error::Invalid(format!(
                "up = '{s}' is not an up axis: expected \"+z\" (the default) or \"+y\""
            ))),
        }
    }
}

/// How file coordinates become metres with +z up: `p_m = to_z_up(p_file) * scale`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImportOptions {
    /// File units -> metres.
    pub scale: f32,
    pub up: UpAxis,
}

impl ImportOptions {
    /// `scale`, +z up.
    pub fn scale(scale: f32) -> ImportOptions {
        ImportOptions {
            scale,
            up: UpAxis::PlusZ,
        }
    }
}

/// Where a mesh's part labels came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LabelSource {
    /// A per-vertex `label`/`part` property.
    PartProperty,
    /// The blue-255 colour mask (function part) and the rules (the rest).
    ColourMask,
    /// The category rules alone (`data::rules`).
    Rules,
}

/// What an import removed or noticed on the way.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImportReport {
    /// Triangles in the file (polygons split into fans).
    pub triangles_read: usize,
    /// Zero-area triangles and triangles with a repeated corner, dropped.
    pub degenerate_dropped: usize,
    /// Vertices no (kept) triangle uses, dropped: they would stretch the bounds that
    /// the size check and the part rules measure.
    pub unused_vertices: usize,
    /// Edges used by more than two triangles, kept.
    pub non_manifold_edges: usize,
    pub labels: LabelSource,
}

impl ImportReport {
    /// One line per thing worth a warning (empty for a clean mesh).
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.degenerate_dropped > 0 {
            out.push(format!(
                "dropped {} of {} triangles as degenerate (zero area or a repeated corner)",
                self.degenerate_dropped, self.triangles_read
            ));
        }
        match self.unused_vertices {
            0 => {}
            1 => out.push("dropped 1 vertex that no triangle uses".into()),
            n => out.push(format!("dropped {n} vertices that no triangle uses")),
        }
        if self.non_manifold_edges > 0 {
            let (n, verb) = match self.non_manifold_edges {
                1 => ("1 edge".to_string(), "is"),
                n => (format!("{n} edges"), "are"),
            };
            out.push(format!(
                "{n} {verb} shared by more than two triangles (non-manifold); kept, partial views need no closed surface"
            ));
        }
        out
    }
}

/// An imported mesh and what the import changed.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportedMesh {
    pub mesh: Mesh,
    pub report: ImportReport,
}

/// Loads a mesh, multiplies coordinates by `scale` (file units -> metres), moves the
/// origin to the surface centroid and labels parts (file labels, else category rules).
/// Prints the [`ImportReport`] warnings to stderr; [`import_mesh`] returns them.
pub fn load_mesh(path: &Path, category: Category, scale: f32) -> Result<Mesh> {
    let imported = import_mesh(path, category, &ImportOptions::scale(scale))?;
    for w in imported.report.warnings() {
        eprintln!("warning: {}: {w}", path.display());
    }
    Ok(imported.mesh)
}

/// [`load_mesh`] with an up axis, returning the import report instead of printing it.
pub fn import_mesh(
    path: &Path,
    category: Category,
    options: &ImportOptions,
) -> Result<ImportedMesh> {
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
    import_mesh_bytes(&bytes, extension.as_deref(), &name, category, options)
        .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
}

/// `load_mesh` on bytes: `extension` (lower case, no dot) picks the parser, else
/// the bytes do. The import report is dropped ([`import_mesh_bytes`] keeps it).
pub fn decode_mesh(
    bytes: &[u8],
    extension: Option<&str>,
    name: &str,
    category: Category,
    scale: f32,
) -> Result<Mesh> {
    import_mesh_bytes(
        bytes,
        extension,
        name,
        category,
        &ImportOptions::scale(scale),
    )
    .map(|m| m.mesh)
}

/// [`import_mesh`] on bytes.
pub fn import_mesh_bytes(
    bytes: &[u8],
    extension: Option<&str>,
    name: &str,
    category: Category,
    options: &ImportOptions,
) -> Result<ImportedMesh> {
    let scale = options.scale;
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::Invalid(format!(
            "scale must be a positive number, got {scale}"
        )));
    }
    let raw = parse_mesh(bytes, extension)?;
    let RawMesh {
        positions,
        triangles,
        mut labels,
    } = raw;
    let triangles_read = triangles.len();
    let mut mesh = Mesh {
        name: name.to_string(),
        category,
        triangle_parts: vec![Part::Other; triangles.len()],
        positions: positions
            .iter()
            .map(|p| options.up.to_z_up(*p).map(|v| v * scale))
            .collect(),
        triangles,
    };
    // Hard errors first: dropping degenerate triangles measures areas, which
    // non-finite vertices would make meaningless.
    if mesh.positions.is_empty() || mesh.triangles.is_empty() {
        return Err(Error::Invalid(format!(
            "mesh '{name}': empty mesh ({} vertices, {} triangles)",
            mesh.positions.len(),
            mesh.triangles.len()
        )));
    }
    if let Some((i, p)) = mesh.first_non_finite_vertex() {
        return Err(Error::Invalid(format!(
            "mesh '{name}': vertex {i} has a non-finite coordinate {p:?}"
        )));
    }
    let n = mesh.positions.len();
    if let Some((t, tri)) = mesh
        .triangles
        .iter()
        .enumerate()
        .find(|(_, tri)| tri.iter().any(|&i| i as usize >= n))
    {
        return Err(Error::Invalid(format!(
            "mesh '{name}': triangle {t} references a vertex in {tri:?} but there are {n} vertices"
        )));
    }
    let degenerate_dropped = drop_degenerate(&mut mesh);
    if mesh.triangles.is_empty() {
        return Err(Error::Invalid(format!(
            "mesh '{name}': all {triangles_read} triangles are degenerate (zero area or a repeated corner): nothing to sample or render"
        )));
    }
    let unused_vertices = drop_unused_vertices(&mut mesh, &mut labels);
    validate_mesh(&mesh)?;
    let non_manifold = non_manifold_edges(&mesh);
    let c = surface_centroid(&mesh)?;
    for p in &mut mesh.positions {
        for k in 0..3 {
            p[k] -= c[k];
        }
    }
    // Centring rounds: a mesh exactly at a limit (e.g. a 3 m side) can cross
    // it, and the mesh returned is the one that must be valid (fuzz_obj found it).
    validate_mesh(&mesh)?;
    // Colours without any mark say nothing about parts (a plain coloured export).
    if matches!(&labels, Some(VertexLabels::FunctionMask(m)) if !m.contains(&true)) {
        labels = None;
    }
    let source = match labels {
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
            LabelSource::PartProperty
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
            LabelSource::ColourMask
        }
        None => {
            label_parts(&mut mesh)?;
            LabelSource::Rules
        }
    };
    Ok(ImportedMesh {
        mesh,
        report: ImportReport {
            triangles_read,
            degenerate_dropped,
            unused_vertices,
            non_manifold_edges: non_manifold,
            labels: source,
        },
    })
}

/// Drops the vertices no triangle uses, renumbering triangles and per-vertex labels;
/// returns how many were dropped.
fn drop_unused_vertices(mesh: &mut Mesh, labels: &mut Option<VertexLabels>) -> usize {
    let n = mesh.positions.len();
    let mut used = vec![false; n];
    for &i in mesh.triangles.iter().flatten() {
        if let Some(u) = used.get_mut(i as usize) {
            *u = true;
        }
    }
    let unused = used.iter().filter(|u| !**u).count();
    if unused == 0 {
        return 0;
    }
    let mut new_index = vec![u32::MAX; n];
    let mut next = 0u32;
    for (v, u) in used.iter().enumerate() {
        if *u {
            new_index[v] = next;
            next += 1;
        }
    }
    fn keep<T: Clone>(values: &[T], used: &[bool]) -> Vec<T> {
        values
            .iter()
            .zip(used)
            .filter(|(_, u)| **u)
            .map(|(v, _)| v.clone())
            .collect()
    }
    mesh.positions = keep(&mesh.positions, &used);
    for i in mesh.triangles.iter_mut().flatten() {
        if let Some(&j) = new_index.get(*i as usize) {
            *i = j;
        }
    }
    *labels = match labels.take() {
        Some(VertexLabels::Parts(ids)) if ids.len() == n => {
            Some(VertexLabels::Parts(keep(&ids, &used)))
        }
        Some(VertexLabels::FunctionMask(m)) if m.len() == n => {
            Some(VertexLabels::FunctionMask(keep(&m, &used)))
        }
        other => other,
    };
    unused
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
