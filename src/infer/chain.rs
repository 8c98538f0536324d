//! The contain sequence of the paper's Sec. IV-E as inference steps on clouds in the
//! gravity-aligned [`BASE_FRAME`]: what `mechknow chain contain` runs (it adds the
//! camera frame, the straight hand motions, the JSON and the PNG) and what the contain
//! trials of `mechknow success` run on rebuilt scenes.
//!
//! 1. **Grasp the closed drawer**: inference on the closed drawer's cloud alone (one
//!    object: its grasp), which puts `hand_palm_link` on the handle (pose `H0`).
//! 2. **Open**: the drawer's outward axis `u` ([`pull_direction`], or given); the hand
//!    pulls `H0 -> H0 + d u`.
//! 3. **Crop**: the open drawer's cloud is cropped (`io::crop::crop_box`) to the box
//!    the pull exposed ([`open_drawer_box`]), so that the network sees the drawer's
//!    interior and not the cabinet around it.
//! 4. **Contain**: inference on the pair (cropped drawer activated, case associated):
//!    the network's `contain` class, fused by its built-in rule (support: the case
//!    moves into the drawer), gives the case's grasp and the hand path.
//!
//! # The drawer's axis
//! [`pull_direction`] estimates `u` from the closed drawer's cloud and the handle
//! position `h` (the grasp of step 1): a drawer slides out along the normal of the
//! front it shares with its cabinet, and the handle sits on that front. Among the
//! points within [`FACE_RADIUS_M`] of `h`, a RANSAC plane fit (deterministic draws)
//! finds the vertical face with the most points within [`FACE_INLIER_M`] (planes
//! tilted more than [`FACE_MAX_TILT_DEG`] from vertical, the cabinet's top, are not
//! candidates); its normal, made horizontal from a line fit of its points seen from
//! above, is signed away from the cloud's centroid (the top and sides a camera sees
//! lie behind the front). The cloud's own principal axes are no guide: a view shows
//! the front, the top and one side, an L in plan that turns them by up to 45 degrees
//! from a cabinet's width and depth.

use glam::Vec3;

use super::fusion::plan_axis;
use super::input::{ObjectCloud, SceneObjects, MIN_OBJECT_POINTS};
use super::run::{InferOptions, Inference, InferenceResult};
use super::{PlaceFit, Pose, BASE_FRAME};
use crate::gpu::Gpu;
use crate::io::cloud::PointCloud;
// The box and its constants live in `data::drawer`, where the generator crops its
// open drawers with the same function.
pub use crate::data::drawer::{
    horizontal_unit, open_drawer_box, CROP_MARGIN_M, FRONT_QUANTILE, FRONT_SKIP_M, HANDLE_RADIUS_M,
};
use crate::io::crop::{crop_box, CropBox};
use crate::vocab::Vocabulary;
use crate::Error;

/// The class the contain step needs in the model's vocabulary.
pub const CONTAIN_CLASS: &str = "contain";
/// How step 4 puts the case down unless told: the network's goal set upright, on
/// the drawer's floor and along its interior. On the held-out drawers it beats the
/// regressed states (docs/knowledge.md, "Putting the case down").
pub const CONTAIN_PLACE_FIT: PlaceFit = PlaceFit::Aligned;
/// The front face is sought among the points this close to the handle, metres
/// (within a catalogue cabinet's half width and height, so the sides stay out).
pub const FACE_RADIUS_M: f32 = 0.12;
/// A point this close to a candidate plane supports it, metres (the sensor noise
/// and the splat of a rendered view are a few millimetres).
pub const FACE_INLIER_M: f32 = 0.006;
/// A candidate front's normal is at most this far from horizontal, degrees.
pub const FACE_MAX_TILT_DEG: f32 = 30.0;
/// Planes drawn through three neighbours of the handle.
pub const FACE_DRAWS: usize = 256;
/// The front face needs at least this many points.
pub const FACE_MIN_POINTS: usize = 30;
/// The front must lie this far in front of the cloud's centroid to give its side.
pub const FACE_SIDE_M: f32 = 0.005;

/// Whether a vocabulary has the contain class the chain needs.
pub fn has_contain(vocabulary: &Vocabulary) -> bool {
    vocabulary.functions.iter().any(|f| f == CONTAIN_CLASS)
}

/// The drawer's outward axis (unit, horizontal) from its closed cloud and the handle,
/// both in a gravity-aligned frame: the normal of the front face next to the handle
/// (module docs).
pub fn pull_direction(closed: &[[f32; 3]], handle: Vec3) -> crate::Result<Vec3> {
    front_face(closed, handle).map(|(u, _)| u)
}

/// [`pull_direction`]'s axis `u` and the mean of the front face's points.
fn front_face(closed: &[[f32; 3]], handle: Vec3) -> crate::Result<(Vec3, Vec3)> {
    use rand::{RngExt, SeedableRng};
    if closed.is_empty() {
        return Err(Error::Invalid("drawer axis: the cloud is empty".into()));
    }
    let fix = "pass --pull-direction x,y,z (base_footprint)";
    let near: Vec<Vec3> = closed
        .iter()
        .map(|p| Vec3::from(*p))
        .filter(|p| p.distance(handle) < FACE_RADIUS_M)
        .collect();
    let max_tilt_sin = FACE_MAX_TILT_DEG.to_radians().sin();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0x00d0_a11e);
    let mut best: Option<(usize, Vec3, Vec3)> = None;
    let draws = if near.len() >= FACE_MIN_POINTS {
        FACE_DRAWS
    } else {
        0
    };
    for _ in 0..draws {
        let [a, b, c] = std::array::from_fn(|_| near[rng.random_range(0..near.len())]);
        let Some(n) = (b - a).cross(c - a).try_normalize() else {
            continue;
        };
        if n.z.abs() > max_tilt_sin {
            continue;
        }
        let count = near
            .iter()
            .filter(|p| n.dot(**p - a).abs() < FACE_INLIER_M)
            .count();
        if best.is_none_or(|(k, _, _)| count > k) {
            best = Some((count, n, a));
        }
    }
    let Some((count, n, a)) = best.filter(|(k, _, _)| *k >= FACE_MIN_POINTS) else {
        return Err(Error::Invalid(format!(
            "drawer axis: no vertical face of at least {FACE_MIN_POINTS} points within {FACE_RADIUS_M} m of the handle {:?} ({} points there), so the drawer's front is not seen; check the handle grasp or {fix}",
            handle.to_array(),
            near.len()
        )));
    };
    // The face seen from above is a line; its normal there is the horizontal axis.
    let face: Vec<Vec3> = near
        .iter()
        .copied()
        .filter(|p| n.dot(*p - a).abs() < FACE_INLIER_M)
        .collect();
    let m = face.iter().sum::<Vec3>() / count as f32;
    // A face of coincident points (no line) faces nowhere; take +x's normal then.
    let theta = plan_axis(face.iter().copied()).map_or(0.0, |(theta, _)| theta);
    let u = Vec3::new(-theta.sin(), theta.cos(), 0.0);
    let c = closed.iter().map(|p| Vec3::from(*p)).sum::<Vec3>() / closed.len() as f32;
    let ahead = u.dot(m - c);
    if ahead.abs() < FACE_SIDE_M {
        return Err(Error::Invalid(format!(
            "drawer axis: the front face next to the handle passes within {FACE_SIDE_M} m of the cloud's centroid {:?} (the cloud shows no top or side behind it), so its outward side is unknown; {fix}",
            c.to_array()
        )));
    }
    Ok((if ahead < 0.0 { -u } else { u }, m))
}

/// Points off the front plane by more than this are a handle's relief, metres.
pub const RELIEF_MIN_M: f32 = 0.004;
/// A recess is at most this deep (a finger pocket), metres.
pub const RECESS_MAX_M: f32 = 0.015;
/// A protrusion reaches at most this far out (a bar or a knob), metres.
pub const PROTRUSION_MAX_M: f32 = 0.05;
/// Relief is sought this far across the front from the network's grasp, metres.
pub const RELIEF_RADIUS_M: f32 = 0.03;
/// Fewer relief points than this leave the network's grasp as it is.
pub const RELIEF_MIN_POINTS: usize = 10;

/// The centroid of the closed drawer's relief next to `grasp`: the points within
/// [`RELIEF_RADIUS_M`] of it across the front (`u` and `face`: the axis of
/// [`pull_direction`] and a point of the front plane) that stand
/// out of the front plane by [`RELIEF_MIN_M`] to [`PROTRUSION_MAX_M`], or lie in it by
/// [`RELIEF_MIN_M`] to [`RECESS_MAX_M`]. `None` with fewer than [`RELIEF_MIN_POINTS`].
pub fn relief_centroid(closed: &[[f32; 3]], grasp: Vec3, u: Vec3, face: Vec3) -> Option<Vec3> {
    let relief: Vec<Vec3> = closed
        .iter()
        .map(|p| Vec3::from(*p))
        .filter(|p| {
            let d = u.dot(*p - face);
            let across = (*p - grasp) - u * u.dot(*p - grasp);
            across.length() < RELIEF_RADIUS_M
                && ((RELIEF_MIN_M..=PROTRUSION_MAX_M).contains(&d)
                    || (RELIEF_MIN_M..=RECESS_MAX_M).contains(&-d))
        })
        .collect();
    (relief.len() >= RELIEF_MIN_POINTS).then(|| relief.iter().sum::<Vec3>() / relief.len() as f32)
}

/// How to run the steps.
#[derive(Clone, Debug)]
pub struct ChainOptions {
    /// The options of both inferences (`only_pair` is set for step 4).
    pub infer: InferOptions,
    /// How far the drawer is pulled out, metres.
    pub open_distance_m: f32,
    /// The outward axis instead of the estimate (horizontal part used).
    pub pull_direction: Option<Vec3>,
    /// Where the hand takes the handle.
    pub handle_fit: HandleFit,
}

/// Where step 1 puts the hand on the handle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HandleFit {
    /// The grasp network's grasp, as `infer` gives it.
    Network,
    /// That grasp moved to the centroid of the front's relief next to it
    /// ([`relief_centroid`]): the bar, knob or finger pocket that stands out of or
    /// lies in the front plane step 2 finds. Labels strewn over the front beside a
    /// small handle put the network's grasp a centimetre or more off it; the relief
    /// is the handle's own shape. Without relief there, the network's grasp.
    #[default]
    Relief,
}

option_names!("handle fit", HandleFit {
    Network = "network",
    Relief = "relief",
});

/// What the steps found, everything in [`BASE_FRAME`].
#[derive(Clone, Debug)]
pub struct ContainChain {
    /// Step 1: the closed drawer alone.
    pub grasp_drawer: InferenceResult,
    /// Its grasp: the hand on the handle, `H0` (after [`HandleFit`]).
    pub handle_grasp: Pose,
    /// The grasp network's own grasp of the handle, before [`HandleFit`].
    pub network_handle_grasp: Pose,
    /// Step 2: the unit outward axis and whether it was `given` or `estimated`.
    pub direction: Vec3,
    pub direction_source: &'static str,
    /// Step 3: the crop box and the open drawer's points it kept.
    pub crop: CropBox,
    pub cropped: ObjectCloud,
    /// Step 4: the case into the cropped drawer.
    pub contain: InferenceResult,
}

/// Where the chain stopped.
#[derive(Debug)]
pub enum ChainError {
    /// An inference failed (bad input, the GPU); `step` is 1 or 4.
    Inference { step: u8, error: Error },
    /// Step 1 gave no grasp for the closed drawer (it decided `decided`).
    NoHandleGrasp { drawer: String, decided: String },
    /// Step 2: no outward axis.
    Axis(String),
    /// Step 3: no crop box, or too few points in it.
    Crop(String),
    /// Step 4 decided `decided`, not contain; `why` is the pair's fusion or
    /// grasp-pass error where it had one (a contain decision without anchors).
    NotContain {
        decided: String,
        counts: String,
        why: Option<String>,
    },
}

impl std::fmt::Display for ChainError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ChainError::Inference { step, error } => write!(f, "step {step}: {error}"),
            ChainError::NoHandleGrasp { drawer, decided } => write!(
                f,
                "step 1: the network gave no grasp for the closed drawer '{drawer}' (decided {decided})"
            ),
            ChainError::Axis(e) => write!(f, "step 2: {e}"),
            ChainError::Crop(e) => write!(f, "step 3: {e}"),
            ChainError::NotContain {
                decided,
                counts,
                why,
            } => {
                write!(
                    f,
                    "step 4: the network decided '{decided}' for (cropped drawer, case), not '{CONTAIN_CLASS}' (points per class: {counts})"
                )?;
                match why {
                    Some(why) => write!(f, ": the pair failed: {why}"),
                    None => write!(f, "; check the crop in the JSON and the model"),
                }
            }
        }
    }
}

impl From<ChainError> for Error {
    fn from(e: ChainError) -> Error {
        match e {
            // The inference's own error, as `mechknow infer` reports it.
            ChainError::Inference { error, .. } => error,
            other => Error::Invalid(other.to_string()),
        }
    }
}

/// Runs steps 1-4 (module docs) on the closed drawer, the case and the open drawer,
/// each one segmented object in [`BASE_FRAME`].
pub fn plan(
    gpu: &Gpu,
    inference: &Inference,
    closed: &ObjectCloud,
    case: &ObjectCloud,
    open: &ObjectCloud,
    options: &ChainOptions,
) -> std::result::Result<ContainChain, ChainError> {
    let in_base = |objects: Vec<ObjectCloud>| SceneObjects {
        objects,
        frame: BASE_FRAME,
    };

    // 1. The closed drawer alone: its grasp is the handle.
    let grasp_drawer = inference
        .run(gpu, &in_base(vec![closed.clone()]), &options.infer)
        .map_err(|error| ChainError::Inference { step: 1, error })?;
    let handle_grasp = grasp_drawer
        .plan
        .base
        .grasp
        .as_ref()
        .map(|g| g.pose)
        .ok_or_else(|| ChainError::NoHandleGrasp {
            drawer: closed.name.clone(),
            decided: grasp_drawer.plan.class_name().to_string(),
        })?;
    let handle = handle_grasp.position;

    // 2. The drawer's axis, and the front it is the normal of (the relief fit's
    // plane; with a given axis the front is still sought, and may not be seen).
    let front = front_face(&closed.points, handle);
    let (direction, direction_source) = match options.pull_direction.and_then(horizontal_unit) {
        Some(u) => (u, "given"),
        None => match &front {
            Ok((u, _)) => (*u, "estimated"),
            Err(e) => return Err(ChainError::Axis(e.to_string())),
        },
    };
    let d = options.open_distance_m;
    let network_handle = handle_grasp;
    let mut handle_grasp = handle_grasp;
    if let (HandleFit::Relief, Ok((_, face))) = (options.handle_fit, &front) {
        if let Some(c) = relief_centroid(&closed.points, handle, direction, *face) {
            handle_grasp.position = c;
        }
    }
    let handle = handle_grasp.position;

    // 3. Crop the open drawer's cloud to the exposed drawer.
    let crop = open_drawer_box(&closed.points, handle, direction, d)
        .map_err(|e| ChainError::Crop(e.to_string()))?;
    let open_cloud = PointCloud {
        xyz: open.points.clone(),
        rgb: None,
        label: None,
        label_name: None,
        skipped_non_finite: 0,
    };
    let kept = crop_box(&open_cloud, &crop).map_err(|e| {
        ChainError::Crop(format!(
            "{} (in base_footprint): {e}; check --open-distance and that the cloud is the drawer after opening",
            open.name
        ))
    })?;
    if kept.len() < MIN_OBJECT_POINTS {
        return Err(ChainError::Crop(format!(
            "the crop of {} keeps {} points, fewer than the {MIN_OBJECT_POINTS} an object needs",
            open.name,
            kept.len()
        )));
    }
    let cropped = ObjectCloud {
        name: format!("{} (cropped)", open.name),
        points: kept.xyz,
    };

    // 4. The case into the cropped drawer: the pair (drawer activated, case associated).
    let contain_options = InferOptions {
        only_pair: Some((0, 1)),
        ..options.infer
    };
    let contain = inference
        .run(
            gpu,
            &in_base(vec![cropped.clone(), case.clone()]),
            &contain_options,
        )
        .map_err(|error| ChainError::Inference { step: 4, error })?;
    if contain.plan.class_name() != CONTAIN_CLASS {
        return Err(ChainError::NotContain {
            decided: contain.plan.class_name().to_string(),
            counts: serde_json::to_string(&contain.plan.counts).unwrap_or_default(),
            why: contain.candidates.iter().find_map(|c| c.error.clone()),
        });
    }
    Ok(ContainChain {
        grasp_drawer,
        handle_grasp,
        network_handle_grasp: network_handle,
        direction,
        direction_source,
        crop,
        cropped,
        contain,
    })
}
