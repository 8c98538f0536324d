//! Headless training binary. Training itself is the subject of the training
//! issue; until it lands this binary opens the GPU, reports the adapter and
//! says plainly that it cannot train yet.

use std::process::ExitCode;

use clap::Parser;
use mechknow::gpu::{AdapterChoice, Gpu};

#[derive(Parser)]
#[command(
    name = "gpu-train",
    version,
    about = "Train the two-branch PointNet++ on the GPU (not implemented yet)"
)]
struct Cli {
    /// Use the adapter whose name contains this text. Also MECHKNOW_ADAPTER.
    #[arg(long, value_name = "NAME")]
    adapter: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let mut choice = AdapterChoice::from_env();
    if cli.adapter.is_some() {
        choice.name = cli.adapter;
    }
    match Gpu::new(&choice) {
        Ok(gpu) => eprintln!("adapter: {}", gpu.info),
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    }
    eprintln!("gpu-train: training is not implemented yet; the network and trainer come with the training issue");
    ExitCode::from(2)
}
