//! `mechknow bench` cases of the whole network: a full training step
//! (forward, backward, Adam) of the `paper` and `lite` presets with its time
//! split per stage, and inference of one pair with the `paper` preset.

use std::time::Instant;

use super::bench::BenchCase;
use super::synthetic::synthetic_scene;
use crate::error::Result;
use crate::gpu::Gpu;
use crate::nn::{Batch, LossWeights, Model, ModelConfig, TrainState};
use crate::ops::adam::AdamConfig;

/// Points `[B, N, 4]`, labels and pose targets of a synthetic batch.
fn synthetic_batch(config: &ModelConfig, b: usize, seed: u64) -> (Vec<f32>, Vec<u32>, Vec<f32>) {
    let n = config.num_points;
    let (xyz, flag) = synthetic_scene(b, n, seed);
    let mut points = Vec::with_capacity(b * n * 4);
    for i in 0..b * n {
        points.extend_from_slice(&xyz[3 * i..3 * i + 3]);
        points.push(flag[i]);
    }
    // Labels: the activated object's points carry a function, the rest none.
    let labels = (0..b * n)
        .map(|i| {
            if flag[i] > 0.5 {
                1 + (i % (config.classes - 1)) as u32
            } else {
                0
            }
        })
        .collect();
    let poses = (0..b * config.pose_outputs())
        .map(|i| ((i * 37 % 101) as f32 / 101.0) - 0.5)
        .collect();
    (points, labels, poses)
}

/// Peak resident memory of this process (Linux `VmHWM`), in MiB; software
/// adapters keep GPU buffers in it.
pub fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn median_min(mut times: Vec<f64>) -> (f64, f64) {
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times[0])
}

/// The training-step and inference cases; `wanted` filters by case name.
pub fn cases(
    gpu: &Gpu,
    batch: usize,
    points: usize,
    iterations: usize,
    wanted: impl Fn(&str) -> bool,
) -> Result<Vec<BenchCase>> {
    let mut out = Vec::new();
    for preset in ["paper", "lite"] {
        if !wanted("train_step") {
            break;
        }
        let mut config = ModelConfig::preset(preset)?;
        config.num_points = points;
        config.validate()?;
        let (p, labels, poses) = synthetic_batch(&config, batch, 3);
        let data = Batch {
            points: &p,
            labels: &labels,
            pose_targets: &poses,
            batch,
        };
        let model = Model::init(gpu, &config, 1)?;
        let chunks = model.chunks(gpu, batch);
        let mut state = TrainState::new(gpu, model, AdamConfig::default())?;
        let weights = LossWeights::default();
        let mut times = Vec::with_capacity(iterations);
        // One warm-up step compiles the pipelines and fills the output pool.
        for i in 0..=iterations {
            let started = Instant::now();
            state.step(gpu, &data, &weights, 1e-3, i as u32)?;
            gpu.wait()?;
            if i > 0 {
                times.push(started.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (median, min) = median_min(times);
        let rss = peak_rss_mib().map_or(String::new(), |m| format!(", peak RSS {m:.0} MiB"));
        out.push(BenchCase {
            kernel: "train_step".into(),
            shape: format!(
                "{preset} B={batch} N={points}, {} chunk(s) of {}",
                chunks.len(),
                chunks[0].len()
            ),
            variant: format!("forward + backward + Adam{rss}"),
            median_ms: median,
            min_ms: min,
            gflops: None,
            samples_per_s: Some(batch as f64 / (median * 1e-3)),
        });
        // Time split: each stage submitted and waited for on its own (one run).
        let (_, _, profile) = state
            .model
            .loss_and_gradients_profiled(gpu, &data, &weights, 0, true)?;
        let total: f64 = profile.iter().map(|(_, ms)| ms).sum();
        for (stage, ms) in profile {
            out.push(BenchCase {
                kernel: "train_step.stage".into(),
                shape: format!("{preset}: {stage}"),
                variant: format!("{:.1} % of forward + backward", 100.0 * ms / total),
                median_ms: ms,
                min_ms: ms,
                gflops: None,
                samples_per_s: None,
            });
        }
    }
    if wanted("inference") {
        let mut config = ModelConfig::preset("paper")?;
        config.num_points = points;
        config.validate()?;
        let (p, _, _) = synthetic_batch(&config, 1, 4);
        let model = Model::init(gpu, &config, 1)?;
        let mut times = Vec::with_capacity(iterations);
        for i in 0..=iterations {
            let started = Instant::now();
            model.forward(gpu, &p, 1)?;
            if i > 0 {
                times.push(started.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (median, min) = median_min(times);
        out.push(BenchCase {
            kernel: "inference".into(),
            shape: format!("paper B=1 N={points}"),
            variant: "forward, outputs read back".into(),
            median_ms: median,
            min_ms: min,
            gflops: None,
            samples_per_s: Some(1e3 / median),
        });
    }
    Ok(out)
}
