//! Wavefront OBJ: `v` and `f` statements; polygons become triangle fans.
//!
//! Face corners may be `v`, `v/vt`, `v//vn` or `v/vt/vn`, with 1-based or negative
//! (relative) vertex indices. Texture coordinates, normals, groups (`g`, `o`, `s`),
//! materials and other statements are ignored; `#` starts a comment. A line
//! ending in `\` continues on the next (Rhino splits long faces so).

use std::borrow::Cow;
use std::fmt::Write as _;

use super::mesh_file::{push_fan, shorten, vertex, RawMesh};
use crate::{Error, Result};

pub fn read_obj(bytes: &[u8]) -> Result<RawMesh> {
    let text = String::from_utf8_lossy(bytes);
    let mut mesh = RawMesh::default();
    let mut polygon = Vec::new();
    // A continued statement: its first line number and the text so far.
    let mut pending: Option<(usize, String)> = None;
    for (line_index, raw) in text.lines().enumerate() {
        // Not after a comment: a Windows path there may end in a backslash.
        let (body, continues) = match raw.trim_end().strip_suffix('\\') {
            Some(body) if !raw.contains('#') => (body, true),
            _ => (raw, false),
        };
        let (line_no, line) = match pending.take() {
            Some((no, mut joined)) => {
                joined.push(' ');
                joined.push_str(body);
                (no, Cow::Owned(joined))
            }
            None => (line_index + 1, Cow::Borrowed(body)),
        };
        if continues {
            pending = Some((line_no, line.into_owned()));
        } else {
            statement(&mut mesh, &mut polygon, line_no, &line)?;
        }
    }
    if let Some((line_no, line)) = pending {
        statement(&mut mesh, &mut polygon, line_no, &line)?;
    }
    Ok(mesh)
}

/// One statement (a line, continuations joined) starting on line `line_no`.
fn statement(mesh: &mut RawMesh, polygon: &mut Vec<u32>, line_no: usize, line: &str) -> Result<()> {
    let bad = |msg: String| Error::Invalid(format!("OBJ line {line_no}: {msg}"));
    let line = line.split('#').next().unwrap_or("");
    let mut toks = line.split_ascii_whitespace();
    match toks.next() {
        Some("v") => mesh.positions.push(vertex(&mut toks, bad)?),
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
            push_fan(&mut mesh.triangles, polygon);
        }
        _ => {}
    }
    Ok(())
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
