//! The objects of a scene as the simulation sees them: catalogue meshes rebuilt and
//! placed exactly as the generator placed them, with their part labels, geometric
//! queries (nearest part, first part along a ray, containment) and rapier colliders.

use std::sync::Arc;

use glam::{Quat, Vec3};
use rapier3d::parry::query::{PointQuery, Ray, RayCast};
use rapier3d::parry::shape::{CompositeShapeRef, SharedShape, TriMesh, Triangle};
use rapier3d::prelude::{ColliderBuilder, PhysicsWorld, RigidBodyBuilder};

use super::PART_POINT_M;
use crate::data::pairs::{grasp_part, GraspPart};
use crate::data::states::Placement;
use crate::data::{Category, Mesh, Part};
use crate::infer::Pose;
use crate::{Error, Result};

/// The engine's rigid transform (glam quaternion + translation).
pub type EnginePose = rapier3d::math::Pose;

/// From the inference pose type to the engine's.
pub fn to_engine(p: &Pose) -> EnginePose {
    EnginePose::from_parts(p.position, p.orientation)
}

/// From the engine's pose type to the inference one.
pub fn from_engine(p: &EnginePose) -> Pose {
    Pose {
        position: p.translation,
        orientation: p.rotation,
    }
}

/// One placed object: triangles in its body frame (scene frame minus `origin`), so a
/// body at translation `origin` with no rotation stands where the scene put it.
#[derive(Clone)]
pub struct SimObject {
    pub name: String,
    pub category: Category,
    /// Body origin in the scene frame: the centre of the placed mesh's bounds.
    pub origin: Vec3,
    /// Vertices in the body frame.
    pub local: Vec<Vec3>,
    pub triangles: Vec<[u32; 3]>,
    pub parts: Vec<Part>,
    /// Whether the mesh has handle triangles (a cup's grasp part depends on it).
    pub has_handle: bool,
    /// For queries, in the body frame.
    pub shape: Arc<TriMesh>,
    /// Scene-frame bounds of the placed mesh.
    pub min: Vec3,
    pub max: Vec3,
}

impl SimObject {
    /// Places `mesh` with `placement` (`p' = R_z(yaw) (scale p) + t`, as the scenes do).
    pub fn placed(mesh: &Mesh, placement: &Placement) -> Result<SimObject> {
        let world: Vec<Vec3> = mesh
            .positions
            .iter()
            .map(|p| Vec3::from(placement.apply(*p)))
            .collect();
        SimObject::from_world(
            &mesh.name,
            mesh.category,
            world,
            &mesh.triangles,
            &mesh.triangle_parts,
        )
    }

    /// From scene-frame vertices (hand-built worlds in tests use this directly).
    pub fn from_world(
        name: &str,
        category: Category,
        world: Vec<Vec3>,
        triangles: &[[u32; 3]],
        parts: &[Part],
    ) -> Result<SimObject> {
        if world.is_empty() || triangles.is_empty() || parts.len() != triangles.len() {
            return Err(Error::Invalid(format!(
                "simulation object '{name}': {} vertices, {} triangles, {} part labels",
                world.len(),
                triangles.len(),
                parts.len()
            )));
        }
        if !world.iter().all(|v| v.is_finite()) {
            return Err(Error::Invalid(format!(
                "simulation object '{name}' has a non-finite vertex"
            )));
        }
        let (min, max) = world.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), v| (lo.min(*v), hi.max(*v)),
        );
        let origin = 0.5 * (min + max);
        let local: Vec<Vec3> = world.iter().map(|v| *v - origin).collect();
        let shape = TriMesh::new(local.clone(), triangles.to_vec())
            .map_err(|e| Error::Invalid(format!("simulation object '{name}': {e}")))?;
        Ok(SimObject {
            name: name.to_string(),
            category,
            origin,
            local,
            triangles: triangles.to_vec(),
            parts: parts.to_vec(),
            has_handle: parts.contains(&Part::Handle),
            shape: Arc::new(shape),
            min,
            max,
        })
    }

    /// The body pose of the object where the scene put it.
    pub fn rest_pose(&self) -> Pose {
        Pose {
            position: self.origin,
            orientation: Quat::IDENTITY,
        }
    }

    /// Outward normal of triangle `t` in the body frame (winding order).
    pub fn normal(&self, t: usize) -> Vec3 {
        let [a, b, c] = self.triangles[t].map(|i| self.local[i as usize]);
        (b - a).cross(c - a).normalize_or_zero()
    }

    /// The parts a hand may grasp this object by (`data::pairs::grasp_part`).
    pub fn is_graspable(&self, part: Part) -> bool {
        match grasp_part(self.category, self.has_handle) {
            Some(GraspPart::Only(p)) => p == part,
            Some(GraspPart::Whole) => true,
            None => false,
        }
    }

    /// Whether the object is grasped by wrapping the fingers round its body (bottle,
    /// handleless cup, food, case) rather than by pinching a thin part (a handle).
    pub fn wrap_grasped(&self) -> bool {
        matches!(
            grasp_part(self.category, self.has_handle),
            Some(GraspPart::Only(Part::Body)) | Some(GraspPart::Whole)
        )
    }

    /// The narrowest width of the object across body-frame point `p` among four
    /// horizontal axes (0, 45, 90, 135 deg), where fingers closing towards `p` from both
    /// sides of every axis first meet a graspable part short of `p`; `None` when a
    /// closing finger misses the object or meets another part first. A point in a
    /// handleless cup's cavity or inside a bottle's wall is wrapped; a point beside,
    /// above or below the object is not.
    pub fn wrap_width_local(&self, p: Vec3) -> Option<f32> {
        let reach = 2.0 * (self.max - self.min).length() + 0.1;
        let mut narrowest = f32::INFINITY;
        for k in 0..4 {
            let a = k as f32 * std::f32::consts::FRAC_PI_4;
            let axis = Vec3::new(a.cos(), a.sin(), 0.0);
            let mut width = 0.0;
            for d in [axis, -axis] {
                let (t, tri) = self.first_hit_local(p + d * reach, -d, reach)?;
                if !self.is_graspable(self.parts[tri]) {
                    return None;
                }
                width += reach - t;
            }
            narrowest = narrowest.min(width);
        }
        Some(narrowest)
    }

    /// Nearest surface point to body-frame point `p`: distance and the part there.
    pub fn nearest_local(&self, p: Vec3) -> Option<(f32, Part)> {
        let (tri, proj, _) = CompositeShapeRef(self.shape.as_ref())
            .project_local_point_and_get_location(p, f32::MAX, false)?;
        Some(((proj.point - p).length(), self.parts[tri as usize]))
    }

    /// Distance from body-frame `p` to the nearest triangle of `part` (None: the
    /// object has no such triangle).
    pub fn part_distance_local(&self, p: Vec3, part: Part) -> Option<f32> {
        self.triangles
            .iter()
            .zip(&self.parts)
            .filter(|(_, &q)| q == part)
            .map(|(t, _)| {
                let [a, b, c] = t.map(|i| self.local[i as usize]);
                Triangle::new(a, b, c).distance_to_local_point(p, false)
            })
            .min_by(f32::total_cmp)
    }

    /// How many of the scene-frame `points` lie within [`PART_POINT_M`] of a
    /// graspable triangle (the part of [`SimObject::is_graspable`]): how much of that
    /// part a view shows.
    pub fn graspable_points(&self, points: impl IntoIterator<Item = Vec3>) -> usize {
        points
            .into_iter()
            .filter(|&p| {
                self.nearest_local(p - self.origin)
                    .is_some_and(|(d, part)| d <= PART_POINT_M && self.is_graspable(part))
            })
            .count()
    }

    /// First triangle hit along a body-frame ray: distance and triangle index.
    pub fn first_hit_local(&self, origin: Vec3, dir: Vec3, max: f32) -> Option<(f32, usize)> {
        let ray = Ray::new(origin, dir.normalize_or_zero());
        let hit = self.shape.cast_local_ray_and_get_normal(&ray, max, false)?;
        Some((hit.time_of_impact, hit.subshape as usize))
    }

    /// Whether body-frame `p` is inside the closed surface: along two of three generic
    /// directions the first triangle hit faces away from `p` (is seen from inside).
    pub fn inside_local(&self, p: Vec3) -> bool {
        const DIRS: [[f32; 3]; 3] = [
            [0.5731, 0.3127, 0.7574],
            [-0.6211, 0.7011, -0.3502],
            [0.2083, -0.8839, -0.4188],
        ];
        let votes = DIRS
            .iter()
            .filter(|d| {
                let d = Vec3::from(**d);
                self.first_hit_local(p, d, 10.0)
                    .is_some_and(|(_, t)| self.normal(t).dot(d) > 0.0)
            })
            .count();
        votes >= 2
    }

    /// Whether body-frame `p` is held by the object as a container in its upright body
    /// frame: rays along +-x, +-y and -z all meet the object. A point in the cavity of
    /// a cup, a bowl or a hollow bottle is held; a point beside or above it is not.
    pub fn encloses_local(&self, p: Vec3) -> bool {
        let reach = 2.0 * (self.max - self.min).length() + 0.1;
        [Vec3::X, Vec3::NEG_X, Vec3::Y, Vec3::NEG_Y, Vec3::NEG_Z]
            .iter()
            .all(|d| {
                self.shape
                    .cast_local_ray(&Ray::new(p, *d), reach, false)
                    .is_some()
            })
    }

    /// Distance from body-frame `p` to the surface.
    pub fn distance_local(&self, p: Vec3) -> f32 {
        (self.shape.project_local_point(p, false).point - p).length()
    }

    /// The triangles a pouring container is simulated with. Catalogue bottles are solid
    /// below a shallow mouth hole; the hole's floor (up-facing neck triangles) is
    /// dropped so the body is a hollow shell open at the mouth. Other objects: all.
    pub fn container_triangles(&self) -> Vec<[u32; 3]> {
        if self.category != Category::Bottle {
            return self.triangles.clone();
        }
        self.triangles
            .iter()
            .enumerate()
            .filter(|(t, _)| !(self.parts[*t] == Part::Neck && self.normal(*t).z > 0.9))
            .map(|(_, tri)| *tri)
            .collect()
    }

    /// `n` points on the surface, area-weighted, in the body frame; deterministic
    /// for `seed` (for pictures, not for the checks).
    pub fn surface_points(&self, n: usize, seed: u64) -> Vec<Vec3> {
        use rand::{RngExt, SeedableRng};
        let corners = |t: &[u32; 3]| t.map(|i| self.local[i as usize]);
        let mut cumulative = Vec::with_capacity(self.triangles.len());
        let mut total = 0.0f32;
        for t in &self.triangles {
            let [a, b, c] = corners(t);
            total += 0.5 * (b - a).cross(c - a).length();
            cumulative.push(total);
        }
        if total <= 0.0 || !total.is_finite() {
            return Vec::new();
        }
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let pick = rng.random::<f32>() * total;
                let k = cumulative
                    .partition_point(|&c| c < pick)
                    .min(self.triangles.len() - 1);
                let [a, b, c] = corners(&self.triangles[k]);
                let (mut u, mut v) = (rng.random::<f32>(), rng.random::<f32>());
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                a + u * (b - a) + v * (c - a)
            })
            .collect()
    }

    /// A triangle-mesh collider of `triangles` (body frame).
    pub fn trimesh_collider(&self, triangles: Vec<[u32; 3]>) -> Result<ColliderBuilder> {
        ColliderBuilder::trimesh(self.local.clone(), triangles)
            .map_err(|e| Error::Invalid(format!("collider of '{}': {e}", self.name)))
    }

    /// The convex hull collider (for a body released to move freely).
    pub fn hull_collider(&self) -> Result<ColliderBuilder> {
        ColliderBuilder::convex_hull(&self.local).ok_or_else(|| {
            Error::Invalid(format!("'{}' has no convex hull (flat mesh?)", self.name))
        })
    }

    /// Scene-frame bounds of the triangles of `part` (None: no such triangle).
    pub fn part_bounds(&self, part: Part) -> Option<(Vec3, Vec3)> {
        let mut out: Option<(Vec3, Vec3)> = None;
        for (t, tri) in self.triangles.iter().enumerate() {
            if self.parts[t] != part {
                continue;
            }
            for &i in tri {
                let v = self.local[i as usize] + self.origin;
                out = Some(match out {
                    None => (v, v),
                    Some((lo, hi)) => (lo.min(v), hi.max(v)),
                });
            }
        }
        out
    }
}

/// A fixed body with a triangle-mesh collider of the whole object, where the scene
/// placed it; returns the collider handle.
pub fn insert_fixed(
    world: &mut PhysicsWorld,
    object: &SimObject,
    collider: ColliderBuilder,
) -> rapier3d::prelude::ColliderHandle {
    world
        .insert(
            RigidBodyBuilder::fixed().translation(object.origin),
            collider,
        )
        .1
}

/// Shared trimesh shape of an object (for colliders that reuse the query mesh).
pub fn shared_shape(object: &SimObject) -> SharedShape {
    SharedShape(object.shape.clone())
}
