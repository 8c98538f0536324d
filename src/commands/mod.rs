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

use crate::gpu::{AdapterChoice, AdapterClass, Gpu};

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

/// The checkpoint `infer` and `eval` use without `--model`: `MECHKNOW_MODEL` if set,
/// else the shipped model, looked up from the working directory and then from the
/// source tree this binary was built from. Missing, it is an error that says how to
/// train one.
pub fn shipped_model() -> crate::Result<std::path::PathBuf> {
    if let Some(p) = std::env::var_os("MECHKNOW_MODEL") {
        return Ok(p.into());
    }
    let candidates = [
        std::path::PathBuf::from(SHIPPED_MODEL),
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_MODEL),
    ];
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| {
            crate::Error::Invalid(format!(
                "no --model given and the shipped model {SHIPPED_MODEL} is missing (looked in {} and {}); pass --model CKPT, set MECHKNOW_MODEL, or train one with the command in assets/models/README.md",
                candidates[0].display(),
                candidates[1].display()
            ))
        })
}
