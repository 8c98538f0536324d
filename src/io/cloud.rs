//! One point-cloud type for PLY and PCD files, and [`read_cloud`], which picks the
//! reader by the file's magic (then its extension).
//!
//! What is extracted from either format:
//! - `x y z` as f32; points with a non-finite coordinate are dropped and counted in
//!   [`PointCloud::skipped_non_finite`] (organised PCD clouds mark missing pixels by NaN).
//! - colour: PLY `red green blue` (integer 0..=255, or float 0..=1 scaled by 255); PCD
//!   packed `rgb`/`rgba`.
//! - one integer label: the first of [`LABEL_FIELDS`] the file has (integer or
//!   integral float values); its name is kept in [`PointCloud::label_name`].
//!
//! Any other property is ignored.

use std::path::Path;

use super::{pcd, ply};
use crate::{Error, Result};

/// Property names read as the per-point label, in order of preference.
pub const LABEL_FIELDS: [&str; 4] = ["label", "instance", "part", "class"];

/// Points with optional colour and label, all vectors of equal length.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub xyz: Vec<[f32; 3]>,
    pub rgb: Option<Vec<[u8; 3]>>,
    /// From the `label`, `instance`, `part` or `class` property (see [`LABEL_FIELDS`]).
    pub label: Option<Vec<i64>>,
    /// Which property `label` came from.
    pub label_name: Option<String>,
    /// Points dropped because a coordinate was NaN or infinite.
    pub skipped_non_finite: usize,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }
    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
}

/// File formats [`read_cloud`] understands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudFormat {
    Ply,
    Pcd,
}

/// The format from the first bytes (`ply` magic, PCD header), else from the extension.
pub fn detect_format(path: &Path, bytes: &[u8]) -> Option<CloudFormat> {
    if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
        return Some(CloudFormat::Ply);
    }
    if pcd::looks_like_pcd(bytes) {
        return Some(CloudFormat::Pcd);
    }
    let ext = path.extension()?.to_str()?.to_ascii_lowercase();
    match ext.as_str() {
        "ply" => Some(CloudFormat::Ply),
        "pcd" => Some(CloudFormat::Pcd),
        _ => None,
    }
}

/// Reads a PLY or PCD point cloud. Errors name the file.
pub fn read_cloud(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    match detect_format(path, &bytes) {
        Some(CloudFormat::Pcd) => pcd::read_pcd(&bytes)
            .map(|p| p.cloud)
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display()))),
        Some(CloudFormat::Ply) => {
            let table = ply::read_ply(&bytes)
                .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
            from_ply_table(&table).map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
        }
        None => Err(Error::Invalid(format!(
            "{}: not a PLY or PCD point cloud (no 'ply' magic or PCD header, extension not .ply/.pcd)",
            path.display()
        ))),
    }
}

/// Converts a PLY vertex table (see [`ply::read_ply`]).
pub fn from_ply_table(table: &ply::PointCloud) -> std::result::Result<PointCloud, String> {
    let column = |name: &str| {
        table
            .properties
            .iter()
            .position(|p| p.name == name)
            .map(|i| (&table.properties[i], table.columns[i].as_slice()))
    };
    let axis = |name: &str| {
        column(name)
            .map(|(_, c)| c)
            .ok_or_else(|| format!("the vertex element has no '{name}' property"))
    };
    let (x, y, z) = (axis("x")?, axis("y")?, axis("z")?);
    let n = table.len();
    let colour = match (column("red"), column("green"), column("blue")) {
        (Some(r), Some(g), Some(b)) => Some([r, g, b]),
        _ => None,
    };
    let label = LABEL_FIELDS
        .iter()
        .find_map(|name| column(name).map(|c| (*name, c)));
    let mut out = PointCloud {
        xyz: Vec::with_capacity(n),
        rgb: colour.map(|_| Vec::with_capacity(n)),
        label: label.map(|_| Vec::with_capacity(n)),
        label_name: label.map(|(name, _)| name.to_string()),
        skipped_non_finite: 0,
    };
    for i in 0..n {
        let p = [x[i] as f32, y[i] as f32, z[i] as f32];
        if !p.iter().all(|v| v.is_finite()) {
            out.skipped_non_finite += 1;
            continue;
        }
        out.xyz.push(p);
        if let (Some(cols), Some(rgb)) = (&colour, out.rgb.as_mut()) {
            let mut c = [0u8; 3];
            for (k, (prop, col)) in cols.iter().enumerate() {
                c[k] = colour_byte(prop.ty, col[i]).ok_or_else(|| {
                    format!(
                        "vertex {i}: {} = {} is not a colour ({})",
                        prop.name,
                        col[i],
                        colour_rule(prop.ty)
                    )
                })?;
            }
            rgb.push(c);
        }
        if let (Some((name, (_, col))), Some(labels)) = (&label, out.label.as_mut()) {
            let v = col[i];
            if !(v.is_finite() && v.fract() == 0.0 && v.abs() < 9.2e18) {
                return Err(format!("vertex {i}: {name} = {v} is not an integer label"));
            }
            labels.push(v as i64);
        }
    }
    Ok(out)
}

fn colour_rule(ty: ply::PropertyType) -> &'static str {
    if ty.is_integer() {
        "integers must be 0..=255"
    } else {
        "floats must be 0..=1"
    }
}

fn colour_byte(ty: ply::PropertyType, v: f64) -> Option<u8> {
    if ty.is_integer() {
        (0.0..=255.0).contains(&v).then_some(v as u8)
    } else {
        (0.0..=1.0).contains(&v).then(|| (v * 255.0).round() as u8)
    }
}
