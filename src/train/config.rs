//! Training configuration: TOML files under `assets/configs/`, every value
//! overridable from the command line with `--set key=value` (dotted keys).
//!
//! `model` is either a preset name (`"paper"`, `"lite"`, `"tiny"`) or a full model
//! table; a preset name is expanded into its table before overrides apply, so
//! `--set model.sa1.npoint=128` works on presets too.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::nn::{GroupCompaction, ModelConfig};
use crate::{Error, Result};

/// What the pose head is trained to predict (the paper's Table II compares both).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PoseTarget {
    /// Positions relative to the anchoring function-part centroid (the paper's method).
    #[default]
    Offsets,
    /// Original state poses.
    Original,
}

/// Which validation figure picks `checkpoint-best`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BestBy {
    /// The lowest validation loss.
    #[default]
    Loss,
    /// The highest validation function accuracy (the paper's decision rule over all
    /// scenes); ties keep the earlier epoch.
    FunctionAccuracy,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub model: ModelConfig,
    /// Seed of initialisation, shuffles and dropout.
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "defaults::epochs")]
    pub epochs: usize,
    #[serde(default = "defaults::batch")]
    pub batch: usize,
    #[serde(default = "defaults::learning_rate")]
    pub learning_rate: f32,
    /// Multiply the learning rate by this every `decay_step_samples` training samples.
    #[serde(default = "defaults::decay_rate")]
    pub decay_rate: f32,
    #[serde(default = "defaults::decay_step_samples")]
    pub decay_step_samples: usize,
    #[serde(default = "defaults::learning_rate_floor")]
    pub learning_rate_floor: f32,
    #[serde(default = "defaults::ce_weight")]
    pub ce_weight: f32,
    #[serde(default = "defaults::mse_weight")]
    pub mse_weight: f32,
    /// Per-class factors of the cross-entropy's point terms, in class order
    /// (no_function, grasp, pour, pound, support); empty (the default) is the
    /// paper's unweighted loss. Validation loss uses the same weights.
    #[serde(default)]
    pub class_weights: Vec<f32>,
    /// In each sample, a function class with fewer points than this share of
    /// the sample's no-function points is weighted up to it (at most
    /// `ops::loss::MAX_SHARE_FACTOR` times), on top of `class_weights`: small
    /// parts (a drawer's handle) weigh as much per scene as large ones. 0 (the
    /// default, left out of the stored config) is off.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub function_point_share: f32,
    #[serde(default)]
    pub pose_target: PoseTarget,
    #[serde(default = "defaults::beta1")]
    pub adam_beta1: f32,
    #[serde(default = "defaults::beta2")]
    pub adam_beta2: f32,
    #[serde(default = "defaults::epsilon")]
    pub adam_epsilon: f32,
    /// Fewer function points than this means "no function" (decision rule).
    #[serde(default = "defaults::min_function_points")]
    pub min_function_points: usize,
    /// Stop an epoch after this many steps (0: the whole training split). For quick runs.
    #[serde(default)]
    pub max_steps_per_epoch: usize,
    /// Validate on at most this many scenes (0: all).
    #[serde(default)]
    pub max_val_scenes: usize,
    /// "auto", "always" or "never": whether SA1 and SA2 skip the ball
    /// query's padding copies (`nn::GroupCompaction`; a speed setting, the
    /// results differ only in float summation order). For A/B runs.
    #[serde(default)]
    pub group_compaction: GroupCompaction,
    /// "loss" or "function_accuracy": what `checkpoint-best` is best at.
    #[serde(default)]
    pub best_by: BestBy,
    /// "none" or "backbone": which parameters training leaves untouched
    /// (fine-tuning the heads of an `--init-from` network on a few examples).
    #[serde(default, skip_serializing_if = "Freeze::is_none")]
    pub freeze: Freeze,
    /// `{ data = "DIR", share = 0.3 }`: every batch draws `share` of its samples
    /// from the training split of an older dataset (fine-tuning without forgetting).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay: Option<Replay>,
    /// Pair types drawn more often: `{ "grasp(cup)" = 4 }` puts every training scene
    /// of that type 4 times into each epoch's shuffle, so that a part few scenes
    /// show (a cup's handle) gets more steps. Empty (the default, left out of the
    /// stored config): every scene once.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub oversample: BTreeMap<String, u32>,
}

/// Which parameters are frozen (get no update; their Adam moments stay zero).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Freeze {
    /// Every parameter trains.
    #[default]
    None,
    /// Only the heads train (function logits `head.*` and poses `pose.*`); the
    /// set-abstraction and feature-propagation layers keep their weights.
    Backbone,
}

impl Freeze {
    pub fn is_none(&self) -> bool {
        *self == Freeze::None
    }

    /// Whether parameter `name` (e.g. `sa1.mlp.0.weight`) is frozen.
    pub fn freezes(&self, name: &str) -> bool {
        match self {
            Freeze::None => false,
            Freeze::Backbone => !(name.starts_with("head.") || name.starts_with("pose.")),
        }
    }
}

/// Replay of an older dataset during fine-tuning.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Replay {
    /// Dataset directory (written by `mechknow generate`); relative paths are
    /// relative to the working directory, like `--data`.
    pub data: std::path::PathBuf,
    /// Share of every batch drawn from it, in (0, 1).
    pub share: f64,
}

impl Replay {
    /// Samples per batch from the old dataset: `share * batch`, rounded.
    pub fn old_per_batch(&self, batch: usize) -> usize {
        (self.share * batch as f64).round() as usize
    }
}

mod defaults {
    pub fn epochs() -> usize {
        200
    }
    pub fn batch() -> usize {
        32
    }
    pub fn learning_rate() -> f32 {
        1e-3
    }
    pub fn decay_rate() -> f32 {
        0.7
    }
    pub fn decay_step_samples() -> usize {
        200_000
    }
    pub fn learning_rate_floor() -> f32 {
        1e-5
    }
    pub fn ce_weight() -> f32 {
        0.9
    }
    pub fn mse_weight() -> f32 {
        0.1
    }
    pub fn beta1() -> f32 {
        0.9
    }
    pub fn beta2() -> f32 {
        0.999
    }
    pub fn epsilon() -> f32 {
        1e-8
    }
    pub fn min_function_points() -> usize {
        100
    }
}

impl TrainConfig {
    /// Parses TOML text (`origin` names the source in errors) and applies overrides.
    pub fn from_toml_str(text: &str, origin: &str, overrides: &[String]) -> Result<TrainConfig> {
        let mut value: toml::Table = toml::from_str(text)
            .map_err(|e| Error::config(origin, format!("not a valid TOML config: {e}")))?;
        expand_model_preset(&mut value, origin)?;
        for item in overrides {
            apply_override(&mut value, item)?;
        }
        let config: TrainConfig = toml::Value::Table(value)
            .try_into()
            .map_err(|e| Error::config(origin, e.to_string()))?;
        config
            .validate()
            .map_err(|e| Error::config(origin, e.to_string()))?;
        Ok(config)
    }

    pub fn load(path: &Path, overrides: &[String]) -> Result<TrainConfig> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string(), overrides)
    }

    /// The configuration as TOML (stored in checkpoints and run directories).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# unserialisable config: {e}"))
    }

    pub fn validate(&self) -> Result<()> {
        let fail = |m: String| Err(Error::Invalid(m));
        self.model.validate()?;
        if self.batch == 0 {
            return fail("batch must be at least 1".into());
        }
        crate::limits::check("batch", self.batch, crate::limits::BATCH)?;
        // Ball query and grouping index `[batch, npoint, nsample]` with u32.
        for (key, sa) in [("sa1", &self.model.sa1), ("sa2", &self.model.sa2)] {
            let entries = (self.batch as u128) * (sa.npoint as u128) * (sa.nsample as u128);
            if entries > u128::from(u32::MAX) {
                return fail(format!(
                    "batch * model.{key}.npoint * model.{key}.nsample = {} * {} * {} = {entries} group entries do not fit u32 indexing (at most {}); lower batch",
                    self.batch,
                    sa.npoint,
                    sa.nsample,
                    u32::MAX
                ));
            }
        }
        for (key, b) in [
            ("adam_beta1", self.adam_beta1),
            ("adam_beta2", self.adam_beta2),
        ] {
            if !(0.0..1.0).contains(&b) {
                return fail(format!("{key} = {b} is outside [0, 1)"));
            }
        }
        if !(self.adam_epsilon.is_finite() && self.adam_epsilon > 0.0) {
            return fail(format!(
                "adam_epsilon = {} must be a finite number > 0",
                self.adam_epsilon
            ));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return fail(format!(
                "learning_rate must be > 0, got {}",
                self.learning_rate
            ));
        }
        if !(self.decay_rate.is_finite() && self.decay_rate > 0.0 && self.decay_rate <= 1.0) {
            return fail(format!(
                "decay_rate must be in (0, 1], got {}",
                self.decay_rate
            ));
        }
        if self.decay_step_samples == 0 {
            return fail("decay_step_samples must be at least 1".into());
        }
        if !(self.learning_rate_floor.is_finite() && self.learning_rate_floor >= 0.0) {
            return fail(format!(
                "learning_rate_floor must be >= 0, got {}",
                self.learning_rate_floor
            ));
        }
        for (name, w) in [
            ("ce_weight", self.ce_weight),
            ("mse_weight", self.mse_weight),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return fail(format!("{name} must be >= 0, got {w}"));
            }
        }
        crate::ops::loss::check_class_weights(&self.class_weights, self.model.classes)?;
        let share = self.function_point_share;
        if !(share.is_finite() && (0.0..=MAX_FUNCTION_POINT_SHARE).contains(&share)) {
            return fail(format!(
                "function_point_share must be in [0, {MAX_FUNCTION_POINT_SHARE}] (0: off), got {share}"
            ));
        }
        for (name, &times) in &self.oversample {
            if crate::data::pairs::PairType::from_name(name).is_none() {
                return fail(format!(
                    "oversample: unknown pair type '{name}' (names as `mechknow generate` prints them, e.g. \"grasp(cup)\")"
                ));
            }
            if !(1..=MAX_OVERSAMPLE).contains(&times) {
                return fail(format!(
                    "oversample.\"{name}\" must be in 1..={MAX_OVERSAMPLE}, got {times}"
                ));
            }
        }
        if let Some(r) = &self.replay {
            if !(r.share.is_finite() && r.share > 0.0 && r.share < 1.0) {
                return fail(format!("replay.share must be in (0, 1), got {}", r.share));
            }
            let old = r.old_per_batch(self.batch);
            if old == 0 || old >= self.batch {
                return fail(format!(
                    "replay.share = {} of batch = {} gives {old} old samples per batch; it must leave at least one old and one new sample (0 < share * batch < batch - 0.5)",
                    r.share, self.batch
                ));
            }
        }
        Ok(())
    }

    /// Learning rate for the step that starts after `samples_seen` training samples:
    /// staircase exponential decay with a floor (the PointNet++ training scripts).
    pub fn learning_rate_at(&self, samples_seen: u64) -> f32 {
        let decays = (samples_seen / self.decay_step_samples as u64) as i32;
        (self.learning_rate * self.decay_rate.powi(decays)).max(self.learning_rate_floor)
    }
}

fn expand_model_preset(table: &mut toml::Table, origin: &str) -> Result<()> {
    let Some(model) = table.get("model") else {
        return Err(Error::Invalid(format!(
            "{origin}: missing key 'model' (a preset name such as \"lite\" or a model table)"
        )));
    };
    if let toml::Value::String(name) = model {
        let preset = ModelConfig::preset(name)?;
        let value = toml::Value::try_from(&preset)
            .map_err(|e| Error::config(origin, format!("model preset '{name}': {e}")))?;
        table.insert("model".into(), value);
    }
    Ok(())
}

/// `key.sub=value`: the value is parsed as a TOML value (number, bool, array,
/// quoted string), falling back to a bare string.
fn apply_override(table: &mut toml::Table, item: &str) -> Result<()> {
    let (key, raw) = item
        .split_once('=')
        .ok_or_else(|| Error::config(format!("--set '{item}'"), "expected key=value"))?;
    let key = key.trim();
    if key.is_empty() {
        return Err(Error::config(format!("--set '{item}'"), "empty key"));
    }
    let value = parse_value(raw.trim());
    let parts: Vec<&str> = key.split('.').collect();
    let mut current = table;
    for (depth, part) in parts.iter().enumerate() {
        if depth + 1 == parts.len() {
            if key == "model" {
                if let toml::Value::String(name) = &value {
                    let preset = ModelConfig::preset(name)?;
                    let v = toml::Value::try_from(&preset)
                        .map_err(|e| Error::config(format!("--set model={name}"), e.to_string()))?;
                    current.insert((*part).into(), v);
                    return Ok(());
                }
            }
            current.insert((*part).into(), value);
            return Ok(());
        }
        let entry = current
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        current = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(Error::Invalid(format!(
                    "--set '{item}': '{}' is not a table",
                    parts[..=depth].join(".")
                )))
            }
        };
    }
    Ok(())
}

fn parse_value(raw: &str) -> toml::Value {
    let wrapped = format!("v = {raw}");
    match toml::from_str::<toml::Table>(&wrapped) {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(raw.into())),
        Err(_) => toml::Value::String(raw.into()),
    }
}

/// The most times `oversample` may repeat a scene in one epoch's shuffle.
pub const MAX_OVERSAMPLE: u32 = 64;

/// The largest `function_point_share`: a part may be weighed up to as much as
/// the rest of its scene.
pub const MAX_FUNCTION_POINT_SHARE: f32 = 1.0;

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}
