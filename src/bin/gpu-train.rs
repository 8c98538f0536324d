//! Headless training of the two-branch PointNet++ on the GPU (paper Sec. III-D).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use mechknow::data::shard::{
    dataset_identity, dataset_vocabulary, load_split, load_split_with_extras, Split,
};
use mechknow::train::init::{check_init, InitFrom};
use mechknow::train::{run, TrainConfig, TrainOptions};
use mechknow::vocab::{self, Vocabulary};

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
    #[arg(long, conflicts_with = "init_from")]
    resume: bool,
    /// Start a new run from this checkpoint's weights (fine-tuning): fresh optimizer
    /// state, step 0, fresh learning-rate schedule. The network must match, except
    /// that the logits layer may be wider when the data's vocabulary adds classes.
    #[arg(long, value_name = "CKPT")]
    init_from: Option<PathBuf>,
    /// Freeze parameters: "none" or "backbone" (only the function and pose heads
    /// train). Same as --set freeze=...
    #[arg(long, value_name = "WHAT")]
    freeze: Option<String>,
    /// Mix scenes of this older dataset's training split into every batch (against
    /// forgetting while fine-tuning). Same as --set replay.data=DIR.
    #[arg(long, value_name = "DIR", requires = "replay_share")]
    replay: Option<PathBuf>,
    /// Share of every batch drawn from --replay's dataset, in (0, 1).
    #[arg(long, value_name = "SHARE", requires = "replay")]
    replay_share: Option<f64>,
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
    if let Some(f) = &cli.freeze {
        overrides.push(format!("freeze=\"{f}\""));
    }
    if let (Some(dir), Some(share)) = (&cli.replay, cli.replay_share) {
        let dir = dir.to_str().ok_or_else(|| {
            mechknow::Error::Invalid(format!("--replay {}: not a UTF-8 path", dir.display()))
        })?;
        overrides.push(format!("replay.data={}", toml::Value::from(dir)));
        overrides.push(format!("replay.share={share}"));
    }
    let config = TrainConfig::load(&config_path, &overrides)?;
    // The vocabulary first: a model of the wrong width is refused before any data loads.
    let vocabulary = vocab::or_default(
        dataset_vocabulary(&cli.data)?,
        &cli.data.display().to_string(),
    );
    run::check_vocabulary(
        &config.model,
        &vocabulary,
        &format!("the dataset {}", cli.data.display()),
    )?;
    if let Some(r) = &config.replay {
        let old = vocab::or_default(dataset_vocabulary(&r.data)?, &r.data.display().to_string());
        vocabulary.check_extends(
            &old,
            &format!(
                "replay: the dataset {}'s vocabulary against the replayed {}'s",
                cli.data.display(),
                r.data.display()
            ),
        )?;
    }
    // A checkpoint that does not fit is refused before the data loads (train checks again).
    if let Some(path) = &cli.init_from {
        let from = InitFrom::load(path)?;
        check_init(&config.model, config.seed, &vocabulary, &from)?;
    }
    mechknow::io::atomic::check_output_dir(&cli.out)?;
    let gpu = mechknow::commands::open_gpu(cli.adapter.as_deref(), cli.backend.as_deref(), None)?;
    // Shapes past a software adapter's loop budget are refused before the data loads.
    config.model.check_adapter(&gpu)?;
    // Both splits are checked against dataset.json (see `load_split`) before any step.
    let (train_set, train_extras) = load_split_with_extras(&cli.data, Split::Train)?;
    let val_set = load_split(&cli.data, Split::Val)?;
    let dataset = dataset_identity(&cli.data)?;
    let replay_set = match &config.replay {
        Some(r) => {
            let set = load_split(&r.data, Split::Train)?;
            eprintln!(
                "replay: {} training scenes from {} ({} of every {} samples per batch)",
                set.len(),
                r.data.display(),
                r.old_per_batch(config.batch),
                config.batch
            );
            Some(set)
        }
        None => None,
    };
    eprintln!(
        "data: {} training and {} validation scenes of {} points from {}",
        train_set.len(),
        val_set.len(),
        train_set.num_points,
        cli.data.display()
    );
    // The class balance, to choose `class_weights` from (pour parts are small).
    eprintln!(
        "training points per class: {}; class weights: {}{}",
        class_fractions(&train_set.labels, &vocabulary),
        if config.class_weights.is_empty() {
            "none (the paper's loss)".to_string()
        } else {
            format!("{:?}", config.class_weights)
        },
        if config.function_point_share > 0.0 {
            format!(
                "; function point share {} (small parts weighted up per sample)",
                config.function_point_share
            )
        } else {
            String::new()
        }
    );
    for (name, times) in &config.oversample {
        eprintln!("oversample: every {name} scene {times} times per epoch's shuffle");
    }
    let mut options = TrainOptions {
        resume: cli.resume,
        stop_after_epochs: cli.stop_after,
        dataset: Some(dataset),
        allow_other_data: cli.allow_other_data,
        init_from: cli.init_from.clone(),
        vocabulary: Some(vocabulary),
        // Shards from before pair types were recorded have none.
        train_pair_types: (!train_extras.pair_types.is_empty()).then_some(train_extras.pair_types),
        ..TrainOptions::default()
    };
    if cli.no_progress {
        options.progress = false;
    }
    let summary = run::train_with_replay(
        &gpu,
        &config,
        &train_set,
        &val_set,
        replay_set.as_ref(),
        &cli.out,
        &options,
    )?;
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
fn class_fractions(labels: &[u8], vocabulary: &Vocabulary) -> String {
    let mut counts = [0usize; 256];
    for &l in labels {
        counts[usize::from(l)] += 1;
    }
    let total = labels.len().max(1) as f64;
    (0..=u8::MAX)
        .filter(|&id| counts[usize::from(id)] > 0)
        .map(|id| {
            let name = vocabulary.name(usize::from(id));
            format!(
                "{name} {:.1}%",
                100.0 * counts[usize::from(id)] as f64 / total
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}
