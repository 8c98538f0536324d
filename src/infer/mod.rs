//! Inference post-processing (paper Sec. III-C and IV-D): fusing the two network
//! heads into a function decision and object states, and turning those states into
//! a `hand_palm_link` path for the Toyota HSR.
//!
//! Everything here is plain Rust on the CPU and works on [`NetworkOutput`]s, so it can
//! be driven by hand-made outputs before a trained network exists.
//!
//! Units and conventions used throughout the module:
//! - lengths in metres, angles in radians (step limits are also given in metres/radians);
//! - a [`Pose`] is the pose of a child frame in a reference frame: `position` is the
//!   child origin in reference coordinates, `orientation` the unit quaternion rotating
//!   child axes into reference axes (serialised as `[x, y, z, w]`);
//! - fusion is frame-agnostic: its poses are in the frame of the network input. The
//!   scenes are loaded in the head camera's optical frame [`CAMERA_FRAME`] (z forward,
//!   x right, y down); [`run()`] maps them into the gravity-aligned [`BASE_FRAME`] (the
//!   frame of the training scenes) before the network, and [`trajectory::plan_in`]
//!   takes that frame as a parameter and reports everything in both frames
//!   ([`trajectory::plan`] and [`plan`] assume camera-frame outputs).
//!
//! Inputs: [`input::load_scene`] (clouds per object, an instance-labelled cloud, or an
//! RGB-D frame with masks) and [`candidates::pair_input`] (the resampled network input
//! of each ordered object pair or single object from [`candidates::candidates`]).
//!
//! Entry points: [`fusion::fuse`] (pair or single-object pass), [`fusion::grasp_pose`]
//! (second pass on the moving object alone), [`trajectory::plan`] (hand waypoints and the
//! dense path), [`plan`] (both steps in one call), and the whole pipeline with a
//! trained network: [`run::Inference`] / [`run()`] (candidates, ranking, second
//! grasp pass, plan).

pub mod candidates;
pub mod chain;
pub mod fusion;
pub mod icp;
pub mod input;
pub mod run;
pub mod trajectory;

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

pub use fusion::{
    fuse, fuse_with, grasp_pose, grasp_pose_with, ClassCounts, FusionConfig, FusionOutcome,
    GraspAnchor, ObjectRole, PlaceFit, VocabClass,
};
pub use run::{run, InferOptions, Inference, InferenceResult};
pub use trajectory::{
    camera_pose_in_base, neutral_camera_pose, FramedPose, PlanFrame, PlanResult, PosesInFrame,
    StepLimits, TrajectoryConfig,
};

/// The HSR head RGB-D camera, optical convention (z forward, x right, y down).
/// Network inputs and outputs are expressed in this frame.
pub const CAMERA_FRAME: &str = "head_rgbd_sensor_link";
/// The HSR base on the floor; default reference frame of `move_end_effector_pose`.
pub const BASE_FRAME: &str = "base_footprint";
/// The HSR end-effector frame (+z is the approach direction).
pub const HAND_FRAME: &str = "hand_palm_link";

/// The built-in function classes and their count (defined in [`crate::vocab`],
/// re-exported here where they were first defined).
pub use crate::vocab::{Function, NUM_CLASSES};

/// Raw outputs of one forward pass of the two-branch network for one input cloud.
/// Frames are written as [`CAMERA_FRAME`] below; any frame works as long as points and
/// offsets share it (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetworkOutput {
    /// Input points in [`CAMERA_FRAME`], metres: `[x, y, z, activated]`, where
    /// `activated >= 0.5` marks the activated object and `< 0.5` the associated one.
    pub points: Vec<[f32; 4]>,
    /// Per-point argmax of the function head (class ids, see [`Function`]); one per point.
    pub labels: Vec<u8>,
    /// Offset-pose head: 3 states x `(x, y, z, qx, qy, qz, qw)`. The position is relative
    /// to the centroid of the anchoring function part (metres, [`CAMERA_FRAME`] axes);
    /// the quaternion is the absolute orientation in [`CAMERA_FRAME`] (need not be unit).
    pub offsets: [[f32; 7]; 3],
}

/// Everything that can go wrong in fusion and trajectory generation. Never a panic.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InferError {
    #[error("network output has no points")]
    EmptyCloud,
    #[error("network output has {points} points but {labels} labels")]
    LabelCountMismatch { points: usize, labels: usize },
    #[error("all {count} points have a non-finite coordinate or activated flag")]
    NoFinitePoints { count: usize },
    #[error("point {index}: class id {id} is not a function class of the network's vocabulary (0..=4 for the built-in five)")]
    InvalidClassId { index: usize, id: u8 },
    #[error("{what}: quaternion [x, y, z, w] = {q:?} is zero or not finite")]
    InvalidQuaternion { what: String, q: [f32; 4] },
    #[error("{what}: position {p:?} is not finite")]
    NonFinitePosition { what: String, p: [f32; 3] },
    #[error(
        "{function:?}: no points of that class on the {object:?} object to anchor state {state}"
    )]
    EmptyFunctionPart {
        function: Function,
        object: ObjectRole,
        /// 1-based state index (S1, S2, S3).
        state: usize,
    },
    #[error("{class}: no points of that class on the {object:?} object to anchor state {state}")]
    EmptyClassPart {
        /// The added class's name (e.g. `contain`).
        class: String,
        object: ObjectRole,
        /// 1-based state index (S1, S2, S3).
        state: usize,
    },
    #[error("{function:?} moves an object: a grasp pose from the second network pass is required")]
    MissingGraspPose { function: Function },
    #[error(
        "step limits must be finite and > 0, got {max_translation_m} m / {max_rotation_rad} rad"
    )]
    InvalidStep {
        max_translation_m: f32,
        max_rotation_rad: f32,
    },
    #[error("{joint} = {value} is not finite or outside its limits [{min}, {max}]")]
    JointOutOfRange {
        joint: &'static str,
        value: f32,
        min: f32,
        max: f32,
    },
}

impl From<InferError> for crate::Error {
    fn from(e: InferError) -> Self {
        crate::Error::Invalid(e.to_string())
    }
}

/// Result alias of this module.
pub type InferResult<T> = std::result::Result<T, InferError>;

/// A rigid transform: the pose of a child frame in a reference frame (see module docs).
/// Construct through [`Pose::new`] (validates and normalises) so that the orientation is
/// always a finite unit quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "PoseRepr", into = "PoseRepr")]
pub struct Pose {
    /// Child origin in the reference frame, metres.
    pub position: Vec3,
    /// Unit quaternion, child axes -> reference axes.
    pub orientation: Quat,
}

/// JSON form of a pose: `position: [x, y, z]`, `orientation: [x, y, z, w]`.
#[derive(Serialize, Deserialize)]
struct PoseRepr {
    position: [f32; 3],
    orientation: [f32; 4],
}

impl From<Pose> for PoseRepr {
    fn from(p: Pose) -> Self {
        PoseRepr {
            position: p.position.to_array(),
            orientation: p.orientation.to_array(),
        }
    }
}

impl TryFrom<PoseRepr> for Pose {
    type Error = InferError;
    fn try_from(r: PoseRepr) -> InferResult<Pose> {
        Pose::new(
            Vec3::from_array(r.position),
            Quat::from_array(r.orientation),
            "pose",
        )
    }
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        position: Vec3::ZERO,
        orientation: Quat::IDENTITY,
    };

    /// Validates and normalises: the position must be finite, the quaternion finite and
    /// non-zero (length > 1e-6); a quaternion already unit to f32 precision is kept as is. `what` names the pose in the error.
    pub fn new(position: Vec3, orientation: Quat, what: &str) -> InferResult<Pose> {
        if !position.is_finite() {
            return Err(InferError::NonFinitePosition {
                what: what.to_string(),
                p: position.to_array(),
            });
        }
        Ok(Pose {
            position,
            orientation: normalize_quat(orientation, what)?,
        })
    }

    /// From a 7-vector `(x, y, z, qx, qy, qz, qw)`, validated as in [`Pose::new`].
    pub fn from_array7(v: &[f32; 7], what: &str) -> InferResult<Pose> {
        Pose::new(
            Vec3::new(v[0], v[1], v[2]),
            Quat::from_xyzw(v[3], v[4], v[5], v[6]),
            what,
        )
    }

    /// `(x, y, z, qx, qy, qz, qw)`.
    pub fn to_array7(&self) -> [f32; 7] {
        let (p, q) = (self.position, self.orientation);
        [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
    }

    /// The inverse transform (reference-in-child).
    pub fn inverse(&self) -> Pose {
        let q = self.orientation.conjugate();
        Pose {
            position: -(q * self.position),
            orientation: q,
        }
    }

    /// Composition `self * other`: if `self` is B-in-A and `other` is C-in-B, the
    /// result is C-in-A. The quaternion is renormalised against drift.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            position: self.position + self.orientation * other.position,
            orientation: (self.orientation * other.orientation).normalize(),
        }
    }

    /// Maps a point from child to reference coordinates.
    pub fn transform_point(&self, p: Vec3) -> Vec3 {
        self.position + self.orientation * p
    }
}

impl std::ops::Mul<Pose> for Pose {
    type Output = Pose;
    fn mul(self, rhs: Pose) -> Pose {
        self.compose(&rhs)
    }
}

/// Normalises `q`, rejecting zero-length and non-finite quaternions.
pub(crate) fn normalize_quat(q: Quat, what: &str) -> InferResult<Quat> {
    let len2 = q.length_squared();
    if !q.is_finite() || !len2.is_finite() || len2 <= 1e-12 {
        return Err(InferError::InvalidQuaternion {
            what: what.to_string(),
            q: q.to_array(),
        });
    }
    // Already unit to f32 precision: keep the exact bits (stable JSON round trips).
    if (len2 - 1.0).abs() <= 4.0 * f32::EPSILON {
        return Ok(q);
    }
    Ok(q / len2.sqrt())
}

/// Fusion followed by trajectory generation in one call.
///
/// `grasp_in_camera` is the `hand_palm_link` grasp pose of the moving object from the
/// second network pass ([`fusion::grasp_pose`]), in [`CAMERA_FRAME`]; it is required for
/// pour / pound / support and ignored for grasp and no function.
pub fn plan(
    output: &NetworkOutput,
    grasp_in_camera: Option<&Pose>,
    fusion_config: &FusionConfig,
    trajectory_config: &TrajectoryConfig,
) -> InferResult<PlanResult> {
    let outcome = fusion::fuse(output, fusion_config)?;
    trajectory::plan(&outcome, grasp_in_camera, trajectory_config)
}
