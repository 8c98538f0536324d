//! `mechknow bench` runs every case and reports machine-readable numbers.
use std::process::Command;

#[test]
fn bench_json_reports_every_kernel_on_a_tiny_batch() {
    let out = Command::new(env!("CARGO_BIN_EXE_mechknow"))
        .args([
            "bench",
            "--json",
            "--batch",
            "1",
            "--points",
            "600",
            "--iterations",
            "1",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let report: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("bench --json prints JSON");
    assert!(report["adapter"]["name"]
        .as_str()
        .is_some_and(|n| !n.is_empty()));
    let cases = report["cases"].as_array().unwrap();
    for kernel in [
        "fps",
        "ball_query",
        "group",
        "group_backward",
        "grouped_linear",
        "grouped_linear_backward",
        "max_pool",
        "pooled_linear_backward",
        "interpolate",
        "interpolate_backward",
        "views",
        "mlp_forward",
        "mlp_backward",
        "infer",
    ] {
        assert!(
            cases.iter().any(|c| c["kernel"] == kernel),
            "no {kernel} case"
        );
    }
    for c in cases {
        assert!(c["median_ms"].as_f64().unwrap() > 0.0, "{c}");
    }
    assert!(cases
        .iter()
        .filter(|c| c["kernel"] == "mlp_forward")
        .all(|c| c["gflops"].as_f64().unwrap() > 0.0));
    assert!(report["mlp_forward_gflops"].as_f64().unwrap() > 0.0);
    let ceiling = report["fma_ceiling_gflops"]
        .as_array()
        .expect("the FMA ceiling");
    assert!(ceiling.len() == 2 && ceiling.iter().all(|g| g.as_f64().unwrap() > 0.0));
    // The whole network: training steps of both presets and paper inference, with throughput.
    for (kernel, shape) in [
        ("train_step", "paper"),
        ("train_step", "lite"),
        ("inference", "paper"),
    ] {
        let case = cases
            .iter()
            .find(|c| c["kernel"] == kernel && c["shape"].as_str().unwrap().starts_with(shape));
        let case = case.unwrap_or_else(|| panic!("no {kernel} {shape} case"));
        assert!(case["samples_per_s"].as_f64().unwrap() > 0.0, "{case}");
    }
    assert!(cases.iter().any(|c| c["kernel"] == "train_step.stage"));
    // Whole inference for both presets, one pair and all candidates each.
    for preset in ["paper", "lite"] {
        let n = cases
            .iter()
            .filter(|c| c["kernel"] == "infer" && c["shape"].as_str().unwrap().starts_with(preset))
            .count();
        assert_eq!(n, 2, "{preset} infer cases");
    }
}

#[test]
fn bench_rejects_too_few_points() {
    let out = Command::new(env!("CARGO_BIN_EXE_mechknow"))
        .args(["bench", "--points", "100"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--points"));
}
