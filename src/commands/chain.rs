//! `mechknow chain contain`: the few-shot task of the paper's Sec. IV-E as one
//! sequence, from the robot's point of view.
//!
//! 1. **Grasp the closed drawer**: inference on the closed drawer's cloud alone (one
//!    object: its grasp), which puts `hand_palm_link` on the handle (pose `H0`).
//! 2. **Open**: the hand pulls straight along the drawer's outward axis `u` by the
//!    opening distance, `H0 -> H0 + d u` (orientation kept), as a dense path.
//! 3. **Crop**: the robot scans again; the open drawer's cloud is cropped
//!    (`io::crop::crop_box`) to the box the pull exposed (see [`open_drawer_box`]), so
//!    that the network sees the drawer's interior and not the cabinet around it.
//! 4. **Contain**: inference on the pair (cropped drawer activated, case associated):
//!    the network's `contain` class, fused by its built-in rule (support: the case
//!    moves into the drawer), gives the case's grasp and the hand path.
//! 5. **Close**: the hand, back on the pulled-out handle (`H0 + d u`), pushes it back
//!    to `H0`. The transit between releasing the case and re-grasping the handle is
//!    left to the robot's motion planner.
//!
//! # The drawer's axis
//! [`pull_direction`] estimates `u` from the closed drawer's cloud (in the
//! gravity-aligned `base_footprint`) and the handle position `h` (the grasp of step
//! 1): the handle sits on the front, so the horizontal part of `h - centroid` points
//! out of the cabinet. That first guess is snapped to the nearer of the cloud's two
//! horizontal principal axes (a cabinet's width and depth), signed like the guess; when
//! the two axes are about as long (a cabinet square in plan, where they are not
//! defined), the guess is kept. `--pull-direction` gives `u` instead.
//!
//! All poses are reported in both HSR frames, as `mechknow infer` reports them.

use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::Serialize;

use crate::gpu::Gpu;
use crate::infer::candidates::transform_points;
use crate::infer::input::{load_scene, ObjectCloud, SceneInput, SceneObjects, MIN_OBJECT_POINTS};
use crate::infer::run::{InferOptions, Inference, InferenceResult};
use crate::infer::trajectory::{interpolate, FramedPose, PosesInFrame};
use crate::infer::{Pose, BASE_FRAME, CAMERA_FRAME};
use crate::io::cloud::PointCloud;
use crate::io::crop::{crop_box, CropBox};
use crate::render::{self, SceneView};
use crate::train::checkpoint::Checkpoint;
use crate::vocab::Vocabulary;
use crate::{Error, Result};

/// The class the contain step needs in the model's vocabulary.
pub const CONTAIN_CLASS: &str = "contain";
/// Default opening distance, metres (the catalogue's drawers open 55-85% of a box
/// 0.3-0.45 m deep).
pub const DEFAULT_OPEN_DISTANCE_M: f32 = 0.2;
/// Longest opening accepted, metres: beyond this no drawer of the HSR's reach opens.
pub const MAX_OPEN_DISTANCE_M: f32 = 1.0;
/// The crop starts this far in front of the cabinet's front face (drops the face).
pub const FRONT_SKIP_M: f32 = 0.01;
/// Margin of the crop beyond the pulled-out handle, across and vertically, metres.
pub const CROP_MARGIN_M: f32 = 0.03;
/// Points closer than this to the handle are left out of the front-face estimate.
pub const HANDLE_RADIUS_M: f32 = 0.06;
/// The front face is this quantile of the points along the outward axis (robust to
/// stray points in front).
pub const FRONT_QUANTILE: f32 = 0.98;
/// Two horizontal principal axes within this ratio of spread are "about as long".
pub const ISOTROPIC_RATIO: f32 = 0.9;
/// Side of a tile of the PNG, pixels.
pub const TILE: u32 = 384;

/// What `mechknow chain contain` was asked to do.
#[derive(Debug, Clone)]
pub struct ChainRequest {
    pub model: PathBuf,
    /// The closed drawer's cloud (camera frame).
    pub drawer: PathBuf,
    /// The case's cloud (camera frame).
    pub case: PathBuf,
    /// The drawer's cloud after opening (camera frame); required.
    pub open_drawer: Option<PathBuf>,
    pub open_distance_m: f32,
    /// The outward axis in `base_footprint` instead of the estimate.
    pub pull_direction: Option<Vec3>,
    /// Camera pose in `base_footprint`; `None`: the HSR neutral head.
    pub camera_in_base: Option<Pose>,
    /// Output directory: `chain.json` and `chain.png`.
    pub out: PathBuf,
}

/// Output file names in [`ChainRequest::out`].
pub const JSON_FILE: &str = "chain.json";
pub const PNG_FILE: &str = "chain.png";

/// A straight hand motion on the drawer's handle (opening or closing).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Motion {
    /// Metres along `direction` (negative: pushing back).
    pub distance_m: f32,
    /// Unit axis of the motion in `base_footprint`.
    pub direction: [f32; 3],
    /// The handle's (and hand's) start and end poses, the hand's waypoints and dense
    /// path, in the camera frame.
    pub camera: PosesInFrame,
    /// The same in `base_footprint`.
    pub base: PosesInFrame,
}

/// The outward axis and how it was found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PullAxis {
    pub frame: &'static str,
    pub direction: [f32; 3],
    /// `given` (--pull-direction) or `estimated` (module docs).
    pub source: &'static str,
}

/// The crop of step 3.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CropStep {
    pub cloud: String,
    /// Frame of the box: the gravity-aligned base, so that its yaw is about the vertical.
    pub frame: &'static str,
    pub centre: [f32; 3],
    pub size: [f32; 3],
    pub yaw_deg: f32,
    pub input_points: usize,
    pub kept_points: usize,
}

/// Everything the chain computed; serialises to `chain.json`.
#[derive(Debug, Clone, Serialize)]
pub struct ChainResult {
    pub task: &'static str,
    pub open_distance_m: f32,
    pub pull_axis: PullAxis,
    pub camera_in_base: FramedPose,
    /// Step 1: the closed drawer alone (its grasp: the handle).
    pub grasp_drawer: InferenceResult,
    /// Step 2: pulling the handle out.
    pub open: Motion,
    /// Step 3: the open drawer's crop.
    pub crop: CropStep,
    /// Step 4: the case into the cropped drawer.
    pub contain: InferenceResult,
    /// Step 5: pushing the handle back.
    pub close: Motion,
    /// The PNG's tiles' clouds (camera frame) and labels; not serialised.
    #[serde(skip)]
    tiles: Vec<SceneView>,
}

/// Checks the request's numbers and files, loads the three clouds and the model's
/// vocabulary: everything that can fail before the GPU is opened.
pub fn prepare(request: &ChainRequest) -> Result<Prepared> {
    let d = request.open_distance_m;
    if !d.is_finite() || d <= 0.0 || d > MAX_OPEN_DISTANCE_M {
        return Err(Error::Invalid(format!(
            "--open-distance {d}: the drawer's opening must be above 0 and at most {MAX_OPEN_DISTANCE_M} m (metres, e.g. 0.2)"
        )));
    }
    let open_drawer = request.open_drawer.clone().ok_or_else(|| {
        Error::Invalid(
            "--open-drawer FILE is required: after opening, the robot scans the drawer again and the chain crops that cloud (step 3)".into(),
        )
    })?;
    if let Some(u) = request.pull_direction {
        horizontal_unit(u).ok_or_else(|| {
            Error::Invalid(format!(
                "--pull-direction {:?} has no horizontal part in base_footprint (x, y); the drawer opens horizontally",
                u.to_array()
            ))
        })?;
    }
    let one = |path: &Path| -> Result<ObjectCloud> {
        let mut s = load_scene(&SceneInput::Clouds(vec![path.to_path_buf()]))?;
        Ok(s.objects.remove(0))
    };
    let drawer = one(&request.drawer)?;
    let case = one(&request.case)?;
    let open = one(&open_drawer)?;
    std::fs::create_dir_all(&request.out).map_err(|source| Error::Io {
        path: request.out.clone(),
        source,
    })?;
    for name in [JSON_FILE, PNG_FILE] {
        crate::io::atomic::check_output_file(&request.out.join(name))?;
    }
    let ckpt = Checkpoint::load(&request.model)?;
    let vocabulary = ckpt.vocabulary();
    if !has_contain(&vocabulary) {
        return Err(Error::Invalid(format!(
            "{}: the model's classes [{}] have no '{CONTAIN_CLASS}'; fine-tune one on the contain data (assets/configs/data-contain.toml, gpu-train --init-from)",
            request.model.display(),
            vocabulary.functions.join(", ")
        )));
    }
    Ok(Prepared {
        request: request.clone(),
        open_drawer,
        drawer,
        case,
        open,
    })
}

/// A checked request with its clouds (camera frame).
#[derive(Debug, Clone)]
pub struct Prepared {
    request: ChainRequest,
    open_drawer: PathBuf,
    drawer: ObjectCloud,
    case: ObjectCloud,
    open: ObjectCloud,
}

/// The unit horizontal part of `v` (`None` if it has none).
fn horizontal_unit(v: Vec3) -> Option<Vec3> {
    let h = Vec3::new(v.x, v.y, 0.0);
    (h.is_finite() && h.length() > 1e-6).then(|| h.normalize())
}

/// The drawer's outward axis (unit, horizontal) from its closed cloud and the handle,
/// both in a gravity-aligned frame (module docs).
pub fn pull_direction(closed: &[[f32; 3]], handle: Vec3) -> Result<Vec3> {
    if closed.is_empty() {
        return Err(Error::Invalid("drawer axis: the cloud is empty".into()));
    }
    let n = closed.len() as f32;
    let c = closed.iter().map(|p| Vec3::from(*p)).sum::<Vec3>() / n;
    let guess = horizontal_unit(handle - c).filter(|_| (handle - c).truncate().length() > 0.005);
    let Some(guess) = guess else {
        return Err(Error::Invalid(format!(
            "drawer axis: the handle {:?} lies within 5 mm of the cloud's centroid {:?} horizontally, so its outward direction is unknown; pass --pull-direction x,y,z (base_footprint)",
            handle.to_array(),
            c.to_array()
        )));
    };
    let (mut sxx, mut sxy, mut syy) = (0f32, 0f32, 0f32);
    for p in closed {
        let (dx, dy) = (p[0] - c.x, p[1] - c.y);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    // Eigenvalues of the 2x2 covariance; the major axis at angle theta.
    let half_trace = 0.5 * (sxx + syy);
    let root = (0.25 * (sxx - syy).powi(2) + sxy * sxy).sqrt();
    let (major, minor) = (half_trace + root, half_trace - root);
    if major <= 0.0 || minor >= ISOTROPIC_RATIO * major {
        return Ok(guess);
    }
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let e1 = Vec3::new(theta.cos(), theta.sin(), 0.0);
    let e2 = Vec3::new(-theta.sin(), theta.cos(), 0.0);
    let axis = if e1.dot(guess).abs() >= e2.dot(guess).abs() {
        e1
    } else {
        e2
    };
    Ok(if axis.dot(guess) < 0.0 { -axis } else { axis })
}

/// The box the opening exposes, in the closed cloud's gravity-aligned frame: along
/// `direction` from just in front of the cabinet's front face (the
/// [`FRONT_QUANTILE`] of the points along the axis, leaving out those near the
/// handle) to the pulled-out handle plus [`CROP_MARGIN_M`]; across and vertically the
/// closed cloud's extent plus the margin; turned by the axis's yaw.
pub fn open_drawer_box(
    closed: &[[f32; 3]],
    handle: Vec3,
    direction: Vec3,
    distance_m: f32,
) -> Result<CropBox> {
    let u = horizontal_unit(direction)
        .ok_or_else(|| Error::Invalid("crop: the pull direction is not horizontal".into()))?;
    let v = Vec3::Z.cross(u);
    let pts: Vec<Vec3> = closed.iter().map(|p| Vec3::from(*p)).collect();
    if pts.is_empty() {
        return Err(Error::Invalid(
            "crop: the closed drawer's cloud is empty".into(),
        ));
    }
    let far: Vec<f32> = pts
        .iter()
        .filter(|p| p.distance(handle) > HANDLE_RADIUS_M)
        .map(|p| p.dot(u))
        .collect();
    let mut along = if far.is_empty() {
        pts.iter().map(|p| p.dot(u)).collect()
    } else {
        far
    };
    along.sort_by(f32::total_cmp);
    let k = ((along.len() - 1) as f32 * FRONT_QUANTILE).round() as usize;
    let front = along[k.min(along.len() - 1)];
    let start = front + FRONT_SKIP_M;
    let end = handle.dot(u).max(front) + distance_m + CROP_MARGIN_M;
    let span = |f: &dyn Fn(&Vec3) -> f32| {
        pts.iter()
            .map(f)
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), x| {
                (lo.min(x), hi.max(x))
            })
    };
    let (v_lo, v_hi) = span(&|p| p.dot(v));
    let (z_lo, z_hi) = span(&|p| p.z);
    let (v_lo, v_hi) = (v_lo - CROP_MARGIN_M, v_hi + CROP_MARGIN_M);
    let (z_lo, z_hi) = (z_lo - CROP_MARGIN_M, z_hi + CROP_MARGIN_M);
    let centre =
        u * (0.5 * (start + end)) + v * (0.5 * (v_lo + v_hi)) + Vec3::Z * (0.5 * (z_lo + z_hi));
    let b = CropBox {
        centre: centre.to_array(),
        size: [end - start, v_hi - v_lo, z_hi - z_lo],
        yaw_deg: u.y.atan2(u.x).to_degrees(),
    };
    b.validate()
        .map_err(|e| Error::Invalid(format!("crop box of the open drawer: {e}")))?;
    Ok(b)
}

/// The hand moving straight from `start` by `offset` (orientation kept), in both
/// frames; `start` is in `base_footprint`.
fn straight_motion(
    start: &Pose,
    offset: Vec3,
    distance_m: f32,
    direction: Vec3,
    camera_in_base: &Pose,
    step: &crate::infer::StepLimits,
) -> Result<Motion> {
    let end = Pose::new(start.position + offset, start.orientation, "motion end")?;
    let waypoints = [*start, end];
    let path = interpolate(&waypoints, step)?;
    let to_camera = camera_in_base.inverse();
    let framed = |frame: &str, map: &dyn Fn(&Pose) -> Pose| PosesInFrame {
        object_states: waypoints
            .iter()
            .map(|p| FramedPose::new(frame, map(p)))
            .collect(),
        grasp: Some(FramedPose::new(frame, map(start))),
        hand_waypoints: waypoints
            .iter()
            .map(|p| FramedPose::new(frame, map(p)))
            .collect(),
        dense_path: path
            .iter()
            .map(|p| FramedPose::new(frame, map(p)))
            .collect(),
    };
    Ok(Motion {
        distance_m,
        direction: direction.to_array(),
        camera: framed(CAMERA_FRAME, &|p| to_camera * *p),
        base: framed(BASE_FRAME, &|p| *p),
    })
}

/// Runs the five steps (module docs) and writes `chain.json` and `chain.png`.
pub fn run(gpu: &Gpu, prepared: &Prepared) -> Result<ChainResult> {
    let request = &prepared.request;
    let inference = Inference::load(gpu, &request.model)?;
    let mut options = InferOptions::default();
    if let Some(p) = request.camera_in_base {
        options.camera_in_base = p;
    }
    let camera_in_base = options.camera_in_base;
    let to_base = |o: &ObjectCloud| ObjectCloud {
        name: o.name.clone(),
        points: transform_points(&o.points, &camera_in_base),
    };
    let (drawer, case, open) = (
        to_base(&prepared.drawer),
        to_base(&prepared.case),
        to_base(&prepared.open),
    );
    let in_base = |objects: Vec<ObjectCloud>| SceneObjects {
        objects,
        frame: BASE_FRAME,
    };

    // 1. The closed drawer alone: its grasp is the handle.
    let grasp_drawer = inference.run(gpu, &in_base(vec![drawer.clone()]), &options)?;
    let handle_grasp = grasp_drawer
        .plan
        .base
        .grasp
        .as_ref()
        .map(|g| g.pose)
        .ok_or_else(|| {
            Error::Invalid(format!(
                "step 1: the network gave no grasp for the closed drawer '{}' (decided {})",
                drawer.name,
                grasp_drawer.plan.class_name()
            ))
        })?;
    let handle = handle_grasp.position;

    // 2. Pull along the drawer's axis.
    let (direction, source) = match request.pull_direction.and_then(horizontal_unit) {
        Some(u) => (u, "given"),
        None => (
            pull_direction(&drawer.points, handle)
                .map_err(|e| Error::Invalid(format!("step 2: {e}")))?,
            "estimated",
        ),
    };
    let d = request.open_distance_m;
    let open_motion = straight_motion(
        &handle_grasp,
        direction * d,
        d,
        direction,
        &camera_in_base,
        &options.step,
    )?;

    // 3. Crop the new cloud to the exposed drawer.
    let b = open_drawer_box(&drawer.points, handle, direction, d)
        .map_err(|e| Error::Invalid(format!("step 3: {e}")))?;
    let open_cloud = PointCloud {
        xyz: open.points.clone(),
        rgb: None,
        label: None,
        label_name: None,
        skipped_non_finite: 0,
    };
    let cropped = crop_box(&open_cloud, &b).map_err(|e| {
        Error::Invalid(format!(
            "step 3, {} (in base_footprint): {e}; check --open-distance and that the cloud is the drawer after opening",
            prepared.open_drawer.display()
        ))
    })?;
    if cropped.len() < MIN_OBJECT_POINTS {
        return Err(Error::Invalid(format!(
            "step 3: the crop of {} keeps {} points, fewer than the {MIN_OBJECT_POINTS} an object needs",
            prepared.open_drawer.display(),
            cropped.len()
        )));
    }
    let crop = CropStep {
        cloud: prepared.open_drawer.display().to_string(),
        frame: BASE_FRAME,
        centre: b.centre,
        size: b.size,
        yaw_deg: b.yaw_deg,
        input_points: open.points.len(),
        kept_points: cropped.len(),
    };
    let drawer_open = ObjectCloud {
        name: format!("{} (cropped)", open.name),
        points: cropped.xyz.clone(),
    };

    // 4. The case into the cropped drawer: the pair (drawer activated, case associated).
    let contain_options = InferOptions {
        only_pair: Some((0, 1)),
        ..options
    };
    let contain = inference.run(
        gpu,
        &in_base(vec![drawer_open.clone(), case.clone()]),
        &contain_options,
    )?;
    if contain.plan.class_name() != CONTAIN_CLASS {
        return Err(Error::Invalid(format!(
            "step 4: the network decided '{}' for (cropped drawer, case), not '{CONTAIN_CLASS}' (points per class: {}); check the crop in the JSON and the model",
            contain.plan.class_name(),
            serde_json::to_string(&contain.plan.counts).unwrap_or_default()
        )));
    }

    // 5. Back on the pulled-out handle, push it in again.
    let opened = Pose::new(
        handle + direction * d,
        handle_grasp.orientation,
        "opened handle",
    )?;
    let close = straight_motion(
        &opened,
        -direction * d,
        -d,
        direction,
        &camera_in_base,
        &options.step,
    )?;

    let tiles = tiles(
        &camera_in_base,
        &grasp_drawer,
        &open_motion,
        &open.points,
        &b,
        &contain,
        &drawer_open.points,
        &close,
    );
    let result = ChainResult {
        task: CONTAIN_CLASS,
        open_distance_m: d,
        pull_axis: PullAxis {
            frame: BASE_FRAME,
            direction: direction.to_array(),
            source,
        },
        camera_in_base: FramedPose::new(BASE_FRAME, camera_in_base),
        grasp_drawer,
        open: open_motion,
        crop,
        contain,
        close,
        tiles,
    };
    let json = serde_json::to_string_pretty(&result)
        .map_err(|e| Error::Invalid(format!("chain result to JSON: {e}")))?;
    crate::io::atomic::write_bytes(&request.out.join(JSON_FILE), format!("{json}\n").as_bytes())?;
    let sheet = render::contact_sheet_named(gpu, &result.tiles, 4, TILE, &inference.vocabulary)?;
    render::save_png_with_text(
        &sheet,
        &request.out.join(PNG_FILE),
        &[
            ("legend", render::legend_text(&inference.vocabulary)),
            (
                "tiles",
                "1 grasp the closed drawer and pull, 2 the open drawer (crop outlined), 3 contain, 4 close".into(),
            ),
        ],
    )?;
    Ok(result)
}

/// Three poses for a tile's markers (the first, middle and last of `poses`).
fn markers(poses: &[FramedPose]) -> Option<[[f32; 7]; 3]> {
    let first = poses.first()?.pose.to_array7();
    let last = poses.last()?.pose.to_array7();
    let mid = poses[poses.len() / 2].pose.to_array7();
    Some([first, mid, last])
}

fn positions(poses: &[FramedPose]) -> Option<Vec<[f32; 3]>> {
    (!poses.is_empty()).then(|| poses.iter().map(|p| p.pose.position.to_array()).collect())
}

/// The PNG's four tiles in the camera frame (module docs' steps 1+2, 3, 4, 5).
#[allow(clippy::too_many_arguments)]
fn tiles(
    camera_in_base: &Pose,
    grasp: &InferenceResult,
    open: &Motion,
    open_cloud: &[[f32; 3]],
    b: &CropBox,
    contain: &InferenceResult,
    cropped: &[[f32; 3]],
    close: &Motion,
) -> Vec<SceneView> {
    let to_camera = camera_in_base.inverse();
    let cam = |p: [f32; 3], flag: f32| {
        let c = to_camera.transform_point(Vec3::from(p));
        [c.x, c.y, c.z, flag]
    };
    let chosen = |r: &InferenceResult| -> Vec<[f32; 4]> {
        r.chosen_points
            .iter()
            .map(|p| cam([p[0], p[1], p[2]], p[3]))
            .collect()
    };
    let plan_view = |r: &InferenceResult, path: &[FramedPose], states: &[FramedPose]| SceneView {
        points: chosen(r),
        labels: r.chosen_labels.clone(),
        states: markers(states),
        path: positions(path),
        number: None,
    };
    vec![
        plan_view(grasp, &open.camera.dense_path, &open.camera.hand_waypoints),
        SceneView {
            // The kept points outlined as the activated object.
            points: open_cloud
                .iter()
                .map(|p| cam(*p, f32::from(u8::from(b.contains(*p)))))
                .collect(),
            labels: vec![0; open_cloud.len()],
            states: None,
            path: None,
            number: None,
        },
        plan_view(
            contain,
            &contain.plan.camera.dense_path,
            &contain.plan.camera.object_states,
        ),
        SceneView {
            points: cropped.iter().map(|p| cam(*p, 1.0)).collect(),
            labels: vec![0; cropped.len()],
            states: markers(&close.camera.hand_waypoints),
            path: positions(&close.camera.dense_path),
            number: None,
        },
    ]
    .into_iter()
    .enumerate()
    .map(|(k, mut v)| {
        v.number = Some(k + 1);
        v
    })
    .collect()
}

/// Parses `x,y,z` (base_footprint).
pub fn parse_direction(text: &str) -> Result<Vec3> {
    let v: Vec<f32> = text
        .split(',')
        .map(|t| t.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            Error::Invalid(format!(
                "--pull-direction {text:?}: not a number; expected x,y,z in base_footprint, e.g. -1,0,0"
            ))
        })?;
    match v[..] {
        [x, y, z] => Ok(Vec3::new(x, y, z)),
        _ => Err(Error::Invalid(format!(
            "--pull-direction {text:?}: {} values; expected x,y,z in base_footprint",
            v.len()
        ))),
    }
}

/// Whether a vocabulary has the contain class the chain needs.
pub fn has_contain(vocabulary: &Vocabulary) -> bool {
    vocabulary.functions.iter().any(|f| f == CONTAIN_CLASS)
}
