//! End-to-end inference: a tiny model trained for a few epochs on synthetic pour-like
//! scenes (base frame, z up), then `Inference` on objects built from such scenes (in the
//! camera frame, as loaded from files), the `mechknow infer` binary, and bad inputs.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use crate::common::{gpu, Rng};
use glam::{Quat, Vec3};
use mechknow::data::shard::SceneSet;
use mechknow::infer::input::{ObjectCloud, SceneObjects};
use mechknow::infer::run::{InferOptions, Inference, InferenceResult};
use mechknow::infer::{neutral_camera_pose, Function, Pose, BASE_FRAME, CAMERA_FRAME};
use mechknow::io::ply;
use mechknow::train::checkpoint::Checkpoint;
use mechknow::train::run::{self, LAST_CHECKPOINT};
use mechknow::train::{TrainConfig, TrainOptions};
use serde_json::Value;

const TINY: &str = include_str!("../../assets/configs/tiny.toml");
/// The tiny model sees 64 points: the paper's 100 of 2400 would never be reached.
const MIN_FUNCTION_POINTS: usize = 4;

/// A box of `n` points, base frame (z up), with a pour label on its top `top` metres.
fn object(rng: &mut Rng, n: usize, lo: [f32; 3], hi: [f32; 3], top: f32) -> Vec<([f32; 3], u8)> {
    (0..n)
        .map(|_| {
            let p = [
                rng.uniform(lo[0], hi[0]),
                rng.uniform(lo[1], hi[1]),
                rng.uniform(lo[2], hi[2]),
            ];
            (p, if p[2] > hi[2] - top { 2 } else { 0 })
        })
        .collect()
}

/// A "bottle" (activated, tall) and a "cup" (associated, short) on a table in front
/// of the robot, shifted by up to 5 cm.
fn scene_objects(rng: &mut Rng, n: usize) -> [Vec<([f32; 3], u8)>; 2] {
    let (dx, dy) = (rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05));
    let bottle = object(
        rng,
        n,
        [0.55 + dx, 0.12 + dy, 0.70],
        [0.62 + dx, 0.19 + dy, 0.95],
        0.12,
    );
    let cup = object(
        rng,
        n,
        [0.55 + dx, -0.20 + dy, 0.70],
        [0.63 + dx, -0.12 + dy, 0.79],
        0.05,
    );
    [bottle, cup]
}

/// The pour states' offsets (base frame): start upright, then tilted about x.
fn pour_offsets() -> [[f32; 7]; 3] {
    let q = |deg: f32| Quat::from_rotation_x(deg.to_radians()).to_array();
    let pose = |p: [f32; 3], q: [f32; 4]| [p[0], p[1], p[2], q[0], q[1], q[2], q[3]];
    [
        pose([0.0, 0.0, 0.0], q(0.0)),
        pose([0.0, 0.08, 0.10], q(45.0)),
        pose([0.0, 0.04, 0.05], q(100.0)),
    ]
}

fn training_set(count: usize, seed: u64) -> SceneSet {
    let n = 64;
    let mut rng = Rng::new(seed);
    let mut set = SceneSet {
        num_points: n,
        ..SceneSet::default()
    };
    for s in 0..count {
        let [bottle, cup] = scene_objects(&mut rng, n / 2);
        for (flag, obj) in [(1.0, bottle), (0.0, cup)] {
            for (p, label) in obj {
                set.points.extend([p[0], p[1], p[2], flag]);
                set.labels.push(label);
            }
        }
        let offsets: Vec<f32> = pour_offsets().iter().flatten().copied().collect();
        set.states.extend(&offsets);
        set.offsets.extend(&offsets);
        set.function.push(2);
        set.instances.push(format!("bottle{s}+cup{s}"));
    }
    set
}

/// The trained checkpoint, shared by every test of this binary (trained once).
fn checkpoint() -> &'static Path {
    static CKPT: OnceLock<PathBuf> = OnceLock::new();
    CKPT.get_or_init(|| {
        // Cargo's scratch directory for integration tests: reused, not leaked per run.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("infer_run_model");
        if dir.exists() {
            std::fs::remove_dir_all(&dir).unwrap();
        }
        let overrides: Vec<String> = [
            "epochs=6",
            "batch=4",
            "learning_rate=1e-2",
            &format!("min_function_points={MIN_FUNCTION_POINTS}"),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let config = TrainConfig::from_toml_str(TINY, "tiny.toml", &overrides).unwrap();
        let options = TrainOptions {
            progress: false,
            ..TrainOptions::default()
        };
        run::train(
            gpu(),
            &config,
            &training_set(16, 1),
            &training_set(4, 2),
            &dir,
            &options,
        )
        .unwrap();
        dir.join(LAST_CHECKPOINT)
    })
}

fn inference() -> &'static Inference {
    static INF: OnceLock<Inference> = OnceLock::new();
    INF.get_or_init(|| Inference::load(gpu(), checkpoint()).unwrap())
}

/// A test scene (more points than the model takes, so resampling happens), in the
/// camera frame as a loader would give it.
fn camera_scene(seed: u64, points_per_object: usize) -> SceneObjects {
    let mut rng = Rng::new(seed);
    let to_camera = neutral_camera_pose().inverse();
    let names = ["bottle.ply", "cup.ply"];
    SceneObjects {
        objects: scene_objects(&mut rng, points_per_object)
            .into_iter()
            .zip(names)
            .map(|(obj, name)| ObjectCloud {
                name: name.to_string(),
                points: obj
                    .iter()
                    .map(|(p, _)| to_camera.transform_point(Vec3::from(*p)).to_array())
                    .collect(),
            })
            .collect(),
        frame: CAMERA_FRAME,
    }
}

fn pose_of(v: &Value) -> Pose {
    let f = |key: &str| -> Vec<f32> {
        v[key]
            .as_array()
            .unwrap_or_else(|| panic!("{key} missing in {v}"))
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    let (p, q) = (f("position"), f("orientation"));
    assert_eq!((p.len(), q.len()), (3, 4), "{v}");
    Pose {
        position: Vec3::new(p[0], p[1], p[2]),
        orientation: Quat::from_xyzw(q[0], q[1], q[2], q[3]),
    }
}

fn assert_pose_close(what: &str, a: &Pose, b: &Pose, tol: f32) {
    assert!(
        a.position.distance(b.position) <= tol
            && a.orientation.dot(b.orientation).abs() >= 1.0 - tol,
        "{what}: {a:?} vs {b:?}"
    );
}

/// Structure and invariants of a result's JSON.
fn check_json(json: &Value, objects: usize) {
    let function = json["function"].as_str().unwrap();
    assert!(
        ["no_function", "grasp", "pour", "pound", "support"].contains(&function),
        "{function}"
    );
    let counts = &json["counts"];
    let total: u64 = ["no_function", "grasp", "pour", "pound", "support"]
        .iter()
        .map(|k| counts[*k].as_u64().unwrap())
        .sum();
    assert_eq!(total, 64, "counts cover the model's 64 points: {counts}");
    assert_eq!(json["network_frame"], BASE_FRAME);
    assert_eq!(json["camera_in_base"]["frame"], BASE_FRAME);

    // Every pose: named frame, unit quaternion.
    for (frame_key, frame) in [("camera", CAMERA_FRAME), ("base", BASE_FRAME)] {
        let poses = &json[frame_key];
        for list in ["object_states", "hand_waypoints", "dense_path"] {
            for p in poses[list].as_array().unwrap() {
                assert_eq!(p["frame"], frame, "{frame_key}.{list}");
                let q = pose_of(p).orientation;
                assert!((q.length() - 1.0).abs() < 1e-5, "{frame_key}.{list}: {q}");
            }
        }
        if !poses["grasp"].is_null() {
            assert_eq!(poses["grasp"]["frame"], frame);
        }
    }

    // Candidates: k (k - 1) ordered pairs then k singles; ranks 1..=m over the
    // feasible pairs, by function point count.
    let cands = json["candidates"].as_array().unwrap();
    assert_eq!(cands.len(), objects * objects);
    let mut ranked: Vec<(u64, u64)> = Vec::new();
    for (i, c) in cands.iter().enumerate() {
        let single = i >= objects * (objects - 1);
        assert_eq!(c["associated"].is_null(), single, "{c}");
        if single {
            assert_eq!(c["function"], "grasp", "{c}");
            assert!(c["rank"].is_null() && c["feasible"] == false, "{c}");
        }
        if c["feasible"] == true {
            ranked.push((
                c["rank"].as_u64().unwrap(),
                c["function_points"].as_u64().unwrap(),
            ));
        } else {
            assert!(c["rank"].is_null(), "{c}");
        }
    }
    ranked.sort();
    for (k, w) in ranked.iter().enumerate() {
        assert_eq!(w.0, k as u64 + 1, "ranks are 1..=m: {ranked:?}");
    }
    assert!(ranked.windows(2).all(|w| w[0].1 >= w[1].1), "{ranked:?}");

    // The chosen candidate is rank 1 when any pair is feasible.
    if let Some(best) = cands.iter().find(|c| c["rank"] == 1) {
        assert_eq!(json["function"], best["function"]);
        assert_eq!(json["activated"], best["activated"]);
        assert_eq!(json["associated"], best["associated"]);
        assert_eq!(json["counts"], best["counts"]);
    }
}

#[test]
fn trained_model_end_to_end() {
    let gpu = gpu();
    let inf = inference();
    let scene = camera_scene(7, 150);
    let result = inf.run(gpu, &scene, &InferOptions::default()).unwrap();
    let text = result.to_json_pretty().unwrap();
    let json: Value = serde_json::from_str(&text).unwrap();
    check_json(&json, 2);

    // The scene is a clear pour (the model saw only pour labels and pour
    // states): some pair is feasible, it was chosen, and its function is pour.
    let plan = &result.plan;
    assert_eq!(plan.function, Function::Pour, "{text}");
    assert_eq!(json["function"], "pour", "{text}");
    assert_eq!(
        result
            .candidates
            .iter()
            .filter(|c| c.rank == Some(1))
            .count(),
        1
    );
    let moving = result.moving.as_ref().expect("a moving object");
    assert!(["bottle.ply", "cup.ply"].contains(&moving.name.as_str()));
    assert_eq!(json["moving"]["name"], moving.name.as_str());
    assert_eq!(plan.base.object_states.len(), 3);
    assert_eq!(plan.base.hand_waypoints.len(), 3);

    // The path starts at the grasp pose and passes every waypoint.
    for poses in [&plan.base, &plan.camera] {
        let grasp = poses.grasp.as_ref().unwrap().pose;
        assert_pose_close(
            "path start = grasp",
            &poses.dense_path[0].pose,
            &grasp,
            1e-5,
        );
        assert_pose_close(
            "first waypoint = grasp",
            &poses.hand_waypoints[0].pose,
            &grasp,
            1e-5,
        );
        for w in &poses.hand_waypoints {
            assert!(poses.dense_path.iter().any(|p| p.pose == w.pose));
        }
        assert_eq!(
            poses.dense_path.last().unwrap().pose,
            poses.hand_waypoints[2].pose
        );
    }
    assert!(plan.base.dense_path.len() > 3);
    // Default steps: at most 1 cm and 2 degrees between path poses (plus rounding).
    for w in plan.base.dense_path.windows(2) {
        let (a, b) = (w[0].pose, w[1].pose);
        assert!(a.position.distance(b.position) <= 0.01 + 1e-5);
        assert!(a.orientation.angle_between(b.orientation) <= 2f32.to_radians() + 1e-4);
    }
    // Both frames agree through the camera pose.
    let cam = neutral_camera_pose();
    for (c, b) in plan.camera.dense_path.iter().zip(&plan.base.dense_path) {
        assert_pose_close("camera vs base", &(cam * c.pose), &b.pose, 1e-4);
    }

    // The grasp pose comes from the second pass on the moving object alone: the same
    // when only the chosen pair is evaluated (other batch, maybe a separate pass).
    let chosen = (
        result.activated.as_ref().unwrap().index,
        result.associated.as_ref().unwrap().index,
    );
    let only = InferOptions {
        only_pair: Some(chosen),
        ..InferOptions::default()
    };
    let alone = inf.run(gpu, &scene, &only).unwrap();
    assert_eq!(
        alone.candidates.len(),
        2,
        "the pair and its activated object alone"
    );
    assert!(alone.candidates[1].associated.is_none());
    assert_eq!(alone.plan.function, plan.function);
    assert_pose_close(
        "grasp from a separate pass",
        &alone.plan.base.grasp.as_ref().unwrap().pose,
        &plan.base.grasp.as_ref().unwrap().pose,
        1e-4,
    );

    // Deterministic: the same scene gives the same JSON.
    let again = inf.run(gpu, &scene, &InferOptions::default()).unwrap();
    assert_eq!(again.to_json_pretty().unwrap(), text);
    // The network input is the chosen pair, in the base frame (z up: on the table).
    assert_eq!(result.chosen_points.len(), 64);
    assert!(result
        .chosen_points
        .iter()
        .all(|p| (0.6..1.0).contains(&p[2])));
}

#[test]
fn three_objects_and_one_object() {
    let gpu = gpu();
    let inf = inference();
    let mut scene = camera_scene(11, 80);
    let mut third = camera_scene(12, 40).objects.remove(1);
    third.name = "other cup.ply".into();
    for p in &mut third.points {
        p[0] += 0.3;
    }
    scene.objects.push(third);
    let result: InferenceResult = inf.run(gpu, &scene, &InferOptions::default()).unwrap();
    let json: Value = serde_json::to_value(&result).unwrap();
    check_json(&json, 3);

    // One object: its grasp, one state, the path is that pose.
    let single = SceneObjects {
        objects: vec![scene.objects[0].clone()],
        frame: CAMERA_FRAME,
    };
    let result = inf.run(gpu, &single, &InferOptions::default()).unwrap();
    let json: Value = serde_json::to_value(&result).unwrap();
    check_json(&json, 1);
    assert_eq!(result.plan.function, Function::Grasp);
    assert_eq!(result.moving.as_ref().unwrap().name, "bottle.ply");
    assert_eq!(result.plan.base.dense_path.len(), 1);
    assert_eq!(
        result.plan.base.dense_path[0].pose,
        result.plan.base.grasp.as_ref().unwrap().pose
    );

    // A threshold nothing reaches: no feasible pair, no function, empty plan.
    let strict = InferOptions {
        min_function_points: Some(1000),
        ..InferOptions::default()
    };
    let result = inf.run(gpu, &camera_scene(7, 150), &strict).unwrap();
    assert_eq!(result.plan.function, Function::NoFunction);
    assert!(result.moving.is_none() && result.plan.base.dense_path.is_empty());
    assert!(result.candidates.iter().all(|c| c.rank.is_none()));
    check_json(&serde_json::to_value(&result).unwrap(), 2);

    // Bad calls are errors, not panics.
    let empty = SceneObjects {
        objects: vec![],
        frame: CAMERA_FRAME,
    };
    assert!(inf.run(gpu, &empty, &InferOptions::default()).is_err());
    let bad_pair = InferOptions {
        only_pair: Some((0, 0)),
        ..InferOptions::default()
    };
    let e = inf.run(gpu, &scene, &bad_pair).unwrap_err().to_string();
    assert!(e.contains("pair (0, 0)"), "{e}");
}

fn write_ply_xyz(path: &Path, xyz: &[[f32; 3]]) {
    let flat: Vec<f32> = xyz.iter().flatten().copied().collect();
    ply::write_ply_file(
        &ply::PointCloud::from_xyz(&flat),
        ply::Format::BinaryLittleEndian,
        path,
    )
    .unwrap();
}

fn mechknow(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_mechknow"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn cli_end_to_end_with_png() {
    let dir = tempfile::tempdir().unwrap();
    let scene = camera_scene(7, 150);
    let mut clouds = Vec::new();
    for o in &scene.objects {
        let path = dir.path().join(&o.name);
        write_ply_xyz(&path, &o.points);
        clouds.push(path.display().to_string());
    }
    let model = checkpoint().display().to_string();
    let out = dir.path().join("result.json");
    let png = dir.path().join("scene.png");
    let (code, _, stderr) = mechknow(&[
        "infer",
        "--model",
        &model,
        "--cloud",
        &clouds[0],
        "--cloud",
        &clouds[1],
        "--out",
        out.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stderr.contains("adapter:"), "{stderr}");
    let text = std::fs::read_to_string(&out).unwrap();
    let json: Value = serde_json::from_str(&text).unwrap();
    check_json(&json, 2);
    // The same pipeline as the library call, value for value, plus what loading
    // dropped (nothing here).
    let lib = inference()
        .run(gpu(), &scene, &InferOptions::default())
        .unwrap();
    let mut cli = json.clone();
    let input = cli.as_object_mut().unwrap().remove("input").unwrap();
    assert_eq!(
        input,
        serde_json::json!({"dropped_points": 0, "skipped_objects": []})
    );
    let lib_json: Value = serde_json::from_str(&lib.to_json_pretty().unwrap()).unwrap();
    assert!(cli == lib_json, "the CLI and the library call disagree");
    let image = image::open(&png).unwrap().to_rgba8();
    assert_eq!(image.dimensions(), (512, 512));
    // Function points in their class colour, the path in magenta.
    let has = |c: [u8; 3]| image.pixels().any(|p| p.0[..3] == c);
    let function = Function::ALL
        .into_iter()
        .find(|f| f.name() == json["function"].as_str().unwrap())
        .unwrap();
    assert!(
        has(mechknow::render::function_colour(function)),
        "function points drawn"
    );
    assert!(has([190, 0, 190]), "the hand path is drawn");

    // Without --out the JSON goes to stdout; an explicit camera pose is parsed and used.
    let (code, stdout, stderr) = mechknow(&[
        "infer",
        "--model",
        &model,
        "--cloud",
        &clouds[0],
        "--cloud",
        &clouds[1],
        "--camera-pose",
        "-0.0598,0.022,0.9672,-0.5,0.5,-0.5,0.5",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let json: Value = serde_json::from_str(&stdout).unwrap();
    check_json(&json, 2);
    let cam = pose_of(&json["camera_in_base"]);
    assert_pose_close("parsed camera pose", &cam, &neutral_camera_pose(), 1e-3);
}

#[test]
fn cli_bad_inputs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).display().to_string();
    let model = checkpoint().display().to_string();
    let good = camera_scene(3, 30);
    write_ply_xyz(Path::new(&d("a.ply")), &good.objects[0].points);
    write_ply_xyz(Path::new(&d("b.ply")), &good.objects[1].points);
    write_ply_xyz(Path::new(&d("empty.ply")), &[]);
    write_ply_xyz(Path::new(&d("one.ply")), &[[0.0, 0.0, 1.0]]);
    std::fs::write(
        d("nan.pcd"),
        "FIELDS x y z\nPOINTS 3\nDATA ascii\nnan nan nan\nnan 0 0\n0 inf 0\n",
    )
    .unwrap();
    // 8 x 6 depth with no valid depth on the left, a left mask, and a mask of another size.
    image::ImageBuffer::<image::Luma<u16>, _>::from_fn(8, 6, |u, _| {
        image::Luma([if u < 4 { 0 } else { 900 }])
    })
    .save(d("depth.png"))
    .unwrap();
    image::GrayImage::from_fn(8, 6, |u, _| image::Luma([if u < 4 { 255 } else { 0 }]))
        .save(d("left.png"))
        .unwrap();
    image::GrayImage::from_pixel(4, 3, image::Luma([255]))
        .save(d("small.png"))
        .unwrap();
    // Checkpoints: tiny tensors under a lite config claim, and a truncated file.
    let bytes = std::fs::read(checkpoint()).unwrap();
    let mut ckpt = Checkpoint::from_bytes(&bytes, "ok").unwrap();
    ckpt.config.model = mechknow::nn::ModelConfig::preset("lite").unwrap();
    std::fs::write(d("other.safetensors"), ckpt.to_bytes().unwrap()).unwrap();
    std::fs::write(d("cut.safetensors"), &bytes[..bytes.len() / 2]).unwrap();

    let intr = "100,100,4,3";
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (
            vec!["--cloud".into(), d("empty.ply")],
            vec!["empty.ply", "no points"],
        ),
        (
            vec!["--cloud".into(), d("nan.pcd")],
            vec!["nan.pcd", "non-finite"],
        ),
        (
            vec!["--cloud".into(), d("one.ply"), "--cloud".into(), d("a.ply")],
            vec!["one.ply", "1 finite point"],
        ),
        (
            vec![
                "--depth".into(),
                d("depth.png"),
                "--mask".into(),
                d("left.png"),
                "--intrinsics".into(),
                intr.into(),
            ],
            vec!["left.png", "depth"],
        ),
        (
            vec![
                "--depth".into(),
                d("depth.png"),
                "--mask".into(),
                d("small.png"),
                "--intrinsics".into(),
                intr.into(),
            ],
            vec!["small.png", "4x3", "8x6"],
        ),
        (
            vec!["--cloud".into(), d("missing.ply")],
            vec!["missing.ply"],
        ),
    ];
    for (scene_args, expect) in cases {
        let mut args: Vec<String> = vec!["infer".into(), "--model".into(), model.clone()];
        args.extend(scene_args);
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let (code, _, stderr) = mechknow(&refs);
        assert_eq!(code, 1, "{args:?}: {stderr}");
        assert!(
            stderr.contains("error:") && !stderr.contains("panicked"),
            "{stderr}"
        );
        for e in expect {
            assert!(stderr.contains(e), "{args:?}: expected {e:?} in {stderr}");
        }
    }
    for (ckpt, expect) in [
        (d("other.safetensors"), "shape"),
        (d("cut.safetensors"), "cut.safetensors"),
        (d("missing.safetensors"), "missing.safetensors"),
    ] {
        let (code, _, stderr) = mechknow(&[
            "infer",
            "--model",
            &ckpt,
            "--cloud",
            &d("a.ply"),
            "--cloud",
            &d("b.ply"),
        ]);
        assert_eq!(code, 1, "{stderr}");
        assert!(
            stderr.contains(expect) && !stderr.contains("panicked"),
            "{stderr}"
        );
    }
    // The RGB-D input works end to end: two masks on the valid right half.
    image::GrayImage::from_fn(8, 6, |u, v| image::Luma([u8::from(u >= 4 && v < 3) * 255]))
        .save(d("top.png"))
        .unwrap();
    image::GrayImage::from_fn(8, 6, |u, v| image::Luma([u8::from(u >= 4 && v >= 3) * 255]))
        .save(d("bottom.png"))
        .unwrap();
    let (code, stdout, stderr) = mechknow(&[
        "infer",
        "--model",
        &model,
        "--depth",
        &d("depth.png"),
        "--mask",
        &d("top.png"),
        "--mask",
        &d("bottom.png"),
        "--intrinsics",
        intr,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let json: Value = serde_json::from_str(&stdout).unwrap();
    check_json(&json, 2);
    assert_eq!(json["candidates"][0]["activated"]["name"], "top.png");

    // Bad camera pose and usage errors (clap exits 2).
    let (code, _, stderr) = mechknow(&[
        "infer",
        "--model",
        &model,
        "--cloud",
        &d("a.ply"),
        "--camera-pose",
        "0,0,1,0,0,0,0",
    ]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("camera pose"), "{stderr}");
    let (code, _, _) = mechknow(&["infer", "--model", &model]);
    assert_eq!(code, 2);
    let (code, _, _) = mechknow(&[
        "infer",
        "--model",
        &model,
        "--cloud",
        &d("a.ply"),
        "--depth",
        &d("depth.png"),
        "--mask",
        &d("left.png"),
    ]);
    assert_eq!(code, 2);
}

#[test]
fn plan_in_base_frame_matches_the_camera_frame_plan() {
    use mechknow::infer::fusion::{ClassCounts, FusionOutcome, ObjectRole};
    use mechknow::infer::trajectory::{plan, plan_in, PlanFrame, TrajectoryConfig};
    let cam = neutral_camera_pose();
    let pose = |p: [f32; 3], deg: f32| Pose {
        position: Vec3::from(p),
        orientation: Quat::from_rotation_x(deg.to_radians()),
    };
    let states = vec![
        pose([0.6, 0.15, 0.9], 0.0),
        pose([0.6, -0.05, 0.95], 45.0),
        pose([0.6, -0.1, 0.9], 100.0),
    ];
    let grasp = pose([0.62, 0.2, 0.8], 30.0);
    let outcome = |states: Vec<Pose>| FusionOutcome {
        function: Function::Pour,
        class: None,
        counts: ClassCounts::default(),
        moving_object: Some(ObjectRole::Activated),
        states,
        ignored_points: 0,
    };
    let config = TrajectoryConfig::default();
    let in_base = plan_in(
        &outcome(states.clone()),
        Some(&grasp),
        PlanFrame::Base,
        &config,
    )
    .unwrap();
    let to_camera = cam.inverse();
    let camera_states = states.iter().map(|s| to_camera * *s).collect();
    let in_camera = plan(&outcome(camera_states), Some(&(to_camera * grasp)), &config).unwrap();
    // Base-frame inputs are reported unchanged in base_footprint.
    assert_eq!(in_base.base.object_states[1].pose, states[1]);
    assert_eq!(in_base.base.grasp.as_ref().unwrap().pose, grasp);
    for (a, b) in [
        (&in_base.base, &in_camera.base),
        (&in_base.camera, &in_camera.camera),
    ] {
        assert_eq!(a.dense_path.len(), b.dense_path.len());
        for (p, q) in a.dense_path.iter().zip(&b.dense_path) {
            assert_eq!(p.frame, q.frame);
            assert_pose_close("same path from either frame", &p.pose, &q.pose, 1e-4);
        }
    }
}

#[test]
fn argmax_prefers_the_lower_class_and_rejects_nan() {
    use mechknow::infer::run::argmax_labels;
    let logits = [0.0, 2.0, 2.0, 1.0, 0.0, /**/ 5.0, 0.0, 0.0, 0.0, 5.0];
    assert_eq!(argmax_labels(&logits, 5).unwrap(), vec![1, 0]);
    let bad = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0, 0.0];
    assert_eq!(argmax_labels(&bad, 5).unwrap_err(), 1);
}

#[test]
fn choice_picks_the_best_or_a_seeded_random_feasible_pair() {
    use mechknow::infer::run::Choice;
    assert_eq!(Choice::Best.pick(&[]), None);
    assert_eq!(Choice::Random { seed: 3 }.pick(&[]), None);
    // `feasible` is in rank order: best takes the first.
    assert_eq!(Choice::Best.pick(&[4, 1, 2]), Some(4));
    let picks: std::collections::BTreeSet<usize> = (0..64)
        .map(|seed| Choice::Random { seed }.pick(&[4, 1, 2]).unwrap())
        .collect();
    assert_eq!(picks, [1, 2, 4].into(), "every feasible pair can be drawn");
    // Deterministic, and independent of the rank order.
    for seed in 0..8 {
        let c = Choice::Random { seed };
        assert_eq!(c.pick(&[4, 1, 2]), c.pick(&[2, 4, 1]));
    }
}

#[test]
fn every_feasible_pair_has_a_trajectory_and_the_choice_is_recorded() {
    use mechknow::infer::run::Choice;
    let gpu = gpu();
    let inf = inference();
    let mut scene = camera_scene(11, 80);
    let mut third = camera_scene(12, 40).objects.remove(1);
    third.name = "other cup.ply".into();
    for p in &mut third.points {
        p[0] += 0.3;
    }
    scene.objects.push(third);
    let best = inf.run(gpu, &scene, &InferOptions::default()).unwrap();
    let feasible: Vec<usize> = (0..best.candidates.len())
        .filter(|&i| best.candidates[i].feasible)
        .collect();
    assert!(!feasible.is_empty(), "the scene has a feasible pair");
    for (i, c) in best.candidates.iter().enumerate() {
        assert_eq!(c.trajectory.is_some(), c.feasible, "candidate {i}");
        if let Some(t) = &c.trajectory {
            assert_eq!(Some(t.function), c.function);
            assert!(!t.base.dense_path.is_empty() && t.base.grasp.is_some());
        }
    }
    assert_eq!(best.choice, Choice::Best);
    let chosen = best.chosen.unwrap();
    assert_eq!(best.candidates[chosen].rank, Some(1));
    assert_eq!(
        best.candidates[chosen].trajectory.as_ref(),
        Some(&best.plan)
    );
    let json: Value = serde_json::to_value(&best).unwrap();
    assert_eq!(json["choice"]["rule"], "best");
    assert_eq!(json["chosen"], chosen);
    assert!(json["candidates"][chosen]["trajectory"]["base"]["dense_path"].is_array());

    for seed in 0..6 {
        let options = InferOptions {
            choice: Choice::Random { seed },
            ..InferOptions::default()
        };
        let r = inf.run(gpu, &scene, &options).unwrap();
        let i = r.chosen.unwrap();
        assert!(feasible.contains(&i));
        assert_eq!(Some(i), options.choice.pick(&feasible));
        assert_eq!(r.candidates[i].trajectory.as_ref(), Some(&r.plan));
        let c = &r.candidates[i];
        assert_eq!(r.activated.as_ref(), Some(&c.activated));
        assert_eq!(r.associated, c.associated);
        // The candidates themselves do not depend on the choice.
        assert_eq!(r.candidates, best.candidates);
    }

    // The CLI: --choose random --seed S is the library's Random { seed: S }.
    let dir = tempfile::tempdir().unwrap();
    let mut args: Vec<String> = vec![
        "infer".into(),
        "--model".into(),
        checkpoint().display().to_string(),
    ];
    for o in &scene.objects {
        let path = dir.path().join(&o.name);
        write_ply_xyz(&path, &o.points);
        args.extend(["--cloud".into(), path.display().to_string()]);
    }
    args.extend(["--choose", "random", "--seed", "4"].map(String::from));
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, stdout, stderr) = mechknow(&argv);
    assert_eq!(code, 0, "{stderr}");
    let lib = inf
        .run(
            gpu,
            &scene,
            &InferOptions {
                choice: Choice::Random { seed: 4 },
                ..InferOptions::default()
            },
        )
        .unwrap();
    // The CLI adds what loading dropped (`input`); the rest is the library's result.
    let mut cli: Value = serde_json::from_str(&stdout).unwrap();
    cli.as_object_mut().unwrap().remove("input");
    assert!(
        cli == serde_json::from_str::<Value>(&lib.to_json_pretty().unwrap()).unwrap(),
        "the CLI and the library call disagree"
    );
    assert_eq!(
        cli["choice"],
        serde_json::json!({"rule": "random", "seed": 4})
    );
    let (code, _, stderr) = mechknow(&["infer", "--choose", "worst", "--cloud", "x.ply"]);
    assert_ne!(code, 0);
    assert!(
        stderr.contains("worst") && stderr.contains("best"),
        "{stderr}"
    );
}

/// `--grasp-model`: every single-object pass (the single candidates and the grasp
/// pass of the moving object) runs on the grasp network, every pair on the pair
/// network, and their outputs keep candidate order.
#[test]
fn a_grasp_network_runs_every_single_object_pass() {
    use mechknow::infer::candidates::candidates;
    use mechknow::nn::{Model, Parameters};
    let gpu = gpu();
    let pair = inference();
    let config = Checkpoint::load(checkpoint()).unwrap().config.model;
    let other = || {
        let model = Model::new(gpu, &config, &Parameters::init(&config, 99)).unwrap();
        Inference::new(gpu, model).unwrap()
    };
    let both = Inference::load(gpu, checkpoint())
        .unwrap()
        .with_grasp_network(other())
        .unwrap();
    let alone = other();
    let scene = camera_scene(21, 120).transformed(&neutral_camera_pose(), BASE_FRAME);
    let cands = candidates(2);
    assert!(cands.iter().any(|c| c.associated.is_none()));
    let options = InferOptions::default();
    let got = both.evaluate(gpu, &scene, &cands, &options).unwrap();
    let from_pair = pair.evaluate(gpu, &scene, &cands, &options).unwrap();
    let from_grasp = alone.evaluate(gpu, &scene, &cands, &options).unwrap();
    assert_eq!(got.len(), cands.len());
    for (i, c) in cands.iter().enumerate() {
        let want = if c.associated.is_none() {
            &from_grasp[i]
        } else {
            &from_pair[i]
        };
        assert_eq!(&got[i], want, "candidate {i} ({c:?})");
        // The two networks differ, so the routing is seen.
        assert_ne!(from_grasp[i].offsets, from_pair[i].offsets, "candidate {i}");
    }
    // One object: the plan is the grasp network's grasp.
    let single = SceneObjects {
        objects: vec![scene.objects[0].clone()],
        frame: BASE_FRAME,
    };
    let grasp_of = |inf: &Inference| {
        let result = inf.run(gpu, &single, &options).unwrap();
        assert_eq!(result.plan.function, Function::Grasp);
        result.plan.base.grasp.unwrap().pose
    };
    assert_eq!(grasp_of(&both), grasp_of(&alone));
    assert_ne!(grasp_of(&both), grasp_of(pair));

    // A grasp network whose classes the pair network lacks, or one with a grasp
    // network of its own, is refused.
    let mut six = config.clone();
    six.classes = 6;
    let mut vocabulary = mechknow::vocab::Vocabulary::default();
    vocabulary.functions.push("contain".into());
    vocabulary.like.insert("contain".into(), Function::Support);
    let model = Model::new(gpu, &six, &Parameters::init(&six, 1)).unwrap();
    let contain = Inference::with_vocabulary(gpu, model, vocabulary).unwrap();
    let e = Inference::load(gpu, checkpoint())
        .unwrap()
        .with_grasp_network(contain)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("grasp network") && e.contains("contain"), "{e}");
    let nested = other().with_grasp_network(other()).unwrap();
    let e = other()
        .with_grasp_network(nested)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("of its own"), "{e}");
    // A missing file names the flag.
    let e = Inference::load_with_grasp(gpu, checkpoint(), Some(Path::new("/nonexistent.st")))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("--grasp-model /nonexistent.st"), "{e}");
}
