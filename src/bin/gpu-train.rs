//! Headless training of the two-branch PointNet++ on the GPU (paper Sec. III-D).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mechknow::data::shard::{dataset_identity, load_split, Split};
use mechknow::data::Function;
use mechknow::train::{run, TrainConfig, TrainOptions};

#[derive(Parser)]
#[command(
    name = "gpu-train",
    version,
    about = "Train the two-branch PointNet++ on the GPU: validation every epoch, atomic checkpoints, exact resume",
    after_help = "Writes into RUN_DIR: checkpoint-last.safetensors (every epoch), checkpoint-best.safetensors (lowest validation loss), metrics.jsonl, metrics.csv, curves.png, config.toml.\nExample: gpu-train --config assets/configs/lite.toml --data data/small --out runs/lite --epochs 5"
)]
struct Cli {
    /// Training config (TOML, e.g. assets/configs/lite.toml). With --resume, defaults to RUN_DIR/config.toml.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Dataset directory written by `mechknow generate` (train and val splits).
    #[arg(long, value_name = "DIR")]
    data: PathBuf,
    /// Run directory for checkpoints and logs.
    #[arg(long, value_name = "RUN_DIR")]
    out: PathBuf,
    /// Continue the run in RUN_DIR from its last checkpoint (bit-exact on the same adapter).
    #[arg(long)]
    resume: bool,
    /// With --resume: continue even if the checkpoint was trained on another dataset
    /// (its recorded dataset identity differs from --data's).
    #[arg(long, requires = "resume")]
    allow_other_data: bool,
    /// Total number of epochs (overrides the config's `epochs`).
    #[arg(long)]
    epochs: Option<usize>,
    /// Override any config value, e.g. --set batch=16 --set model.sa1.npoint=128 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Use the adapter whose name contains this text (default: hardware first, then software). Also MECHKNOW_ADAPTER.
    #[arg(long, value_name = "NAME")]
    adapter: Option<String>,
    /// Restrict to these wgpu backends, comma separated (vulkan, gl, metal, dx12). Also WGPU_BACKEND.
    #[arg(long, value_name = "LIST")]
    backend: Option<String>,
    /// Stop after this many epochs in this process (the run resumes later with --resume).
    #[arg(long, value_name = "N")]
    stop_after: Option<usize>,
    /// Never draw a progress bar (default: only on a terminal).
    #[arg(long)]
    no_progress: bool,
}

fn main() -> ExitCode {
    match real_main(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn real_main(cli: Cli) -> mechknow::Result<()> {
    // Before the run's config.toml is read: it exists before the first checkpoint.
    if cli.resume && !cli.out.join(run::LAST_CHECKPOINT).exists() {
        return Err(mechknow::Error::Invalid(format!(
            "there is no checkpoint yet in {} (no {}: the run stopped before its first epoch ended, or never started); drop --resume to start it",
            cli.out.display(),
            run::LAST_CHECKPOINT
        )));
    }
    let config_path = match (&cli.config, cli.resume) {
        (Some(p), _) => p.clone(),
        (None, true) => cli.out.join(run::CONFIG_TOML),
        (None, false) => {
            return Err(mechknow::Error::Invalid(
                "--config FILE is required (e.g. assets/configs/lite.toml)".into(),
            ))
        }
    };
    let mut overrides = cli.set.clone();
    if let Some(e) = cli.epochs {
        overrides.push(format!("epochs={e}"));
    }
    let config = TrainConfig::load(&config_path, &overrides)?;
    mechknow::io::atomic::check_output_dir(&cli.out)?;
    let gpu = mechknow::commands::open_gpu(cli.adapter.as_deref(), cli.backend.as_deref(), None)?;
    // Both splits are checked against dataset.json (see `load_split`) before any step.
    let train_set = load_split(&cli.data, Split::Train)?;
    let val_set = load_split(&cli.data, Split::Val)?;
    let dataset = dataset_identity(&cli.data)?;
    eprintln!(
        "data: {} training and {} validation scenes of {} points from {}",
        train_set.len(),
        val_set.len(),
        train_set.num_points,
        cli.data.display()
    );
    // The class balance, to choose `class_weights` from (pour parts are small).
    eprintln!(
        "training points per class: {}; class weights: {}",
        class_fractions(&train_set.labels),
        if config.class_weights.is_empty() {
            "none (the paper's loss)".to_string()
        } else {
            format!("{:?}", config.class_weights)
        }
    );
    let mut options = TrainOptions {
        resume: cli.resume,
        stop_after_epochs: cli.stop_after,
        dataset: Some(dataset),
        allow_other_data: cli.allow_other_data,
        ..TrainOptions::default()
    };
    if cli.no_progress {
        options.progress = false;
    }
    let summary = run::train(&gpu, &config, &train_set, &val_set, &cli.out, &options)?;
    eprintln!(
        "done: {} of {} epochs, best validation loss {}, checkpoints in {}",
        summary.epochs_done,
        config.epochs,
        summary
            .best_val_loss
            .map(|v| format!("{v:.4}"))
            .unwrap_or_else(|| "-".into()),
        summary.run_dir.display()
    );
    Ok(())
}

/// "no_function 68.4%, grasp 11.3%, ...": each class's share of the labels.
fn class_fractions(labels: &[u8]) -> String {
    let mut counts = [0usize; 256];
    for &l in labels {
        counts[usize::from(l)] += 1;
    }
    let total = labels.len().max(1) as f64;
    (0..=u8::MAX)
        .filter(|&id| counts[usize::from(id)] > 0)
        .map(|id| {
            let name = Function::from_class_id(id).map_or("unknown", Function::name);
            format!(
                "{name} {:.1}%",
                100.0 * counts[usize::from(id)] as f64 / total
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}
