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
//!
//! The trials of `mechknow success --task contain` ([`super::trials`]) execute a plan
//! with [`carry_into_drawer`]: the case is carried rigidly along the hand path, must
//! not pass through the drawer on the way, and is judged by [`contain`] where the path
//! ends. The path passes above the cabinet ([`transit`]): the case rises straight up
//! (first moving out from under the cabinet, if it stands over it), moves across
//! over the middle state and descends. The network's plan is the `mechknow chain contain` sequence
//! ([`crate::infer::chain`]) on clouds rebuilt from the scene ([`ChainClouds`],
//! [`chain_plan`]).

use std::collections::HashMap;

use glam::{Quat, Vec3};
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use rapier3d::parry::query;
use rapier3d::parry::shape::TriMesh;

use super::tasks::{check_grasp, Cause, HandPath, Recording, Snapshot, Verdict};
use super::world::{to_engine, EnginePose, SimObject};
use crate::data::config::GenerateConfig;
pub use crate::data::drawer::closed_in_open_frame;
use crate::data::drawer::moving_vertices;
use crate::data::generate::{catalogue_seeds, InstanceRef, Source};
use crate::data::resample::is_pad;
use crate::data::scene::noisy_placed_points;
use crate::data::shard::ObjectSource;
use crate::data::states::Placement;
use crate::data::{catalogue, surface, views, Category, Function, LabelledCloud, Mesh, Part};
use crate::gpu::Gpu;
use crate::infer::chain::{self, ChainError, ChainOptions, HandleFit};
use crate::infer::fusion::ObjectRole;
use crate::infer::input::ObjectCloud;
use crate::infer::run::{InferOptions, Inference};
use crate::infer::Pose;
use crate::{Error, Result};

/// The direction a catalogue drawer opens, in its mesh frame.
pub const DRAWER_OUTWARD: Vec3 = Vec3::Y;
/// The interior box is shrunk by this across, along and at the top, metres.
pub const CONTAIN_WALL_M: f32 = 0.005;
/// Contact within this counts as resting, not intersecting, metres.
pub const CONTAIN_TOUCH_M: f32 = 0.002;
/// The carried case is checked against the drawer every this many metres of its path.
pub const CARRY_CHECK_M: f32 = 0.01;
/// The chain's pull axis may be this far from the drawer's true outward axis, degrees
/// (further, the hand pulls the handle against the drawer's runners).
pub const PULL_AXIS_TOLERANCE_DEG: f32 = 20.0;
/// The carried case clears the drawer's cloud by this on its way past the cabinet,
/// metres (over its top, and beside it when rising).
pub const TRANSIT_CLEARANCE_M: f32 = 0.05;
/// The case moves at most this far sideways to find a free column to rise in, metres.
pub const TRANSIT_SIDESTEP_MAX_M: f32 = 2.0;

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

/// How the contain carry passes the drawer's cabinet ([`transit`]): the case moves
/// horizontally at its start height to `rise_from` (its start, unless the cabinet
/// stands over it), rises straight up to `height`, moves across at that height to
/// above the middle state and descends to it. Both for the case's state point, scene
/// frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transit {
    pub rise_from: Vec3,
    pub height: f32,
}

/// The carry's way past the cabinet, as a planner would take it from the scene's
/// clouds (`points`, `[x, y, z, activated]`: the open drawer activated, the case
/// associated) and the case's start state `start` (module docs):
///
/// - **height**: the drawer's highest point (its cabinet's top), plus
///   [`TRANSIT_CLEARANCE_M`], plus the case's reach from `start` (its farthest point,
///   so that a turn on the way clears the top too);
/// - **rise_from**: the straight rise needs a free column: no drawer point above the
///   case's lowest point within its horizontal reach plus the clearance. When the
///   cabinet stands over the case, the case first moves away from the drawer's
///   centroid (horizontally, in [`CARRY_CHECK_M`] steps, at most
///   [`TRANSIT_SIDESTEP_MAX_M`]) to the first free column.
///
/// `None` when either object has no point.
pub fn transit(points: &[f32], start: Vec3) -> Option<Transit> {
    let (mut drawer, mut case) = (Vec::new(), Vec::new());
    for p in points.chunks_exact(4).filter(|p| !is_pad(p)) {
        let q = Vec3::new(p[0], p[1], p[2]);
        if p[3] > 0.5 {
            drawer.push(q);
        } else {
            case.push(q);
        }
    }
    if drawer.is_empty() || case.is_empty() {
        return None;
    }
    let flat = |v: Vec3| Vec3::new(v.x, v.y, 0.0);
    let top = drawer.iter().map(|q| q.z).fold(f32::NEG_INFINITY, f32::max);
    let reach = case.iter().map(|q| q.distance(start)).fold(0.0, f32::max);
    let radius = case
        .iter()
        .map(|q| flat(*q - start).length())
        .fold(0.0, f32::max);
    let bottom = case.iter().map(|q| q.z).fold(f32::INFINITY, f32::min);
    // The drawer's points the case would meet rising from a column at `at`.
    let over: Vec<Vec3> = drawer
        .iter()
        .filter(|q| q.z > bottom)
        .map(|q| flat(*q))
        .collect();
    let free = |at: Vec3| {
        over.iter()
            .all(|q| q.distance(flat(at)) >= radius + TRANSIT_CLEARANCE_M)
    };
    let centroid = drawer.iter().sum::<Vec3>() / drawer.len() as f32;
    let away = flat(start - centroid).try_normalize().unwrap_or(Vec3::X);
    let steps = (TRANSIT_SIDESTEP_MAX_M / CARRY_CHECK_M).ceil() as usize;
    let rise_from = (0..=steps)
        .map(|k| start + away * (k as f32 * CARRY_CHECK_M))
        .find(|at| free(*at))
        .unwrap_or(start);
    Some(Transit {
        rise_from,
        height: top + TRANSIT_CLEARANCE_M + reach,
    })
}

/// The pose in the scene of the frame a placement puts a (scaled) mesh in: the mesh's
/// points times the scale are coordinates in it.
fn placement_frame(placement: &Placement) -> Pose {
    Pose {
        position: Vec3::from(placement.translation),
        orientation: Quat::from_rotation_z(placement.yaw),
    }
}

/// A placed object's triangles with the given vertices (for [`contain`]).
fn mesh_of(object: &SimObject, positions: Vec<[f32; 3]>) -> Mesh {
    Mesh {
        name: object.name.clone(),
        category: object.category,
        positions,
        triangles: object.triangles.clone(),
        triangle_parts: object.parts.clone(),
    }
}

/// The contain execution: the case (`case`, held rigidly from the path's start) is
/// carried along `path` ([`HandPath::carried`]) and released at its end; the open
/// drawer `drawer` stays where the scene placed it (`placement`, pulled out by
/// `opening_m` as placed). Every [`CARRY_CHECK_M`] of the path the case must not
/// intersect the drawer (its resting contact of [`CONTAIN_TOUCH_M`] allowed), and at
/// the end [`contain`] judges it in the drawer's frame. With `record`, the start,
/// middle and end of the carry are kept.
pub fn carry_into_drawer(
    case: &SimObject,
    drawer: &SimObject,
    placement: &Placement,
    opening_m: f32,
    path: &HandPath,
    record: Option<&mut Recording>,
) -> Verdict {
    let rest = case.rest_pose();
    let duration = path.duration();
    if let Some(r) = record {
        for t in [0.0, 0.5 * duration, duration] {
            r.snapshots.push(Snapshot {
                time_s: t,
                moving: path.carried(t, &rest),
                particles: Vec::new(),
            });
        }
    }
    // On the way: the carry moves at most CARRY_SPEED_M_S, so samples this far apart in
    // time are at most CARRY_CHECK_M apart along the path.
    let step_s = CARRY_CHECK_M / super::CARRY_SPEED_M_S;
    let samples = (duration / step_s).ceil().max(1.0) as usize;
    let drawer_at = to_engine(&drawer.rest_pose());
    for i in 0..samples {
        let t = duration * i as f32 / samples as f32;
        let mut at = path.carried(t, &rest);
        at.position.z += CONTAIN_TOUCH_M;
        let hit = query::intersection_test(
            &drawer_at,
            drawer.shape.as_ref(),
            &to_engine(&at),
            case.shape.as_ref(),
        )
        .map(|i| i.intersecting)
        .map_err(|_| Cause::new("world", "contain check: unsupported shape pair"))?;
        if hit {
            let to_drawer = placement_frame(placement).inverse();
            let centre = at.transform_point(Vec3::ZERO) - Vec3::Z * CONTAIN_TOUCH_M;
            return Err(Cause::new(
                "hits the drawer on the way",
                format!(
                    "carried to {:?} ({:.0}% of the path; {:?} in the drawer's frame) the case intersects the open drawer",
                    centre.to_array(),
                    100.0 * i as f32 / samples as f32,
                    to_drawer.transform_point(centre).to_array()
                ),
            ));
        }
    }
    released_in_drawer(
        case,
        drawer,
        placement,
        opening_m,
        &path.carried(duration, &rest),
    )
}

/// [`contain`] for placed objects: the case released with its body at `end` (scene
/// frame), judged in the frame of the open drawer's mesh as `placement` placed it
/// (scaled, so `opening_m` is as placed).
pub fn released_in_drawer(
    case: &SimObject,
    drawer: &SimObject,
    placement: &Placement,
    opening_m: f32,
    end: &Pose,
) -> Verdict {
    let to_drawer = placement_frame(placement).inverse();
    let drawer_mesh = mesh_of(
        drawer,
        drawer
            .local
            .iter()
            .map(|v| to_drawer.transform_point(*v + drawer.origin).to_array())
            .collect(),
    );
    let case_mesh = mesh_of(case, case.local.iter().map(|v| v.to_array()).collect());
    contain(&drawer_mesh, opening_m, &case_mesh, &(to_drawer * *end))
        .map_err(|e| Cause::new("world", e.to_string()))?
}

/// The clouds the contain chain sees in a rebuilt scene: the closed twin of the
/// scene's open drawer, seen from the camera of the open drawer's view (the robot scans
/// the closed drawer from where it scans the open one), placed where the scene placed
/// the open drawer, with the scene's sensor noise. Meshes and views are cached per
/// drawer instance and view.
pub struct ChainClouds {
    config: GenerateConfig,
    /// Per drawer index: the closed twin in the open mesh's frame.
    closed: HashMap<u32, Mesh>,
    /// Per (drawer index, view): the closed twin's visible points in that frame.
    views: HashMap<(u32, u32), LabelledCloud>,
    /// Per (category, index, open, view): a scene object's own view, uncropped.
    scans: HashMap<(Category, u32, bool, u32), LabelledCloud>,
}

impl ChainClouds {
    pub fn new(config: GenerateConfig) -> ChainClouds {
        ChainClouds {
            config,
            closed: HashMap::new(),
            views: HashMap::new(),
            scans: HashMap::new(),
        }
    }

    /// The closed twin of catalogue drawer `index` in its open mesh's frame.
    pub fn closed_mesh(&mut self, index: u32) -> Result<&Mesh> {
        if !self.closed.contains_key(&index) {
            let seed = self.config.seed;
            let open = catalogue::open_instance(Category::Drawer, index as usize, seed)?;
            let closed = catalogue::instance(Category::Drawer, index as usize, seed)?;
            self.closed
                .insert(index, closed_in_open_frame(&open, &closed)?);
        }
        Ok(&self.closed[&index])
    }

    /// Whether the dataset's open drawers are cropped (`augmentation.crop_open_drawer`),
    /// so that the scene's drawer points are not the robot's scan of it.
    pub fn scenes_cropped(&self) -> bool {
        self.config.augmentation.crop_open_drawer
    }

    /// The view a scene object was drawn from, rebuilt whole as the generator rendered
    /// it (before any crop) and placed with fresh sensor noise drawn by `seed`: the
    /// robot's scan of it. `open` rebuilds a drawer open. Catalogue objects only.
    pub fn scan_cloud(
        &mut self,
        gpu: &Gpu,
        object: &ObjectSource,
        open: bool,
        seed: u64,
    ) -> Result<Vec<[f32; 3]>> {
        let key = (object.category, object.index, open, object.view);
        if !self.scans.contains_key(&key) {
            if object.kind != crate::data::shard::SourceKind::Catalogue {
                return Err(Error::Invalid(format!(
                    "{} {}: only catalogue objects can be rescanned for contain trials on cropped scenes",
                    object.category, object.index
                )));
            }
            let instance = InstanceRef {
                category: object.category,
                source: Source::Catalogue,
                index: object.index as usize,
                upside_down: false,
                open,
            };
            let mesh = if open {
                catalogue::open_instance(object.category, instance.index, self.config.seed)?
            } else {
                catalogue::instance(object.category, instance.index, self.config.seed)?
            };
            let (surface_seed, views_seed) = catalogue_seeds(self.config.seed, &instance);
            let view = self
                .view_of(gpu, &mesh, (surface_seed, views_seed), object.view)
                .map_err(|e| Error::Invalid(format!("{instance}: {e}")))?;
            self.scans.insert(key, view);
        }
        Ok(self.placed(&self.scans[&key], &object.placement, seed))
    }

    /// View `view` of `mesh` as the generator renders it: the surface sample and
    /// the cameras drawn from `seeds` (surface, views).
    fn view_of(
        &self,
        gpu: &Gpu,
        mesh: &Mesh,
        (surface_seed, views_seed): (u64, u64),
        view: u32,
    ) -> Result<LabelledCloud> {
        let cloud = surface::sample_surface(mesh, self.config.samples_per_instance, surface_seed)?;
        let views = &self.config.views;
        views::visible_cloud(gpu, mesh, &cloud, views, views_seed, view as usize)
    }

    /// `view` placed by `placement`, with the sensor noise `seed` draws.
    fn placed(&self, view: &LabelledCloud, placement: &Placement, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        noisy_placed_points(view, placement, &self.config.augmentation, &mut rng)
    }

    /// The closed twin placed as the scene placed the open drawer `drawer`.
    pub fn closed_object(&mut self, drawer: &ObjectSource) -> Result<SimObject> {
        SimObject::placed(self.closed_mesh(drawer.index)?, &drawer.placement)
    }

    /// The closed twin's cloud (module docs of [`ChainClouds`]), scene frame; `seed`
    /// draws its sensor noise.
    pub fn closed_cloud(
        &mut self,
        gpu: &Gpu,
        drawer: &ObjectSource,
        seed: u64,
    ) -> Result<Vec<[f32; 3]>> {
        let key = (drawer.index, drawer.view);
        if !self.views.contains_key(&key) {
            let mesh = self.closed_mesh(drawer.index)?.clone();
            let open = InstanceRef {
                category: Category::Drawer,
                source: Source::Catalogue,
                index: drawer.index as usize,
                upside_down: false,
                open: true,
            };
            let closed = InstanceRef {
                open: false,
                ..open
            };
            let (_, views_seed) = catalogue_seeds(self.config.seed, &open);
            let (surface_seed, _) = catalogue_seeds(self.config.seed, &closed);
            let view = self
                .view_of(gpu, &mesh, (surface_seed, views_seed), drawer.view)
                .map_err(|e| Error::Invalid(format!("drawer {}: {e}", drawer.index)))?;
            self.views.insert(key, view);
        }
        Ok(self.placed(&self.views[&key], &drawer.placement, seed))
    }
}

/// One contain test scene as [`chain_plan`] replays it: the shard's points
/// (`[N, 4]`, flat), the open drawer's and the case's source records, the scene's
/// opening and the seed of the closed cloud's sensor noise.
#[derive(Clone, Copy)]
pub struct ChainScene<'a> {
    pub points: &'a [f32],
    pub drawer: &'a ObjectSource,
    pub case_source: Option<&'a ObjectSource>,
    pub opening_m: f32,
    pub seed: u64,
}

/// The network's contain plan for a rebuilt scene, as `mechknow chain contain` runs
/// it: the closed twin's cloud ([`ChainClouds`]), the open drawer's and the case's
/// (the scene's `points`, `[x, y, z, activated]`, split by the flag), all in the scene
/// frame as `base_footprint`; the chain ([`chain::plan`]) pulls the drawer by the
/// scene's opening `opening_m` along its estimated axis. When the dataset's open
/// drawers are cropped ([`ChainClouds::scenes_cropped`]) the open drawer and the case
/// (`case_source`) are rescanned whole instead ([`ChainClouds::scan_cloud`]). The handle grasp must be on
/// the closed twin's handle ([`check_grasp`]) and the axis within
/// [`PULL_AXIS_TOLERANCE_DEG`] of the drawer's outward one. Returns the contain step's
/// function, moving object, states and grasp (scene frame), or the cause of the
/// failure.
pub fn chain_plan(
    clouds: &mut ChainClouds,
    gpu: &Gpu,
    inference: &Inference,
    infer: InferOptions,
    handle_fit: HandleFit,
    scene: &ChainScene<'_>,
) -> std::result::Result<(Function, ObjectRole, Vec<Pose>, Pose), Cause> {
    let failed = |e: Error| Cause::new("plan failed", e.to_string());
    let ChainScene {
        points,
        drawer,
        case_source,
        opening_m,
        seed,
    } = *scene;
    let [mut open, mut case] = crate::infer::icp::split_objects(points);
    if clouds.scenes_cropped() {
        // The scene's drawer is already the crop: the chain crops the robot's whole
        // scan, and the case is rescanned too, so that the two keep the point counts
        // of the training scenes' views.
        let case_source = case_source.ok_or_else(|| {
            Cause::new(
                "plan failed",
                "the scene's case has no source record to rescan it",
            )
        })?;
        open = clouds
            .scan_cloud(gpu, drawer, true, seed.wrapping_add(1))
            .map_err(failed)?;
        case = clouds
            .scan_cloud(gpu, case_source, false, seed.wrapping_add(2))
            .map_err(failed)?;
    }
    let closed = ObjectCloud {
        name: "closed drawer".into(),
        points: clouds.closed_cloud(gpu, drawer, seed).map_err(failed)?,
    };
    let open = ObjectCloud {
        name: "open drawer".into(),
        points: open,
    };
    let case = ObjectCloud {
        name: "case".into(),
        points: case,
    };
    let options = ChainOptions {
        infer,
        open_distance_m: opening_m,
        pull_direction: None,
        handle_fit,
    };
    let steps = chain::plan(gpu, inference, &closed, &case, &open, &options).map_err(|e| {
        let kind = match &e {
            ChainError::Inference { .. } => "inference failed",
            ChainError::NoHandleGrasp { .. } => "no handle grasp",
            ChainError::Axis(_) => "no drawer axis",
            ChainError::Crop(_) => "empty crop",
            ChainError::NotContain { decided, .. } if decided == "no_function" => "no function",
            ChainError::NotContain { .. } => "wrong function",
        };
        Cause::new(kind, e.to_string())
    })?;
    let twin = clouds.closed_object(drawer).map_err(failed)?;
    check_grasp(&twin, &steps.handle_grasp, false).map_err(|c| {
        let kind = if c.kind == "grasp on the wrong part" {
            "handle grasp on the wrong part"
        } else {
            "handle grasp missed"
        };
        Cause::new(kind, format!("closed drawer: {}", c.detail))
    })?;
    let outward = placement_frame(&drawer.placement).orientation * DRAWER_OUTWARD;
    let off = steps.direction.angle_between(outward).to_degrees();
    if off > PULL_AXIS_TOLERANCE_DEG {
        return Err(Cause::new(
            "pulls off the drawer's axis",
            format!(
                "the {} pull axis {:?} is {off:.0} deg from the drawer's outward axis {:?}",
                steps.direction_source,
                steps.direction.to_array(),
                outward.to_array()
            ),
        ));
    }
    super::tasks::plan_parts(&steps.contain, "the contain step moves no object")
}
