//! `mechknow generate`: the training dataset (issue 3) as safetensors shards.
//!
//! `--config FILE --out DIR [--shard K/N]` runs job K of N (see `data::generate` for
//! how the work is split); a single-job run also merges, i.e. checks the shards and
//! writes `DIR/dataset.json`. `--merge DIR` merges the output of N separate jobs.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::data::config::GenerateConfig;
use crate::data::generate::{self, Job, Manifest, Progress};
use crate::gpu::Gpu;
use crate::Result;

pub struct GenerateReport {
    /// Shard files this job wrote.
    pub files: Vec<PathBuf>,
    /// Instances prepared (mesh, surface sample, partial views).
    pub instances: usize,
    /// The merged manifest (single-job runs only).
    pub manifest: Option<Manifest>,
    pub seconds: f64,
}

/// Generates job `job`'s shards of the dataset `config_path` describes into `out`.
pub fn generate(
    gpu: &Gpu,
    config_path: &Path,
    out: &Path,
    job: Job,
    progress: &Progress,
) -> Result<GenerateReport> {
    let started = Instant::now();
    let config = GenerateConfig::load(config_path)?;
    let instances = generate::needed_instances(&config, job)?;
    let models = generate::prepare_models(gpu, &config, &instances, progress)?;
    let files = generate::write_job(&config, &models, out, job, progress)?;
    drop(models);
    let manifest = if job.count == 1 {
        Some(generate::merge(out)?)
    } else {
        None
    };
    Ok(GenerateReport {
        files,
        instances: instances.len(),
        manifest,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Checks the shards of all jobs in `dir` and writes `dir/dataset.json`.
pub fn merge(dir: &Path) -> Result<Manifest> {
    generate::merge(dir)
}
