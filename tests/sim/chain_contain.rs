//! The few-shot contain task end to end: fusion of an added class by its built-in
//! rule, `mechknow infer` on a six-class checkpoint, `mechknow chain contain` with its
//! errors, the drawer-axis estimate and the open drawer's crop box.

use std::path::{Path, PathBuf};

use crate::common::{gpu, mechknow, Rng};
use glam::{Quat, Vec3};
use mechknow::data::shard::SceneSet;
use mechknow::infer::chain::{
    open_drawer_box, pull_direction, relief_centroid, ChainError, HandleFit, RELIEF_MIN_POINTS,
};
use mechknow::infer::fusion::{fuse, fuse_with, FusionConfig};
use mechknow::infer::trajectory::{plan_in, PlanFrame, TrajectoryConfig};
use mechknow::infer::{
    neutral_camera_pose, InferError, NetworkOutput, ObjectRole, PlanResult, Pose,
};
use mechknow::io::ply::{self, Format};
use mechknow::train::run::{self, LAST_CHECKPOINT};
use mechknow::train::{TrainConfig, TrainOptions};
use mechknow::vocab::{Function, Vocabulary};

const TINY: &str = include_str!("../../assets/configs/tiny.toml");

fn contain_vocabulary() -> Vocabulary {
    let mut v = Vocabulary::default();
    v.functions.push("contain".into());
    v.like.insert("contain".into(), Function::Support);
    v
}

/// A drawer (activated) of 200 points, `drawer_contain` of them labelled contain
/// (class 5) at x = 1, and a case (associated) of 100 points at x = -1, all contain.
fn drawer_and_case(drawer_contain: usize) -> NetworkOutput {
    let mut points = Vec::new();
    let mut labels = Vec::new();
    for i in 0..200 {
        let t = i as f32 / 200.0;
        let inside = i < drawer_contain;
        points.push([1.0 + 0.1 * t, 0.0, if inside { 0.2 } else { 0.6 }, 1.0]);
        labels.push(if inside { 5 } else { 0 });
    }
    for i in 0..100 {
        points.push([-1.0, 0.01 * i as f32, 0.5, 0.0]);
        labels.push(5);
    }
    NetworkOutput {
        points,
        labels,
        offsets: [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]; 3],
    }
}

#[test]
fn an_added_class_is_fused_by_its_rule_and_keeps_its_name() {
    let vocab = contain_vocabulary();
    let cfg = FusionConfig::default();
    let out = drawer_and_case(150);
    let f = fuse_with(&out, &cfg, &vocab).unwrap();
    // Support's rule: the case (associated) moves; S1 on the case, S2/S3 on the drawer.
    assert_eq!(f.function, Function::Support);
    assert_eq!(
        f.class.as_ref().map(|c| (c.id, c.name.as_str())),
        Some((5, "contain"))
    );
    assert_eq!(f.moving_object, Some(ObjectRole::Associated));
    assert_eq!(f.counts.added.get("contain"), Some(&250));
    assert_eq!(f.counts.function_points(), 250);
    assert!(
        (f.states[0].position.x + 1.0).abs() < 1e-5,
        "{:?}",
        f.states[0]
    );
    for s in &f.states[1..] {
        // The drawer's contain points only (z = 0.2), not its other points.
        assert!(
            s.position.x > 1.0 && (s.position.z - 0.2).abs() < 1e-5,
            "{s:?}"
        );
    }
    // The built-in vocabulary cannot read class 5.
    assert!(matches!(
        fuse(&out, &cfg),
        Err(InferError::InvalidClassId { id: 5, .. })
    ));
    // No contain point on the drawer: S2 has no anchor, named by the class.
    let e = fuse_with(&drawer_and_case(0), &cfg, &vocab).unwrap_err();
    assert_eq!(
        e,
        InferError::EmptyClassPart {
            class: "contain".into(),
            object: ObjectRole::Activated,
            state: 2
        }
    );

    // The plan's JSON names the class, records its rule and reads back.
    let grasp = Pose::new(Vec3::new(-1.0, 0.0, 0.6), Quat::IDENTITY, "g").unwrap();
    let plan = plan_in(
        &f,
        Some(&grasp),
        PlanFrame::Base,
        &TrajectoryConfig::default(),
    )
    .unwrap();
    let v = serde_json::to_value(&plan).unwrap();
    assert_eq!(v["function"], "contain");
    assert_eq!(v["rule"], "support");
    assert_eq!(v["class_id"], 5);
    assert_eq!(v["counts"]["contain"], 250);
    let back: PlanResult = serde_json::from_value(v).unwrap();
    assert_eq!(back, plan);
    // A built-in plan's JSON is unchanged: no rule, no class id.
    let mut pour = drawer_and_case(150);
    pour.labels
        .iter_mut()
        .for_each(|l| *l = 2 * u8::from(*l == 5));
    let p = fuse(&pour, &cfg).unwrap();
    let plan = plan_in(
        &p,
        Some(&grasp),
        PlanFrame::Base,
        &TrajectoryConfig::default(),
    )
    .unwrap();
    let v = serde_json::to_value(&plan).unwrap();
    assert_eq!(
        (v["function"].as_str(), v.get("rule")),
        (Some("pour"), None)
    );
}

// ---- Synthetic clouds (base_footprint), written in the camera frame. ----

fn grid(lo: [f32; 3], hi: [f32; 3], step: f32, out: &mut Vec<[f32; 3]>) {
    let n = |a: usize| ((hi[a] - lo[a]) / step).round() as usize + 1;
    for i in 0..n(0) {
        for j in 0..n(1) {
            for k in 0..n(2) {
                out.push([
                    lo[0] + i as f32 * step,
                    lo[1] + j as f32 * step,
                    lo[2] + k as f32 * step,
                ]);
            }
        }
    }
}

/// The closed cabinet: front face at x = 1 facing the robot (-x), top face, handle
/// bar at x = 0.96.
fn closed_drawer() -> Vec<[f32; 3]> {
    let mut p = Vec::new();
    grid([1.0, -0.2, 0.3], [1.0, 0.2, 0.6], 0.02, &mut p);
    grid([1.02, -0.2, 0.6], [1.4, 0.2, 0.6], 0.02, &mut p);
    grid([0.96, -0.08, 0.45], [0.96, 0.08, 0.45], 0.01, &mut p);
    p
}

/// The same cabinet with the drawer pulled out by 0.25 m.
fn open_drawer() -> Vec<[f32; 3]> {
    let mut p = Vec::new();
    grid([1.0, -0.2, 0.3], [1.0, 0.2, 0.6], 0.02, &mut p);
    grid([1.02, -0.2, 0.6], [1.4, 0.2, 0.6], 0.02, &mut p);
    grid([0.77, -0.16, 0.33], [0.99, 0.16, 0.33], 0.02, &mut p);
    grid([0.77, -0.17, 0.35], [0.99, -0.17, 0.45], 0.02, &mut p);
    grid([0.77, 0.17, 0.35], [0.99, 0.17, 0.45], 0.02, &mut p);
    grid([0.75, -0.18, 0.32], [0.75, 0.18, 0.58], 0.02, &mut p);
    grid([0.71, -0.08, 0.45], [0.71, 0.08, 0.45], 0.01, &mut p);
    p
}

fn case_cloud() -> Vec<[f32; 3]> {
    let mut p = Vec::new();
    grid([0.6, 0.4, 0.4], [0.76, 0.46, 0.44], 0.02, &mut p);
    p
}

fn write_camera_ply(path: &Path, base: &[[f32; 3]]) -> PathBuf {
    let to_camera = neutral_camera_pose().inverse();
    let xyz: Vec<f32> = base
        .iter()
        .flat_map(|p| to_camera.transform_point(Vec3::from(*p)).to_array())
        .collect();
    ply::write_ply_file(
        &ply::PointCloud::from_xyz(&xyz),
        Format::BinaryLittleEndian,
        path,
    )
    .unwrap();
    path.to_path_buf()
}

/// A cabinet front at x = 1 (outward -x) with its top behind it, and a finger pocket
/// 12 x 3.5 cm recessed 9 mm into the front about (y, z) = (0, 0.5375).
fn front_with_pocket(pocket: bool) -> Vec<[f32; 3]> {
    let mut front = Vec::new();
    grid([1.0, -0.2, 0.3], [1.0, 0.2, 0.6], 0.005, &mut front);
    let in_pocket = |p: &[f32; 3]| pocket && p[1].abs() <= 0.06 && (0.52..=0.555).contains(&p[2]);
    let mut cloud: Vec<[f32; 3]> = front
        .into_iter()
        .map(|p| {
            if in_pocket(&p) {
                [1.009, p[1], p[2]]
            } else {
                p
            }
        })
        .collect();
    grid([1.02, -0.2, 0.6], [1.4, 0.2, 0.6], 0.02, &mut cloud);
    cloud
}

#[test]
fn the_handle_fit_moves_the_grasp_into_the_pocket_or_onto_the_bar_beside_it() {
    let (u, face) = (Vec3::NEG_X, Vec3::new(1.0, 0.0, 0.45));
    let cloud = front_with_pocket(true);
    assert!(
        pull_direction(&cloud, Vec3::new(1.0, 0.0, 0.5))
            .unwrap()
            .distance(u)
            < 1e-3
    );
    // A network grasp 2 cm below the pocket and 1.5 cm aside, on the flat front.
    let guess = Vec3::new(1.0, 0.015, 0.52 - 0.005);
    let c = relief_centroid(&cloud, guess, u, face).unwrap();
    assert!(
        c.x > 1.008,
        "the fit lies in the pocket, not on the front: {c}"
    );
    assert!((c.z - 0.5375).abs() < 0.01, "{c}");
    assert!(c.y.abs() < 0.03, "{c}");
    // A flat front has no relief: the network's grasp stays.
    assert_eq!(
        relief_centroid(&front_with_pocket(false), guess, u, face),
        None
    );
    // Relief too far across is not this handle's.
    let far = Vec3::new(1.0, 0.15, 0.4);
    assert_eq!(relief_centroid(&cloud, far, u, face), None);
    // A bar 3.5 cm out of the front, 12 cm long at z = 0.45.
    let mut with_bar = front_with_pocket(false);
    grid(
        [0.965, -0.06, 0.45],
        [0.965, 0.06, 0.45],
        0.005,
        &mut with_bar,
    );
    let c = relief_centroid(&with_bar, Vec3::new(1.0, 0.01, 0.46), u, face).unwrap();
    assert!(
        (c.x - 0.965).abs() < 1e-4 && (c.z - 0.45).abs() < 1e-4,
        "{c}"
    );
    // Fewer relief points than the minimum are noise.
    let mut speck = front_with_pocket(false);
    speck.extend((0..RELIEF_MIN_POINTS - 1).map(|i| [0.99, 0.001 * i as f32, 0.45]));
    assert_eq!(
        relief_centroid(&speck, Vec3::new(1.0, 0.0, 0.45), u, face),
        None
    );
    assert_eq!("network".parse::<HandleFit>(), Ok(HandleFit::Network));
    assert_eq!(HandleFit::default(), HandleFit::Relief);
    assert!("knob".parse::<HandleFit>().is_err());
}

#[test]
fn the_drawer_axis_and_the_crop_box_follow_the_cabinet() {
    let closed = closed_drawer();
    let handle = Vec3::new(0.96, 0.0, 0.45);
    let u = pull_direction(&closed, handle).unwrap();
    assert!(u.distance(Vec3::NEG_X) < 1e-3, "{u}");

    // A wide, shallow cabinet turned by 30 degrees with its handle off-centre: the
    // direction from the centroid to the handle is off the axis, the front's normal
    // is not.
    let yaw = Quat::from_rotation_z(30f32.to_radians());
    let mut wide = Vec::new();
    grid([1.0, -0.4, 0.3], [1.0, 0.4, 0.6], 0.02, &mut wide);
    grid([1.02, -0.4, 0.6], [1.2, 0.4, 0.6], 0.02, &mut wide);
    let wide: Vec<[f32; 3]> = wide
        .iter()
        .map(|p| (yaw * Vec3::from(*p)).to_array())
        .collect();
    let off_centre = yaw * Vec3::new(0.96, 0.05, 0.45);
    let u = pull_direction(&wide, off_centre).unwrap();
    let want = yaw * Vec3::NEG_X;
    assert!(u.distance(want) < 1e-3, "{u} vs {want}");
    let centroid = wide.iter().map(|p| Vec3::from(*p)).sum::<Vec3>() / wide.len() as f32;
    let guess = (off_centre - centroid).truncate().normalize().extend(0.0);
    assert!(
        guess.angle_between(want) > 0.3,
        "the test's guess is off the axis"
    );
    // A handle far above the cabinet has no front face next to it.
    let e = pull_direction(&closed, Vec3::new(1.11, 0.0, 0.9)).unwrap_err();
    assert!(e.to_string().contains("no vertical face"), "{e}");
    assert!(e.to_string().contains("--pull-direction"), "{e}");
    // A front alone (no top or side behind it) has no known outward side.
    let mut front = Vec::new();
    grid([1.0, -0.2, 0.3], [1.0, 0.2, 0.6], 0.02, &mut front);
    let e = pull_direction(&front, handle).unwrap_err();
    assert!(e.to_string().contains("outward side is unknown"), "{e}");

    // The box the pull exposes: the drawer in front of the face, not the face.
    let b = open_drawer_box(&closed, handle, Vec3::NEG_X, 0.25).unwrap();
    assert!(
        b.contains([0.85, 0.0, 0.33]) && b.contains([0.71, 0.0, 0.45]),
        "{b:?}"
    );
    assert!(
        !b.contains([1.0, 0.0, 0.45]),
        "the cabinet face is cropped away: {b:?}"
    );
    assert!(
        !b.contains([0.6, 0.0, 0.45]),
        "nothing far beyond the handle: {b:?}"
    );
    assert!((b.yaw_deg.abs() - 180.0).abs() < 1e-3, "{b:?}");
}

/// A catalogue-sized cabinet (0.44 m wide, 0.40 m deep, 0.20 m tall, front at y =
/// 0.40) as a camera in front, above and to its right sees it: the front, the top and
/// the +x side on a 1 cm grid, with up to 2 mm of noise.
fn cabinet_view() -> Vec<[f32; 3]> {
    let (w, d, h) = (0.44, 0.40, 0.20);
    let mut p = Vec::new();
    grid([0.0, d, 0.0], [w, d, h], 0.01, &mut p);
    grid([0.0, 0.0, h], [w, d, h], 0.01, &mut p);
    grid([w, 0.0, 0.0], [w, d, h], 0.01, &mut p);
    let mut rng = Rng::new(3);
    p.iter()
        .map(|q| std::array::from_fn(|i| q[i] + rng.uniform(-0.002, 0.002)))
        .collect()
}

#[test]
fn the_drawer_axis_is_the_front_faces_normal_whatever_the_view() {
    // Turned and moved as a scene places it.
    let yaw = Quat::from_rotation_z(-70f32.to_radians());
    let at = Vec3::new(0.6, -0.3, 0.4);
    let cloud: Vec<[f32; 3]> = cabinet_view()
        .iter()
        .map(|p| (yaw * Vec3::from(*p) + at).to_array())
        .collect();
    let outward = yaw * Vec3::Y;
    // Such a view is an L in plan: its horizontal principal axes are turned about 28
    // degrees from the cabinet's width and depth (snapping to them, the estimate
    // was that far off the drawer's axis).
    let c = cloud.iter().map(|p| Vec3::from(*p)).sum::<Vec3>() / cloud.len() as f32;
    let (mut sxx, mut sxy, mut syy) = (0f32, 0f32, 0f32);
    for p in &cloud {
        let (dx, dy) = (p[0] - c.x, p[1] - c.y);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let major = Vec3::new(theta.cos(), theta.sin(), 0.0);
    let off_pca = major.dot(outward).abs().acos().to_degrees();
    let off_pca = off_pca.min(90.0 - off_pca);
    assert!(
        off_pca > 20.0,
        "the view's principal axes are {off_pca} deg off"
    );

    // The handle 3 cm in front of the front's centre, and off it by a few
    // centimetres (a network's grasp): within a degree of the axis.
    let handle = yaw * Vec3::new(0.22, 0.43, 0.10) + at;
    let across = yaw * Vec3::X;
    for off in [
        Vec3::ZERO,
        across * 0.06,
        -across * 0.06,
        Vec3::NEG_Z * 0.04,
        outward * 0.03,
    ] {
        let u = pull_direction(&cloud, handle + off).unwrap();
        let err = u.angle_between(outward).to_degrees();
        assert!(
            err < 1.0,
            "handle off by {off}: {u} is {err} deg off {outward}"
        );
        assert!(u.z.abs() < 1e-6, "{u}");
    }
}

/// All-contain scenes (every point class 5): a few steps make a six-class tiny
/// network that predicts contain, which is all the pipeline needs to be exercised.
fn contain_scenes(count: usize, n: usize, seed: u64) -> SceneSet {
    let mut rng = Rng::new(seed);
    let mut set = SceneSet {
        num_points: n,
        ..SceneSet::default()
    };
    for s in 0..count {
        for i in 0..n {
            let activated = i < n / 2;
            let x = rng.uniform(0.0, 0.3) + if activated { 0.8 } else { 0.5 };
            set.points.extend([
                x,
                rng.uniform(-0.2, 0.4),
                rng.uniform(0.3, 0.6),
                f32::from(u8::from(activated)),
            ]);
            set.labels.push(5);
        }
        let pose: Vec<f32> = (0..21)
            .map(|k| if k % 7 == 6 { 1.0 } else { 0.0 })
            .collect();
        set.states.extend(&pose);
        set.offsets.extend(&pose);
        set.function.push(5);
        set.instances.push(format!("drawer{s}+case{s}"));
    }
    set
}

fn train_tiny(dir: &Path, vocabulary: Option<Vocabulary>) -> PathBuf {
    let classes = vocabulary.as_ref().map_or(5, Vocabulary::classes);
    let o: Vec<String> = [
        "epochs=4".to_string(),
        "batch=4".into(),
        "learning_rate=0.02".into(),
        "min_function_points=8".into(),
        format!("model.classes={classes}"),
    ]
    .to_vec();
    let cfg = TrainConfig::from_toml_str(TINY, "tiny.toml", &o).unwrap();
    // A five-class network learns support instead (only its vocabulary matters).
    let class = if classes == 5 { 4 } else { 5 };
    let relabel = |mut set: SceneSet| {
        set.labels.iter_mut().for_each(|l| *l = class);
        set.function.iter_mut().for_each(|f| *f = class);
        set
    };
    let (train, val) = (
        relabel(contain_scenes(8, 64, 1)),
        relabel(contain_scenes(2, 64, 2)),
    );
    let options = TrainOptions {
        progress: false,
        vocabulary,
        ..TrainOptions::default()
    };
    run::train(gpu(), &cfg, &train, &val, dir, &options).unwrap();
    dir.join(LAST_CHECKPOINT)
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn infer_and_the_contain_chain_run_on_a_six_class_checkpoint() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let model = train_tiny(&d.join("six"), Some(contain_vocabulary()));
    let drawer = write_camera_ply(&d.join("drawer.ply"), &closed_drawer());
    let open = write_camera_ply(&d.join("drawer_open.ply"), &open_drawer());
    let case = write_camera_ply(&d.join("case.ply"), &case_cloud());

    // `infer` on (open drawer, case): the added class decides, named as itself.
    let json = d.join("infer.json");
    let png = d.join("infer.png");
    let out = mechknow()
        .args(["infer", "--model"])
        .arg(&model)
        .arg("--cloud")
        .arg(&open)
        .arg("--cloud")
        .arg(&case)
        .arg("--out")
        .arg(&json)
        .arg("--png")
        .arg(&png)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["function"], "contain", "{v}");
    assert_eq!(v["rule"], "support");
    assert_eq!(
        v["moving"]["name"], "case.ply",
        "support's rule: the case moves"
    );
    assert!(v["counts"]["contain"].as_u64().unwrap() > 0);
    let text = mechknow::render::png_text(&std::fs::read(&png).unwrap());
    let legend = text
        .iter()
        .find(|(k, _)| k == "legend")
        .map(|(_, t)| t.clone());
    assert!(
        legend.as_deref().unwrap_or("").contains("5 contain"),
        "{text:?}"
    );

    // The chain, axis given (the tiny network's grasp is not a trained handle grasp).
    let dir = d.join("chain");
    let chain = |extra: &[&str], open_drawer: Option<&Path>, model: &Path| {
        let mut c = mechknow();
        c.args(["chain", "contain", "--model"])
            .arg(model)
            .arg("--drawer")
            .arg(&drawer)
            .arg("--case")
            .arg(&case)
            .arg("--out")
            .arg(&dir)
            .args(extra);
        if let Some(o) = open_drawer {
            c.arg("--open-drawer").arg(o);
        }
        c.output().unwrap()
    };
    let out = chain(
        &["--open-distance", "0.25", "--pull-direction", "-1,0,0"],
        Some(&open),
        &model,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("chain.json")).unwrap()).unwrap();
    assert_eq!(v["task"], "contain");
    assert_eq!(v["pull_axis"]["source"], "given");
    assert_eq!(v["grasp_drawer"]["function"], "grasp");
    assert_eq!(v["contain"]["function"], "contain");
    assert_eq!(v["contain"]["moving"]["name"], "case.ply");
    let kept = v["crop"]["kept_points"].as_u64().unwrap();
    let input = v["crop"]["input_points"].as_u64().unwrap();
    assert!(kept >= 10 && kept < input, "{kept} of {input}");
    // Opening: from the drawer grasp 0.25 m along -x; closing: back to it.
    let pos = |p: &serde_json::Value| -> Vec3 {
        let a: Vec<f32> = p["position"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect();
        Vec3::new(a[0], a[1], a[2])
    };
    let grasp = pos(&v["grasp_drawer"]["base"]["grasp"]);
    let opened = pos(v["open"]["base"]["dense_path"]
        .as_array()
        .unwrap()
        .last()
        .unwrap());
    assert!((opened - grasp).distance(Vec3::new(-0.25, 0.0, 0.0)) < 1e-5);
    let closed = pos(v["close"]["base"]["dense_path"]
        .as_array()
        .unwrap()
        .last()
        .unwrap());
    assert!(closed.distance(grasp) < 1e-5);
    assert_eq!(
        v["open"]["base"]["dense_path"].as_array().unwrap().len(),
        26
    );
    assert_eq!(
        v["close"]["camera"]["dense_path"][0]["frame"],
        "head_rgbd_sensor_link"
    );
    let text = mechknow::render::png_text(&std::fs::read(dir.join("chain.png")).unwrap());
    assert!(
        text.iter()
            .any(|(k, t)| k == "legend" && t.contains("5 contain")),
        "{text:?}"
    );

    // Errors, each naming the problem; no GPU work needed for most.
    let fails = |out: std::process::Output, want: &str| {
        assert!(!out.status.success(), "expected failure: {want}");
        let e = stderr(&out);
        assert!(e.contains(want), "want '{want}' in: {e}");
    };
    fails(chain(&[], None, &model), "--open-drawer FILE is required");
    for bad in ["0", "-0.1", "5", "nan"] {
        fails(
            chain(&["--open-distance", bad], Some(&open), &model),
            "--open-distance",
        );
    }
    let empty = d.join("empty.ply");
    ply::write_ply_file(&ply::PointCloud::from_xyz(&[]), Format::Ascii, &empty).unwrap();
    fails(chain(&[], Some(&empty), &model), "no points");
    fails(
        chain(&[], Some(&d.join("missing.ply")), &model),
        "missing.ply",
    );
    // An open-drawer cloud 3 m away: the crop keeps nothing.
    let far: Vec<[f32; 3]> = open_drawer()
        .iter()
        .map(|p| [p[0], p[1] + 3.0, p[2]])
        .collect();
    let far = write_camera_ply(&d.join("far.ply"), &far);
    fails(
        chain(&["--pull-direction", "-1,0,0"], Some(&far), &model),
        "no point of the cloud",
    );
    // A model without contain.
    let five = train_tiny(&d.join("five"), None);
    fails(chain(&[], Some(&open), &five), "have no 'contain'");
    // `--grasp-model` runs the closed drawer's pass on that network: the five-class one
    // labels every point support, the six-class one contain; `none` is --model again.
    let drawer_counts = |grasp: &str| {
        let out = chain(
            &[
                "--open-distance",
                "0.25",
                "--pull-direction",
                "-1,0,0",
                "--grasp-model",
                grasp,
            ],
            Some(&open),
            &model,
        );
        assert!(out.status.success(), "{}", stderr(&out));
        let v: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("chain.json")).unwrap()).unwrap();
        let count = |class: &str| v["grasp_drawer"]["counts"][class].as_u64().unwrap_or(0);
        (count("support"), count("contain"))
    };
    let (support, contain) = drawer_counts(five.to_str().unwrap());
    assert!(
        support > 0 && contain == 0,
        "{support} support, {contain} contain"
    );
    let (support, contain) = drawer_counts("none");
    assert!(
        support == 0 && contain > 0,
        "{support} support, {contain} contain"
    );
    fails(
        chain(
            &[
                "--grasp-model",
                d.join("missing.safetensors").to_str().unwrap(),
            ],
            Some(&open),
            &model,
        ),
        "--grasp-model",
    );
}

/// A contain decision without anchors reaches the user as the pair's own error,
/// not only as counts that look like a contain decision.
#[test]
fn a_failed_contain_step_names_the_pairs_error() {
    let counts = r#"{"no_function":10,"contain":2390}"#.to_string();
    let with = ChainError::NotContain {
        decided: "no_function".into(),
        counts: counts.clone(),
        why: Some("contain: no points of that class on the Activated object".into()),
    }
    .to_string();
    assert!(
        with.contains("step 4") && with.contains("the pair failed: contain: no points"),
        "{with}"
    );
    let without = ChainError::NotContain {
        decided: "no_function".into(),
        counts,
        why: None,
    }
    .to_string();
    assert!(
        without.contains("check the crop") && !without.contains("the pair failed"),
        "{without}"
    );
}
