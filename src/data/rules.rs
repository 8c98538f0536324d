//! Part labels for meshes that come without them, one rule set per category.
//!
//! The mesh must be in metres, +z up, containers open towards +z (the catalogue's and
//! the importer's frame) and valid (`validate::validate_mesh`). Every rule works on
//! triangles (centroid, unit normal, area), so it needs no connectivity:
//!
//! - **Axis of a container** (bottle, cup, bowl): vertical, through the area-weighted
//!   centroid of the triangles in the top 2% of the height (the rim is symmetric even
//!   when a handle is not). `r` below is the distance of a triangle centroid from it
//!   and "outward" means the normal points away from it (`n . r_hat > 0.3`).
//! - **Mouth** (bottle, cup, bowl): triangles whose centroid lies in the top band of
//!   the height (`BOTTLE_MOUTH_BAND` = 5% for bottles, `CONTAINER_MOUTH_BAND` = 12%
//!   for cups and bowls) and that do not face outward: the rim (facing up) and the
//!   inner wall near the opening. The catalogue labels its truth with the same bands.
//! - **Cup handle**: triangles farther from the axis than 1.01 x the wall radius at
//!   their height + 0.5 mm; the wall radius of a height slice is the area-weighted median
//!   `r` of the outward triangles reaching into it (a handle covers a small share of
//!   a slice's area). A connected component (triangles sharing vertices) more than
//!   half of whose area passes this test is handle as a whole (a separately modelled
//!   handle, whose ends are buried in the wall).
//!   Cup body = remaining outward triangles that are not the flat bottom; the rest
//!   (bottom, inner wall below the mouth) is `Other`. Bowls: the same without handle.
//! - **Bottle**: the wall radius per height slice gives the profile; from the top
//!   down, the shoulder starts where the radius first drops below 97% of the way from
//!   the neck radius (just below the mouth band) to the widest radius and ends where
//!   it falls under 10%. Below: `Body` (outward, not the flat bottom; the grasp part),
//!   between: `Shoulder`, above: `Neck`; the flat bottom is `Other`.
//! - **Hammer head**: the principal axis (area-weighted PCA of triangle centroids) is
//!   the handle direction. The end whose last 15% has the larger cross-section (the
//!   largest distance from the axis) holds the head; the head starts at the vertex
//!   nearest the middle, on that side, whose distance from the axis exceeds the mean
//!   of the head's and the handle's extents (the handle's is the median of the middle
//!   slices). Triangles beyond it are `Head` (a claw included), the rest `Handle`.
//! - **Plate support surface**: up-facing triangles (`n_z > 0.95`) within 80% of the
//!   largest radius from the plate's centre; the rim and the underside are `Other`.
//!   (The brief's "upper half" criterion is not used: a plate's well floor lies in
//!   the lower half of its height; the underside faces down, which the normal test
//!   already excludes. The threshold is 0.95 rather than 0.9 so that a well wall
//!   sloped more than 18 degrees is not taken for the floor.)
//! - **Food** and **case**: the whole item is `Body`.
//! - **Drawer**: no rule (a handle and the interior an opening exposes are not found
//!   from the shape alone); a drawer mesh needs per-vertex part labels.
//!
//! Grasp parts follow `catalogue::grasp_parts`: bottle `Body`, cup `Handle` (else
//! `Body`), hammer `Handle`, food `Body`.

use glam::DVec3;

use super::{Category, Mesh, Part};
use crate::{Error, Result};

/// Mouth band of a bottle, as a fraction of its height below the top.
pub const BOTTLE_MOUTH_BAND: f64 = 0.05;
/// Mouth band of a cup or bowl, as a fraction of its height below the top.
pub const CONTAINER_MOUTH_BAND: f64 = 0.12;
/// Up-facing threshold of a plate's support surface.
pub const SUPPORT_MIN_NZ: f64 = 0.95;
/// Support surface: within this fraction of the plate's largest radius.
pub const SUPPORT_MAX_RADIUS: f64 = 0.8;

/// Per-triangle geometry the rules work on.
struct Facets {
    centroid: Vec<DVec3>,
    normal: Vec<DVec3>,
    area: Vec<f64>,
    /// Lowest and highest z of each triangle's corners.
    z_range: Vec<(f64, f64)>,
    triangles: Vec<[u32; 3]>,
    lo: DVec3,
    hi: DVec3,
}

impl Facets {
    fn new(mesh: &Mesh) -> Result<Facets> {
        let n = mesh.positions.len();
        let mut f = Facets {
            centroid: Vec::with_capacity(mesh.triangles.len()),
            normal: Vec::with_capacity(mesh.triangles.len()),
            area: Vec::with_capacity(mesh.triangles.len()),
            z_range: Vec::with_capacity(mesh.triangles.len()),
            triangles: mesh.triangles.clone(),
            lo: DVec3::splat(f64::INFINITY),
            hi: DVec3::splat(f64::NEG_INFINITY),
        };
        for (t, tri) in mesh.triangles.iter().enumerate() {
            if tri.iter().any(|&i| i as usize >= n) {
                return Err(Error::Invalid(format!(
                    "mesh '{}': triangle {t} has a vertex index out of range",
                    mesh.name
                )));
            }
            let [a, b, c] = tri.map(|i| DVec3::from(mesh.positions[i as usize].map(f64::from)));
            let cross = (b - a).cross(c - a);
            f.centroid.push((a + b + c) / 3.0);
            f.normal.push(cross.normalize_or_zero());
            f.area.push(0.5 * cross.length());
            f.z_range
                .push((a.z.min(b.z).min(c.z), a.z.max(b.z).max(c.z)));
        }
        for p in &mesh.positions {
            let p = DVec3::from(p.map(f64::from));
            f.lo = f.lo.min(p);
            f.hi = f.hi.max(p);
        }
        if mesh.triangles.is_empty() || !f.lo.is_finite() || !f.hi.is_finite() {
            return Err(Error::Invalid(format!(
                "mesh '{}': no finite geometry to label",
                mesh.name
            )));
        }
        Ok(f)
    }

    fn len(&self) -> usize {
        self.area.len()
    }

    fn height(&self) -> f64 {
        self.hi.z - self.lo.z
    }
}

/// How a rule is named in messages, and what it needs of a mesh to find its part.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RuleInfo {
    pub name: String,
    pub needs: String,
    /// The rule tells inside from outside by triangle normals, which only a closed,
    /// outward-oriented surface guarantees.
    pub needs_closed_surface: bool,
}

/// The rule that labels `part` on `category` meshes (module documentation).
pub fn rule_for(category: Category, part: Part) -> RuleInfo {
    let band = |c: Category| {
        if c == Category::Bottle {
            BOTTLE_MOUTH_BAND
        } else {
            CONTAINER_MOUTH_BAND
        }
    };
    let normals = "reads the side a triangle faces from its normal, so it needs a closed, outward-oriented surface";
    let info = |name: String, needs: String, closed: bool| RuleInfo {
        name,
        needs,
        needs_closed_surface: closed,
    };
    match (category, part) {
        (Category::Bottle | Category::Cup | Category::Bowl, Part::Mouth) => info(
            format!(
                "the {category} mouth rule (triangles in the top {:.0}% of the height that do not face away from the vertical axis)",
                100.0 * band(category)
            ),
            format!("{normals} standing upright, open towards +z"),
            true,
        ),
        (Category::Bottle, Part::Body) => info(
            "the bottle body rule (outward-facing wall triangles below the shoulder)".into(),
            format!("{normals} standing upright"),
            true,
        ),
        (Category::Cup | Category::Bowl, Part::Body) => info(
            format!("the {category} body rule (outward-facing wall triangles)"),
            format!("{normals} standing upright"),
            true,
        ),
        (Category::Cup, Part::Handle) => info(
            "the cup handle rule (triangles beyond the wall radius at their height)".into(),
            "needs an upright cup whose handle reaches out of the wall".into(),
            false,
        ),
        (Category::Hammer, _) => info(
            "the hammer rule (head: the end of the principal axis with the larger cross-section; handle: the rest)".into(),
            "needs an elongated hammer whose head is wider across the axis than its handle".into(),
            false,
        ),
        (Category::Plate, _) => info(
            format!(
                "the plate support rule (up-facing triangles, n_z > {SUPPORT_MIN_NZ}, within {:.0}% of the largest radius)",
                100.0 * SUPPORT_MAX_RADIUS
            ),
            format!("{normals} lying flat, its upper side towards +z"),
            true,
        ),
        (c, p) => info(
            format!("the {c} rules"),
            format!("does not label {} on a {c}", p.name()),
            false,
        ),
    }
}

/// Replaces `mesh.triangle_parts` by the rule labels of `mesh.category` (see the
/// module documentation). Errors only on a mesh without usable geometry.
pub fn label_parts(mesh: &mut Mesh) -> Result<()> {
    let f = Facets::new(mesh)?;
    mesh.triangle_parts = match mesh.category {
        Category::Bottle => bottle(&f),
        Category::Cup => container(&f, true),
        Category::Bowl => container(&f, false),
        Category::Plate => plate(&f),
        Category::Hammer => hammer(&f),
        Category::Food | Category::Case => vec![Part::Body; f.len()],
        Category::Drawer => {
            return Err(Error::Invalid(format!(
                "mesh '{}': drawers have no part rules (handle, drawer interior); give the parts as a per-vertex 'part' property",
                mesh.name
            )))
        }
    };
    Ok(())
}

/// Vertical axis (x, y) through the area-weighted centroid of the top 2% band.
fn container_axis(f: &Facets) -> (f64, f64) {
    let top = f.hi.z - 0.02 * f.height();
    let (mut sx, mut sy, mut sa) = (0.0, 0.0, 0.0);
    for t in 0..f.len() {
        if f.centroid[t].z >= top {
            sx += f.centroid[t].x * f.area[t];
            sy += f.centroid[t].y * f.area[t];
            sa += f.area[t];
        }
    }
    if sa > 0.0 {
        (sx / sa, sy / sa)
    } else {
        (0.5 * (f.lo.x + f.hi.x), 0.5 * (f.lo.y + f.hi.y))
    }
}

/// Radial distance and the normal's radial component of every triangle.
fn radial(f: &Facets, axis: (f64, f64)) -> (Vec<f64>, Vec<f64>) {
    (0..f.len())
        .map(|t| {
            let d = glam::DVec2::new(f.centroid[t].x - axis.0, f.centroid[t].y - axis.1);
            let r = d.length();
            let outward = if r > 0.0 {
                (f.normal[t].x * d.x + f.normal[t].y * d.y) / r
            } else {
                0.0
            };
            (r, outward)
        })
        .unzip()
}

const OUTWARD: f64 = 0.3;
const SLICES: usize = 64;

/// Wall radius per height slice: area-weighted median `r` of the outward triangles
/// that reach into the slice (a tall wall triangle counts in every slice it spans);
/// `None` for a slice without any.
fn wall_radius(f: &Facets, r: &[f64], outward: &[f64]) -> Vec<Option<f64>> {
    let mut slices: Vec<Vec<(f64, f64)>> = vec![Vec::new(); SLICES];
    for t in 0..f.len() {
        if outward[t] > OUTWARD {
            let (lo, hi) = f.z_range[t];
            for slice in &mut slices[slice_of(f, lo)..=slice_of(f, hi)] {
                slice.push((r[t], f.area[t]));
            }
        }
    }
    slices
        .into_iter()
        .map(|mut s| {
            if s.is_empty() {
                return None;
            }
            s.sort_by(|a, b| a.0.total_cmp(&b.0));
            let half = 0.5 * s.iter().map(|x| x.1).sum::<f64>();
            let mut acc = 0.0;
            s.iter()
                .find(|x| {
                    acc += x.1;
                    acc >= half
                })
                .map(|x| x.0)
        })
        .collect()
}

fn slice_of(f: &Facets, z: f64) -> usize {
    let s = ((z - f.lo.z) / f.height().max(f64::MIN_POSITIVE) * SLICES as f64) as usize;
    s.min(SLICES - 1)
}

/// Cups (with `handles`) and bowls.
fn container(f: &Facets, handles: bool) -> Vec<Part> {
    let axis = container_axis(f);
    let (r, outward) = radial(f, axis);
    let wall = wall_radius(f, &r, &outward);
    let mouth_z = f.hi.z - CONTAINER_MOUTH_BAND * f.height();
    let mut handle: Vec<bool> = (0..f.len())
        .map(|t| {
            handles && wall[slice_of(f, f.centroid[t].z)].is_some_and(|w| r[t] > 1.01 * w + 0.0005)
        })
        .collect();
    // A separate closed handle (its own connected component) is handle as a whole,
    // including the ends buried in the wall, when most of its area is beyond the wall.
    if handles {
        let (component, count) = components(f);
        let mut share = vec![(0.0, 0.0); count];
        for t in 0..f.len() {
            let s = &mut share[component[t]];
            s.1 += f.area[t];
            if handle[t] {
                s.0 += f.area[t];
            }
        }
        for t in 0..f.len() {
            let (beyond, total) = share[component[t]];
            if beyond > 0.5 * total {
                handle[t] = true;
            }
        }
    }
    (0..f.len())
        .map(|t| {
            let c = f.centroid[t];
            if handle[t] {
                Part::Handle
            } else if c.z >= mouth_z && outward[t] <= OUTWARD {
                Part::Mouth
            } else if outward[t] > 0.05 && f.normal[t].z > -0.99 {
                Part::Body
            } else {
                Part::Other
            }
        })
        .collect()
}

/// Connected component of every triangle (triangles sharing a vertex are connected)
/// and the number of components.
fn components(f: &Facets) -> (Vec<usize>, usize) {
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let vertices = f
        .triangles
        .iter()
        .flatten()
        .map(|&v| v as usize + 1)
        .max()
        .unwrap_or(0);
    let mut parent: Vec<usize> = (0..vertices).collect();
    for tri in &f.triangles {
        for k in 1..3 {
            let (a, b) = (
                find(&mut parent, tri[0] as usize),
                find(&mut parent, tri[k] as usize),
            );
            parent[a] = b;
        }
    }
    let mut label = vec![usize::MAX; vertices];
    let mut count = 0;
    let component = f
        .triangles
        .iter()
        .map(|tri| {
            let root = find(&mut parent, tri[0] as usize);
            if label[root] == usize::MAX {
                label[root] = count;
                count += 1;
            }
            label[root]
        })
        .collect();
    (component, count)
}

fn bottle(f: &Facets) -> Vec<Part> {
    let axis = container_axis(f);
    let (r, outward) = radial(f, axis);
    let wall = wall_radius(f, &r, &outward);
    let height = f.height();
    let mouth_z = f.hi.z - BOTTLE_MOUTH_BAND * height;
    let slice_h = height / SLICES as f64;
    let centre = |s: usize| f.lo.z + (s as f64 + 0.5) * slice_h;
    // Neck radius: the highest slice with a wall below the mouth band.
    let neck = (0..SLICES)
        .rev()
        .filter(|&s| centre(s) < mouth_z)
        .find_map(|s| wall[s].map(|w| (s, w)));
    let widest = wall.iter().flatten().copied().fold(0.0, f64::max);
    let (mut shoulder_lo, mut shoulder_hi) = (f.lo.z, f.lo.z);
    if let Some((top_slice, neck_r)) = neck {
        let level = |k: f64| neck_r + k * (widest - neck_r);
        // Heights where the piecewise-linear slice profile, walked downward, first
        // reaches a level.
        let crossing = |k: f64| -> f64 {
            let target = level(k);
            let mut above = (centre(top_slice), neck_r);
            for s in (0..top_slice).rev() {
                let Some(w) = wall[s] else { continue };
                if w >= target {
                    let (z1, w1) = above;
                    let z0 = centre(s);
                    let u = if w > w1 {
                        (target - w1) / (w - w1)
                    } else {
                        0.0
                    };
                    return z1 + (z0 - z1) * u.clamp(0.0, 1.0);
                }
                above = (centre(s), w);
            }
            f.lo.z
        };
        shoulder_hi = crossing(0.1);
        shoulder_lo = crossing(0.97).min(shoulder_hi);
    }
    (0..f.len())
        .map(|t| {
            let c = f.centroid[t];
            let flat_bottom = f.normal[t].z < -0.9 && c.z < f.lo.z + 0.1 * height;
            if c.z >= mouth_z && outward[t] <= OUTWARD {
                Part::Mouth
            } else if flat_bottom {
                Part::Other
            } else if c.z < shoulder_lo {
                Part::Body
            } else if c.z < shoulder_hi {
                Part::Shoulder
            } else {
                Part::Neck
            }
        })
        .collect()
}

fn plate(f: &Facets) -> Vec<Part> {
    let total: f64 = f.area.iter().sum();
    let centre = (0..f.len())
        .map(|t| f.centroid[t] * f.area[t])
        .sum::<DVec3>()
        / total.max(f64::MIN_POSITIVE);
    let dist = |p: DVec3| (p.x - centre.x).hypot(p.y - centre.y);
    // Largest radius from the triangle corners' extent: the centroids of the rim's
    // triangles sit slightly inside it.
    let max_r = f
        .centroid
        .iter()
        .map(|c| dist(*c))
        .fold(0.0, f64::max)
        .max(0.5 * (f.hi.x - f.lo.x).max(f.hi.y - f.lo.y));
    (0..f.len())
        .map(|t| {
            if f.normal[t].z > SUPPORT_MIN_NZ && dist(f.centroid[t]) < SUPPORT_MAX_RADIUS * max_r {
                Part::SupportSurface
            } else {
                Part::Other
            }
        })
        .collect()
}

fn hammer(f: &Facets) -> Vec<Part> {
    let total: f64 = f.area.iter().sum::<f64>().max(f64::MIN_POSITIVE);
    let mean = (0..f.len())
        .map(|t| f.centroid[t] * f.area[t])
        .sum::<DVec3>()
        / total;
    let mut cov = [[0.0f64; 3]; 3];
    for t in 0..f.len() {
        let d = (f.centroid[t] - mean).to_array();
        for (i, row) in cov.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v += f.area[t] * d[i] * d[j];
            }
        }
    }
    let axis = principal_axis(cov);
    let along: Vec<f64> = f.centroid.iter().map(|c| (*c - mean).dot(axis)).collect();
    let off = |c: DVec3| {
        let d = c - mean;
        (d - axis * d.dot(axis)).length()
    };
    let (lo, hi) = along
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let span = (hi - lo).max(f64::MIN_POSITIVE);
    let extent_between = |a: f64, b: f64| {
        (0..f.len())
            .filter(|&t| along[t] >= a && along[t] <= b)
            .map(|t| off(f.centroid[t]))
            .fold(0.0, f64::max)
    };
    let end_lo = extent_between(lo, lo + 0.15 * span);
    let end_hi = extent_between(hi - 0.15 * span, hi);
    // +1: head at the high end of the axis; -1: at the low end.
    let sign = if end_hi >= end_lo { 1.0 } else { -1.0 };
    let head_extent = end_lo.max(end_hi);
    // Handle extent: median distance over the middle slices' maxima.
    let mut middle: Vec<f64> = (0..8)
        .map(|k| {
            let a = lo + span * (0.3 + 0.05 * k as f64);
            extent_between(a, a + 0.05 * span)
        })
        .filter(|e| *e > 0.0)
        .collect();
    middle.sort_by(f64::total_cmp);
    let handle_extent = middle.get(middle.len() / 2).copied().unwrap_or(0.0);
    let threshold = 0.5 * (head_extent + handle_extent);
    // Signed position so that the head is at the high end either way.
    let s: Vec<f64> = along.iter().map(|a| a * sign).collect();
    let mid = 0.5 * (lo + hi) * sign;
    let head_start = (0..f.len())
        .filter(|&t| s[t] > mid && off(f.centroid[t]) > threshold)
        .map(|t| s[t])
        .fold(f64::INFINITY, f64::min);
    // The near face of a head block lies in one plane across the axis, so its
    // triangles' centroids sit at `head_start` too; the tolerance keeps them.
    let tolerance = 1e-6 * span;
    s.iter()
        .map(|&x| {
            if x >= head_start - tolerance {
                Part::Head
            } else {
                Part::Handle
            }
        })
        .collect()
}

/// Unit eigenvector of the largest eigenvalue of a symmetric 3x3 matrix (Jacobi).
// Index loops mirror the textbook rotation formulas, which name rows and columns.
#[allow(clippy::needless_range_loop)]
fn principal_axis(mut a: [[f64; 3]; 3]) -> DVec3 {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let (mut p, mut q, mut big) = (0, 1, 0.0);
        for i in 0..3 {
            for j in i + 1..3 {
                if a[i][j].abs() > big {
                    (p, q, big) = (i, j, a[i][j].abs());
                }
            }
        }
        if big < 1e-18 {
            break;
        }
        let theta = 0.5 * (2.0 * a[p][q]).atan2(a[q][q] - a[p][p]);
        let (s, c) = theta.sin_cos();
        // Rotate rows/columns p and q.
        for k in 0..3 {
            let (akp, akq) = (a[k][p], a[k][q]);
            a[k][p] = c * akp - s * akq;
            a[k][q] = s * akp + c * akq;
        }
        for k in 0..3 {
            let (apk, aqk) = (a[p][k], a[q][k]);
            a[p][k] = c * apk - s * aqk;
            a[q][k] = s * apk + c * aqk;
        }
        for row in &mut v {
            let (vp, vq) = (row[p], row[q]);
            row[p] = c * vp - s * vq;
            row[q] = s * vp + c * vq;
        }
    }
    let k = (0..3)
        .max_by(|&i, &j| a[i][i].total_cmp(&a[j][j]))
        .unwrap_or(0);
    DVec3::new(v[0][k], v[1][k], v[2][k]).normalize_or(DVec3::X)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn principal_axis_of_diagonal_and_rotated() {
        let a = principal_axis([[1.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 2.0]]);
        assert!((a.y.abs() - 1.0).abs() < 1e-9, "{a}");
        // Covariance of points along (1, 1, 0).
        let a = principal_axis([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.1]]);
        assert!(
            (a.x.abs() - 0.5f64.sqrt()).abs() < 1e-6 && a.z.abs() < 1e-6,
            "{a}"
        );
    }
}
