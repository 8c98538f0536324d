//! `mechknow bench`: kernel throughput at the paper network's shapes on the
//! adapter in use. Each case is recorded on a fresh stream, submitted and
//! waited for; the median wall time over `iterations` runs is reported
//! (after one warm-up run that also compiles the pipelines).

use std::time::Instant;

use serde::Serialize;

pub use super::synthetic::synthetic_scene;
use crate::error::Result;
use crate::gpu::{ceiling, DType, Gpu, GpuInfo, Stream};
use crate::nn::elementwise::relu_mask;
use crate::ops::grouped_linear::{self, GroupedLinearVariant};
use crate::ops::{ball_query, fps, group, interpolate, inverse_index, mlp, pool, pooled_linear};

#[derive(Debug, Clone, Serialize)]
pub struct BenchCase {
    pub kernel: String,
    pub shape: String,
    pub variant: String,
    pub median_ms: f64,
    pub min_ms: f64,
    /// For arithmetic kernels: useful FLOP per run / median time.
    pub gflops: Option<f64>,
    /// For whole-network cases (training step, inference): samples per second.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples_per_s: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub adapter: GpuInfo,
    pub batch: usize,
    pub points: usize,
    pub iterations: usize,
    pub cases: Vec<BenchCase>,
    /// Whole paper network's shared-MLP layers, forward: total FLOP / total median time.
    pub mlp_forward_gflops: f64,
    pub mlp_backward_gflops: f64,
    /// The same forward as the network runs it: the last layers of SA1 and
    /// SA2 by the fused layer + max-pool kernel where that is the default
    /// (same FLOP, the pool comes free); 0 when not measured.
    pub mlp_forward_network_gflops: f64,
    /// The adapter's multiply-add ceiling (`gpu::ceiling`) before and after
    /// the cases: the load of the machine in those minutes, in GFLOP/s.
    pub fma_ceiling_gflops: [f64; 2],
}

pub struct BenchOptions {
    pub batch: usize,
    pub points: usize,
    pub iterations: usize,
    /// Case-name substring filter.
    pub filter: Option<String>,
    /// Also time the non-default kernel variants (slow on the wrong adapter class).
    pub all_variants: bool,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            batch: 32,
            points: 2400,
            iterations: 5,
            filter: None,
            all_variants: false,
        }
    }
}

/// The shared-MLP layers of the paper network: (name, C_in, C_out, points per sample).
pub fn paper_mlp_layers() -> Vec<(&'static str, usize, usize, usize)> {
    vec![
        ("sa1.0", 4, 32, 512 * 32),
        ("sa1.1", 32, 32, 512 * 32),
        ("sa1.2", 32, 64, 512 * 32),
        ("sa2.0", 67, 64, 256 * 64),
        ("sa2.1", 64, 64, 256 * 64),
        ("sa2.2", 64, 128, 256 * 64),
        ("sa3.0", 131, 128, 256),
        ("sa3.1", 128, 256, 256),
        ("sa3.2", 256, 512, 256),
        ("fp3.0", 640, 128, 256),
        ("fp3.1", 128, 128, 256),
        ("fp2.0", 192, 128, 512),
        ("fp2.1", 128, 64, 512),
        ("fp1.0", 68, 64, 2400),
        ("fp1.1", 64, 64, 2400),
        ("fp1.2", 64, 64, 2400),
        ("head.0", 64, 128, 2400),
        ("head.1", 128, 5, 2400),
    ]
}

/// Splits `batch` into equal chunks whose largest tensor (`bytes_per_sample`
/// each) fits the adapter's storage-binding limit (lavapipe: 128 MiB, which
/// SA2's [32, 67, 16384] tensors exceed). Returns (chunk size, chunk count).
pub fn batch_chunks(gpu: &Gpu, batch: usize, bytes_per_sample: usize) -> (usize, usize) {
    let fit =
        ((gpu.info.max_storage_binding_bytes as usize) / bytes_per_sample.max(1)).clamp(1, batch);
    let chunks = batch.div_ceil(fit);
    (batch.div_ceil(chunks), chunks)
}

struct Runner<'g> {
    gpu: &'g Gpu,
    iterations: usize,
    filter: Option<String>,
    cases: Vec<BenchCase>,
}

impl Runner<'_> {
    fn wanted(&self, kernel: &str) -> bool {
        self.filter
            .as_ref()
            .is_none_or(|f| kernel.contains(f.as_str()))
    }

    /// Times `record` (which records one run onto the stream) and stores the case.
    fn case(
        &mut self,
        kernel: &str,
        shape: String,
        variant: &str,
        flops: Option<f64>,
        mut record: impl FnMut(&mut Stream) -> Result<()>,
    ) -> Result<Option<f64>> {
        if !self.wanted(kernel) {
            return Ok(None);
        }
        let mut times = Vec::with_capacity(self.iterations);
        for i in 0..=self.iterations {
            let started = Instant::now();
            let mut stream = Stream::new(self.gpu);
            record(&mut stream)?;
            stream.submit()?;
            self.gpu.wait()?;
            if i > 0 {
                times.push(started.elapsed().as_secs_f64() * 1e3);
            }
        }
        times.sort_by(f64::total_cmp);
        let median = times[times.len() / 2];
        self.cases.push(BenchCase {
            kernel: kernel.to_string(),
            shape,
            variant: variant.to_string(),
            median_ms: median,
            min_ms: times[0],
            gflops: flops.map(|f| f / (median * 1e-3) / 1e9),
            samples_per_s: None,
        });
        Ok(Some(median))
    }
}

/// "name (default)" for the variant the adapter class uses.
fn mark(name: &str, default: bool) -> String {
    if default {
        format!("{name} (default)")
    } else {
        name.to_string()
    }
}

pub fn run(gpu: &Gpu, options: &BenchOptions) -> Result<BenchReport> {
    let ceiling_before = ceiling::measure(gpu, 5)?;
    let (b, n) = (options.batch, options.points);
    let mut r = Runner {
        gpu,
        iterations: options.iterations.max(1),
        filter: options.filter.clone(),
        cases: Vec::new(),
    };
    if r.wanted("infer") {
        infer_cases(&mut r)?;
    }
    let (xyz_host, flag_host) = synthetic_scene(b, n, 1);
    let xyz = gpu.upload_f32("bench.xyz", &xyz_host, &[b, n, 3])?;
    let flag = gpu.upload_f32("bench.flag", &flag_host, &[b, 1, n])?;

    // Sampling and grouping at SA1 (2400 -> 512, r 0.02, 32) and SA2 (512 -> 256, r 0.05, 64).
    let (s1, s2) = (512.min(n), 256.min(n));
    let mut stream = Stream::new(gpu);
    let i1 = fps::farthest_point_sampling(&mut stream, &xyz, s1)?;
    let c1 = group::gather_points(&mut stream, &xyz, &i1)?;
    let i2 = fps::farthest_point_sampling(&mut stream, &c1, s2)?;
    let c2 = group::gather_points(&mut stream, &c1, &i2)?;
    stream.submit()?;

    let mut variants = vec![("workgroup", fps::FpsVariant::Workgroup)];
    if gpu.info.subgroups {
        variants.push(("subgroup", fps::FpsVariant::Subgroup));
    }
    let fps_default = fps::default_variant(&Stream::new(gpu));
    let all = options.all_variants;
    variants.retain(|v| all || v.1 == fps_default);
    for (name, variant) in variants {
        r.case(
            "fps",
            format!("{b}x{n} -> {s1}"),
            &mark(name, variant == fps_default),
            None,
            |s| fps::farthest_point_sampling_with(s, &xyz, s1, variant).map(drop),
        )?;
    }
    let bq_default = ball_query::default_variant(&Stream::new(gpu));
    for (name, variant) in [
        ("simple", ball_query::BallQueryVariant::Simple),
        ("blocked", ball_query::BallQueryVariant::Blocked),
    ] {
        if !all && variant != bq_default {
            continue;
        }
        r.case(
            "ball_query",
            format!("{b}x{n}, {s1} centres, r 0.02, k 32"),
            &mark(name, variant == bq_default),
            None,
            |s| ball_query::ball_query_with(s, &xyz, &c1, 0.02, 32, variant).map(drop),
        )?;
    }
    r.case(
        "ball_query",
        format!("{b}x{s1}, {s2} centres, r 0.05, k 64"),
        "default",
        None,
        |s| ball_query::ball_query(s, &c1, &c2, 0.05, 64).map(drop),
    )?;
    r.case("fps", format!("{b}x{s1} -> {s2}"), "default", None, |s| {
        fps::farthest_point_sampling(s, &c1, s2).map(drop)
    })?;

    let mut stream = Stream::new(gpu);
    let idx1 = ball_query::ball_query(&mut stream, &xyz, &c1, 0.02, 32)?;
    stream.submit()?;
    r.case(
        "group",
        format!("{b}x(3+1) <- {s1}x32"),
        "default",
        None,
        |s| group::group_points(s, &xyz, &c1, Some(&flag), &idx1).map(drop),
    )?;
    // SA2 tensors exceed a 128 MiB binding at B = 32: run in batch chunks.
    let (cb, chunks) = batch_chunks(gpu, b, 67 * s2 * 64 * 4);
    let chunked = if chunks > 1 {
        format!(" ({chunks} chunks of {cb})")
    } else {
        String::new()
    };
    let c1_chunk = gpu.upload_f32("bench.c1", &gpu.read_f32(&c1)?[..cb * s1 * 3], &[cb, s1, 3])?;
    let c2_chunk = gpu.upload_f32("bench.c2", &gpu.read_f32(&c2)?[..cb * s2 * 3], &[cb, s2, 3])?;
    let mut stream = Stream::new(gpu);
    let idx2 = ball_query::ball_query(&mut stream, &c1_chunk, &c2_chunk, 0.05, 64)?;
    stream.submit()?;
    let feat2 = gpu.upload_f32("bench.feat2", &vec![0.5; cb * 64 * s1], &[cb, 64, s1])?;
    r.case(
        "group",
        format!("{b}x(3+64) <- {s2}x64{chunked}"),
        "default",
        None,
        |s| {
            (0..chunks).try_for_each(|_| {
                group::group_points(s, &c1_chunk, &c2_chunk, Some(&feat2), &idx2).map(drop)
            })
        },
    )?;
    let grad2 = gpu.zeros("bench.grad2", &[cb, 67, s2 * 64], DType::F32)?;
    r.case(
        "group_backward",
        format!("{b}x64x{s1} <- {s2}x64{chunked}"),
        "gather",
        None,
        |s| {
            (0..chunks).try_for_each(|_| {
                let inv = inverse_index::build(s, &idx2, s1)?;
                group::group_points_backward(s, &grad2, &inv, 64).map(drop)
            })
        },
    )?;

    // SA2's first layer without the grouped tensor (the network's path): compare
    // with `group` 3+64 plus `mlp_forward` sa2.0, and backward with
    // `group_backward` plus `mlp_backward` sa2.0.
    let w20 = gpu.upload_f32("bench.w_sa2", &vec![0.01; 64 * 67], &[64, 67])?;
    let b20 = gpu.upload_f32("bench.b_sa2", &vec![0.01; 64], &[64])?;
    let gl_default = grouped_linear::default_variant(&Stream::new(gpu), s1);
    let gl_shape = format!("sa2.0: {b}x(3+64)x{} -> 64{chunked}", s2 * 64);
    for (name, variant) in [
        ("uniform-h", GroupedLinearVariant::UniformH),
        ("storage-h", GroupedLinearVariant::StorageH),
    ] {
        let runs = variant == GroupedLinearVariant::StorageH
            || grouped_linear::uniform_h_supported(gpu, s1);
        if !runs || (!all && variant != gl_default) {
            continue;
        }
        r.case(
            "grouped_linear",
            gl_shape.clone(),
            &mark(name, variant == gl_default),
            None,
            |s| {
                (0..chunks).try_for_each(|_| {
                    let rel = group::group_points(s, &c1_chunk, &c2_chunk, None, &idx2)?;
                    let w = grouped_linear::split_weight(s, &w20)?;
                    let h = mlp::Linear::new(&feat2, &w.features)
                        .bias(&b20)
                        .forward(s)?;
                    grouped_linear::GroupedLinear::new(&h, &idx2, &rel, &w.xyz)
                        .relu(true)
                        .variant(variant)
                        .record(s)
                        .map(drop)
                })
            },
        )?;
    }
    let mut stream = Stream::new(gpu);
    let rel2 = group::group_points(&mut stream, &c1_chunk, &c2_chunk, None, &idx2)?;
    let w2 = grouped_linear::split_weight(&mut stream, &w20)?;
    let y2 = grouped_linear::GroupedLayer {
        features: &feat2,
        idx: &idx2,
        rel: &rel2,
        w: &w2,
        compact: None,
    }
    .forward(&mut stream, &b20, true)?;
    stream.submit()?;
    r.case("grouped_linear_backward", gl_shape, "default", None, |s| {
        (0..chunks).try_for_each(|_| {
            let dz = relu_mask(s, &y2, &y2)?;
            let inv = inverse_index::build(s, &idx2, s1)?;
            grouped_linear::GroupedLayer {
                features: &feat2,
                idx: &idx2,
                rel: &rel2,
                w: &w2,
                compact: None,
            }
            .backward(s, &inv, &dz, true)
            .map(drop)
        })
    })?;

    let pooled_in = gpu.zeros("bench.pool_in", &[b, 64, s1 * 32], DType::F32)?;
    r.case(
        "max_pool",
        format!("{b}x64x{s1}x32"),
        "default",
        None,
        |s| pool::max_pool(s, &pooled_in, 32).map(drop),
    )?;

    let coarse = gpu.upload_f32(
        "bench.coarse_feat",
        &vec![0.25; b * 128 * s1],
        &[b, 128, s1],
    )?;
    r.case(
        "interpolate",
        format!("{b}x{n} <- {s1}, 128 ch (3-NN + weights)"),
        "default",
        None,
        |s| {
            let (idx, w) = interpolate::three_nn(s, &xyz, &c1)?;
            interpolate::interpolate_new(s, &coarse, &idx, &w).map(drop)
        },
    )?;
    let mut stream = Stream::new(gpu);
    let (nn_idx, nn_w) = interpolate::three_nn(&mut stream, &xyz, &c1)?;
    stream.submit()?;
    let fine_grad = gpu.zeros("bench.fine_grad", &[b, 128, n], DType::F32)?;
    r.case(
        "interpolate_backward",
        format!("{b}x128x{s1} <- {n}"),
        "gather",
        None,
        |s| interpolate::interpolate_backward(s, &fine_grad, 0, 128, &nn_idx, &nn_w, s1).map(drop),
    )?;

    // Shared MLP: every layer of the paper network, both variants.
    let default_variant = mlp::default_variant(&Stream::new(gpu));
    let mut totals = [(0.0f64, 0.0f64); 2];
    // Default-variant forward per layer: (layer, FLOP, ms).
    let mut forward_ms: Vec<(&str, f64, f64)> = Vec::new();
    for (name, variant) in [
        ("register-blocked", mlp::MlpVariant::RegisterBlocked),
        ("tiled", mlp::MlpVariant::Tiled),
    ] {
        let default = default_variant == variant;
        if !all && !default {
            continue;
        }
        let label = mark(name, default);
        for (layer, cin, cout, p) in paper_mlp_layers() {
            let (cb, chunks) = batch_chunks(gpu, b, cin.max(cout) * p * 4);
            let x = gpu.upload_f32("bench.x", &vec![0.1; cb * cin * p], &[cb, cin, p])?;
            let w = gpu.upload_f32("bench.w", &vec![0.01; cout * cin], &[cout, cin])?;
            let bias = gpu.zeros("bench.b", &[cout], DType::F32)?;
            let flops = mlp::flops_forward(b, cin, cout, p);
            let chunked = if chunks > 1 {
                format!(" ({chunks} chunks of {cb})")
            } else {
                String::new()
            };
            let shape = format!("{layer}: {b}x{cin}x{p} -> {cout}{chunked}");
            let ms = r.case("mlp_forward", shape.clone(), &label, Some(flops), |s| {
                (0..chunks).try_for_each(|_| {
                    mlp::Linear::new(&x, &w)
                        .bias(&bias)
                        .relu(true)
                        .variant(variant)
                        .forward(s)
                        .map(drop)
                })
            })?;
            if !default {
                continue;
            }
            if let Some(ms) = ms {
                totals[0].0 += flops;
                totals[0].1 += ms;
                forward_ms.push((layer, flops, ms));
            }
            let mut s = Stream::new(gpu);
            let y = mlp::Linear::new(&x, &w)
                .bias(&bias)
                .relu(true)
                .forward(&mut s)?;
            s.submit()?;
            // Backward computes dX and dW: two products the size of the forward.
            if let Some(ms) = r.case("mlp_backward", shape, &label, Some(2.0 * flops), |s| {
                (0..chunks).try_for_each(|_| {
                    mlp::Linear::new(&x, &w)
                        .relu(true)
                        .backward(s, &y, &y, mlp::Dx::Plain)
                        .map(drop)
                })
            })? {
                totals[1].0 += 2.0 * flops;
                totals[1].1 += ms;
            }
        }
    }
    let fused = pooled_cases(&mut r, b, all)?;
    // Swap in the fused kernel's time for the layers the network fuses.
    let complete =
        forward_ms.len() == paper_mlp_layers().len() && r.wanted("pooled_linear_forward");
    let network_forward = complete.then(|| {
        forward_ms
            .iter()
            .fold((0.0, 0.0), |(f, t), &(layer, flops, ms)| {
                let ms = fused
                    .iter()
                    .find(|(l, _)| *l == layer)
                    .map_or(ms, |&(_, fused_ms)| fused_ms);
                (f + flops, t + ms)
            })
    });
    let wanted = |name: &str| r.wanted(name);
    let network = super::bench_network::cases(gpu, b, n, r.iterations, wanted)?;
    r.cases.extend(network);
    // Partial views (target: <= 0.6 s on lavapipe): 10 views of a
    // 100,000-point cloud of a ~10k-triangle sphere, cameras to masks to indices.
    if r.wanted("views") {
        let mesh = crate::data::views::fixtures::uv_sphere("bench_sphere", 0.1, 70, 72);
        let cloud = crate::data::surface::sample_surface(&mesh, 100_000, 0)?;
        let config = crate::data::views::ViewConfig::default();
        let shape = format!(
            "{} views, {} points, {} triangles, {}x{} x{} supersampled",
            config.views,
            cloud.len(),
            mesh.triangles.len(),
            config.intrinsics.width,
            config.intrinsics.height,
            config.supersampling
        );
        r.case("views", shape, "default", None, |_| {
            crate::data::views::partial_views(gpu, &mesh, &cloud, &config, 0).map(drop)
        })?;
    }
    let rate = |(flops, ms): (f64, f64)| {
        if ms > 0.0 {
            flops / (ms * 1e-3) / 1e9
        } else {
            0.0
        }
    };
    Ok(BenchReport {
        adapter: gpu.info.clone(),
        batch: b,
        points: n,
        iterations: r.iterations,
        cases: r.cases,
        mlp_forward_gflops: rate(totals[0]),
        mlp_backward_gflops: rate(totals[1]),
        mlp_forward_network_gflops: network_forward.map_or(0.0, rate),
        fma_ceiling_gflops: [ceiling_before, ceiling::measure(gpu, 5)?],
    })
}

/// The last layer + max-pool of each set abstraction of the paper network
/// (sa1.2, sa2.2, sa3.2), forward and backward: the sparse variant (fused
/// forward kernel, sparse backward kernel) vs the dense pair. Returns the
/// median ms of the layers whose default forward is the fused kernel.
fn pooled_cases(r: &mut Runner, b: usize, all: bool) -> Result<Vec<(&'static str, f64)>> {
    let mut fused = Vec::new();
    let (fwd, bwd) = (
        r.wanted("pooled_linear_forward"),
        r.wanted("pooled_linear_backward"),
    );
    if !fwd && !bwd {
        return Ok(fused);
    }
    let gpu = r.gpu;
    for (layer, cin, cout, s, k) in [
        ("sa1.2", 32, 64, 512, 32),
        ("sa2.2", 64, 128, 256, 64),
        ("sa3.2", 256, 512, 1, 256),
    ] {
        let (cb, chunks) = batch_chunks(gpu, b, cin.max(cout) * s * k * 4);
        // Varied inputs, so that the arg-max spreads over the neighbours.
        let xs: Vec<f32> = (0..cb * cin * s * k)
            .map(|i| ((i * 7919) % 1013) as f32 / 1013.0 - 0.5)
            .collect();
        let ws: Vec<f32> = (0..cout * cin)
            .map(|i| ((i * 104_729) % 997) as f32 / 997.0 - 0.5)
            .collect();
        let x = gpu.upload_f32("bench.x", &xs, &[cb, cin, s * k])?;
        let w = gpu.upload_f32("bench.w", &ws, &[cout, cin])?;
        let bias = gpu.zeros("bench.b", &[cout], DType::F32)?;
        let grad = gpu.upload_f32("bench.grad", &vec![0.01; cb * cout * s], &[cb, cout, s])?;
        let mut st = Stream::new(gpu);
        let y = mlp::Linear::new(&x, &w)
            .bias(&bias)
            .relu(true)
            .forward(&mut st)?;
        let (pooled, argmax) = pool::max_pool(&mut st, &y, k)?;
        st.submit()?;
        let layer_ref = pooled_linear::PooledLayer {
            x: &x,
            w: &w,
            y: Some(&y),
            pooled: &pooled,
            argmax: &argmax,
            nsample: k,
            relu: true,
        };
        let default = pooled_linear::default_variant(&Stream::new(gpu), k);
        let sparse_supported = pooled_linear::sparse_supported(&Stream::new(gpu), k);
        let chunked = if chunks > 1 {
            format!(" ({chunks} chunks of {cb})")
        } else {
            String::new()
        };
        for (name, variant) in [
            ("sparse", pooled_linear::PooledVariant::Sparse),
            ("dense", pooled_linear::PooledVariant::Dense),
        ] {
            // Dense is the baseline, always timed; sparse where it runs and is
            // the default (or with --all-variants).
            let sparse_runs = sparse_supported && (all || default == variant);
            if variant == pooled_linear::PooledVariant::Sparse && !sparse_runs {
                continue;
            }
            let fused_runs = variant == pooled_linear::PooledVariant::Dense
                || pooled_linear::fused_forward_supported(&Stream::new(gpu), k, cin);
            if fwd && fused_runs {
                let default_fwd = if default == pooled_linear::PooledVariant::Sparse
                    && pooled_linear::fuses_groups(s)
                {
                    default
                } else {
                    pooled_linear::PooledVariant::Dense
                };
                let ms = r.case(
                    "pooled_linear_forward",
                    format!("{layer}: {b}x{cin}x{s}x{k} -> {cout}{chunked}"),
                    &mark(name, variant == default_fwd),
                    Some(mlp::flops_forward(b, cin, cout, s * k)),
                    |st| {
                        (0..chunks).try_for_each(|_| {
                            pooled_linear::PooledLinear::new(&x, &w, &bias)
                                .relu(true)
                                .variant(variant)
                                .forward(st, k)
                                .map(drop)
                        })
                    },
                )?;
                if let Some(ms) = ms.filter(|_| {
                    variant == default_fwd && variant == pooled_linear::PooledVariant::Sparse
                }) {
                    fused.push((layer, ms));
                }
            }
            if !bwd {
                continue;
            }
            r.case(
                "pooled_linear_backward",
                format!("{layer}: {b}x{cin}x{s}x{k} -> {cout}{chunked}"),
                &mark(name, variant == default),
                None,
                |st| {
                    (0..chunks).try_for_each(|_| {
                        layer_ref
                            .backward(st, &grad, mlp::Dx::Plain, Some(variant))
                            .map(drop)
                    })
                },
            )?;
        }
    }
    Ok(fused)
}

/// Two box-shaped objects (3000 points each) about 0.8 m in front of the head camera,
/// camera frame: a tall one (activated) and a short one beside it.
pub fn bench_objects() -> crate::infer::input::SceneObjects {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let mut block = |name: &str, lo: [f32; 3], hi: [f32; 3]| crate::infer::input::ObjectCloud {
        name: name.to_string(),
        points: (0..3000)
            .map(|_| std::array::from_fn(|k| rng.random_range(lo[k]..hi[k])))
            .collect(),
    };
    // Camera optical frame: x right, y down, z forward.
    let objects = vec![
        block("bottle", [-0.15, -0.05, 0.75], [-0.08, 0.20, 0.82]),
        block("cup", [0.05, 0.10, 0.75], [0.13, 0.20, 0.83]),
    ];
    crate::infer::input::SceneObjects {
        objects,
        frame: crate::infer::CAMERA_FRAME,
    }
}

/// `infer`: the whole inference of [`crate::infer::run`] with the paper and lite presets, model
/// uploaded and pipelines compiled once (not timed), then the steady state: one ordered
/// pair plus the second grasp pass (two forward passes), and all four candidates of a
/// two-object scene in one batch. The weights are random except for a function-head
/// bias towards pour, so that every pair is feasible and the grasp pass and the path
/// always run.
fn infer_cases(r: &mut Runner) -> Result<()> {
    for preset in ["paper", "lite"] {
        infer_case(r, preset)?;
    }
    Ok(())
}

fn infer_case(r: &mut Runner, preset: &str) -> Result<()> {
    use crate::infer::run::{InferOptions, Inference};
    let config = crate::nn::ModelConfig::preset(preset)?;
    let mut params = crate::nn::Parameters::init(&config, 1);
    let bias = "head.conv.1.bias";
    let head = params
        .tensors
        .iter_mut()
        .find(|t| t.name == bias)
        .ok_or_else(|| crate::Error::Invalid(format!("bench: no parameter {bias}")))?;
    head.data[crate::infer::Function::Pour.class_id() as usize] = 10.0;
    let inference = Inference::new(r.gpu, crate::nn::Model::new(r.gpu, &config, &params)?)?;
    let objects = bench_objects();
    for (shape, only_pair) in [
        (
            format!("{preset}, 1 pair (2 x 3000 -> 2400 pts) + grasp pass"),
            Some((0, 1)),
        ),
        (
            format!("{preset}, all 4 candidates of 2 objects, one batch"),
            None,
        ),
    ] {
        let options = InferOptions {
            only_pair,
            ..InferOptions::default()
        };
        let mut times = Vec::with_capacity(r.iterations);
        for i in 0..=r.iterations {
            let started = Instant::now();
            let result = inference.run(r.gpu, &objects, &options)?;
            let ms = started.elapsed().as_secs_f64() * 1e3;
            if result.plan.base.grasp.is_none() || result.plan.base.dense_path.is_empty() {
                return Err(crate::Error::Invalid(format!(
                    "bench infer: expected a pair plan, got {:?}",
                    result.plan.function
                )));
            }
            if i > 0 {
                times.push(ms);
            }
        }
        times.sort_by(f64::total_cmp);
        r.cases.push(BenchCase {
            kernel: "infer".into(),
            shape,
            variant: "default".into(),
            median_ms: times[times.len() / 2],
            min_ms: times[0],
            gflops: None,
            samples_per_s: None,
        });
    }
    Ok(())
}

/// Markdown table of a report.
pub fn to_markdown(report: &BenchReport) -> String {
    let mut out = format!(
        "adapter: {}\nbatch {} x {} points, median of {} runs\n\n| kernel | shape | variant | median ms | min ms | GFLOP/s | samples/s |\n|---|---|---|---:|---:|---:|---:|\n",
        report.adapter, report.batch, report.points, report.iterations
    );
    for c in &report.cases {
        out += &format!(
            "| {} | {} | {} | {:.3} | {:.3} | {} | {} |\n",
            c.kernel,
            c.shape,
            c.variant,
            c.median_ms,
            c.min_ms,
            c.gflops
                .map(|g| format!("{g:.2}"))
                .unwrap_or_else(|| "-".into()),
            c.samples_per_s
                .map(|s| format!("{s:.2}"))
                .unwrap_or_else(|| "-".into())
        );
    }
    let rate = |g: f64| {
        if g > 0.0 {
            format!("{g:.2} GFLOP/s")
        } else {
            "not measured".into()
        }
    };
    out += &format!(
        "\nshared-MLP, whole paper network (default variant): forward {}, backward {}\n",
        rate(report.mlp_forward_gflops),
        rate(report.mlp_backward_gflops)
    );
    out += &format!(
        "shared-MLP forward as the network runs it (SA1/SA2 last layers fused with their max-pool where that is the default): {}\n",
        rate(report.mlp_forward_network_gflops)
    );
    let [before, after] = report.fma_ceiling_gflops;
    out += &format!(
        "FMA ceiling of the adapter (shaders/fma_ceiling.wgsl): {before:.1} GFLOP/s before the cases, {after:.1} after\n"
    );
    out
}
