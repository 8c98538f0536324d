//! `mechknow generate`: the training dataset (issue 3) as safetensors shards.
//!
//! `--config FILE --out DIR [--shard K/N]` runs job K of N (see `data::generate` for
//! how the work is split); a single-job run also merges, i.e. checks the shards and
//! writes `DIR/dataset.json`. `--merge DIR` merges the output of N separate jobs.
//! Every job loads and checks all `[[objects]]` files first, so a bad file stops it
//! before any GPU work, and records their stamps in the stored config.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::data::config::GenerateConfig;
use crate::data::generate::{self, Job, Manifest, Progress};
use crate::data::objects;
use crate::gpu::Gpu;
use crate::Result;

pub struct GenerateReport {
    /// Shard files this job wrote.
    pub files: Vec<PathBuf>,
    /// Instances prepared (mesh, surface sample, partial views), file objects included.
    pub instances: usize,
    /// `[[objects]]` entries loaded (all of them, whichever splits this job writes).
    pub file_objects: usize,
    /// The merged manifest (single-job runs only).
    pub manifest: Option<Manifest>,
    pub seconds: f64,
}

/// Generates job `job`'s shards of the dataset `config_path` describes into `out`.
/// An `out` holding another dataset is refused unless `force` (which deletes that
/// dataset's shards and manifest first), before the instance stage.
pub fn generate(
    gpu: &Gpu,
    config_path: &Path,
    out: &Path,
    job: Job,
    force: bool,
    progress: &Progress,
) -> Result<GenerateReport> {
    let started = Instant::now();
    let mut config = GenerateConfig::load(config_path)?;
    generate::check_out_dir(out)?;
    let loaded = objects::load_objects(&mut config, progress)?;
    // After loading the objects: their stamps are part of the stored config.
    generate::prepare_out(out, &config, force)?;
    let instances = generate::needed_instances(&config, job)?;
    let models = generate::prepare_models(gpu, &config, &instances, &loaded, progress)?;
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
        file_objects: loaded.len(),
        manifest,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Checks the shards of all jobs in `dir` and writes `dir/dataset.json`.
pub fn merge(dir: &Path) -> Result<Manifest> {
    generate::merge(dir)
}
