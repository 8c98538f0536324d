//! `mechknow eval`: the paper's Table I (function accuracy per class) and Table II
//! (state-position MAE in cm per task, offset- vs original-pose training) for one or
//! more checkpoints on a split.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::checkpoint::Checkpoint;
use super::config::PoseTarget;
use super::metrics::Metrics;
use super::run::evaluate;
use crate::data::shard::{dataset_vocabulary, load_split_with_extras, Split};
use crate::data::Function;
use crate::gpu::Gpu;
use crate::nn::Model;
use crate::Result;

/// The headline figures of one model, keyed by class name (the vocabulary's).
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Function accuracy per class (Table I), keyed by function name.
    pub function_accuracy: BTreeMap<String, Option<f64>>,
    /// State-position MAE in cm per task (keyed by function name) over the scenes
    /// whose function was decided right and whose anchor parts were all found.
    pub mae_cm: BTreeMap<String, Option<f64>>,
    /// The same over every function scene, the ground-truth anchor standing in where
    /// the predicted one is empty.
    pub mae_cm_with_fallback: BTreeMap<String, Option<f64>>,
    /// Function scenes with an empty predicted anchor part.
    pub fallback_scenes: usize,
    /// Function scenes whose decided function was wrong.
    pub misclassified_scenes: usize,
    /// Function scenes (not "no function") of the split.
    pub function_scenes: u64,
}

impl Summary {
    pub fn of(m: &Metrics) -> Summary {
        // Every class but class 0 ("no function") is a task.
        let per_task = |v: &[Option<f64>]| -> BTreeMap<String, Option<f64>> {
            m.classes
                .iter()
                .zip(v)
                .skip(1)
                .map(|(name, x)| (name.clone(), *x))
                .collect()
        };
        Summary {
            function_accuracy: m
                .classes
                .iter()
                .zip(&m.function_accuracy_per_class)
                .map(|(name, x)| (name.clone(), *x))
                .collect(),
            mae_cm: per_task(&m.position_mae_cm_clean_per_class),
            mae_cm_with_fallback: per_task(&m.position_mae_cm_per_class),
            fallback_scenes: m.anchor_fallbacks,
            misclassified_scenes: m.misclassified_scenes,
            function_scenes: m.function_scenes_per_class[1..].iter().sum(),
        }
    }
}

/// Function accuracy of one pair type of the generator (`data::pairs`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PairTypeAccuracy {
    pub scenes: usize,
    pub accuracy: f64,
    /// Of the points labelled with the scene's class (a grasp scene's graspable
    /// part, a pour scene's mouths, every point of a no-function scene), the share
    /// predicted as that class; `None` when no scene has such points.
    pub class_point_recall: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ModelEval {
    pub checkpoint: PathBuf,
    pub epoch: usize,
    /// The checkpoint it was fine-tuned from (`--init-from`): path and SHA-256.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parent: Option<String>,
    pub pose_target: PoseTarget,
    #[serde(flatten)]
    pub summary: Summary,
    /// Function accuracy per pair type (`pour(bottle,cup)`, `no_function(cup,cup)`,
    /// ...), when the shards record pair types; keyed by name.
    pub function_accuracy_per_pair_type: BTreeMap<String, PairTypeAccuracy>,
    pub metrics: Metrics,
}

/// Groups `decided_right` and `class_points` (per scene, see
/// `Metrics::scene_class_points`) by the scenes' pair type ids.
pub fn per_pair_type(
    pair_types: &[u8],
    decided_right: &[bool],
    class_points: &[(u32, u32)],
) -> BTreeMap<String, PairTypeAccuracy> {
    let mut counts: BTreeMap<String, (usize, usize, u64, u64)> = BTreeMap::new();
    for (i, (&id, &right)) in pair_types.iter().zip(decided_right).enumerate() {
        let name = crate::data::pairs::PairType::from_id(id)
            .map_or_else(|| format!("pair type {id}"), |p| p.name());
        let entry = counts.entry(name).or_default();
        entry.0 += 1;
        entry.1 += usize::from(right);
        if let Some(&(hit, all)) = class_points.get(i) {
            entry.2 += u64::from(hit);
            entry.3 += u64::from(all);
        }
    }
    counts
        .into_iter()
        .map(|(name, (scenes, right, hit, all))| {
            (
                name,
                PairTypeAccuracy {
                    scenes,
                    accuracy: right as f64 / scenes as f64,
                    class_point_recall: (all > 0).then(|| hit as f64 / all as f64),
                },
            )
        })
        .collect()
}

/// The report; the first model's summary is repeated at the top level.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub split: Split,
    pub scenes: usize,
    /// Degrees every scene was turned about the vertical axis through its centre.
    pub rotate_deg: f32,
    #[serde(flatten)]
    pub summary: Option<Summary>,
    pub models: Vec<ModelEval>,
}

/// What `run` evaluates on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalOptions {
    pub split: Split,
    /// Turn every scene (points, states, offsets) by this many degrees about the
    /// vertical axis through its centre first (0: as generated).
    pub rotate_deg: f32,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            split: Split::Val,
            rotate_deg: 0.0,
        }
    }
}

/// Evaluates every checkpoint on a split of the dataset under `data`.
pub fn run(
    gpu: &Gpu,
    checkpoints: &[PathBuf],
    data: &Path,
    options: &EvalOptions,
) -> Result<EvalReport> {
    if !options.rotate_deg.is_finite() {
        return Err(crate::Error::Invalid(format!(
            "--rotate-deg must be a finite number of degrees, got {}",
            options.rotate_deg
        )));
    }
    // Every checkpoint loads (and matches the data) before any scene is evaluated.
    let ckpts = checkpoints
        .iter()
        .map(|p| Checkpoint::load(p).map(|c| (p, c)))
        .collect::<Result<Vec<_>>>()?;
    let (mut set, extras) = load_split_with_extras(data, options.split)?;
    // Shards of old generators may lack pair types: no breakdown then.
    let pair_types = (extras.pair_types.len() == set.len()).then_some(extras.pair_types);
    let data_vocabulary =
        crate::vocab::or_default(dataset_vocabulary(data)?, &data.display().to_string());
    if options.rotate_deg != 0.0 {
        set = set.rotated(options.rotate_deg);
    }
    for (path, ckpt) in &ckpts {
        // A network may know more classes than the data (a fine-tuned one on the
        // old task's data), not fewer or others.
        ckpt.vocabulary().check_extends(
            &data_vocabulary,
            &format!(
                "{}: the network's classes against the dataset {}'s",
                path.display(),
                data.display()
            ),
        )?;
        if ckpt.config.model.num_points != set.num_points {
            return Err(crate::Error::Invalid(format!(
                "{}: the model takes {} points per scene, the dataset {} has {}",
                path.display(),
                ckpt.config.model.num_points,
                data.display(),
                set.num_points
            )));
        }
        super::run::check_model_fits_data(
            &ckpt.config.model,
            &set,
            &format!("the dataset {}", data.display()),
        )
        .map_err(|e| crate::Error::Invalid(format!("{}: {e}", path.display())))?;
    }
    let mut models = Vec::new();
    for (path, ckpt) in ckpts {
        let model = Model::new(gpu, &ckpt.config.model, &ckpt.params)?;
        let metrics = evaluate(gpu, &model, &set, &ckpt.config, &ckpt.vocabulary(), 0)?;
        models.push(ModelEval {
            checkpoint: path.clone(),
            epoch: ckpt.epoch,
            parent: ckpt.parent.as_ref().map(|p| p.to_string()),
            pose_target: ckpt.config.pose_target,
            summary: Summary::of(&metrics),
            function_accuracy_per_pair_type: pair_types
                .as_deref()
                .map(|p| per_pair_type(p, &metrics.decided_right, &metrics.scene_class_points))
                .unwrap_or_default(),
            metrics,
        });
    }
    Ok(EvalReport {
        split: options.split,
        scenes: set.len(),
        rotate_deg: options.rotate_deg,
        summary: models.first().map(|m| m.summary.clone()),
        models,
    })
}

/// The paper's task names of the built-in functions (Table II rows).
const TASKS: [(Function, &str); 4] = [
    (Function::Grasp, "Grasping"),
    (Function::Pour, "Pouring"),
    (Function::Pound, "Pounding"),
    (Function::Support, "Placing"),
];

fn task_name(class: &str) -> String {
    TASKS
        .iter()
        .find(|(f, _)| f.name() == class)
        .map_or_else(|| class.to_string(), |(_, n)| n.to_string())
}

/// Every class name of the models, in class-id order of the first model that has it.
fn class_rows(report: &EvalReport) -> Vec<String> {
    let mut rows: Vec<String> = Vec::new();
    for m in &report.models {
        for c in &m.metrics.classes {
            if !rows.contains(c) {
                rows.push(c.clone());
            }
        }
    }
    rows
}

/// `values[class]` of a model's metrics, by class name.
fn by_name<T: Copy>(m: &ModelEval, values: &[T], class: &str) -> Option<T> {
    m.metrics
        .class_id(class)
        .and_then(|i| values.get(i).copied())
}

fn label(m: &ModelEval) -> String {
    let target = match m.pose_target {
        PoseTarget::Offsets => "offset",
        PoseTarget::Original => "origin",
    };
    // The run directory tells runs apart; every run has a checkpoint-best file.
    let name = m
        .checkpoint
        .iter()
        .rev()
        .take(2)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
        .map(|c| c.to_string_lossy())
        .collect::<Vec<_>>()
        .join("/");
    format!("{name} ({target}, epoch {})", m.epoch)
}

/// Ends a table's header row (its `leading` cells already written) with a column
/// per model, and writes the separator row.
fn model_columns(s: &mut String, report: &EvalReport, leading: usize) {
    for m in &report.models {
        s.push_str(&format!(" {} |", label(m)));
    }
    s.push_str(&format!(
        "\n|{}\n",
        "---|".repeat(leading + report.models.len())
    ));
}

/// Ends a table row (its leading cells already written) with a cell per model.
fn model_cells(s: &mut String, report: &EvalReport, cell: impl Fn(&ModelEval) -> String) {
    for m in &report.models {
        s.push_str(&format!(" {} |", cell(m)));
    }
    s.push('\n');
}

/// Both tables as markdown.
pub fn markdown(report: &EvalReport) -> String {
    let mut s = String::new();
    let pct = |v: Option<f64>| {
        v.map(|x| format!("{:.2}%", 100.0 * x))
            .unwrap_or_else(|| "-".into())
    };
    let cm = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
    s.push_str(&format!(
        "Split: {} ({} scenes{})\n\n### Function classification accuracy (Table I layout)\n\n| function | scenes |",
        report.split.name(),
        report.scenes,
        if report.rotate_deg != 0.0 {
            format!(", each turned {} deg about the vertical", report.rotate_deg)
        } else {
            String::new()
        }
    ));
    model_columns(&mut s, report, 2);
    let rows = class_rows(report);
    for f in &rows {
        let scenes = report
            .models
            .first()
            .and_then(|m| by_name(m, &m.metrics.function_scenes_per_class, f))
            .unwrap_or(0);
        s.push_str(&format!("| {f} | {scenes} |"));
        model_cells(&mut s, report, |m| {
            pct(by_name(m, &m.metrics.function_accuracy_per_class, f).flatten())
        });
    }
    s.push_str("| **all** | |");
    for m in &report.models {
        s.push_str(&format!(" {} |", pct(m.metrics.function_accuracy)));
    }
    let mut pair_rows: Vec<&String> = Vec::new();
    for m in &report.models {
        for name in m.function_accuracy_per_pair_type.keys() {
            if !pair_rows.contains(&name) {
                pair_rows.push(name);
            }
        }
    }
    if !pair_rows.is_empty() {
        s.push_str("\n\n### Function accuracy / recall of the scene's function points, per pair type\n\n| pair type | scenes |");
        model_columns(&mut s, report, 2);
        for name in &pair_rows {
            let scenes = report
                .models
                .iter()
                .find_map(|m| m.function_accuracy_per_pair_type.get(*name))
                .map_or(0, |a| a.scenes);
            s.push_str(&format!("| {name} | {scenes} |"));
            model_cells(&mut s, report, |m| {
                let a = m.function_accuracy_per_pair_type.get(*name);
                format!(
                    "{} / {}",
                    pct(a.map(|a| a.accuracy)),
                    pct(a.and_then(|a| a.class_point_recall))
                )
            });
        }
        s.pop();
    }
    for (title, clean) in [
        ("scenes decided right with their anchor parts found", true),
        (
            "every function scene, ground-truth anchors where none was predicted",
            false,
        ),
    ] {
        s.push_str(&format!(
            "\n\n### Mean absolute error of state positions, cm (Table II layout): {title}\n\n| task |"
        ));
        model_columns(&mut s, report, 1);
        for f in rows.iter().skip(1) {
            s.push_str(&format!("| {} |", task_name(f)));
            model_cells(&mut s, report, |m| {
                let v = if clean {
                    by_name(m, &m.metrics.position_mae_cm_clean_per_class, f)
                } else {
                    by_name(m, &m.metrics.position_mae_cm_per_class, f)
                };
                cm(v.flatten())
            });
        }
        s.pop();
    }
    s.push_str("\n\n| scenes | ");
    s.push_str(&"| ".repeat(report.models.len()));
    s.push_str(&format!("\n|---|{}\n", "---|".repeat(report.models.len())));
    for (name, get) in [
        (
            "function scenes",
            (|m: &Summary| m.function_scenes as usize) as fn(&Summary) -> usize,
        ),
        ("misclassified", |m: &Summary| m.misclassified_scenes),
        ("anchor fallback", |m: &Summary| m.fallback_scenes),
    ] {
        s.push_str(&format!("| {name} |"));
        model_cells(&mut s, report, |m| get(&m.summary).to_string());
    }
    s.push_str("\n### Point accuracy per class\n\n| class |");
    model_columns(&mut s, report, 1);
    for f in &rows {
        s.push_str(&format!("| {f} |"));
        model_cells(&mut s, report, |m| {
            pct(by_name(m, &m.metrics.point_accuracy_per_class, f).flatten())
        });
    }
    for m in &report.models {
        if let Some(parent) = &m.parent {
            s.push_str(&format!(
                "\nNote: {} was fine-tuned from {parent}.\n",
                label(m)
            ));
        }
        if m.metrics.anchor_fallbacks > 0 {
            s.push_str(&format!(
                "\nNote: {}: {} scenes had no predicted anchor part; their positions use the ground-truth part centroid.\n",
                label(m),
                m.metrics.anchor_fallbacks
            ));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_type_breakdown_counts_each_scene_under_its_type() {
        // Ids 4 = pour(bottle,cup), 14 = no_function(bottle,hammer).
        let table = per_pair_type(
            &[4, 14, 4, 4, 200],
            &[true, false, false, true, true],
            &[(10, 20), (5, 5), (0, 20), (30, 40), (0, 0)],
        );
        let pour = &table["pour(bottle,cup)"];
        assert_eq!((pour.scenes, pour.accuracy), (3, 2.0 / 3.0));
        assert_eq!(pour.class_point_recall, Some(0.5));
        assert_eq!(table["pair type 200"].class_point_recall, None);
        assert_eq!(table["no_function(bottle,hammer)"].accuracy, 0.0);
        assert_eq!(table["pair type 200"].scenes, 1);
        assert_eq!(table.len(), 3);
    }
}
