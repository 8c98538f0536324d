//! Shared test helpers: one GPU per test binary, seeded data.
#![allow(dead_code)]

use std::sync::OnceLock;

use mechknow::gpu::{Gpu, Stream, Tensor};

/// The process-wide GPU (software adapter in CI). Tests share it, as the
/// CLI does, so pipelines are compiled once per test binary.
pub fn gpu() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(|| {
        let gpu = Gpu::from_env().unwrap_or_else(|e| panic!("tests need an adapter: {e}"));
        eprintln!("adapter: {}", gpu.info);
        gpu
    })
}

/// xorshift-based deterministic floats in [lo, hi).
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u32(&mut self) -> u32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 32) as u32
    }
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * (self.next_u32() as f32 / 4294967296.0)
    }
    pub fn vec(&mut self, len: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..len).map(|_| self.uniform(lo, hi)).collect()
    }
}

/// Asserts |a - b| <= rel * max(|a|, |b|, floor) elementwise, naming the first bad index.
pub fn assert_close(what: &str, gpu: &[f32], cpu: &[f32], rel: f32, floor: f32) {
    assert_eq!(gpu.len(), cpu.len(), "{what}: length");
    for (i, (&a, &b)) in gpu.iter().zip(cpu).enumerate() {
        let scale = a.abs().max(b.abs()).max(floor);
        assert!(
            (a - b).abs() <= rel * scale,
            "{what}[{i}]: gpu {a} vs cpu {b} (rel tol {rel}, floor {floor})"
        );
    }
}

/// Central finite differences of a scalar function `loss` at `x`, compared with
/// `analytic` (the backward kernel's gradient). Perturbs at most `max_checks`
/// coordinates (spread over the vector), in f64 around f32 inputs.
/// Passes when |numeric - analytic| <= atol + rtol * |numeric| everywhere.
#[allow(clippy::too_many_arguments)] // tolerances are spelled out at each call on purpose
pub fn finite_difference_check(
    what: &str,
    x: &[f32],
    analytic: &[f32],
    loss: impl Fn(&[f32]) -> f64,
    eps: f32,
    atol: f64,
    rtol: f64,
    max_checks: usize,
) {
    assert_eq!(x.len(), analytic.len(), "{what}: gradient length");
    let step = (x.len() / max_checks.max(1)).max(1);
    let mut probe = x.to_vec();
    let mut checked = 0;
    let mut nonzero = 0;
    for i in (0..x.len()).step_by(step) {
        probe[i] = x[i] + eps;
        let up = loss(&probe);
        probe[i] = x[i] - eps;
        let down = loss(&probe);
        probe[i] = x[i];
        let numeric = (up - down) / (2.0 * eps as f64);
        let a = analytic[i] as f64;
        assert!(
            (numeric - a).abs() <= atol + rtol * numeric.abs(),
            "{what}: d/dx[{i}] numeric {numeric} vs analytic {a}"
        );
        checked += 1;
        if a.abs() > 1e-6 {
            nonzero += 1;
        }
    }
    assert!(checked > 0, "{what}: nothing checked");
    assert!(
        nonzero > 0,
        "{what}: every checked gradient is zero, the check proves nothing"
    );
}

/// Records with `f` on a fresh stream and submits.
pub fn run<T>(f: impl FnOnce(&mut Stream) -> mechknow::Result<T>) -> T {
    let mut s = Stream::new(gpu());
    let out = f(&mut s).unwrap();
    s.submit().unwrap();
    out
}

pub fn up(data: &[f32], shape: &[usize]) -> Tensor {
    gpu().upload_f32("test.f32", data, shape).unwrap()
}

pub fn up_u32(data: &[u32], shape: &[usize]) -> Tensor {
    gpu().upload_u32("test.u32", data, shape).unwrap()
}

pub fn read(t: &Tensor) -> Vec<f32> {
    gpu().read_f32(t).unwrap()
}

/// A tiny data config for CLI tests (3 instances per category, 64-point scenes, 2
/// views): `train` and `test` scenes per pair type, 1 for validation.
pub fn tiny_data_config(train: usize, test: usize) -> String {
    format!(
        "seed = 5\nsamples_per_instance = 3000\npoints_per_scene = 64\nshard_size = 40\n\
         [catalogue]\nbottle = 3\nbowl = 3\ncup = 3\nplate = 3\nhammer = 3\nfood = 3\n\
         [scenes_per_pair]\ntrain = {train}\nval = 1\ntest = {test}\n\
         [held_out]\nval = 1\ntest = 1\n[views]\nviews = 2\n"
    )
}

/// The `mechknow` binary, with a runtime dir so the Vulkan loader stays quiet.
pub fn mechknow() -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_mechknow"));
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    c
}

/// `mechknow generate` of `config` (written to `dir/data.toml`) into `dir/data`,
/// which it returns; fails the test on a non-zero exit.
pub fn generate(dir: &std::path::Path, config: &str) -> std::path::PathBuf {
    let path = dir.join("data.toml");
    std::fs::write(&path, config).unwrap();
    let data = dir.join("data");
    let out = mechknow()
        .args(["generate", "--config"])
        .arg(&path)
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    data
}
