//! Drawer geometry shared by the generator, the contain chain and its trials: the
//! closed twin of an open catalogue drawer in the open mesh's frame, and the box an
//! opening exposes ([`open_drawer_box`], the crop of the chain's step 3 and of the
//! generator's `augmentation.crop_open_drawer`).

use glam::Vec3;

use super::{LabelledCloud, Mesh, Part};
use crate::io::crop::CropBox;
use crate::{Error, Result};

/// The crop starts this far in front of the cabinet's front face (drops the face).
pub const FRONT_SKIP_M: f32 = 0.01;
/// Margin of the crop beyond the pulled-out handle, across and vertically, metres.
pub const CROP_MARGIN_M: f32 = 0.03;
/// Points closer than this to the handle are left out of the front-face estimate.
pub const HANDLE_RADIUS_M: f32 = 0.06;
/// The front face is this quantile of the points along the outward axis (robust to
/// stray points in front).
pub const FRONT_QUANTILE: f32 = 0.98;

/// The unit horizontal part of `v` (`None` if it has none).
pub fn horizontal_unit(v: Vec3) -> Option<Vec3> {
    let h = Vec3::new(v.x, v.y, 0.0);
    (h.is_finite() && h.length() > 1e-6).then(|| h.normalize())
}

/// The box the opening exposes, in the closed cloud's gravity-aligned frame: along
/// `direction` from just in front of the cabinet's front face (the
/// [`FRONT_QUANTILE`] of the points along the axis, leaving out those near the
/// handle) to the pulled-out handle plus [`CROP_MARGIN_M`]; across and vertically the
/// closed cloud's extent plus the margin; turned by the axis's yaw.
pub fn open_drawer_box(
    closed: &[[f32; 3]],
    handle: Vec3,
    direction: Vec3,
    distance_m: f32,
) -> Result<CropBox> {
    let u = horizontal_unit(direction)
        .ok_or_else(|| Error::Invalid("crop: the pull direction is not horizontal".into()))?;
    let v = Vec3::Z.cross(u);
    let pts: Vec<Vec3> = closed.iter().map(|p| Vec3::from(*p)).collect();
    if pts.is_empty() {
        return Err(Error::Invalid(
            "crop: the closed drawer's cloud is empty".into(),
        ));
    }
    let far: Vec<f32> = pts
        .iter()
        .filter(|p| p.distance(handle) > HANDLE_RADIUS_M)
        .map(|p| p.dot(u))
        .collect();
    let mut along = if far.is_empty() {
        pts.iter().map(|p| p.dot(u)).collect()
    } else {
        far
    };
    along.sort_by(f32::total_cmp);
    let k = ((along.len() - 1) as f32 * FRONT_QUANTILE).round() as usize;
    let front = along[k.min(along.len() - 1)];
    let start = front + FRONT_SKIP_M;
    let end = handle.dot(u).max(front) + distance_m + CROP_MARGIN_M;
    let span = |f: &dyn Fn(&Vec3) -> f32| {
        pts.iter()
            .map(f)
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), x| {
                (lo.min(x), hi.max(x))
            })
    };
    let (v_lo, v_hi) = span(&|p| p.dot(v));
    let (z_lo, z_hi) = span(&|p| p.z);
    let (v_lo, v_hi) = (v_lo - CROP_MARGIN_M, v_hi + CROP_MARGIN_M);
    let (z_lo, z_hi) = (z_lo - CROP_MARGIN_M, z_hi + CROP_MARGIN_M);
    let centre =
        u * (0.5 * (start + end)) + v * (0.5 * (v_lo + v_hi)) + Vec3::Z * (0.5 * (z_lo + z_hi));
    let b = CropBox {
        centre: centre.to_array(),
        size: [end - start, v_hi - v_lo, z_hi - z_lo],
        yaw_deg: u.y.atan2(u.x).to_degrees(),
    };
    b.validate()
        .map_err(|e| Error::Invalid(format!("crop box of the open drawer: {e}")))?;
    Ok(b)
}

/// For each vertex: whether its closed component (vertices joined by triangles) moves
/// when the drawer closes: a component with a triangle that is not `Body` (the drawer
/// box, its front and handle); the all-`Body` components are the cabinet's panels.
pub fn moving_vertices(mesh: &Mesh) -> Vec<bool> {
    let n = mesh.positions.len();
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for tri in &mesh.triangles {
        let a = root(&mut parent, tri[0] as usize);
        for &v in &tri[1..] {
            let b = root(&mut parent, v as usize);
            parent[b] = a;
        }
    }
    let mut moves = vec![false; n];
    for (tri, part) in mesh.triangles.iter().zip(&mesh.triangle_parts) {
        if *part != Part::Body {
            let r = root(&mut parent, tri[0] as usize);
            moves[r] = true;
        }
    }
    (0..n).map(|i| moves[root(&mut parent, i)]).collect()
}

/// The closed twin of an open catalogue drawer, moved into the open mesh's frame: the
/// cabinet panels (the all-`Body` components, which do not move when it opens) of
/// both coincide. Both meshes are centred on their own surface centroid, which the
/// pulled-out drawer shifts.
pub fn closed_in_open_frame(open: &Mesh, closed: &Mesh) -> Result<Mesh> {
    let bounds = |mesh: &Mesh| {
        let moves = moving_vertices(mesh);
        mesh.positions
            .iter()
            .zip(&moves)
            .filter(|(_, m)| !**m)
            .map(|(p, _)| Vec3::from(*p))
            .fold(None, |acc: Option<(Vec3, Vec3)>, v| {
                Some(acc.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))))
            })
    };
    let (Some((open_lo, open_hi)), Some((closed_lo, closed_hi))) = (bounds(open), bounds(closed))
    else {
        return Err(Error::Invalid(format!(
            "'{}' / '{}': no cabinet panels (all-Body components) to align the two drawer states by",
            open.name, closed.name
        )));
    };
    let offset = open_lo - closed_lo;
    if (open_hi - closed_hi - offset).abs().max_element() > 1e-4 {
        return Err(Error::Invalid(format!(
            "'{}' and '{}': the cabinet panels differ ({:?}..{:?} vs {:?}..{:?}); not two states of one drawer",
            open.name,
            closed.name,
            open_lo.to_array(),
            open_hi.to_array(),
            closed_lo.to_array(),
            closed_hi.to_array()
        )));
    }
    Ok(Mesh {
        positions: closed
            .positions
            .iter()
            .map(|p| (Vec3::from(*p) + offset).to_array())
            .collect(),
        ..closed.clone()
    })
}

/// What the generator needs to crop an open drawer's views as the contain chain
/// crops its scan (`augmentation.crop_open_drawer`), in the open mesh's frame: per
/// view the closed twin's points seen from that view's camera (the chain's closed
/// scan), the centroid of the closed twin's handle and the opening, unscaled. The
/// outward axis is the catalogue's +y.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenDrawerCrop {
    pub closed_views: Vec<Vec<[f32; 3]>>,
    pub handle: [f32; 3],
    pub opening_m: f32,
}

impl OpenDrawerCrop {
    /// From the closed twin's views (one per open view, same cameras) and its full
    /// surface sample (for the handle). Errors: no views, an empty view, or no
    /// handle points.
    pub fn new(
        name: &str,
        closed_views: &[LabelledCloud],
        closed_full: &LabelledCloud,
        opening_m: f32,
    ) -> Result<OpenDrawerCrop> {
        if closed_views.is_empty() || closed_views.iter().any(|v| v.is_empty()) {
            return Err(Error::Invalid(format!(
                "open drawer '{name}': its closed twin has an empty view from one of its cameras, so the crop box has no closed scan to start from"
            )));
        }
        let handle: Vec<Vec3> = closed_full
            .points
            .iter()
            .zip(&closed_full.parts)
            .filter(|(_, p)| **p == Part::Handle)
            .map(|(q, _)| Vec3::from(*q))
            .collect();
        if handle.is_empty() {
            return Err(Error::Invalid(format!(
                "open drawer '{name}': its closed twin's surface sample has no Handle points, so the crop box has no handle"
            )));
        }
        Ok(OpenDrawerCrop {
            closed_views: closed_views.iter().map(|v| v.points.clone()).collect(),
            handle: (handle.iter().sum::<Vec3>() / handle.len() as f32).to_array(),
            opening_m,
        })
    }
}
