//! The mechknow command line: point-cloud utilities and benchmarks on the GPU.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
use mechknow::commands::{bench, sample, views};
use mechknow::gpu::{AdapterChoice, AdapterClass, Gpu};
use mechknow::io::ply::Format;

#[derive(Parser)]
#[command(
    name = "mechknow",
    version,
    about = "Mechanical knowledge from 3D point clouds: PointNet++ on the GPU (wgpu)"
)]
struct Cli {
    #[command(flatten)]
    gpu: GpuArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Args)]
struct GpuArgs {
    /// Use the adapter whose name contains this text (default: hardware first, then software). Also MECHKNOW_ADAPTER.
    #[arg(long, global = true, value_name = "NAME")]
    adapter: Option<String>,
    /// Restrict to these wgpu backends, comma separated (vulkan, gl, metal, dx12). Also WGPU_BACKEND.
    #[arg(long, global = true, value_name = "LIST")]
    backend: Option<String>,
    /// Force the kernel variants of an adapter class instead of deriving it from the device type.
    #[arg(long, global = true, value_enum)]
    kernels: Option<KernelClass>,
}

#[derive(Clone, Copy, ValueEnum)]
enum KernelClass {
    Software,
    Hardware,
}

#[derive(Subcommand)]
enum Command {
    /// Downsample a PLY point cloud with GPU farthest point sampling (index 0 is the first pick).
    Sample {
        /// Number of points to keep.
        #[arg(long = "fps", value_name = "N")]
        fps: usize,
        /// Input PLY (ascii or binary little-endian).
        input: PathBuf,
        /// Output PLY; other vertex properties of the kept points are kept.
        output: PathBuf,
        /// Output format (default: the input's).
        #[arg(long, value_enum)]
        format: Option<PlyFormat>,
    },
    /// Measure kernel throughput at the paper network's shapes on the adapter in use.
    Bench {
        /// Print JSON instead of a markdown table.
        #[arg(long)]
        json: bool,
        /// Clouds per batch.
        #[arg(long, default_value_t = 32)]
        batch: usize,
        /// Points per cloud.
        #[arg(long, default_value_t = 2400)]
        points: usize,
        /// Timed runs per case (after one warm-up run).
        #[arg(long, default_value_t = 5)]
        iterations: usize,
        /// Only cases whose kernel name contains this text.
        #[arg(long)]
        filter: Option<String>,
        /// Also time the kernel variants meant for the other adapter class.
        #[arg(long)]
        all_variants: bool,
    },
    /// Partial views of a mesh from seeded virtual cameras: PLY clouds (x, y, z, part)
    /// plus JSON sidecars with the camera pose (camera -> mesh, OpenCV) and intrinsics.
    Views {
        /// Mesh file (OBJ, STL, OFF or PLY).
        mesh: PathBuf,
        /// Object category (bottle, bowl, cup, plate, hammer, food): selects the part rules.
        #[arg(long)]
        category: String,
        /// Number of views.
        #[arg(long, default_value_t = 10)]
        views: usize,
        /// Points sampled uniformly on the surface before the visibility test.
        #[arg(long, default_value_t = 100_000)]
        points: usize,
        /// File units -> metres.
        #[arg(long, default_value_t = 1.0)]
        scale: f32,
        /// Seed of the surface sampling and the cameras.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output directory (created if missing).
        #[arg(long)]
        out: PathBuf,
    },
    /// List the adapters wgpu can see, best first.
    Adapters,
}

#[derive(Clone, Copy, ValueEnum)]
enum PlyFormat {
    Ascii,
    Binary,
}

fn open_gpu(args: &GpuArgs) -> mechknow::Result<Gpu> {
    let mut choice = AdapterChoice::from_env();
    if args.adapter.is_some() {
        choice.name = args.adapter.clone();
    }
    if let Some(list) = &args.backend {
        choice.backends = Some(wgpu::Backends::from_comma_list(list));
    }
    if let Some(k) = args.kernels {
        choice.class = Some(match k {
            KernelClass::Software => AdapterClass::Software,
            KernelClass::Hardware => AdapterClass::Hardware,
        });
    }
    let gpu = Gpu::new(&choice)?;
    eprintln!("adapter: {}", gpu.info);
    Ok(gpu)
}

fn run(cli: Cli) -> mechknow::Result<()> {
    match cli.command {
        Command::Sample {
            fps,
            input,
            output,
            format,
        } => {
            let gpu = open_gpu(&cli.gpu)?;
            let format = format.map(|f| match f {
                PlyFormat::Ascii => Format::Ascii,
                PlyFormat::Binary => Format::BinaryLittleEndian,
            });
            let report = sample::sample_file(&gpu, &input, &output, fps, format)?;
            eprintln!(
                "kept {} of {} points -> {} ({:?}) in {:.3} s",
                report.kept,
                report.input_points,
                output.display(),
                report.format,
                report.seconds
            );
        }
        Command::Bench {
            json,
            batch,
            points,
            iterations,
            filter,
            all_variants,
        } => {
            if batch == 0 || points < 512 {
                return Err(mechknow::Error::Invalid(format!(
                    "bench needs --batch >= 1 and --points >= 512 (the SA1 sample size), got {batch} and {points}"
                )));
            }
            let gpu = open_gpu(&cli.gpu)?;
            let options = bench::BenchOptions {
                batch,
                points,
                iterations,
                filter,
                all_variants,
            };
            let report = bench::run(&gpu, &options)?;
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&report)
                        .map_err(|e| mechknow::Error::Invalid(e.to_string()))?
                );
            } else {
                print!("{}", bench::to_markdown(&report));
            }
        }
        Command::Views {
            mesh,
            category,
            views: count,
            points,
            scale,
            seed,
            out,
        } => {
            let category: mechknow::data::Category = category.parse()?;
            let gpu = open_gpu(&cli.gpu)?;
            let started = std::time::Instant::now();
            let loaded = mechknow::data::import::load_mesh(&mesh, category, scale)?;
            let cloud = mechknow::data::surface::sample_surface(&loaded, points, seed)?;
            let config = mechknow::data::views::ViewConfig {
                views: count,
                ..Default::default()
            };
            let written = views::write_views(&gpu, &loaded, &cloud, &config, seed, &out)?;
            eprintln!(
                "wrote {} views of '{}' ({} triangles, {} sampled points) to {} in {:.2} s",
                written.len() / 2,
                loaded.name,
                loaded.triangles.len(),
                cloud.len(),
                out.display(),
                started.elapsed().as_secs_f64()
            );
        }
        Command::Adapters => {
            let backends = cli
                .gpu
                .backend
                .as_deref()
                .map(wgpu::Backends::from_comma_list);
            let list = Gpu::list_adapters(backends);
            if list.is_empty() {
                println!("no adapters found");
            }
            for (i, a) in list.iter().enumerate() {
                println!("{i}: {a}");
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
