//! Trials: seeded test scenes per task, a plan per scene (network or ground truth),
//! executed and judged ([`super::tasks`]), counted per task.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::Instant;

use glam::Vec3;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use super::contain;
use super::tasks::{self, check_grasp, Cause, HandPath, Recording};
use super::world::SimObject;
use crate::data::config::{GenerateConfig, PourApproach};
use crate::data::pairs::{AddedClass, PairType, CONTAIN_PAIR_TYPES};
use crate::data::shard::{
    load_split_with_extras, read_shard_config, split_files, SceneSet, SceneSources, SourceKind,
    Split,
};
use crate::data::states::{state_poses, ObjectGeometry, PlacedObject};
use crate::data::{catalogue, surface, Category, Function, Mesh};
use crate::gpu::Gpu;
use crate::infer::fusion::{ClassCounts, FusionOutcome, ObjectRole};
use crate::infer::fusion::{GraspAnchor, PlaceFit, MIN_GRASP_PART_POINTS};
use crate::infer::icp::{self, IcpLibrary, IcpOptions, IcpTarget};
use crate::infer::input::{ObjectCloud, SceneObjects};
use crate::infer::run::{InferOptions, Inference};
use crate::infer::trajectory::{self, PlanFrame, TrajectoryConfig};
use crate::infer::{chain, Pose, BASE_FRAME};
use crate::{Error, Result};

/// The tasks of the paper's robot experiments, plus grasp, plus the few-shot contain
/// task of Sec. IV-E (a case into a drawer, [`super::contain`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    Pour,
    Pound,
    Place,
    Grasp,
    Contain,
}

impl Task {
    /// The paper's four tasks (`all`); contain is asked for by name.
    pub const ALL: [Task; 4] = [Task::Pour, Task::Pound, Task::Place, Task::Grasp];

    pub fn name(self) -> &'static str {
        match self {
            Task::Pour => "pour",
            Task::Pound => "pound",
            Task::Place => "place",
            Task::Grasp => "grasp",
            Task::Contain => "contain",
        }
    }

    /// The function whose rules plan the task's scenes (contain follows support's).
    pub fn function(self) -> Function {
        match self {
            Task::Pour => Function::Pour,
            Task::Pound => Function::Pound,
            Task::Place | Task::Contain => Function::Support,
            Task::Grasp => Function::Grasp,
        }
    }

    /// The class id of the task's scenes (`SceneSet::function`).
    pub fn scene_class(self) -> u8 {
        match self {
            Task::Contain => AddedClass::Contain.class_id(),
            other => other.function().class_id(),
        }
    }

    /// `pour`, `pound`, `place`, `grasp`, `contain`, a comma list of them, or `all`
    /// (the first four).
    pub fn parse_list(text: &str) -> Result<Vec<Task>> {
        let t = text.trim();
        if t == "all" {
            return Ok(Task::ALL.to_vec());
        }
        let mut tasks = Vec::new();
        for name in t.split(',').map(str::trim) {
            let task = Task::ALL
                .into_iter()
                .chain([Task::Contain])
                .find(|x| x.name() == name)
                .ok_or_else(|| {
                    Error::Invalid(format!(
                        "unknown task '{name}' (expected pour, pound, place, grasp, contain, a comma list of them, or all)"
                    ))
                })?;
            if tasks.contains(&task) {
                return Err(Error::Invalid(format!("task '{name}' given twice")));
            }
            tasks.push(task);
        }
        Ok(tasks)
    }
}

/// Where a trial's plan comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// The network, exactly as `mechknow infer` runs it on the scene's two clouds.
    Network,
    /// The scene's ground-truth states and the rule grasp of the moving object.
    Truth,
    /// The paper's ICP estimation baseline ([`crate::infer::icp`]): the states of the
    /// best-fitting training sample of the scene's pair type, carried over.
    Icp,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Network => "network",
            Method::Truth => "truth",
            Method::Icp => "icp",
        }
    }
}

impl std::str::FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Method> {
        match s.trim() {
            "network" => Ok(Method::Network),
            "truth" => Ok(Method::Truth),
            "icp" => Ok(Method::Icp),
            _ => Err(Error::Invalid(format!(
                "unknown method '{s}' (expected network, truth or icp)"
            ))),
        }
    }
}

/// What to run.
#[derive(Clone, Debug, PartialEq)]
pub struct SuccessOptions {
    pub split: Split,
    pub tasks: Vec<Task>,
    /// Trials per task (at most the split's scenes of the task).
    pub trials: usize,
    pub method: Method,
    pub seed: u64,
    /// Moves the goal states (S2, S3; for grasp scenes the grasp) by this offset before
    /// the path is planned: a deliberately wrong plan, to show the checks can fail.
    pub goal_shift_m: Option<[f32; 3]>,
    /// The first this many executed trials of each task also keep their start, middle
    /// and end ([`TrialStrip`], for `mechknow success --strip`).
    pub strip_trials: usize,
    /// Where the network's grasp states are anchored (as `mechknow infer
    /// --grasp-anchor`).
    pub grasp_anchor: GraspAnchor,
    /// Where the network's support-rule plans put the moving object down (as
    /// `mechknow infer --place-fit`); `None`: `network` for place, and
    /// [`chain::CONTAIN_PLACE_FIT`] for contain, as `mechknow chain contain`.
    pub place_fit: Option<PlaceFit>,
    /// Where the contain chain takes the drawer's handle (as `mechknow chain contain
    /// --handle-fit`).
    pub handle_fit: chain::HandleFit,
}

impl Default for SuccessOptions {
    fn default() -> Self {
        SuccessOptions {
            split: Split::Test,
            tasks: Task::ALL.to_vec(),
            trials: 30,
            method: Method::Network,
            seed: 0,
            goal_shift_m: None,
            strip_trials: 0,
            grasp_anchor: GraspAnchor::default(),
            place_fit: None,
            handle_fit: chain::HandleFit::default(),
        }
    }
}

impl SuccessOptions {
    /// Bad options are errors before any work.
    pub fn validate(&self) -> Result<()> {
        if self.trials == 0 {
            return Err(Error::Invalid(
                "--trials must be at least 1 (trials per task)".into(),
            ));
        }
        if self.tasks.is_empty() {
            return Err(Error::Invalid("no task given".into()));
        }
        if let Some(s) = self.goal_shift_m {
            if !s.iter().all(|v| v.is_finite()) {
                return Err(Error::Invalid(format!("goal shift {s:?} is not finite")));
            }
        }
        if self.method == Method::Icp && self.tasks.contains(&Task::Contain) {
            return Err(Error::Invalid(
                "--method icp is not supported for the contain task (the baseline has no drawer-opening chain); use truth or network".into(),
            ));
        }
        Ok(())
    }
}

/// One trial.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialRecord {
    pub task: Task,
    /// Scene index within the split.
    pub scene: usize,
    pub instances: String,
    pub success: bool,
    /// The counted cause of a failure.
    pub cause: Option<String>,
    pub detail: Option<String>,
    /// Points of the moving object's cloud on its graspable part (within
    /// [`PART_POINT_M`](super::PART_POINT_M)): a handle the view hides has next to
    /// none, and no plan from the cloud can find it. `None`: the scene moves nothing.
    pub grasp_part_points: Option<usize>,
    pub inference_s: f64,
    pub simulation_s: f64,
}

/// Fewer points than this on the graspable part is a part the view hides: as few as
/// the part anchor refuses to anchor on ([`MIN_GRASP_PART_POINTS`]).
pub const HIDDEN_PART_POINTS: usize = MIN_GRASP_PART_POINTS;

/// The trials of one task.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskSummary {
    pub task: Task,
    pub requested: usize,
    /// Scenes of the task in the split that can be rebuilt (trials are at most this many).
    pub available: usize,
    pub trials: usize,
    pub successes: usize,
    pub rate: f64,
    /// Failures per cause.
    pub causes: BTreeMap<String, usize>,
    /// The most frequent cause (ties: the first by name).
    pub main_cause: Option<String>,
    /// Trials whose view shows fewer than [`HIDDEN_PART_POINTS`] points of the moving
    /// object's graspable part ([`TrialRecord::grasp_part_points`]), and how many of
    /// them succeeded: a handle the camera cannot see.
    pub hidden_grasp_part: usize,
    pub hidden_grasp_part_successes: usize,
    /// Planning time of the task's trials (the network's inference, or ICP), seconds.
    pub inference_seconds: f64,
    /// Physics time of the task's trials (path, execution and judgement), seconds.
    pub sim_seconds: f64,
}

/// Everything `mechknow success` reports.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SuccessReport {
    pub method: Method,
    pub split: Split,
    pub seed: u64,
    pub tasks: Vec<TaskSummary>,
    pub records: Vec<TrialRecord>,
    pub inference_s: f64,
    pub simulation_s: f64,
    /// Pictures of the first trials ([`SuccessOptions::strip_trials`]); not in the JSON.
    #[serde(skip)]
    pub strips: Vec<TrialStrip>,
}

/// One recorded trial for a picture: the scene-frame surface points of the moving
/// object, of the other one and the pour particles, at the execution's start, the
/// middle of its path and its end.
#[derive(Clone, Debug, PartialEq)]
pub struct TrialStrip {
    pub task: Task,
    pub scene: usize,
    pub success: bool,
    pub frames: Vec<StripFrame>,
}

/// One moment of a [`TrialStrip`].
#[derive(Clone, Debug, PartialEq)]
pub struct StripFrame {
    pub time_s: f32,
    pub moving: Vec<Vec3>,
    pub other: Vec<Vec3>,
    pub particles: Vec<Vec3>,
}

/// Surface points per object in a [`TrialStrip`].
pub const STRIP_POINTS: usize = 3000;

impl TrialStrip {
    fn new(
        task: Task,
        scene: usize,
        success: bool,
        moving: &SimObject,
        other: &SimObject,
        recording: &Recording,
    ) -> TrialStrip {
        let local = moving.surface_points(STRIP_POINTS, scene as u64);
        let other: Vec<Vec3> = other
            .surface_points(STRIP_POINTS, scene as u64 + 1)
            .iter()
            .map(|p| *p + other.origin)
            .collect();
        let frames = recording
            .snapshots
            .iter()
            .map(|s| StripFrame {
                time_s: s.time_s,
                moving: local
                    .iter()
                    .map(|p| s.moving.position + s.moving.orientation * *p)
                    .collect(),
                other: other.clone(),
                particles: s.particles.clone(),
            })
            .collect();
        TrialStrip {
            task,
            scene,
            success,
            frames,
        }
    }
}

impl SuccessReport {
    /// JSON: `success_rate` and `trials` keyed by task, then the per-task summaries
    /// and the per-trial records.
    pub fn to_json(&self) -> serde_json::Value {
        let by_task = |f: &dyn Fn(&TaskSummary) -> serde_json::Value| {
            serde_json::Value::Object(
                self.tasks
                    .iter()
                    .map(|t| (t.task.name().to_string(), f(t)))
                    .collect(),
            )
        };
        serde_json::json!({
            "method": self.method,
            "split": self.split,
            "seed": self.seed,
            "success_rate": by_task(&|t| serde_json::json!(t.rate)),
            "trials": by_task(&|t| serde_json::json!(t.trials)),
            "inference_seconds": by_task(&|t| serde_json::json!(t.inference_seconds)),
            "sim_seconds": by_task(&|t| serde_json::json!(t.sim_seconds)),
            "tasks": self.tasks,
            "records": self.records,
            "timing": {"inference_s": self.inference_s, "simulation_s": self.simulation_s},
        })
    }

    /// Markdown table: per task trials, successes, rate, the main failure cause, the
    /// trials whose view hides the graspable part, and the planning (inference) and
    /// simulation seconds.
    pub fn markdown(&self) -> String {
        let mut out = format!(
            "| task ({}, {} split) | trials | successes | rate | main failure cause | graspable part hidden: trials (successes) | inference s | simulation s |\n|---|---:|---:|---:|---|---:|---:|---:|\n",
            self.method.name(),
            self.split.name()
        );
        for t in &self.tasks {
            let cause = t
                .main_cause
                .as_ref()
                .map(|c| format!("{c} ({})", t.causes[c]))
                .unwrap_or_else(|| "-".into());
            out += &format!(
                "| {} | {} | {} | {:.1}% | {} | {} ({}) | {:.1} | {:.1} |\n",
                t.task.name(),
                t.trials,
                t.successes,
                100.0 * t.rate,
                cause,
                t.hidden_grasp_part,
                t.hidden_grasp_part_successes,
                t.inference_seconds,
                t.sim_seconds
            );
        }
        out
    }
}

/// The network side of `Method::Network`.
pub struct NetworkPlanner<'a> {
    pub gpu: &'a Gpu,
    pub inference: &'a Inference,
    pub grasp_anchor: GraspAnchor,
    pub place_fit: Option<PlaceFit>,
    /// Where the contain chain takes the drawer's handle.
    pub handle_fit: chain::HandleFit,
}

/// The ICP side of `Method::Icp`: training samples per pair type and the registration
/// options.
pub struct IcpPlanner {
    pub library: IcpLibrary,
    pub options: IcpOptions,
}

impl IcpPlanner {
    /// Draws `samples` training scenes per pair type from the dataset's training split.
    pub fn load(dir: &Path, samples: usize, seed: u64) -> Result<IcpPlanner> {
        Ok(IcpPlanner {
            library: IcpLibrary::load(dir, Split::Train, samples, seed)?,
            options: IcpOptions::default(),
        })
    }
}

/// The planners [`run_with`] may use, one per method that needs one.
#[derive(Clone, Copy, Default)]
pub struct Planners<'a> {
    pub network: Option<&'a NetworkPlanner<'a>>,
    pub icp: Option<&'a IcpPlanner>,
}

/// A plan to execute: the hand path (starting at the grasp) and which object moves.
#[derive(Clone, Debug, PartialEq)]
pub struct TrialPlan {
    pub function: Function,
    pub moving: ObjectRole,
    pub grasp: Pose,
    pub path: Vec<Pose>,
}

/// A scene ready for trials: its objects rebuilt and placed.
pub struct SceneObjectsSim {
    pub pair: PairType,
    /// Activated, then associated (when the pair has one).
    pub objects: Vec<SimObject>,
    /// Full-surface geometry per object (the state rules' input) and its placement.
    pub geometry: Vec<(ObjectGeometry, crate::data::states::Placement)>,
    /// How far the scene's open drawer is pulled out, metres as placed (`None`: the
    /// scene has no open drawer).
    pub opening_m: Option<f32>,
}

/// Rebuilds catalogue meshes for scene sources (cached per instance).
pub struct MeshSource {
    config: GenerateConfig,
    cache: HashMap<(Category, u32, bool), (Mesh, ObjectGeometry)>,
}

/// Seed of the surface sample the rule grasp is computed from.
const GEOMETRY_SEED: u64 = 0x6e0_5eed;

impl MeshSource {
    pub fn new(config: GenerateConfig) -> MeshSource {
        MeshSource {
            config,
            cache: HashMap::new(),
        }
    }

    /// The scene's objects where it placed them; `names` are the shard's instance names.
    pub fn scene(
        &mut self,
        pair: PairType,
        sources: &SceneSources,
        names: &str,
    ) -> Result<SceneObjectsSim> {
        let (first, second) = names.split_once('+').unwrap_or((names, ""));
        let want = if pair.associated.is_some() { 2 } else { 1 };
        let mut objects = Vec::with_capacity(want);
        let mut geometry = Vec::with_capacity(want);
        let mut opening_m = None;
        for (k, name) in [first, second].into_iter().take(want).enumerate() {
            let Some(src) = sources[k] else {
                return Err(Error::Invalid(format!(
                    "object '{name}' has no source record (could not be identified when the shard was written)"
                )));
            };
            if src.kind == SourceKind::File {
                return Err(Error::Invalid(format!(
                    "object '{name}' is a mesh/scan file ([[objects]] entry {}): success checks on file objects are not supported yet; use catalogue scenes",
                    src.index
                )));
            }
            if src.index as usize >= self.config.catalogue.get(src.category) {
                return Err(Error::Invalid(format!(
                    "object '{name}': catalogue index {} is beyond the config's {} {} instances",
                    src.index,
                    self.config.catalogue.get(src.category),
                    src.category
                )));
            }
            // The pair type says which object is an open drawer (its record names the
            // drawer instance).
            let role = [ObjectRole::Activated, ObjectRole::Associated][k];
            let open = pair.is_open(role);
            let key = (src.category, src.index, open);
            if !self.cache.contains_key(&key) {
                let (index, seed) = (src.index as usize, self.config.seed);
                let mesh = if open {
                    catalogue::open_instance(src.category, index, seed)?
                } else {
                    catalogue::instance(src.category, index, seed)?
                };
                let cloud = surface::sample_surface(
                    &mesh,
                    self.config.samples_per_instance,
                    GEOMETRY_SEED,
                )?;
                let geom = ObjectGeometry::from_cloud(&cloud)?;
                self.cache.insert(key, (mesh, geom));
            }
            let (mesh, geom) = &self.cache[&key];
            if mesh.name != name {
                return Err(Error::Invalid(format!(
                    "rebuilt {} {} is '{}', the scene names '{name}' (dataset from another catalogue version?)",
                    src.category, src.index, mesh.name
                )));
            }
            if open {
                let opening = catalogue::drawer_opening(src.index as usize, self.config.seed);
                opening_m = Some(opening as f32 * src.placement.scale);
            }
            objects.push(SimObject::placed(mesh, &src.placement)?);
            geometry.push((geom.clone(), src.placement));
        }
        Ok(SceneObjectsSim {
            pair,
            objects,
            geometry,
            opening_m,
        })
    }
}

fn pose7(v: &[f32]) -> Result<Pose> {
    let a: [f32; 7] = v
        .try_into()
        .map_err(|_| Error::Invalid("state is not 7 values".into()))?;
    Ok(Pose::from_array7(&a, "state")?)
}

/// The ground-truth plan: the scene's states; the grasp from the state rules on the
/// moving object alone (the grasp scene's state for grasp scenes).
pub fn truth_plan(
    set: &SceneSet,
    index: usize,
    scene: &SceneObjectsSim,
) -> Result<(Function, ObjectRole, Vec<Pose>, Pose)> {
    let s = &set.states[index * 21..(index + 1) * 21];
    let states: Vec<Pose> = (0..3)
        .map(|k| pose7(&s[k * 7..(k + 1) * 7]))
        .collect::<Result<_>>()?;
    let function = scene.pair.function;
    let role = scene
        .pair
        .moving_object()
        .ok_or_else(|| Error::Invalid("a no-function scene has no plan".into()))?;
    if function == Function::Grasp {
        return Ok((function, role, vec![states[0]], states[0]));
    }
    let k = usize::from(role == ObjectRole::Associated);
    let (geometry, placement) = &scene.geometry[k];
    let object = &scene.objects[k];
    let single = PairType {
        function: Function::Grasp,
        activated: object.category,
        associated: None,
        upside_down: None,
        open: None,
        class: None,
    };
    let placed = [PlacedObject {
        category: object.category,
        has_handle: object.has_handle,
        geometry,
        placement: *placement,
    }];
    let g = state_poses(&single, &placed, PourApproach::XSides)?;
    Ok((function, role, states, pose7(&g[0])?))
}

/// The network's plan on the scene's two clouds (the shard points split by the
/// activated flag), as `mechknow infer` runs it.
pub fn network_plan(
    planner: &NetworkPlanner<'_>,
    set: &SceneSet,
    index: usize,
) -> std::result::Result<(Function, ObjectRole, Vec<Pose>, Pose), Cause> {
    let n = set.num_points;
    let points = &set.points[index * n * 4..(index + 1) * n * 4];
    let clouds = crate::infer::icp::split_objects(points);
    let names = ["activated", "associated"];
    let objects = SceneObjects {
        objects: clouds
            .into_iter()
            .zip(names)
            .filter(|(c, _)| !c.is_empty())
            .map(|(points, name)| ObjectCloud {
                name: name.to_string(),
                points,
            })
            .collect(),
        frame: BASE_FRAME,
    };
    let result = planner
        .inference
        .run(
            planner.gpu,
            &objects,
            &InferOptions {
                grasp_anchor: planner.grasp_anchor,
                place_fit: planner.place_fit.unwrap_or_default(),
                ..InferOptions::default()
            },
        )
        .map_err(|e| Cause::new("inference failed", e.to_string()))?;
    tasks::plan_parts(&result, "the network found no function")
}

/// The network's plan of a contain scene: the `mechknow chain contain` sequence on the
/// scene's clouds and its open drawer's closed twin ([`contain::chain_plan`]); `seed`
/// (with the scene index) draws the closed cloud's sensor noise.
pub fn contain_network_plan(
    planner: &NetworkPlanner<'_>,
    clouds: &mut contain::ChainClouds,
    set: &SceneSet,
    index: usize,
    sources: &SceneSources,
    scene: &SceneObjectsSim,
    seed: u64,
) -> std::result::Result<(Function, ObjectRole, Vec<Pose>, Pose), Cause> {
    let (Some(drawer), Some(opening_m)) = (sources[0], scene.opening_m) else {
        return Err(Cause::new(
            "plan failed",
            format!(
                "scene {index} has no open drawer with a source record ({})",
                scene.pair.name()
            ),
        ));
    };
    let n = set.num_points;
    contain::chain_plan(
        clouds,
        planner.gpu,
        planner.inference,
        InferOptions {
            grasp_anchor: planner.grasp_anchor,
            place_fit: planner.place_fit.unwrap_or(chain::CONTAIN_PLACE_FIT),
            ..InferOptions::default()
        },
        planner.handle_fit,
        &contain::ChainScene {
            points: &set.points[index * n * 4..(index + 1) * n * 4],
            drawer: &drawer,
            case_source: sources[1].as_ref(),
            opening_m,
            seed: seed ^ (index as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
        },
    )
}

/// The ICP baseline's plan: the scene's two clouds (split by the activated flag, as
/// [`network_plan`] gets them) registered against the training samples of the scene's
/// pair type (the baseline estimates per task, so the function is the scene's); the
/// grasp from a second estimate on the moving object alone against the grasp samples
/// of its category, as the network's second pass.
pub fn icp_plan(
    planner: &IcpPlanner,
    set: &SceneSet,
    index: usize,
    pair: PairType,
) -> std::result::Result<(Function, ObjectRole, Vec<Pose>, Pose), Cause> {
    let failed = |e: Error| Cause::new("plan failed", e.to_string());
    let n = set.num_points;
    let clouds = icp::split_objects(&set.points[index * n * 4..(index + 1) * n * 4]);
    let want = if pair.associated.is_some() { 2 } else { 1 };
    let names = ["activated object", "associated object"];
    let targets: Vec<IcpTarget> = clouds[..want]
        .iter()
        .zip(names)
        .map(|(c, name)| IcpTarget::new(c, &planner.options, name))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| failed(e.into()))?;
    let refs: Vec<&IcpTarget> = targets.iter().collect();
    let found = icp::estimate(&planner.library, pair, &refs, &planner.options).map_err(failed)?;
    if pair.function == Function::Grasp {
        return Ok((
            pair.function,
            found.moving,
            found.states.clone(),
            found.states[0],
        ));
    }
    let m = usize::from(found.moving == ObjectRole::Associated);
    let category = if m == 0 {
        pair.activated
    } else {
        pair.associated.unwrap_or(pair.activated)
    };
    let single = PairType {
        function: Function::Grasp,
        activated: category,
        associated: None,
        upside_down: None,
        open: None,
        class: None,
    };
    let grasp = icp::estimate(&planner.library, single, &[&targets[m]], &planner.options)
        .map_err(|e| Cause::new("no grasp", e.to_string()))?;
    Ok((pair.function, found.moving, found.states, grasp.states[0]))
}

/// The dense hand path of a trial of `task` on the scene's `points` (`[x, y, z,
/// activated]`): [`plan_path`], for contain past the drawer's cabinet
/// ([`contain::transit`]).
pub fn plan_task_path(
    task: Task,
    points: &[f32],
    function: Function,
    role: ObjectRole,
    states: Vec<Pose>,
    grasp: Pose,
    shift: Option<[f32; 3]>,
) -> Result<TrialPlan> {
    let transit = match (task, states.first()) {
        (Task::Contain, Some(start)) => Some(
            contain::transit(points, start.position).ok_or_else(|| {
                Error::Invalid(
                    "contain path: the scene has no drawer or no case points to plan the carry past the cabinet".into(),
                )
            })?,
        ),
        _ => None,
    };
    plan_path_over(function, role, states, grasp, shift, transit)
}

/// The points a contain carry is planned past the cabinet from ([`plan_task_path`]):
/// the scene's, or, where its open drawer is the chain's crop
/// (`augmentation.crop_open_drawer`: the cabinet is cut away), the open drawer's
/// placed mesh vertices (its whole surface, cabinet top included, as the robot's scan
/// before the crop shows it) with the scene's case points.
pub fn contain_transit_points(scene: &SceneObjectsSim, points: &[f32], cropped: bool) -> Vec<f32> {
    let Some(drawer) = scene.objects.first().filter(|_| cropped) else {
        return points.to_vec();
    };
    let mut out: Vec<f32> = drawer
        .local
        .iter()
        .flat_map(|v| {
            let p = *v + drawer.origin;
            [p.x, p.y, p.z, 1.0]
        })
        .collect();
    out.extend(
        points
            .chunks_exact(4)
            .filter(|p| p[3] < 0.5 && !crate::data::resample::is_pad(p))
            .flatten(),
    );
    out
}

/// Builds the dense hand path (as `infer` does) after the optional goal shift.
pub fn plan_path(
    function: Function,
    role: ObjectRole,
    states: Vec<Pose>,
    grasp: Pose,
    shift: Option<[f32; 3]>,
) -> Result<TrialPlan> {
    plan_path_over(function, role, states, grasp, shift, None)
}

/// [`plan_path`] with a way past an obstacle: with a [`contain::Transit`] the moving
/// object's state point moves horizontally to its `rise_from`, rises straight up to
/// its `height` (or the middle state's, if higher), moves across at that height to
/// above the middle state and descends to it. Without, it rises straight up to the
/// middle state's height when that is higher than the start.
pub fn plan_path_over(
    function: Function,
    role: ObjectRole,
    mut states: Vec<Pose>,
    mut grasp: Pose,
    shift: Option<[f32; 3]>,
    transit: Option<contain::Transit>,
) -> Result<TrialPlan> {
    if let Some(s) = shift {
        let d = Vec3::from(s);
        if function == Function::Grasp {
            grasp.position += d;
            for st in states.iter_mut() {
                st.position += d;
            }
        } else {
            for st in states.iter_mut().skip(1) {
                st.position += d;
            }
        }
    }
    // Execution lifts the object straight up before it moves across, so the carry
    // does not sweep through the other object: to the middle state's height, or past
    // an obstacle by its transit.
    if function != Function::Grasp && states.len() >= 2 {
        let (start, middle) = (states[0], states[1]);
        let across = transit
            .map_or(f32::NEG_INFINITY, |t| t.height)
            .max(start.position.z)
            .max(middle.position.z);
        let mut way = Vec::new();
        let mut at = start;
        if let Some(t) = transit.filter(|t| t.rise_from != start.position) {
            at.position = t.rise_from;
            way.push(at);
        }
        if across > at.position.z {
            at.position.z = across;
            way.push(at);
        }
        // Without a transit the object moves straight from its lifted start, as
        // before: only a transit descends onto the middle state.
        if transit.is_some() && across > middle.position.z {
            let mut over = middle;
            over.position.z = across;
            way.push(over);
        }
        states.splice(1..1, way);
    }
    let outcome = FusionOutcome {
        function,
        class: None,
        counts: ClassCounts::default(),
        moving_object: Some(role),
        states,
        ignored_points: 0,
    };
    let plan = trajectory::plan_in(
        &outcome,
        Some(&grasp),
        PlanFrame::Base,
        &TrajectoryConfig::default(),
    )?;
    let grasp = plan.base.grasp.as_ref().map_or(grasp, |g| g.pose);
    Ok(TrialPlan {
        function,
        moving: role,
        grasp,
        path: plan.base.dense_path.iter().map(|p| p.pose).collect(),
    })
}

/// Executes `plan` for `task` on the scene; `Ok(())` is a success.
/// With `record`, the execution keeps its start, middle and end (pour, pound, place).
pub fn execute(
    task: Task,
    scene: &SceneObjectsSim,
    plan: &TrialPlan,
    record: Option<&mut Recording>,
) -> tasks::Verdict {
    if plan.function != task.function() {
        return Err(Cause::new(
            "wrong function",
            format!(
                "planned {} for a {} scene",
                plan.function.name(),
                task.name()
            ),
        ));
    }
    let want = scene.pair.moving_object();
    if want != Some(plan.moving) {
        return Err(Cause::new(
            "moved the wrong object",
            format!("moved the {:?} object", plan.moving),
        ));
    }
    let k = usize::from(plan.moving == ObjectRole::Associated);
    let moving = &scene.objects[k];
    if task == Task::Grasp {
        return check_grasp(moving, &plan.grasp, true);
    }
    check_grasp(moving, &plan.grasp, false)?;
    let other = &scene.objects[1 - k];
    let path = HandPath::new(&plan.path)?;
    match task {
        Task::Pour => tasks::pour(moving, other, &path, record).0,
        Task::Pound => tasks::pound(moving, other, &path, record),
        Task::Place => tasks::place(moving, other, &path, record).0,
        Task::Grasp => Ok(()),
        Task::Contain => {
            let (Some(opening_m), Some((_, placement))) =
                (scene.opening_m, scene.geometry.get(1 - k))
            else {
                return Err(Cause::new(
                    "world",
                    format!("scene '{}' has no open drawer", other.name),
                ));
            };
            contain::carry_into_drawer(moving, other, placement, opening_m, &path, record)
        }
    }
}

/// The scenes of `task` in the split, shuffled by `seed`, at most `trials`.
/// Only scenes whose objects all have a source record can be rebuilt and are drawn
/// (the upside-down twins have none); the count returned is of those.
pub fn draw_scenes(
    set: &SceneSet,
    sources: &[SceneSources],
    task: Task,
    trials: usize,
    seed: u64,
) -> (usize, Vec<usize>) {
    let class = task.scene_class();
    let rebuildable = |i: usize| {
        let names = set.instances[i].split('+');
        sources.get(i).is_some_and(|src| {
            names
                .zip(src)
                .all(|(name, s)| name.is_empty() || s.is_some())
        })
    };
    let mut all: Vec<usize> = (0..set.len())
        .filter(|&i| set.function[i] == class && rebuildable(i))
        .collect();
    let available = all.len();
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ (0x7a5c << (task as u32 * 8)));
    all.shuffle(&mut rng);
    all.truncate(trials);
    (available, all)
}

/// A split loaded for trials.
pub struct TrialData {
    pub set: SceneSet,
    pub pair_types: Vec<u8>,
    pub sources: Vec<SceneSources>,
    pub config: GenerateConfig,
}

/// Loads the split with its source records and the generation config.
pub fn load(dir: &Path, split: Split) -> Result<TrialData> {
    let (set, extras) = load_split_with_extras(dir, split)?;
    let Some(sources) = extras.sources else {
        return Err(Error::Invalid(format!(
            "{}: the {} shards do not record which instance, view and placement each object used; regenerate the dataset with this version of `mechknow generate`",
            dir.display(),
            split.name()
        )));
    };
    let files = split_files(dir, split)?;
    let first = files
        .first()
        .ok_or_else(|| Error::Invalid(format!("{}: no {} shards", dir.display(), split.name())))?;
    // The header alone: the split was read and checked above, with the dataset's
    // vocabulary (a shard read on its own is checked against the default one).
    let config_json = read_shard_config(&first.1).ok_or_else(|| {
        Error::Invalid(format!(
            "{}: no 'config' in the shard's metadata",
            first.1.display()
        ))
    })?;
    let config: GenerateConfig = serde_json::from_str(&config_json).map_err(|e| {
        Error::Invalid(format!(
            "{}: metadata 'config' is not a generation config: {e}",
            first.1.display()
        ))
    })?;
    Ok(TrialData {
        set,
        pair_types: extras.pair_types,
        sources,
        config,
    })
}

/// Before contain trials: the split has `contain(drawer_open,case)` scenes whose
/// objects can be rebuilt, and a network has the contain class.
fn check_contain(
    set: &SceneSet,
    pair_types: &[u8],
    sources: &[SceneSources],
    split: Split,
    network: Option<&NetworkPlanner<'_>>,
) -> Result<()> {
    let contain = contain_pair();
    let scenes = pair_types.iter().filter(|&&p| p == contain.id()).count();
    if scenes == 0 {
        return Err(Error::Invalid(format!(
            "the {} split has no {} scenes, so there is no contain trial; generate a dataset with them, e.g. `mechknow generate --config assets/configs/data-contain.toml --out DIR`",
            split.name(),
            contain.name()
        )));
    }
    let (available, _) = draw_scenes(set, sources, Task::Contain, 1, 0);
    if available == 0 {
        return Err(Error::Invalid(format!(
            "the {} split's {scenes} contain scenes record no source for their open drawers (a dataset of an older generator); regenerate it with this version of `mechknow generate` (e.g. --config assets/configs/data-contain.toml)",
            split.name()
        )));
    }
    if let Some(n) = network {
        if !crate::infer::chain::has_contain(&n.inference.vocabulary) {
            return Err(Error::Invalid(format!(
                "the model's classes [{}] have no '{}'; contain trials need a model fine-tuned on the contain data (assets/configs/data-contain.toml, gpu-train --init-from)",
                n.inference.vocabulary.functions.join(", "),
                crate::infer::chain::CONTAIN_CLASS
            )));
        }
    }
    Ok(())
}

/// The pair type of the contain task's scenes, `contain(drawer_open,case)`.
pub fn contain_pair() -> PairType {
    let contain = CONTAIN_PAIR_TYPES
        .iter()
        .find(|p| p.class == Some(AddedClass::Contain));
    *contain.unwrap_or(&CONTAIN_PAIR_TYPES[CONTAIN_PAIR_TYPES.len() - 1])
}

/// Runs the trials. `network` is required for [`Method::Network`].
pub fn run(
    dir: &Path,
    options: &SuccessOptions,
    network: Option<&NetworkPlanner<'_>>,
    progress: &mut dyn FnMut(&TrialRecord),
) -> Result<SuccessReport> {
    let planners = Planners { network, icp: None };
    run_with(dir, options, planners, progress)
}

/// Runs the trials with the planner the method needs.
pub fn run_with(
    dir: &Path,
    options: &SuccessOptions,
    planners: Planners<'_>,
    progress: &mut dyn FnMut(&TrialRecord),
) -> Result<SuccessReport> {
    let Planners { network, icp } = planners;
    options.validate()?;
    if options.method == Method::Network && network.is_none() {
        return Err(Error::Invalid("method network needs a loaded model".into()));
    }
    if options.method == Method::Icp && icp.is_none() {
        return Err(Error::Invalid(
            "method icp needs its training samples loaded".into(),
        ));
    }
    let TrialData {
        set,
        pair_types,
        sources,
        config,
    } = load(dir, options.split)?;
    if options.tasks.contains(&Task::Contain) {
        check_contain(&set, &pair_types, &sources, options.split, network)?;
    }
    let cropped = config.augmentation.crop_open_drawer;
    let mut chain_clouds = contain::ChainClouds::new(config.clone());
    let mut meshes = MeshSource::new(config);
    let mut report = SuccessReport {
        method: options.method,
        split: options.split,
        seed: options.seed,
        tasks: Vec::new(),
        records: Vec::new(),
        inference_s: 0.0,
        simulation_s: 0.0,
        strips: Vec::new(),
    };
    for &task in &options.tasks {
        let mut strips = 0usize;
        let (available, scenes) = draw_scenes(&set, &sources, task, options.trials, options.seed);
        let mut summary = TaskSummary {
            task,
            requested: options.trials,
            available,
            trials: scenes.len(),
            successes: 0,
            rate: 0.0,
            causes: BTreeMap::new(),
            main_cause: None,
            hidden_grasp_part: 0,
            hidden_grasp_part_successes: 0,
            inference_seconds: 0.0,
            sim_seconds: 0.0,
        };
        for index in scenes {
            let pair = pair_types
                .get(index)
                .and_then(|&p| PairType::from_id(p))
                .ok_or_else(|| Error::Invalid(format!("scene {index}: no pair type")))?;
            let scene = meshes.scene(pair, &sources[index], &set.instances[index])?;
            let started = Instant::now();
            let planned = match options.method {
                Method::Truth => truth_plan(&set, index, &scene)
                    .map_err(|e| Cause::new("plan failed", e.to_string())),
                Method::Network if task == Task::Contain => match network {
                    Some(n) => contain_network_plan(
                        n,
                        &mut chain_clouds,
                        &set,
                        index,
                        &sources[index],
                        &scene,
                        options.seed,
                    ),
                    None => Err(Cause::new("plan failed", "no model loaded")),
                },
                Method::Network => match network {
                    Some(n) => network_plan(n, &set, index),
                    None => Err(Cause::new("plan failed", "no model loaded")),
                },
                Method::Icp => match icp {
                    Some(p) => icp_plan(p, &set, index, pair),
                    None => Err(Cause::new("plan failed", "no training samples loaded")),
                },
            };
            let inference_s = started.elapsed().as_secs_f64();
            let started = Instant::now();
            let mut recording = Recording::default();
            let mut moved = None;
            let verdict = planned.and_then(|(f, role, states, grasp)| {
                let points = &set.points[index * set.num_points * 4..][..set.num_points * 4];
                let points = match task {
                    Task::Contain => contain_transit_points(&scene, points, cropped),
                    _ => points.to_vec(),
                };
                let plan =
                    plan_task_path(task, &points, f, role, states, grasp, options.goal_shift_m)
                        .map_err(|e| Cause::new("plan failed", e.to_string()))?;
                moved = Some(plan.moving);
                let record = (strips < options.strip_trials).then_some(&mut recording);
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    execute(task, &scene, &plan, record)
                }))
                .unwrap_or_else(|_| Err(Cause::new("simulation diverged", "the engine panicked")))
            });
            let simulation_s = started.elapsed().as_secs_f64();
            if let (false, Some(role)) = (recording.snapshots.is_empty(), moved) {
                let k = usize::from(role == ObjectRole::Associated);
                if let (Some(moving), Some(other)) =
                    (scene.objects.get(k), scene.objects.get(1 - k))
                {
                    strips += 1;
                    report.strips.push(TrialStrip::new(
                        task,
                        index,
                        verdict.is_ok(),
                        moving,
                        other,
                        &recording,
                    ));
                }
            }
            report.inference_s += inference_s;
            report.simulation_s += simulation_s;
            summary.inference_seconds += inference_s;
            summary.sim_seconds += simulation_s;
            let grasp_part_points = scene.pair.moving_object().and_then(|role| {
                let k = usize::from(role == ObjectRole::Associated);
                let activated = role == ObjectRole::Activated;
                let cloud = set.points[index * set.num_points * 4..][..set.num_points * 4]
                    .chunks_exact(4)
                    .filter(|p| !crate::data::resample::is_pad(p) && (p[3] >= 0.5) == activated)
                    .map(|p| Vec3::new(p[0], p[1], p[2]));
                scene.objects.get(k).map(|o| o.graspable_points(cloud))
            });
            let mut detail = verdict.as_ref().err().map(|c| c.detail.clone());
            if let (Some(d), Some(n), Err(c)) = (&mut detail, grasp_part_points, &verdict) {
                if c.kind == "grasp on the wrong part" {
                    d.push_str(&format!(
                        "; {n} of the view's points are on the graspable part"
                    ));
                }
            }
            let record = TrialRecord {
                task,
                scene: index,
                instances: set.instances[index].clone(),
                success: verdict.is_ok(),
                cause: verdict.as_ref().err().map(|c| c.kind.to_string()),
                detail,
                grasp_part_points,
                inference_s,
                simulation_s,
            };
            if let Some(c) = &record.cause {
                *summary.causes.entry(c.clone()).or_default() += 1;
            } else {
                summary.successes += 1;
            }
            if record
                .grasp_part_points
                .is_some_and(|n| n < HIDDEN_PART_POINTS)
            {
                summary.hidden_grasp_part += 1;
                summary.hidden_grasp_part_successes += usize::from(record.success);
            }
            progress(&record);
            report.records.push(record);
        }
        summary.rate = if summary.trials > 0 {
            summary.successes as f64 / summary.trials as f64
        } else {
            0.0
        };
        summary.main_cause = summary
            .causes
            .iter()
            .max_by_key(|(name, n)| (**n, std::cmp::Reverse((*name).clone())))
            .map(|(name, _)| name.clone());
        report.tasks.push(summary);
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::shard::{ObjectSource, SourceKind};
    use crate::data::states::Placement;

    #[test]
    fn scenes_without_source_records_are_not_drawn() {
        let source = |category| {
            Some(ObjectSource {
                category,
                kind: SourceKind::Catalogue,
                index: 0,
                view: 0,
                placement: Placement {
                    scale: 1.0,
                    yaw: 0.0,
                    translation: [0.0; 3],
                },
            })
        };
        let grasp = Function::Grasp.class_id();
        let set = SceneSet {
            function: vec![grasp, grasp, grasp, Function::Pour.class_id()],
            instances: [
                "cup_000+",
                "cup_001_upside_down+",
                "bottle_002+",
                "bottle_000+cup_001",
            ]
            .map(String::from)
            .to_vec(),
            ..Default::default()
        };
        let sources = vec![
            [source(Category::Cup), None],
            [None, None],
            [source(Category::Bottle), None],
            [source(Category::Bottle), None],
        ];
        let (available, mut drawn) = draw_scenes(&set, &sources, Task::Grasp, 10, 0);
        drawn.sort();
        assert_eq!((available, drawn), (2, vec![0, 2]));
        // A pair missing its associated object's record is not drawn either.
        assert_eq!(draw_scenes(&set, &sources, Task::Pour, 10, 0), (0, vec![]));
    }
}
