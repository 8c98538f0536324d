//! gpu-train and eval through the binaries on a generated (tiny) dataset: a run
//! killed with SIGKILL after a checkpoint resumes to the same weights, bit for bit,
//! as an uninterrupted run; bad input gives a clear error and a non-zero exit.

use crate::common;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use mechknow::train::checkpoint::Checkpoint;

/// The tiny dataset of these tests: 2 training scenes per pair type.
fn data_config() -> String {
    common::tiny_data_config(2, 1)
}

fn gpu_train() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gpu-train"));
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    c
}

fn generate(dir: &Path) {
    common::generate(dir, &data_config());
}

fn params_bits(path: &Path) -> Vec<Vec<u32>> {
    let c = Checkpoint::load(path).unwrap();
    c.params
        .tensors
        .iter()
        .map(|t| t.data.iter().map(|v| v.to_bits()).collect())
        .collect()
}

#[test]
fn killed_run_resumes_bit_exact_and_eval_reports_tables() {
    let tmp = tempfile::tempdir().unwrap();
    generate(tmp.path());
    let data = tmp.path().join("data");
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/configs/tiny.toml");

    // A long run, killed once its first checkpoint is on disk.
    let killed = tmp.path().join("killed");
    let mut child = gpu_train()
        .arg("--config")
        .arg(&tiny)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&killed)
        .args(["--epochs", "1000", "--no-progress"])
        .spawn()
        .unwrap();
    let ckpt = killed.join("checkpoint-last.safetensors");
    let start = Instant::now();
    while !ckpt.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint after 120 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let epochs_saved = Checkpoint::load(&ckpt).unwrap().epoch;
    let target = (epochs_saved + 1).to_string();

    let resumed = gpu_train()
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&killed)
        .args(["--resume", "--epochs", &target, "--no-progress"])
        .output()
        .unwrap();
    assert!(
        resumed.status.success(),
        "{}",
        String::from_utf8_lossy(&resumed.stderr)
    );

    let straight = tmp.path().join("straight");
    let out = gpu_train()
        .arg("--config")
        .arg(&tiny)
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&straight)
        .args(["--epochs", &target, "--no-progress"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("adapter:") && stderr.contains("epoch 1/"),
        "{stderr}"
    );
    assert_eq!(
        params_bits(&straight.join("checkpoint-last.safetensors")),
        params_bits(&ckpt),
        "resumed after SIGKILL at epoch {epochs_saved} differs from the uninterrupted run"
    );

    // Eval prints both tables; JSON parses.
    let eval = common::mechknow()
        .args(["eval", "--model"])
        .arg(straight.join("checkpoint-best.safetensors"))
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    let md = String::from_utf8_lossy(&eval.stdout);
    assert!(
        md.contains("Table I") && md.contains("Table II") && md.contains("Pouring"),
        "{md}"
    );
    let json = common::mechknow()
        .args(["eval", "--json", "--split", "test", "--model"])
        .arg(straight.join("checkpoint-last.safetensors"))
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&json.stdout).unwrap();
    assert_eq!(v["split"], "test");
    for f in ["no_function", "grasp", "pour", "pound", "support"] {
        assert!(v["function_accuracy"].get(f).is_some(), "{v}");
    }
    for t in ["grasp", "pour", "pound", "support"] {
        assert!(v["mae_cm"].get(t).is_some() && v["mae_cm_with_fallback"].get(t).is_some());
    }
    let function_scenes = v["function_scenes"].as_u64().unwrap();
    assert!(function_scenes > 0);
    assert!(v["misclassified_scenes"].as_u64().unwrap() <= function_scenes);
    assert!(v["fallback_scenes"].as_u64().unwrap() <= function_scenes);
    assert_eq!(v["models"][0]["function_accuracy"], v["function_accuracy"]);
    // Per pair type: every test scene counted once, under its pair type's name.
    let per_pair = v["models"][0]["function_accuracy_per_pair_type"]
        .as_object()
        .unwrap();
    let counted: u64 = per_pair
        .values()
        .map(|a| a["scenes"].as_u64().unwrap())
        .sum();
    assert_eq!(counted, v["scenes"].as_u64().unwrap(), "{per_pair:?}");
    assert!(per_pair.contains_key("pour(bottle,cup)"), "{per_pair:?}");
    assert!(md.contains("per pair type"), "{md}");

    // The same test split turned 90 degrees: same scenes, other numbers possible;
    // a non-finite angle is refused before any work.
    let turned = common::mechknow()
        .args([
            "eval",
            "--json",
            "--split",
            "test",
            "--rotate-deg",
            "90",
            "--model",
        ])
        .arg(straight.join("checkpoint-last.safetensors"))
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    let t: serde_json::Value = serde_json::from_slice(&turned.stdout).unwrap();
    assert_eq!(t["rotate_deg"], 90.0);
    assert_eq!(t["scenes"], v["scenes"]);
    let nan = common::mechknow()
        .args(["eval", "--rotate-deg", "NaN", "--model"])
        .arg(straight.join("checkpoint-last.safetensors"))
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&nan.stderr);
    assert!(!nan.status.success() && e.contains("rotate-deg"), "{e}");

    // Bad input: a config with an unknown key, missing data, a lite checkpoint claim.
    let bad = tmp.path().join("bad.toml");
    std::fs::write(&bad, "model = \"tiny\"\nepochz = 3\n").unwrap();
    for args in [
        vec!["--config".to_string(), bad.display().to_string()],
        vec![
            "--config".to_string(),
            tiny.display().to_string(),
            "--set".into(),
            "batch=x".into(),
        ],
    ] {
        let out = gpu_train()
            .args(&args)
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(tmp.path().join("never"))
            .output()
            .unwrap();
        assert!(!out.status.success());
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(e.contains("error:") && !e.contains("panicked"), "{e}");
    }
    let out = gpu_train()
        .arg("--config")
        .arg(&tiny)
        .arg("--data")
        .arg(tmp.path().join("no-such-data"))
        .arg("--out")
        .arg(tmp.path().join("never"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("no-such-data"), "{e}");
    let out = common::mechknow()
        .args(["eval", "--model"])
        .arg(&bad)
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("bad.toml"), "{e}");
}

/// `generate` into `dir/data` with `config` text instead of the default.
fn generate_with(dir: &Path, name: &str, config: &str, extra: &[&str]) -> std::process::Output {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, config).unwrap();
    common::mechknow()
        .args(["generate", "--config"])
        .arg(&path)
        .arg("--out")
        .arg(dir.join(name))
        .args(extra)
        .output()
        .unwrap()
}

/// Runs `cmd`, failing the test if it is still running after `secs` (a hang).
fn output_within(cmd: &mut Command, secs: u64) -> std::process::Output {
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(secs) {
            child.kill().unwrap();
            panic!("still running after {secs} s: {cmd:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

/// Fails, with `needles` in stderr and no panic.
fn assert_refused(out: &std::process::Output, needles: &[&str]) {
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "succeeded: {e}");
    assert!(
        !e.contains("panicked") && !e.contains("memory allocation"),
        "{e}"
    );
    for n in needles {
        assert!(e.contains(n), "'{e}' should mention '{n}'");
    }
}

fn train_tiny(data: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let tiny = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/configs/tiny.toml");
    output_within(
        gpu_train()
            .arg("--config")
            .arg(&tiny)
            .arg("--data")
            .arg(data)
            .arg("--out")
            .arg(out)
            .arg("--no-progress")
            .args(extra),
        300,
    )
}

/// The same training twice gives the same checkpoint files, byte for byte (the
/// metadata used to come out in a HashMap's per-process order).
#[test]
fn identical_trainings_write_identical_checkpoint_files() {
    let tmp = tempfile::tempdir().unwrap();
    generate(tmp.path());
    let data = tmp.path().join("data");
    let mut files = Vec::new();
    for name in ["a", "b"] {
        let out = train_tiny(
            &data,
            &tmp.path().join(name),
            &["--epochs", "1", "--set", "max_steps_per_epoch=2"],
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        files.push(
            ["checkpoint-last.safetensors", "checkpoint-best.safetensors"]
                .map(|f| std::fs::read(tmp.path().join(name).join(f)).unwrap()),
        );
    }
    assert!(files[0][0] == files[1][0], "checkpoint-last differs");
    assert!(files[0][1] == files[1][1], "checkpoint-best differs");
    // And it records the dataset it was trained on.
    let c = Checkpoint::load(&tmp.path().join("a/checkpoint-last.safetensors")).unwrap();
    assert_eq!(
        c.dataset,
        Some(mechknow::data::shard::dataset_identity(&data).unwrap())
    );
}

/// Mixed, partial or altered datasets, config values that do not fit the data, and
/// bad outputs are refused before any training step or any expensive work, with a
/// message naming the key or file and the fix.
#[test]
fn bad_data_config_and_outputs_are_refused_up_front() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    generate(dir);
    let data = dir.join("data");

    // Config against data, and sizes: each refused at once (nsample used to hang).
    for (set, needle) in [
        ("model.classes=3", "model.classes = 3"),
        ("model.states=2", "model.states = 2"),
        ("adam_beta1=5", "adam_beta1 = 5 is outside [0, 1)"),
        ("model.sa1.nsample=100000", "sa1.nsample = 100000"),
        ("model.sa2.nsample=17", "sa1.npoint"),
        ("model.num_points=4611686018427387904", "over the limit"),
        ("batch=1025", "batch = 1025 is over the limit of 1024"),
    ] {
        let out = train_tiny(&data, &dir.join("never"), &["--set", set]);
        assert_refused(&out, &[needle]);
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(!e.contains("AdamConfig") && !e.contains("step"), "{e}");
        assert!(!dir.join("never/checkpoint-last.safetensors").exists());
    }

    // --resume without a checkpoint, also when config.toml is already there.
    let fresh = dir.join("fresh");
    std::fs::create_dir_all(&fresh).unwrap();
    std::fs::write(fresh.join("config.toml"), "model = \"tiny\"\n").unwrap();
    for run in [dir.join("none"), fresh] {
        let out = output_within(
            gpu_train()
                .arg("--data")
                .arg(&data)
                .arg("--out")
                .arg(&run)
                .arg("--resume"),
            60,
        );
        assert_refused(&out, &["there is no checkpoint yet in", "drop --resume"]);
    }

    // A 2-epoch run: --epochs below its progress is refused and config.toml kept.
    let run = dir.join("run");
    let out = train_tiny(
        &data,
        &run,
        &["--epochs", "2", "--set", "max_steps_per_epoch=1"],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let config_before = std::fs::read(run.join("config.toml")).unwrap();
    let resume = |data: &Path, extra: &[&str]| {
        output_within(
            gpu_train()
                .arg("--data")
                .arg(data)
                .arg("--out")
                .arg(&run)
                .args(["--resume", "--no-progress"])
                .args(extra),
            300,
        )
    };
    assert_refused(
        &resume(&data, &["--epochs", "1"]),
        &["has done 2 epochs", "--epochs 2 or more"],
    );
    assert_eq!(
        std::fs::read(run.join("config.toml")).unwrap(),
        config_before
    );

    // Resuming on another dataset needs --allow-other-data.
    let other_config = data_config().replace("seed = 5", "seed = 6");
    let out = generate_with(dir, "other", &other_config, &[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let other = dir.join("other");
    assert_refused(
        &resume(&other, &["--epochs", "3"]),
        &["another dataset", "--allow-other-data"],
    );
    let out = resume(&other, &["--epochs", "3", "--allow-other-data"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    // The other dataset's validation split is not comparable with the first one's.
    assert!(stderr.contains("chosen afresh"), "{stderr}");

    // generate refuses a directory holding another dataset; --force replaces it,
    // leaving none of the old shards (the old config had two val shards).
    let two_val = data_config().replace(
        "val = 1\ntest = 1\n[held_out]",
        "val = 2\ntest = 1\n[held_out]",
    );
    assert!(generate_with(dir, "mixed", &two_val, &[]).status.success());
    assert!(dir.join("mixed/val-00001.safetensors").exists());
    let before = std::fs::read(dir.join("mixed/dataset.json")).unwrap();
    let out = generate_with(dir, "mixed", &data_config(), &[]);
    assert_refused(&out, &["holds another dataset", "--force"]);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("instances:"));
    assert_eq!(
        std::fs::read(dir.join("mixed/dataset.json")).unwrap(),
        before
    );
    let out = generate_with(dir, "mixed", &data_config(), &["--force"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!dir.join("mixed/val-00001.safetensors").exists());
    let same = |name: &str| {
        std::fs::read(dir.join("mixed").join(name)).unwrap()
            == std::fs::read(data.join(name)).unwrap()
    };
    assert!(same("dataset.json") && same("val-00000.safetensors"));
    // The same config again is no other dataset.
    assert!(generate_with(dir, "mixed", &data_config(), &[])
        .status
        .success());
    // --out naming a file fails before the instance stage.
    let out = generate_with(dir, "data.toml", &data_config(), &[]);
    assert_refused(&out, &["is not a directory"]);
    assert!(!String::from_utf8_lossy(&out.stderr).contains("instances:"));

    // Partial, extra and altered shards and a missing manifest, for every reader.
    let copy = |name: &str| {
        let to = dir.join(name);
        std::fs::create_dir_all(&to).unwrap();
        for e in std::fs::read_dir(&data).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
        to
    };
    let partial = copy("partial");
    std::fs::remove_file(partial.join("train-00001.safetensors")).unwrap();
    let extra = copy("extra");
    std::fs::copy(
        extra.join("val-00000.safetensors"),
        extra.join("val-00001.safetensors"),
    )
    .unwrap();
    let altered = copy("altered");
    std::fs::copy(
        other.join("val-00000.safetensors"),
        altered.join("val-00000.safetensors"),
    )
    .unwrap();
    let unmerged = copy("unmerged");
    std::fs::remove_file(unmerged.join("dataset.json")).unwrap();
    let ckpt = run.join("checkpoint-last.safetensors");
    for (set, needles) in [
        (
            &partial,
            vec!["train-00001.safetensors", "missing", "--force"],
        ),
        (&extra, vec!["val-00001.safetensors", "not listed"]),
        (&altered, vec!["val-00000.safetensors", "SHA-256"]),
        (&unmerged, vec!["dataset.json is missing", "--merge"]),
    ] {
        assert_refused(&train_tiny(set, &dir.join("never"), &[]), &needles);
        let eval = common::mechknow()
            .args(["eval", "--model"])
            .arg(&ckpt)
            .arg("--data")
            .arg(set)
            .output()
            .unwrap();
        assert_refused(&eval, &needles);
        let export = common::mechknow()
            .arg("export-scene")
            .arg(set)
            .arg("--out")
            .arg(dir.join("ex-bad"))
            .output()
            .unwrap();
        assert_refused(&export, &needles);
    }

    // infer checks every output before it writes any.
    let out = common::mechknow()
        .arg("export-scene")
        .arg(&data)
        .arg("--out")
        .arg(dir.join("ex"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = dir.join("ok.json");
    let out = common::mechknow()
        .args(["infer", "--model"])
        .arg(&ckpt)
        .arg("--cloud")
        .arg(dir.join("ex/scene0_activated.ply"))
        .arg("--out")
        .arg(&json)
        .arg("--png")
        .arg(dir.join("nonexistent/x.png"))
        .output()
        .unwrap();
    assert_refused(&out, &["nonexistent", "does not exist"]);
    assert!(!json.exists(), "the JSON was written before the PNG failed");

    // Sizes on the command line.
    let out = output_within(
        common::mechknow()
            .args([
                "views",
                "m.obj",
                "--category",
                "cup",
                "--views",
                "1",
                "--points",
                "100000000000",
                "--out",
            ])
            .arg(dir.join("v")),
        60,
    );
    assert_refused(
        &out,
        &["--points = 100000000000 is over the limit of 10000000"],
    );
    let out = output_within(common::mechknow().args(["bench", "--batch", "1025"]), 60);
    assert_refused(&out, &["--batch = 1025 is over the limit of 1024"]);
}

/// With XDG_RUNTIME_DIR unset the Vulkan loader's "error: XDG_RUNTIME_DIR is
/// invalid" lines are not printed: a private runtime directory is set instead.
#[test]
fn no_xdg_runtime_dir_error_when_it_is_unset() {
    let out = Command::new(env!("CARGO_BIN_EXE_mechknow"))
        .env_remove("XDG_RUNTIME_DIR")
        .arg("adapters")
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{e}");
    assert!(
        !e.contains("XDG_RUNTIME_DIR") && !e.contains("error:"),
        "{e}"
    );
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::{MetadataExt, PermissionsExt};
        let uid = std::fs::metadata("/proc/self").unwrap().uid();
        let dir = std::env::temp_dir().join(format!("mechknow-runtime-{uid}"));
        let meta = std::fs::symlink_metadata(&dir).unwrap();
        assert!(meta.is_dir() && meta.permissions().mode() & 0o777 == 0o700);
    }
}

/// `generate` killed with SIGKILL at any point leaves `--out` without a dataset or
/// with a complete one (manifest and every shard it lists), and the next run
/// finishes and clears the dead run's staging directory.
#[test]
fn generate_killed_at_any_point_leaves_a_complete_dataset_or_none() {
    use mechknow::data::shard::{load_split, Split, MANIFEST};
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("data.toml");
    // Enough scenes that the shard stage spans a good part of the run.
    std::fs::write(
        &config,
        data_config().replace("train = 2\n", "train = 30\n"),
    )
    .unwrap();
    let out = dir.path().join("data");
    let run = || {
        let mut c = common::mechknow();
        c.args(["generate", "--force", "--config"])
            .arg(&config)
            .arg("--out")
            .arg(&out)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null());
        c
    };
    // The staging directory of the `generate` run `pid` holds a shard.
    let staged = |pid: u32| {
        let name = format!(".data.generating-{pid}");
        std::fs::read_dir(dir.path().join(name))
            .map(|mut d| d.next().is_some())
            .unwrap_or(false)
    };
    // The first run is watched: its shard window (from the first shard in staging
    // to the end) sets how long odd attempts wait once they see a shard.
    let started = Instant::now();
    let mut first = run().spawn().unwrap();
    let mut window_start = None;
    let status = loop {
        if let Some(status) = first.try_wait().unwrap() {
            break status;
        }
        if window_start.is_none() && staged(first.id()) {
            window_start = Some(started.elapsed());
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    assert!(status.success());
    let mut full = started.elapsed();
    let mut window = full.saturating_sub(window_start.unwrap_or(Duration::ZERO));
    let complete = |why: &str| {
        for split in [Split::Train, Split::Val, Split::Test] {
            load_split(&out, split).unwrap_or_else(|e| panic!("{why}: {e}"));
        }
    };
    complete("uninterrupted");
    std::fs::remove_dir_all(&out).unwrap();
    let mut interrupted = 0;
    // Kills that caught shards written but not yet published: the window a
    // partial dataset would show in.
    let mut mid_write = 0;
    for attempt in 0u32..40 {
        if mid_write >= 2 && interrupted >= 5 {
            break;
        }
        // A golden-ratio sweep. Even attempts kill at a time over the whole run;
        // odd ones kill a time into the shard window after their own first shard
        // shows, so the window is hit however the load shifts the stages before it.
        let sweep = 0.02 + 0.96 * (f64::from(attempt / 2) * 0.618_034).fract();
        let in_window = attempt % 2 == 1;
        let spawned = Instant::now();
        let mut child = run().spawn().unwrap();
        let mut finished = false;
        let mut seen: Option<Instant> = None;
        loop {
            if child.try_wait().unwrap().is_some() {
                finished = true;
                break;
            }
            let due = if in_window {
                if seen.is_none() && staged(child.id()) {
                    seen = Some(Instant::now());
                }
                seen.is_some_and(|t| t.elapsed() >= window.mul_f64(sweep * 0.9))
            } else {
                spawned.elapsed() >= full.mul_f64(sweep)
            };
            if due {
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        // A run that ends before its kill shortens the estimates, so a slow first
        // run (cold caches) does not push every later kill past the end.
        if finished {
            full = full.min(spawned.elapsed());
            if let Some(t) = seen {
                window = window.min(t.elapsed());
            }
        }
        let pid = child.id();
        child.kill().unwrap();
        child.wait().unwrap();
        interrupted += !finished as usize;
        mid_write += (!finished && staged(pid)) as usize;
        let why = if in_window {
            format!("killed {:.0}% into the shard window", 100.0 * sweep * 0.9)
        } else {
            format!("killed at {:.0}% of a run", 100.0 * sweep)
        };
        let present = out.exists() && std::fs::read_dir(&out).unwrap().next().is_some();
        if present {
            assert!(
                out.join(MANIFEST).exists(),
                "{why}: shards without a manifest"
            );
            complete(&why);
        }
    }
    assert!(interrupted > 0, "every run finished before it was killed");
    assert!(
        mid_write > 0,
        "no kill landed while shards were being written (shard window {window:?} of a {full:?} run)"
    );
    assert!(run().status().unwrap().success());
    complete("after the interrupted runs");
    let stale: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".generating-"))
        .collect();
    assert!(stale.is_empty(), "staging directories left: {stale:?}");
}

/// `--init-from` with `--freeze` and `--replay` through the binary: a new run whose
/// checkpoint records its parent, and `mechknow eval` shows it; the wrong width,
/// `--resume` with `--init-from` and a replay without a share are refused.
#[test]
fn fine_tuning_from_a_checkpoint_with_freeze_and_replay() {
    let tmp = tempfile::tempdir().unwrap();
    generate(tmp.path());
    let data = tmp.path().join("data");
    let steps = ["--epochs", "1", "--set", "max_steps_per_epoch=2"];
    let out = train_tiny(&data, &tmp.path().join("parent"), &steps);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let parent = tmp.path().join("parent/checkpoint-last.safetensors");

    let fine = tmp.path().join("fine");
    let mut args: Vec<&str> = steps.to_vec();
    let parent_arg = parent.to_str().unwrap();
    let data_arg = data.to_str().unwrap();
    args.extend(["--init-from", parent_arg, "--freeze", "backbone"]);
    args.extend(["--replay", data_arg, "--replay-share", "0.5"]);
    let out = train_tiny(&data, &fine, &args);
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{e}");
    assert!(
        e.contains("init: weights from") && e.contains("freeze:") && e.contains("replay:"),
        "{e}"
    );
    let c = Checkpoint::load(&fine.join("checkpoint-last.safetensors")).unwrap();
    assert_eq!((c.epoch, c.step), (1, 2));
    assert_eq!(c.parent.as_ref().unwrap().path, parent_arg);
    let config = std::fs::read_to_string(fine.join("config.toml")).unwrap();
    assert!(
        config.contains("freeze = \"backbone\"") && config.contains("share = 0.5"),
        "{config}"
    );
    let eval = common::mechknow()
        .args(["eval", "--model"])
        .arg(fine.join("checkpoint-last.safetensors"))
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&eval.stdout);
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
    assert!(
        text.contains("fine-tuned from") && text.contains(parent_arg),
        "{text}"
    );

    // Refusals, each before any step.
    let wide = train_tiny(
        &data,
        &tmp.path().join("wide"),
        &[
            "--init-from",
            parent_arg,
            "--set",
            "model.sa1.mlp=[16, 16, 32]",
        ],
    );
    assert_refused(&wide, &["sa1.mlp.0.weight", "[16, 4]"]);
    assert!(!tmp.path().join("wide/checkpoint-last.safetensors").exists());
    let classes = train_tiny(
        &data,
        &tmp.path().join("six"),
        &["--set", "model.classes=6"],
    );
    assert_refused(&classes, &["model.classes = 6", "set model.classes = 5"]);
    let both = train_tiny(&data, &fine, &["--init-from", parent_arg, "--resume"]);
    assert_refused(&both, &["--init-from", "--resume"]);
    let share = train_tiny(&data, &tmp.path().join("r"), &["--replay", data_arg]);
    assert_refused(&share, &["--replay-share"]);
}
