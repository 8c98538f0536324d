//! Task success checked by physics (the paper's Table III analogue): a plan for a test
//! scene (from the network, as `mechknow infer` makes it, or from the scene's ground
//! truth states) is executed with rapier on the scene's real meshes, and the outcome
//! is judged per task.
//!
//! - [`world`]: the scene's catalogue meshes rebuilt and placed exactly as generated,
//!   with part labels, geometric queries and colliders.
//! - [`tasks`]: one execution and judgement per task (pour, pound, place, grasp).
//! - [`trials`]: drawing test scenes, planning, running and counting.
//!
//! Execution: the moving object is rigidly attached to the hand at the plan's grasp
//! and follows the dense hand path as a kinematic body, timed at
//! [`CARRY_SPEED_M_S`] / [`CARRY_TURN_RAD_S`]; the associated object is static where
//! the scene placed it. Every tolerance is a constant below.
//!
//! Sits beside `infer`: it uses `data`, `infer` and `io`; nothing below uses it.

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
/// The straight approach checked before a grasp, metres along the hand's +z.
pub const APPROACH_M: f32 = 0.15;

/// Pour: particle radius, metres.
pub const PARTICLE_RADIUS_M: f32 = 0.0025;
/// Pour: particles put in the pourer (its lowest cavity cells).
pub const PARTICLES: usize = 240;
/// Pour: fewer cavity cells than this and the pourer is too small to test.
pub const MIN_PARTICLES: usize = 200;
/// Pour: particles settle this long before the pourer moves, seconds.
pub const POUR_SETTLE_S: f32 = 0.3;
/// Pour: the pourer holds the goal pose this long, seconds.
pub const POUR_HOLD_S: f32 = 2.5;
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
/// Pound: the target's top is the band this far below its highest point, metres.
pub const TOP_BAND_M: f32 = 0.01;
/// Pound: the striking face points down: its normal's z at most this.
pub const STRIKE_FACE_MAX_NZ: f32 = -0.5;

/// Place: the object must come to rest within this after release, seconds.
pub const PLACE_SETTLE_S: f32 = 2.0;
/// Place: at rest means slower than these for [`SETTLED_FOR_S`].
pub const SETTLED_LINVEL_M_S: f32 = 0.01;
pub const SETTLED_ANGVEL_RAD_S: f32 = 0.1;
pub const SETTLED_FOR_S: f32 = 0.2;
/// Place: a tilt above this is a topple, degrees.
pub const TOPPLE_DEG: f32 = 20.0;
/// Place: sinking more than this below the release height is falling off, metres.
pub const REST_DROP_M: f32 = 0.03;
/// Place: friction of the plate and the placed object.
pub const PLACE_FRICTION: f32 = 0.6;
