//! A triangle mesh as read from a file, before units, centring and part labels.

/// Per-vertex labels found in a file.
#[derive(Clone, Debug, PartialEq)]
pub enum VertexLabels {
    /// A `label` or `part` integer property: `Part` ids (see `data::Part`).
    Parts(Vec<i64>),
    /// Colours: `true` where blue is 255 and red and green are not (the paper's
    /// public data marks the function part so).
    FunctionMask(Vec<bool>),
}

/// Vertices and triangles (polygons already split into fans), in file units.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RawMesh {
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    pub labels: Option<VertexLabels>,
}

/// Splits a polygon into a fan of triangles around its first corner.
pub(crate) fn push_fan(triangles: &mut Vec<[u32; 3]>, polygon: &[u32]) {
    for k in 1..polygon.len().saturating_sub(1) {
        triangles.push([polygon[0], polygon[k], polygon[k + 1]]);
    }
}

/// Keeps error messages short when a corrupt file holds a huge token.
pub(crate) fn shorten(s: &str) -> String {
    const MAX: usize = 40;
    if s.chars().count() <= MAX {
        s.to_string()
    } else {
        s.chars().take(MAX).chain("...".chars()).collect()
    }
}

/// Parses an f32 coordinate token; `nan`/`inf` parse too and are rejected by
/// mesh validation, which names the vertex.
pub(crate) fn coordinate(tok: &str) -> Option<f32> {
    tok.parse::<f32>().ok()
}

/// The next three coordinate tokens of a vertex line; `bad` turns a message
/// into the format's error (which names the line).
pub(crate) fn vertex<'a>(
    toks: &mut impl Iterator<Item = &'a str>,
    bad: impl Fn(String) -> crate::Error,
) -> crate::Result<[f32; 3]> {
    let mut p = [0.0f32; 3];
    for (k, v) in p.iter_mut().enumerate() {
        let tok = toks
            .next()
            .ok_or_else(|| bad(format!("vertex has {k} coordinates, expected 3")))?;
        *v = coordinate(tok).ok_or_else(|| bad(format!("'{}' is not a number", shorten(tok))))?;
    }
    Ok(p)
}
