//! Wavefront OBJ: `v` and `f` statements; polygons become triangle fans.
//!
//! Face corners may be `v`, `v/vt`, `v//vn` or `v/vt/vn`, with 1-based or negative
//! (relative) vertex indices. Texture coordinates, normals, groups (`g`, `o`, `s`),
//! materials and other statements are ignored; `#` starts a comment.

use std::fmt::Write as _;

use super::mesh_file::{coordinate, push_fan, shorten, RawMesh};
use crate::{Error, Result};

pub fn read_obj(bytes: &[u8]) -> Result<RawMesh> {
    let text = String::from_utf8_lossy(bytes);
    let mut mesh = RawMesh::default();
    let mut polygon = Vec::new();
    for (line_index, raw) in text.lines().enumerate() {
        let line_no = line_index + 1;
        let bad = |msg: String| Error::Invalid(format!("OBJ line {line_no}: {msg}"));
        let line = raw.split('#').next().unwrap_or("");
        let mut toks = line.split_ascii_whitespace();
        match toks.next() {
            Some("v") => {
                let mut p = [0.0f32; 3];
                for (k, v) in p.iter_mut().enumerate() {
                    let tok = toks
                        .next()
                        .ok_or_else(|| bad(format!("vertex has {k} coordinates, expected 3")))?;
                    *v = coordinate(tok)
                        .ok_or_else(|| bad(format!("'{}' is not a number", shorten(tok))))?;
                }
                mesh.positions.push(p);
            }
            Some("f") => {
                polygon.clear();
                for tok in toks {
                    let index = tok.split('/').next().unwrap_or("");
                    let i: i64 = index
                        .parse()
                        .map_err(|_| bad(format!("bad face index '{}'", shorten(tok))))?;
                    let n = mesh.positions.len() as i64;
                    // 1-based, or negative: relative to the vertices read so far.
                    let resolved = if i > 0 { i - 1 } else { n + i };
                    if i == 0 || resolved < 0 || resolved >= n {
                        return Err(bad(format!(
                            "face index {i} out of range ({n} vertices so far)"
                        )));
                    }
                    polygon.push(resolved as u32);
                }
                if polygon.len() < 3 {
                    return Err(bad(format!(
                        "face has {} corners, expected at least 3",
                        polygon.len()
                    )));
                }
                push_fan(&mut mesh.triangles, &polygon);
            }
            _ => {}
        }
    }
    Ok(mesh)
}

/// Writes `v` and `f` lines (1-based indices) with shortest round-trip floats.
pub fn write_obj(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<u8> {
    let mut s = String::from("# written by mechknow\n");
    for p in positions {
        let _ = writeln!(s, "v {} {} {}", p[0], p[1], p[2]);
    }
    for t in triangles {
        let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s.into_bytes()
}
