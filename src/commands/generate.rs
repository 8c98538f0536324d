//! `mechknow generate`: the training dataset as safetensors shards.
//!
//! `--config FILE --out DIR [--shard K/N]` runs job K of N (see `data::generate` for
//! how the work is split); a single-job run also merges, i.e. checks the shards and
//! writes `DIR/dataset.json`. `--merge DIR` merges the output of N separate jobs.
//! A single-job run writes into a fresh staging directory beside `DIR` and moves
//! the finished dataset into place (the manifest last), so an interrupted run
//! leaves no partial dataset in `DIR`; a later run removes stale staging
//! directories of dead processes.
//! Every job loads and checks all `[[objects]]` files first, so a bad file stops it
//! before any GPU work, and records their stamps in the stored config.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::data::config::GenerateConfig;
use crate::data::generate::{self, Job, Manifest, Progress};
use crate::data::objects;
use crate::gpu::Gpu;
use crate::{Error, Result};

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
    // After loading the objects: their stamps are part of the stored config. A
    // single-job run checks `out` now and replaces the old dataset only once the
    // new one is complete.
    let replaced = if job.count == 1 {
        generate::replaced_files(out, &config, force)?
    } else {
        generate::prepare_out(out, &config, force)?;
        Vec::new()
    };
    let instances = generate::needed_instances(&config, job)?;
    let models = generate::prepare_models(gpu, &config, &instances, &loaded, progress)?;
    let (files, manifest) = if job.count == 1 {
        let stage = staging_dir(out)?;
        let staged = generate::write_job(&config, &models, &stage, job, progress)
            .and_then(|_| generate::merge(&stage))
            .and_then(|manifest| Ok((publish(&stage, out, &replaced)?, manifest)));
        if staged.is_err() {
            let _ = std::fs::remove_dir_all(&stage);
        }
        let (files, manifest) = staged?;
        (files, Some(manifest))
    } else {
        (
            generate::write_job(&config, &models, out, job, progress)?,
            None,
        )
    };
    drop(models);
    Ok(GenerateReport {
        files,
        instances: instances.len(),
        file_objects: loaded.len(),
        manifest,
        seconds: started.elapsed().as_secs_f64(),
    })
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

const STAGING: &str = ".generating-";

/// `PARENT/.NAME.generating-PID`, fresh; staging directories of `out` left by
/// processes that no longer run are removed.
fn staging_dir(out: &Path) -> Result<PathBuf> {
    let name = out
        .file_name()
        .ok_or_else(|| Error::Invalid(format!("--out {}: not a directory name", out.display())))?
        .to_string_lossy()
        .into_owned();
    let parent = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let prefix = format!(".{name}{STAGING}");
    if let Ok(entries) = std::fs::read_dir(&parent) {
        for entry in entries.flatten() {
            let file = entry.file_name().to_string_lossy().into_owned();
            let Some(rest) = file.strip_prefix(&prefix) else {
                continue;
            };
            let pid = rest.trim_end_matches(".replaced");
            let alive = Path::new("/proc").join(pid).exists();
            if !alive && entry.path().is_dir() {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
    }
    let stage = parent.join(format!("{prefix}{}", std::process::id()));
    if stage.exists() {
        std::fs::remove_dir_all(&stage).map_err(io_error(&stage))?;
    }
    std::fs::create_dir_all(&stage).map_err(io_error(&stage))?;
    Ok(stage)
}

/// Moves the staged dataset into `out`. When `out` is absent or holds only dataset
/// files, by swapping directories (`out` is never a partial dataset); else the
/// `replaced` files go, and the new files move in one by one, the manifest last.
/// Returns the shard paths in `out`.
fn publish(stage: &Path, out: &Path, replaced: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let list = |dir: &Path| -> Result<Vec<std::ffi::OsString>> {
        let mut names: Vec<_> = std::fs::read_dir(dir)
            .map_err(io_error(dir))?
            .flatten()
            .map(|e| e.file_name())
            .collect();
        names.sort();
        Ok(names)
    };
    let names = list(stage)?;
    let manifest = std::ffi::OsString::from(generate::MANIFEST);
    let dataset_file =
        |n: &std::ffi::OsString| *n == manifest || n.to_string_lossy().ends_with(".safetensors");
    if !out.exists() {
        std::fs::rename(stage, out).map_err(io_error(out))?;
    } else if list(out)?.iter().all(dataset_file) {
        let old = stage.with_file_name(format!(
            "{}.replaced",
            stage.file_name().unwrap_or_default().to_string_lossy()
        ));
        std::fs::rename(out, &old).map_err(io_error(out))?;
        std::fs::rename(stage, out).map_err(io_error(out))?;
        std::fs::remove_dir_all(&old).map_err(io_error(&old))?;
    } else {
        for p in replaced {
            std::fs::remove_file(p).map_err(io_error(p))?;
        }
        let order = names
            .iter()
            .filter(|n| **n != manifest)
            .chain(names.iter().filter(|n| **n == manifest));
        for name in order {
            let to = out.join(name);
            std::fs::rename(stage.join(name), &to).map_err(io_error(&to))?;
        }
        std::fs::remove_dir(stage).map_err(io_error(stage))?;
    }
    Ok(names
        .into_iter()
        .filter(|n| n.to_string_lossy().ends_with(".safetensors"))
        .map(|n| out.join(n))
        .collect())
}

/// Checks the shards of all jobs in `dir` and writes `dir/dataset.json`.
pub fn merge(dir: &Path) -> Result<Manifest> {
    generate::merge(dir)
}
