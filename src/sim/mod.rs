//! Task success checked by physics (the paper's Table III analogue): a plan for a test
//! scene (from the network, as `mechknow infer` makes it, or from the scene's ground
//! truth states) is executed with rapier on the scene's real meshes, and the outcome
//! is judged per task.
//!
//! - [`world`]: the scene's catalogue meshes rebuilt and placed exactly as generated,
//!   with part labels, geometric queries and colliders.
//! - [`tasks`]: one execution and judgement per task (pour, pound, place, grasp).
//! - [`trials`]: drawing test scenes, planning, running and counting.
//! - [`contain`]: the few-shot contain task's success, geometric (a case in an open
//!   drawer that still closes), for a final case pose; its trials' carry and the
//!   network's drawer chain on rebuilt scenes.
//!
//! Execution: the moving object is rigidly attached to the hand at the plan's grasp
//! and follows the dense hand path as a kinematic body (moved with
//! `set_next_kinematic_position`, so contacts see its velocity), timed at
//! [`CARRY_SPEED_M_S`] / [`CARRY_TURN_RAD_S`]; the associated object is static where
//! the scene placed it. The path is the plan's states with one waypoint added: when
//! the middle state is higher than the start, the object first rises straight up to
//! its height, so the carry does not sweep through the other object
//! (`trials::plan_path`). Per task:
//!
//! - pour: after the path the pourer turns on about its mouth to
//!   [`POUR_FINAL_TILT_DEG`] (the goal's 100 degrees leave a small content behind a
//!   bottle's shoulder) and holds; particles at rest in the receiver, on the table or
//!   past the floor are counted and removed as they settle, and the hold ends once all
//!   the rest are at rest ([`tasks::pour`]).
//! - pound: the strike goes on straight down past the goal by [`POUND_FOLLOW_M`]; the
//!   first contact is judged ([`tasks::pound`]).
//! - place: released at the goal, the object falls and settles ([`tasks::place`]).
//!
//! Every tolerance is a constant below.
//!
//! Sits beside `infer`: it uses `data`, `infer` and `io`; nothing below uses it.

pub mod contain;
pub mod tasks;
pub mod trials;
pub mod world;

pub use tasks::{Cause, HandPath, Verdict};
pub use trials::{run, Method, SuccessOptions, SuccessReport, Task, TaskSummary, TrialRecord};

/// Physics step, seconds (small particles need a short step).
pub const TIME_STEP_S: f32 = 1.0 / 240.0;
/// Contact prediction distance of the engine, metres.
pub const PREDICTION_M: f32 = 0.002;
/// Carrying speed limit along the path, metres per second.
pub const CARRY_SPEED_M_S: f32 = 0.25;
/// Carrying turn rate limit, radians per second (90 deg/s).
pub const CARRY_TURN_RAD_S: f32 = std::f32::consts::FRAC_PI_2;
/// A body farther than this from its start diverged (left the world), metres.
pub const WORLD_RADIUS_M: f32 = 10.0;

/// Grasp tolerance, grasp centre inside the object: at most this from the graspable
/// part's surface (half the opening of the HSR gripper, about 14 cm wide).
pub const GRASP_INSIDE_M: f32 = 0.07;
/// Grasp tolerance, grasp centre outside the object: at most this from the graspable
/// part (the fingers still close on it).
pub const GRASP_OUTSIDE_M: f32 = 0.02;
/// Widest object a wrapping grasp closes on: the HSR gripper's opening, metres.
pub const GRIPPER_OPENING_M: f32 = 0.14;
/// The straight approach checked before a grasp, metres along the hand's +z.
pub const APPROACH_M: f32 = 0.15;
/// A cloud point within this of a part's surface counts as a point of that part in
/// [`TrialRecord::grasp_part_points`]: the views' 2 mm noise, twice.
pub const PART_POINT_M: f32 = 0.004;

/// Pour: particle radius, metres.
pub const PARTICLE_RADIUS_M: f32 = 0.0025;
/// Pour: particles put in the pourer (its lowest cavity cells).
pub const PARTICLES: usize = 240;
/// Pour: fewer cavity cells than this and the pourer is too small to test.
pub const MIN_PARTICLES: usize = 200;
/// Pour: particles settle this long before the pourer moves, seconds.
pub const POUR_SETTLE_S: f32 = 0.3;
/// Pour: at the goal the pourer turns on until its axis is this far from vertical, degrees.
pub const POUR_FINAL_TILT_DEG: f32 = 150.0;
/// Pour: the pourer holds the final pose at most this long, seconds.
pub const POUR_HOLD_S: f32 = 2.5;
/// Pour: particles are checked (and settled ones removed) this often, seconds.
pub const POUR_CHECK_S: f32 = 0.05;
/// Pour: a particle slower than this is at rest, metres per second.
pub const POUR_REST_M_S: f32 = 0.05;
/// Pour: continuous collision detection on the particles.
pub const POUR_CCD: bool = true;
/// Pour: the content rides rigidly with an upright pourer tilted less than this, degrees.
pub const POUR_RIDE_TILT_DEG: f32 = 10.0;
/// Pour: ... and whose bounds stay farther than this from the receiver's table, metres.
pub const POUR_RIDE_CLEARANCE_M: f32 = 0.02;
/// Pour: share of particles that must end in the receiver.
pub const POUR_MIN_RECEIVED: f32 = 0.5;
/// Pour: share of particles spilled (neither in the receiver nor in the pourer) that fails.
pub const POUR_MAX_SPILLED: f32 = 0.2;
/// Pour: the table under the receiver extends this far beyond it, metres.
pub const TABLE_MARGIN_M: f32 = 0.05;
/// Pour: particles this far below the table are spilled and dropped, metres.
pub const LOST_BELOW_M: f32 = 0.5;

/// Pound: a contact gap of at most this counts as touching, metres.
pub const TOUCH_M: f32 = 0.003;
/// Pound: the strike goes on straight down past the goal by at most this, metres.
pub const POUND_FOLLOW_M: f32 = 0.05;
/// Pound: the head meets the target from above: the direction from the target's
/// contact point to the head's has a z of at least this (60 degrees from vertical).
pub const STRIKE_MIN_NZ: f32 = 0.5;
/// Pound: the top is what a vertical ray from above meets first, within this, metres.
pub const TOP_ENVELOPE_M: f32 = 0.005;
/// Pound: the striking face is the head's lowest part, up to this above its lowest
/// point at the contact (an edge of the face counts), metres.
pub const STRIKE_FACE_M: f32 = 0.005;
/// Pound: the head's lowest point is taken within this horizontal distance of the
/// contact, metres.
pub const STRIKE_FACE_NEAR_M: f32 = 0.015;

/// Place: the object must come to rest within this after release, seconds.
pub const PLACE_SETTLE_S: f32 = 2.0;
/// Place: at rest means slower than these for [`SETTLED_FOR_S`].
pub const SETTLED_LINVEL_M_S: f32 = 0.01;
pub const SETTLED_ANGVEL_RAD_S: f32 = 0.1;
pub const SETTLED_FOR_S: f32 = 0.2;
/// Place: a tilt above this is a topple, degrees.
pub const TOPPLE_DEG: f32 = 20.0;
/// Place: a release more than this above where the object comes to rest is a drop,
/// not a placement (a few centimetres is what a gripper letting go costs), metres.
pub const RELEASE_DROP_M: f32 = 0.05;
/// Place: friction of the plate and the placed object.
pub const PLACE_FRICTION: f32 = 0.6;
