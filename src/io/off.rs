//! OFF (Object File Format, as in ModelNet40): `OFF`, counts `V F E`, V vertex lines,
//! F face lines `n i1 .. in` (extra values such as colours are ignored).
//!
//! Also accepted: counts on the first line, including ModelNet40's known glitch where
//! they follow `OFF` without a space (`OFF123 456 0`); `COFF`/`NOFF`/`CNOFF`
//! headers (extra vertex values ignored); `#` comments and blank lines.

use std::fmt::Write as _;

use super::mesh_file::{coordinate, push_fan, shorten, RawMesh};
use crate::{Error, Result};

pub fn read_off(bytes: &[u8]) -> Result<RawMesh> {
    let text = String::from_utf8_lossy(bytes);
    // Non-empty lines without comments, numbered as file lines.
    let mut lines = text.lines().enumerate().filter_map(|(i, l)| {
        let l = l.split('#').next().unwrap_or("").trim();
        (!l.is_empty()).then_some((i + 1, l))
    });
    let bad = |line: usize, msg: String| Error::Invalid(format!("OFF line {line}: {msg}"));
    let (first_no, first) = lines
        .next()
        .ok_or_else(|| Error::Invalid("OFF: empty file".into()))?;
    let keyword_len = ["CNOFF", "COFF", "NOFF", "OFF"]
        .iter()
        .find(|k| first.starts_with(**k))
        .map(|k| k.len())
        .ok_or_else(|| {
            bad(
                first_no,
                "not an OFF file: the first line must start with 'OFF'".into(),
            )
        })?;
    let rest = first[keyword_len..].trim();
    let (counts_no, counts) = if rest.is_empty() {
        lines
            .next()
            .ok_or_else(|| bad(first_no, "missing the vertex, face and edge counts".into()))?
    } else {
        (first_no, rest)
    };
    let numbers: Vec<&str> = counts.split_ascii_whitespace().collect();
    if numbers.len() < 2 {
        return Err(bad(
            counts_no,
            "expected the counts 'vertices faces [edges]'".into(),
        ));
    }
    let count = |tok: &str| {
        tok.parse::<usize>()
            .map_err(|_| bad(counts_no, format!("bad count '{}'", shorten(tok))))
    };
    let (nv, nf) = (count(numbers[0])?, count(numbers[1])?);
    // Never trust declared counts for allocation: each line takes at least 2 bytes.
    let cap = bytes.len() / 2;
    let mut mesh = RawMesh {
        positions: Vec::with_capacity(nv.min(cap)),
        triangles: Vec::with_capacity(nf.min(cap)),
        labels: None,
    };
    for v in 0..nv {
        let (no, line) = lines.next().ok_or_else(|| {
            Error::Invalid(format!("OFF: truncated: file ends at vertex {v} of {nv}"))
        })?;
        let mut p = [0.0f32; 3];
        let mut toks = line.split_ascii_whitespace();
        for (k, c) in p.iter_mut().enumerate() {
            let tok = toks
                .next()
                .ok_or_else(|| bad(no, format!("vertex {v} has {k} coordinates, expected 3")))?;
            *c = coordinate(tok).ok_or_else(|| {
                bad(
                    no,
                    format!("vertex {v}: '{}' is not a number", shorten(tok)),
                )
            })?;
        }
        mesh.positions.push(p);
    }
    let mut polygon = Vec::new();
    for f in 0..nf {
        let (no, line) = lines.next().ok_or_else(|| {
            Error::Invalid(format!("OFF: truncated: file ends at face {f} of {nf}"))
        })?;
        let mut toks = line.split_ascii_whitespace();
        let n: usize = toks
            .next()
            .and_then(|t| t.parse().ok())
            .ok_or_else(|| bad(no, format!("face {f}: bad corner count")))?;
        if n < 3 {
            return Err(bad(
                no,
                format!("face {f} has {n} corners, expected at least 3"),
            ));
        }
        polygon.clear();
        for k in 0..n {
            let tok = toks
                .next()
                .ok_or_else(|| bad(no, format!("face {f}: only {k} of {n} indices")))?;
            let i: usize = tok
                .parse()
                .map_err(|_| bad(no, format!("face {f}: bad index '{}'", shorten(tok))))?;
            if i >= nv {
                return Err(bad(
                    no,
                    format!("face {f}: index {i} out of range ({nv} vertices)"),
                ));
            }
            polygon.push(i as u32);
        }
        push_fan(&mut mesh.triangles, &polygon);
    }
    Ok(mesh)
}

pub fn write_off(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<u8> {
    let mut s = format!("OFF\n{} {} 0\n", positions.len(), triangles.len());
    for p in positions {
        let _ = writeln!(s, "{} {} {}", p[0], p[1], p[2]);
    }
    for t in triangles {
        let _ = writeln!(s, "3 {} {} {}", t[0], t[1], t[2]);
    }
    s.into_bytes()
}
