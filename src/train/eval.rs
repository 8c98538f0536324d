//! `mechknow eval`: the paper's Table I (function accuracy per class) and Table II
//! (state-position MAE in cm per task, offset- vs original-pose training) for one or
//! more checkpoints on a split.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::checkpoint::Checkpoint;
use super::config::PoseTarget;
use super::metrics::Metrics;
use super::run::evaluate;
use crate::data::shard::{load_split, Split};
use crate::data::Function;
use crate::gpu::Gpu;
use crate::nn::Model;
use crate::Result;

#[derive(Clone, Debug, Serialize)]
pub struct ModelEval {
    pub checkpoint: PathBuf,
    pub epoch: usize,
    pub pose_target: PoseTarget,
    pub metrics: Metrics,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub split: Split,
    pub scenes: usize,
    pub models: Vec<ModelEval>,
}

/// Evaluates every checkpoint on `split` of the dataset under `data`.
pub fn run(gpu: &Gpu, checkpoints: &[PathBuf], data: &Path, split: Split) -> Result<EvalReport> {
    let set = load_split(data, split)?;
    let mut models = Vec::new();
    for path in checkpoints {
        let ckpt = Checkpoint::load(path)?;
        let model = Model::new(gpu, &ckpt.config.model, &ckpt.params)?;
        let metrics = evaluate(gpu, &model, &set, &ckpt.config, 0)?;
        models.push(ModelEval {
            checkpoint: path.clone(),
            epoch: ckpt.epoch,
            pose_target: ckpt.config.pose_target,
            metrics,
        });
    }
    Ok(EvalReport {
        split,
        scenes: set.len(),
        models,
    })
}

const TASKS: [(Function, &str); 4] = [
    (Function::Grasp, "Grasping"),
    (Function::Pour, "Pouring"),
    (Function::Pound, "Pounding"),
    (Function::Support, "Placing"),
];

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

/// Both tables as markdown.
pub fn markdown(report: &EvalReport) -> String {
    let mut s = String::new();
    let pct = |v: Option<f64>| {
        v.map(|x| format!("{:.2}%", 100.0 * x))
            .unwrap_or_else(|| "-".into())
    };
    let cm = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
    s.push_str(&format!(
        "Split: {} ({} scenes)\n\n### Function classification accuracy (Table I layout)\n\n| function | scenes |",
        report.split.name(),
        report.scenes
    ));
    for m in &report.models {
        s.push_str(&format!(" {} |", label(m)));
    }
    s.push_str(&format!(
        "\n|---|---|{}\n",
        "---|".repeat(report.models.len())
    ));
    for f in Function::ALL {
        let scenes = report
            .models
            .first()
            .map(|m| m.metrics.function_scenes_per_class[f as usize])
            .unwrap_or(0);
        s.push_str(&format!("| {} | {scenes} |", f.name()));
        for m in &report.models {
            s.push_str(&format!(
                " {} |",
                pct(m.metrics.function_accuracy_per_class[f as usize])
            ));
        }
        s.push('\n');
    }
    s.push_str("| **all** | |");
    for m in &report.models {
        s.push_str(&format!(" {} |", pct(m.metrics.function_accuracy)));
    }
    s.push_str("\n\n### Mean absolute error of state positions, cm (Table II layout)\n\n| task |");
    for m in &report.models {
        s.push_str(&format!(" {} |", label(m)));
    }
    s.push_str(&format!("\n|---|{}\n", "---|".repeat(report.models.len())));
    for (f, name) in TASKS {
        s.push_str(&format!("| {name} |"));
        for m in &report.models {
            s.push_str(&format!(
                " {} |",
                cm(m.metrics.position_mae_cm_per_class[f as usize])
            ));
        }
        s.push('\n');
    }
    s.push_str("\n### Point accuracy per class\n\n| class |");
    for m in &report.models {
        s.push_str(&format!(" {} |", label(m)));
    }
    s.push_str(&format!("\n|---|{}\n", "---|".repeat(report.models.len())));
    for f in Function::ALL {
        s.push_str(&format!("| {} |", f.name()));
        for m in &report.models {
            s.push_str(&format!(
                " {} |",
                pct(m.metrics.point_accuracy_per_class[f as usize])
            ));
        }
        s.push('\n');
    }
    for m in &report.models {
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
