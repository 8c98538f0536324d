//! `mechknow chain contain`: the few-shot task of the paper's Sec. IV-E as one
//! sequence, from the robot's point of view.
//!
//! 1. **Grasp the closed drawer**: inference on the closed drawer's cloud alone (one
//!    object: its grasp), which puts `hand_palm_link` on the handle (pose `H0`).
//! 2. **Open**: the hand pulls straight along the drawer's outward axis `u` by the
//!    opening distance, `H0 -> H0 + d u` (orientation kept), as a dense path.
//! 3. **Crop**: the robot scans again; the open drawer's cloud is cropped
//!    (`io::crop::crop_box`) to the box the pull exposed (see
//!    [`crate::infer::chain::open_drawer_box`]), so that the network sees the drawer's
//!    interior and not the cabinet around it.
//! 4. **Contain**: inference on the pair (cropped drawer activated, case associated):
//!    the network's `contain` class, fused by its built-in rule (support: the case
//!    moves into the drawer), gives the case's grasp and the hand path.
//! 5. **Close**: the hand, back on the pulled-out handle (`H0 + d u`), pushes it back
//!    to `H0`. The transit between releasing the case and re-grasping the handle is
//!    left to the robot's motion planner.
//!
//! Steps 1-4 are [`crate::infer::chain::plan`] on the clouds mapped into
//! `base_footprint`; its docs give how the drawer's axis is estimated
//! ([`crate::infer::chain::pull_direction`]). `--pull-direction` gives the axis instead.
//!
//! All poses are reported in both HSR frames, as `mechknow infer` reports them.

use std::path::{Path, PathBuf};

use glam::Vec3;
use serde::Serialize;

use crate::commands::Networks;
use crate::gpu::Gpu;
use crate::infer::candidates::transform_points;
use crate::infer::chain::{self as steps, horizontal_unit, ChainOptions, HandleFit};
use crate::infer::input::{load_scene, ObjectCloud, SceneInput};
use crate::infer::run::{InferOptions, Inference, InferenceResult};
use crate::infer::trajectory::{interpolate, FramedPose, PosesInFrame};
use crate::infer::{Pose, BASE_FRAME, CAMERA_FRAME};
use crate::io::crop::CropBox;
use crate::render::{self, SceneView};
use crate::train::checkpoint::Checkpoint;
use crate::{Error, Result};

use crate::infer::chain::{has_contain, CONTAIN_CLASS};
/// Default opening distance, metres (the catalogue's drawers open 55-85% of a box
/// 0.3-0.45 m deep).
pub const DEFAULT_OPEN_DISTANCE_M: f32 = 0.2;
/// Longest opening accepted, metres: beyond this no drawer of the HSR's reach opens.
pub const MAX_OPEN_DISTANCE_M: f32 = 1.0;
/// Side of a tile of the PNG, pixels.
pub const TILE: u32 = 384;

/// What `mechknow chain contain` was asked to do.
#[derive(Debug, Clone)]
pub struct ChainRequest {
    /// The pair network (with a `contain` class), the grasp network for the passes on
    /// one object (the closed drawer's handle, the case), if any, and the grasp anchor.
    pub networks: Networks,
    /// The closed drawer's cloud (camera frame).
    pub drawer: PathBuf,
    /// The case's cloud (camera frame).
    pub case: PathBuf,
    /// The drawer's cloud after opening (camera frame); required.
    pub open_drawer: Option<PathBuf>,
    pub open_distance_m: f32,
    /// The outward axis in `base_footprint` instead of the estimate.
    pub pull_direction: Option<Vec3>,
    /// Where the hand takes the handle.
    pub handle_fit: HandleFit,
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

/// Where step 1 put the hand on the handle, in the gravity-aligned base.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HandleStep {
    pub fit: HandleFit,
    /// The hand on the handle, where the pull starts.
    pub grasp: FramedPose,
    /// The grasp network's own grasp, before the fit.
    pub network_grasp: FramedPose,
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
    /// Step 1's hand on the handle.
    pub handle: HandleStep,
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
    let model = &request.networks.model;
    let vocabulary = Checkpoint::load(model)?.vocabulary();
    if !has_contain(&vocabulary) {
        return Err(Error::Invalid(format!(
            "{}: the model's classes [{}] have no '{CONTAIN_CLASS}'; fine-tune one on the contain data (assets/configs/data-contain.toml, gpu-train --init-from)",
            model.display(),
            vocabulary.functions.join(", ")
        )));
    }
    if let Some(grasp) = &request.networks.grasp_model {
        let named = |e: Error| Error::Invalid(format!("--grasp-model {}: {e}", grasp.display()));
        let grasp_vocabulary = Checkpoint::load(grasp).map_err(named)?.vocabulary();
        vocabulary
            .check_extends(&grasp_vocabulary, "the grasp network's classes")
            .map_err(named)?;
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
    let networks = &request.networks;
    let inference =
        Inference::load_with_grasp(gpu, &networks.model, networks.grasp_model.as_deref())?;
    let mut options = InferOptions {
        grasp_anchor: networks.grasp_anchor,
        place_fit: networks
            .place_fit
            .unwrap_or(crate::infer::chain::CONTAIN_PLACE_FIT),
        ..InferOptions::default()
    };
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
    let chain = steps::plan(
        gpu,
        &inference,
        &drawer,
        &case,
        &open,
        &ChainOptions {
            infer: options,
            open_distance_m: request.open_distance_m,
            pull_direction: request.pull_direction,
            handle_fit: request.handle_fit,
        },
    )?;
    let steps::ContainChain {
        grasp_drawer,
        handle_grasp,
        network_handle_grasp,
        direction,
        direction_source: source,
        crop: b,
        cropped: drawer_open,
        contain,
    } = chain;
    let handle = handle_grasp.position;
    let d = request.open_distance_m;
    let open_motion = straight_motion(
        &handle_grasp,
        direction * d,
        d,
        direction,
        &camera_in_base,
        &options.step,
    )?;
    let crop = CropStep {
        cloud: prepared.open_drawer.display().to_string(),
        frame: BASE_FRAME,
        centre: b.centre,
        size: b.size,
        yaw_deg: b.yaw_deg,
        input_points: open.points.len(),
        kept_points: drawer_open.points.len(),
    };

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

    let mut result = ChainResult {
        task: CONTAIN_CLASS,
        open_distance_m: d,
        pull_axis: PullAxis {
            frame: BASE_FRAME,
            direction: direction.to_array(),
            source,
        },
        camera_in_base: FramedPose::new(BASE_FRAME, camera_in_base),
        grasp_drawer,
        handle: HandleStep {
            fit: request.handle_fit,
            grasp: FramedPose::new(BASE_FRAME, handle_grasp),
            network_grasp: FramedPose::new(BASE_FRAME, network_handle_grasp),
        },
        open: open_motion,
        crop,
        contain,
        close,
        tiles: Vec::new(),
    };
    result.tiles = tiles(&result, &open.points, &b, &drawer_open.points);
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

/// The PNG's four tiles of `result` in the camera frame (module docs' steps 1+2, 3, 4,
/// 5): the open drawer's cloud with the crop box `b` outlined, and the `cropped` points.
fn tiles(
    result: &ChainResult,
    open_cloud: &[[f32; 3]],
    b: &CropBox,
    cropped: &[[f32; 3]],
) -> Vec<SceneView> {
    let ChainResult {
        grasp_drawer: grasp,
        open,
        contain,
        close,
        ..
    } = result;
    let to_camera = result.camera_in_base.pose.inverse();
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
