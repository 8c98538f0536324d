//! gpu-train and eval through the binaries on a generated (tiny) dataset: a run
//! killed with SIGKILL after a checkpoint resumes to the same weights, bit for bit,
//! as an uninterrupted run; bad input gives a clear error and a non-zero exit.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use mechknow::train::checkpoint::Checkpoint;

const DATA_CONFIG: &str = r#"
seed = 5
samples_per_instance = 3000
points_per_scene = 64
shard_size = 40
[catalogue]
bottle = 3
bowl = 3
cup = 3
plate = 3
hammer = 3
food = 3
[scenes_per_pair]
train = 2
val = 1
test = 1
[held_out]
val = 1
test = 1
[views]
views = 2
"#;

fn mechknow() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mechknow"));
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    c
}

fn gpu_train() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gpu-train"));
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    c
}

fn generate(dir: &Path) {
    let config = dir.join("data.toml");
    std::fs::write(&config, DATA_CONFIG).unwrap();
    let out = mechknow()
        .args(["generate", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.join("data"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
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
    let eval = mechknow()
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
    let json = mechknow()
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

    // The same test split turned 90 degrees: same scenes, other numbers possible;
    // a non-finite angle is refused before any work.
    let turned = mechknow()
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
    let nan = mechknow()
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
    let out = mechknow()
        .args(["eval", "--model"])
        .arg(&bad)
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && e.contains("bad.toml"), "{e}");
}
