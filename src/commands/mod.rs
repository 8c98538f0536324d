//! The work behind the CLI subcommands, as library calls (tested directly).

pub mod bench;
pub mod bench_network;
pub mod export;
pub mod generate;
pub mod infer;
pub mod preview;
pub mod sample;
pub mod synthetic;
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
    let mut choice = AdapterChoice::from_env();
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
