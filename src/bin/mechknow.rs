//! The mechknow command line: point-cloud utilities and benchmarks on the GPU.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};
use mechknow::commands::{bench, generate, infer, preview, sample, views};
use mechknow::data::generate::{summary_table, Job, Progress};
use mechknow::data::shard::Split;
use mechknow::gpu::{AdapterClass, Gpu};
use mechknow::infer::input::SceneInput;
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
        /// Input PLY (ascii, binary little- or big-endian).
        input: PathBuf,
        /// Output PLY; other vertex properties of the kept points are kept.
        output: PathBuf,
        /// Output format (default: the input's).
        #[arg(long, value_enum)]
        format: Option<PlyFormat>,
    },
    /// Keep the points of a PLY or PCD cloud inside a box (e.g. an opened drawer cut
    /// out of a scan); writes nothing when no point is inside.
    Crop {
        /// Input cloud (PLY or PCD).
        #[arg(long, value_name = "FILE")]
        cloud: PathBuf,
        /// The box in the cloud's frame: centre, side lengths along its own axes
        /// (metres) and an optional yaw about the vertical through the centre
        /// (degrees, counter-clockwise seen from +z).
        #[arg(
            long = "box",
            value_name = "CX,CY,CZ,SX,SY,SZ[,YAW_DEG]",
            allow_hyphen_values = true
        )]
        crop: String,
        /// Output cloud: binary PCD for a .pcd name, else binary PLY; positions,
        /// colours and labels of the kept points.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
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
    /// Render scenes of a dataset split offscreen into a contact sheet PNG (points coloured by
    /// function: 0 no function grey, 1 grasp green, 2 pour blue, 3 pound red, 4 support orange;
    /// activated object outlined; state poses as x red / y green / z blue axis markers).
    Preview {
        /// Dataset directory (the shards written by `mechknow generate`).
        data: PathBuf,
        /// Output PNG (written atomically).
        #[arg(long, value_name = "FILE.png")]
        out: PathBuf,
        /// Number of scenes (evenly spaced over the split unless --seed is given).
        #[arg(long, default_value_t = 16)]
        count: usize,
        /// Split to draw from.
        #[arg(long, value_enum, default_value_t = SplitArg::Train)]
        split: SplitArg,
        /// Pick a seeded random sample instead of evenly spaced scenes.
        #[arg(long)]
        seed: Option<u64>,
        /// Tile side in pixels.
        #[arg(long, default_value_t = 256)]
        tile: u32,
    },
    /// Evaluate checkpoints on a dataset split: function accuracy per class (the paper's
    /// Table I layout) and state-position MAE in cm per task (Table II layout; give an
    /// offset-trained and an original-trained model to compare them).
    Eval {
        /// Checkpoint written by gpu-train (repeatable; default: the shipped model,
        /// assets/models/lite.safetensors, or MECHKNOW_MODEL).
        #[arg(long = "model", value_name = "CKPT")]
        models: Vec<PathBuf>,
        /// Dataset directory (the shards written by `mechknow generate`).
        #[arg(long, value_name = "DIR")]
        data: PathBuf,
        /// Split to evaluate.
        #[arg(long, value_enum, default_value_t = SplitArg::Val)]
        split: SplitArg,
        /// Turn every scene by this many degrees about the vertical axis through its
        /// centre first (points, states and offsets together).
        #[arg(
            long,
            value_name = "DEG",
            default_value_t = 0.0,
            allow_hyphen_values = true
        )]
        rotate_deg: f32,
        /// Print JSON instead of markdown tables.
        #[arg(long)]
        json: bool,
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
    /// Write the objects of one dataset scene as PLY clouds in the HSR head camera frame
    /// (neutral head pose), plus a JSON file with its true function and states: input for
    /// `mechknow infer --cloud ...`.
    ExportScene {
        /// Dataset directory (the shards written by `mechknow generate`).
        data: PathBuf,
        /// Split to take the scene from.
        #[arg(long, value_enum, default_value_t = SplitArg::Val)]
        split: SplitArg,
        /// Scene index within the split.
        #[arg(long, default_value_t = 0)]
        index: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a trained model on a segmented scene: every ordered object pair and each object
    /// alone, the feasible pairs (pour, pound or support) each with its grasp pose from a
    /// second pass and its hand_palm_link path, one of them carried out (--choose), as
    /// JSON (schema in docs/inference.md).
    Infer {
        #[command(flatten)]
        networks: NetworkArgs,
        #[command(flatten)]
        scene: SceneArgs,
        /// Head camera pose in base_footprint, x,y,z,qx,qy,qz,qw (default: HSR neutral head).
        #[arg(long, value_name = "POSE", allow_hyphen_values = true)]
        camera_pose: Option<String>,
        /// Write the JSON here (atomically) instead of stdout.
        #[arg(long, value_name = "FILE.json")]
        out: Option<PathBuf>,
        /// Also render the scene: function points coloured, states as axes, the path drawn.
        #[arg(long, value_name = "FILE.png")]
        png: Option<PathBuf>,
        /// Which feasible pair to carry out: best = the most points of its function class
        /// (ties: candidate order); random = any feasible pair, uniformly (the paper's
        /// choice among several), drawn from --seed.
        #[arg(long, value_enum, default_value_t = ChooseArg::Best)]
        choose: ChooseArg,
        /// Seed of --choose random (the same seed, the same pick; unused by best).
        #[arg(long, value_name = "S", default_value_t = 0)]
        seed: u64,
    },
    /// A task's whole sequence on the robot (docs/inference.md): `chain contain` grasps
    /// the closed drawer's handle, pulls it open, crops the open drawer's new cloud,
    /// puts the case in and pushes the drawer closed, as one JSON and a PNG.
    Chain {
        #[command(subcommand)]
        task: ChainTask,
    },
    /// The upside-down test case (the paper's Fig. 8): scenes of a bottle and two
    /// containers (two cups, or a cup and a bowl), one of them upside down, from the
    /// held-out test instances of --config, each written as an instance cloud and
    /// inferred as `infer --instance-cloud` does. Prints per scene which pair got which
    /// function, and the success count (success: pour between upright objects, and no
    /// pair with the inverted container fused as pour).
    UpsideDown {
        /// Checkpoint (default: the shipped model, assets/models/lite.safetensors, or
        /// MECHKNOW_MODEL).
        #[arg(long, value_name = "CKPT")]
        model: Option<PathBuf>,
        /// Generation config whose test instances make the scenes (use the model's
        /// training data config).
        #[arg(
            long,
            value_name = "FILE",
            default_value = "assets/configs/data-knowledge.toml"
        )]
        config: PathBuf,
        /// Number of scenes.
        #[arg(long, default_value_t = 10)]
        scenes: usize,
        /// Scene seed (scene k is the same for any --scenes).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Keep the instance clouds (scene<k>.ply) in this directory.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Print the report as JSON instead of lines.
        #[arg(long)]
        json: bool,
    },
    /// Task success checked by physics on test scenes (the paper's Table III): each trial
    /// plans a scene (the network as `infer` runs it, or the ground-truth states) and
    /// executes it with rapier on the scene's meshes; a table per task, or JSON.
    Success {
        /// The networks of --method network.
        #[command(flatten)]
        networks: NetworkArgs,
        /// Dataset directory (shards written by this version of `mechknow generate`).
        #[arg(long, value_name = "DIR")]
        data: PathBuf,
        /// Split to draw scenes from.
        #[arg(long, value_enum, default_value_t = SplitArg::Test)]
        split: SplitArg,
        /// Trials per task.
        #[arg(long, default_value_t = 30)]
        trials: usize,
        /// pour, pound, place, grasp, all (those four) or contain (the drawer-and-case
        /// chain of Sec. IV-E, on data with contain scenes), or a comma list (e.g.
        /// pound,place: each task draws the same scenes as alone).
        #[arg(long, default_value = "all")]
        task: String,
        /// network, truth (the scene's ground-truth states) or icp (the paper's ICP
        /// estimation baseline); a comma list (e.g. network,icp) runs each on the same
        /// scenes and prints them side by side.
        #[arg(long, default_value = "network")]
        method: String,
        /// ICP baseline: training scenes per pair type to register against (a
        /// deterministic draw by --seed).
        #[arg(long, value_name = "N", default_value_t = mechknow::commands::success::DEFAULT_ICP_SAMPLES)]
        icp_samples: usize,
        /// Also render a sheet (the paper's Fig. 7): one row per task (its first drawn
        /// scene), one column per method, states as axes and the hand path drawn.
        #[arg(long, value_name = "FILE.png")]
        figure: Option<PathBuf>,
        /// Also render the executed trials: one row per recorded trial (the first
        /// --strip-trials of each task and method; pour, pound and place), its start,
        /// the middle of its path and its end as simulated.
        #[arg(long, value_name = "FILE.png")]
        strip: Option<PathBuf>,
        /// Trials per task and method that --strip shows.
        #[arg(long, value_name = "N", default_value_t = 2)]
        strip_trials: usize,
        /// Contain: where the chain takes the drawer's handle (as `chain contain
        /// --handle-fit`). Default: relief.
        #[arg(long, value_name = "FIT")]
        handle_fit: Option<mechknow::infer::chain::HandleFit>,
        /// Seed of the scene draw.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print JSON instead of the markdown table.
        #[arg(long)]
        json: bool,
    },
    /// List the adapters wgpu can see, best first.
    Adapters,
    /// Generate the training data (object-pair scenes with labels and states) as safetensors shards.
    ///
    /// A single run generates everything and writes DIR/dataset.json. With --shard K/N
    /// it writes only job K's shards (K counts from 0), so N jobs can run anywhere; then
    /// `mechknow generate --merge DIR` checks that all shards are there and writes the manifest.
    Generate {
        /// Dataset config (TOML), e.g. assets/configs/data-paper.toml or data-small.toml.
        #[arg(long, value_name = "FILE", required_unless_present = "merge")]
        config: Option<PathBuf>,
        /// Output directory for the shards.
        #[arg(long, value_name = "DIR", required_unless_present = "merge")]
        out: Option<PathBuf>,
        /// Run job K of N (0 <= K < N).
        #[arg(long, value_name = "K/N", conflicts_with = "merge")]
        shard: Option<String>,
        /// Only merge: validate the shards in DIR and write DIR/dataset.json.
        #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "out"])]
        merge: Option<PathBuf>,
        /// Replace another dataset in --out: delete its shards and dataset.json first
        /// (without it, such a directory is refused). Not with --shard, where it would
        /// delete the other jobs' shards.
        #[arg(long, conflicts_with_all = ["merge", "shard"])]
        force: bool,
    },
}

/// The networks `infer` and `success` plan with (`commands::resolve_networks`).
#[derive(Args)]
struct NetworkArgs {
    /// Checkpoint written by gpu-train (default: the shipped model,
    /// assets/models/lite.safetensors, or MECHKNOW_MODEL).
    #[arg(long, value_name = "CKPT")]
    model: Option<PathBuf>,
    /// A second checkpoint for every pass on one object alone (the grasp passes),
    /// e.g. a network trained on single objects (assets/configs/lite-grasp.toml), or
    /// none. Default: with the shipped model, the shipped grasp network
    /// (assets/models/lite-grasp.safetensors, or MECHKNOW_GRASP_MODEL); with
    /// --model, that model runs them too.
    #[arg(long, value_name = "CKPT|none")]
    grasp_model: Option<mechknow::commands::GraspModelArg>,
    /// Grasp states: object = the offset plus the centroid of all the object's
    /// points (the paper's rule); part = the centroid of its points labelled grasp;
    /// peak = the centroid of their densest 2 cm ball.
    /// Default: part with a grasp network, else object.
    #[arg(long, value_name = "ANCHOR")]
    grasp_anchor: Option<mechknow::infer::GraspAnchor>,
    /// Where place and contain put the object down: network = the regressed states
    /// (the paper's rule); contact = upright, and at a height from the clouds, the
    /// object's lowest point 1 cm above the densest 1 cm slab of the plate's or
    /// drawer's labelled points; aligned = contact, turned first so an elongated
    /// object lies along an elongated receptacle. Default: network (for contain:
    /// aligned, as chain contain).
    #[arg(long, value_name = "FIT")]
    place_fit: Option<mechknow::infer::PlaceFit>,
}

impl NetworkArgs {
    fn resolve(self) -> mechknow::Result<mechknow::commands::Networks> {
        mechknow::commands::resolve_networks(
            self.model,
            self.grasp_model,
            self.grasp_anchor,
            self.place_fit,
        )
    }
}

/// Scene input of `infer`: exactly one of clouds, an instance cloud, or depth + masks.
#[derive(Args)]
#[group(required = true, multiple = true)]
struct SceneArgs {
    /// One PLY/PCD per segmented object, camera frame (repeatable).
    #[arg(long = "cloud", value_name = "FILE", conflicts_with_all = ["instance_cloud", "depth"])]
    clouds: Vec<PathBuf>,
    /// One cloud with an integer label/instance/part/class property (ids > 0 = objects).
    #[arg(long, value_name = "FILE", conflicts_with = "depth")]
    instance_cloud: Option<PathBuf>,
    /// 16-bit depth PNG in millimetres (with --mask).
    #[arg(long, value_name = "D.png", requires = "masks")]
    depth: Option<PathBuf>,
    /// One mask PNG per object (nonzero = object), same size as the depth (repeatable).
    #[arg(long = "mask", value_name = "M.png", requires = "depth")]
    masks: Vec<PathBuf>,
    /// Pinhole intrinsics fx,fy,cx,cy in pixels (default: HSR head camera, 640x480).
    #[arg(long, value_name = "FX,FY,CX,CY", requires = "depth")]
    intrinsics: Option<String>,
}

impl SceneArgs {
    fn into_input(self) -> mechknow::Result<SceneInput> {
        Ok(if let Some(depth) = self.depth {
            SceneInput::Rgbd {
                depth,
                masks: self.masks,
                intrinsics: self.intrinsics.as_deref().map(str::parse).transpose()?,
            }
        } else if let Some(path) = self.instance_cloud {
            SceneInput::InstanceCloud(path)
        } else {
            SceneInput::Clouds(self.clouds)
        })
    }
}

impl From<SplitArg> for Split {
    fn from(s: SplitArg) -> Split {
        match s {
            SplitArg::Train => Split::Train,
            SplitArg::Val => Split::Val,
            SplitArg::Test => Split::Test,
        }
    }
}

#[derive(Subcommand)]
enum ChainTask {
    /// The paper's Sec. IV-E: grasp the drawer, open it, crop it, contain the case, close it.
    Contain {
        /// Checkpoint with a `contain` class (fine-tuned on the contain data).
        #[arg(long, value_name = "CKPT")]
        model: PathBuf,
        /// A grasp network for the passes on one object (the closed drawer's handle,
        /// the case), e.g. the shipped one fine-tuned on the contain data's grasps
        /// (assets/configs/data-contain-grasp.toml), or none (default: --model runs
        /// them; MECHKNOW_GRASP_MODEL).
        #[arg(long, value_name = "CKPT|none")]
        grasp_model: Option<mechknow::commands::GraspModelArg>,
        /// Grasp states: object (the offset plus the object's centroid), peak (the
        /// centroid of the densest 2 cm ball of its points labelled grasp) or part (the
        /// centroid of its points labelled grasp). Default: part with a grasp network,
        /// else object.
        #[arg(long, value_name = "ANCHOR")]
        grasp_anchor: Option<mechknow::infer::GraspAnchor>,
        /// Where the case is put down: network = the regressed states (the paper's
        /// rule); contact = upright, and at a height from the clouds, the case's
        /// lowest point 1 cm above the densest 1 cm slab of the drawer's points
        /// labelled contain; aligned = contact, turned first so the case lies along
        /// the interior. Default: aligned.
        #[arg(long, value_name = "FIT")]
        place_fit: Option<mechknow::infer::PlaceFit>,
        /// The closed drawer's cloud (PLY/PCD, camera frame).
        #[arg(long, value_name = "FILE")]
        drawer: PathBuf,
        /// The case's cloud (PLY/PCD, camera frame).
        #[arg(long, value_name = "FILE")]
        case: PathBuf,
        /// The drawer's cloud after opening (PLY/PCD, camera frame), cropped to the
        /// exposed drawer; required.
        #[arg(long, value_name = "FILE")]
        open_drawer: Option<PathBuf>,
        /// How far the handle is pulled out, metres (above 0, at most 1).
        #[arg(long, value_name = "M", default_value_t = mechknow::commands::chain::DEFAULT_OPEN_DISTANCE_M, allow_hyphen_values = true)]
        open_distance: f32,
        /// The drawer's outward axis x,y,z in base_footprint (default: estimated from
        /// the closed cloud and the handle).
        #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
        pull_direction: Option<String>,
        /// Where the hand takes the handle: network = the grasp network's grasp;
        /// relief = that grasp moved to the centroid of the bar, knob or pocket that
        /// stands out of or lies in the drawer's front next to it. Default: relief.
        #[arg(long, value_name = "FIT")]
        handle_fit: Option<mechknow::infer::chain::HandleFit>,
        /// Head camera pose in base_footprint, x,y,z,qx,qy,qz,qw (default: HSR neutral head).
        #[arg(long, value_name = "POSE", allow_hyphen_values = true)]
        camera_pose: Option<String>,
        /// Output directory (chain.json, chain.png).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
    },
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum ChooseArg {
    Best,
    Random,
}

#[derive(Clone, Copy, ValueEnum)]
enum SplitArg {
    Train,
    Val,
    Test,
}

#[derive(Clone, Copy, ValueEnum)]
enum PlyFormat {
    Ascii,
    Binary,
}

fn open_gpu(args: &GpuArgs) -> mechknow::Result<Gpu> {
    let class = args.kernels.map(|k| match k {
        KernelClass::Software => AdapterClass::Software,
        KernelClass::Hardware => AdapterClass::Hardware,
    });
    mechknow::commands::open_gpu(args.adapter.as_deref(), args.backend.as_deref(), class)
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
        Command::Crop { cloud, crop, out } => {
            let b = mechknow::io::crop::CropBox::parse(&crop)?;
            let report = mechknow::commands::crop::crop_file(&cloud, &out, &b)?;
            eprintln!(
                "kept {} of {} points -> {}",
                report.kept,
                report.input_points,
                out.display()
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
            mechknow::limits::check("--batch", batch, mechknow::limits::BATCH)?;
            mechknow::limits::check("--points", points, mechknow::limits::POINTS_PER_SCENE)?;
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
                print_json(&report)?;
            } else {
                print!("{}", bench::to_markdown(&report));
            }
        }
        Command::Preview {
            data,
            out,
            count,
            split,
            seed,
            tile,
        } => {
            let split = Split::from(split);
            let gpu = open_gpu(&cli.gpu)?;
            let options = preview::PreviewOptions {
                count,
                seed,
                tile,
                columns: None,
            };
            let report = preview::preview(&gpu, &data, split, &out, &options)?;
            eprintln!(
                "rendered {} {} scenes -> {} ({} x {} px)",
                report.scenes.len(),
                split.name(),
                report.output.display(),
                report.width,
                report.height
            );
        }
        Command::Eval {
            mut models,
            data,
            split,
            rotate_deg,
            json,
        } => {
            if models.is_empty() {
                models.push(mechknow::commands::shipped_model()?);
            }
            let gpu = open_gpu(&cli.gpu)?;
            let options = mechknow::train::eval::EvalOptions {
                split: split.into(),
                rotate_deg,
            };
            let report = mechknow::train::eval::run(&gpu, &models, &data, &options)?;
            if json {
                print_json(&report)?;
            } else {
                print!("{}", mechknow::train::eval::markdown(&report));
            }
        }
        Command::Generate {
            config,
            out,
            shard,
            merge,
            force,
        } => {
            let manifest = if let Some(dir) = merge {
                generate::merge(&dir)?
            } else {
                let (Some(config), Some(out)) = (config, out) else {
                    return Err(mechknow::Error::Invalid(
                        "generate needs --config FILE and --out DIR (or --merge DIR)".into(),
                    ));
                };
                let job = shard.as_deref().map_or(Ok(Job::SINGLE), Job::parse)?;
                // Cheap checks first: a bad --out or config stops before the GPU opens.
                mechknow::data::config::GenerateConfig::load(&config)?;
                mechknow::data::generate::check_out_dir(&out)?;
                let gpu = open_gpu(&cli.gpu)?;
                let report =
                    generate::generate(&gpu, &config, &out, job, force, &Progress::stderr())?;
                eprintln!(
                    "job {}/{}: {} instances, {} shards -> {} in {:.1} s",
                    job.index,
                    job.count,
                    report.instances,
                    report.files.len(),
                    out.display(),
                    report.seconds
                );
                match report.manifest {
                    Some(m) => m,
                    None => {
                        eprintln!(
                            "when all {} jobs are done: mechknow generate --merge {}",
                            job.count,
                            out.display()
                        );
                        return Ok(());
                    }
                }
            };
            print!("{}", summary_table(&manifest));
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
            use mechknow::limits::{self, check};
            check("--points", points, limits::SURFACE_POINTS)?;
            check("--views", count, limits::VIEWS)?;
            mechknow::io::atomic::check_output_dir(&out)?;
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
        Command::ExportScene {
            data,
            split,
            index,
            out,
        } => {
            let camera = mechknow::infer::neutral_camera_pose();
            let e = mechknow::commands::export::export_from_dataset(
                &data,
                split.into(),
                index,
                &camera,
                &out,
            )?;
            eprintln!(
                "scene {} of {} ({}, {}):",
                e.index,
                e.split.name(),
                e.instances,
                e.function
            );
            for c in &e.clouds {
                println!("{}", c.display());
            }
        }
        Command::Chain {
            task:
                ChainTask::Contain {
                    model,
                    grasp_model,
                    grasp_anchor,
                    place_fit,
                    drawer,
                    case,
                    open_drawer,
                    open_distance,
                    pull_direction,
                    handle_fit,
                    camera_pose,
                    out,
                },
        } => {
            use mechknow::commands::chain;
            let request = chain::ChainRequest {
                networks: mechknow::commands::resolve_networks(
                    Some(model),
                    grasp_model,
                    grasp_anchor,
                    place_fit,
                )?,
                drawer,
                case,
                open_drawer,
                open_distance_m: open_distance,
                pull_direction: pull_direction
                    .as_deref()
                    .map(chain::parse_direction)
                    .transpose()?,
                handle_fit: handle_fit.unwrap_or_default(),
                camera_in_base: camera_pose
                    .as_deref()
                    .map(infer::parse_camera_pose)
                    .transpose()?,
                out,
            };
            // Inputs and the model's classes are checked before the GPU is opened.
            let prepared = chain::prepare(&request)?;
            let gpu = open_gpu(&cli.gpu)?;
            let r = chain::run(&gpu, &prepared)?;
            eprintln!(
                "contain chain: pull {:?} ({}) by {} m, crop kept {} of {} points, case moved by '{}' in {} path poses -> {}",
                r.pull_axis.direction,
                r.pull_axis.source,
                r.open_distance_m,
                r.crop.kept_points,
                r.crop.input_points,
                r.contain.plan.class_name(),
                r.contain.plan.base.dense_path.len(),
                request.out.display()
            );
        }
        Command::Infer {
            networks,
            scene,
            camera_pose,
            out,
            png,
            choose,
            seed,
        } => {
            let networks = networks.resolve()?;
            let request = infer::InferRequest {
                model: networks.model,
                grasp_model: networks.grasp_model,
                input: scene.into_input()?,
                camera_in_base: camera_pose
                    .as_deref()
                    .map(infer::parse_camera_pose)
                    .transpose()?,
                out,
                png,
                choice: match choose {
                    ChooseArg::Best => mechknow::infer::run::Choice::Best,
                    ChooseArg::Random => mechknow::infer::run::Choice::Random { seed },
                },
                grasp_anchor: networks.grasp_anchor,
                place_fit: networks.place_fit.unwrap_or_default(),
            };
            let gpu = open_gpu(&cli.gpu)?;
            let (result, json) = infer::infer(&gpu, &request)?;
            if request.out.is_none() {
                println!("{json}");
            }
            eprintln!(
                "function: {}{} ({} candidates, {} path poses){}{}",
                result.plan.class_name(),
                result
                    .moving
                    .as_ref()
                    .map(|m| format!(", moving '{}'", m.name))
                    .unwrap_or_default(),
                result.candidates.len(),
                result.plan.base.dense_path.len(),
                request
                    .out
                    .as_ref()
                    .map(|p| format!(" -> {}", p.display()))
                    .unwrap_or_default(),
                request
                    .png
                    .as_ref()
                    .map(|p| format!(", {}", p.display()))
                    .unwrap_or_default(),
            );
        }
        Command::UpsideDown {
            model,
            config,
            scenes,
            seed,
            out,
            json,
        } => {
            let model = match model {
                Some(m) => m,
                None => mechknow::commands::shipped_model()?,
            };
            let request = mechknow::commands::upside_down::CaseRequest {
                model,
                config,
                scenes,
                seed,
                out,
            };
            let gpu = open_gpu(&cli.gpu)?;
            let report =
                mechknow::commands::upside_down::run_case(&gpu, &request, &Progress::stderr())?;
            if json {
                let text = serde_json::to_string_pretty(&report).map_err(|e| {
                    mechknow::Error::Invalid(format!("upside-down report to JSON: {e}"))
                })?;
                println!("{text}");
            } else {
                for scene in &report.scenes {
                    println!("{}", scene.line());
                }
                println!("success: {} of {}", report.successes, report.scenes.len());
            }
        }
        Command::Success {
            networks,
            data,
            split,
            trials,
            task,
            method,
            icp_samples,
            figure,
            strip,
            strip_trials,
            handle_fit,
            seed,
            json,
        } => {
            let methods = mechknow::commands::success::parse_methods(&method)?;
            let network = methods.contains(&mechknow::sim::Method::Network);
            // The shipped models are looked up only where a network plans.
            let (model, grasp_model, grasp_anchor, place_fit) = if network {
                let n = networks.resolve()?;
                (Some(n.model), n.grasp_model, n.grasp_anchor, n.place_fit)
            } else {
                // Truth and ICP plan no grasp or place by a network.
                (
                    networks.model,
                    None,
                    networks.grasp_anchor.unwrap_or_default(),
                    networks.place_fit,
                )
            };
            let options = mechknow::sim::SuccessOptions {
                split: split.into(),
                tasks: mechknow::sim::Task::parse_list(&task)?,
                trials,
                method: methods[0],
                seed,
                goal_shift_m: None,
                strip_trials: if strip.is_some() { strip_trials } else { 0 },
                grasp_anchor,
                place_fit,
                handle_fit: handle_fit.unwrap_or_default(),
            };
            options.validate()?;
            if let Some(path) = &strip {
                if strip_trials == 0 {
                    return Err(mechknow::Error::Invalid(
                        "--strip-trials must be at least 1 when --strip is given".into(),
                    ));
                }
                mechknow::io::atomic::check_output_file(path)?;
            }
            if icp_samples == 0 {
                return Err(mechknow::Error::Invalid(
                    "--icp-samples must be at least 1 (training samples per pair type)".into(),
                ));
            }
            if let Some(path) = &figure {
                mechknow::io::atomic::check_output_file(path)?;
            }
            let gpu = if network || figure.is_some() {
                Some(open_gpu(&cli.gpu)?)
            } else {
                None
            };
            let request = mechknow::commands::success::SuccessRequest {
                model,
                grasp_model,
                data,
                options,
                icp_samples,
            };
            let mut progress = |r: &mechknow::sim::TrialRecord| {
                eprintln!(
                    "{} scene {} ({}): {}",
                    r.task.name(),
                    r.scene,
                    r.instances,
                    match (&r.cause, &r.detail) {
                        (Some(c), Some(d)) => format!("failed: {c}: {d}"),
                        _ => "success".to_string(),
                    }
                );
            };
            let comparison = mechknow::commands::success::compare(
                gpu.as_ref(),
                &request,
                &methods,
                &mut progress,
            )?;
            if let [report] = comparison.reports.as_slice() {
                if json {
                    print_json(&report.to_json())?;
                } else {
                    print!("{}", report.markdown());
                }
            } else if json {
                print_json(&comparison.to_json())?;
            } else {
                print!("{}", comparison.markdown());
            }
            if let (Some(path), Some(gpu)) = (&figure, gpu.as_ref()) {
                let image = mechknow::commands::success::figure(gpu, &request, &methods)?;
                let names: Vec<&str> = methods.iter().map(|m| m.name()).collect();
                mechknow::render::save_png_with_text(
                    &image,
                    path,
                    &[("columns", names.join(", "))],
                )?;
                eprintln!(
                    "figure -> {} (columns: {})",
                    path.display(),
                    names.join(", ")
                );
            }
            if let Some(path) = &strip {
                let (image, rows) = mechknow::commands::success::strip(gpu.as_ref(), &comparison)?;
                mechknow::render::save_png_with_text(&image, path, &[("rows", rows.join("; "))])?;
                eprintln!("strip -> {} ({} trials)", path.display(), rows.len());
            }
            for report in &comparison.reports {
                let n = report.records.len().max(1) as f64;
                eprintln!(
                    "{}: planning {:.1} s ({:.2} s per trial), simulation {:.1} s",
                    report.method.name(),
                    report.inference_s,
                    report.inference_s / n,
                    report.simulation_s
                );
            }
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

fn print_json(value: &impl serde::Serialize) -> mechknow::Result<()> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| mechknow::Error::Invalid(format!("JSON output: {e}")))?;
    println!("{text}");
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
