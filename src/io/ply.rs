//! PLY reader and writer (`ascii`, `binary_little_endian` and
//! `binary_big_endian`).
//!
//! One header parser (`parse_header`) and one body reader (`read_body`)
//! handle every encoding, scalar and list properties and any elements; the
//! point-cloud API here and the mesh API in `io::ply_mesh` are layers on them.
//! The reader never panics and never trusts declared counts for allocation.
//!
//! For clouds only the `vertex` element is returned. Elements before it are
//! parsed past (list properties included); elements after it are declared in
//! the header, which is validated, but their data is not read. Every scalar
//! vertex property becomes an `f64` column, which is exact for all PLY scalar
//! types.

use super::mesh_file::shorten;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

/// Scalar type of a PLY property.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PropertyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PropertyType {
    /// Size of one value in the binary encoding, in bytes.
    pub fn size(self) -> usize {
        match self {
            PropertyType::I8 | PropertyType::U8 => 1,
            PropertyType::I16 | PropertyType::U16 => 2,
            PropertyType::I32 | PropertyType::U32 | PropertyType::F32 => 4,
            PropertyType::F64 => 8,
        }
    }

    /// Name used when writing: the original PLY spelling, which every reader knows.
    pub fn ply_name(self) -> &'static str {
        match self {
            PropertyType::I8 => "char",
            PropertyType::U8 => "uchar",
            PropertyType::I16 => "short",
            PropertyType::U16 => "ushort",
            PropertyType::I32 => "int",
            PropertyType::U32 => "uint",
            PropertyType::F32 => "float",
            PropertyType::F64 => "double",
        }
    }

    /// Parses either spelling (`uchar` or `uint8`, `float` or `float32`, ...).
    pub fn from_ply_name(name: &str) -> Option<PropertyType> {
        Some(match name {
            "char" | "int8" => PropertyType::I8,
            "uchar" | "uint8" => PropertyType::U8,
            "short" | "int16" => PropertyType::I16,
            "ushort" | "uint16" => PropertyType::U16,
            "int" | "int32" => PropertyType::I32,
            "uint" | "uint32" => PropertyType::U32,
            "float" | "float32" => PropertyType::F32,
            "double" | "float64" => PropertyType::F64,
            _ => return None,
        })
    }

    pub fn is_integer(self) -> bool {
        !matches!(self, PropertyType::F32 | PropertyType::F64)
    }

    /// `v` as stored in this type, back as `f64`: integers are rounded half away
    /// from zero and saturated (NaN becomes 0), `F32` is rounded to nearest.
    pub fn quantize(self, v: f64) -> f64 {
        match self {
            PropertyType::I8 => v.round() as i8 as f64,
            PropertyType::U8 => v.round() as u8 as f64,
            PropertyType::I16 => v.round() as i16 as f64,
            PropertyType::U16 => v.round() as u16 as f64,
            PropertyType::I32 => v.round() as i32 as f64,
            PropertyType::U32 => v.round() as u32 as f64,
            PropertyType::F32 => v as f32 as f64,
            PropertyType::F64 => v,
        }
    }

    /// Inclusive value range of an integer type.
    fn int_range(self) -> (f64, f64) {
        match self {
            PropertyType::I8 => (i8::MIN as f64, i8::MAX as f64),
            PropertyType::U8 => (0.0, u8::MAX as f64),
            PropertyType::I16 => (i16::MIN as f64, i16::MAX as f64),
            PropertyType::U16 => (0.0, u16::MAX as f64),
            PropertyType::I32 => (i32::MIN as f64, i32::MAX as f64),
            PropertyType::U32 => (0.0, u32::MAX as f64),
            PropertyType::F32 | PropertyType::F64 => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }

    /// Reads one binary value at `*pos` (big-endian when `big`), advancing it;
    /// `None` if the bytes run out.
    fn read_binary(self, body: &[u8], pos: &mut usize, big: bool) -> Option<f64> {
        // Fixed-size arrays make the decoding itself infallible.
        let take = |pos: &mut usize, n: usize| -> Option<[u8; 8]> {
            let end = pos.checked_add(n)?;
            let mut bytes = [0u8; 8];
            bytes[..n].copy_from_slice(body.get(*pos..end)?);
            if big {
                bytes[..n].reverse();
            }
            *pos = end;
            Some(bytes)
        };
        fn first<const N: usize>(b: [u8; 8]) -> [u8; N] {
            let mut out = [0u8; N];
            out.copy_from_slice(&b[..N]);
            out
        }
        Some(match self {
            PropertyType::I8 => i8::from_le_bytes(first(take(pos, 1)?)) as f64,
            PropertyType::U8 => u8::from_le_bytes(first(take(pos, 1)?)) as f64,
            PropertyType::I16 => i16::from_le_bytes(first(take(pos, 2)?)) as f64,
            PropertyType::U16 => u16::from_le_bytes(first(take(pos, 2)?)) as f64,
            PropertyType::I32 => i32::from_le_bytes(first(take(pos, 4)?)) as f64,
            PropertyType::U32 => u32::from_le_bytes(first(take(pos, 4)?)) as f64,
            PropertyType::F32 => f32::from_le_bytes(first(take(pos, 4)?)) as f64,
            PropertyType::F64 => f64::from_le_bytes(first(take(pos, 8)?)),
        })
    }

    fn write_le(self, v: f64, out: &mut Vec<u8>) {
        match self {
            PropertyType::I8 => out.extend_from_slice(&(v.round() as i8).to_le_bytes()),
            PropertyType::U8 => out.extend_from_slice(&(v.round() as u8).to_le_bytes()),
            PropertyType::I16 => out.extend_from_slice(&(v.round() as i16).to_le_bytes()),
            PropertyType::U16 => out.extend_from_slice(&(v.round() as u16).to_le_bytes()),
            PropertyType::I32 => out.extend_from_slice(&(v.round() as i32).to_le_bytes()),
            PropertyType::U32 => out.extend_from_slice(&(v.round() as u32).to_le_bytes()),
            PropertyType::F32 => out.extend_from_slice(&(v as f32).to_le_bytes()),
            PropertyType::F64 => out.extend_from_slice(&v.to_le_bytes()),
        }
    }

    fn write_ascii(self, v: f64, out: &mut Vec<u8>) {
        // `{}` never uses an exponent, so extreme magnitudes would print hundreds
        // of digits; `{:e}` is the same shortest round-trip digits, compactly.
        fn extreme(a: f64) -> bool {
            a.is_finite() && a != 0.0 && !(1e-5..1e16).contains(&a)
        }
        // Writing to a Vec cannot fail.
        let _ = match self {
            PropertyType::F32 => {
                let f = v as f32;
                if extreme((f as f64).abs()) {
                    write!(out, "{f:e}")
                } else {
                    write!(out, "{f}")
                }
            }
            PropertyType::F64 => {
                if extreme(v.abs()) {
                    write!(out, "{v:e}")
                } else {
                    write!(out, "{v}")
                }
            }
            _ => write!(out, "{}", self.quantize(v) as i64),
        };
    }

    /// Parses one ascii token; the error is a message without location.
    fn parse_ascii(self, tok: &[u8]) -> Result<f64, String> {
        let s = std::str::from_utf8(tok).map_err(|_| "value is not valid UTF-8".to_string())?;
        let bad = || format!("'{}' is not a valid {}", shorten(s), self.ply_name());
        if !self.is_integer() {
            return match self {
                PropertyType::F32 => s.parse::<f32>().map(f64::from).map_err(|_| bad()),
                _ => s.parse::<f64>().map_err(|_| bad()),
            };
        }
        // Integers written as "3.0" or "1e3" are accepted when exactly integral.
        let v = match s.parse::<i64>() {
            Ok(i) => i as f64,
            Err(_) => match s.parse::<f64>() {
                Ok(f) if f.is_finite() && f.fract() == 0.0 => f,
                _ => return Err(bad()),
            },
        };
        let (lo, hi) = self.int_range();
        if v < lo || v > hi {
            return Err(format!(
                "'{}' is out of range for {}",
                shorten(s),
                self.ply_name()
            ));
        }
        Ok(v)
    }
}

/// One scalar vertex property.
#[derive(Debug, Clone, PartialEq)]
pub struct Property {
    pub name: String,
    pub ty: PropertyType,
}

/// Body encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Ascii,
    BinaryLittleEndian,
    /// Read and written like little-endian with each value's bytes reversed (SGI
    /// and some scanner exports).
    BinaryBigEndian,
}

impl Format {
    /// The header's name for this encoding.
    pub(crate) fn ply_name(self) -> &'static str {
        match self {
            Format::Ascii => "ascii",
            Format::BinaryLittleEndian => "binary_little_endian",
            Format::BinaryBigEndian => "binary_big_endian",
        }
    }

    /// Appends one row of typed values (list lengths included): a line of
    /// text, or the values' bytes.
    pub(crate) fn write_row(
        self,
        values: impl IntoIterator<Item = (PropertyType, f64)>,
        out: &mut Vec<u8>,
    ) {
        for (i, (ty, v)) in values.into_iter().enumerate() {
            if self == Format::Ascii {
                if i > 0 {
                    out.push(b' ');
                }
                ty.write_ascii(v, out);
            } else {
                let at = out.len();
                ty.write_le(v, out);
                if self == Format::BinaryBigEndian {
                    out[at..].reverse();
                }
            }
        }
        if self == Format::Ascii {
            out.push(b'\n');
        }
    }
}

/// A vertex table: every property stored as f64 column (exact for all listed integer types and f32).
///
/// `columns[i]` holds the values of `properties[i]`; all columns have the same length.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    pub properties: Vec<Property>,
    pub columns: Vec<Vec<f64>>,
    /// `comment` and `obj_info` header lines, without the keyword.
    pub comments: Vec<String>,
}

impl PointCloud {
    /// Number of vertices (0 when there are no properties).
    pub fn len(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn column(&self, name: &str) -> Option<&[f64]> {
        let i = self.properties.iter().position(|p| p.name == name)?;
        self.columns.get(i).map(Vec::as_slice)
    }

    /// x,y,z as interleaved f32 (len 3*n). Error if x/y/z missing or any
    /// coordinate is NaN/inf, also after conversion to f32 (names the vertex index).
    pub fn xyz_f32(&self) -> Result<Vec<f32>, PlyError> {
        let get = |name: &str| {
            self.column(name)
                .ok_or_else(|| PlyError::MissingProperty(name.to_string()))
        };
        let (x, y, z) = (get("x")?, get("y")?, get("z")?);
        if x.len() != y.len() || x.len() != z.len() {
            return Err(PlyError::CountMismatch(format!(
                "x, y, z columns have {}, {}, {} values",
                x.len(),
                y.len(),
                z.len()
            )));
        }
        let mut out = Vec::with_capacity(3 * x.len());
        for (index, ((&a, &b), &c)) in x.iter().zip(y).zip(z).enumerate() {
            for (axis, value) in [('x', a), ('y', b), ('z', c)] {
                let f = value as f32;
                if !f.is_finite() {
                    return Err(PlyError::NonFiniteCoordinate { index, axis, value });
                }
                out.push(f);
            }
        }
        Ok(out)
    }

    /// New cloud with only the given rows (in that order, repeats allowed), all
    /// properties and comments kept. Error on out-of-range index.
    pub fn select_rows(&self, rows: &[u32]) -> Result<PointCloud, PlyError> {
        let len = self.check_shape()?;
        if let Some(&index) = rows.iter().find(|&&r| r as usize >= len) {
            return Err(PlyError::RowOutOfRange { index, len });
        }
        let columns = self
            .columns
            .iter()
            .map(|col| rows.iter().map(|&r| col[r as usize]).collect())
            .collect();
        Ok(PointCloud {
            properties: self.properties.clone(),
            columns,
            comments: self.comments.clone(),
        })
    }

    /// Build from xyz only (float properties x,y,z).
    ///
    /// # Panics
    /// If `xyz.len()` is not a multiple of 3 (a caller bug, not bad data).
    pub fn from_xyz(xyz: &[f32]) -> PointCloud {
        assert!(
            xyz.len().is_multiple_of(3),
            "from_xyz: length {} is not a multiple of 3",
            xyz.len()
        );
        let mut columns: Vec<Vec<f64>> =
            (0..3).map(|_| Vec::with_capacity(xyz.len() / 3)).collect();
        for p in xyz.chunks_exact(3) {
            for (col, &v) in columns.iter_mut().zip(p) {
                col.push(v as f64);
            }
        }
        let properties = ["x", "y", "z"]
            .iter()
            .map(|n| Property {
                name: n.to_string(),
                ty: PropertyType::F32,
            })
            .collect();
        PointCloud {
            properties,
            columns,
            comments: Vec::new(),
        }
    }

    /// Appends a column. `values.len()` must equal `len()` (any length when the
    /// cloud has no properties yet) and `name` must be new and a valid PLY name.
    /// Values are stored as given; they are converted to `ty` only on writing.
    pub fn push_property(
        &mut self,
        name: &str,
        ty: PropertyType,
        values: Vec<f64>,
    ) -> Result<(), PlyError> {
        let len = self.check_shape()?;
        check_name(name)?;
        if self.properties.iter().any(|p| p.name == name) {
            return Err(PlyError::DuplicateProperty(name.to_string()));
        }
        if !self.properties.is_empty() && values.len() != len {
            return Err(PlyError::CountMismatch(format!(
                "property '{name}' has {} values, the cloud has {len} vertices",
                values.len()
            )));
        }
        self.properties.push(Property {
            name: name.to_string(),
            ty,
        });
        self.columns.push(values);
        Ok(())
    }

    /// Checks that the public fields agree with each other; returns the row count.
    fn check_shape(&self) -> Result<usize, PlyError> {
        if self.properties.len() != self.columns.len() {
            return Err(PlyError::CountMismatch(format!(
                "{} properties but {} columns",
                self.properties.len(),
                self.columns.len()
            )));
        }
        let len = self.len();
        for (p, col) in self.properties.iter().zip(&self.columns) {
            if col.len() != len {
                return Err(PlyError::CountMismatch(format!(
                    "column '{}' has {} values, expected {len}",
                    p.name,
                    col.len()
                )));
            }
        }
        Ok(len)
    }
}

/// A name must be one non-empty header token.
fn check_name(name: &str) -> Result<(), PlyError> {
    if name.is_empty() || name.chars().any(char::is_whitespace) {
        return Err(PlyError::Invalid(format!(
            "property name {name:?}: must be non-empty without whitespace"
        )));
    }
    Ok(())
}

/// Defined in [`crate::error`] so that [`crate::Error`] can wrap it without
/// naming a layer above its own.
pub use crate::error::PlyError;

/// How one declared property is stored.
#[derive(Debug, Clone, Copy)]
pub(crate) enum PropKind {
    Scalar(PropertyType),
    List {
        count: PropertyType,
        item: PropertyType,
    },
}

#[derive(Debug)]
pub(crate) struct PropDef {
    pub(crate) name: String,
    pub(crate) kind: PropKind,
}

impl PropDef {
    /// Fewest bytes one binary value of this property takes (an empty list for lists).
    fn min_size(&self) -> usize {
        match self.kind {
            PropKind::Scalar(t) => t.size(),
            PropKind::List { count, .. } => count.size(),
        }
    }
}

#[derive(Debug)]
pub(crate) struct ElementDef {
    pub(crate) name: String,
    count: u64,
    pub(crate) props: Vec<PropDef>,
}

/// A validated header: every declared element, in file order.
#[derive(Debug)]
pub(crate) struct Header {
    format: Format,
    pub(crate) elements: Vec<ElementDef>,
    comments: Vec<String>,
    /// Byte offset of the body.
    body_offset: usize,
    /// Number of header lines, so ascii errors can give file line numbers.
    lines: usize,
}

impl Header {
    /// Index of the first element called `name`.
    pub(crate) fn element(&self, name: &str) -> Option<usize> {
        self.elements.iter().position(|e| e.name == name)
    }
}

/// Text after the keyword, minus the one separating blank.
fn rest_after<'a>(line: &'a str, keyword: &str) -> &'a str {
    let rest = line.trim_start().strip_prefix(keyword).unwrap_or("");
    rest.strip_prefix([' ', '\t']).unwrap_or(rest)
}

pub(crate) fn parse_header(bytes: &[u8]) -> Result<Header, PlyError> {
    let mut pos = 0;
    let mut line_no = 0;
    let mut format = None;
    let mut elements: Vec<ElementDef> = Vec::new();
    let mut comments = Vec::new();
    loop {
        if pos >= bytes.len() {
            if line_no == 0 {
                return Err(PlyError::BadMagic);
            }
            return Err(PlyError::BadHeader {
                line: line_no,
                msg: "header ends without 'end_header'".into(),
            });
        }
        let (raw, next) = match bytes[pos..].iter().position(|&b| b == b'\n') {
            Some(i) => (&bytes[pos..pos + i], pos + i + 1),
            None => (&bytes[pos..], bytes.len()),
        };
        pos = next;
        line_no += 1;
        let raw = raw.strip_suffix(b"\r").unwrap_or(raw);
        if line_no == 1 {
            if raw.trim_ascii_end() != b"ply" {
                return Err(PlyError::BadMagic);
            }
            continue;
        }
        let bad = |msg: String| PlyError::BadHeader { line: line_no, msg };
        let line = String::from_utf8_lossy(raw);
        let toks: Vec<&str> = line.split_ascii_whitespace().collect();
        match toks.first().copied() {
            None => {} // Blank lines are harmless; tolerate them.
            Some(kw @ ("comment" | "obj_info")) => comments.push(rest_after(&line, kw).to_string()),
            Some("format") => {
                if toks.len() != 3 {
                    return Err(bad("expected 'format <type> <version>'".into()));
                }
                if format.is_some() {
                    return Err(bad("duplicate 'format' line".into()));
                }
                format = Some(match toks[1] {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::BinaryLittleEndian,
                    "binary_big_endian" => Format::BinaryBigEndian,
                    other => return Err(PlyError::UnsupportedFormat(shorten(other))),
                });
            }
            Some("element") => {
                if toks.len() != 3 {
                    return Err(bad("expected 'element <name> <count>'".into()));
                }
                let count = toks[2]
                    .parse::<u64>()
                    .map_err(|_| bad(format!("bad element count '{}'", shorten(toks[2]))))?;
                if toks[1] == "vertex" && elements.iter().any(|e| e.name == "vertex") {
                    return Err(bad("duplicate 'vertex' element".into()));
                }
                elements.push(ElementDef {
                    name: toks[1].to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element".into()))?;
                let ty = |name: &str| {
                    PropertyType::from_ply_name(name).ok_or_else(|| PlyError::UnknownPropertyType {
                        line: line_no,
                        ty: shorten(name),
                    })
                };
                let (name, kind) = match toks.as_slice() {
                    [_, "list", count, item, name] => {
                        let count = ty(count)?;
                        if !count.is_integer() {
                            return Err(bad("list count type must be an integer type".into()));
                        }
                        (
                            name,
                            PropKind::List {
                                count,
                                item: ty(item)?,
                            },
                        )
                    }
                    [_, "list", ..] => {
                        return Err(bad(
                            "expected 'property list <count type> <item type> <name>'".into(),
                        ))
                    }
                    [_, t, name] => (name, PropKind::Scalar(ty(t)?)),
                    _ => return Err(bad("expected 'property <type> <name>'".into())),
                };
                if el.props.iter().any(|p| p.name == *name) {
                    return Err(bad(format!("duplicate property '{}'", shorten(name))));
                }
                el.props.push(PropDef {
                    name: name.to_string(),
                    kind,
                });
            }
            Some("end_header") => {
                if toks.len() != 1 {
                    return Err(bad("unexpected text after 'end_header'".into()));
                }
                let format =
                    format.ok_or_else(|| bad("no 'format' line before 'end_header'".into()))?;
                return Ok(Header {
                    format,
                    elements,
                    comments,
                    body_offset: pos,
                    lines: line_no,
                });
            }
            Some(other) => return Err(bad(format!("unknown keyword '{}'", shorten(other)))),
        }
    }
}

/// What [`read_body`] kept of one property.
#[derive(Debug)]
pub(crate) enum Column {
    /// Not asked for, or in an element after the last one asked for.
    Skipped,
    /// One value per row.
    Scalar(Vec<f64>),
    /// All rows' items end to end; row `r` ends before `ends[r]`.
    List { items: Vec<f64>, ends: Vec<usize> },
}

impl Column {
    /// The values of a scalar column (none for any other).
    pub(crate) fn values(&self) -> &[f64] {
        match self {
            Column::Scalar(v) => v,
            _ => &[],
        }
    }

    /// The rows of a list column (none for any other).
    pub(crate) fn lists(&self) -> impl Iterator<Item = &[f64]> {
        let (items, ends): (&[f64], &[usize]) = match self {
            Column::List { items, ends } => (items, ends),
            _ => (&[], &[]),
        };
        ends.iter().scan(0, move |start, &end| {
            let row = &items[*start..end];
            *start = end;
            Some(row)
        })
    }

    fn push(&mut self, v: f64) {
        match self {
            Column::Scalar(c) | Column::List { items: c, .. } => c.push(v),
            Column::Skipped => {}
        }
    }

    fn end_list(&mut self) {
        if let Column::List { items, ends } = self {
            ends.push(items.len());
        }
    }
}

fn truncated(el: &ElementDef, row: u64, prop: &PropDef) -> PlyError {
    PlyError::Truncated {
        element: el.name.clone(),
        row,
        property: prop.name.clone(),
    }
}

/// Reads one binary element into `cols` (one per property; `Skipped` ones only
/// advance `pos`).
fn binary_element(
    body: &[u8],
    pos: &mut usize,
    el: &ElementDef,
    cols: &mut [Column],
    big: bool,
) -> Result<(), PlyError> {
    if el.props.is_empty() {
        return Ok(()); // Rows take no bytes; don't loop over a huge count.
    }
    let has_list = el
        .props
        .iter()
        .any(|p| matches!(p.kind, PropKind::List { .. }));
    if !has_list && cols.iter().all(|c| matches!(c, Column::Skipped)) {
        // Fixed-size rows can be skipped in one step.
        let row_size = el.props.iter().map(PropDef::min_size).sum::<usize>() as u64;
        let remaining = (body.len() - *pos) as u64;
        if let Some(n) = row_size.checked_mul(el.count).filter(|&n| n <= remaining) {
            *pos += n as usize;
            return Ok(());
        }
        let mut left = remaining % row_size;
        let prop = el.props.iter().find(|p| {
            let s = p.min_size() as u64;
            let short = left < s;
            left = left.saturating_sub(s);
            short
        });
        return Err(truncated(
            el,
            remaining / row_size,
            prop.unwrap_or(&el.props[0]),
        ));
    }
    for row in 0..el.count {
        for (p, col) in el.props.iter().zip(cols.iter_mut()) {
            match p.kind {
                PropKind::Scalar(ty) => {
                    let v = ty
                        .read_binary(body, pos, big)
                        .ok_or_else(|| truncated(el, row, p))?;
                    col.push(v);
                }
                PropKind::List { count, item } => {
                    let n = count
                        .read_binary(body, pos, big)
                        .ok_or_else(|| truncated(el, row, p))?;
                    if n < 0.0 {
                        return Err(PlyError::BadListLength {
                            element: el.name.clone(),
                            row,
                            property: p.name.clone(),
                            value: n,
                        });
                    }
                    // n <= u32::MAX, so this cannot overflow u64.
                    let bytes = n as u64 * item.size() as u64;
                    if bytes > (body.len() - *pos) as u64 {
                        return Err(truncated(el, row, p));
                    }
                    if matches!(col, Column::Skipped) {
                        *pos += bytes as usize;
                        continue;
                    }
                    // The items are in the body (checked above), so this loop is bounded by it.
                    for _ in 0..n as u64 {
                        let v = item
                            .read_binary(body, pos, big)
                            .ok_or_else(|| truncated(el, row, p))?;
                        col.push(v);
                    }
                    col.end_list();
                }
            }
        }
    }
    Ok(())
}

/// Non-blank lines of an ascii body, numbered as file lines.
struct Lines<'a> {
    rest: &'a [u8],
    line: usize,
}

impl<'a> Lines<'a> {
    fn next_row(&mut self) -> Option<(usize, &'a [u8])> {
        while !self.rest.is_empty() {
            let (l, rest) = match self.rest.iter().position(|&b| b == b'\n') {
                Some(i) => (&self.rest[..i], &self.rest[i + 1..]),
                None => (self.rest, &[][..]),
            };
            self.rest = rest;
            self.line += 1;
            if !l.iter().all(u8::is_ascii_whitespace) {
                return Some((self.line, l));
            }
        }
        None
    }
}

/// Whitespace-separated tokens of one ascii row.
struct Tokens<'a> {
    rest: &'a [u8],
    line: usize,
    /// 1-based index of the last token asked for.
    index: usize,
}

impl<'a> Tokens<'a> {
    fn next_token(&mut self) -> Option<&'a [u8]> {
        self.index += 1;
        let start = self.rest.iter().position(|b| !b.is_ascii_whitespace())?;
        let rest = &self.rest[start..];
        let end = rest
            .iter()
            .position(u8::is_ascii_whitespace)
            .unwrap_or(rest.len());
        self.rest = &rest[end..];
        Some(&rest[..end])
    }

    fn err(&self, msg: String) -> PlyError {
        PlyError::BadAscii {
            line: self.line,
            token: self.index,
            msg,
        }
    }

    fn value(&mut self, ty: PropertyType, prop: &str) -> Result<f64, PlyError> {
        let tok = self
            .next_token()
            .ok_or_else(|| self.err(format!("missing value for property '{prop}'")))?;
        ty.parse_ascii(tok)
            .map_err(|m| self.err(format!("property '{prop}': {m}")))
    }
}

/// Reads one ascii element into `cols` (one per property); each row is one line.
fn ascii_element(lines: &mut Lines, el: &ElementDef, cols: &mut [Column]) -> Result<(), PlyError> {
    let Some(first) = el.props.first() else {
        return Ok(()); // Rows without properties have no text.
    };
    for row in 0..el.count {
        let (line, text) = lines.next_row().ok_or_else(|| truncated(el, row, first))?;
        let mut toks = Tokens {
            rest: text,
            line,
            index: 0,
        };
        for (p, col) in el.props.iter().zip(cols.iter_mut()) {
            match p.kind {
                PropKind::Scalar(ty) => col.push(toks.value(ty, &p.name)?),
                PropKind::List { count, item } => {
                    let n = toks.value(count, &p.name)?;
                    if n < 0.0 {
                        return Err(
                            toks.err(format!("property '{}': negative list length", p.name))
                        );
                    }
                    // Bounded by the tokens on this line: a missing one ends the loop.
                    for _ in 0..n as u64 {
                        col.push(toks.value(item, &p.name)?);
                    }
                    col.end_list();
                }
            }
        }
        if toks.next_token().is_some() {
            return Err(toks.err(format!(
                "extra value after the last property of '{}'",
                el.name
            )));
        }
    }
    Ok(())
}

/// Reads the body of any encoding, element by element, up to the last element
/// with a property that `keep(element index, property index)` asks for; later
/// elements are never read, so their data may be missing. Returns one column
/// per declared property of every element.
pub(crate) fn read_body(
    bytes: &[u8],
    header: &Header,
    keep: impl Fn(usize, usize) -> bool,
) -> Result<Vec<Vec<Column>>, PlyError> {
    let body = bytes.get(header.body_offset..).unwrap_or(&[]);
    let mut out: Vec<Vec<Column>> = header
        .elements
        .iter()
        .map(|el| el.props.iter().map(|_| Column::Skipped).collect())
        .collect();
    let wanted = |e: usize| (0..header.elements[e].props.len()).any(|p| keep(e, p));
    let Some(last) = (0..header.elements.len()).rev().find(|&e| wanted(e)) else {
        return Ok(out);
    };
    let big = header.format == Format::BinaryBigEndian;
    let mut pos = 0;
    let mut lines = Lines {
        rest: body,
        line: header.lines,
    };
    for (e, el) in header.elements.iter().enumerate().take(last + 1) {
        let cols = &mut out[e];
        // Never trust the declared count for allocation: cap it by what the
        // body can hold (each row takes at least `min_row` bytes).
        let min_row = match header.format {
            Format::Ascii => 2 * el.props.len(), // a digit and a separator per value
            _ => el.props.iter().map(PropDef::min_size).sum::<usize>(),
        };
        let cap =
            (body.len() / min_row.max(1)).min(usize::try_from(el.count).unwrap_or(usize::MAX));
        for (p, (def, col)) in el.props.iter().zip(cols.iter_mut()).enumerate() {
            if keep(e, p) {
                *col = match def.kind {
                    PropKind::Scalar(_) => Column::Scalar(Vec::with_capacity(cap)),
                    PropKind::List { .. } => Column::List {
                        items: Vec::new(),
                        ends: Vec::with_capacity(cap),
                    },
                };
            }
        }
        match header.format {
            Format::Ascii => ascii_element(&mut lines, el, cols)?,
            _ => binary_element(body, &mut pos, el, cols, big)?,
        }
    }
    Ok(out)
}

pub fn read_ply(bytes: &[u8]) -> Result<PointCloud, PlyError> {
    let header = parse_header(bytes)?;
    let v = header.element("vertex").ok_or(PlyError::MissingVertex)?;
    let mut data = read_body(bytes, &header, |e, _| e == v)?;
    let (properties, columns) = header.elements[v]
        .props
        .iter()
        .zip(data.swap_remove(v))
        .filter_map(|(p, col)| match (p.kind, col) {
            (PropKind::Scalar(ty), Column::Scalar(values)) => Some((
                Property {
                    name: p.name.clone(),
                    ty,
                },
                values,
            )),
            _ => None,
        })
        .unzip();
    Ok(PointCloud {
        properties,
        columns,
        comments: header.comments,
    })
}

/// Reads a file; every error message includes the path.
pub fn read_ply_file(path: &Path) -> Result<PointCloud, PlyError> {
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_ply(&bytes).map_err(|e| PlyError::File {
        path: path.to_path_buf(),
        source: Box::new(e),
    })
}

/// Writes the vertex table with each property's declared type; values are
/// converted to it (integers rounded and saturated, see [`PropertyType::quantize`]).
pub fn write_ply(
    cloud: &PointCloud,
    format: Format,
    out: &mut impl std::io::Write,
) -> Result<(), PlyError> {
    let n = cloud.check_shape()?;
    let mut head = format!("ply\nformat {} 1.0\n", format.ply_name());
    for c in &cloud.comments {
        if c.contains(['\n', '\r']) {
            return Err(PlyError::Invalid(format!(
                "comment {c:?}: contains a line break"
            )));
        }
        head.push_str("comment");
        if !c.is_empty() {
            head.push(' ');
            head.push_str(c);
        }
        head.push('\n');
    }
    let _ = writeln!(head, "element vertex {n}");
    for (i, p) in cloud.properties.iter().enumerate() {
        check_name(&p.name)?;
        if cloud.properties[..i].iter().any(|q| q.name == p.name) {
            return Err(PlyError::DuplicateProperty(p.name.clone()));
        }
        let _ = writeln!(head, "property {} {}", p.ty.ply_name(), p.name);
    }
    head.push_str("end_header\n");
    out.write_all(head.as_bytes())?;

    // Rows are encoded in chunks so memory stays bounded for large clouds.
    const CHUNK: usize = 4096;
    let cols: Vec<(PropertyType, &[f64])> = cloud
        .properties
        .iter()
        .zip(&cloud.columns)
        .map(|(p, c)| (p.ty, c.as_slice()))
        .collect();
    let mut buf = Vec::new();
    for start in (0..n).step_by(CHUNK) {
        buf.clear();
        for r in start..(start + CHUNK).min(n) {
            format.write_row(cols.iter().map(|(ty, col)| (*ty, col[r])), &mut buf);
        }
        out.write_all(&buf)?;
    }
    out.flush()?;
    Ok(())
}

/// Atomic: writes to a temp file in the same directory, fsyncs, renames over `path`.
/// A reader of `path` sees either the old file or the complete new one.
pub fn write_ply_file(cloud: &PointCloud, format: Format, path: &Path) -> Result<(), PlyError> {
    // Validate first so a bad cloud leaves nothing behind.
    cloud.check_shape()?;
    let mut bytes = Vec::new();
    write_ply(cloud, format, &mut bytes)?;
    crate::io::atomic::write_bytes(path, &bytes).map_err(|e| match e {
        crate::Error::Io { path, source } => PlyError::Io { path, source },
        other => PlyError::Invalid(other.to_string()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::path::PathBuf;

    fn kind(e: &PlyError) -> &'static str {
        match e {
            PlyError::BadMagic => "BadMagic",
            PlyError::UnsupportedFormat(_) => "UnsupportedFormat",
            PlyError::BadHeader { .. } => "BadHeader",
            PlyError::UnknownPropertyType { .. } => "UnknownPropertyType",
            PlyError::MissingVertex => "MissingVertex",
            PlyError::Truncated { .. } => "Truncated",
            PlyError::BadAscii { .. } => "BadAscii",
            PlyError::BadListLength { .. } => "BadListLength",
            PlyError::CountMismatch(_) => "CountMismatch",
            PlyError::Io { .. } => "Io",
            PlyError::Write(_) => "Write",
            PlyError::File { .. } => "File",
            PlyError::NonFiniteCoordinate { .. } => "NonFiniteCoordinate",
            PlyError::MissingProperty(_) => "MissingProperty",
            PlyError::DuplicateProperty(_) => "DuplicateProperty",
            PlyError::RowOutOfRange { .. } => "RowOutOfRange",
            PlyError::Invalid(_) => "Invalid",
        }
    }

    fn names(c: &PointCloud) -> Vec<&str> {
        c.properties.iter().map(|p| p.name.as_str()).collect()
    }

    /// Faces before and after the vertices, a vertex list property, colours,
    /// a label, obj_info, CRLF header.
    const ASCII_FACES: &str = "ply\r\n\
        format ascii 1.0\r\n\
        comment made by hand\r\n\
        obj_info scanner 7\r\n\
        element face 2\r\n\
        property list uchar int vertex_indices\r\n\
        element vertex 3\r\n\
        property float x\r\n\
        property float y\r\n\
        property float z\r\n\
        property list uint8 float32 extra\r\n\
        property uchar red\r\n\
        property uint8 green\r\n\
        property uchar blue\r\n\
        property int label\r\n\
        element edge 1\r\n\
        property int32 vertex1\r\n\
        property int32 vertex2\r\n\
        end_header\r\n\
        3 0 1 2\n\
        4 0 1 2 0\n\
        0.5 -1 2e1 2 9 9 255 0 10 -7\n\
        \n\
        1 2 3 0 1 2 3 100000\n\
        -0.25 0 0 1 4.5 0 0 0 0\n\
        0 1\n";

    fn check_faces_cloud(c: &PointCloud) {
        assert_eq!(names(c), ["x", "y", "z", "red", "green", "blue", "label"]);
        assert_eq!(c.properties[3].ty, PropertyType::U8);
        assert_eq!(c.properties[6].ty, PropertyType::I32);
        assert_eq!(c.len(), 3);
        assert_eq!(c.column("x").unwrap(), [0.5, 1.0, -0.25]);
        assert_eq!(c.column("z").unwrap(), [20.0, 3.0, 0.0]);
        assert_eq!(c.column("red").unwrap(), [255.0, 1.0, 0.0]);
        assert_eq!(c.column("blue").unwrap(), [10.0, 3.0, 0.0]);
        assert_eq!(c.column("label").unwrap(), [-7.0, 100000.0, 0.0]);
        assert_eq!(c.comments, ["made by hand", "scanner 7"]);
        assert_eq!(
            c.xyz_f32().unwrap(),
            [0.5, -1.0, 20.0, 1.0, 2.0, 3.0, -0.25, 0.0, 0.0]
        );
    }

    #[test]
    fn ascii_with_faces_lists_and_crlf() {
        check_faces_cloud(&read_ply(ASCII_FACES.as_bytes()).unwrap());
        // CRLF in the body too.
        let (head, body) = ASCII_FACES.split_at(ASCII_FACES.find("end_header\r\n").unwrap() + 12);
        let crlf = format!("{head}{}", body.replace('\n', "\r\n"));
        check_faces_cloud(&read_ply(crlf.as_bytes()).unwrap());
    }

    /// The same content as `ASCII_FACES`, binary, built byte by byte
    /// independently of the writer.
    fn binary_faces() -> Vec<u8> {
        binary_faces_in("binary_little_endian")
    }

    /// `binary_faces` in either byte order (`format` is the header's name for it).
    fn binary_faces_in(format: &str) -> Vec<u8> {
        let big = format == "binary_big_endian";
        let mut b = format!(
            "ply\r\nformat {format} 1.0\r\ncomment made by hand\r\n\
            obj_info scanner 7\r\nelement face 2\r\nproperty list uchar int vertex_indices\r\n\
            element vertex 3\r\nproperty float x\r\nproperty float y\r\nproperty float z\r\n\
            property list uint8 float32 extra\r\nproperty uchar red\r\nproperty uint8 green\r\n\
            property uchar blue\r\nproperty int label\r\nelement edge 1\r\n\
            property int32 vertex1\r\nproperty int32 vertex2\r\nend_header\r\n"
        )
        .into_bytes();
        let word = |b: &mut Vec<u8>, mut w: [u8; 4]| {
            if big {
                w.reverse();
            }
            b.extend_from_slice(&w);
        };
        for face in [&[0i32, 1, 2][..], &[0, 1, 2, 0]] {
            b.push(face.len() as u8);
            for i in face {
                word(&mut b, i.to_le_bytes());
            }
        }
        // xyz, the `extra` list, rgb, label.
        type Row<'a> = ([f32; 3], &'a [f32], [u8; 3], i32);
        let rows: [Row; 3] = [
            ([0.5, -1.0, 20.0], &[9.0, 9.0], [255, 0, 10], -7),
            ([1.0, 2.0, 3.0], &[], [1, 2, 3], 100000),
            ([-0.25, 0.0, 0.0], &[4.5], [0, 0, 0], 0),
        ];
        for (xyz, extra, rgb, label) in rows {
            for v in xyz {
                word(&mut b, v.to_le_bytes());
            }
            b.push(extra.len() as u8);
            for v in extra {
                word(&mut b, v.to_le_bytes());
            }
            b.extend_from_slice(&rgb);
            word(&mut b, label.to_le_bytes());
        }
        for v in [0i32, 1] {
            word(&mut b, v.to_le_bytes());
        }
        b
    }

    #[test]
    fn binary_with_faces_lists_and_crlf() {
        check_faces_cloud(&read_ply(&binary_faces()).unwrap());
    }

    #[test]
    fn big_endian_cloud_with_faces_and_lists() {
        let be = binary_faces_in("binary_big_endian");
        check_faces_cloud(&read_ply(&be).unwrap());
        // The byte order matters: the same bytes read as little-endian are wrong.
        let mut le = be.clone();
        let at = be.windows(3).position(|w| w == b"big").unwrap();
        le.splice(at..at + 3, b"little".iter().copied());
        let label = read_ply(&le).unwrap().column("label").unwrap().to_vec();
        assert_ne!(label, [-7.0, 100000.0, 0.0]);
    }

    #[test]
    fn all_type_spellings_in_binary() {
        let spellings = [
            ("char", "int8", PropertyType::I8, -5.0),
            ("uchar", "uint8", PropertyType::U8, 200.0),
            ("short", "int16", PropertyType::I16, -30000.0),
            ("ushort", "uint16", PropertyType::U16, 60000.0),
            ("int", "int32", PropertyType::I32, -2e9),
            ("uint", "uint32", PropertyType::U32, 4e9),
            ("float", "float32", PropertyType::F32, 0.1f32 as f64),
            ("double", "float64", PropertyType::F64, 0.1),
        ];
        let mut text = String::from("ply\nformat binary_little_endian 1.0\nelement vertex 1\n");
        let mut body = Vec::new();
        for (i, (old, new, ty, v)) in spellings.iter().enumerate() {
            let _ = writeln!(text, "property {old} a{i}");
            let _ = writeln!(text, "property {new} b{i}");
            ty.write_le(*v, &mut body);
            ty.write_le(*v, &mut body);
        }
        text.push_str("end_header\n");
        let mut bytes = text.into_bytes();
        bytes.extend_from_slice(&body);
        let c = read_ply(&bytes).unwrap();
        for (i, (_, _, ty, v)) in spellings.iter().enumerate() {
            assert_eq!(c.properties[2 * i].ty, *ty);
            assert_eq!(c.properties[2 * i + 1].ty, *ty);
            assert_eq!(c.column(&format!("a{i}")).unwrap(), [*v]);
            assert_eq!(c.column(&format!("b{i}")).unwrap(), [*v]);
        }
    }

    fn all_types_cloud() -> PointCloud {
        let mut c = PointCloud::from_xyz(&[
            0.1,
            -2.5,
            1e30,
            f32::MAX,
            f32::MIN_POSITIVE,
            -0.0,
            1e-45,
            3.0,
            7.0,
        ]);
        c.comments = vec![
            "hello world".into(),
            String::new(),
            "  indented\tand tabbed".into(),
        ];
        let cols: [(&str, PropertyType, [f64; 3]); 8] = [
            ("i8", PropertyType::I8, [-128.0, 127.0, 0.0]),
            ("u8", PropertyType::U8, [0.0, 255.0, 17.0]),
            ("i16", PropertyType::I16, [-32768.0, 32767.0, -1.0]),
            ("u16", PropertyType::U16, [0.0, 65535.0, 1.0]),
            (
                "i32",
                PropertyType::I32,
                [i32::MIN as f64, i32::MAX as f64, 5.0],
            ),
            ("u32", PropertyType::U32, [0.0, u32::MAX as f64, 6.0]),
            (
                "f32",
                PropertyType::F32,
                [(1.0f32 / 3.0) as f64, 1e-40f32 as f64, -1e20f32 as f64],
            ),
            ("f64", PropertyType::F64, [0.1, f64::MAX, 5e-324]),
        ];
        for (name, ty, v) in cols {
            c.push_property(name, ty, v.to_vec()).unwrap();
        }
        c
    }

    const FORMATS: [Format; 3] = [
        Format::Ascii,
        Format::BinaryLittleEndian,
        Format::BinaryBigEndian,
    ];

    /// `c` written in `format` and read back.
    fn rewritten(c: &PointCloud, format: Format) -> PointCloud {
        let mut buf = Vec::new();
        write_ply(c, format, &mut buf).unwrap();
        read_ply(&buf).unwrap()
    }

    #[test]
    fn round_trip_both_formats() {
        let c = all_types_cloud();
        for format in FORMATS {
            assert_eq!(rewritten(&c, format), c, "{format:?}");
        }
    }

    #[test]
    fn big_endian_bytes_are_read_as_written_by_hand() {
        let mut b = b"ply\nformat binary_big_endian 1.0\nelement vertex 2\n\
            property float x\nproperty float y\nproperty float z\nproperty ushort label\n\
            end_header\n"
            .to_vec();
        for (xyz, label) in [([1.5f32, -2.0, 0.25], 258u16), ([0.0, 3.0, -0.5], 1)] {
            for v in xyz {
                b.extend_from_slice(&v.to_be_bytes());
            }
            b.extend_from_slice(&label.to_be_bytes());
        }
        let c = read_ply(&b).unwrap();
        assert_eq!(c.columns[0], vec![1.5, 0.0]);
        assert_eq!(c.columns[1], vec![-2.0, 3.0]);
        assert_eq!(c.columns[2], vec![0.25, -0.5]);
        assert_eq!(c.columns[3], vec![258.0, 1.0]);
        let mut out = Vec::new();
        write_ply(&c, Format::BinaryBigEndian, &mut out).unwrap();
        assert_eq!(out, b, "the writer gives the same bytes");
    }

    #[test]
    fn ascii_output_is_compact_and_typed() {
        let mut c = PointCloud::from_xyz(&[0.1, 1e30, 2.0]);
        c.push_property("n", PropertyType::U8, vec![7.0]).unwrap();
        let mut buf = Vec::new();
        write_ply(&c, Format::Ascii, &mut buf).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let expected = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n\
            property float y\nproperty float z\nproperty uchar n\nend_header\n0.1 1e30 2 7\n";
        assert_eq!(text, expected);
    }

    #[test]
    fn writing_converts_to_the_declared_type() {
        let mut c = PointCloud::from_xyz(&[0.0; 12]);
        c.push_property("u8", PropertyType::U8, vec![2.5, 300.0, -4.0, f64::NAN])
            .unwrap();
        c.push_property("i16", PropertyType::I16, vec![-2.5, 1e9, -1.4, 0.6])
            .unwrap();
        c.push_property("f32", PropertyType::F32, vec![0.1, 1.0, 2.0, 3.0])
            .unwrap();
        for format in FORMATS {
            let r = rewritten(&c, format);
            assert_eq!(r.column("u8").unwrap(), [3.0, 255.0, 0.0, 0.0]);
            assert_eq!(r.column("i16").unwrap(), [-3.0, 32767.0, -1.0, 1.0]);
            assert_eq!(r.column("f32").unwrap()[0], 0.1f32 as f64);
        }
    }

    #[test]
    fn select_rows_keeps_other_properties() {
        let c = all_types_cloud();
        let s = c.select_rows(&[2, 0, 2]).unwrap();
        assert_eq!(s.properties, c.properties);
        assert_eq!(s.comments, c.comments);
        assert_eq!(s.len(), 3);
        for (a, b) in s.columns.iter().zip(&c.columns) {
            assert_eq!(a, &[b[2], b[0], b[2]]);
        }
        assert!(c.select_rows(&[]).unwrap().is_empty());
        let e = c.select_rows(&[0, 3]).unwrap_err();
        assert!(
            matches!(e, PlyError::RowOutOfRange { index: 3, len: 3 }),
            "{e}"
        );
    }

    #[test]
    fn push_property_checks() {
        let mut c = PointCloud::from_xyz(&[1.0, 2.0, 3.0]);
        assert_eq!(
            kind(
                &c.push_property("x", PropertyType::F32, vec![1.0])
                    .unwrap_err()
            ),
            "DuplicateProperty"
        );
        assert_eq!(
            kind(
                &c.push_property("l", PropertyType::U8, vec![1.0, 2.0])
                    .unwrap_err()
            ),
            "CountMismatch"
        );
        assert_eq!(
            kind(
                &c.push_property("a b", PropertyType::U8, vec![1.0])
                    .unwrap_err()
            ),
            "Invalid"
        );
        assert_eq!(
            kind(
                &c.push_property("", PropertyType::U8, vec![1.0])
                    .unwrap_err()
            ),
            "Invalid"
        );
        c.push_property("l", PropertyType::U8, vec![4.0]).unwrap();
        assert_eq!(c.column("l").unwrap(), [4.0]);
        assert_eq!(c.column("nope"), None);

        let mut empty = PointCloud::default();
        empty
            .push_property("t", PropertyType::F64, vec![1.0, 2.0])
            .unwrap();
        assert_eq!(empty.len(), 2);
    }

    #[test]
    fn write_rejects_inconsistent_clouds() {
        let mut c = PointCloud::from_xyz(&[1.0, 2.0, 3.0]);
        c.columns[1].push(5.0);
        assert_eq!(
            kind(&write_ply(&c, Format::Ascii, &mut Vec::new()).unwrap_err()),
            "CountMismatch"
        );
        let mut c = PointCloud::from_xyz(&[1.0, 2.0, 3.0]);
        c.comments.push("two\nlines".into());
        assert_eq!(
            kind(&write_ply(&c, Format::Ascii, &mut Vec::new()).unwrap_err()),
            "Invalid"
        );
        let mut c = PointCloud::from_xyz(&[1.0, 2.0, 3.0]);
        c.properties[1].name = "x".into();
        assert_eq!(
            kind(&write_ply(&c, Format::Ascii, &mut Vec::new()).unwrap_err()),
            "DuplicateProperty"
        );
    }

    #[test]
    fn xyz_errors() {
        let mut c = PointCloud::from_xyz(&[1.0, 2.0, 3.0, 4.0, f32::NAN, 6.0]);
        let e = c.xyz_f32().unwrap_err();
        assert!(
            matches!(
                e,
                PlyError::NonFiniteCoordinate {
                    index: 1,
                    axis: 'y',
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("vertex 1"), "{e}");
        // Finite as f64 but infinite as f32.
        c.columns[2][0] = 1e300;
        c.columns[1][1] = 0.0;
        assert!(matches!(
            c.xyz_f32().unwrap_err(),
            PlyError::NonFiniteCoordinate {
                index: 0,
                axis: 'z',
                ..
            }
        ));
        let mut c = PointCloud::default();
        c.push_property("x", PropertyType::F32, vec![1.0]).unwrap();
        c.push_property("y", PropertyType::F32, vec![1.0]).unwrap();
        assert!(matches!(c.xyz_f32().unwrap_err(), PlyError::MissingProperty(p) if p == "z"));
    }

    #[test]
    fn truncated_binary_names_row_and_property() {
        let full = binary_faces();
        let marker = b"end_header\r\n";
        let header_len = full
            .windows(marker.len())
            .position(|w| w == marker)
            .unwrap()
            + marker.len();
        // Cut inside the second face's indices.
        let e = read_ply(&full[..header_len + 13 + 2]).unwrap_err();
        assert!(
            matches!(&e, PlyError::Truncated { element, row: 1, property } if element == "face" && property == "vertex_indices"),
            "{e}"
        );
        // Cut inside vertex 1's `blue`: faces take 13 + 17 bytes, vertex 0
        // 12+1+8+3+4, vertex 1 has 12+1+2 bytes left.
        let vstart = header_len + 13 + 17;
        let e = read_ply(&full[..vstart + 28 + 15]).unwrap_err();
        assert!(
            matches!(&e, PlyError::Truncated { element, row: 1, property } if element == "vertex" && property == "blue"),
            "{e}"
        );
        assert!(
            e.to_string().contains("row 1") && e.to_string().contains("'blue'"),
            "{e}"
        );
        // Data after the vertices is never needed.
        assert!(read_ply(&full[..full.len() - 8]).is_ok());
    }

    #[test]
    fn truncated_fixed_size_skip_names_row_and_property() {
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement pad 3\nproperty short a\n\
            property double b\nelement vertex 1\nproperty float x\nend_header\n"
            .to_vec();
        b.extend_from_slice(&[0; 10 + 10 + 4]); // Row 2 is cut after `a` and 2 bytes of `b`.
        let e = read_ply(&b).unwrap_err();
        assert!(
            matches!(&e, PlyError::Truncated { element, row: 2, property } if element == "pad" && property == "b"),
            "{e}"
        );
    }

    #[test]
    fn huge_declared_count_is_truncated_not_oom() {
        // 100 bytes of body: 50 ascii rows, or 25 binary list lengths / 12.5 doubles.
        let body = b"0\n".repeat(50);
        for format in ["ascii", "binary_little_endian"] {
            for before in ["", "element face 4000000000\nproperty list uint uint i\n"] {
                let mut b = format!(
                    "ply\nformat {format} 1.0\n{before}element vertex 4000000000\n\
                     property double x\nend_header\n"
                )
                .into_bytes();
                b.extend_from_slice(&body);
                let e = read_ply(&b).unwrap_err();
                assert_eq!(kind(&e), "Truncated", "{format} {before:?}: {e}");
            }
            let mut b = format!(
                "ply\nformat {format} 1.0\nelement vertex 18446744073709551615\n\
                 property double x\nend_header\n"
            )
            .into_bytes();
            b.extend_from_slice(&body);
            assert_eq!(kind(&read_ply(&b).unwrap_err()), "Truncated", "{format}");
        }
        // A huge list length in a binary row.
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n\
            property list uint double l\nend_header\n"
            .to_vec();
        b.extend_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(kind(&read_ply(&b).unwrap_err()), "Truncated");
    }

    #[test]
    fn ascii_errors_give_line_and_token() {
        let bad = ASCII_FACES.replace("1 2 3 0 1 2 3 100000", "1 2 3 0 1 zz 3 100000");
        let e = read_ply(bad.as_bytes()).unwrap_err();
        // Header has 19 lines; faces are 20-21, vertex 0 is 22, 23 is blank.
        assert!(
            matches!(&e, PlyError::BadAscii { line: 24, token: 6, msg } if msg.contains("green") && msg.contains("zz")),
            "{e}"
        );
        // A row one token short or long, and a colour out of its uchar range.
        for (from, to, want_line, want_token) in [
            ("1 2 3 0 1 2 3 100000", "1 2 3 0 1 2 3", 24, 8),
            ("1 2 3 0 1 2 3 100000", "1 2 3 0 1 2 3 100000 5", 24, 9),
            ("255 0 10", "256 0 10", 22, 7),
        ] {
            let e = read_ply(ASCII_FACES.replace(from, to).as_bytes()).unwrap_err();
            assert!(
                matches!(e, PlyError::BadAscii { line, token, .. } if line == want_line && token == want_token),
                "{to}: {e}"
            );
        }
        let frac = ASCII_FACES.replace("255 0 10", "2.5 0 10");
        assert_eq!(kind(&read_ply(frac.as_bytes()).unwrap_err()), "BadAscii");
        let integral = ASCII_FACES.replace("255 0 10", "255.0 0 10");
        assert!(read_ply(integral.as_bytes()).is_ok());
        let neg = ASCII_FACES
            .replace("3 0 1 2\n", "-1\n")
            .replace("uchar int vertex_indices", "char int vertex_indices");
        assert_eq!(kind(&read_ply(neg.as_bytes()).unwrap_err()), "BadAscii");
        let cut = &ASCII_FACES[..ASCII_FACES.find("-0.25").unwrap()];
        let e = read_ply(cut.as_bytes()).unwrap_err();
        assert!(
            matches!(&e, PlyError::Truncated { element, row: 2, property } if element == "vertex" && property == "x"),
            "{e}"
        );
    }

    #[test]
    fn header_errors() {
        let ok = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n";
        assert!(read_ply(ok.as_bytes()).is_ok());
        let cases = [
            ("", "BadMagic"),
            ("PLY\n", "BadMagic"),
            ("plyx\nformat ascii 1.0\n", "BadMagic"),
            ("ply\nformat binary_middle_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n", "UnsupportedFormat"),
            ("ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int i\nend_header\n3 1 2 3\n", "MissingVertex"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty flaot x\nend_header\n1\n", "UnknownPropertyType"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n1\n", "BadHeader"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", "BadHeader"),
            ("ply\nelement vertex 1\nproperty float x\nend_header\n1\n", "BadHeader"),
            ("ply\nformat ascii 1.0\nelement vertex -1\nproperty float x\nend_header\n", "BadHeader"),
            ("ply\nformat ascii 1.0\nproperty float x\nelement vertex 1\nend_header\n", "BadHeader"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float x\nend_header\n1 1\n", "BadHeader"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nelement vertex 1\nend_header\n", "BadHeader"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float\nend_header\n", "BadHeader"),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header x\n", "BadHeader"),
            ("ply\nformat ascii 1.0\nvertices 1\nend_header\n", "BadHeader"),
        ];
        for (text, want) in cases {
            let e = read_ply(text.as_bytes()).unwrap_err();
            assert_eq!(kind(&e), want, "{text:?}: {e}");
        }
        let e = read_ply(b"ply\nformat binary_middle_endian 1.0\n").unwrap_err();
        assert!(
            e.to_string().contains("binary_middle_endian") && e.to_string().contains("unsupported"),
            "{e}"
        );
        let e =
            read_ply(b"ply\nformat ascii 1.0\ncomment ok\nelement vertex 1\nproperty flaot x\n")
                .unwrap_err();
        assert!(
            matches!(e, PlyError::UnknownPropertyType { line: 5, .. }),
            "{e}"
        );
        let e = read_ply(b"ply\r\nformat ascii 1.0\r\nbogus\r\n").unwrap_err();
        assert!(matches!(e, PlyError::BadHeader { line: 3, .. }), "{e}");
    }

    fn scratch_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mechknow-ply-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn file_round_trip_is_atomic_and_tidy() {
        let dir = scratch_dir("files");
        let path = dir.join("cloud.ply");
        std::fs::write(&path, b"old contents").unwrap();
        let c = all_types_cloud();
        for format in [Format::BinaryLittleEndian, Format::Ascii] {
            write_ply_file(&c, format, &path).unwrap();
            assert_eq!(read_ply_file(&path).unwrap(), c);
        }
        let entries: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(entries, ["cloud.ply"], "temp files left behind");

        // A failed write leaves the old file and no temp file.
        let mut bad = c.clone();
        bad.comments.push("a\nb".into());
        assert!(write_ply_file(&bad, Format::Ascii, &path).is_err());
        assert_eq!(read_ply_file(&path).unwrap(), c);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);

        let missing = dir.join("missing.ply");
        let e = read_ply_file(&missing).unwrap_err();
        assert!(
            matches!(e, PlyError::Io { .. }) && e.to_string().contains("missing.ply"),
            "{e}"
        );
        std::fs::write(&missing, b"not ply").unwrap();
        let e = read_ply_file(&missing).unwrap_err();
        assert!(
            matches!(&e, PlyError::File { source, .. } if matches!(**source, PlyError::BadMagic)),
            "{e}"
        );
        assert!(e.to_string().contains("missing.ply"), "{e}");
        let e =
            write_ply_file(&c, Format::Ascii, &dir.join("no-such-dir").join("x.ply")).unwrap_err();
        assert!(
            matches!(e, PlyError::Io { .. }) && e.to_string().contains("no-such-dir"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn special_floats_survive_ascii() {
        let c = PointCloud::from_xyz(&[f32::INFINITY, f32::NEG_INFINITY, f32::NAN]);
        let mut buf = Vec::new();
        write_ply(&c, Format::Ascii, &mut buf).unwrap();
        let r = read_ply(&buf).unwrap();
        assert_eq!(r.column("x").unwrap(), [f64::INFINITY]);
        assert_eq!(r.column("y").unwrap(), [f64::NEG_INFINITY]);
        assert!(r.column("z").unwrap()[0].is_nan());
        assert_eq!(kind(&r.xyz_f32().unwrap_err()), "NonFiniteCoordinate");
    }

    /// Whatever the bytes, reading must return, and an `Ok` cloud must be consistent.
    fn read_never_panics(bytes: &[u8]) -> Result<(), TestCaseError> {
        if let Ok(c) = read_ply(bytes) {
            prop_assert_eq!(c.properties.len(), c.columns.len());
            prop_assert!(c.columns.iter().all(|col| col.len() == c.len()));
        }
        Ok(())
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

    /// Bytes that steer mutations into meaningful header and number characters.
    fn edit_byte() -> impl Strategy<Value = u8> {
        prop_oneof![
            any::<u8>(),
            prop::sample::select(b"0123456789 -.e\n\r9".to_vec())
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        #[test]
        fn fuzz_ascii(cut in 0usize..1000, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
            read_never_panics(&mutate(ASCII_FACES.as_bytes(), cut, &edits))?;
        }

        #[test]
        fn fuzz_binary(cut in 0usize..1000, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
            read_never_panics(&mutate(&binary_faces(), cut, &edits))?;
        }

        #[test]
        fn fuzz_written_binary(cut in 0usize..2000, edits in prop::collection::vec((any::<usize>(), edit_byte()), 0..4)) {
            let mut buf = Vec::new();
            write_ply(&all_types_cloud(), Format::BinaryLittleEndian, &mut buf).unwrap();
            read_never_panics(&mutate(&buf, cut, &edits))?;
        }
    }

    fn value_of(ty: PropertyType) -> BoxedStrategy<f64> {
        match ty {
            PropertyType::I8 => any::<i8>().prop_map(f64::from).boxed(),
            PropertyType::U8 => any::<u8>().prop_map(f64::from).boxed(),
            PropertyType::I16 => any::<i16>().prop_map(f64::from).boxed(),
            PropertyType::U16 => any::<u16>().prop_map(f64::from).boxed(),
            PropertyType::I32 => any::<i32>().prop_map(f64::from).boxed(),
            PropertyType::U32 => any::<u32>().prop_map(f64::from).boxed(),
            // Finite, so clouds compare equal (NaN != NaN).
            PropertyType::F32 => any::<f32>()
                .prop_filter("finite", |f| f.is_finite())
                .prop_map(f64::from)
                .boxed(),
            PropertyType::F64 => any::<f64>()
                .prop_filter("finite", |f| f.is_finite())
                .boxed(),
        }
    }

    fn cloud_strategy() -> impl Strategy<Value = PointCloud> {
        use PropertyType::*;
        let types = prop::collection::vec(
            prop::sample::select(vec![I8, U8, I16, U16, I32, U32, F32, F64]),
            1..5,
        );
        (types, 0usize..6).prop_flat_map(|(types, n)| {
            let cols: Vec<_> = types
                .iter()
                .map(|&t| prop::collection::vec(value_of(t), n))
                .collect();
            (Just(types), cols).prop_map(|(types, columns)| PointCloud {
                properties: types
                    .iter()
                    .enumerate()
                    .map(|(i, &ty)| Property {
                        name: format!("p{i}"),
                        ty,
                    })
                    .collect(),
                columns,
                comments: vec!["generated".into()],
            })
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

        #[test]
        fn random_clouds_round_trip(c in cloud_strategy()) {
            for format in FORMATS {
                prop_assert_eq!(&rewritten(&c, format), &c);
            }
        }
    }
}
