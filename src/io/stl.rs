//! STL, ascii and binary. Identical vertices are merged so that the mesh has
//! connectivity (STL stores every triangle's corners separately).
//!
//! Binary is recognised by its size, `84 + 50 * n` for the triangle count `n` in
//! bytes 80..84 (some binary files start with `solid` too); otherwise a file that
//! starts with `solid` and has no NUL byte in its first KiB is ascii, and anything
//! else is a binary file with a size error (e.g. truncated). An ascii file may
//! hold several `solid ... endsolid` blocks (CAD exports of multi-body parts);
//! they are read into one mesh.

use std::collections::HashMap;
use std::fmt::Write as _;

use super::mesh_file::{push_fan, vertex, RawMesh};
use crate::{Error, Result};

/// True for bytes laid out as binary STL (size matches the declared count).
pub fn is_binary_stl(bytes: &[u8]) -> bool {
    binary_count(bytes).is_some_and(|n| 84 + 50 * n as u64 == bytes.len() as u64)
}

fn binary_count(bytes: &[u8]) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(80..84)?.try_into().ok()?))
}

pub fn read_stl(bytes: &[u8]) -> Result<RawMesh> {
    if is_binary_stl(bytes) {
        return read_binary(bytes);
    }
    // Text never holds NUL bytes; binary STL nearly always does (attribute counts).
    let head = &bytes[..bytes.len().min(1024)];
    if head.trim_ascii_start().starts_with(b"solid") && !head.contains(&0) {
        return read_ascii(bytes);
    }
    match binary_count(bytes) {
        None => Err(Error::Invalid(format!(
            "STL: {} bytes is too short for a binary STL (84-byte header) and the file does not start with 'solid'",
            bytes.len()
        ))),
        Some(n) => Err(Error::Invalid(format!(
            "STL: binary header declares {n} triangles ({} bytes) but the file has {} bytes (truncated or not STL)",
            84 + 50 * n as u64,
            bytes.len()
        ))),
    }
}

/// Merges corners with bit-identical coordinates (-0.0 and 0.0 alike).
#[derive(Default)]
struct Welder {
    index: HashMap<[u32; 3], u32>,
    mesh: RawMesh,
}

impl Welder {
    fn vertex(&mut self, p: [f32; 3]) -> u32 {
        let key = p.map(|v| if v == 0.0 { 0 } else { v.to_bits() });
        let mesh = &mut self.mesh;
        *self.index.entry(key).or_insert_with(|| {
            mesh.positions.push(p);
            mesh.positions.len() as u32 - 1
        })
    }
}

fn read_binary(bytes: &[u8]) -> Result<RawMesh> {
    let n = binary_count(bytes).unwrap_or(0) as usize;
    let mut w = Welder::default();
    w.mesh.triangles.reserve(n);
    for t in 0..n {
        let record = &bytes[84 + 50 * t..84 + 50 * t + 50];
        let mut corner = [0u32; 3];
        for (k, c) in corner.iter_mut().enumerate() {
            let p: [f32; 3] = std::array::from_fn(|a| {
                let o = 12 + 12 * k + 4 * a;
                f32::from_le_bytes([record[o], record[o + 1], record[o + 2], record[o + 3]])
            });
            *c = w.vertex(p);
        }
        w.mesh.triangles.push(corner);
    }
    Ok(w.mesh)
}

fn read_ascii(bytes: &[u8]) -> Result<RawMesh> {
    let text = String::from_utf8_lossy(bytes);
    let mut w = Welder::default();
    let mut polygon: Vec<u32> = Vec::new();
    let mut in_loop = false;
    let mut facets = 0usize;
    // Inside a `solid` block; `ended` once a block was closed.
    let mut in_solid = false;
    let mut ended = false;
    for (line_index, line) in text.lines().enumerate() {
        let no = line_index + 1;
        let bad = |msg: String| Error::Invalid(format!("STL line {no}: {msg}"));
        let mut toks = line.split_ascii_whitespace();
        match toks.next() {
            Some("vertex") => {
                if !in_loop {
                    return Err(bad("'vertex' outside 'outer loop'".into()));
                }
                let p = vertex(&mut toks, bad)?;
                polygon.push(w.vertex(p));
            }
            Some("solid") => {
                if in_solid {
                    return Err(bad(
                        "'solid' inside an open 'solid' (no 'endsolid' before it)".into(),
                    ));
                }
                in_solid = true;
            }
            Some("outer") => {
                if !in_solid {
                    return Err(bad(
                        "'outer loop' after 'endsolid' without a new 'solid'".into()
                    ));
                }
                if in_loop {
                    return Err(bad("nested 'outer loop'".into()));
                }
                in_loop = true;
                polygon.clear();
            }
            Some("endloop") => {
                if !in_loop {
                    return Err(bad("'endloop' without 'outer loop'".into()));
                }
                if polygon.len() < 3 {
                    return Err(bad(format!(
                        "facet {facets} has {} vertices, expected at least 3",
                        polygon.len()
                    )));
                }
                in_loop = false;
                push_fan(&mut w.mesh.triangles, &polygon);
                facets += 1;
            }
            Some("endsolid") => {
                if in_loop {
                    return Err(bad(format!("'endsolid' inside facet {facets}")));
                }
                in_solid = false;
                ended = true;
            }
            _ => {}
        }
    }
    if in_loop {
        return Err(Error::Invalid(format!(
            "STL: truncated: file ends inside facet {facets}"
        )));
    }
    if in_solid || !ended {
        return Err(Error::Invalid(format!(
            "STL: truncated: no 'endsolid' after {facets} facets"
        )));
    }
    Ok(w.mesh)
}

fn normal(positions: &[[f32; 3]], t: &[u32; 3]) -> [f32; 3] {
    let [a, b, c] = t.map(|i| glam::Vec3::from(positions[i as usize]));
    (b - a).cross(c - a).normalize_or_zero().to_array()
}

/// Ascii STL with per-facet normals.
pub fn write_stl_ascii(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<u8> {
    let mut s = String::from("solid mechknow\n");
    for t in triangles {
        let n = normal(positions, t);
        let _ = writeln!(s, "facet normal {} {} {}\n outer loop", n[0], n[1], n[2]);
        for &i in t {
            let p = positions[i as usize];
            let _ = writeln!(s, "  vertex {} {} {}", p[0], p[1], p[2]);
        }
        s.push_str(" endloop\nendfacet\n");
    }
    s.push_str("endsolid mechknow\n");
    s.into_bytes()
}

/// Binary STL (little endian) with per-facet normals.
pub fn write_stl_binary(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(84 + 50 * triangles.len());
    let mut header = [b' '; 80];
    header[..15].copy_from_slice(b"binary mechknow");
    out.extend_from_slice(&header);
    out.extend_from_slice(&(triangles.len() as u32).to_le_bytes());
    for t in triangles {
        for v in normal(positions, t) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for &i in t {
            for v in positions[i as usize] {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    out
}
