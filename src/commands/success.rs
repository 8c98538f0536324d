//! `mechknow success`: task success checked by physics on test scenes (`sim`), as a
//! table per task or JSON.

use std::path::PathBuf;

use crate::gpu::Gpu;
use crate::infer::run::Inference;
use crate::render::sheet::SceneView;
use crate::render::RgbaImage;
use crate::sim::trials::{self, IcpPlanner, NetworkPlanner, Planners};
use crate::sim::{Method, SuccessOptions, SuccessReport, TrialRecord};
use crate::{Error, Result};

/// What `mechknow success` was asked to do.
#[derive(Debug, Clone)]
pub struct SuccessRequest {
    /// Checkpoint for [`Method::Network`].
    pub model: Option<PathBuf>,
    /// The network method's grasp network (`--grasp-model`; `None`: `model` runs
    /// every pass).
    pub grasp_model: Option<PathBuf>,
    pub data: PathBuf,
    pub options: SuccessOptions,
    /// Training samples per pair type that [`Method::Icp`] registers against.
    pub icp_samples: usize,
}

/// Default of `--icp-samples`: a pair trial registers its 2 objects against this many
/// pair samples and the moving object against this many grasp samples (300 source
/// points, 8 yaw starts each); at 100 that is about 4.6 s per trial on the 2-core VM,
/// so 30 trials per task plan in under 3 minutes (docs/knowledge.md, "The ICP
/// estimation baseline").
pub const DEFAULT_ICP_SAMPLES: usize = 100;

/// Runs the trials; `gpu` is needed for the network method. `progress` sees each
/// trial as it ends.
pub fn success(
    gpu: Option<&Gpu>,
    request: &SuccessRequest,
    progress: &mut dyn FnMut(&TrialRecord),
) -> Result<SuccessReport> {
    request.options.validate()?;
    if !request.data.is_dir() {
        return Err(Error::Invalid(format!(
            "--data {}: not a directory (the shards written by `mechknow generate`)",
            request.data.display()
        )));
    }
    match request.options.method {
        Method::Truth => trials::run(&request.data, &request.options, None, progress),
        Method::Network => {
            let (Some(gpu), Some(model)) = (gpu, request.model.as_ref()) else {
                return Err(Error::Invalid(
                    "the network method needs a GPU and --model CKPT".into(),
                ));
            };
            // The dataset first: a dataset without source records fails before the model load.
            trials::load(&request.data, request.options.split)?;
            let inference = Inference::load_with_grasp(gpu, model, request.grasp_model.as_deref())?;
            let planner = NetworkPlanner {
                gpu,
                inference: &inference,
                grasp_anchor: request.options.grasp_anchor,
                place_fit: request.options.place_fit,
                handle_fit: request.options.handle_fit,
            };
            trials::run(&request.data, &request.options, Some(&planner), progress)
        }
        Method::Icp => {
            // The test split first: its source records are checked before the search.
            trials::load(&request.data, request.options.split)?;
            let planner =
                IcpPlanner::load(&request.data, request.icp_samples, request.options.seed)?;
            let planners = Planners {
                network: None,
                icp: Some(&planner),
            };
            trials::run_with(&request.data, &request.options, planners, progress)
        }
    }
}

/// Several methods on the same drawn scenes (the draw depends on the seed and the
/// task only), one report each.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    pub reports: Vec<SuccessReport>,
}

/// Runs `methods` one after the other (each at most once) on the request's scenes.
pub fn compare(
    gpu: Option<&Gpu>,
    request: &SuccessRequest,
    methods: &[Method],
    progress: &mut dyn FnMut(&TrialRecord),
) -> Result<Comparison> {
    if methods.is_empty() {
        return Err(Error::Invalid("no method given".into()));
    }
    for (i, m) in methods.iter().enumerate() {
        if methods[..i].contains(m) {
            return Err(Error::Invalid(format!(
                "method '{}' is given twice",
                m.name()
            )));
        }
    }
    let mut reports = Vec::with_capacity(methods.len());
    for &method in methods {
        let mut one = request.clone();
        one.options.method = method;
        reports.push(success(gpu, &one, progress)?);
    }
    Ok(Comparison { reports })
}

/// `network,icp`: a comma list of methods.
pub fn parse_methods(text: &str) -> Result<Vec<Method>> {
    text.split(',').map(str::parse).collect()
}

impl Comparison {
    /// JSON: `success_rate` and `trials` keyed by method, then task; each method's
    /// full report under `reports`, keyed by method.
    pub fn to_json(&self) -> serde_json::Value {
        let by_method = |f: &dyn Fn(&crate::sim::TaskSummary) -> serde_json::Value| {
            serde_json::Value::Object(
                self.reports
                    .iter()
                    .map(|r| {
                        let tasks = r
                            .tasks
                            .iter()
                            .map(|t| (t.task.name().to_string(), f(t)))
                            .collect();
                        (
                            r.method.name().to_string(),
                            serde_json::Value::Object(tasks),
                        )
                    })
                    .collect(),
            )
        };
        let first = self.reports.first();
        serde_json::json!({
            "methods": self.reports.iter().map(|r| r.method).collect::<Vec<_>>(),
            "split": first.map(|r| r.split),
            "seed": first.map(|r| r.seed),
            "success_rate": by_method(&|t| serde_json::json!(t.rate)),
            "trials": by_method(&|t| serde_json::json!(t.trials)),
            "reports": serde_json::Value::Object(
                self.reports
                    .iter()
                    .map(|r| (r.method.name().to_string(), r.to_json()))
                    .collect(),
            ),
        })
    }

    /// Markdown table, methods side by side: per task the trials, then successes and
    /// rate per method, then each method's main failure cause.
    pub fn markdown(&self) -> String {
        let Some(first) = self.reports.first() else {
            return String::new();
        };
        let mut head = format!("| task ({} split) | trials |", first.split.name());
        let mut rule = "|---|---:|".to_string();
        for r in &self.reports {
            head += &format!(" {0} successes | {0} rate |", r.method.name());
            rule += "---:|---:|";
        }
        head += " main failure causes | graspable part hidden: trials (successes) |\n";
        rule += "---|---|\n";
        let mut out = head + &rule;
        for (k, t) in first.tasks.iter().enumerate() {
            let mut row = format!("| {} | {} |", t.task.name(), t.trials);
            let mut causes = Vec::new();
            let mut hidden = Vec::new();
            for r in &self.reports {
                let Some(s) = r.tasks.get(k) else { continue };
                row += &format!(" {} | {:.1}% |", s.successes, 100.0 * s.rate);
                if let Some(c) = &s.main_cause {
                    causes.push(format!("{}: {c} ({})", r.method.name(), s.causes[c]));
                }
                hidden.push(format!(
                    "{} {}",
                    r.method.name(),
                    s.hidden_grasp_part_successes
                ));
            }
            let causes = if causes.is_empty() {
                "-".to_string()
            } else {
                causes.join("; ")
            };
            // The scenes are the same for every method, so the hidden trials are too.
            let hidden = format!("{} ({})", t.hidden_grasp_part, hidden.join(", "));
            out += &format!("{row} {causes} | {hidden} |\n");
        }
        out
    }
}

/// Side of one tile of [`strip`], pixels.
pub const STRIP_TILE: u32 = 256;

/// The recorded trials of `comparison` ([`SuccessOptions::strip_trials`]) as a sheet:
/// one row per trial (methods in order, then tasks), columns the start of the
/// execution, the middle of its path and its end, as simulated. The moving object is
/// drawn in its task's function colour, the other object grey, pour particles
/// yellow; the number is the scene index. Also returns one line per row
/// (`network pour scene 12: success`). Rendered on `gpu` when given, else by the
/// CPU splatter.
pub fn strip(gpu: Option<&Gpu>, comparison: &Comparison) -> Result<(RgbaImage, Vec<String>)> {
    let mut tiles = Vec::new();
    let mut rows = Vec::new();
    for report in &comparison.reports {
        for trial in &report.strips {
            rows.push(format!(
                "{} {} scene {}: {}",
                report.method.name(),
                trial.task.name(),
                trial.scene,
                if trial.success { "success" } else { "failed" }
            ));
            let moving_label = trial.task.function().class_id();
            for frame in trial.frames.iter().take(3) {
                let mut view = SceneView {
                    number: Some(trial.scene),
                    ..Default::default()
                };
                let parts = [
                    (&frame.moving, moving_label, 1.0),
                    (&frame.other, 0, 0.0),
                    (&frame.particles, STRIP_PARTICLE_CLASS, 1.0),
                ];
                for (points, label, activated) in parts {
                    view.points
                        .extend(points.iter().map(|p| [p.x, p.y, p.z, activated]));
                    view.labels.extend(std::iter::repeat_n(label, points.len()));
                }
                tiles.push(view);
            }
        }
    }
    if tiles.is_empty() {
        return Err(Error::Invalid(
            "--strip: no trial was executed (every plan failed before the simulation, or only grasp was asked)".into(),
        ));
    }
    let mut vocabulary = crate::vocab::Vocabulary::default();
    vocabulary.functions.push("particles".into());
    let image = match gpu {
        Some(gpu) => {
            crate::render::sheet::contact_sheet_named(gpu, &tiles, 3, STRIP_TILE, &vocabulary)?
        }
        None => crate::render::sheet::cpu::contact_sheet_named(&tiles, 3, STRIP_TILE, &vocabulary)?,
    };
    Ok((image, rows))
}

/// The class id [`strip`] colours pour particles with (the first added-class colour).
const STRIP_PARTICLE_CLASS: u8 = crate::vocab::NUM_CLASSES as u8;

/// Side of one tile of [`figure`], pixels.
pub const FIGURE_TILE: u32 = 384;

/// A Fig. 7-like sheet: one row per task (its first drawn scene, the first trial's),
/// one column per method. Each tile shows the scene's points coloured by their
/// ground-truth function labels, the method's states S1-S3 as axis markers and its
/// dense hand path as a polyline; the number is the scene index. A method that finds
/// no plan for the scene leaves its tile without markers. Rendered with the GPU
/// splatter of `mechknow preview`.
pub fn figure(gpu: &Gpu, request: &SuccessRequest, methods: &[Method]) -> Result<RgbaImage> {
    request.options.validate()?;
    if methods.is_empty() {
        return Err(Error::Invalid("no method given".into()));
    }
    let data = trials::load(&request.data, request.options.split)?;
    let inference = match (methods.contains(&Method::Network), &request.model) {
        (true, Some(model)) => Some(Inference::load_with_grasp(
            gpu,
            model,
            request.grasp_model.as_deref(),
        )?),
        (true, None) => {
            return Err(Error::Invalid(
                "the network method needs --model CKPT".into(),
            ))
        }
        (false, _) => None,
    };
    let network = inference.as_ref().map(|inference| NetworkPlanner {
        gpu,
        inference,
        grasp_anchor: request.options.grasp_anchor,
        place_fit: request.options.place_fit,
        handle_fit: request.options.handle_fit,
    });
    let icp = if methods.contains(&Method::Icp) {
        Some(IcpPlanner::load(
            &request.data,
            request.icp_samples,
            request.options.seed,
        )?)
    } else {
        None
    };
    let mut meshes = trials::MeshSource::new(data.config.clone());
    let mut chain_clouds = crate::sim::contain::ChainClouds::new(data.config.clone());
    let set = &data.set;
    let n = set.num_points;
    let mut tiles = Vec::new();
    for &task in &request.options.tasks {
        let (_, scenes) = trials::draw_scenes(set, &data.sources, task, 1, request.options.seed);
        let Some(&index) = scenes.first() else {
            continue;
        };
        let pair = data
            .pair_types
            .get(index)
            .and_then(|&p| crate::data::pairs::PairType::from_id(p))
            .ok_or_else(|| Error::Invalid(format!("scene {index}: no pair type")))?;
        let points: Vec<[f32; 4]> = set.points[index * n * 4..(index + 1) * n * 4]
            .chunks_exact(4)
            .map(|p| [p[0], p[1], p[2], p[3]])
            .collect();
        let labels = set.labels[index * n..(index + 1) * n].to_vec();
        let contain_scene = (task == crate::sim::Task::Contain)
            .then(|| {
                meshes
                    .scene(pair, &data.sources[index], &set.instances[index])
                    .ok()
            })
            .flatten();
        for &method in methods {
            let planned = match method {
                Method::Truth => meshes
                    .scene(pair, &data.sources[index], &set.instances[index])
                    .and_then(|scene| trials::truth_plan(set, index, &scene))
                    .ok(),
                Method::Network if task == crate::sim::Task::Contain => {
                    match (network.as_ref(), contain_scene.as_ref()) {
                        (Some(p), Some(scene)) => trials::contain_network_plan(
                            p,
                            &mut chain_clouds,
                            set,
                            index,
                            &data.sources[index],
                            scene,
                            request.options.seed,
                        )
                        .ok(),
                        _ => None,
                    }
                }
                Method::Network => network
                    .as_ref()
                    .and_then(|p| trials::network_plan(p, set, index).ok()),
                Method::Icp => icp
                    .as_ref()
                    .and_then(|p| trials::icp_plan(p, set, index, pair).ok()),
            };
            let mut view = SceneView {
                points: points.clone(),
                labels: labels.clone(),
                number: Some(index),
                ..Default::default()
            };
            if let Some((function, role, states, grasp)) = planned {
                let at = |k: usize| states[k.min(states.len() - 1)].to_array7();
                if !states.is_empty() {
                    view.states = Some([at(0), at(1), at(2)]);
                }
                let scene_points = &set.points[index * n * 4..(index + 1) * n * 4];
                // A contain carry is planned past the whole cabinet, as the trials plan
                // it, also where the scene's drawer is the chain's crop.
                let scene_points = match (task, &contain_scene) {
                    (crate::sim::Task::Contain, Some(scene)) => trials::contain_transit_points(
                        scene,
                        scene_points,
                        chain_clouds.scenes_cropped(),
                    ),
                    _ => scene_points.to_vec(),
                };
                if let Ok(plan) =
                    trials::plan_task_path(task, &scene_points, function, role, states, grasp, None)
                {
                    view.path = Some(plan.path.iter().map(|p| p.position.to_array()).collect());
                }
            }
            tiles.push(view);
        }
    }
    if tiles.is_empty() {
        return Err(Error::Invalid(format!(
            "no scenes of the requested tasks in the {} split",
            request.options.split.name()
        )));
    }
    // The dataset's classes colour the labels (an added class such as contain too).
    let vocabulary = crate::data::shard::dataset_vocabulary(&request.data)?.unwrap_or_default();
    crate::render::sheet::contact_sheet_named(gpu, &tiles, methods.len(), FIGURE_TILE, &vocabulary)
}
