//! The work behind the CLI subcommands, as library calls (tested directly).

pub mod bench;
pub mod bench_network;
pub mod chain;
pub mod crop;
pub mod export;
pub mod generate;
pub mod infer;
pub mod preview;
pub mod sample;
pub mod success;
pub mod synthetic;
pub mod upside_down;
pub mod views;

use std::path::{Path, PathBuf};

use crate::gpu::{AdapterChoice, AdapterClass, Gpu};
use crate::infer::fusion::{GraspAnchor, PlaceFit};

/// Opens the GPU the way every command does: environment defaults
/// (`MECHKNOW_ADAPTER`, `WGPU_BACKEND`, `MECHKNOW_KERNELS`), overridden by the
/// command-line flags, and prints the adapter it got.
pub fn open_gpu(
    adapter: Option<&str>,
    backend: Option<&str>,
    class: Option<AdapterClass>,
) -> crate::Result<Gpu> {
    let mut choice = AdapterChoice::from_env()?;
    if let Some(name) = adapter {
        choice.name = Some(name.to_string());
    }
    if let Some(list) = backend {
        choice.backends = Some(wgpu::Backends::from_comma_list(list));
    }
    if class.is_some() {
        choice.class = class;
    }
    let gpu = Gpu::new(&choice)?;
    eprintln!("adapter: {}", gpu.info);
    Ok(gpu)
}

/// Where the shipped model lives, relative to the repository root.
pub const SHIPPED_MODEL: &str = "assets/models/lite.safetensors";

/// Where the shipped grasp network lives (the passes on one object alone), relative to
/// the repository root.
pub const SHIPPED_GRASP_MODEL: &str = "assets/models/lite-grasp.safetensors";

/// The checkpoint `infer` and `eval` use without `--model`: `MECHKNOW_MODEL` if set,
/// else the shipped model, looked up from the working directory and then from the
/// source tree this binary was built from. Missing, it is an error that says how to
/// train one.
pub fn shipped_model() -> crate::Result<PathBuf> {
    if let Some(p) = std::env::var_os("MECHKNOW_MODEL") {
        return Ok(p.into());
    }
    shipped_file(SHIPPED_MODEL, "--model", "MECHKNOW_MODEL")
}

/// `relative` from the working directory, else from the source tree this binary was
/// built from; missing, an error naming the flag and variable that replace it.
fn shipped_file(relative: &str, flag: &str, variable: &str) -> crate::Result<PathBuf> {
    let candidates = [
        PathBuf::from(relative),
        Path::new(env!("CARGO_MANIFEST_DIR")).join(relative),
    ];
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| {
            crate::Error::Invalid(format!(
                "no {flag} given and the shipped model {relative} is missing (looked in {} and {}); pass {flag} CKPT, set {variable}, or train one with the command in assets/models/README.md",
                candidates[0].display(),
                candidates[1].display()
            ))
        })
}

/// What `--grasp-model` names: a checkpoint, or `none` (every pass on `--model`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GraspModelArg {
    Checkpoint(PathBuf),
    None,
}

impl std::str::FromStr for GraspModelArg {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Ok(if s == "none" {
            GraspModelArg::None
        } else {
            GraspModelArg::Checkpoint(s.into())
        })
    }
}

/// The networks, grasp anchor and place height a network command runs with.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Networks {
    pub model: PathBuf,
    pub grasp_model: Option<PathBuf>,
    pub grasp_anchor: GraspAnchor,
    /// `None`: the command's own default (`network`; `aligned` for contain).
    pub place_fit: Option<PlaceFit>,
}

/// Resolves `--model`, `--grasp-model` and `--grasp-anchor` the same way for every
/// command. Without `--model` the shipped pair network runs, and with it the shipped
/// grasp network, which the shipped models were measured with (`MECHKNOW_GRASP_MODEL`
/// replaces it); with `--model` the grasp passes run on that model unless
/// `--grasp-model` names one. The anchor defaults to the grasp network's (`part`: it
/// was trained to find the graspable part, not the offset) and else to the paper's
/// (`object`). The place fit is left to the command (`Networks::place_fit`).
pub fn resolve_networks(
    model: Option<PathBuf>,
    grasp_model: Option<GraspModelArg>,
    grasp_anchor: Option<GraspAnchor>,
    place_fit: Option<PlaceFit>,
) -> crate::Result<Networks> {
    let default_pair = model.is_none() && std::env::var_os("MECHKNOW_MODEL").is_none();
    let model = match model {
        Some(m) => m,
        None => shipped_model()?,
    };
    let grasp_model = match grasp_model {
        Some(GraspModelArg::Checkpoint(p)) => Some(p),
        Some(GraspModelArg::None) => None,
        None => match std::env::var_os("MECHKNOW_GRASP_MODEL") {
            Some(p) if p == "none" => None,
            Some(p) => Some(p.into()),
            None if default_pair => Some(shipped_file(
                SHIPPED_GRASP_MODEL,
                "--grasp-model",
                "MECHKNOW_GRASP_MODEL (none: every pass on --model)",
            )?),
            None => None,
        },
    };
    let grasp_anchor = grasp_anchor.unwrap_or(if grasp_model.is_some() {
        GraspAnchor::Part
    } else {
        GraspAnchor::Object
    });
    Ok(Networks {
        model,
        grasp_model,
        grasp_anchor,
        place_fit,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn networks_default_to_the_shipped_pair_with_its_grasp_network() {
        if std::env::var_os("MECHKNOW_MODEL").is_some()
            || std::env::var_os("MECHKNOW_GRASP_MODEL").is_some()
        {
            eprintln!("skipped: MECHKNOW_MODEL or MECHKNOW_GRASP_MODEL is set");
            return;
        }
        let shipped = resolve_networks(None, None, None, None).unwrap();
        assert!(shipped.model.ends_with(SHIPPED_MODEL));
        let grasp = shipped.grasp_model.as_deref().unwrap();
        assert!(grasp.ends_with(SHIPPED_GRASP_MODEL), "{}", grasp.display());
        assert_eq!(shipped.grasp_anchor, GraspAnchor::Part);
        // `none` runs every pass on the pair network, anchored by the paper's rule.
        let alone = resolve_networks(None, Some("none".parse().unwrap()), None, None).unwrap();
        assert_eq!(alone.grasp_model, None);
        assert_eq!(alone.grasp_anchor, GraspAnchor::Object);
        // A model of one's own does not get the shipped grasp network.
        let own = resolve_networks(Some("my.safetensors".into()), None, None, None).unwrap();
        assert_eq!(own.model, PathBuf::from("my.safetensors"));
        assert_eq!(own.grasp_model, None);
        assert_eq!(own.grasp_anchor, GraspAnchor::Object);
        // Named flags win over every default.
        let named = resolve_networks(
            Some("my.safetensors".into()),
            Some("g.safetensors".parse().unwrap()),
            Some(GraspAnchor::Object),
            Some(PlaceFit::Contact),
        )
        .unwrap();
        assert_eq!(named.grasp_model, Some(PathBuf::from("g.safetensors")));
        assert_eq!(named.grasp_anchor, GraspAnchor::Object);
        assert_eq!(named.place_fit, Some(PlaceFit::Contact));
        assert_eq!(own.place_fit, None);
    }
}
