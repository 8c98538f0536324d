//! HSR trajectory generation (paper Sec. IV-D, `shared/reference/hsr.md`).
//!
//! The robot grasps the moving object at the predicted grasp pose `G` (a pose of
//! `hand_palm_link` in the camera frame). With the object's start state `S1`, the hand
//! pose in the object's (function-part) frame is `S1^-1 * G`; it stays fixed while the
//! object is carried, so the hand pose for every state is `H_i = S_i * (S1^-1 * G)`
//! (hence `H_1 = G`). Consecutive hand poses are joined by linear interpolation of the
//! position and slerp of the orientation, with a step of at most
//! [`StepLimits::max_translation_m`] and [`StepLimits::max_rotation_rad`]; every waypoint
//! is copied exactly into the dense path.
//!
//! All poses are produced in the camera frame [`CAMERA_FRAME`] and, through the camera's
//! pose in [`BASE_FRAME`] ([`neutral_camera_pose`] by default, or
//! [`camera_pose_in_base`] for another head configuration), in `base_footprint`.

use std::f32::consts::FRAC_PI_2;

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

use super::fusion::{ClassCounts, FusionOutcome, ObjectRole, VocabClass};
use super::{Function, InferError, InferResult, Pose, BASE_FRAME, CAMERA_FRAME};

/// Maximum step between consecutive poses of the dense path.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepLimits {
    /// Metres (default 0.01).
    pub max_translation_m: f32,
    /// Radians (default 2 degrees).
    pub max_rotation_rad: f32,
}

impl Default for StepLimits {
    fn default() -> Self {
        StepLimits {
            max_translation_m: 0.01,
            max_rotation_rad: 2f32.to_radians(),
        }
    }
}

impl StepLimits {
    fn validate(&self) -> InferResult<()> {
        let ok = |v: f32| v.is_finite() && v > 0.0;
        if ok(self.max_translation_m) && ok(self.max_rotation_rad) {
            Ok(())
        } else {
            Err(InferError::InvalidStep {
                max_translation_m: self.max_translation_m,
                max_rotation_rad: self.max_rotation_rad,
            })
        }
    }
}

/// Trajectory parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryConfig {
    pub step: StepLimits,
    /// Pose of [`CAMERA_FRAME`] (optical) in [`BASE_FRAME`].
    pub camera_in_base: Pose,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        TrajectoryConfig {
            step: StepLimits::default(),
            camera_in_base: neutral_camera_pose(),
        }
    }
}

// HSR head chain (hsr.md, from hsrb4s.urdf), metres / radians.
const TORSO_LIFT_Z: f32 = 0.752;
const HEAD_TILT_X: f32 = 0.02;
const SENSOR_XYZ: [f32; 3] = [-0.079796, 0.022, 0.215172];
const HEAD_PAN_LIMITS: (f32, f32) = (-3.84, 1.75);
const HEAD_TILT_LIMITS: (f32, f32) = (-1.57, 0.52);
const ARM_LIFT_LIMITS: (f32, f32) = (0.0, 0.69);

/// URDF `rpy`: fixed-axis roll about x, then pitch about y, then yaw about z,
/// i.e. `Rz(yaw) * Ry(pitch) * Rx(roll)`.
fn urdf_rpy(roll: f32, pitch: f32, yaw: f32) -> Quat {
    Quat::from_rotation_z(yaw) * Quat::from_rotation_y(pitch) * Quat::from_rotation_x(roll)
}

fn check_joint(joint: &'static str, value: f32, (min, max): (f32, f32)) -> InferResult<()> {
    if value.is_finite() && (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(InferError::JointOutOfRange {
            joint,
            value,
            min,
            max,
        })
    }
}

/// Pose of `head_rgbd_sensor_link` (optical: z forward, x right, y down) in
/// `base_footprint` for the given joint values (radians, radians, metres), from the hsr.md
/// chain: `base_footprint -> torso_lift (z 0.752 + arm_lift / 2) -> head_pan (about z)
/// -> head_tilt (x 0.02, about -y) -> sensor (xyz (-0.079796, 0.022, 0.215172),
/// rpy (-pi/2, 0, -pi/2))`. Joint values outside the URDF limits are an error.
pub fn camera_pose_in_base(head_pan: f32, head_tilt: f32, arm_lift: f32) -> InferResult<Pose> {
    check_joint("head_pan_joint", head_pan, HEAD_PAN_LIMITS)?;
    check_joint("head_tilt_joint", head_tilt, HEAD_TILT_LIMITS)?;
    check_joint("arm_lift_joint", arm_lift, ARM_LIFT_LIMITS)?;
    let torso = Pose {
        position: Vec3::new(0.0, 0.0, TORSO_LIFT_Z + 0.5 * arm_lift),
        orientation: Quat::IDENTITY,
    };
    let pan = Pose {
        position: Vec3::ZERO,
        orientation: Quat::from_rotation_z(head_pan),
    };
    let tilt = Pose {
        position: Vec3::new(HEAD_TILT_X, 0.0, 0.0),
        orientation: Quat::from_axis_angle(Vec3::NEG_Y, head_tilt),
    };
    let sensor = Pose {
        position: Vec3::from_array(SENSOR_XYZ),
        orientation: urdf_rpy(-FRAC_PI_2, 0.0, -FRAC_PI_2),
    };
    Ok(torso * pan * tilt * sensor)
}

/// Camera pose in `base_footprint` with head pan, head tilt and arm lift at 0: origin at
/// (-0.0598, 0.022, 0.9672), camera +z along base +x, camera +x along base -y.
pub fn neutral_camera_pose() -> Pose {
    // Zero joints are within all limits, so this cannot fail; fall back to the
    // closed form anyway rather than panicking.
    camera_pose_in_base(0.0, 0.0, 0.0).unwrap_or(Pose {
        position: Vec3::new(
            HEAD_TILT_X + SENSOR_XYZ[0],
            SENSOR_XYZ[1],
            TORSO_LIFT_Z + SENSOR_XYZ[2],
        ),
        orientation: urdf_rpy(-FRAC_PI_2, 0.0, -FRAC_PI_2),
    })
}

/// Hand (`hand_palm_link`) poses for the object states: `H_i = S_i * (S1^-1 * grasp)`,
/// all in the frame of the inputs. Empty `states` gives an empty list.
pub fn hand_waypoints(grasp: &Pose, states: &[Pose]) -> Vec<Pose> {
    let Some(start) = states.first() else {
        return Vec::new();
    };
    let hand_in_object = start.inverse() * *grasp;
    states.iter().map(|s| *s * hand_in_object).collect()
}

/// Number of equal segments between `a` and `b` so that both step limits hold.
fn segments(a: &Pose, b: &Pose, step: &StepLimits) -> usize {
    let dist = a.position.distance(b.position);
    let angle = a.orientation.angle_between(b.orientation);
    let n_t = (dist / step.max_translation_m).ceil();
    let n_r = (angle / step.max_rotation_rad).ceil();
    // Both are finite and >= 0 for validated poses and limits; cap absurd counts.
    n_t.max(n_r).clamp(1.0, 1e7) as usize
}

/// Dense path through `waypoints`: linear position and slerp orientation per segment,
/// with at most `step` between consecutive poses. Every waypoint appears exactly (bit for
/// bit) in the output, in order; the output has one pose for one waypoint, none for none.
pub fn interpolate(waypoints: &[Pose], step: &StepLimits) -> InferResult<Vec<Pose>> {
    step.validate()?;
    let mut path = Vec::new();
    for pair in waypoints.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        let n = segments(a, b, step);
        path.push(*a);
        for k in 1..n {
            let t = k as f32 / n as f32;
            path.push(Pose {
                position: a.position.lerp(b.position, t),
                orientation: a.orientation.slerp(b.orientation, t).normalize(),
            });
        }
    }
    if let Some(last) = waypoints.last() {
        path.push(*last);
    }
    Ok(path)
}

/// A pose together with the name of its reference frame (the frame it is expressed in).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramedPose {
    /// Reference frame, e.g. `head_rgbd_sensor_link` or `base_footprint`.
    pub frame: String,
    #[serde(flatten)]
    pub pose: Pose,
}

impl FramedPose {
    pub fn new(frame: &str, pose: Pose) -> Self {
        FramedPose {
            frame: frame.to_string(),
            pose,
        }
    }
}

/// All poses of a plan in one reference frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PosesInFrame {
    /// Object states S1, S2, ...: poses of the moving object's function part.
    pub object_states: Vec<FramedPose>,
    /// `hand_palm_link` grasp pose of the moving object (`None` for no function).
    pub grasp: Option<FramedPose>,
    /// `hand_palm_link` pose for each object state.
    pub hand_waypoints: Vec<FramedPose>,
    /// `hand_palm_link` path through the waypoints within the step limits.
    pub dense_path: Vec<FramedPose>,
}

impl PosesInFrame {
    fn build(
        frame: &str,
        map: impl Fn(&Pose) -> Pose,
        states: &[Pose],
        grasp: Option<&Pose>,
        waypoints: &[Pose],
        path: &[Pose],
    ) -> Self {
        let framed = |poses: &[Pose]| {
            poses
                .iter()
                .map(|p| FramedPose::new(frame, map(p)))
                .collect()
        };
        PosesInFrame {
            object_states: framed(states),
            grasp: grasp.map(|g| FramedPose::new(frame, map(g))),
            hand_waypoints: framed(waypoints),
            dense_path: framed(path),
        }
    }
}

/// The serialisable result of fusion + trajectory generation (the plan JSON).
///
/// In the JSON, `function` is the decided class's name; an added class (e.g.
/// `contain`) also writes `rule`, the built-in function it follows, and `class_id`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(into = "PlanResultRepr", try_from = "PlanResultRepr")]
pub struct PlanResult {
    /// The decided function, or for an added class the built-in one whose rules it
    /// follows.
    pub function: Function,
    /// The decided class when a vocabulary adds it; `None` for the built-in ones.
    pub class: Option<VocabClass>,
    /// Confidence: predicted points per class.
    pub counts: ClassCounts,
    /// The object the robot manipulates (`None` for no function).
    pub moving_object: Option<ObjectRole>,
    /// Pose of the camera (`head_rgbd_sensor_link`) in `base_footprint` used for `base`.
    pub camera_in_base: FramedPose,
    /// Everything in the camera frame.
    pub camera: PosesInFrame,
    /// Everything in `base_footprint`.
    pub base: PosesInFrame,
}

/// JSON form of [`PlanResult`]: the class name under `function`.
#[derive(Serialize, Deserialize)]
struct PlanResultRepr {
    function: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    rule: Option<Function>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    class_id: Option<u8>,
    counts: ClassCounts,
    moving_object: Option<ObjectRole>,
    camera_in_base: FramedPose,
    camera: PosesInFrame,
    base: PosesInFrame,
}

impl From<PlanResult> for PlanResultRepr {
    fn from(p: PlanResult) -> Self {
        PlanResultRepr {
            function: p.class_name().to_string(),
            rule: p.class.as_ref().map(|_| p.function),
            class_id: p.class.as_ref().map(|c| c.id),
            counts: p.counts,
            moving_object: p.moving_object,
            camera_in_base: p.camera_in_base,
            camera: p.camera,
            base: p.base,
        }
    }
}

impl TryFrom<PlanResultRepr> for PlanResult {
    type Error = String;
    fn try_from(r: PlanResultRepr) -> std::result::Result<PlanResult, String> {
        let (function, class) = match (Function::from_name(&r.function), r.rule, r.class_id) {
            (Some(f), None, None) => (f, None),
            (None, Some(rule), Some(id)) => (
                rule,
                Some(VocabClass {
                    id,
                    name: r.function,
                }),
            ),
            _ => {
                return Err(format!(
                    "plan: function '{}' is neither a built-in function (without rule and class_id) nor an added class with both",
                    r.function
                ))
            }
        };
        Ok(PlanResult {
            function,
            class,
            counts: r.counts,
            moving_object: r.moving_object,
            camera_in_base: r.camera_in_base,
            camera: r.camera,
            base: r.base,
        })
    }
}

impl PlanResult {
    /// The decided class's name: the added class's, else the built-in function's.
    pub fn class_name(&self) -> &str {
        self.class
            .as_ref()
            .map_or(self.function.name(), |c| c.name.as_str())
    }

    /// Pretty-printed JSON.
    pub fn to_json_pretty(&self) -> serde_json::Result<String> {
        serde_json::to_string_pretty(self)
    }
}

/// The frame a fusion outcome and its grasp pose are expressed in: the frame of the
/// network input they were computed from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanFrame {
    /// [`CAMERA_FRAME`] (points as loaded).
    Camera,
    /// [`BASE_FRAME`] (points mapped through `camera_in_base`, gravity-aligned).
    Base,
}

impl PlanFrame {
    /// The frame's name ([`CAMERA_FRAME`] or [`BASE_FRAME`]).
    pub fn name(self) -> &'static str {
        match self {
            PlanFrame::Camera => CAMERA_FRAME,
            PlanFrame::Base => BASE_FRAME,
        }
    }
}

/// Hand waypoints and the dense path for a fusion outcome (camera-frame inputs);
/// [`plan_in`] with [`PlanFrame::Camera`].
///
/// - pour / pound / support: `grasp_in_camera` (from [`super::fusion::grasp_pose`]) is
///   required; waypoints are [`hand_waypoints`] over the states.
/// - grasp: the fused state is the grasp pose; the only waypoint is that pose
///   (`grasp_in_camera` is ignored).
/// - no function: empty lists, no grasp.
pub fn plan(
    outcome: &FusionOutcome,
    grasp_in_camera: Option<&Pose>,
    config: &TrajectoryConfig,
) -> InferResult<PlanResult> {
    plan_in(outcome, grasp_in_camera, PlanFrame::Camera, config)
}

/// As [`plan`], for an outcome and grasp pose expressed in `frame`. Waypoints and the
/// path are computed in `frame` (rigid maps commute with lerp and slerp) and reported
/// in both frames through `config.camera_in_base`.
pub fn plan_in(
    outcome: &FusionOutcome,
    grasp: Option<&Pose>,
    frame: PlanFrame,
    config: &TrajectoryConfig,
) -> InferResult<PlanResult> {
    config.step.validate()?;
    let camera_in_base = Pose::new(
        config.camera_in_base.position,
        config.camera_in_base.orientation,
        "camera pose in base_footprint",
    )?;
    let grasp = match outcome.function {
        Function::NoFunction => None,
        Function::Grasp => outcome.states.first().copied(),
        f => {
            let g = grasp.ok_or(InferError::MissingGraspPose { function: f })?;
            Some(Pose::new(g.position, g.orientation, "grasp pose")?)
        }
    };
    let waypoints = match (&grasp, outcome.function) {
        (Some(g), Function::Grasp) => vec![*g],
        (Some(g), _) => hand_waypoints(g, &outcome.states),
        (None, _) => Vec::new(),
    };
    let path = interpolate(&waypoints, &config.step)?;
    let (to_camera, to_base) = match frame {
        PlanFrame::Camera => (Pose::IDENTITY, camera_in_base),
        PlanFrame::Base => (camera_in_base.inverse(), Pose::IDENTITY),
    };
    let build = |name: &str, map: Pose| {
        // The identity keeps the input poses bit for bit.
        let is_identity = map == Pose::IDENTITY;
        PosesInFrame::build(
            name,
            |p| if is_identity { *p } else { map * *p },
            &outcome.states,
            grasp.as_ref(),
            &waypoints,
            &path,
        )
    };
    Ok(PlanResult {
        function: outcome.function,
        class: outcome.class.clone(),
        counts: outcome.counts.clone(),
        moving_object: outcome.moving_object,
        camera_in_base: FramedPose::new(BASE_FRAME, camera_in_base),
        camera: build(CAMERA_FRAME, to_camera),
        base: build(BASE_FRAME, to_base),
    })
}
