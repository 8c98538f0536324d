//! Mesh checks shared by the catalogue and the importers.
//!
//! `validate_mesh` rejects what would make sampling, rendering or labelling silently
//! wrong: no geometry, non-finite vertices, out-of-range indices, degenerate triangles
//! and sizes that are implausible in metres (usually a file in millimetres or
//! kilometres loaded with the wrong `--scale`). Importers drop degenerate triangles
//! first ([`drop_degenerate`]), since one zero-area triangle among thousands is common
//! in real files and harmless once removed. Partial views need no closed or manifold
//! surface, so edges shared by more than two triangles are counted
//! ([`non_manifold_edges`]), not rejected; `is_watertight` checks for a closed surface.

use std::collections::HashMap;

use super::Mesh;
use crate::{Error, Result};

/// Largest bounding-box side accepted as a real object, in metres.
pub const MAX_OBJECT_SIZE: f64 = 3.0;
/// Smallest accepted largest bounding-box side, in metres.
pub const MIN_OBJECT_SIZE: f64 = 0.005;

/// Checks that `mesh` is usable; the error names the mesh and the bad element.
pub fn validate_mesh(mesh: &Mesh) -> Result<()> {
    let name = &mesh.name;
    let bad = |msg: String| Err(Error::Invalid(format!("mesh '{name}': {msg}")));
    if mesh.positions.is_empty() || mesh.triangles.is_empty() {
        return bad(format!(
            "empty mesh ({} vertices, {} triangles)",
            mesh.positions.len(),
            mesh.triangles.len()
        ));
    }
    if mesh.triangle_parts.len() != mesh.triangles.len() {
        return bad(format!(
            "{} part labels for {} triangles",
            mesh.triangle_parts.len(),
            mesh.triangles.len()
        ));
    }
    if let Some((i, p)) = mesh.first_non_finite_vertex() {
        return bad(format!("vertex {i} has a non-finite coordinate {p:?}"));
    }
    let n = mesh.positions.len();
    let (lo, hi) = bounds(mesh);
    let size = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f64, f64::max);
    let min_area = min_triangle_area(mesh);
    for (t, tri) in mesh.triangles.iter().enumerate() {
        if let Some(&i) = tri.iter().find(|&&i| i as usize >= n) {
            return bad(format!(
                "triangle {t} references vertex {i} but there are {n} vertices"
            ));
        }
        if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] {
            return bad(format!(
                "triangle {t} is degenerate: repeated vertex in {tri:?}"
            ));
        }
        let area = triangle_area(mesh, tri);
        if area.is_nan() || area <= min_area {
            return bad(format!(
                "triangle {t} is degenerate: zero area (vertices {tri:?})"
            ));
        }
    }
    if size > MAX_OBJECT_SIZE {
        return bad(format!(
            "largest side is {size:.4} m, more than {MAX_OBJECT_SIZE} m: are the units millimetres? \
             pass a --scale factor (`scale` in an [[objects]] entry) to convert to metres (e.g. 0.001 for mm, 0.01 for cm)"
        ));
    }
    if size < MIN_OBJECT_SIZE {
        return bad(format!(
            "largest side is {size:.6} m, less than {MIN_OBJECT_SIZE} m: are the units kilometres \
             or is the model normalised? pass a --scale factor (`scale` in an [[objects]] entry) to convert to metres \
             (e.g. 1000 for km, or the object's real size divided by the model's size)"
        ));
    }
    Ok(())
}

/// Areas at or below this are zero: relative to the object's bounding box, so that a
/// tiny but real triangle of a large mesh is kept.
fn min_triangle_area(mesh: &Mesh) -> f64 {
    let (lo, hi) = bounds(mesh);
    let diagonal2: f64 = (0..3).map(|k| (hi[k] - lo[k]).powi(2)).sum();
    1e-14 * diagonal2
}

/// Removes the degenerate triangles (a repeated corner, or zero area) with their part
/// labels and returns how many were removed. Triangles with an out-of-range index are
/// kept for [`validate_mesh`] to name.
pub fn drop_degenerate(mesh: &mut Mesh) -> usize {
    let min_area = min_triangle_area(mesh);
    let n = mesh.positions.len();
    let keep: Vec<bool> = mesh
        .triangles
        .iter()
        .map(|tri| {
            if tri.iter().any(|&i| i as usize >= n) {
                return true;
            }
            let repeated = tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2];
            let area = triangle_area(mesh, tri);
            // NaN areas come from non-finite vertices, which validation reports.
            !repeated && (area.is_nan() || area > min_area)
        })
        .collect();
    let dropped = keep.iter().filter(|k| !**k).count();
    if dropped > 0 {
        let mut k = keep.iter();
        mesh.triangles.retain(|_| *k.next().unwrap_or(&true));
        if mesh.triangle_parts.len() == keep.len() {
            let mut k = keep.iter();
            mesh.triangle_parts.retain(|_| *k.next().unwrap_or(&true));
        }
    }
    dropped
}

/// Edges used by more than two triangles (triangles with an out-of-range index are
/// skipped).
pub fn non_manifold_edges(mesh: &Mesh) -> usize {
    edge_uses(mesh)
        .values()
        .filter(|&&(forward, backward)| forward + backward > 2)
        .count()
}

/// Edges used by exactly one triangle: the border of an open surface.
pub fn boundary_edges(mesh: &Mesh) -> usize {
    edge_uses(mesh)
        .values()
        .filter(|&&(forward, backward)| forward + backward == 1)
        .count()
}

/// True when every edge is shared by exactly two triangles that traverse it in
/// opposite directions (a closed, consistently oriented surface).
pub fn is_watertight(mesh: &Mesh) -> bool {
    if mesh.triangles.is_empty() {
        return false;
    }
    let n = mesh.positions.len() as u32;
    if mesh.triangles.iter().flatten().any(|&i| i >= n) {
        return false;
    }
    edge_uses(mesh)
        .values()
        .all(|&(forward, backward)| forward == 1 && backward == 1)
}

/// Per undirected edge (low, high): how often it is traversed low->high and high->low.
fn edge_uses(mesh: &Mesh) -> HashMap<(u32, u32), (u32, u32)> {
    let mut uses: HashMap<(u32, u32), (u32, u32)> =
        HashMap::with_capacity(mesh.triangles.len() * 3 / 2);
    let n = mesh.positions.len();
    for tri in mesh
        .triangles
        .iter()
        .filter(|t| t.iter().all(|&i| (i as usize) < n))
    {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            let entry = uses.entry((a.min(b), a.max(b))).or_default();
            if a < b {
                entry.0 += 1;
            } else {
                entry.1 += 1;
            }
        }
    }
    uses
}

fn triangle_area(mesh: &Mesh, tri: &[u32; 3]) -> f64 {
    let [a, b, c] = tri.map(|i| glam::DVec3::from(mesh.positions[i as usize].map(f64::from)));
    0.5 * (b - a).cross(c - a).length()
}

/// Axis-aligned bounds (min, max) of the vertices; zeros for an empty mesh.
pub fn bounds(mesh: &Mesh) -> ([f64; 3], [f64; 3]) {
    if mesh.positions.is_empty() {
        return ([0.0; 3], [0.0; 3]);
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &mesh.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f64);
            hi[k] = hi[k].max(p[k] as f64);
        }
    }
    (lo, hi)
}

/// Signed volume enclosed by the mesh (positive when normals point outward);
/// triangles with an out-of-range index are skipped (validate first).
pub fn signed_volume(mesh: &Mesh) -> f64 {
    let vertex = |i: u32| {
        mesh.positions
            .get(i as usize)
            .map(|p| glam::DVec3::from(p.map(f64::from)))
    };
    mesh.triangles
        .iter()
        .filter_map(|t| Some((vertex(t[0])?, vertex(t[1])?, vertex(t[2])?)))
        .map(|(a, b, c)| a.dot(b.cross(c)) / 6.0)
        .sum()
}
