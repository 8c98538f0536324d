//! `mechknow upside-down`: the upside-down test case (the paper's Fig. 8) with a
//! trained model. Each scene (`data::upside_down`) is written as an instance cloud,
//! read back as `mechknow infer --instance-cloud` reads it, and inferred with the
//! default options; [`judge`] says whether the model got it right.
//!
//! Success: the chosen function is pour between upright objects, and no pair with the
//! upside-down container (activated or associated) is fused as pour.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::data::config::GenerateConfig;
use crate::data::generate::Progress;
use crate::data::objects::load_objects;
use crate::data::upside_down::{make_scenes, prepare_case_models, CaseScene};
use crate::gpu::Gpu;
use crate::infer::input::{load_scene, SceneInput};
use crate::infer::run::{InferOptions, Inference, InferenceResult};
use crate::infer::Function;
use crate::{Error, Result};

/// What [`judge`] needs of an inference result: the chosen pair and function, and
/// every pair's fused function.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Decision {
    pub function: Function,
    /// `(activated, associated)` object indices of the chosen pair (`None` when the
    /// result is not a pair).
    pub chosen: Option<(usize, usize)>,
    /// `(activated, associated, fused function)` of every evaluated pair.
    pub pairs: Vec<(usize, usize, Option<Function>)>,
}

impl Decision {
    pub fn from_result(result: &InferenceResult) -> Decision {
        let chosen = match (&result.activated, &result.associated) {
            (Some(a), Some(b)) => Some((a.index, b.index)),
            _ => None,
        };
        Decision {
            function: result.plan.function,
            chosen,
            pairs: result
                .candidates
                .iter()
                .filter_map(|c| {
                    c.associated
                        .as_ref()
                        .map(|b| (c.activated.index, b.index, c.function))
                })
                .collect(),
        }
    }
}

/// The verdict on one scene.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Verdict {
    pub success: bool,
    /// Why it failed (empty on success).
    pub reason: String,
}

/// Judges `decision` on a scene whose object `inverted` stands upside down (module
/// docs).
pub fn judge(decision: &Decision, inverted: usize) -> Verdict {
    let fail = |reason: String| Verdict {
        success: false,
        reason,
    };
    if let Some((a, b, _)) = decision
        .pairs
        .iter()
        .find(|(a, b, f)| (*a == inverted || *b == inverted) && *f == Some(Function::Pour))
    {
        return fail(format!(
            "pair ({a}, {b}) with the upside-down object {inverted} is fused as pour"
        ));
    }
    match decision.chosen {
        _ if decision.function != Function::Pour => {
            fail(format!("chose {}, not pour", decision.function.name()))
        }
        None => fail("chose pour without a pair".into()),
        Some((a, b)) if a == inverted || b == inverted => fail(format!(
            "chose pour ({a}, {b}) with the upside-down object {inverted}"
        )),
        Some(_) => Verdict {
            success: true,
            reason: String::new(),
        },
    }
}

/// How to run the case.
#[derive(Clone, Debug)]
pub struct CaseRequest {
    pub model: PathBuf,
    /// Generation config whose held-out test instances make the scenes (the
    /// model's training data config).
    pub config: PathBuf,
    pub scenes: usize,
    pub seed: u64,
    /// Where the instance clouds go (`scene<k>.ply`); `None`: a scratch directory,
    /// removed afterwards.
    pub out: Option<PathBuf>,
}

/// One judged scene.
#[derive(Clone, Debug, Serialize)]
pub struct CaseOutcome {
    pub index: usize,
    /// e.g. `bottle, cup, cup (upside down)`, in object order.
    pub objects: String,
    pub inverted: usize,
    pub decision: Decision,
    pub verdict: Verdict,
    pub cloud: PathBuf,
}

/// All scenes and the success count.
#[derive(Clone, Debug, Serialize)]
pub struct CaseReport {
    pub scenes: Vec<CaseOutcome>,
    pub successes: usize,
}

impl CaseOutcome {
    /// One line: the scene, what each pair got, the verdict.
    pub fn line(&self) -> String {
        let pairs: Vec<String> = self
            .decision
            .pairs
            .iter()
            .map(|(a, b, f)| format!("({a},{b})={}", f.map_or("error", |f| f.name())))
            .collect();
        let chosen = self
            .decision
            .chosen
            .map_or("-".to_string(), |(a, b)| format!("({a},{b})"));
        format!(
            "scene {}: [{}] upside down: {}; chosen {} {}; pairs {}; {}",
            self.index,
            self.objects,
            self.inverted,
            chosen,
            self.decision.function.name(),
            pairs.join(" "),
            if self.verdict.success {
                "success".to_string()
            } else {
                format!("failure: {}", self.verdict.reason)
            }
        )
    }
}

/// Makes the scenes, writes and reads back their instance clouds, infers and judges.
pub fn run_case(gpu: &Gpu, request: &CaseRequest, progress: &Progress) -> Result<CaseReport> {
    if request.scenes == 0 {
        return Err(Error::Invalid("--scenes must be at least 1".into()));
    }
    let mut config = GenerateConfig::load(&request.config)?;
    // Without --out the clouds go to a directory of this process, removed after.
    let (out, scratch) = match &request.out {
        Some(dir) => {
            crate::io::atomic::check_output_dir(dir)?;
            (dir.clone(), false)
        }
        None => {
            let dir =
                std::env::temp_dir().join(format!("mechknow-upside-down-{}", std::process::id()));
            std::fs::create_dir_all(&dir).map_err(|source| Error::Io {
                path: dir.clone(),
                source,
            })?;
            (dir, true)
        }
    };
    let report = run_in(gpu, request, &mut config, &out, progress);
    if scratch {
        // Best effort: a leftover scratch directory is harmless.
        let _ = std::fs::remove_dir_all(&out);
    }
    report
}

fn run_in(
    gpu: &Gpu,
    request: &CaseRequest,
    config: &mut GenerateConfig,
    out: &Path,
    progress: &Progress,
) -> Result<CaseReport> {
    let files = load_objects(config, progress)?;
    let inference = Inference::load(gpu, &request.model)?;
    let models = prepare_case_models(gpu, config, &files, progress)?;
    let scenes = make_scenes(config, &models, request.scenes, request.seed)?;
    let options = InferOptions::default();
    let mut outcomes = Vec::with_capacity(scenes.len());
    for scene in &scenes {
        outcomes.push(run_scene(gpu, &inference, scene, &options, out)?);
    }
    let successes = outcomes.iter().filter(|o| o.verdict.success).count();
    Ok(CaseReport {
        scenes: outcomes,
        successes,
    })
}

fn run_scene(
    gpu: &Gpu,
    inference: &Inference,
    scene: &CaseScene,
    options: &InferOptions,
    out: &Path,
) -> Result<CaseOutcome> {
    let cloud = out.join(format!("scene{}.ply", scene.index));
    let to_camera = options.camera_in_base.inverse();
    scene.write_instance_cloud(&cloud, |p| to_camera.transform_point(p))?;
    let objects = load_scene(&SceneInput::InstanceCloud(cloud.clone()))?;
    if objects.objects.len() != scene.objects.len() {
        return Err(Error::Invalid(format!(
            "{}: read back {} objects, wrote {}",
            cloud.display(),
            objects.objects.len(),
            scene.objects.len()
        )));
    }
    let result = inference.run(gpu, &objects, options)?;
    let decision = Decision::from_result(&result);
    let verdict = judge(&decision, scene.inverted());
    Ok(CaseOutcome {
        index: scene.index,
        objects: scene.describe(),
        inverted: scene.inverted(),
        decision,
        verdict,
        cloud,
    })
}
