//! PCD (Point Cloud Library) reader and writer.
//!
//! Reads header versions 0.7 and older (v0.5/0.6 files may lack `VIEWPOINT`, `TYPE`,
//! `COUNT`, `WIDTH`/`HEIGHT`; `COLUMNS` is accepted for `FIELDS`) with `DATA ascii`,
//! `binary` and `binary_compressed` (LZF, column-major, as PCL writes it).
//!
//! Returned fields: `x y z` (required, count 1), colour from `rgb` or `rgba` (size 4,
//! count 1; packed `0x??RRGGBB` stored as float bits or as an integer) and one integer
//! label from the first of [`LABEL_FIELDS`] present (any integer or float type; a float
//! must hold an integral value). Every other field is skipped, whatever its size or count.
//!
//! Points with a non-finite coordinate (the NaN points of organised clouds) are dropped
//! and counted in [`PointCloud::skipped_non_finite`]. The `VIEWPOINT` is parsed and
//! returned but not applied (PCL does not apply it on load either).
//!
//! Missing header defaults follow PCL: `SIZE` 4, `TYPE` F, `COUNT` 1, `HEIGHT` 1,
//! `WIDTH` = `POINTS`, `POINTS` = `WIDTH * HEIGHT`; `WIDTH * HEIGHT` must equal `POINTS`.
//!
//! The reader never panics and never trusts declared counts for allocation.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::cloud::{PointCloud, LABEL_FIELDS};

/// Body encoding of a PCD file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdData {
    Ascii,
    Binary,
    /// LZF-compressed, fields stored one after the other (column-major).
    BinaryCompressed,
}

impl PcdData {
    pub fn name(self) -> &'static str {
        match self {
            PcdData::Ascii => "ascii",
            PcdData::Binary => "binary",
            PcdData::BinaryCompressed => "binary_compressed",
        }
    }
}

/// Scalar kind of a field (`TYPE` letter).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldKind {
    /// `I`: signed integer.
    Signed,
    /// `U`: unsigned integer.
    Unsigned,
    /// `F`: IEEE float (size 4 or 8).
    Float,
}

/// One `FIELDS` entry with its `SIZE`, `TYPE` and `COUNT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PcdField {
    pub name: String,
    /// Bytes per element: 1, 2, 4 or 8.
    pub size: usize,
    pub kind: FieldKind,
    /// Elements per point (e.g. 33 for an FPFH descriptor).
    pub count: usize,
}

/// The parsed header.
#[derive(Debug, Clone, PartialEq)]
pub struct PcdHeader {
    pub version: Option<String>,
    pub fields: Vec<PcdField>,
    pub width: usize,
    /// 1 for unorganised clouds; the image height for organised ones.
    pub height: usize,
    /// `tx ty tz qw qx qy qz` when present.
    pub viewpoint: Option<[f64; 7]>,
    pub points: usize,
    pub data: PcdData,
    /// Byte offset of the body (just after the `DATA` line).
    pub body_offset: usize,
    /// 1-based line number of the `DATA` line (ascii point lines follow it).
    pub data_line: usize,
}

impl PcdHeader {
    /// Bytes of one point in the binary encodings.
    pub fn point_size(&self) -> usize {
        // Overflow was ruled out when the header was parsed.
        self.fields.iter().map(|f| f.size * f.count).sum()
    }
}

/// A PCD file: its header and the extracted cloud.
#[derive(Debug, Clone, PartialEq)]
pub struct PcdCloud {
    pub header: PcdHeader,
    pub cloud: PointCloud,
}

#[derive(Debug, thiserror::Error)]
pub enum PcdError {
    #[error("PCD header line {line}: {msg}")]
    Header { line: usize, msg: String },
    #[error("PCD header: {0}")]
    HeaderEnd(String),
    #[error("PCD point {index}: {msg}")]
    Point { index: usize, msg: String },
    #[error("PCD binary_compressed body: {0}")]
    Compressed(String),
    #[error("I/O error on {}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A parse error with the file it came from.
    #[error("{}: {source}", .path.display())]
    File {
        path: PathBuf,
        #[source]
        source: Box<PcdError>,
    },
    /// I/O error from the writer given to [`write_pcd`].
    #[error("I/O error while writing PCD: {0}")]
    Write(#[from] std::io::Error),
    #[error("cannot write PCD: {0}")]
    Unwritable(String),
}

impl From<PcdError> for crate::Error {
    fn from(e: PcdError) -> Self {
        match e {
            PcdError::Io { path, source } => crate::Error::Io { path, source },
            other => crate::Error::Invalid(other.to_string()),
        }
    }
}

fn header_err(line: usize, msg: impl Into<String>) -> PcdError {
    PcdError::Header {
        line,
        msg: msg.into(),
    }
}

fn point_err(index: usize, msg: impl Into<String>) -> PcdError {
    PcdError::Point {
        index,
        msg: msg.into(),
    }
}

/// True when `bytes` start like a PCD header (a `#` comment, `VERSION`, `FIELDS` or `COLUMNS`).
pub fn looks_like_pcd(bytes: &[u8]) -> bool {
    let head = &bytes[..bytes.len().min(64)];
    let text = String::from_utf8_lossy(head);
    let t = text.trim_start();
    ["#", "VERSION", "FIELDS", "COLUMNS"]
        .iter()
        .any(|k| t.starts_with(k))
}

/// Parses the header up to and including the `DATA` line.
pub fn parse_header(bytes: &[u8]) -> Result<PcdHeader, PcdError> {
    #[derive(Default)]
    struct Seen {
        version: Option<(usize, Vec<String>)>,
        fields: Option<(usize, Vec<String>)>,
        size: Option<(usize, Vec<String>)>,
        ty: Option<(usize, Vec<String>)>,
        count: Option<(usize, Vec<String>)>,
        width: Option<(usize, Vec<String>)>,
        height: Option<(usize, Vec<String>)>,
        viewpoint: Option<(usize, Vec<String>)>,
        points: Option<(usize, Vec<String>)>,
    }
    let mut seen = Seen::default();
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let (data, data_line) = loop {
        if pos >= bytes.len() {
            return Err(PcdError::HeaderEnd(format!(
                "no DATA line (the file ends after {line_no} header lines)"
            )));
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| pos + i);
        let raw = &bytes[pos..end];
        pos = (end + 1).min(bytes.len());
        line_no += 1;
        let text = std::str::from_utf8(raw)
            .map_err(|_| header_err(line_no, "not valid UTF-8 text (binary data before DATA?)"))?;
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let mut tokens = text.split_whitespace();
        let keyword = tokens.next().unwrap_or_default();
        let values: Vec<String> = tokens.map(str::to_string).collect();
        let slot = match keyword {
            "VERSION" => &mut seen.version,
            "FIELDS" | "COLUMNS" => &mut seen.fields,
            "SIZE" => &mut seen.size,
            "TYPE" => &mut seen.ty,
            "COUNT" => &mut seen.count,
            "WIDTH" => &mut seen.width,
            "HEIGHT" => &mut seen.height,
            "VIEWPOINT" => &mut seen.viewpoint,
            "POINTS" => &mut seen.points,
            "DATA" => {
                let kind = match values.as_slice() {
                    [v] if v == "ascii" => PcdData::Ascii,
                    [v] if v == "binary" => PcdData::Binary,
                    [v] if v == "binary_compressed" => PcdData::BinaryCompressed,
                    _ => {
                        return Err(header_err(
                            line_no,
                            format!(
                                "DATA must be one of ascii, binary, binary_compressed, got {:?}",
                                values.join(" ")
                            ),
                        ))
                    }
                };
                break (kind, line_no);
            }
            other => {
                return Err(header_err(
                    line_no,
                    format!("unknown header keyword {other:?}"),
                ))
            }
        };
        if slot.is_some() {
            return Err(header_err(line_no, format!("{keyword} given twice")));
        }
        *slot = Some((line_no, values));
    };

    let (fields_line, names) = seen
        .fields
        .ok_or_else(|| PcdError::HeaderEnd("no FIELDS line before DATA".into()))?;
    if names.is_empty() {
        return Err(header_err(fields_line, "FIELDS lists no field"));
    }
    let n = names.len();
    let per_field = |entry: &Option<(usize, Vec<String>)>, key: &str| -> Result<_, PcdError> {
        match entry {
            Some((line, v)) if v.len() != n => Err(header_err(
                *line,
                format!("{key} has {} values but FIELDS has {n}", v.len()),
            )),
            Some((line, v)) => Ok(Some((*line, v.clone()))),
            None => Ok(None),
        }
    };
    let sizes: Vec<usize> = match per_field(&seen.size, "SIZE")? {
        Some((line, v)) => v
            .iter()
            .map(|s| match s.parse::<usize>() {
                Ok(sz @ (1 | 2 | 4 | 8)) => Ok(sz),
                _ => Err(header_err(line, format!("SIZE {s:?} is not 1, 2, 4 or 8"))),
            })
            .collect::<Result<_, _>>()?,
        None => vec![4; n],
    };
    let kinds: Vec<FieldKind> = match per_field(&seen.ty, "TYPE")? {
        Some((line, v)) => v
            .iter()
            .zip(&sizes)
            .zip(&names)
            .map(|((t, &size), name)| {
                let kind = match t.as_str() {
                    "I" => FieldKind::Signed,
                    "U" => FieldKind::Unsigned,
                    "F" => FieldKind::Float,
                    _ => return Err(header_err(line, format!("TYPE {t:?} is not I, U or F"))),
                };
                if kind == FieldKind::Float && size != 4 && size != 8 {
                    return Err(header_err(
                        line,
                        format!(
                            "field '{name}': a float (TYPE F) must have SIZE 4 or 8, not {size}"
                        ),
                    ));
                }
                Ok(kind)
            })
            .collect::<Result<_, _>>()?,
        None => {
            if let Some((i, &size)) = sizes.iter().enumerate().find(|(_, &s)| s != 4 && s != 8) {
                return Err(header_err(
                    seen.size.as_ref().map_or(fields_line, |s| s.0),
                    format!(
                        "field '{}' has SIZE {size} but no TYPE line says it is an integer",
                        names[i]
                    ),
                ));
            }
            vec![FieldKind::Float; n]
        }
    };
    let counts: Vec<usize> = match per_field(&seen.count, "COUNT")? {
        Some((line, v)) => v
            .iter()
            .map(|s| match s.parse::<usize>() {
                Ok(c) if c >= 1 => Ok(c),
                _ => Err(header_err(
                    line,
                    format!("COUNT {s:?} is not a positive integer"),
                )),
            })
            .collect::<Result<_, _>>()?,
        None => vec![1; n],
    };
    let fields: Vec<PcdField> = names
        .into_iter()
        .zip(sizes)
        .zip(kinds)
        .zip(counts)
        .map(|(((name, size), kind), count)| PcdField {
            name,
            size,
            kind,
            count,
        })
        .collect();
    let mut point_size = 0usize;
    for f in &fields {
        point_size = f
            .size
            .checked_mul(f.count)
            .and_then(|b| point_size.checked_add(b))
            .ok_or_else(|| header_err(fields_line, "the point size overflows"))?;
    }
    for name in ["x", "y", "z", "rgb", "rgba"]
        .into_iter()
        .chain(LABEL_FIELDS.iter().copied())
    {
        if fields.iter().filter(|f| f.name == name).count() > 1 {
            return Err(header_err(
                fields_line,
                format!("field '{name}' appears twice"),
            ));
        }
    }
    for axis in ["x", "y", "z"] {
        match fields.iter().find(|f| f.name == axis) {
            None => {
                return Err(header_err(
                    fields_line,
                    format!("FIELDS has no '{axis}' field"),
                ))
            }
            Some(f) if f.count != 1 => {
                return Err(header_err(
                    fields_line,
                    format!("field '{axis}' has COUNT {}, expected 1", f.count),
                ))
            }
            Some(_) => {}
        }
    }
    for f in fields
        .iter()
        .filter(|f| f.name == "rgb" || f.name == "rgba")
    {
        if f.size != 4 || f.count != 1 {
            return Err(header_err(
                fields_line,
                format!(
                    "colour field '{}' must be one packed 4-byte value (SIZE 4, COUNT 1), got SIZE {} COUNT {}",
                    f.name, f.size, f.count
                ),
            ));
        }
    }
    if let Some(f) = fields
        .iter()
        .find(|f| LABEL_FIELDS.contains(&f.name.as_str()) && f.count != 1)
    {
        return Err(header_err(
            fields_line,
            format!("label field '{}' has COUNT {}, expected 1", f.name, f.count),
        ));
    }

    let parse_count = |entry: &Option<(usize, Vec<String>)>, key: &str| match entry {
        Some((line, v)) => match v.as_slice() {
            [s] => s.parse::<usize>().map(|c| Some((*line, c))).map_err(|_| {
                header_err(*line, format!("{key} {s:?} is not a non-negative integer"))
            }),
            _ => Err(header_err(*line, format!("{key} needs exactly one value"))),
        },
        None => Ok(None),
    };
    let width = parse_count(&seen.width, "WIDTH")?;
    let height = parse_count(&seen.height, "HEIGHT")?;
    let points = parse_count(&seen.points, "POINTS")?;
    let (width, height, points) = match (width, height, points) {
        (None, Some((line, _)), _) => return Err(header_err(line, "HEIGHT given without WIDTH")),
        (None, None, None) => {
            return Err(PcdError::HeaderEnd(
                "neither POINTS nor WIDTH is given before DATA".into(),
            ))
        }
        (None, None, Some((_, p))) => (p, 1, p),
        (Some((wl, w)), h, p) => {
            let h = h.map_or(1, |h| h.1);
            let wh = w
                .checked_mul(h)
                .ok_or_else(|| header_err(wl, format!("WIDTH {w} x HEIGHT {h} overflows")))?;
            match p {
                Some((pl, p)) if p != wh => {
                    return Err(header_err(
                        pl,
                        format!("POINTS {p} differs from WIDTH {w} x HEIGHT {h} = {wh}"),
                    ))
                }
                _ => (w, h, wh),
            }
        }
    };
    if points.checked_mul(point_size).is_none() {
        return Err(PcdError::HeaderEnd(format!(
            "{points} points of {point_size} bytes overflow"
        )));
    }
    let viewpoint = match &seen.viewpoint {
        Some((line, v)) => {
            let parsed: Option<Vec<f64>> = v.iter().map(|s| s.parse::<f64>().ok()).collect();
            match parsed {
                Some(p) if p.len() == 7 && p.iter().all(|x| x.is_finite()) => {
                    let mut vp = [0.0; 7];
                    vp.copy_from_slice(&p);
                    Some(vp)
                }
                _ => {
                    return Err(header_err(
                        *line,
                        "VIEWPOINT needs 7 finite numbers (tx ty tz qw qx qy qz)",
                    ))
                }
            }
        }
        None => None,
    };
    Ok(PcdHeader {
        version: seen.version.map(|(_, v)| v.join(" ")),
        fields,
        width,
        height,
        viewpoint,
        points,
        data,
        body_offset: pos,
        data_line,
    })
}

/// One decoded element.
#[derive(Debug, Clone, Copy)]
enum Scalar {
    Int(i64),
    UInt(u64),
    Float(f64),
}

impl Scalar {
    fn as_f64(self) -> f64 {
        match self {
            Scalar::Int(v) => v as f64,
            Scalar::UInt(v) => v as f64,
            Scalar::Float(v) => v,
        }
    }

    /// An integral value in i64 range, else `None`.
    fn as_label(self) -> Option<i64> {
        match self {
            Scalar::Int(v) => Some(v),
            Scalar::UInt(v) => i64::try_from(v).ok(),
            // 2^63 is the first f64 outside i64.
            Scalar::Float(v) if v.is_finite() && v.fract() == 0.0 && v.abs() < 9.2e18 => {
                Some(v as i64)
            }
            Scalar::Float(_) => None,
        }
    }
}

/// Little-endian element of `field` from exactly `field.size` bytes.
fn decode(field: &PcdField, b: &[u8]) -> Option<Scalar> {
    Some(match (field.kind, field.size) {
        (FieldKind::Signed, 1) => Scalar::Int(i8::from_le_bytes(b.try_into().ok()?) as i64),
        (FieldKind::Signed, 2) => Scalar::Int(i16::from_le_bytes(b.try_into().ok()?) as i64),
        (FieldKind::Signed, 4) => Scalar::Int(i32::from_le_bytes(b.try_into().ok()?) as i64),
        (FieldKind::Signed, 8) => Scalar::Int(i64::from_le_bytes(b.try_into().ok()?)),
        (FieldKind::Unsigned, 1) => Scalar::UInt(b.first().copied()? as u64),
        (FieldKind::Unsigned, 2) => Scalar::UInt(u16::from_le_bytes(b.try_into().ok()?) as u64),
        (FieldKind::Unsigned, 4) => Scalar::UInt(u32::from_le_bytes(b.try_into().ok()?) as u64),
        (FieldKind::Unsigned, 8) => Scalar::UInt(u64::from_le_bytes(b.try_into().ok()?)),
        (FieldKind::Float, 4) => Scalar::Float(f32::from_le_bytes(b.try_into().ok()?) as f64),
        (FieldKind::Float, 8) => Scalar::Float(f64::from_le_bytes(b.try_into().ok()?)),
        _ => return None,
    })
}

/// Parses an ascii token of `field`.
fn parse_token(field: &PcdField, token: &str) -> Option<Scalar> {
    match field.kind {
        FieldKind::Signed => token.parse::<i64>().ok().map(Scalar::Int),
        FieldKind::Unsigned => token.parse::<u64>().ok().map(Scalar::UInt),
        FieldKind::Float => token.parse::<f64>().ok().map(Scalar::Float),
    }
}

/// Packed colour bits from an ascii token. PCL writes `rgb` as the decimal u32 even when
/// its TYPE is F, so an all-digit token is read as the integer; any other token of a
/// float field is a float whose f32 bits hold the colour.
fn parse_colour_token(field: &PcdField, token: &str) -> Option<u32> {
    if !token.is_empty() && token.bytes().all(|b| b.is_ascii_digit()) {
        return token.parse::<u32>().ok();
    }
    match field.kind {
        FieldKind::Float => token.parse::<f32>().ok().map(f32::to_bits),
        FieldKind::Signed => token.parse::<i32>().ok().map(|v| v as u32),
        FieldKind::Unsigned => None,
    }
}

fn unpack_rgb(bits: u32) -> [u8; 3] {
    [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8]
}

/// Where each wanted field sits, and how its values become cloud entries.
struct Layout {
    /// Indices into `header.fields`.
    xyz: [usize; 3],
    colour: Option<usize>,
    label: Option<usize>,
}

impl Layout {
    fn new(header: &PcdHeader) -> Layout {
        let find = |name: &str| header.fields.iter().position(|f| f.name == name);
        Layout {
            // Presence was checked by parse_header.
            xyz: [
                find("x").unwrap_or(0),
                find("y").unwrap_or(0),
                find("z").unwrap_or(0),
            ],
            colour: find("rgb").or_else(|| find("rgba")),
            label: LABEL_FIELDS.iter().find_map(|n| find(n)),
        }
    }
}

/// Accumulates points, skipping non-finite ones.
struct Builder {
    cloud: PointCloud,
}

impl Builder {
    fn new(header: &PcdHeader, layout: &Layout, capacity: usize) -> Builder {
        Builder {
            cloud: PointCloud {
                xyz: Vec::with_capacity(capacity),
                rgb: layout.colour.map(|_| Vec::with_capacity(capacity)),
                label: layout.label.map(|_| Vec::with_capacity(capacity)),
                label_name: layout.label.map(|i| header.fields[i].name.clone()),
                skipped_non_finite: 0,
            },
        }
    }

    fn push(
        &mut self,
        index: usize,
        xyz: [f64; 3],
        colour: Option<u32>,
        label: Option<Scalar>,
        label_name: &str,
    ) -> Result<(), PcdError> {
        let p = xyz.map(|v| v as f32);
        if !p.iter().all(|v| v.is_finite()) {
            self.cloud.skipped_non_finite += 1;
            return Ok(());
        }
        self.cloud.xyz.push(p);
        if let (Some(rgb), Some(bits)) = (self.cloud.rgb.as_mut(), colour) {
            rgb.push(unpack_rgb(bits));
        }
        if let (Some(labels), Some(v)) = (self.cloud.label.as_mut(), label) {
            let l = v.as_label().ok_or_else(|| {
                point_err(
                    index,
                    format!("{label_name} = {} is not an integer label", v.as_f64()),
                )
            })?;
            labels.push(l);
        }
        Ok(())
    }
}

/// Reads a whole PCD file from memory.
pub fn read_pcd(bytes: &[u8]) -> Result<PcdCloud, PcdError> {
    let header = parse_header(bytes)?;
    let body = bytes.get(header.body_offset..).unwrap_or(&[]);
    let layout = Layout::new(&header);
    let cloud = match header.data {
        PcdData::Ascii => read_ascii(&header, &layout, body)?,
        PcdData::Binary => {
            let point_size = header.point_size();
            let need = header.points * point_size;
            if body.len() < need {
                let index = body.len() / point_size.max(1);
                return Err(point_err(
                    index,
                    format!(
                        "binary body truncated: {} bytes for {} points of {point_size} bytes ({need} needed)",
                        body.len(),
                        header.points
                    ),
                ));
            }
            read_binary(&header, &layout, body, BinaryOrder::Rows)?
        }
        PcdData::BinaryCompressed => {
            let data = decompress_body(&header, body)?;
            read_binary(&header, &layout, &data, BinaryOrder::Columns)?
        }
    };
    Ok(PcdCloud { header, cloud })
}

/// Reads a file; every error message names the path.
pub fn read_pcd_file(path: &Path) -> Result<PcdCloud, PcdError> {
    let bytes = std::fs::read(path).map_err(|source| PcdError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_pcd(&bytes).map_err(|e| PcdError::File {
        path: path.to_path_buf(),
        source: Box::new(e),
    })
}

fn read_ascii(header: &PcdHeader, layout: &Layout, body: &[u8]) -> Result<PointCloud, PcdError> {
    let text = std::str::from_utf8(body).map_err(|e| {
        let line = header.data_line
            + 1
            + body[..e.valid_up_to()]
                .iter()
                .filter(|&&b| b == b'\n')
                .count();
        header_err(line, "ascii body is not valid UTF-8 text")
    })?;
    // Token index of each field's first element.
    let mut starts = Vec::with_capacity(header.fields.len());
    let mut tokens_per_point = 0usize;
    for f in &header.fields {
        starts.push(tokens_per_point);
        tokens_per_point += f.count;
    }
    // A point line takes at least two bytes per value.
    let cap = header
        .points
        .min(body.len() / (2 * tokens_per_point).max(1) + 1);
    let mut builder = Builder::new(header, layout, cap);
    let label_name = layout.label.map_or("", |i| header.fields[i].name.as_str());
    let mut index = 0usize;
    let mut tokens: Vec<&str> = Vec::with_capacity(tokens_per_point);
    for (k, line) in text.lines().enumerate() {
        let line_no = header.data_line + 1 + k;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if index >= header.points {
            return Err(point_err(
                index,
                format!(
                    "line {line_no}: more point lines than POINTS {}",
                    header.points
                ),
            ));
        }
        tokens.clear();
        tokens.extend(line.split_whitespace());
        if tokens.len() != tokens_per_point {
            return Err(point_err(
                index,
                format!(
                    "line {line_no}: {} values, the fields need {tokens_per_point}",
                    tokens.len()
                ),
            ));
        }
        let value = |fi: usize| -> Result<Scalar, PcdError> {
            let f = &header.fields[fi];
            let t = tokens[starts[fi]];
            parse_token(f, t).ok_or_else(|| {
                point_err(
                    index,
                    format!(
                        "line {line_no}: field '{}' value {t:?} is not a valid {:?} number",
                        f.name, f.kind
                    ),
                )
            })
        };
        let xyz = [
            value(layout.xyz[0])?.as_f64(),
            value(layout.xyz[1])?.as_f64(),
            value(layout.xyz[2])?.as_f64(),
        ];
        let colour = match layout.colour {
            Some(ci) => {
                let f = &header.fields[ci];
                let t = tokens[starts[ci]];
                Some(parse_colour_token(f, t).ok_or_else(|| {
                    point_err(
                        index,
                        format!(
                            "line {line_no}: colour '{}' value {t:?} is not a packed colour",
                            f.name
                        ),
                    )
                })?)
            }
            None => None,
        };
        let label = layout.label.map(value).transpose()?;
        builder.push(index, xyz, colour, label, label_name)?;
        index += 1;
    }
    if index < header.points {
        return Err(point_err(
            index,
            format!(
                "ascii body ends after {index} of POINTS {} points",
                header.points
            ),
        ));
    }
    Ok(builder.cloud)
}

#[derive(Clone, Copy, PartialEq)]
enum BinaryOrder {
    /// `binary`: one point after the other.
    Rows,
    /// `binary_compressed` after decompression: one field after the other.
    Columns,
}

/// `data` holds at least `points * point_size` bytes (checked by the callers).
fn read_binary(
    header: &PcdHeader,
    layout: &Layout,
    data: &[u8],
    order: BinaryOrder,
) -> Result<PointCloud, PcdError> {
    let point_size = header.point_size();
    let n = header.points;
    let mut offsets = Vec::with_capacity(header.fields.len());
    let mut acc = 0usize;
    for f in &header.fields {
        offsets.push(acc);
        acc += f.size * f.count;
    }
    // Byte range of element 0 of field `fi` at point `i`.
    let locate = |fi: usize, i: usize| -> (usize, usize) {
        let f = &header.fields[fi];
        let start = match order {
            BinaryOrder::Rows => i * point_size + offsets[fi],
            BinaryOrder::Columns => n * offsets[fi] + i * f.size * f.count,
        };
        (start, start + f.size)
    };
    let element = |fi: usize, i: usize| -> Result<&[u8], PcdError> {
        let (s, e) = locate(fi, i);
        data.get(s..e).ok_or_else(|| {
            point_err(
                i,
                format!(
                    "field '{}' lies past the end of the data",
                    header.fields[fi].name
                ),
            )
        })
    };
    let value = |fi: usize, i: usize| -> Result<Scalar, PcdError> {
        decode(&header.fields[fi], element(fi, i)?).ok_or_else(|| {
            point_err(
                i,
                format!("field '{}' cannot be decoded", header.fields[fi].name),
            )
        })
    };
    let mut builder = Builder::new(header, layout, n);
    let label_name = layout.label.map_or("", |i| header.fields[i].name.as_str());
    for i in 0..n {
        let xyz = [
            value(layout.xyz[0], i)?.as_f64(),
            value(layout.xyz[1], i)?.as_f64(),
            value(layout.xyz[2], i)?.as_f64(),
        ];
        let colour = match layout.colour {
            Some(ci) => {
                let b = element(ci, i)?;
                Some(u32::from_le_bytes(
                    b.try_into()
                        .map_err(|_| point_err(i, "colour field is not 4 bytes"))?,
                ))
            }
            None => None,
        };
        let label = layout.label.map(|li| value(li, i)).transpose()?;
        builder.push(i, xyz, colour, label, label_name)?;
    }
    Ok(builder.cloud)
}

/// LZF never expands a 3-byte back reference to more than 264 bytes.
const LZF_MAX_RATIO: usize = 88;

fn decompress_body(header: &PcdHeader, body: &[u8]) -> Result<Vec<u8>, PcdError> {
    let word = |at: usize| -> Result<usize, PcdError> {
        body.get(at..at + 4)
            .and_then(|b| b.try_into().ok())
            .map(|b| u32::from_le_bytes(b) as usize)
            .ok_or_else(|| {
                PcdError::Compressed(format!(
                    "body has {} bytes, the two size words need 8",
                    body.len()
                ))
            })
    };
    let compressed_size = word(0)?;
    let uncompressed_size = word(4)?;
    let need = header.points * header.point_size();
    if uncompressed_size != need {
        return Err(PcdError::Compressed(format!(
            "uncompressed size {uncompressed_size} differs from {} points x {} bytes = {need}",
            header.points,
            header.point_size()
        )));
    }
    let compressed = body.get(8..8 + compressed_size).ok_or_else(|| {
        PcdError::Compressed(format!(
            "compressed size {compressed_size} exceeds the {} bytes after the size words",
            body.len().saturating_sub(8)
        ))
    })?;
    if uncompressed_size > compressed_size.saturating_mul(LZF_MAX_RATIO) {
        return Err(PcdError::Compressed(format!(
            "{compressed_size} compressed bytes cannot hold {uncompressed_size} bytes"
        )));
    }
    lzf_decompress(compressed, uncompressed_size).map_err(PcdError::Compressed)
}

/// LZF decompression (the liblzf format PCL uses). The output must be exactly
/// `expected_len` bytes; every read and back reference is bounds-checked.
///
/// Control byte `c`: `c < 32` is a literal run of `c + 1` bytes; otherwise a back
/// reference of length `(c >> 5) + 2` (length field 7 adds the next byte) at distance
/// `((c & 31) << 8 | next byte) + 1` before the current output end.
pub fn lzf_decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, String> {
    // Never trust `expected_len` for allocation beyond what the input can produce.
    let mut out: Vec<u8> =
        Vec::with_capacity(expected_len.min(input.len().saturating_mul(LZF_MAX_RATIO)));
    let mut i = 0usize;
    let byte = |i: usize| {
        input
            .get(i)
            .copied()
            .ok_or_else(|| format!("LZF stream ends inside a back reference at byte {i}"))
    };
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            let literal = input.get(i..i + len).ok_or_else(|| {
                format!(
                    "LZF literal run of {len} bytes at byte {} passes the end",
                    i - 1
                )
            })?;
            if out.len() + len > expected_len {
                return Err(format!(
                    "LZF output exceeds the expected {expected_len} bytes"
                ));
            }
            out.extend_from_slice(literal);
            i += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                len += byte(i)? as usize;
                i += 1;
            }
            len += 2;
            let distance = (((ctrl & 0x1f) << 8) | byte(i)? as usize) + 1;
            i += 1;
            if distance > out.len() {
                return Err(format!(
                    "LZF back reference at byte {} reaches {distance} bytes back, only {} written",
                    i - 1,
                    out.len()
                ));
            }
            if out.len() + len > expected_len {
                return Err(format!(
                    "LZF output exceeds the expected {expected_len} bytes"
                ));
            }
            // Byte by byte: source and destination may overlap (run-length copies).
            let start = out.len() - distance;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
    }
    if out.len() != expected_len {
        return Err(format!(
            "LZF stream decodes to {} bytes, expected {expected_len}",
            out.len()
        ));
    }
    Ok(out)
}

/// LZF compression (greedy, one hash slot per 3-byte prefix); output is valid liblzf
/// input. Used by the writer and tests.
pub fn lzf_compress(input: &[u8]) -> Vec<u8> {
    const HASH_BITS: u32 = 14;
    const MAX_DISTANCE: usize = 8192;
    const MAX_LEN: usize = 264;
    fn literals(out: &mut Vec<u8>, bytes: &[u8]) {
        for chunk in bytes.chunks(32) {
            out.push((chunk.len() - 1) as u8);
            out.extend_from_slice(chunk);
        }
    }
    let n = input.len();
    let mut table = vec![usize::MAX; 1 << HASH_BITS];
    let mut out = Vec::with_capacity(n / 2 + 16);
    let mut literal_start = 0;
    let mut i = 0;
    while i + 3 <= n {
        let key = u32::from_le_bytes([input[i], input[i + 1], input[i + 2], 0]);
        let h = (key.wrapping_mul(2_654_435_761) >> (32 - HASH_BITS)) as usize;
        let candidate = table[h];
        table[h] = i;
        if candidate != usize::MAX
            && i - candidate <= MAX_DISTANCE
            && input[candidate..candidate + 3] == input[i..i + 3]
        {
            let max = (n - i).min(MAX_LEN);
            let mut len = 3;
            while len < max && input[candidate + len] == input[i + len] {
                len += 1;
            }
            literals(&mut out, &input[literal_start..i]);
            let distance = i - candidate - 1;
            let code = len - 2;
            if code < 7 {
                out.push(((code << 5) | (distance >> 8)) as u8);
            } else {
                out.push(((7 << 5) | (distance >> 8)) as u8);
                out.push((code - 7) as u8);
            }
            out.push(distance as u8);
            i += len;
            literal_start = i;
        } else {
            i += 1;
        }
    }
    literals(&mut out, &input[literal_start..]);
    out
}

/// Writes `cloud` as PCD v0.7: fields `x y z` (F 4), `rgb` (F 4, PCL's packed float,
/// written as the decimal u32 in ascii as PCL does) when present, and the label (I 4,
/// named `label_name` or `label`) when present. `WIDTH` = points, `HEIGHT` = 1.
pub fn write_pcd(cloud: &PointCloud, data: PcdData, out: &mut impl Write) -> Result<(), PcdError> {
    let n = cloud.xyz.len();
    if let Some(rgb) = &cloud.rgb {
        if rgb.len() != n {
            return Err(PcdError::Unwritable(format!(
                "{} colours for {n} points",
                rgb.len()
            )));
        }
    }
    let labels: Option<Vec<i32>> = match &cloud.label {
        Some(l) if l.len() != n => {
            return Err(PcdError::Unwritable(format!(
                "{} labels for {n} points",
                l.len()
            )))
        }
        Some(l) => Some(
            l.iter()
                .enumerate()
                .map(|(i, &v)| {
                    i32::try_from(v).map_err(|_| {
                        PcdError::Unwritable(format!(
                            "point {i}: label {v} does not fit in 32 bits"
                        ))
                    })
                })
                .collect::<Result<_, _>>()?,
        ),
        None => None,
    };
    let label_name = cloud.label_name.as_deref().unwrap_or("label");
    if labels.is_some() && (label_name.is_empty() || label_name.contains(char::is_whitespace)) {
        return Err(PcdError::Unwritable(format!(
            "label name {label_name:?} is not one header token"
        )));
    }
    let (mut names, mut sizes, mut types) = (vec!["x", "y", "z"], vec!["4"; 3], vec!["F"; 3]);
    if cloud.rgb.is_some() {
        names.push("rgb");
        sizes.push("4");
        types.push("F");
    }
    if labels.is_some() {
        names.push(label_name);
        sizes.push("4");
        types.push("I");
    }
    let mut head = String::new();
    head.push_str("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n");
    head.push_str(&format!("FIELDS {}\n", names.join(" ")));
    head.push_str(&format!("SIZE {}\n", sizes.join(" ")));
    head.push_str(&format!("TYPE {}\n", types.join(" ")));
    head.push_str(&format!("COUNT {}\n", vec!["1"; names.len()].join(" ")));
    head.push_str(&format!(
        "WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {}\n",
        data.name()
    ));
    out.write_all(head.as_bytes())?;
    let packed = |i: usize| -> Option<u32> {
        cloud.rgb.as_ref().map(|c| {
            let [r, g, b] = c[i];
            (u32::from(r) << 16) | (u32::from(g) << 8) | u32::from(b)
        })
    };
    match data {
        PcdData::Ascii => {
            let mut buf = String::new();
            for i in 0..n {
                for (k, v) in cloud.xyz[i].iter().enumerate() {
                    if k > 0 {
                        buf.push(' ');
                    }
                    push_ascii_f32(&mut buf, *v);
                }
                if let Some(c) = packed(i) {
                    buf.push_str(&format!(" {c}"));
                }
                if let Some(l) = &labels {
                    buf.push_str(&format!(" {}", l[i]));
                }
                buf.push('\n');
                if buf.len() > 1 << 16 {
                    out.write_all(buf.as_bytes())?;
                    buf.clear();
                }
            }
            out.write_all(buf.as_bytes())?;
        }
        PcdData::Binary => {
            let mut buf = Vec::with_capacity(n * 4 * names.len());
            for i in 0..n {
                for v in cloud.xyz[i] {
                    buf.extend_from_slice(&v.to_le_bytes());
                }
                if let Some(c) = packed(i) {
                    buf.extend_from_slice(&c.to_le_bytes());
                }
                if let Some(l) = &labels {
                    buf.extend_from_slice(&l[i].to_le_bytes());
                }
            }
            out.write_all(&buf)?;
        }
        PcdData::BinaryCompressed => {
            let mut buf = Vec::with_capacity(n * 4 * names.len());
            for axis in 0..3 {
                for p in &cloud.xyz {
                    buf.extend_from_slice(&p[axis].to_le_bytes());
                }
            }
            if cloud.rgb.is_some() {
                for i in 0..n {
                    buf.extend_from_slice(&packed(i).unwrap_or(0).to_le_bytes());
                }
            }
            if let Some(l) = &labels {
                for v in l {
                    buf.extend_from_slice(&v.to_le_bytes());
                }
            }
            let compressed = lzf_compress(&buf);
            let too_big = |what: &str| PcdError::Unwritable(format!("{what} exceeds 4 GiB"));
            let csize = u32::try_from(compressed.len()).map_err(|_| too_big("compressed body"))?;
            let usize_ = u32::try_from(buf.len()).map_err(|_| too_big("body"))?;
            out.write_all(&csize.to_le_bytes())?;
            out.write_all(&usize_.to_le_bytes())?;
            out.write_all(&compressed)?;
        }
    }
    out.flush()?;
    Ok(())
}

/// Shortest text that parses back to the same f32; `nan`/`inf` spelled as PCL does.
fn push_ascii_f32(buf: &mut String, v: f32) {
    use std::fmt::Write as _;
    if v.is_nan() {
        buf.push_str("nan");
    } else if v.is_infinite() {
        buf.push_str(if v > 0.0 { "inf" } else { "-inf" });
    } else {
        let _ = write!(buf, "{v:?}");
    }
}

/// Writes a PCD file atomically (temp file in the same directory, then rename).
pub fn write_pcd_file(cloud: &PointCloud, data: PcdData, path: &Path) -> Result<(), PcdError> {
    let mut bytes = Vec::new();
    write_pcd(cloud, data, &mut bytes)?;
    super::atomic::write_bytes(path, &bytes).map_err(|e| match e {
        crate::Error::Io { path, source } => PcdError::Io { path, source },
        other => PcdError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(other.to_string()),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lzf_round_trip_with_long_and_overlapping_matches() {
        let mut data = Vec::new();
        for i in 0..5000u32 {
            data.extend_from_slice(&(i % 97).to_le_bytes());
        }
        data.extend(std::iter::repeat_n(7u8, 1000));
        let c = lzf_compress(&data);
        assert!(
            c.len() < data.len() / 3,
            "compresses: {} -> {}",
            data.len(),
            c.len()
        );
        assert_eq!(lzf_decompress(&c, data.len()).unwrap(), data);
        assert_eq!(
            lzf_decompress(&lzf_compress(&[]), 0).unwrap(),
            Vec::<u8>::new()
        );
    }
}
