//! Contain success (the few-shot task of Sec. IV-E), checked geometrically with parry:
//! the case at its final pose lies in the open drawer, and the drawer closes with it.
//!
//! Everything is in the open drawer's mesh frame (the catalogue's: +z up, the drawer
//! pulled out along [`DRAWER_OUTWARD`]); the case pose is the case mesh's frame in it.
//! Success needs all three:
//!
//! 1. **Inside**: every case vertex lies in the bounds of the drawer's
//!    `DrawerInterior` triangles (the exposed inner floor and walls) shrunk by
//!    [`CONTAIN_WALL_M`] across, along and at the top; below, the floor itself bounds
//!    it, less [`CONTAIN_TOUCH_M`].
//! 2. **Free**: the case, raised by [`CONTAIN_TOUCH_M`] (a case resting on the floor
//!    touches it), does not intersect the drawer's triangles.
//! 3. **Closes**: the drawer pushed back by the opening distance, the case riding in
//!    it, does not intersect the case. What moves is every closed component of the
//!    mesh with a triangle that is not `Body` (the drawer box, its front and handle:
//!    each has an inner, `Other` or `Handle` face); the all-`Body` components are the
//!    cabinet's panels, which stay.

use glam::{Quat, Vec3};
use rapier3d::parry::query;
use rapier3d::parry::shape::TriMesh;

use super::tasks::{Cause, Verdict};
use super::world::EnginePose;
use crate::data::{Mesh, Part};
use crate::infer::Pose;
use crate::{Error, Result};

/// The direction a catalogue drawer opens, in its mesh frame.
pub const DRAWER_OUTWARD: Vec3 = Vec3::Y;
/// The interior box is shrunk by this across, along and at the top, metres.
pub const CONTAIN_WALL_M: f32 = 0.005;
/// Contact within this counts as resting, not intersecting, metres.
pub const CONTAIN_TOUCH_M: f32 = 0.002;

/// The axis-aligned bounds of the triangles of `part` (None: the mesh has none).
fn part_bounds(mesh: &Mesh, part: Part) -> Option<(Vec3, Vec3)> {
    let mut out: Option<(Vec3, Vec3)> = None;
    for (tri, p) in mesh.triangles.iter().zip(&mesh.triangle_parts) {
        if *p != part {
            continue;
        }
        for &i in tri {
            let v = Vec3::from(mesh.positions[i as usize]);
            out = Some(out.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))));
        }
    }
    out
}

fn trimesh(what: &str, positions: Vec<Vec3>, triangles: Vec<[u32; 3]>) -> Result<TriMesh> {
    TriMesh::new(positions, triangles).map_err(|e| Error::Invalid(format!("{what}: {e}")))
}

/// For each vertex: whether its closed component (vertices joined by triangles) moves
/// when the drawer closes (module docs).
fn moving_vertices(mesh: &Mesh) -> Vec<bool> {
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

/// Judges a case at `case_pose` (its mesh frame in the open drawer's) against the
/// open drawer `drawer_open`, which closes by `opening_m` along [`DRAWER_OUTWARD`]
/// (module docs). `Ok(Err(cause))` is a failure of the task; `Err` a bad input.
pub fn contain(
    drawer_open: &Mesh,
    opening_m: f32,
    case: &Mesh,
    case_pose: &Pose,
) -> Result<Verdict> {
    if !opening_m.is_finite() || opening_m <= 0.0 {
        return Err(Error::Invalid(format!(
            "contain check: the opening distance {opening_m} m must be above 0"
        )));
    }
    let Some((lo, hi)) = part_bounds(drawer_open, Part::DrawerInterior) else {
        return Err(Error::Invalid(format!(
            "contain check: '{}' has no DrawerInterior triangles (a closed drawer, or not a drawer)",
            drawer_open.name
        )));
    };
    let pose = Pose::new(case_pose.position, case_pose.orientation, "case pose")?;
    let placed: Vec<Vec3> = case
        .positions
        .iter()
        .map(|p| pose.transform_point(Vec3::from(*p)))
        .collect();
    let (inner_lo, inner_hi) = (
        Vec3::new(
            lo.x + CONTAIN_WALL_M,
            lo.y + CONTAIN_WALL_M,
            lo.z - CONTAIN_TOUCH_M,
        ),
        hi - Vec3::splat(CONTAIN_WALL_M),
    );
    if let Some(v) = placed
        .iter()
        .find(|v| v.cmplt(inner_lo).any() || v.cmpgt(inner_hi).any())
    {
        return Ok(Err(Cause::new(
            "outside drawer",
            format!(
                "case vertex {:?} is outside the drawer's interior {:?}..{:?} (shrunk by {CONTAIN_WALL_M} m)",
                v.to_array(),
                inner_lo.to_array(),
                inner_hi.to_array()
            ),
        )));
    }

    let drawer_positions: Vec<Vec3> = drawer_open
        .positions
        .iter()
        .map(|p| Vec3::from(*p))
        .collect();
    let case_shape = trimesh(
        &format!("case '{}'", case.name),
        case.positions.iter().map(|p| Vec3::from(*p)).collect(),
        case.triangles.clone(),
    )?;
    let open_shape = trimesh(
        &format!("drawer '{}'", drawer_open.name),
        drawer_positions.clone(),
        drawer_open.triangles.clone(),
    )?;
    let intersects = |drawer: &TriMesh, case_at: Pose| -> Result<bool> {
        let raised = EnginePose::from_parts(
            case_at.position + Vec3::Z * CONTAIN_TOUCH_M,
            case_at.orientation,
        );
        query::intersection_test(&EnginePose::IDENTITY, drawer, &raised, &case_shape)
            .map(|i| i.intersecting)
            .map_err(|_| Error::Invalid("contain check: unsupported shape pair".into()))
    };
    if intersects(&open_shape, pose)? {
        return Ok(Err(Cause::new(
            "intersects drawer",
            format!(
                "the case at {:?} intersects the open drawer's mesh",
                pose.position.to_array()
            ),
        )));
    }

    let back = -DRAWER_OUTWARD * opening_m;
    let moves = moving_vertices(drawer_open);
    let closed: Vec<Vec3> = drawer_positions
        .iter()
        .zip(&moves)
        .map(|(p, m)| if *m { *p + back } else { *p })
        .collect();
    let closed_shape = trimesh(
        &format!("drawer '{}' closed", drawer_open.name),
        closed,
        drawer_open.triangles.clone(),
    )?;
    let riding = Pose {
        position: pose.position + back,
        orientation: pose.orientation,
    };
    if intersects(&closed_shape, riding)? {
        return Ok(Err(Cause::new(
            "blocks closing",
            format!(
                "pushed back by {opening_m} m with the drawer, the case intersects the cabinet"
            ),
        )));
    }
    Ok(Ok(()))
}

/// The case pose (its mesh frame in the drawer's) that puts the point `anchor` of
/// the case (in its mesh frame, e.g. its centroid) at a state pose `position`,
/// turned by `rotation`: how a state of the contain rule, which places the case's
/// centroid, becomes a pose of its mesh.
pub fn case_pose_from_state(position: Vec3, rotation: Quat, anchor: Vec3) -> Pose {
    Pose {
        position: position - rotation * anchor,
        orientation: rotation,
    }
}
