//! Shared test helpers: one GPU per test binary, seeded data.
#![allow(dead_code)]

use std::sync::OnceLock;

use mechknow::gpu::{AdapterClass, Gpu, Stream, Tensor};

/// The process-wide GPU (software adapter in CI). Tests share it, as the
/// CLI does, so pipelines are compiled once per test binary.
pub fn gpu() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(|| {
        let gpu = Gpu::from_env().unwrap_or_else(|e| panic!("tests need an adapter: {e}"));
        eprintln!("adapter: {}", gpu.info);
        // A rerun meant for the other kernel class must test that class (a
        // misspelt value is already an error of `Gpu::from_env`).
        if let Some(v) = std::env::var("MECHKNOW_KERNELS")
            .ok()
            .filter(|v| !v.is_empty())
        {
            let want = if v == "hardware" {
                AdapterClass::Hardware
            } else {
                AdapterClass::Software
            };
            assert_eq!(gpu.info.class, want, "MECHKNOW_KERNELS={v} was not applied");
        }
        gpu
    })
}

/// The adapters the suite knows, told apart by name and backend, never by the
/// feature bits that [`expected_variants`] exists to check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterKind {
    /// lavapipe (llvmpipe behind Vulkan): subgroups as wide as its SIMD
    /// registers, `lanes` = the "N bits" of its name over 32-bit lanes.
    Lavapipe { lanes: u32 },
    /// llvmpipe behind wgpu's GL backend, which offers no subgroup operations.
    LlvmpipeGl,
    /// Any other adapter (a real GPU): no table, so its own report decides
    /// and every variant it lacks is printed.
    Unlisted,
}

pub fn adapter_kind() -> AdapterKind {
    let info = &gpu().info;
    if !info.name.to_lowercase().contains("llvmpipe") {
        return AdapterKind::Unlisted;
    }
    match info.backend.as_str() {
        "Vulkan" => {
            // "llvmpipe (LLVM 15.0.6, 256 bits)"
            let bits = info
                .name
                .split(['(', ',', ')'])
                .find_map(|part| part.trim().strip_suffix(" bits")?.parse::<u32>().ok())
                .unwrap_or_else(|| panic!("lavapipe '{}' does not name its SIMD width", info.name));
            AdapterKind::Lavapipe { lanes: bits / 32 }
        }
        "Gl" => AdapterKind::LlvmpipeGl,
        _ => AdapterKind::Unlisted,
    }
}

/// What the suite expects of a kernel variant (or feature) on this adapter.
#[derive(Debug, Clone, PartialEq)]
pub enum Expect {
    Runs,
    /// The adapter truly lacks what the variant needs (the reason).
    Lacks(String),
    /// [`AdapterKind::Unlisted`]: the adapter's own report decides.
    Unlisted,
}

const GL_HAS_NO_SUBGROUPS: &str = "wgpu's GL backend has no subgroup operations";

/// Usable subgroups (one fixed size of at least 4 lanes).
pub fn expect_subgroups() -> Expect {
    match adapter_kind() {
        AdapterKind::Lavapipe { .. } => Expect::Runs,
        AdapterKind::LlvmpipeGl => Expect::Lacks(GL_HAS_NO_SUBGROUPS.into()),
        AdapterKind::Unlisted => Expect::Unlisted,
    }
}

/// The register-blocked shared-MLP kernels (also the fused pooled forward
/// and compacted stages): subgroups of a multiple of 8 lanes, at most 64,
/// and 64 KiB uniform bindings (both llvmpipe adapters have those).
pub fn expect_register_blocked() -> Expect {
    match adapter_kind() {
        AdapterKind::Lavapipe { lanes } if lanes % 8 == 0 && lanes <= 64 => Expect::Runs,
        AdapterKind::Lavapipe { lanes } => Expect::Lacks(format!(
            "lavapipe's subgroups have {lanes} lanes, not a multiple of 8 up to 64"
        )),
        AdapterKind::LlvmpipeGl => Expect::Lacks(GL_HAS_NO_SUBGROUPS.into()),
        AdapterKind::Unlisted => Expect::Unlisted,
    }
}

/// 64 KiB uniform bindings (llvmpipe offers them on Vulkan and GL).
pub fn expect_uniform_64k() -> Expect {
    match adapter_kind() {
        AdapterKind::Lavapipe { .. } | AdapterKind::LlvmpipeGl => Expect::Runs,
        AdapterKind::Unlisted => Expect::Unlisted,
    }
}

/// Checks what the op reports (`runs`) against `expect` and returns whether
/// the variant runs. A listed adapter that disagrees with its table fails the
/// test; a variant that does not run is printed as skipped, with the reason.
#[track_caller]
pub fn check_expected(what: &str, expect: &Expect, runs: bool) -> bool {
    let name = &gpu().info.name;
    let kind = adapter_kind();
    match expect {
        Expect::Runs => assert!(
            runs,
            "{what}: adapter '{name}' ({kind:?}) must run it, but the op reports it unsupported"
        ),
        Expect::Lacks(why) => {
            assert!(
                !runs,
                "{what}: runs on adapter '{name}' ({kind:?}), whose table says it lacks it ({why}): correct the table in tests/common"
            );
            print_skip(what, why);
        }
        Expect::Unlisted if !runs => print_skip(what, "not available on this unlisted adapter"),
        Expect::Unlisted => {}
    }
    runs
}

/// The software loop budget (`Gpu::loop_budget`), which every listed adapter
/// has (they are CPU devices); `None`, printed as a skip, only on an unlisted
/// adapter with hardware kernels, where a test of the budget has nothing to check.
#[track_caller]
pub fn loop_budget_or_skip(what: &str) -> Option<usize> {
    let budget = gpu().loop_budget();
    let expect = match adapter_kind() {
        AdapterKind::Unlisted => Expect::Unlisted,
        _ => Expect::Runs,
    };
    check_expected(what, &expect, budget.is_some());
    budget
}

/// Prints each skip once per test binary.
fn print_skip(what: &str, why: &str) {
    static SEEN: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
    let mut seen = SEEN.lock().unwrap_or_else(|p| p.into_inner());
    if !seen.iter().any(|s| s == what) {
        seen.push(what.to_string());
        eprintln!("skipped: {what} on '{}': {why}", gpu().info.name);
    }
}

/// The variants of `op` to test: each of `table` whose expectation holds
/// (see [`check_expected`]), in table order.
#[track_caller]
pub fn expected_variants<V: Copy + std::fmt::Debug>(
    op: &str,
    table: &[(V, Expect)],
    runs: impl Fn(V) -> bool,
) -> Vec<V> {
    let v: Vec<V> = table
        .iter()
        .filter(|(v, e)| check_expected(&format!("{op} {v:?}"), e, runs(*v)))
        .map(|(v, _)| *v)
        .collect();
    assert!(!v.is_empty(), "{op}: no variant runs");
    v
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
