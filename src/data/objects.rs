//! Real objects from files next to the procedural catalogue (`[[objects]]` in the
//! generation config).
//!
//! Each entry names a file, its category, unit scale, up axis and split. Meshes
//! (OBJ, STL, OFF, PLY with faces) go the catalogue's way: import ([`import`]), surface
//! sample, GPU partial views. Scans (PCD, PLY without faces) are partial views already:
//! the scan is the object's one view and also the sample its state geometry is taken
//! from. Part labels come from the file (a per-vertex part property or the blue-255
//! mask), else the category rules (meshes only). [`load_objects`] reads and labels every
//! entry before anything expensive runs, checks that each object has the parts its
//! scenes need ([`required_parts`]) and records each file's size and content hash in
//! the config, so that the config stored in the shards changes when a file does and
//! `merge` notices.
//!
//! [`import`]: super::import

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::generate::Progress;
use super::import::{import_mesh_bytes, ImportOptions, LabelSource, UpAxis};
use super::pairs::{grasp_part, GraspPart};
use super::rules::rule_for;
use super::scan::{function_part, is_function_mark, scan_from_cloud};
use super::shard::{sha256_hex, Split};
use super::validate::{boundary_edges, is_watertight, signed_volume, MAX_OBJECT_SIZE};
use super::validate::{bounds, MIN_OBJECT_SIZE};
use super::{Category, LabelledCloud, Mesh, Part};
use crate::io::cloud::{detect_format, from_ply_table, CloudFormat};
use crate::io::{pcd, ply};
use crate::{Error, Result};

/// Keys of an `[[objects]]` entry that a config file may set.
pub const ENTRY_KEYS: [&str; 5] = ["file", "category", "scale", "up", "split"];

/// One `[[objects]]` entry.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObjectEntry {
    /// As written: relative to the config file's directory, or absolute.
    pub file: PathBuf,
    pub category: Category,
    /// File units -> metres.
    pub scale: f32,
    pub up: UpAxis,
    pub split: Split,
    /// `file` resolved to an absolute path when the config is read.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// Size and content hash, recorded when the file is loaded for generation.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stamp: Option<FileStamp>,
}

/// What identifies a file's content in the dataset metadata.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileStamp {
    pub bytes: u64,
    /// Lowercase hex SHA-256 of the content.
    pub sha256: String,
}

impl FileStamp {
    pub fn of(bytes: &[u8]) -> FileStamp {
        FileStamp {
            bytes: bytes.len() as u64,
            sha256: sha256_hex(bytes),
        }
    }
}

impl ObjectEntry {
    /// How messages name entry `index`: `objects[2] (meshes/mug.obj)`.
    pub fn label(&self, index: usize) -> String {
        format!("objects[{index}] ({})", self.file.display())
    }

    /// The path to open: the resolved one, else `file` as written.
    pub fn open_path(&self) -> &Path {
        self.path.as_deref().unwrap_or(&self.file)
    }

    /// What the file holds, by extension.
    pub fn kind(&self) -> std::result::Result<FileKind, String> {
        let ext = self
            .file
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("obj" | "stl" | "off") => Ok(FileKind::Mesh),
            Some("ply") => Ok(FileKind::Ply),
            Some("pcd") => Ok(FileKind::Scan),
            other => Err(format!(
                "unknown file type{}: expected .obj, .stl, .off (meshes), .ply (a mesh, or a scan without faces) or .pcd (a scan)",
                other.map(|e| format!(" '.{e}'")).unwrap_or_default()
            )),
        }
    }
}

/// File kinds by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    Mesh,
    /// A mesh when the header declares faces, else a scan.
    Ply,
    Scan,
}

/// Deserializes the `objects` list; every error names the entry (`objects[i] (file)`),
/// which serde's own messages for a derived struct would not. Goes through a
/// self-describing value so that TOML configs and the JSON in shard metadata read
/// alike.
pub fn deserialize_entries<'de, D>(
    deserializer: D,
) -> std::result::Result<Vec<ObjectEntry>, D::Error>
where
    D: serde::Deserializer<'de>,
{
    use serde::de::Error as _;
    let values = Vec::<serde_json::Value>::deserialize(deserializer)?;
    values
        .into_iter()
        .enumerate()
        .map(|(i, v)| parse_entry(i, v).map_err(D::Error::custom))
        .collect()
}

fn parse_entry(i: usize, value: serde_json::Value) -> std::result::Result<ObjectEntry, String> {
    use serde_json::Value;
    let Value::Object(map) = value else {
        return Err(format!(
            "objects[{i}]: expected a table with keys {}",
            ENTRY_KEYS.join(", ")
        ));
    };
    let file = match map.get("file") {
        Some(Value::String(s)) if !s.trim().is_empty() => PathBuf::from(s),
        Some(other) => {
            return Err(format!(
                "objects[{i}]: file = {other} must be a path string"
            ))
        }
        None => {
            return Err(format!(
                "objects[{i}]: missing 'file' (the mesh or scan path)"
            ))
        }
    };
    let label = format!("objects[{i}] ({})", file.display());
    if let Some(key) = map
        .keys()
        .find(|k| !ENTRY_KEYS.contains(&k.as_str()) && *k != "path" && *k != "stamp")
    {
        return Err(format!(
            "{label}: unknown key '{key}' (expected {})",
            ENTRY_KEYS.join(", ")
        ));
    }
    let text = |key: &str| -> std::result::Result<Option<&str>, String> {
        match map.get(key) {
            None => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.as_str())),
            Some(other) => Err(format!("{label}: {key} = {other} must be a string")),
        }
    };
    let category = match text("category")? {
        Some(c) => c.parse::<Category>().map_err(|e| format!("{label}: {e}"))?,
        None => {
            return Err(format!(
                "{label}: missing 'category' (bottle, bowl, cup, plate, hammer or food)"
            ))
        }
    };
    let split = match text("split")? {
        Some(s) => s.parse::<Split>().map_err(|e| format!("{label}: {e}"))?,
        None => return Err(format!("{label}: missing 'split' (train, val or test)")),
    };
    let up = match text("up")? {
        Some(u) => u.parse::<UpAxis>().map_err(|e| format!("{label}: {e}"))?,
        None => UpAxis::PlusZ,
    };
    let scale = match map.get("scale") {
        None => 1.0,
        Some(Value::Number(n)) => n.as_f64().unwrap_or(f64::NAN) as f32,
        Some(other) => {
            return Err(format!(
                "{label}: scale = {other} must be a positive number (file units -> metres)"
            ))
        }
    };
    let path = match map.get("path") {
        None => None,
        Some(Value::String(s)) => Some(PathBuf::from(s)),
        Some(other) => return Err(format!("{label}: path = {other} must be a string")),
    };
    let stamp = match map.get("stamp") {
        None => None,
        Some(v) => Some(
            serde_json::from_value::<FileStamp>(v.clone())
                .map_err(|e| format!("{label}: stamp: {e}"))?,
        ),
    };
    Ok(ObjectEntry {
        file,
        category,
        scale,
        up,
        split,
        path,
        stamp,
    })
}

/// Checks what can be checked without reading the files: scale and file type.
pub fn validate_entries(entries: &[ObjectEntry]) -> Result<()> {
    for (i, e) in entries.iter().enumerate() {
        let bad = |m: String| Err(Error::Invalid(format!("{}: {m}", e.label(i))));
        if !(e.scale.is_finite() && e.scale > 0.0) {
            return bad(format!(
                "scale = {} must be a positive number (file units -> metres)",
                e.scale
            ));
        }
        if let Err(m) = e.kind() {
            return bad(m);
        }
    }
    Ok(())
}

/// Resolves every entry's `file` against `base` (the config file's directory) into
/// an absolute `path`. Entries must not carry a `path` or `stamp` yet: those are
/// recorded by generation, not written by hand.
pub fn resolve_paths(entries: &mut [ObjectEntry], base: &Path) -> Result<()> {
    for (i, e) in entries.iter_mut().enumerate() {
        if e.path.is_some() || e.stamp.is_some() {
            return Err(Error::Invalid(format!(
                "{}: 'path' and 'stamp' are recorded in the dataset metadata by mechknow; write only {}",
                e.label(i),
                ENTRY_KEYS.join(", ")
            )));
        }
        let joined = base.join(&e.file);
        let absolute = std::path::absolute(&joined).map_err(|source| Error::Io {
            path: joined.clone(),
            source,
        })?;
        e.path = Some(absolute);
    }
    Ok(())
}

/// A loaded file object's geometry.
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// Sampled and rendered like a catalogue instance.
    Mesh(Mesh),
    /// Already a partial view: the object's only view and its full sample.
    Scan(LabelledCloud),
}

/// One loaded `[[objects]]` entry.
#[derive(Clone, Debug, PartialEq)]
pub struct FileObject {
    /// Position in `config.objects`.
    pub entry: usize,
    /// `objects[2] (meshes/mug.obj)`: how messages name it.
    pub label: String,
    /// Instance name in the shards, `objects[2]:mug`.
    pub name: String,
    pub category: Category,
    pub split: Split,
    pub shape: Shape,
    /// What loading dropped or noticed (also reported through `Progress`).
    pub warnings: Vec<String>,
}

impl FileObject {
    /// Parts present on the object.
    pub fn parts(&self) -> Vec<Part> {
        let all: &[Part] = match &self.shape {
            Shape::Mesh(m) => &m.triangle_parts,
            Shape::Scan(s) => &s.parts,
        };
        Part::ALL.into_iter().filter(|p| all.contains(p)).collect()
    }
}

/// Parts an object of `category` needs for the scenes it takes part in: its grasp
/// part (a cup's handle when it has one, else its body) and its own function part
/// (mouth for pour, hammer head for pound, plate support surface). Food is grasped,
/// pounded and supported as a whole, so it needs none; a drawer's interior shows only
/// in its open state, which only catalogue drawers have, so a drawer file needs its
/// handle alone.
pub fn required_parts(category: Category, has_handle: bool) -> Vec<Part> {
    let mut out = Vec::new();
    if category != Category::Food && category != Category::Drawer {
        out.push(function_part(category));
    }
    if let Some(GraspPart::Only(p)) = grasp_part(category, has_handle) {
        if !out.contains(&p) {
            out.push(p);
        }
    }
    out
}

/// Reads, scales, orients and labels every entry of `config.objects`, and records
/// each file's stamp in `config`. Errors name the entry; warnings go to `progress`.
pub fn load_objects(
    config: &mut super::config::GenerateConfig,
    progress: &Progress,
) -> Result<Vec<FileObject>> {
    let mut out = Vec::with_capacity(config.objects.len());
    for (i, entry) in config.objects.iter_mut().enumerate() {
        let label = entry.label(i);
        let (object, stamp) =
            load_entry(i, entry).map_err(|e| Error::Invalid(format!("{label}: {e}")))?;
        for w in &object.warnings {
            progress.warn(&format!("{label}: {w}"));
        }
        entry.stamp = Some(stamp);
        out.push(object);
    }
    Ok(out)
}

/// One entry; errors do not name it (the caller does).
fn load_entry(i: usize, entry: &ObjectEntry) -> Result<(FileObject, FileStamp)> {
    let path = entry.open_path();
    let bytes = std::fs::read(path).map_err(|e| {
        Error::Invalid(format!(
            "cannot read {}: {e} (relative paths are taken from the config file's directory)",
            path.display()
        ))
    })?;
    let stamp = FileStamp::of(&bytes);
    let kind = entry.kind().map_err(Error::Invalid)?;
    let stem = entry
        .file
        .file_stem()
        .map(|s| s.to_string_lossy().replace(['+', '"'], "_"))
        .unwrap_or_else(|| "object".into());
    let name = format!("objects[{i}]:{stem}");
    let options = ImportOptions {
        scale: entry.scale,
        up: entry.up,
    };
    let is_mesh = match kind {
        FileKind::Mesh => true,
        FileKind::Scan => false,
        FileKind::Ply => ply_declares_faces(&bytes),
    };
    let (shape, warnings) = if is_mesh {
        let ext = entry
            .file
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        let imported = import_mesh_bytes(&bytes, ext.as_deref(), &name, entry.category, &options)?;
        check_mesh_parts(&imported.mesh, imported.report.labels)?;
        (Shape::Mesh(imported.mesh), imported.report.warnings())
    } else {
        let (scan, warnings) = load_scan_bytes(path, &bytes, entry.category, &options)?;
        (Shape::Scan(scan), warnings)
    };
    Ok((
        FileObject {
            entry: i,
            label: entry.label(i),
            name,
            category: entry.category,
            split: entry.split,
            shape,
            warnings,
        },
        stamp,
    ))
}

/// Whether a PLY header declares a `face` element with at least one face (MeshLab
/// writes `element face 0` for point clouds).
fn ply_declares_faces(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(1 << 16)];
    let text = String::from_utf8_lossy(head);
    for line in text.lines() {
        let mut toks = line.split_ascii_whitespace();
        match (toks.next(), toks.next(), toks.next()) {
            (Some("element"), Some("face"), Some(n)) => {
                return n.parse::<u64>().is_ok_and(|n| n > 0)
            }
            (Some("end_header"), _, _) => return false,
            _ => {}
        }
    }
    false
}

/// A scan in metres, +z up, centred; warns about dropped non-finite points.
fn load_scan_bytes(
    path: &Path,
    bytes: &[u8],
    category: Category,
    options: &ImportOptions,
) -> Result<(LabelledCloud, Vec<String>)> {
    let cloud = match detect_format(path, bytes) {
        Some(CloudFormat::Pcd) => pcd::read_pcd(bytes)
            .map(|p| p.cloud)
            .map_err(|e| Error::Invalid(e.to_string()))?,
        Some(CloudFormat::Ply) => {
            let table = ply::read_ply(bytes).map_err(|e| Error::Invalid(e.to_string()))?;
            from_ply_table(&table).map_err(Error::Invalid)?
        }
        None => {
            return Err(Error::Invalid(
                "not a PLY or PCD point cloud (no 'ply' magic or PCD header)".into(),
            ))
        }
    };
    let mut warnings = Vec::new();
    if cloud.skipped_non_finite > 0 {
        warnings.push(format!(
            "skipped {} of {} points with a non-finite coordinate",
            cloud.skipped_non_finite,
            cloud.skipped_non_finite + cloud.len()
        ));
    }
    let mut scan = scan_from_cloud(&cloud, category).map_err(Error::Invalid)?;
    for p in &mut scan.points {
        *p = options.up.to_z_up(*p).map(|v| v * options.scale);
    }
    let size = scan_size(&scan);
    if size > MAX_OBJECT_SIZE {
        return Err(Error::Invalid(format!(
            "the scan's largest side is {size:.4} m, more than {MAX_OBJECT_SIZE} m: are the units millimetres? set scale (e.g. 0.001 for mm, 0.01 for cm)"
        )));
    }
    if size < MIN_OBJECT_SIZE {
        return Err(Error::Invalid(format!(
            "the scan's largest side is {size:.6} m, less than {MIN_OBJECT_SIZE} m: are the units kilometres or is the scan normalised? set scale to convert to metres"
        )));
    }
    let marked = match (&cloud.label, cloud.label_name.as_deref(), &cloud.rgb) {
        (Some(_), Some("label" | "part"), _) => "its part label property",
        (_, _, Some(rgb)) if rgb.iter().any(|c| is_function_mark(*c)) => {
            "its blue-255 colour marks"
        }
        _ => "nothing (no part label property, no blue-255 colour marks)",
    };
    let has_handle = scan.parts.contains(&Part::Handle);
    if let Some(missing) = required_parts(category, has_handle)
        .into_iter()
        .find(|p| !scan.parts.contains(p))
    {
        return Err(Error::Invalid(format!(
            "the scan has no {} point, which {category} scenes need; its parts come from {marked}: mark the {} with blue 255 (red and green below 255) or give the points a 'part' property (ids: body 0, shoulder 1, neck 2, mouth 3, handle 4, head 5, support_surface 6, other 7)",
            missing.name(),
            missing.name()
        )));
    }
    Ok((scan, warnings))
}

fn scan_size(scan: &LabelledCloud) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &scan.points {
        for k in 0..3 {
            lo[k] = lo[k].min(f64::from(p[k]));
            hi[k] = hi[k].max(f64::from(p[k]));
        }
    }
    (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max)
}

/// Errors when the mesh lacks a part its scenes need, naming where the labels came
/// from and, for a rule, what the rule needs.
fn check_mesh_parts(mesh: &Mesh, source: LabelSource) -> Result<()> {
    let category = mesh.category;
    let has_handle = mesh.triangle_parts.contains(&Part::Handle);
    let Some(missing) = required_parts(category, has_handle)
        .into_iter()
        .find(|p| !mesh.triangle_parts.contains(p))
    else {
        return Ok(());
    };
    let part = missing.name();
    let marks = "mark it in a PLY file with blue-255 vertex colours (the function part) or a per-vertex 'part' property";
    let msg = match source {
        LabelSource::PartProperty => format!(
            "the file's per-vertex part labels give no triangle the {category}'s {part} part (id {}), which its scenes need",
            missing as u8
        ),
        LabelSource::ColourMask if missing == function_part(category) => format!(
            "the blue-255 colour marks cover no whole triangle, so the {category} has no {part}, which its scenes need; mark all three corners of the {part}'s triangles"
        ),
        LabelSource::ColourMask | LabelSource::Rules => {
            let rule = rule_for(category, missing);
            let (lo, hi) = bounds(mesh);
            let extent = [0, 1, 2].map(|k| hi[k] - lo[k]);
            let mut needs = rule.needs.to_string();
            if rule.needs_closed_surface {
                needs += &if !is_watertight(mesh) {
                    format!(
                        "; this mesh is open ({} boundary edges), so the rule cannot tell its outside from its inside",
                        boundary_edges(mesh)
                    )
                } else if signed_volume(mesh) < 0.0 {
                    "; this mesh is closed but inside out (negative volume): reverse its faces' winding".to_string()
                } else {
                    String::new()
                };
            }
            format!(
                "{} found no {part} triangle, which {category} scenes need: the rule {needs}; the mesh spans {:.3} x {:.3} x {:.3} m (x, y, z) with +z up (set up = \"+y\" for a y-up file); or {marks}",
                rule.name, extent[0], extent[1], extent[2]
            )
        }
    };
    Err(Error::Invalid(msg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamp_is_size_and_sha256() {
        let s = FileStamp::of(b"abc");
        assert_eq!(s.bytes, 3);
        assert_eq!(
            s.sha256,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn ply_kind_follows_the_face_count() {
        let head = |faces: &str| {
            format!("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n{faces}end_header\n")
        };
        assert!(ply_declares_faces(
            head("element face 2\nproperty list uchar int vertex_indices\n").as_bytes()
        ));
        assert!(!ply_declares_faces(
            head("element face 0\nproperty list uchar int vertex_indices\n").as_bytes()
        ));
        assert!(!ply_declares_faces(head("").as_bytes()));
        // Data after the header is not header.
        assert!(!ply_declares_faces(
            format!("{}element face 9\n", head("")).as_bytes()
        ));
    }

    #[test]
    fn required_parts_follow_the_pair_types() {
        use Category::*;
        assert_eq!(required_parts(Bottle, false), [Part::Mouth, Part::Body]);
        assert_eq!(required_parts(Cup, true), [Part::Mouth, Part::Handle]);
        assert_eq!(required_parts(Cup, false), [Part::Mouth, Part::Body]);
        assert_eq!(required_parts(Bowl, false), [Part::Mouth]);
        assert_eq!(required_parts(Plate, false), [Part::SupportSurface]);
        assert_eq!(required_parts(Hammer, false), [Part::Head, Part::Handle]);
        assert!(required_parts(Food, false).is_empty());
    }
}
