//! Executing a hand path on the scene's objects in rapier and judging the outcome, one
//! function per task. Every judgement is a [`Verdict`]: success, or the counted cause of
//! the failure with a detail line.

use glam::{Quat, Vec3};
use rapier3d::parry::bounding_volume::BoundingVolume;
use rapier3d::parry::query::{distance, PointQuery};
use rapier3d::parry::shape::Shape;
use rapier3d::prelude::{
    ColliderBuilder, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle, RigidBodyType,
};

use super::world::{from_engine, insert_fixed, to_engine, SimObject};
use super::*;
use crate::data::pairs::{grasp_part, GraspPart};
use crate::data::{Category, Function, Part};
use crate::infer::fusion::ObjectRole;
use crate::infer::run::InferenceResult;
use crate::infer::Pose;

/// Why a trial failed: a short counted kind and a detail line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Cause {
    pub kind: &'static str,
    pub detail: String,
}

impl Cause {
    pub fn new(kind: &'static str, detail: impl Into<String>) -> Cause {
        Cause {
            kind,
            detail: detail.into(),
        }
    }
}

/// `Ok(())`: success; `Err`: the cause of the failure.
pub type Verdict = std::result::Result<(), Cause>;

/// The hand path timed at the carrying speed limits: pose at any time by linear
/// interpolation and slerp between consecutive path poses.
#[derive(Clone, Debug)]
pub struct HandPath {
    poses: Vec<Pose>,
    times: Vec<f32>,
}

impl HandPath {
    /// Times each segment by the slower of [`CARRY_SPEED_M_S`] and [`CARRY_TURN_RAD_S`].
    pub fn new(poses: &[Pose]) -> std::result::Result<HandPath, Cause> {
        if poses.is_empty() {
            return Err(Cause::new("empty plan", "the plan has no hand pose"));
        }
        if let Some(i) = poses
            .iter()
            .position(|p| !p.position.is_finite() || !p.orientation.is_finite())
        {
            return Err(Cause::new(
                "invalid plan",
                format!("hand pose {i} is not finite"),
            ));
        }
        let mut times = vec![0.0f32];
        for w in poses.windows(2) {
            let d = w[0].position.distance(w[1].position) / CARRY_SPEED_M_S;
            let a = w[0].orientation.angle_between(w[1].orientation) / CARRY_TURN_RAD_S;
            let last = *times.last().unwrap_or(&0.0);
            times.push(last + d.max(a).max(1e-4));
        }
        Ok(HandPath {
            poses: poses.to_vec(),
            times,
        })
    }

    pub fn duration(&self) -> f32 {
        *self.times.last().unwrap_or(&0.0)
    }

    pub fn start(&self) -> Pose {
        self.poses[0]
    }

    pub fn end(&self) -> Pose {
        self.poses[self.poses.len() - 1]
    }

    /// The hand pose at time `t` (clamped to the path).
    pub fn pose_at(&self, t: f32) -> Pose {
        let k = self.times.partition_point(|&x| x <= t);
        if k == 0 {
            return self.poses[0];
        }
        if k >= self.times.len() {
            return self.end();
        }
        let (a, b) = (&self.poses[k - 1], &self.poses[k]);
        let s = ((t - self.times[k - 1]) / (self.times[k] - self.times[k - 1])).clamp(0.0, 1.0);
        Pose {
            position: a.position.lerp(b.position, s),
            orientation: a.orientation.slerp(b.orientation, s).normalize(),
        }
    }

    /// Body pose at time `t` of an object held rigidly by the hand from the path's
    /// start, where it rests at `rest`: `H(t) H(0)^-1 rest`.
    pub fn carried(&self, t: f32, rest: &Pose) -> Pose {
        self.pose_at(t) * self.start().inverse() * *rest
    }
}

/// What a trial executes of an inference: its function, the moving object's role (index
/// 0 is the activated object), the object states and the grasp, in the base frame;
/// `no_function` is the detail when nothing moves.
pub fn plan_parts(
    result: &InferenceResult,
    no_function: &str,
) -> std::result::Result<(Function, ObjectRole, Vec<Pose>, Pose), Cause> {
    let Some(moving) = result.moving.as_ref() else {
        return Err(Cause::new("no function", no_function.to_string()));
    };
    let role = if moving.index == 0 {
        ObjectRole::Activated
    } else {
        ObjectRole::Associated
    };
    let base = &result.plan.base;
    let states: Vec<Pose> = base.object_states.iter().map(|s| s.pose).collect();
    let grasp = base
        .grasp
        .as_ref()
        .map(|g| g.pose)
        .ok_or_else(|| Cause::new("no grasp", "the plan has no grasp pose"))?;
    Ok((result.plan.function, role, states, grasp))
}

/// The grasp check of every task: the grasp centre (hand pose position, between the
/// fingers) must be on the graspable part. An object grasped by its body (bottle,
/// handleless cup, food, case) may be wrapped: the centre passes where fingers closing
/// on it horizontally meet the body on every side and the object is at most
/// [`GRIPPER_OPENING_M`] across there ([`SimObject::wrap_width_local`]), as in a
/// cup's cavity. Otherwise, or for a handle, the centre must lie within the
/// tolerance: inside the object and at most [`GRASP_INSIDE_M`] from the graspable
/// surface, or outside it and at most [`GRASP_OUTSIDE_M`] away, with the graspable
/// part the nearest part. With
/// `approach`, the hand's straight approach (its +z over the last [`APPROACH_M`]) must
/// meet the graspable part first: an approach through another part passes through
/// the object.
pub fn check_grasp(object: &SimObject, grasp: &Pose, approach: bool) -> Verdict {
    let p = grasp.position - object.origin;
    let Some((dist, part)) = object.nearest_local(p) else {
        return Err(Cause::new("grasp missed", "no surface point found"));
    };
    let wrapped = object.wrap_grasped()
        && object
            .wrap_width_local(p)
            .is_some_and(|w| w <= GRIPPER_OPENING_M);
    if !wrapped {
        check_pinch(object, p, dist, part)?;
    }
    if approach {
        let dir = grasp.orientation * Vec3::Z;
        let from = p - dir * APPROACH_M;
        if let Some((_, t)) = object.first_hit_local(from, dir, APPROACH_M) {
            let first = object.parts[t];
            if !object.is_graspable(first) {
                return Err(Cause::new(
                    "approach through the object",
                    format!("the approach meets the {} first", first.name()),
                ));
            }
        }
    }
    Ok(())
}

/// The grasp centre near a graspable part (body-frame `p`, its nearest part at `dist`).
fn check_pinch(object: &SimObject, p: Vec3, dist: f32, part: Part) -> Verdict {
    let inside = object.inside_local(p);
    if !object.is_graspable(part) {
        // Where the graspable part is, to tell a centre beside it from one far off.
        let graspable = match grasp_part(object.category, object.has_handle) {
            Some(GraspPart::Only(g)) => object
                .part_distance_local(p, g)
                .map(|d| format!("; the {} is {:.1} cm away", g.name(), 100.0 * d)),
            _ => None,
        };
        let height = object.max.z - object.min.z;
        return Err(Cause::new(
            "grasp on the wrong part",
            format!(
                "nearest part to the grasp centre is {} ({:.1} cm, {}){}; centre at {:.0}% of the object's height",
                part.name(),
                100.0 * dist,
                if inside { "inside" } else { "outside" },
                graspable.unwrap_or_default(),
                100.0 * (p.z + object.origin.z - object.min.z) / height.max(1e-6),
            ),
        ));
    }
    let limit = if inside {
        GRASP_INSIDE_M
    } else {
        GRASP_OUTSIDE_M
    };
    if dist > limit {
        return Err(Cause::new(
            "grasp missed",
            format!(
                "grasp centre {:.1} cm {} the {} (tolerance {:.1} cm)",
                100.0 * dist,
                if inside { "deep inside" } else { "away from" },
                part.name(),
                100.0 * limit
            ),
        ));
    }
    Ok(())
}

/// A fresh world: gravity along -z, the step of [`TIME_STEP_S`].
fn new_world() -> PhysicsWorld {
    let mut world = PhysicsWorld::new();
    world.gravity = Vec3::new(0.0, 0.0, -9.81);
    world.integration_parameters.dt = TIME_STEP_S;
    // The default 2 cm contact prediction makes every small particle a neighbour of
    // dozens of others and of hundreds of wall triangles.
    world.integration_parameters.normalized_prediction_distance = PREDICTION_M;
    world
}

fn finite_pose(world: &PhysicsWorld, body: RigidBodyHandle) -> bool {
    world.bodies.get(body).is_some_and(|b| {
        b.translation().is_finite() && b.rotation().is_finite() && b.linvel().is_finite()
    })
}

fn diverged(what: &str) -> Cause {
    Cause::new("simulation diverged", what.to_string())
}

/// Where particles start: grid points in the pourer's cavity (held by it, clear of the
/// walls by 1.3 radii), lowest first, [`PARTICLES`] of them.
pub fn particle_start(pourer: &SimObject) -> Vec<Vec3> {
    let r = PARTICLE_RADIUS_M;
    let step = 2.2 * r;
    let (lo, hi) = (pourer.min - pourer.origin, pourer.max - pourer.origin);
    let n = ((hi - lo) / step).ceil().as_uvec3();
    let mut out = Vec::new();
    for k in 0..n.z {
        for j in 0..n.y {
            for i in 0..n.x {
                let p = lo + Vec3::new(i as f32 + 0.5, j as f32 + 0.5, k as f32 + 0.5) * step;
                if holds(pourer, p) && pourer.distance_local(p) >= 1.3 * r {
                    out.push(p);
                }
            }
        }
        if out.len() >= PARTICLES {
            break;
        }
    }
    out.truncate(PARTICLES);
    out
}

/// Whether a container holds body-frame point `p`: enclosed by it, and in its cavity
/// (outside the solid wall for open cups and bowls; catalogue bottles are simulated
/// hollow, see [`SimObject::container_triangles`], so their inside is the cavity).
pub fn holds(container: &SimObject, p: Vec3) -> bool {
    container.encloses_local(p)
        && (container.category == Category::Bottle || !container.inside_local(p))
}

/// Counts of a pour's particles at the end.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PourCounts {
    pub particles: usize,
    pub received: usize,
    pub kept: usize,
    pub spilled: usize,
}

/// The bodies at one moment of an execution (scene frame), for a picture of a trial.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// Seconds since the execution started.
    pub time_s: f32,
    /// The moving object's body pose (its rest pose is the scene's placement).
    pub moving: Pose,
    /// Centres of the pour particles still simulated (empty for other tasks).
    pub particles: Vec<Vec3>,
}

/// Snapshots of an execution at its start, the middle of its path and its end; a
/// task given one fills it ([`pour`], [`pound`], [`place`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recording {
    pub snapshots: Vec<Snapshot>,
}

impl Recording {
    fn add(record: &mut Option<&mut Recording>, time_s: f32, moving: Pose, particles: Vec<Vec3>) {
        if let Some(r) = record.as_deref_mut() {
            r.snapshots.push(Snapshot {
                time_s,
                moving,
                particles,
            });
        }
    }
}

/// The scene position of every particle body still in the world.
fn particle_positions(world: &PhysicsWorld, particles: &[Option<RigidBodyHandle>]) -> Vec<Vec3> {
    particles
        .iter()
        .flatten()
        .map(|h| world.bodies[*h].translation())
        .collect()
}

/// The end of a pour: at the goal the pourer keeps turning, about the horizontal axis
/// it was tilted about and through its mouth, until its up axis is
/// [`POUR_FINAL_TILT_DEG`] from vertical (at [`CARRY_TURN_RAD_S`]): a pour goes on
/// until the content runs out, and a nearly horizontal bottle keeps a small content
/// behind its shoulder.
struct PourTurn {
    /// Pourer body pose at the path's end.
    end: Pose,
    /// Mouth centre in the scene frame at the path's end (the pivot).
    pivot: Vec3,
    axis: Vec3,
    angle: f32,
    duration: f32,
}

impl PourTurn {
    fn new(pourer: &SimObject, path: &HandPath) -> PourTurn {
        let rest = pourer.rest_pose();
        let end = path.carried(path.duration(), &rest);
        let mouth = pourer
            .part_bounds(Part::Mouth)
            .map_or(Vec3::new(0.0, 0.0, pourer.max.z), |(lo, hi)| {
                0.5 * (lo + hi)
            })
            - pourer.origin;
        let up = end.orientation * Vec3::Z;
        let tilt = up.z.clamp(-1.0, 1.0).acos();
        let axis = Vec3::Z.cross(up).normalize_or_zero();
        let angle = if axis == Vec3::ZERO {
            0.0
        } else {
            (POUR_FINAL_TILT_DEG.to_radians() - tilt).max(0.0)
        };
        PourTurn {
            pivot: end.position + end.orientation * mouth,
            end,
            axis,
            angle,
            duration: angle / CARRY_TURN_RAD_S,
        }
    }

    /// Pourer body pose at time `t` (path, then the turn, then held).
    fn pose_at(&self, t: f32, path: &HandPath, rest: &Pose) -> Pose {
        if t <= path.duration() || self.angle == 0.0 {
            return path.carried(t.min(path.duration()), rest);
        }
        let s = ((t - path.duration()) / self.duration).min(1.0);
        let q = Quat::from_axis_angle(self.axis, s * self.angle);
        Pose {
            position: self.pivot + q * (self.end.position - self.pivot),
            orientation: (q * self.end.orientation).normalize(),
        }
    }
}

/// Whether a particle at scene point `p` is in the receiver: held by it and below its
/// top (a ball resting on the rim is not in it).
fn received(receiver: &SimObject, p: Vec3) -> bool {
    p.z < receiver.max.z && holds(receiver, p - receiver.origin)
}

/// Pour: particles start in the pourer; the pourer follows the path as a kinematic
/// body, holds the goal for at most [`POUR_HOLD_S`]; success when at least
/// [`POUR_MIN_RECEIVED`] of the particles end in the receiver and less than
/// [`POUR_MAX_SPILLED`] are neither there nor still in the pourer.
///
/// Every [`POUR_CHECK_S`] a particle slower than [`POUR_REST_M_S`] in the receiver is
/// counted received and removed, one at rest below the receiver's top outside both
/// containers (on the table) or one past the floor is counted spilled and removed: they
/// cannot come back, and fewer bodies keep the step cheap. The hold ends early once
/// every particle left is at rest.
pub fn pour(
    pourer: &SimObject,
    receiver: &SimObject,
    path: &HandPath,
    mut record: Option<&mut Recording>,
) -> (Verdict, PourCounts) {
    let mut counts = PourCounts::default();
    let start = particle_start(pourer);
    counts.particles = start.len();
    if start.len() < MIN_PARTICLES {
        return (
            Err(Cause::new(
                "pourer too small",
                format!("{} particles fit, {MIN_PARTICLES} needed", start.len()),
            )),
            counts,
        );
    }
    let mut world = new_world();
    let receiver_collider = match receiver.trimesh_collider(receiver.triangles.clone()) {
        Ok(c) => c.friction(0.3),
        Err(e) => return (Err(Cause::new("world", e.to_string())), counts),
    };
    insert_fixed(&mut world, receiver, receiver_collider);
    // A table under the receiver stops spilled particles close to it.
    let table_top = receiver.min.z;
    let half = 0.5 * (receiver.max - receiver.min) + Vec3::splat(TABLE_MARGIN_M);
    world.insert(
        RigidBodyBuilder::fixed().translation(Vec3::new(
            0.5 * (receiver.min.x + receiver.max.x),
            0.5 * (receiver.min.y + receiver.max.y),
            table_top - 0.01,
        )),
        ColliderBuilder::cuboid(half.x, half.y, 0.01).friction(0.5),
    );
    let rest = pourer.rest_pose();
    // Scenes stand objects at different heights: the floor is below the lowest of the
    // receiver's table and the pourer anywhere along the path.
    let floor = (0..=path.poses.len())
        .map(|k| {
            let t = path.duration() * k as f32 / path.poses.len().max(1) as f32;
            pourer
                .shape
                .compute_aabb(&to_engine(&path.carried(t, &rest)))
                .mins
                .z
        })
        .fold(table_top, f32::min)
        - LOST_BELOW_M;
    let pourer_collider = match pourer.trimesh_collider(pourer.container_triangles()) {
        Ok(c) => c.friction(0.3),
        Err(e) => return (Err(Cause::new("world", e.to_string())), counts),
    };
    let (pourer_body, _) = world.insert(
        RigidBodyBuilder::kinematic_position_based().translation(pourer.origin),
        pourer_collider,
    );
    let mut particles: Vec<Option<RigidBodyHandle>> = start
        .iter()
        .map(|p| {
            let (b, _) = world.insert(
                RigidBodyBuilder::dynamic()
                    .translation(pourer.origin + *p)
                    .ccd_enabled(POUR_CCD),
                ColliderBuilder::ball(PARTICLE_RADIUS_M)
                    .density(1000.0)
                    .friction(0.0)
                    .restitution(0.0),
            );
            Some(b)
        })
        .collect();
    let centre = 0.5 * (receiver.min + receiver.max);
    let turn = PourTurn::new(pourer, path);
    let settle = (POUR_SETTLE_S / TIME_STEP_S).ceil() as usize;
    let carry = ((path.duration() + turn.duration) / TIME_STEP_S).ceil() as usize;
    let hold = (POUR_HOLD_S / TIME_STEP_S).ceil() as usize;
    let check = ((POUR_CHECK_S / TIME_STEP_S).round() as usize).max(1);
    let (mut received_early, mut spilled_early) = (0usize, 0usize);
    // After settling, the content rides along rigidly (bodies disabled, positions in
    // the pourer's frame) while the pourer is upright and away from the receiver and
    // its table: nothing can leave an upright container carried at the speed limit,
    // and the long transit then costs no particle dynamics.
    let mut riding: Option<Vec<Vec3>> = None;
    let mut previous = rest;
    let middle = (0.5 * path.duration() / TIME_STEP_S).round() as usize;
    let mut last_step = 0usize;
    for step in 0..settle + carry + hold {
        last_step = step;
        let t = (step + 1).saturating_sub(settle) as f32 * TIME_STEP_S;
        let pose = turn.pose_at(t, path, &rest);
        if step == settle {
            let to_pourer = world.bodies[pourer_body].position().inverse();
            let mut local = Vec::with_capacity(particles.len());
            for slot in &particles {
                let Some(h) = *slot else { continue };
                let b = &mut world.bodies[h];
                local.push(to_pourer * b.translation());
                b.set_enabled(false);
            }
            riding = Some(local);
        }
        if riding.is_some() && !can_ride(pourer, receiver, &pose) {
            let local = riding.take().unwrap_or_default();
            let velocity = (pose.position - previous.position) / TIME_STEP_S;
            let engine = to_engine(&previous);
            for (h, p) in particles.iter().flatten().zip(local) {
                let b = &mut world.bodies[*h];
                b.set_enabled(true);
                b.set_translation(engine * p, true);
                b.set_linvel(velocity, true);
            }
        }
        previous = pose;
        if let Some(b) = world.bodies.get_mut(pourer_body) {
            b.set_next_kinematic_position(to_engine(&pose));
        }
        if record.is_some() && (step == 0 || step == settle + middle) {
            let particles = match &riding {
                Some(local) => local.iter().map(|p| to_engine(&pose) * *p).collect(),
                None => particle_positions(&world, &particles),
            };
            Recording::add(&mut record, step as f32 * TIME_STEP_S, pose, particles);
        }
        world.step();
        if step % check != check - 1 || riding.is_some() {
            continue;
        }
        if !finite_pose(&world, pourer_body) {
            return (Err(diverged("the pourer's pose is not finite")), counts);
        }
        let to_pourer = world.bodies[pourer_body].position().inverse();
        let mut moving = 0usize;
        for slot in particles.iter_mut() {
            let Some(h) = *slot else { continue };
            if !finite_pose(&world, h) {
                return (Err(diverged("a particle's state is not finite")), counts);
            }
            let b = &world.bodies[h];
            let (p, slow) = (b.translation(), b.linvel().length() < POUR_REST_M_S);
            if (p - centre).length() > WORLD_RADIUS_M {
                return (Err(diverged("a particle left the world")), counts);
            }
            let gone = if p.z < floor {
                spilled_early += 1;
                true
            } else if slow && received(receiver, p) {
                received_early += 1;
                true
            } else if slow && p.z < receiver.max.z && !holds(pourer, to_pourer * p) {
                spilled_early += 1;
                true
            } else {
                false
            };
            if gone {
                world.remove_body(h);
                *slot = None;
                continue;
            }
            moving += usize::from(!slow);
        }
        if step >= settle + carry && moving == 0 {
            break;
        }
    }
    if let Some(local) = riding.take() {
        // Never tilted nor near the receiver: the content is where the pourer took it.
        let engine = *world.bodies[pourer_body].position();
        for (h, p) in particles.iter().flatten().zip(local) {
            world.bodies[*h].set_translation(engine * p, false);
        }
    }
    if record.is_some() {
        let pose = turn.pose_at(
            (last_step + 1).saturating_sub(settle) as f32 * TIME_STEP_S,
            path,
            &rest,
        );
        let particles = particle_positions(&world, &particles);
        Recording::add(
            &mut record,
            (last_step + 1) as f32 * TIME_STEP_S,
            pose,
            particles,
        );
    }
    let to_pourer = world.bodies[pourer_body].position().inverse();
    counts.received = received_early;
    counts.spilled = spilled_early;
    for h in particles.iter().flatten() {
        let p = world.bodies[*h].translation();
        if received(receiver, p) {
            counts.received += 1;
        } else if holds(pourer, to_pourer * p) {
            counts.kept += 1;
        } else {
            counts.spilled += 1;
        }
    }
    let n = counts.particles as f32;
    let (received, spilled) = (counts.received as f32 / n, counts.spilled as f32 / n);
    let detail = format!(
        "{:.0}% in the receiver, {:.0}% spilled, {:.0}% still in the pourer",
        100.0 * received,
        100.0 * spilled,
        100.0 * counts.kept as f32 / n
    );
    let verdict = if spilled >= POUR_MAX_SPILLED {
        Err(Cause::new("spilled", detail))
    } else if received < POUR_MIN_RECEIVED {
        Err(Cause::new("too little poured in", detail))
    } else {
        Ok(())
    };
    (verdict, counts)
}

/// Whether the pourer at `pose` may carry its content rigidly: tilted less than
/// [`POUR_RIDE_TILT_DEG`] and its bounds more than [`POUR_RIDE_CLEARANCE_M`] from the
/// receiver's table (the receiver's bounds widened by [`TABLE_MARGIN_M`]).
fn can_ride(pourer: &SimObject, receiver: &SimObject, pose: &Pose) -> bool {
    let up = pose.orientation * Vec3::Z;
    if up.z < POUR_RIDE_TILT_DEG.to_radians().cos() {
        return false;
    }
    let aabb = pourer.shape.compute_aabb(&to_engine(pose));
    let margin = Vec3::splat(TABLE_MARGIN_M + POUR_RIDE_CLEARANCE_M);
    let (lo, hi) = (receiver.min - margin, receiver.max + margin);
    let apart = |a: Vec3, b: Vec3| a.x > b.x || a.y > b.y || a.z > b.z;
    apart(aabb.mins, hi) || apart(lo, aabb.maxs)
}

/// Whether scene point `p` on the target is on its top as a strike from above meets
/// it: the first surface a vertical ray from above meets there (within
/// [`TOP_ENVELOPE_M`]): a rim, a floor seen through the opening or the upper side of a
/// round food, not a side under an overhang.
fn on_top(target: &SimObject, p: Vec3) -> bool {
    let c = p - target.origin;
    let above = target.max.z - target.origin.z + 0.05;
    let from = Vec3::new(c.x, c.y, above);
    target
        .first_hit_local(from, Vec3::NEG_Z, above - c.z + 1.0)
        .is_none_or(|(d, _)| above - d <= c.z + TOP_ENVELOPE_M)
}

/// Pound: the hammer follows the path (kinematic, sampled at the physics step) past
/// the static target, and strikes on straight down from the goal by at most
/// [`POUND_FOLLOW_M`]; the first contact (closest gap at most [`TOUCH_M`], by the
/// engine's distance query between the two meshes) must be the head's striking face
/// (within [`STRIKE_FACE_M`] of the head's lowest point) meeting the target from above
/// (the contact direction's z at least [`STRIKE_MIN_NZ`]) on its top (see `on_top`);
/// the handle touching first, a side hit or no contact fail.
pub fn pound(
    hammer: &SimObject,
    target: &SimObject,
    path: &HandPath,
    mut record: Option<&mut Recording>,
) -> Verdict {
    let mut poses = path.poses.clone();
    let mut last = path.end();
    last.position.z -= POUND_FOLLOW_M;
    poses.push(last);
    let path = HandPath::new(&poses)?;
    let rest = hammer.rest_pose();
    let (verdict, stop) = first_contact(hammer, target, &path);
    if record.is_some() {
        // Start, middle of the path, and where the hammer stopped: at the first
        // contact, or past the goal.
        for t in [0.0, 0.5 * path.duration(), stop] {
            Recording::add(&mut record, t, path.carried(t, &rest), Vec::new());
        }
    }
    verdict
}

/// [`pound`]'s judgement of the first contact along `path` (already extended past the
/// goal), and the time the hammer stopped.
fn first_contact(hammer: &SimObject, target: &SimObject, path: &HandPath) -> (Verdict, f32) {
    let mut stop = 0.0;
    let verdict = first_contact_until(hammer, target, path, &mut stop);
    (verdict, stop)
}

fn first_contact_until(
    hammer: &SimObject,
    target: &SimObject,
    path: &HandPath,
    stop: &mut f32,
) -> Verdict {
    let rest = hammer.rest_pose();
    let target_pose = to_engine(&target.rest_pose());
    let target_box = target.shape.compute_aabb(&target_pose);
    let head: Vec<Vec3> = hammer
        .triangles
        .iter()
        .zip(&hammer.parts)
        .filter(|(_, p)| **p == Part::Head)
        .flat_map(|(t, _)| t.iter().map(|&i| hammer.local[i as usize]))
        .collect();
    let steps = (path.duration() / TIME_STEP_S).ceil() as usize;
    for step in 0..=steps {
        let t = (step as f32 * TIME_STEP_S).min(path.duration());
        *stop = t;
        let pose = to_engine(&path.carried(t, &rest));
        if !pose.translation.is_finite() || !pose.rotation.is_finite() {
            return Err(diverged("the hammer's pose is not finite"));
        }
        // Cheap rejection: the bounding boxes are farther apart than the touch gap.
        let hammer_box = hammer.shape.compute_aabb(&pose).loosened(TOUCH_M);
        if !hammer_box.intersects(&target_box) {
            continue;
        }
        let Ok(d) = distance(
            &pose,
            hammer.shape.as_ref(),
            &target_pose,
            target.shape.as_ref(),
        ) else {
            return Err(diverged("the distance query failed"));
        };
        if d.distance > TOUCH_M {
            continue;
        }
        let part = hammer.parts[d.subshape1 as usize];
        if part != Part::Head {
            return Err(Cause::new(
                "handle hit first",
                format!("the {} touched the target before the head", part.name()),
            ));
        }
        // Witness points: the target point nearest the head's closest triangle, then
        // the head point nearest that.
        let centre = hammer.shape.triangle(d.subshape1).center();
        let on_target = target
            .shape
            .project_point(&target_pose, pose * centre, false)
            .point;
        let on_head = hammer.shape.project_point(&pose, on_target, false).point;
        // The face's lowest point near the contact (a claw hanging lower elsewhere on
        // the head is not the striking face).
        let bottom = head
            .iter()
            .map(|p| pose * *p)
            .filter(|p| (*p - on_head).truncate().length() <= STRIKE_FACE_NEAR_M)
            .map(|p| p.z)
            .fold(on_head.z, f32::min);
        let n = (on_head - on_target).normalize_or_zero();
        return if on_head.z > bottom + STRIKE_FACE_M {
            Err(Cause::new(
                "missed the top",
                format!(
                    "a side of the head touched, {:.1} cm above its striking face",
                    100.0 * (on_head.z - bottom)
                ),
            ))
        } else if n.z < STRIKE_MIN_NZ || !on_top(target, on_target) {
            Err(Cause::new(
                "missed the top",
                format!(
                    "the head met a side of the target (contact direction z {:.2})",
                    n.z
                ),
            ))
        } else {
            Ok(())
        };
    }
    Err(Cause::new(
        "no strike",
        "the head never touched the target along the path",
    ))
}

/// How a placed object ended.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlaceEnd {
    /// Seconds after release until it came to rest (`None`: not within the limit).
    pub settled_after_s: Option<f32>,
    pub tilt_deg: f32,
    /// Horizontal distance of its centre of mass from the support surface's centre.
    pub offset_m: f32,
    /// Radius of the support surface.
    pub support_radius_m: f32,
    pub drop_m: f32,
}

/// Place: the object follows the path as a kinematic body (its convex hull), is
/// released at rest at the goal and simulated; success when it comes to rest within
/// [`PLACE_SETTLE_S`], upright (tilt at most [`TOPPLE_DEG`]; food has no upright
/// and may come to rest on any side), its centre of mass
/// over the plate's support surface and not below it (an object that slid off ends
/// lower), and no more than [`RELEASE_DROP_M`] below where it was released.
pub fn place(
    object: &SimObject,
    plate: &SimObject,
    path: &HandPath,
    mut record: Option<&mut Recording>,
) -> (Verdict, PlaceEnd) {
    let mut end = PlaceEnd::default();
    let Some((lo, hi)) = plate.part_bounds(Part::SupportSurface) else {
        return (
            Err(Cause::new(
                "world",
                format!("'{}' has no support surface", plate.name),
            )),
            end,
        );
    };
    let support_centre = 0.5 * (lo + hi);
    end.support_radius_m = 0.5 * (hi - lo).x.min((hi - lo).y);
    let mut world = new_world();
    let plate_collider = match plate.trimesh_collider(plate.triangles.clone()) {
        Ok(c) => c.friction(PLACE_FRICTION),
        Err(e) => return (Err(Cause::new("world", e.to_string())), end),
    };
    insert_fixed(&mut world, plate, plate_collider);
    let hull = match object.hull_collider() {
        Ok(c) => c.friction(PLACE_FRICTION).density(500.0),
        Err(e) => return (Err(Cause::new("world", e.to_string())), end),
    };
    let rest = object.rest_pose();
    let (body, _) = world.insert(
        RigidBodyBuilder::kinematic_position_based().translation(object.origin),
        hull,
    );
    let carry = (path.duration() / TIME_STEP_S).ceil() as usize;
    for step in 0..=carry {
        let t = (step as f32 * TIME_STEP_S).min(path.duration());
        if let Some(b) = world.bodies.get_mut(body) {
            b.set_next_kinematic_position(to_engine(&path.carried(t, &rest)));
        }
        world.step();
    }
    let release = path.carried(path.duration(), &rest);
    if let Some(b) = world.bodies.get_mut(body) {
        b.set_body_type(RigidBodyType::Dynamic, true);
        b.set_position(to_engine(&release), true);
        b.set_linvel(Vec3::ZERO, true);
        b.set_angvel(Vec3::ZERO, true);
    }
    let released_com = world.bodies[body].center_of_mass();
    let limit = (PLACE_SETTLE_S / TIME_STEP_S).ceil() as usize;
    let need = (SETTLED_FOR_S / TIME_STEP_S).ceil() as usize;
    let mut calm = 0usize;
    let mut settled_s = 0.0;
    for step in 0..limit {
        world.step();
        settled_s = (step + 1) as f32 * TIME_STEP_S;
        if !finite_pose(&world, body) {
            return (Err(diverged("the placed object's pose is not finite")), end);
        }
        let b = &world.bodies[body];
        if b.translation().z < plate.min.z - LOST_BELOW_M {
            // Fell past the plate: no need to follow the fall.
            break;
        }
        if (b.translation() - object.origin).length() > WORLD_RADIUS_M {
            return (Err(diverged("the placed object left the world")), end);
        }
        if b.linvel().length() < SETTLED_LINVEL_M_S && b.angvel().length() < SETTLED_ANGVEL_RAD_S {
            calm += 1;
            if calm >= need {
                end.settled_after_s = Some((step + 1) as f32 * TIME_STEP_S);
                break;
            }
        } else {
            calm = 0;
        }
    }
    let b = &world.bodies[body];
    if record.is_some() {
        for t in [0.0, 0.5 * path.duration()] {
            Recording::add(&mut record, t, path.carried(t, &rest), Vec::new());
        }
        let now = from_engine(b.position());
        Recording::add(&mut record, path.duration() + settled_s, now, Vec::new());
    }
    let com = b.center_of_mass();
    // The object's own up axis (its body frame is the scene's axes at rest).
    let up = b.rotation() * Vec3::Z;
    end.tilt_deg = up.dot(Vec3::Z).clamp(-1.0, 1.0).acos().to_degrees();
    end.offset_m = (com - support_centre).truncate().length();
    end.drop_m = released_com.z - com.z;
    let detail = format!(
        "tilt {:.0} deg, {:.1} cm from the support centre (radius {:.1} cm), dropped {:.1} cm",
        end.tilt_deg,
        100.0 * end.offset_m,
        100.0 * end.support_radius_m,
        100.0 * end.drop_m
    );
    let verdict = if end.tilt_deg > TOPPLE_DEG && object.category != Category::Food {
        Err(Cause::new("toppled", detail))
    } else if end.offset_m > end.support_radius_m || com.z < hi.z {
        Err(Cause::new("off the support surface", detail))
    } else if end.drop_m > RELEASE_DROP_M {
        Err(Cause::new("released too high", detail))
    } else if end.settled_after_s.is_none() {
        Err(Cause::new("did not settle", detail))
    } else {
        Ok(())
    };
    (verdict, end)
}

/// The pose a quaternion-free test helper uses: translation only.
pub fn at(position: Vec3) -> Pose {
    Pose {
        position,
        orientation: Quat::IDENTITY,
    }
}
