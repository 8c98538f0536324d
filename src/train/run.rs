//! The training loop behind `gpu-train`: epochs of shuffled batches, validation,
//! logs (JSON lines + CSV + PNG curves), atomic checkpoints, exact resume.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{seq::SliceRandom, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::Serialize;

use super::checkpoint::{Checkpoint, Parent};
use super::config::{BestBy, PoseTarget, TrainConfig};
use super::init::{check_init, differs_beyond_classes, InitFrom};
use super::metrics::{Metrics, MetricsAccumulator, SceneEval};
use super::state::{Best, HostBatch, TrainingState};
use crate::data::shard::{SceneSet, STATES};
use crate::gpu::Gpu;
use crate::nn::{LossWeights, Model, ModelConfig};
use crate::vocab::Vocabulary;
use crate::{Error, Result};

/// File names inside a run directory.
pub const LAST_CHECKPOINT: &str = "checkpoint-last.safetensors";
pub const BEST_CHECKPOINT: &str = "checkpoint-best.safetensors";
pub const LOG_JSONL: &str = "metrics.jsonl";
pub const LOG_CSV: &str = "metrics.csv";
pub const PLOT_PNG: &str = "curves.png";
pub const CONFIG_TOML: &str = "config.toml";

pub struct TrainOptions {
    /// Continue from `run_dir/checkpoint-last.safetensors`.
    pub resume: bool,
    /// Show a progress bar (default: when stderr is a terminal).
    pub progress: bool,
    /// Stop after this many epochs in this process (tests, time-boxed runs); the
    /// checkpoint then resumes where it stopped.
    pub stop_after_epochs: Option<usize>,
    /// Identity of the training data (`data::shard::dataset_identity`), recorded in
    /// every checkpoint and compared on resume.
    pub dataset: Option<String>,
    /// Resume even when the checkpoint was trained on another dataset.
    pub allow_other_data: bool,
    /// Start a new run from this checkpoint's weights (fresh Adam moments, step 0,
    /// fresh learning-rate schedule); the logits layer may grow for added classes.
    pub init_from: Option<PathBuf>,
    /// The training data's vocabulary (`data::shard::dataset_vocabulary`), recorded
    /// in every checkpoint; `None`: the default five classes.
    pub vocabulary: Option<Vocabulary>,
    /// The pair type id of every training scene (`SceneExtras::pair_types`), which
    /// `config.oversample` needs.
    pub train_pair_types: Option<Vec<u8>>,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            resume: false,
            progress: std::io::stderr().is_terminal(),
            stop_after_epochs: None,
            dataset: None,
            allow_other_data: false,
            init_from: None,
            vocabulary: None,
            train_pair_types: None,
        }
    }
}

/// One line of `metrics.jsonl`.
#[derive(Clone, Debug, Serialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub step: u64,
    pub samples_seen: u64,
    pub learning_rate: f32,
    pub train_loss: f64,
    pub train_ce: f64,
    pub train_mse: f64,
    pub train_samples_per_s: f64,
    pub seconds: f64,
    pub val: Metrics,
}

#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub epochs_done: usize,
    pub last: Option<EpochLog>,
    pub best_val_loss: Option<f64>,
    pub run_dir: PathBuf,
}

/// Shuffle of epoch `epoch`: a pure function of (seed, epoch), so a resumed run
/// sees the same order.
pub fn epoch_order(len: usize, seed: u64, epoch: usize) -> Vec<usize> {
    shuffled((0..len).collect(), seed, epoch)
}

/// `order` shuffled by epoch `epoch`'s generator.
fn shuffled(mut order: Vec<usize>, seed: u64, epoch: usize) -> Vec<usize> {
    let mut rng =
        Pcg64Mcg::seed_from_u64(seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    order.shuffle(&mut rng);
    order
}

/// [`epoch_order`] of a pool in which scene `i` stands `repeats[i]` times: the same
/// order as [`epoch_order`] when every count is 1.
pub fn epoch_order_repeated(repeats: &[u32], seed: u64, epoch: usize) -> Vec<usize> {
    let pool = repeats
        .iter()
        .enumerate()
        .flat_map(|(i, &r)| std::iter::repeat_n(i, r as usize))
        .collect();
    shuffled(pool, seed, epoch)
}

/// How often each of `scenes` training scenes stands in an epoch's shuffle by
/// `config.oversample` (`None`: once each), from their pair type ids.
pub fn scene_repeats(
    config: &TrainConfig,
    pair_types: Option<&[u8]>,
    scenes: usize,
) -> Result<Option<Vec<u32>>> {
    if config.oversample.is_empty() {
        return Ok(None);
    }
    let ids = pair_types.ok_or_else(|| {
        Error::config(
            "oversample",
            "needs the training split's pair types (shards from before they were recorded: regenerate the dataset)",
        )
    })?;
    if ids.len() != scenes {
        return Err(Error::config(
            "oversample",
            format!("{} pair types for {scenes} training scenes", ids.len()),
        ));
    }
    let mut repeats = vec![1u32; scenes];
    for (name, &times) in &config.oversample {
        let id = crate::data::pairs::PairType::from_name(name)
            .ok_or_else(|| Error::config("oversample", format!("unknown pair type '{name}'")))?
            .id();
        let mut found = 0;
        for (r, _) in repeats.iter_mut().zip(ids).filter(|(_, &t)| t == id) {
            *r = times;
            found += 1;
        }
        if found == 0 {
            return Err(Error::config(
                "oversample",
                format!("no training scene is a {name}"),
            ));
        }
    }
    Ok(Some(repeats))
}

/// Dropout seed of Adam step `step` (pure function of seed and step).
pub fn dropout_seed(seed: u64, step: u64) -> u32 {
    let x = seed.wrapping_mul(0xD6E8_FEB8_6659_FD93) ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    ((x >> 32) ^ x) as u32
}

/// Copies scenes `indices` of `set` into one batch.
pub fn make_batch(set: &SceneSet, indices: &[usize], target: PoseTarget) -> HostBatch {
    let n = set.num_points;
    let mut batch = HostBatch {
        batch: indices.len(),
        points: Vec::with_capacity(indices.len() * n * 4),
        labels: Vec::with_capacity(indices.len() * n),
        pose_targets: Vec::with_capacity(indices.len() * 21),
    };
    let poses = match target {
        PoseTarget::Offsets => &set.offsets,
        PoseTarget::Original => &set.states,
    };
    for &i in indices {
        batch
            .points
            .extend_from_slice(&set.points[i * n * 4..(i + 1) * n * 4]);
        batch
            .labels
            .extend(set.labels[i * n..(i + 1) * n].iter().map(|&l| u32::from(l)));
        batch
            .pose_targets
            .extend_from_slice(&poses[i * 21..(i + 1) * 21]);
    }
    batch
}

/// Appends `more`'s scenes to `batch` (replayed samples after the new ones).
fn extend_batch(batch: &mut HostBatch, more: HostBatch) {
    batch.batch += more.batch;
    batch.points.extend(more.points);
    batch.labels.extend(more.labels);
    batch.pose_targets.extend(more.pose_targets);
}

/// The replayed scenes of every step: consecutive draws from a shuffle of the old
/// training split, reshuffled after each pass; a pure function of (seed, step), so
/// a resumed run draws the same scenes.
struct ReplayDraw {
    len: usize,
    seed: u64,
    per_batch: usize,
    cached: Option<(u64, Vec<usize>)>,
}

impl ReplayDraw {
    fn new(len: usize, seed: u64, per_batch: usize) -> Self {
        ReplayDraw {
            len,
            // Salted so the old split is not shuffled like the new one.
            seed: seed ^ 0x5245_504C_4159_0001,
            per_batch,
            cached: None,
        }
    }

    fn indices(&mut self, step: u64) -> Vec<usize> {
        let len = self.len as u64;
        (0..self.per_batch as u64)
            .map(|j| {
                let at = step * self.per_batch as u64 + j;
                let pass = at / len;
                if self.cached.as_ref().is_none_or(|(p, _)| *p != pass) {
                    self.cached = Some((pass, epoch_order(self.len, self.seed, pass as usize)));
                }
                self.cached
                    .as_ref()
                    .map_or(0, |(_, o)| o[(at % len) as usize])
            })
            .collect()
    }
}

/// `model.classes` against the vocabulary's class count.
pub fn check_vocabulary(model: &ModelConfig, vocabulary: &Vocabulary, what: &str) -> Result<()> {
    if model.classes != vocabulary.classes() {
        return Err(Error::Invalid(format!(
            "model.classes = {} but {what} has {} function classes [{}]; set model.classes = {}",
            model.classes,
            vocabulary.classes(),
            vocabulary.functions.join(", "),
            vocabulary.classes()
        )));
    }
    Ok(())
}

fn check_set(set: &SceneSet, config: &TrainConfig, what: &str) -> Result<()> {
    if set.is_empty() {
        return Err(Error::Invalid(format!("the {what} split has no scenes")));
    }
    check_model_fits_data(&config.model, set, &format!("the {what} split"))
}

/// The model's sizes against the data's, before any GPU work: points per scene,
/// classes against the labels present, states against the dataset's.
pub fn check_model_fits_data(model: &ModelConfig, set: &SceneSet, what: &str) -> Result<()> {
    if set.num_points != model.num_points {
        return Err(Error::Invalid(format!(
            "{what} has {} points per scene but model.num_points = {}; set model.num_points = {} or regenerate the data with points_per_scene = {}",
            set.num_points, model.num_points, set.num_points, model.num_points
        )));
    }
    let top = set
        .labels
        .iter()
        .chain(&set.function)
        .copied()
        .max()
        .unwrap_or(0);
    if usize::from(top) >= model.classes {
        return Err(Error::Invalid(format!(
            "{what} has class ids up to {top} but model.classes = {} (ids 0..{}); set model.classes = {} or more",
            model.classes,
            model.classes,
            usize::from(top) + 1
        )));
    }
    if model.states != STATES {
        return Err(Error::Invalid(format!(
            "model.states = {} but {what} has {STATES} states per scene (start, middle, goal); set model.states = {STATES}",
            model.states
        )));
    }
    Ok(())
}

/// Runs the model over `set` (no dropout) and accumulates the validation metrics.
pub fn evaluate(
    gpu: &Gpu,
    model: &Model,
    set: &SceneSet,
    config: &TrainConfig,
    vocabulary: &Vocabulary,
    limit: usize,
) -> Result<Metrics> {
    check_vocabulary(&config.model, vocabulary, "the vocabulary")?;
    let count = if limit == 0 {
        set.len()
    } else {
        limit.min(set.len())
    };
    let n = set.num_points;
    let classes = config.model.classes;
    let mut acc = MetricsAccumulator::new(vocabulary);
    let weights = loss_weights(config);
    let indices: Vec<usize> = (0..count).collect();
    for chunk in indices.chunks(config.batch) {
        let batch = make_batch(set, chunk, config.pose_target);
        let out = model.forward(gpu, &batch.points, chunk.len())?;
        for (k, &i) in chunk.iter().enumerate() {
            let function = set.function[i];
            if usize::from(function) >= classes {
                return Err(Error::Invalid(format!(
                    "scene {i}: function id {function} out of range (the vocabulary has {classes} classes)"
                )));
            }
            acc.add(
                &SceneEval {
                    points: &batch.points[k * n * 4..(k + 1) * n * 4],
                    labels: &set.labels[i * n..(i + 1) * n],
                    function,
                    states: &set.states[i * 21..(i + 1) * 21],
                    target: &batch.pose_targets[k * 21..(k + 1) * 21],
                    logits: &out.logits[k * n * classes..(k + 1) * n * classes],
                    poses: &out.poses[k * 21..(k + 1) * 21],
                    offsets: config.pose_target == PoseTarget::Offsets,
                },
                &weights,
                config.min_function_points,
            );
        }
    }
    Ok(acc.finish())
}

fn loss_weights(config: &TrainConfig) -> LossWeights {
    LossWeights {
        ce: config.ce_weight,
        mse: config.mse_weight,
        class: config.class_weights.clone(),
        share: config.function_point_share,
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Trains `config` on `train`, validating on `val`, writing into `run_dir`.
pub fn train(
    gpu: &Gpu,
    config: &TrainConfig,
    train_set: &SceneSet,
    val_set: &SceneSet,
    run_dir: &Path,
    options: &TrainOptions,
) -> Result<TrainSummary> {
    train_with_replay(gpu, config, train_set, val_set, None, run_dir, options)
}

/// [`train`] with `config.replay`'s old training split (`replay_set`): every batch
/// holds `replay.old_per_batch(batch)` of its scenes, the rest are `train_set`'s.
/// An epoch is one pass over `train_set`.
pub fn train_with_replay(
    gpu: &Gpu,
    config: &TrainConfig,
    train_set: &SceneSet,
    val_set: &SceneSet,
    replay_set: Option<&SceneSet>,
    run_dir: &Path,
    options: &TrainOptions,
) -> Result<TrainSummary> {
    config.validate()?;
    if options.resume && options.init_from.is_some() {
        return Err(Error::Invalid(
            "--init-from starts a new run and --resume continues one: pass only one of them".into(),
        ));
    }
    let vocabulary = options.vocabulary.clone().unwrap_or_default();
    check_vocabulary(&config.model, &vocabulary, "the training data's vocabulary")?;
    check_set(train_set, config, "training")?;
    check_set(val_set, config, "validation")?;
    let replay_per_batch = match (&config.replay, replay_set) {
        (Some(r), Some(set)) => {
            check_set(set, config, &format!("replay ({})", r.data.display()))?;
            r.old_per_batch(config.batch)
        }
        (None, None) => 0,
        (Some(r), None) => {
            return Err(Error::Invalid(format!(
                "the config has replay = {{ data = \"{}\" }} but no replay scenes were loaded",
                r.data.display()
            )))
        }
        (None, Some(_)) => {
            return Err(Error::Invalid(
                "replay scenes were given but the config has no replay".into(),
            ))
        }
    };
    // Read and checked before anything is written, so a refused start changes nothing.
    let init = match &options.init_from {
        Some(path) => {
            let from = InitFrom::load(path)?;
            let params = check_init(&config.model, config.seed, &vocabulary, &from)?;
            if differs_beyond_classes(&config.model, &from) {
                let parent = &from.checkpoint.config.model;
                let mut how = vec!["the weights are copied".to_string()];
                if parent.input_scale != config.model.input_scale {
                    how.push(format!(
                        "those that read coordinates rescaled from input_scale {} to {}",
                        parent.input_scale, config.model.input_scale
                    ));
                }
                if config.model.radial_feature && !parent.radial_feature {
                    how.push("the radial feature's new columns set to zero".into());
                }
                eprintln!(
                    "note: the config's model differs from {}'s beyond its classes; {}",
                    from.parent.path,
                    how.join(", ")
                );
            }
            Some((from, params))
        }
        None => None,
    };
    std::fs::create_dir_all(run_dir).map_err(io_err(run_dir))?;
    let last_path = run_dir.join(LAST_CHECKPOINT);
    let mut parent: Option<Parent> = None;

    let (mut state, mut epoch, mut step, mut samples_seen, mut best) = if options.resume {
        if !last_path.exists() {
            return Err(Error::Invalid(format!(
                "there is no checkpoint yet in {} ({LAST_CHECKPOINT} is written at the end of the first epoch); drop --resume to start the run",
                run_dir.display()
            )));
        }
        let ckpt = Checkpoint::load(&last_path)?;
        if ckpt.config.model != config.model {
            return Err(Error::Invalid(format!(
                "{}: the checkpoint's model differs from the config's; resume with the run's own config.toml",
                last_path.display()
            )));
        }
        // Checked before config.toml is rewritten, so a refused resume changes nothing.
        if ckpt.epoch > config.epochs {
            return Err(Error::Invalid(format!(
                "the run in {} has done {} epochs, more than the {} asked for (--epochs or the config's epochs); pass --epochs {} or more to continue it",
                run_dir.display(),
                ckpt.epoch,
                config.epochs,
                ckpt.epoch
            )));
        }
        let mut other_data = false;
        if let (Some(had), Some(now)) = (&ckpt.dataset, &options.dataset) {
            other_data = had != now;
            if other_data && !options.allow_other_data {
                return Err(Error::Invalid(format!(
                    "{} was trained on another dataset (identity {}, the data given now is {}); resume with the run's own --data, or pass --allow-other-data to continue on this one",
                    last_path.display(),
                    had.get(..12).unwrap_or(had),
                    now.get(..12).unwrap_or(now)
                )));
            }
        }
        let had = ckpt.vocabulary();
        if had != vocabulary {
            return Err(Error::Invalid(format!(
                "{} was trained with the classes [{}], the data given now has [{}]; resume with the run's own --data",
                last_path.display(),
                had.functions.join(", "),
                vocabulary.functions.join(", ")
            )));
        }
        parent = ckpt.parent.clone();
        let state = TrainingState::from_checkpoint(gpu, &ckpt)?;
        (
            state,
            ckpt.epoch,
            ckpt.step,
            ckpt.samples_seen,
            // Validation scores of another dataset's split are not comparable, so the
            // best checkpoint starts over on this one.
            if other_data {
                eprintln!(
                    "resuming on another dataset: {BEST_CHECKPOINT} is chosen afresh on this dataset's validation split"
                );
                Best::default()
            } else {
                Best {
                    loss: ckpt.best_val_loss,
                    accuracy: ckpt.best_val_accuracy,
                }
            },
        )
    } else {
        if last_path.exists() {
            return Err(Error::Invalid(format!(
                "{} exists: pass --resume to continue that run, or choose another --out",
                last_path.display()
            )));
        }
        let model = match init {
            Some((from, params)) => {
                eprintln!(
                    "init: weights from {} (epoch {}, classes [{}]), fresh optimizer state",
                    from.parent.path,
                    from.checkpoint.epoch,
                    from.checkpoint.vocabulary().functions.join(", ")
                );
                parent = Some(from.parent);
                Model::new(gpu, &config.model, &params)?
            }
            None => Model::init(gpu, &config.model, config.seed)?,
        };
        (
            TrainingState::new(gpu, model, config)?,
            0,
            0,
            0,
            Best::default(),
        )
    };
    state.set_compaction(config.group_compaction);
    let frozen = state.set_freeze(config.freeze);
    if frozen > 0 {
        eprintln!("freeze: {frozen} backbone tensors frozen, the heads train");
    }
    crate::io::atomic::write_bytes(&run_dir.join(CONFIG_TOML), config.to_toml().as_bytes())?;
    truncate_logs(run_dir, epoch)?;

    let weights = loss_weights(config);
    let new_per_batch = config.batch - replay_per_batch;
    let mut replay =
        replay_set.map(|set| ReplayDraw::new(set.len(), config.seed, replay_per_batch));
    let repeats = scene_repeats(config, options.train_pair_types.as_deref(), train_set.len())?;
    let pool = repeats
        .as_ref()
        .map_or(train_set.len(), |r| r.iter().map(|&n| n as usize).sum());
    let steps_per_epoch = {
        let full = pool.div_ceil(new_per_batch);
        if config.max_steps_per_epoch > 0 {
            full.min(config.max_steps_per_epoch)
        } else {
            full
        }
    };
    let mut last_log = None;
    let mut epochs_this_process = 0;
    while epoch < config.epochs {
        if options
            .stop_after_epochs
            .is_some_and(|n| epochs_this_process >= n)
        {
            break;
        }
        let started = Instant::now();
        let order = match &repeats {
            Some(r) => epoch_order_repeated(r, config.seed, epoch),
            None => epoch_order(train_set.len(), config.seed, epoch),
        };
        let bar = progress_bar(options.progress, steps_per_epoch, epoch, config.epochs);
        let (mut loss_sum, mut ce_sum, mut mse_sum, mut seen) = (0f64, 0f64, 0f64, 0usize);
        let mut lr = config.learning_rate_at(samples_seen);
        for chunk in order.chunks(new_per_batch).take(steps_per_epoch) {
            let mut batch = make_batch(train_set, chunk, config.pose_target);
            if let (Some(draw), Some(set)) = (&mut replay, replay_set) {
                extend_batch(
                    &mut batch,
                    make_batch(set, &draw.indices(step), config.pose_target),
                );
            }
            let samples = batch.batch;
            lr = config.learning_rate_at(samples_seen);
            let stopped = |why: String| {
                let saved = if epoch == 0 {
                    "no checkpoint was written yet".to_string()
                } else {
                    format!(
                        "the last good checkpoint is {} (epoch {epoch})",
                        last_path.display()
                    )
                };
                Error::Invalid(format!(
                    "training stopped at epoch {} step {}: {why}; {saved}",
                    epoch + 1,
                    step + 1
                ))
            };
            let loss = state
                .step(gpu, &batch, &weights, lr, dropout_seed(config.seed, step))
                .map_err(|e| stopped(e.to_string()))?;
            if !(loss.total.is_finite() && loss.ce.is_finite() && loss.mse.is_finite()) {
                return Err(stopped(format!(
                    "the loss is not finite (total {}, ce {}, mse {})",
                    loss.total, loss.ce, loss.mse
                )));
            }
            step += 1;
            samples_seen += samples as u64;
            seen += samples;
            loss_sum += loss.total * samples as f64;
            ce_sum += loss.ce * samples as f64;
            mse_sum += loss.mse * samples as f64;
            if let Some(bar) = &bar {
                let rate = seen as f64 / started.elapsed().as_secs_f64().max(1e-9);
                bar.set_message(format!("loss {:.4}  {:.1} samples/s", loss.total, rate));
                bar.inc(1);
            }
        }
        let train_seconds = started.elapsed().as_secs_f64();
        let val = evaluate(
            gpu,
            state.model(),
            val_set,
            config,
            &vocabulary,
            config.max_val_scenes,
        )?;
        if let Some(bar) = bar {
            bar.finish_and_clear();
        }
        epoch += 1;
        epochs_this_process += 1;
        let accuracy = val.function_accuracy.unwrap_or(0.0);
        let improved = match config.best_by {
            BestBy::Loss => best.loss.is_none_or(|b| val.loss < b),
            BestBy::FunctionAccuracy => best.accuracy.is_none_or(|b| accuracy > b),
        };
        if best.loss.is_none_or(|b| val.loss < b) {
            best.loss = Some(val.loss);
        }
        if best.accuracy.is_none_or(|b| accuracy > b) {
            best.accuracy = Some(accuracy);
        }
        let ckpt = Checkpoint {
            epoch,
            step,
            samples_seen,
            val_loss: Some(val.loss),
            best_val_loss: best.loss,
            best_val_accuracy: best.accuracy,
            dataset: options.dataset.clone(),
            parent: parent.clone(),
            vocabulary: Some(vocabulary.clone()),
            ..state.to_checkpoint(gpu, config)?
        };
        // Checkpoint first: a log line never refers to an epoch that a resume would redo.
        ckpt.save(&last_path)?;
        if improved {
            ckpt.save(&run_dir.join(BEST_CHECKPOINT))?;
        }
        let log = EpochLog {
            epoch,
            step,
            samples_seen,
            learning_rate: lr,
            train_loss: loss_sum / seen.max(1) as f64,
            train_ce: ce_sum / seen.max(1) as f64,
            train_mse: mse_sum / seen.max(1) as f64,
            train_samples_per_s: seen as f64 / train_seconds.max(1e-9),
            seconds: started.elapsed().as_secs_f64(),
            val,
        };
        append_logs(run_dir, &log)?;
        super::plot::write_curves(&run_dir.join(LOG_JSONL), &run_dir.join(PLOT_PNG))?;
        eprintln!("{}", epoch_line(&log, config.epochs));
        last_log = Some(log);
    }
    Ok(TrainSummary {
        epochs_done: epoch,
        last: last_log,
        best_val_loss: best.loss,
        run_dir: run_dir.to_path_buf(),
    })
}

fn pct(v: Option<f64>) -> String {
    v.map(|x| format!("{:.1}%", 100.0 * x))
        .unwrap_or_else(|| "-".into())
}

pub fn epoch_line(log: &EpochLog, epochs: usize) -> String {
    format!(
        "epoch {}/{}: train loss {:.4} ({:.1} samples/s, lr {:.2e}) | val loss {:.4}, point acc {}, function acc {}, position MAE {} cm",
        log.epoch,
        epochs,
        log.train_loss,
        log.train_samples_per_s,
        log.learning_rate,
        log.val.loss,
        pct(log.val.point_accuracy),
        pct(log.val.function_accuracy),
        log.val
            .position_mae_cm
            .map(|v| format!("{v:.2}"))
            .unwrap_or_else(|| "-".into())
    ) + &format!(
        " | function acc per class: {}",
        log.val
            .classes
            .iter()
            .zip(&log.val.function_accuracy_per_class)
            .map(|(name, a)| format!("{name} {}", pct(*a)))
            .collect::<Vec<_>>()
            .join(", ")
    )
}

fn progress_bar(
    show: bool,
    steps: usize,
    epoch: usize,
    epochs: usize,
) -> Option<indicatif::ProgressBar> {
    if !show {
        return None;
    }
    let bar = indicatif::ProgressBar::new(steps as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "epoch {prefix} [{bar:30}] step {pos}/{len} {msg} ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_prefix(format!("{}/{}", epoch + 1, epochs));
    Some(bar)
}

const CSV_HEADER: &str = "epoch,step,samples_seen,learning_rate,train_loss,train_ce,train_mse,train_samples_per_s,val_loss,val_ce,val_mse,val_point_accuracy,val_function_accuracy,val_position_mae_cm";

/// The CSV header: fixed columns, then `acc_<class>` per vocabulary class.
fn csv_header(log: &EpochLog) -> String {
    let mut h = CSV_HEADER.to_string();
    for name in &log.val.classes {
        h.push_str(",acc_");
        h.push_str(name);
    }
    h
}

fn csv_line(log: &EpochLog) -> String {
    let o = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    let mut s = format!(
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        log.epoch,
        log.step,
        log.samples_seen,
        log.learning_rate,
        log.train_loss,
        log.train_ce,
        log.train_mse,
        log.train_samples_per_s,
        log.val.loss,
        log.val.loss_ce,
        log.val.loss_mse,
        o(log.val.point_accuracy),
        o(log.val.function_accuracy),
        o(log.val.position_mae_cm)
    );
    for c in &log.val.function_accuracy_per_class {
        s.push(',');
        s.push_str(&o(*c));
    }
    s
}

/// Drops log lines of epochs after `epoch` (a run killed between its checkpoint and
/// a later epoch's log), so a resumed run's logs have no duplicates.
fn truncate_logs(run_dir: &Path, epoch: usize) -> Result<()> {
    let jsonl = run_dir.join(LOG_JSONL);
    let csv = run_dir.join(LOG_CSV);
    let keep = |line: &str, json: bool| -> bool {
        let e = if json {
            serde_json::from_str::<serde_json::Value>(line)
                .ok()
                .and_then(|v| v.get("epoch").and_then(|e| e.as_u64()))
        } else {
            line.split(',').next().and_then(|e| e.parse::<u64>().ok())
        };
        e.is_some_and(|e| e as usize <= epoch)
    };
    for (path, json) in [(&jsonl, true), (&csv, false)] {
        if epoch == 0 || !path.exists() {
            if path.exists() {
                std::fs::remove_file(path).map_err(io_err(path))?;
            }
            continue;
        }
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        let mut out = String::new();
        for (i, line) in text.lines().enumerate() {
            if (!json && i == 0) || keep(line, json) {
                out.push_str(line);
                out.push('\n');
            }
        }
        crate::io::atomic::write_bytes(path, out.as_bytes())?;
    }
    Ok(())
}

fn append_logs(run_dir: &Path, log: &EpochLog) -> Result<()> {
    let jsonl = run_dir.join(LOG_JSONL);
    let csv = run_dir.join(LOG_CSV);
    let append = |path: &Path, line: &str, header: Option<&str>| -> Result<()> {
        let fresh = !path.exists();
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io_err(path))?;
        if fresh {
            if let Some(h) = header {
                writeln!(f, "{h}").map_err(io_err(path))?;
            }
        }
        writeln!(f, "{line}").map_err(io_err(path))?;
        f.sync_data().map_err(io_err(path))
    };
    let json = serde_json::to_string(log).map_err(|e| Error::Invalid(format!("log line: {e}")))?;
    append(&jsonl, &json, None)?;
    append(&csv, &csv_line(log), Some(&csv_header(log)))
}
