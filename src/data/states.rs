//! State labels: three poses (start, middle, goal) per scene, in the scene frame
//! (metres, gravity-aligned, +z up). The rules are the table in docs/state-labels.md;
//! keep the two in step.
//!
//! Positions come from the instances' full surface samples ([`ObjectGeometry`], the
//! true part centroids and extents), placed by each object's augmentation; the network
//! only sees the visible points, so the training offsets (state minus the visible
//! anchor-part centroid, see `scene`) carry the partial-view bias.

use glam::{Mat3, Quat, Vec3};

use super::config::PourApproach;
use super::pairs::{grasp_part, AddedClass, GraspPart, PairType};
use super::{Category, Function, LabelledCloud, Part};
use crate::{Error, Result};

/// Pour: tilt of the activated container in the middle state, degrees.
pub const POUR_MIDDLE_TILT_DEG: f32 = 45.0;
/// Pour: tilt in the goal state (pouring), degrees.
pub const POUR_GOAL_TILT_DEG: f32 = 100.0;
/// Pour: middle state height of the activated mouth above the associated mouth, metres.
pub const POUR_MIDDLE_HEIGHT_M: f32 = 0.10;
/// Pour: goal state height of the activated mouth above the associated mouth, metres.
pub const POUR_GOAL_HEIGHT_M: f32 = 0.05;
/// Pour: side clearance beyond the associated mouth radius in the middle state, metres.
pub const POUR_MIDDLE_CLEARANCE_M: f32 = 0.05;
/// Pound and support: height of the middle state above the goal state, metres.
pub const LIFT_HEIGHT_M: f32 = 0.15;

/// Centroid, bounds and mean horizontal radius of a set of points (object frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartStats {
    pub centroid: [f32; 3],
    pub min: [f32; 3],
    pub max: [f32; 3],
    /// Mean distance of the points from the centroid in the xy plane.
    pub mean_radius: f32,
    pub count: usize,
}

impl PartStats {
    fn from_points<'a>(points: impl Iterator<Item = &'a [f32; 3]> + Clone) -> Option<PartStats> {
        let mut sum = glam::DVec3::ZERO;
        let mut min = Vec3::splat(f32::INFINITY);
        let mut max = Vec3::splat(f32::NEG_INFINITY);
        let mut count = 0usize;
        for p in points.clone() {
            let v = Vec3::from(*p);
            sum += v.as_dvec3();
            min = min.min(v);
            max = max.max(v);
            count += 1;
        }
        if count == 0 {
            return None;
        }
        let c = (sum / count as f64).as_vec3();
        let radius: f64 = points
            .map(|p| f64::from((Vec3::from(*p) - c).truncate().length()))
            .sum::<f64>()
            / count as f64;
        Some(PartStats {
            centroid: c.to_array(),
            min: min.to_array(),
            max: max.to_array(),
            mean_radius: radius as f32,
            count,
        })
    }
}

/// What the state rules need to know of an instance, from its full surface sample.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectGeometry {
    pub whole: PartStats,
    /// Indexed by `Part as usize`; `None` where the instance has no such part.
    pub parts: [Option<PartStats>; Part::ALL.len()],
}

impl ObjectGeometry {
    pub fn from_cloud(cloud: &LabelledCloud) -> Result<ObjectGeometry> {
        if cloud.points.len() != cloud.parts.len() {
            return Err(Error::Invalid(format!(
                "cloud has {} points but {} part labels",
                cloud.points.len(),
                cloud.parts.len()
            )));
        }
        if let Some(i) = cloud
            .points
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(Error::Invalid(format!(
                "cloud point {i} is not finite: {:?}",
                cloud.points[i]
            )));
        }
        let whole = PartStats::from_points(cloud.points.iter())
            .ok_or_else(|| Error::Invalid("cloud has no points".into()))?;
        let parts = Part::ALL.map(|part| {
            PartStats::from_points(
                cloud
                    .points
                    .iter()
                    .zip(&cloud.parts)
                    .filter(move |(_, p)| **p == part)
                    .map(|(q, _)| q),
            )
        });
        Ok(ObjectGeometry { whole, parts })
    }

    pub fn part(&self, part: Part) -> Option<&PartStats> {
        self.parts[part as usize].as_ref()
    }
}

/// Uniform scale about the object origin, a yaw about the vertical axis through it,
/// then a translation: `p' = R_z(yaw) (scale * p) + t`.
///
/// Only a yaw, so the part statistics the state rules use stay exact: heights and
/// z extents are unchanged, centroids rotate, and horizontal radii are invariant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    pub scale: f32,
    /// Radians, counter-clockwise seen from above.
    pub yaw: f32,
    pub translation: [f32; 3],
}

impl Placement {
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let scaled = Vec3::from(p) * self.scale;
        let turned = if self.yaw == 0.0 {
            scaled
        } else {
            Quat::from_rotation_z(self.yaw) * scaled
        };
        (turned + Vec3::from(self.translation)).to_array()
    }
    fn point(&self, p: [f32; 3]) -> Vec3 {
        Vec3::from(self.apply(p))
    }
}

/// An object of a scene, as the state rules see it.
pub struct PlacedObject<'a> {
    pub category: super::Category,
    pub has_handle: bool,
    pub geometry: &'a ObjectGeometry,
    pub placement: Placement,
}

impl PlacedObject<'_> {
    fn part(&self, part: Part, what: &str) -> Result<&PartStats> {
        self.geometry.part(part).ok_or_else(|| {
            Error::Invalid(format!(
                "{} has no {} part, needed for {what}",
                self.category,
                part.name()
            ))
        })
    }
    fn centroid(&self, stats: &PartStats) -> Vec3 {
        self.placement.point(stats.centroid)
    }
    fn top(&self) -> f32 {
        self.placement.point(self.geometry.whole.max).z
    }
    /// Height of the whole-object centroid above the object's lowest point, after scaling.
    fn centroid_height(&self) -> f32 {
        (self.geometry.whole.centroid[2] - self.geometry.whole.min[2]) * self.placement.scale
    }
}

/// `[x, y, z, qx, qy, qz, qw]` with a unit quaternion, `w >= 0`.
pub fn pose(position: Vec3, rotation: Quat) -> [f32; 7] {
    let mut q = rotation.normalize();
    if q.w < 0.0 {
        q = -q;
    }
    [position.x, position.y, position.z, q.x, q.y, q.z, q.w]
}

/// `hand_palm_link` orientation for a horizontal approach along `approach`: +z along the
/// approach, +x pointing down (-z of the scene), +y = z cross x (horizontal).
pub fn grasp_orientation(approach: Vec3) -> Quat {
    let z = approach.normalize();
    let x = Vec3::NEG_Z;
    let y = z.cross(x);
    Quat::from_mat3(&Mat3::from_cols(x, y, z))
}

/// The three state poses of a scene (zeros for no function); see docs/state-labels.md.
///
/// `objects[0]` is the activated object, `objects[1]` the associated one (absent for
/// grasp scenes).
pub fn state_poses(
    pair: &PairType,
    objects: &[PlacedObject<'_>],
    pour_approach: PourApproach,
) -> Result<[[f32; 7]; 3]> {
    let need = if pair.associated.is_some() { 2 } else { 1 };
    if objects.len() != need {
        return Err(Error::Invalid(format!(
            "{}: {} objects given, the pair type has {need}",
            pair.name(),
            objects.len()
        )));
    }
    let up = Quat::IDENTITY;
    if pair.class == Some(AddedClass::Contain) {
        return contain_poses(&objects[0], &objects[1]);
    }
    Ok(match pair.function {
        Function::NoFunction => [[0.0; 7]; 3],
        Function::Grasp => {
            let o = &objects[0];
            let stats = match grasp_part(o.category, o.has_handle) {
                Some(GraspPart::Only(part)) => o.part(part, "the grasp state")?,
                Some(GraspPart::Whole) => &o.geometry.whole,
                None => {
                    return Err(Error::Invalid(format!(
                        "{} is not a grasp object",
                        o.category
                    )))
                }
            };
            let c = o.centroid(stats);
            // Approach horizontally from the scene origin's side; +x if the object
            // stands exactly above or below the origin. A cup's handle is approached
            // from outside it towards the cup's axis (the mouth's centroid is on it):
            // from the far side the hand would pass through the cup.
            let flat = match (o.category, o.has_handle) {
                (Category::Cup, true) => {
                    let axis = o.centroid(o.part(Part::Mouth, "the grasp state")?);
                    Vec3::new(axis.x - c.x, axis.y - c.y, 0.0)
                }
                _ => Vec3::new(c.x, c.y, 0.0),
            };
            let approach = if flat.length() > 1e-6 { flat } else { Vec3::X };
            let p = pose(c, grasp_orientation(approach));
            [p; 3]
        }
        Function::Pour => {
            let (a, b) = (&objects[0], &objects[1]);
            let mouth_a = a.centroid(a.part(Part::Mouth, "the pour start state")?);
            let mouth_b_stats = b.part(Part::Mouth, "the pour middle and goal states")?;
            let mouth_b = b.centroid(mouth_b_stats);
            let radius_b = mouth_b_stats.mean_radius * b.placement.scale;
            // The horizontal unit direction the pour goes towards: the activated
            // object comes from -dir and tilts its mouth towards +dir.
            let dir = match pour_approach {
                // +x: the associated object is on the +x side ("from the left"),
                // -x otherwise.
                PourApproach::XSides => {
                    if mouth_b.x >= mouth_a.x {
                        Vec3::X
                    } else {
                        Vec3::NEG_X
                    }
                }
                PourApproach::Facing => {
                    let d = (mouth_b - mouth_a).truncate();
                    if d.length() > 1e-6 {
                        d.normalize().extend(0.0)
                    } else {
                        Vec3::X
                    }
                }
            };
            // Turning +z towards +dir: a rotation about z x dir (about +y for +x).
            let tilt = |deg: f32| Quat::from_axis_angle(Vec3::Z.cross(dir), deg.to_radians());
            let middle = mouth_b - dir * (radius_b + POUR_MIDDLE_CLEARANCE_M)
                + Vec3::Z * POUR_MIDDLE_HEIGHT_M;
            let goal = mouth_b - dir * (0.5 * radius_b) + Vec3::Z * POUR_GOAL_HEIGHT_M;
            [
                pose(mouth_a, up),
                pose(middle, tilt(POUR_MIDDLE_TILT_DEG)),
                pose(goal, tilt(POUR_GOAL_TILT_DEG)),
            ]
        }
        Function::Pound => {
            let (hammer, b) = (&objects[0], &objects[1]);
            let head_stats = hammer.part(Part::Head, "the pound states")?;
            let head = hammer.centroid(head_stats);
            let head_half = 0.5 * (head_stats.max[2] - head_stats.min[2]) * hammer.placement.scale;
            let mut target = b.centroid(&b.geometry.whole);
            if b.category == Category::Bowl {
                // A bowl is struck on its rim on the handle's side: over its middle
                // the head sinks into the cavity and the handle meets the rim first.
                let handle = hammer.centroid(hammer.part(Part::Handle, "the pound states")?);
                let side = (handle - head).truncate();
                if side.length() > 1e-6 {
                    let rim =
                        b.part(Part::Mouth, "the pound states")?.mean_radius * b.placement.scale;
                    target += (side.normalize() * rim).extend(0.0);
                }
            }
            let goal = Vec3::new(target.x, target.y, b.top() + head_half);
            [
                pose(head, up),
                pose(goal + Vec3::Z * LIFT_HEIGHT_M, up),
                pose(goal, up),
            ]
        }
        Function::Support => {
            let (plate, b) = (&objects[0], &objects[1]);
            let surface = plate.centroid(plate.part(Part::SupportSurface, "the support states")?);
            let start = b.centroid(&b.geometry.whole);
            let goal = Vec3::new(surface.x, surface.y, surface.z + b.centroid_height());
            [
                pose(start, up),
                pose(goal + Vec3::Z * LIFT_HEIGHT_M, up),
                pose(goal, up),
            ]
        }
    })
}

/// Contain (support's pattern, docs/state-labels.md): S1 the case's centroid at its
/// place, S3 the case lying on the floor of the drawer's exposed interior (the
/// centre of the `DrawerInterior` box across and along, the case's centroid height
/// above its lowest interior point), S2 above S3 by [`LIFT_HEIGHT_M`]. S2 and S3 turn
/// the case about the vertical, the smaller way, so that its long axis (object x)
/// lies along the drawer's width (object x), where the exposed interior is longest.
fn contain_poses(drawer: &PlacedObject<'_>, case: &PlacedObject<'_>) -> Result<[[f32; 7]; 3]> {
    let interior = drawer.part(Part::DrawerInterior, "the contain states")?;
    let centre = Vec3::from(interior.min).lerp(Vec3::from(interior.max), 0.5);
    let floor = drawer
        .placement
        .point([centre.x, centre.y, interior.min[2]]);
    let start = case.centroid(&case.geometry.whole);
    let goal = floor + Vec3::Z * case.centroid_height();
    let turn = along_width(drawer.placement.yaw - case.placement.yaw);
    Ok([
        pose(start, Quat::IDENTITY),
        pose(goal + Vec3::Z * LIFT_HEIGHT_M, turn),
        pose(goal, turn),
    ])
}

/// The yaw by `angle` (radians) modulo a half turn, in (-90, 90] degrees: an
/// elongated object lies along a line either way round.
pub fn along_width(angle: f32) -> Quat {
    use std::f32::consts::{FRAC_PI_2, PI};
    let mut a = angle.rem_euclid(PI);
    if a > FRAC_PI_2 {
        a -= PI;
    }
    Quat::from_rotation_z(a)
}
