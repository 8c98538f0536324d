//! The whole inference pipeline with a trained network: segmented objects in,
//! a ranked function decision and a `hand_palm_link` path out.
//!
//! 1. The objects (camera frame as loaded) are mapped into [`BASE_FRAME`] with the head
//!    camera's pose: the training scenes are gravity-aligned (z up), and so are the
//!    network's inputs and outputs here.
//! 2. Every candidate of [`candidates::candidates`] (ordered pairs, then each object
//!    alone) is resampled with [`candidates::pair_input`] and all of them go through the
//!    network in one batched forward pass.
//! 3. Each candidate is fused ([`fusion::fuse_with`] and the network's vocabulary, so an
//!    added class such as `contain` competes and follows its built-in rule). A pair is
//!    feasible when its function (or the rule of its added class) moves an object
//!    (pour, pound, support) and fusion found its anchors; feasible pairs
//!    are ranked by the point count of their function class (ties: candidate order).
//!    [`InferOptions::choice`] picks the one to carry out: [`Choice::Best`] (rank 1,
//!    the default) or [`Choice::Random`] (any feasible pair, uniformly, seeded), as the
//!    paper picks one of several feasible combinations at random.
//! 4. Second pass, per feasible pair: its moving object alone (flag 1) gives the grasp
//!    pose ([`fusion::grasp_pose`]). This input is one of the singles of step 2, whose
//!    output is reused; with [`InferOptions::only_pair`] only the activated object's
//!    single is batched with the pair, and a support pair takes a second forward pass.
//! 5. [`trajectory::plan_in`] (base frame) gives states, hand waypoints and the dense path
//!    in both frames, for every feasible pair (each candidate's `trajectory`); the
//!    chosen one is the result's plan.
//!
//! With one object the result is its grasp. With several objects and no feasible pair
//! the result is `no_function` (for the pair with the most function points), with an
//! empty plan; every candidate is listed either way.
//!
//! [`Inference`] holds the uploaded model; it is made once per process and compiles the
//! pipelines on creation (one warm-up pass), so [`Inference::run`] is steady-state work.

use std::path::Path;

use serde::Serialize;

use super::candidates::{self, Candidate};
use super::fusion::{
    self, ClassCounts, FusionConfig, FusionOutcome, GraspAnchor, ObjectRole, PlaceFit,
};
use super::input::SceneObjects;
use super::trajectory::{self, PlanFrame, PlanResult, StepLimits, TrajectoryConfig};
use super::{neutral_camera_pose, Function, NetworkOutput, Pose, BASE_FRAME};
use crate::data::resample::Padding;
use crate::gpu::Gpu;
use crate::nn::{Model, ModelConfig};
use crate::train::checkpoint::Checkpoint;
use crate::vocab::Vocabulary;
use crate::{Error, Result};

/// Default resampling seed: fixed so that a scene always gives the same result.
pub const DEFAULT_SEED: u64 = 0x5EED;

/// Which feasible pair is carried out when several are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case", tag = "rule")]
pub enum Choice {
    /// The most points of its function class (rank 1; ties: candidate order).
    #[default]
    Best,
    /// Any feasible pair with equal probability, drawn from `seed` (deterministic).
    Random { seed: u64 },
}

impl Choice {
    /// The index (into `feasible`, candidate indices ordered by rank) of the pair
    /// carried out; `None` when there is none.
    pub fn pick(self, feasible: &[usize]) -> Option<usize> {
        use rand::{RngExt, SeedableRng};
        match self {
            _ if feasible.is_empty() => None,
            Choice::Best => Some(feasible[0]),
            Choice::Random { seed } => {
                // Drawn over candidate order, so the draw does not depend on the counts.
                let mut order = feasible.to_vec();
                order.sort_unstable();
                let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
                Some(order[rng.random_range(0..order.len())])
            }
        }
    }
}

/// Options of one inference call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InferOptions {
    /// Pose of the camera ([`super::CAMERA_FRAME`]) in [`BASE_FRAME`].
    pub camera_in_base: Pose,
    /// Dense-path step (default 1 cm / 2 degrees).
    pub step: StepLimits,
    /// Fewer points of the winning class means "no function"; `None`: the model's
    /// own threshold ([`Inference::min_function_points`]).
    pub min_function_points: Option<usize>,
    /// How objects with fewer points than the model's count are filled.
    pub padding: Padding,
    /// Resampling seed (the same for every candidate).
    pub seed: u64,
    /// Evaluate only this ordered pair `(activated, associated)` (object indices), with
    /// the activated object alone in the same batch (the grasp pass when it moves; a
    /// second pass on the associated object for support), instead of every candidate.
    pub only_pair: Option<(usize, usize)>,
    /// Which feasible pair is carried out.
    pub choice: Choice,
    /// Where grasp states are anchored.
    pub grasp_anchor: GraspAnchor,
    /// How high the support rule puts the moving object down.
    pub place_fit: PlaceFit,
}

impl Default for InferOptions {
    fn default() -> Self {
        InferOptions {
            camera_in_base: neutral_camera_pose(),
            step: StepLimits::default(),
            min_function_points: None,
            padding: Padding::default(),
            seed: DEFAULT_SEED,
            only_pair: None,
            choice: Choice::Best,
            grasp_anchor: GraspAnchor::default(),
            place_fit: PlaceFit::default(),
        }
    }
}

/// An object of the scene, by index and name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ObjectRef {
    pub index: usize,
    pub name: String,
}

/// One evaluated candidate.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateResult {
    pub activated: ObjectRef,
    /// `None`: the object alone (grasp pass).
    pub associated: Option<ObjectRef>,
    /// Fused class's name, e.g. `pour` or an added `contain` (`None` when fusion
    /// failed, see `error`).
    #[serde(rename = "function")]
    pub class_name: Option<String>,
    /// Fused function: for an added class the built-in one whose rules it follows
    /// (not in the JSON, which names the class).
    #[serde(skip)]
    pub function: Option<Function>,
    /// Predicted points per class.
    pub counts: ClassCounts,
    /// Points of the fused function's class (0 for no function / failed fusion).
    pub function_points: usize,
    /// A pair whose function moves an object and whose anchors were found.
    pub feasible: bool,
    /// 1 = best among the feasible pairs; `None` for infeasible pairs and singles.
    pub rank: Option<usize>,
    /// Why fusion (or, for a feasible pair, its grasp pass) failed, if it did.
    pub error: Option<String>,
    /// A feasible pair's plan: function, states, grasp, hand waypoints and dense path
    /// in both frames, as the result's own when it is chosen (`None` otherwise).
    pub trajectory: Option<PlanResult>,
}

/// The result of [`Inference::run`]; serialises to the JSON of the README.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InferenceResult {
    /// The chosen candidate's decision and every pose in both frames (`counts` is the
    /// confidence: predicted points per class).
    #[serde(flatten)]
    pub plan: PlanResult,
    /// The object the robot moves (`None` for no function).
    pub moving: Option<ObjectRef>,
    /// The chosen candidate's activated and associated objects.
    pub activated: Option<ObjectRef>,
    pub associated: Option<ObjectRef>,
    /// Frame of the network's inputs and outputs.
    pub network_frame: &'static str,
    /// The rule that chose among the feasible pairs.
    pub choice: Choice,
    /// Index in `candidates` of the pair carried out (`None`: no feasible pair).
    pub chosen: Option<usize>,
    /// Every candidate, in [`candidates::candidates`] order.
    pub candidates: Vec<CandidateResult>,
    /// The chosen candidate's network input `[x, y, z, activated]` in
    /// `network_frame` and its predicted labels (for drawing; not serialised).
    #[serde(skip)]
    pub chosen_points: Vec<[f32; 4]>,
    #[serde(skip)]
    pub chosen_labels: Vec<u8>,
}

impl InferenceResult {
    /// Pretty-printed JSON.
    pub fn to_json_pretty(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| Error::Invalid(format!("inference result to JSON: {e}")))
    }
}

/// A loaded network, ready for repeated inference.
pub struct Inference {
    pub model: Model,
    pub config: ModelConfig,
    /// The network's classes (the checkpoint's vocabulary): label ids are read, fused
    /// and named by it.
    pub vocabulary: Vocabulary,
    /// Decision threshold used when [`InferOptions::min_function_points`] is `None`:
    /// the checkpoint's training config value, or the paper's 100 for [`Inference::new`].
    pub min_function_points: usize,
    /// A second network for every pass on one object alone (the grasp passes and the
    /// single-object candidates), set by [`Inference::with_grasp_network`]; `None`:
    /// this network runs them too, as in the paper.
    pub grasp: Option<Box<Inference>>,
}

impl Inference {
    /// Wraps an uploaded model and compiles its pipelines with one warm-up pass.
    /// The model must have the five function classes and three states of the paper.
    pub fn new(gpu: &Gpu, model: Model) -> Result<Inference> {
        Inference::with_vocabulary(gpu, model, Vocabulary::default())
    }

    /// [`Inference::new`] for a model of `vocabulary`'s classes (three states).
    pub fn with_vocabulary(gpu: &Gpu, model: Model, vocabulary: Vocabulary) -> Result<Inference> {
        let config = model.config.clone();
        vocabulary.validate()?;
        if config.classes != vocabulary.classes() || config.states != 3 {
            return Err(Error::Invalid(format!(
                "inference needs a model with {} function classes ([{}]) and 3 states, this one has {} classes and {} states",
                vocabulary.classes(),
                vocabulary.functions.join(", "),
                config.classes,
                config.states
            )));
        }
        // A model built outside a checkpoint may carry any sizes: bounded first, as the
        // warm-up cloud below is `num_points` long.
        config.validate()?;
        let n = config.num_points;
        // A spread-out cloud (a helix) so that sampling and grouping do real work.
        let warm: Vec<f32> = (0..n)
            .flat_map(|i| {
                let t = i as f32 / n as f32;
                let a = t * 40.0;
                [
                    0.1 * a.cos(),
                    0.1 * a.sin(),
                    t,
                    f32::from(u8::from(i < n / 2)),
                ]
            })
            .collect();
        model.forward(gpu, &warm, 1)?;
        Ok(Inference {
            model,
            config,
            vocabulary,
            min_function_points: FusionConfig::default().min_function_points,
            grasp: None,
        })
    }

    /// This network for pairs and `grasp` for every pass on one object alone: a
    /// network trained on single objects only learns parts (a cup's handle) that a
    /// pair network's features leave out. `grasp`'s classes must be this network's
    /// first ones, in order (its labels are fused by this network's vocabulary), and
    /// it must have no grasp network of its own.
    pub fn with_grasp_network(mut self, grasp: Inference) -> Result<Inference> {
        self.vocabulary
            .check_extends(&grasp.vocabulary, "the grasp network's classes")?;
        if grasp.grasp.is_some() {
            return Err(Error::Invalid(
                "the grasp network has a grasp network of its own".into(),
            ));
        }
        self.grasp = Some(Box::new(grasp));
        Ok(self)
    }

    /// [`Inference::load`] of `checkpoint`, with `grasp` (a checkpoint, if given) as
    /// its grasp network ([`Inference::with_grasp_network`]).
    pub fn load_with_grasp(
        gpu: &Gpu,
        checkpoint: &Path,
        grasp: Option<&Path>,
    ) -> Result<Inference> {
        let inference = Inference::load(gpu, checkpoint)?;
        match grasp {
            None => Ok(inference),
            Some(path) => {
                let named =
                    |e: Error| Error::Invalid(format!("--grasp-model {}: {e}", path.display()));
                let network = Inference::load(gpu, path).map_err(named)?;
                inference.with_grasp_network(network).map_err(named)
            }
        }
    }

    /// Loads a checkpoint (its model config and parameters) and uploads it. A file of
    /// another architecture or a corrupted file is an error naming the file.
    pub fn load(gpu: &Gpu, checkpoint: &Path) -> Result<Inference> {
        let ckpt = Checkpoint::load(checkpoint)?;
        let named = |e: Error| Error::Invalid(format!("{}: {e}", checkpoint.display()));
        // Added classes are fused by their built-in rule (`vocab::Vocabulary::like`).
        let vocabulary = ckpt.vocabulary();
        let model = Model::new(gpu, &ckpt.config.model, &ckpt.params).map_err(named)?;
        // The warm-up pass is the first to run this model's sizes on the GPU.
        let mut inference = Inference::with_vocabulary(gpu, model, vocabulary).map_err(named)?;
        inference.min_function_points = ckpt.config.min_function_points;
        Ok(inference)
    }

    /// Network outputs of `cands` on `scene` (already in the network frame), one
    /// batched forward pass.
    pub fn evaluate(
        &self,
        gpu: &Gpu,
        scene: &SceneObjects,
        cands: &[Candidate],
        options: &InferOptions,
    ) -> Result<Vec<NetworkOutput>> {
        if let Some(grasp) = &self.grasp {
            // Singles on the grasp network, pairs here; outputs back in candidate order.
            let (singles, pairs): (Vec<usize>, Vec<usize>) =
                (0..cands.len()).partition(|&i| cands[i].associated.is_none());
            let pick = |idx: &[usize]| idx.iter().map(|&i| cands[i]).collect::<Vec<_>>();
            let mut out: Vec<Option<NetworkOutput>> = vec![None; cands.len()];
            let single_out = if singles.is_empty() {
                Vec::new()
            } else {
                grasp.evaluate(gpu, scene, &pick(&singles), options)?
            };
            let pair_out = if pairs.is_empty() {
                Vec::new()
            } else {
                self.evaluate_here(gpu, scene, &pick(&pairs), options)?
            };
            for (i, o) in singles
                .iter()
                .zip(single_out)
                .chain(pairs.iter().zip(pair_out))
            {
                out[*i] = Some(o);
            }
            return Ok(out.into_iter().flatten().collect());
        }
        self.evaluate_here(gpu, scene, cands, options)
    }

    /// [`Inference::evaluate`] of every candidate on this network.
    fn evaluate_here(
        &self,
        gpu: &Gpu,
        scene: &SceneObjects,
        cands: &[Candidate],
        options: &InferOptions,
    ) -> Result<Vec<NetworkOutput>> {
        let n = self.config.num_points;
        let mut inputs = Vec::with_capacity(cands.len());
        for c in cands {
            inputs.push(candidates::pair_input(
                scene,
                c.activated,
                c.associated,
                n,
                options.padding,
                options.seed,
            )?);
        }
        let flat: Vec<f32> = inputs.iter().flatten().flatten().copied().collect();
        let out = self.model.forward(gpu, &flat, cands.len())?;
        let (k, states) = (self.config.classes, self.config.states);
        inputs
            .into_iter()
            .enumerate()
            .map(|(b, points)| {
                let logits = &out.logits[b * n * k..(b + 1) * n * k];
                let labels = argmax_labels(logits, k).map_err(|point| {
                    Error::Invalid(format!(
                        "network output of candidate {b}: non-finite logits at point {point}"
                    ))
                })?;
                let pose = &out.poses[b * states * 7..(b + 1) * states * 7];
                let mut offsets = [[0f32; 7]; 3];
                for (s, o) in offsets.iter_mut().enumerate() {
                    o.copy_from_slice(&pose[s * 7..(s + 1) * 7]);
                }
                Ok(NetworkOutput {
                    points,
                    labels,
                    offsets,
                })
            })
            .collect()
    }

    /// The pipeline of the module docs on one scene. Objects in [`super::CAMERA_FRAME`]
    /// are mapped by `options.camera_in_base`; objects already in [`BASE_FRAME`] are used
    /// as they are.
    pub fn run(
        &self,
        gpu: &Gpu,
        objects: &SceneObjects,
        options: &InferOptions,
    ) -> Result<InferenceResult> {
        let k = objects.objects.len();
        if k == 0 {
            return Err(Error::Invalid("inference: the scene has no object".into()));
        }
        let camera_in_base = Pose::new(
            options.camera_in_base.position,
            options.camera_in_base.orientation,
            "camera pose in base_footprint",
        )?;
        let scene = if objects.frame == BASE_FRAME {
            objects.clone()
        } else {
            objects.transformed(&camera_in_base, BASE_FRAME)
        };
        let fusion_config = FusionConfig {
            min_function_points: options
                .min_function_points
                .unwrap_or(self.min_function_points),
            grasp_anchor: options.grasp_anchor,
            place_fit: options.place_fit,
        };
        let cands = match options.only_pair {
            Some((a, b)) => {
                if a >= k || b >= k || a == b {
                    return Err(Error::Invalid(format!(
                        "pair ({a}, {b}): needs two different object indices below {k}"
                    )));
                }
                // The activated object alone rides along in the same batch: it is the
                // grasp pass for pour and pound (support needs one more pass).
                vec![
                    Candidate {
                        activated: a,
                        associated: Some(b),
                    },
                    Candidate {
                        activated: a,
                        associated: None,
                    },
                ]
            }
            None => candidates::candidates(k),
        };
        let outputs = self.evaluate(gpu, &scene, &cands, options)?;
        let object_ref = |i: usize| ObjectRef {
            index: i,
            name: scene.objects[i].name.clone(),
        };

        let fused: Vec<std::result::Result<FusionOutcome, String>> = outputs
            .iter()
            .map(|o| {
                fusion::fuse_with(o, &fusion_config, &self.vocabulary).map_err(|e| e.to_string())
            })
            .collect();
        let mut results: Vec<CandidateResult> = cands
            .iter()
            .zip(&outputs)
            .zip(&fused)
            .map(|((c, out), f)| {
                let (function, class, error) = match f {
                    Ok(o) => (Some(o.function), Some(o.class.clone()), None),
                    Err(e) => (None, None, Some(e.clone())),
                };
                let counts = count_labels(out, &self.vocabulary);
                let feasible = c.associated.is_some()
                    && matches!(
                        function,
                        Some(Function::Pour | Function::Pound | Function::Support)
                    );
                let class_id = match (&class, function) {
                    (Some(Some(added)), _) => Some(added.id),
                    (_, Some(f)) => Some(f.class_id()),
                    _ => None,
                };
                CandidateResult {
                    activated: object_ref(c.activated),
                    associated: c.associated.map(object_ref),
                    class_name: f.as_ref().ok().map(|o| o.class_name().to_string()),
                    function,
                    function_points: match (function, class_id) {
                        (Some(f), Some(id)) if f != Function::NoFunction => {
                            counts.of_class(id, &self.vocabulary)
                        }
                        _ => 0,
                    },
                    counts,
                    feasible,
                    rank: None,
                    error,
                    trajectory: None,
                }
            })
            .collect();
        let mut ranked: Vec<usize> = (0..results.len())
            .filter(|&i| results[i].feasible)
            .collect();
        // Stable sort: equal counts keep candidate order.
        ranked.sort_by_key(|&i| std::cmp::Reverse(results[i].function_points));
        for (r, &i) in ranked.iter().enumerate() {
            results[i].rank = Some(r + 1);
        }

        let trajectory_config = TrajectoryConfig {
            step: options.step,
            camera_in_base,
        };
        // The plan of feasible pair `i`: its fused outcome, the grasp pass on its
        // moving object and the trajectory.
        let plan_pair = |i: usize| -> Result<(FusionOutcome, PlanResult)> {
            let outcome = fused[i].clone().map_err(Error::Invalid)?;
            let c = cands[i];
            let moving = match outcome.moving_object {
                Some(ObjectRole::Associated) => c.associated.unwrap_or(c.activated),
                _ => c.activated,
            };
            let single = cands
                .iter()
                .position(|s| s.associated.is_none() && s.activated == moving);
            let single_output = match single {
                Some(s) => outputs[s].clone(),
                None => {
                    let alone = [Candidate {
                        activated: moving,
                        associated: None,
                    }];
                    self.evaluate(gpu, &scene, &alone, options)?.remove(0)
                }
            };
            let grasp = fusion::grasp_pose_with(&single_output, &fusion_config, &self.vocabulary)
                .map_err(|e| {
                Error::Invalid(format!(
                    "grasp pass on '{}': {e}",
                    scene.objects[moving].name
                ))
            })?;
            let plan =
                trajectory::plan_in(&outcome, Some(&grasp), PlanFrame::Base, &trajectory_config)?;
            Ok((outcome, plan))
        };
        let picked = options.choice.pick(&ranked);
        let mut chosen_plan = None;
        for &i in &ranked {
            match plan_pair(i) {
                Ok((outcome, plan)) => {
                    if picked == Some(i) {
                        chosen_plan = Some((outcome, plan.clone()));
                    }
                    results[i].trajectory = Some(plan);
                }
                // The pair carried out must plan; another one only records why not.
                Err(e) if picked == Some(i) => return Err(e),
                Err(e) => results[i].error = Some(e.to_string()),
            }
        }
        let (chosen, outcome, plan) = if let (Some(i), Some((outcome, plan))) =
            (picked, chosen_plan)
        {
            (i, outcome, plan)
        } else if k == 1 {
            // One object: its grasp (the single candidate).
            let outcome = fused[0].clone().map_err(|e| {
                Error::Invalid(format!("grasp of '{}': {e}", scene.objects[0].name))
            })?;
            let plan = trajectory::plan_in(&outcome, None, PlanFrame::Base, &trajectory_config)?;
            (0, outcome, plan)
        } else {
            let pair = (0..results.len())
                .filter(|&i| cands[i].associated.is_some())
                .max_by_key(|&i| (results[i].counts.function_points(), std::cmp::Reverse(i)))
                .unwrap_or(0);
            let outcome = FusionOutcome {
                function: Function::NoFunction,
                class: None,
                counts: results[pair].counts.clone(),
                moving_object: None,
                states: Vec::new(),
                ignored_points: 0,
            };
            let plan = trajectory::plan_in(&outcome, None, PlanFrame::Base, &trajectory_config)?;
            (pair, outcome, plan)
        };
        let c = cands[chosen];
        let moving = outcome
            .moving_object
            .map(|role| match (role, c.associated) {
                (ObjectRole::Associated, Some(j)) => object_ref(j),
                _ => object_ref(c.activated),
            });
        Ok(InferenceResult {
            plan,
            moving,
            activated: Some(object_ref(c.activated)),
            associated: c.associated.map(object_ref),
            network_frame: BASE_FRAME,
            choice: options.choice,
            chosen: picked,
            candidates: results,
            chosen_points: outputs[chosen].points.clone(),
            chosen_labels: outputs[chosen].labels.clone(),
        })
    }
}

/// Loads `checkpoint` and runs it once on `objects`: the convenience for a single scene.
/// Processes that infer repeatedly should keep an [`Inference`] instead.
pub fn run(
    gpu: &Gpu,
    checkpoint: &Path,
    objects: &SceneObjects,
    options: &InferOptions,
) -> Result<InferenceResult> {
    Inference::load(gpu, checkpoint)?.run(gpu, objects, options)
}

/// Per-point argmax over `[N, k]` logits (ties: the lower class); `Err(point)` for a
/// non-finite logit.
pub fn argmax_labels(logits: &[f32], k: usize) -> std::result::Result<Vec<u8>, usize> {
    logits
        .chunks_exact(k)
        .enumerate()
        .map(|(i, row)| {
            let mut best = 0usize;
            for (c, &v) in row.iter().enumerate() {
                if !v.is_finite() {
                    return Err(i);
                }
                if v > row[best] {
                    best = c;
                }
            }
            Ok(best as u8)
        })
        .collect()
}

/// Points per predicted class of `vocabulary` (the input points are finite by
/// construction; labels come from an argmax over its classes).
fn count_labels(output: &NetworkOutput, vocabulary: &Vocabulary) -> ClassCounts {
    let mut c = vec![0usize; vocabulary.classes()];
    for &l in &output.labels {
        if let Some(n) = c.get_mut(usize::from(l)) {
            *n += 1;
        }
    }
    ClassCounts::from_counts(&c, vocabulary)
}
