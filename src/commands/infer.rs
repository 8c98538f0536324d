//! `mechknow infer`: a checkpoint and a segmented scene in, the inference JSON out
//! (to a file, atomically, or stdout), optionally a PNG of the scene with the chosen
//! pair's predicted function points, the state poses and the dense hand path (its
//! `legend` text names the network's classes, added ones included).

use std::path::PathBuf;

use glam::{Quat, Vec3};

use crate::gpu::Gpu;
use crate::infer::fusion::{GraspAnchor, PlaceFit};
use crate::infer::input::{load_scene_with_report, InputReport, SceneInput};
use crate::infer::run::{Choice, InferOptions, Inference, InferenceResult};
use crate::infer::Pose;
use crate::render::{self, SceneView};
use crate::vocab::Vocabulary;
use crate::{Error, Result};

/// Side of the rendered scene image, pixels.
pub const PNG_SIZE: u32 = 512;

/// What `mechknow infer` was asked to do.
#[derive(Debug, Clone)]
pub struct InferRequest {
    pub model: PathBuf,
    /// The grasp network (`--grasp-model`; `None`: `model` runs every pass).
    pub grasp_model: Option<PathBuf>,
    pub input: SceneInput,
    /// Camera pose in `base_footprint`; `None`: the HSR neutral head.
    pub camera_in_base: Option<Pose>,
    pub out: Option<PathBuf>,
    pub png: Option<PathBuf>,
    /// Which feasible pair is carried out (`--choose best|random --seed S`).
    pub choice: Choice,
    /// Where grasp states are anchored (`--grasp-anchor`).
    pub grasp_anchor: GraspAnchor,
    /// How high the support rule puts the moving object down (`--place-fit`).
    pub place_fit: PlaceFit,
}

/// Parses `x,y,z,qx,qy,qz,qw` (metres, quaternion normalised; zero or non-finite is an error).
pub fn parse_camera_pose(text: &str) -> Result<Pose> {
    let bad = |why: String| {
        Error::Invalid(format!(
            "camera pose {text:?}: {why}; expected x,y,z,qx,qy,qz,qw (metres, quaternion)"
        ))
    };
    let [x, y, z, qx, qy, qz, qw] = crate::infer::input::comma_values(text).map_err(bad)?;
    Pose::new(
        Vec3::new(x, y, z),
        Quat::from_xyzw(qx, qy, qz, qw),
        "camera pose",
    )
    .map_err(|e| bad(e.to_string()))
}

/// The result's JSON with what loading the scene dropped or skipped (`input`).
#[derive(serde::Serialize)]
struct WithInput<'a> {
    #[serde(flatten)]
    result: &'a InferenceResult,
    input: &'a InputReport,
}

/// Loads the model and the scene, runs inference, writes the JSON (`out`, or returns it
/// for stdout) and the PNG. Returns the result and its JSON text.
pub fn infer(gpu: &Gpu, request: &InferRequest) -> Result<(InferenceResult, String)> {
    // Every output is checked before any work, so that a bad --png does not come
    // after a written JSON; then the scene: bad input fails before the model load.
    for path in request.out.iter().chain(&request.png) {
        crate::io::atomic::check_output_file(path)?;
    }
    let (objects, input) = load_scene_with_report(&request.input)?;
    for skipped in &input.skipped_objects {
        eprintln!("warning: skipped {skipped}");
    }
    if input.dropped_points > 0 {
        eprintln!(
            "warning: dropped {} points with non-finite coordinates",
            input.dropped_points
        );
    }
    let inference =
        Inference::load_with_grasp(gpu, &request.model, request.grasp_model.as_deref())?;
    let mut options = InferOptions {
        choice: request.choice,
        grasp_anchor: request.grasp_anchor,
        place_fit: request.place_fit,
        ..InferOptions::default()
    };
    if let Some(pose) = request.camera_in_base {
        options.camera_in_base = pose;
    }
    let result = inference.run(gpu, &objects, &options)?;
    let json = serde_json::to_string_pretty(&WithInput {
        result: &result,
        input: &input,
    })
    .map_err(|e| crate::Error::Invalid(format!("inference result to JSON: {e}")))?;
    if let Some(path) = &request.out {
        crate::io::atomic::write_bytes(path, format!("{json}\n").as_bytes())?;
    }
    if let Some(path) = &request.png {
        let image = render_result(gpu, &result, &inference.vocabulary, PNG_SIZE)?;
        // The colours' class names (an added class keeps its own name).
        render::save_png_with_text(
            &image,
            path,
            &[("legend", render::legend_text(&inference.vocabulary))],
        )?;
    }
    Ok((result, json))
}

/// The scene as the head camera sees it (camera frame): the chosen candidate's points
/// coloured by predicted function, the object states as axis markers and the dense hand
/// path as a polyline. Labels are class ids of `vocabulary` (the network's).
pub fn render_result(
    gpu: &Gpu,
    result: &InferenceResult,
    vocabulary: &Vocabulary,
    size: u32,
) -> Result<render::RgbaImage> {
    let to_camera = result.plan.camera_in_base.pose.inverse();
    let points = result
        .chosen_points
        .iter()
        .map(|p| {
            let c = to_camera.transform_point(Vec3::new(p[0], p[1], p[2]));
            [c.x, c.y, c.z, p[3]]
        })
        .collect();
    let states: Vec<[f32; 7]> = result
        .plan
        .camera
        .object_states
        .iter()
        .map(|s| s.pose.to_array7())
        .collect();
    // The view draws three markers; a grasp has one state, repeated.
    let states = match states.as_slice() {
        [] => None,
        [a] => Some([*a, *a, *a]),
        [a, b] => Some([*a, *b, *b]),
        [a, b, c, ..] => Some([*a, *b, *c]),
    };
    let path: Vec<[f32; 3]> = result
        .plan
        .camera
        .dense_path
        .iter()
        .map(|p| p.pose.position.to_array())
        .collect();
    let view = SceneView {
        points,
        labels: result.chosen_labels.clone(),
        states,
        path: (!path.is_empty()).then_some(path),
        number: None,
    };
    render::sheet::render_scene_of(0, &view, size, vocabulary.classes(), &mut |c, cam, o| {
        render::splat::render(gpu, c, cam, o)
    })
}
