//! Contain success, geometric: the ground-truth goal of the contain rule puts the case
//! in the open drawer, which then closes; shifted 10 cm along the drawer or down it
//! fails (across, a wide drawer still holds it). Then the contain trials of
//! `mechknow success --task contain` on a tiny generated dataset: the closed twin of
//! an open drawer, truth plans, a shifted goal, an untrained network and bad input.

use crate::common;
use glam::{Quat, Vec3};
use mechknow::data::catalogue::{drawer_opening, instance, open_instance};
use mechknow::data::config::PourApproach;
use mechknow::data::pairs::{PairType, CONTAIN_PAIR_TYPES};
use mechknow::data::shard::Split;
use mechknow::data::states::{state_poses, ObjectGeometry, PlacedObject, Placement};
use mechknow::data::{Category, Function, LabelledCloud, Mesh, Part};
use mechknow::infer::fusion::ObjectRole;
use mechknow::infer::run::Inference;
use mechknow::infer::Pose;
use mechknow::sim::contain::{
    case_pose_from_state, closed_in_open_frame, contain, released_in_drawer, transit, ChainClouds,
    TRANSIT_CLEARANCE_M,
};
use mechknow::sim::tasks::HandPath;
use mechknow::sim::trials::{self, NetworkPlanner};
use mechknow::sim::{Method, SuccessOptions, Task};

const SEED: u64 = 11;

/// The mesh's triangle corners with their triangles' parts: exact part bounds.
fn corners(mesh: &Mesh) -> LabelledCloud {
    let mut c = LabelledCloud::default();
    for (tri, part) in mesh.triangles.iter().zip(&mesh.triangle_parts) {
        for &i in tri {
            c.points.push(mesh.positions[i as usize]);
            c.parts.push(*part);
        }
    }
    c
}

/// The case's mesh pose (in the drawer's frame) at the contain rule's goal state S3,
/// both objects placed as generated in their own frames.
fn goal(drawer: &Mesh, case: &Mesh) -> Pose {
    let (gd, gc) = (
        ObjectGeometry::from_cloud(&corners(drawer)).unwrap(),
        ObjectGeometry::from_cloud(&corners(case)).unwrap(),
    );
    let at_origin = Placement {
        scale: 1.0,
        yaw: 0.0,
        translation: [0.0; 3],
    };
    let placed = |category, geometry| PlacedObject {
        category,
        has_handle: false,
        geometry,
        placement: at_origin,
    };
    let s = state_poses(
        &CONTAIN_PAIR_TYPES[2],
        &[placed(Category::Drawer, &gd), placed(Category::Case, &gc)],
        PourApproach::XSides,
    )
    .unwrap();
    let [x, y, z, qx, qy, qz, qw] = s[2];
    // The state places the case's centroid; its mesh frame follows.
    case_pose_from_state(
        Vec3::new(x, y, z),
        Quat::from_xyzw(qx, qy, qz, qw),
        Vec3::from(gc.whole.centroid),
    )
}

/// The lowest up-facing `DrawerInterior` triangle: the top of the drawer's floor.
fn floor_top(drawer: &Mesh) -> f32 {
    drawer
        .triangles
        .iter()
        .zip(&drawer.triangle_parts)
        .filter(|(_, p)| **p == Part::DrawerInterior)
        .filter_map(|(t, _)| {
            let [a, b, c] = t.map(|i| Vec3::from(drawer.positions[i as usize]));
            ((b - a).cross(c - a).normalize().z > 0.99).then_some(a.z)
        })
        .fold(f32::INFINITY, f32::min)
}

#[test]
fn the_interior_starts_at_the_floor_top() {
    // The rule stands the case on the interior's lowest point, so that point must be
    // the floor's top, not the front's inner face below it (hidden by the floor).
    for d in 0..3 {
        let drawer = open_instance(Category::Drawer, d, SEED).unwrap();
        let gd = ObjectGeometry::from_cloud(&corners(&drawer)).unwrap();
        let lowest = gd.part(Part::DrawerInterior).unwrap().min[2];
        assert!(
            (floor_top(&drawer) - lowest).abs() < 1e-5,
            "{}",
            drawer.name
        );
    }
}

#[test]
fn the_contain_goal_succeeds_and_shifted_it_fails() {
    for (d, c) in [(0, 0), (1, 1), (2, 0)] {
        let drawer = open_instance(Category::Drawer, d, SEED).unwrap();
        let case = instance(Category::Case, c, SEED).unwrap();
        let opening = drawer_opening(d, SEED) as f32;
        let pose = goal(&drawer, &case);
        let verdict = contain(&drawer, opening, &case, &pose).unwrap();
        assert_eq!(verdict, Ok(()), "{} with {}", drawer.name, case.name);

        let shifted = |by: Vec3| Pose {
            position: pose.position + by,
            ..pose
        };
        for (by, kind) in [
            (Vec3::NEG_Y * 0.1, "outside drawer"),
            (Vec3::Y * 0.1, "outside drawer"),
            (Vec3::NEG_Z * 0.1, "outside drawer"),
        ] {
            let v = contain(&drawer, opening, &case, &shifted(by)).unwrap();
            assert_eq!(
                v.as_ref().map_err(|c| c.kind),
                Err(kind),
                "{} shifted by {by}: {v:?}",
                drawer.name
            );
        }
        // Sunk a few millimetres into the floor (below the interior, through the
        // mesh) fails; raised a few millimetres it still rests in the drawer.
        let v = contain(&drawer, opening, &case, &shifted(Vec3::NEG_Z * 0.004)).unwrap();
        let kind = v.map_err(|c| c.kind).unwrap_err();
        assert!(
            ["intersects drawer", "outside drawer"].contains(&kind),
            "{}: {kind}",
            drawer.name
        );
        let v = contain(&drawer, opening, &case, &shifted(Vec3::Z * 0.003)).unwrap();
        assert_eq!(v, Ok(()), "{} raised 3 mm", drawer.name);
        // Pushed back until the case meets the cabinet's back panel (the mesh's
        // lowest y, the panel 8-18 mm thick): the closing check fails.
        let back = drawer
            .positions
            .iter()
            .map(|p| p[1])
            .fold(f32::INFINITY, f32::min);
        let to_back = pose.position.y - (back + 0.006);
        let v = contain(&drawer, to_back, &case, &pose).unwrap();
        assert_eq!(
            v.map_err(|c| c.kind),
            Err("blocks closing"),
            "{}",
            drawer.name
        );
    }
    // A closed drawer has no exposed interior.
    let closed = instance(Category::Drawer, 0, SEED).unwrap();
    let case = instance(Category::Case, 0, SEED).unwrap();
    let e = contain(&closed, 0.2, &case, &Pose::IDENTITY).unwrap_err();
    assert!(e.to_string().contains("no DrawerInterior"), "{e}");
    let drawer = open_instance(Category::Drawer, 0, SEED).unwrap();
    assert!(contain(&drawer, 0.0, &case, &Pose::IDENTITY).is_err());
}

/// Scene points `[x, y, z, activated]` on a grid of `step` over `lo..hi`.
fn box_points(lo: Vec3, hi: Vec3, step: f32, activated: bool, out: &mut Vec<f32>) {
    let n = |a: f32, b: f32| ((b - a) / step).round() as usize + 1;
    for i in 0..n(lo.x, hi.x) {
        for j in 0..n(lo.y, hi.y) {
            for k in 0..n(lo.z, hi.z) {
                let p = lo + Vec3::new(i as f32, j as f32, k as f32) * step;
                out.extend([p.x, p.y, p.z, f32::from(u8::from(activated))]);
            }
        }
    }
}

#[test]
fn the_contain_carry_passes_over_the_cabinet_and_out_from_under_it() {
    // A cabinet 0.4 m square standing at z 0.5..0.7 as a camera sees it: its top and
    // its front (y = 0.4); the drawer pulled out in front of it, its goal there.
    let mut drawer = Vec::new();
    box_points(
        Vec3::new(0.0, 0.0, 0.7),
        Vec3::new(0.4, 0.4, 0.7),
        0.02,
        true,
        &mut drawer,
    );
    box_points(
        Vec3::new(0.0, 0.4, 0.5),
        Vec3::new(0.4, 0.4, 0.7),
        0.02,
        true,
        &mut drawer,
    );
    let top = 0.7;
    let pose = |p: Vec3| Pose {
        position: p,
        orientation: Quat::IDENTITY,
    };
    let (middle, goal) = (Vec3::new(0.2, 0.6, 0.68), Vec3::new(0.2, 0.6, 0.53));
    // Behind the cabinet at its height, and under it.
    for (start, under) in [
        (Vec3::new(0.2, -0.25, 0.52), false),
        (Vec3::new(0.2, 0.15, 0.2), true),
    ] {
        let mut points = drawer.clone();
        box_points(
            start - Vec3::new(0.08, 0.02, 0.02),
            start + Vec3::new(0.08, 0.02, 0.02),
            0.01,
            false,
            &mut points,
        );
        let t = transit(&points, start).unwrap();
        // Zero pad points (`padding = "zeros"`) are no object's: the same transit.
        let mut padded = points.clone();
        padded.extend([0.0; 4 * 40]);
        let p = transit(&padded, start).unwrap();
        assert_eq!(
            (p.height, p.rise_from),
            (t.height, t.rise_from),
            "padded: {p:?}"
        );
        let reach = Vec3::new(0.08, 0.02, 0.02).length();
        assert!(
            (t.height - (top + TRANSIT_CLEARANCE_M + reach)).abs() < 1e-4,
            "{t:?}"
        );
        assert_eq!(t.rise_from == start, !under, "{t:?}");
        if under {
            // Out from under it at the start's height, away from the drawer's cloud.
            assert_eq!(t.rise_from.z, start.z);
            assert!(
                t.rise_from.y < -(0.08 + TRANSIT_CLEARANCE_M) + 0.011,
                "{t:?}"
            );
        }

        let states = vec![pose(start), pose(middle), pose(goal)];
        let grasp = pose(start + Vec3::Z * 0.05);
        let plan = trials::plan_task_path(
            Task::Contain,
            &points,
            Function::Support,
            ObjectRole::Associated,
            states.clone(),
            grasp,
            None,
        )
        .unwrap();
        // The case (its state point +- 2 cm vertically) along the path: never in the
        // cabinet's volume widened by the case's reach, up to its top plus the
        // clearance.
        let at: Vec<Vec3> = plan
            .path
            .iter()
            .map(|p| p.position - Vec3::Z * 0.05)
            .collect();
        for p in &at {
            let over = p.x > -0.08 && p.x < 0.48 && p.y > -0.02 && p.y < 0.42;
            let level = p.z + 0.02 > 0.5 && p.z - 0.02 < top + TRANSIT_CLEARANCE_M;
            assert!(!(over && level), "{start}: at {p}");
        }
        assert!(at.first().unwrap().distance(start) < 1e-5);
        assert!(at.last().unwrap().distance(goal) < 1e-5);
        let highest = at.iter().map(|p| p.z).fold(f32::MIN, f32::max);
        assert!((highest - t.height).abs() < 1e-4, "{highest} vs {t:?}");

        // The other tasks' paths have no transit: the place rule's rise alone.
        let place = |task| {
            trials::plan_task_path(
                task,
                &points,
                Function::Support,
                ObjectRole::Associated,
                states.clone(),
                grasp,
                None,
            )
            .unwrap()
            .path
        };
        let plain = trials::plan_path(
            Function::Support,
            ObjectRole::Associated,
            states.clone(),
            grasp,
            None,
        )
        .unwrap()
        .path;
        assert_eq!(place(Task::Place), plain);
        let highest = plain
            .iter()
            .map(|p| p.position.z - 0.05)
            .fold(f32::MIN, f32::max);
        assert!((highest - middle.z).abs() < 1e-5, "{highest}");
    }
}

// ---- Contain trials (`mechknow success --task contain`) on generated scenes. ----

/// `data-contain.toml` made tiny: its three pair types, cameras and augmentation, with
/// small samples, two views and `test` scenes per pair type.
fn tiny_contain_config(pair_types: &str, test: usize) -> String {
    format!(
        "seed = 9\nsamples_per_instance = 20000\npoints_per_scene = 512\nshard_size = 40\n\
         pair_types = [{pair_types}]\n\
         [catalogue]\nbottle = 0\nbowl = 0\ncup = 0\nplate = 0\nhammer = 0\nfood = 0\ndrawer = 3\ncase = 4\n\
         [scenes_per_pair]\ntrain = 1\nval = 1\ntest = {test}\n\
         [held_out]\nval = 1\ntest = 1\n\
         [augmentation]\nscale = [0.9, 1.1]\nyaw_deg = [0.0, 360.0]\njitter_m = 0.002\nholes = 2\n\
         [views]\nviews = 2\nazimuth_deg = [30.0, 150.0]\nelevation_deg = [25.0, 60.0]\ndistance_m = [0.9, 1.4]\n"
    )
}

const CONTAIN_TYPES: &str = r#""grasp(drawer)", "grasp(case)", "contain(drawer_open,case)""#;

#[test]
fn the_closed_twin_shares_the_open_drawers_cabinet() {
    let handle = |m: &Mesh| {
        let mut lo = Vec3::splat(f32::INFINITY);
        for (t, p) in m.triangles.iter().zip(&m.triangle_parts) {
            if *p == Part::Handle {
                for &i in t {
                    lo = lo.min(Vec3::from(m.positions[i as usize]));
                }
            }
        }
        lo
    };
    for d in 0..3 {
        let open = open_instance(Category::Drawer, d, SEED).unwrap();
        let closed = instance(Category::Drawer, d, SEED).unwrap();
        let twin = closed_in_open_frame(&open, &closed).unwrap();
        // Only the drawer moved: its handle sits the opening further out (+y).
        let shift = handle(&open) - handle(&twin);
        let opening = drawer_opening(d, SEED) as f32;
        assert!(
            shift.distance(Vec3::Y * opening) < 1e-4,
            "{}: handle moved by {shift}, opening {opening}",
            open.name
        );
        assert_eq!(twin.name, closed.name);
    }
    // Two different drawers are not two states of one.
    let open = open_instance(Category::Drawer, 0, SEED).unwrap();
    let other = instance(Category::Drawer, 1, SEED).unwrap();
    let e = closed_in_open_frame(&open, &other).unwrap_err();
    assert!(e.to_string().contains("not two states"), "{e}");
}

#[test]
fn contain_trials_judge_the_truth_a_shifted_goal_and_an_untrained_network() {
    let tmp = tempfile::tempdir().unwrap();
    let data = common::generate(tmp.path(), &tiny_contain_config(CONTAIN_TYPES, 12));
    let run = |shift: Option<[f32; 3]>| {
        let options = SuccessOptions {
            tasks: vec![Task::Contain],
            trials: 12,
            method: Method::Truth,
            goal_shift_m: shift,
            strip_trials: 1,
            ..Default::default()
        };
        mechknow::sim::run(&data, &options, None, &mut |_| {}).unwrap()
    };
    let truth = run(None);
    let t = &truth.tasks[0];
    assert_eq!((t.task, t.available, t.trials), (Task::Contain, 12, 12));
    // The rule's goal lies in the drawer and closes in every scene, and the carry
    // passes the cabinet over its top (docs/success.md): every truth trial succeeds.
    let loaded = trials::load(&data, Split::Test).unwrap();
    let mut meshes = trials::MeshSource::new(loaded.config.clone());
    for r in &truth.records {
        let pair = PairType::from_id(loaded.pair_types[r.scene]).unwrap();
        let scene = meshes
            .scene(
                pair,
                &loaded.sources[r.scene],
                &loaded.set.instances[r.scene],
            )
            .unwrap();
        let (f, role, states, grasp) = trials::truth_plan(&loaded.set, r.scene, &scene).unwrap();
        assert_eq!((f, role), (Function::Support, ObjectRole::Associated));
        let plan = trials::plan_path(f, role, states, grasp, None).unwrap();
        let path = HandPath::new(&plan.path).unwrap();
        let (case, drawer) = (&scene.objects[1], &scene.objects[0]);
        let end = path.carried(path.duration(), &case.rest_pose());
        let placement = scene.geometry[0].1;
        released_in_drawer(case, drawer, &placement, scene.opening_m.unwrap(), &end)
            .unwrap_or_else(|c| panic!("scene {}: {c:?}", r.scene));
        assert!(r.success, "{r:?}");
    }
    assert_eq!(truth.strips.len(), 1);
    assert_eq!(truth.strips[0].frames.len(), 3);
    let json = truth.to_json();
    assert_eq!(json["success_rate"]["contain"], serde_json::json!(t.rate));
    assert_eq!(json["trials"]["contain"], 12);

    // Through the binary: JSON keyed by the task.
    let out = common::mechknow()
        .args([
            "success", "--method", "truth", "--task", "contain", "--trials", "12", "--json",
            "--data",
        ])
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["success_rate"]["contain"], serde_json::json!(t.rate));

    // 20 cm off along x: outside the drawer, or into the cabinet on the way.
    let shifted = run(Some([0.2, 0.0, 0.0]));
    let s = &shifted.tasks[0];
    assert_eq!(s.successes, 0, "{s:?}");
    assert!(
        s.causes.contains_key("outside drawer") || s.causes.contains_key("intersects drawer"),
        "{s:?}"
    );

    // The network, as `mechknow chain contain` runs it, with an untrained six-class
    // model (any rate; every trial must end in a counted cause or a success).
    let gpu = common::gpu();
    let cfg = mechknow::train::TrainConfig::from_toml_str(
        include_str!("../../assets/configs/tiny.toml"),
        "tiny.toml",
        &["model.classes=6".to_string()],
    )
    .unwrap();
    let model = mechknow::nn::Model::init(gpu, &cfg.model, 7).unwrap();
    let mut vocabulary = mechknow::vocab::Vocabulary::default();
    vocabulary.functions.push("contain".into());
    vocabulary
        .like
        .insert("contain".into(), mechknow::vocab::Function::Support);
    let mut inference = Inference::with_vocabulary(gpu, model, vocabulary).unwrap();
    inference.min_function_points = 1;
    let planner = NetworkPlanner {
        gpu,
        inference: &inference,
        grasp_anchor: Default::default(),
        place_fit: None,
        handle_fit: Default::default(),
    };
    let options = SuccessOptions {
        tasks: vec![Task::Contain],
        trials: 3,
        method: Method::Network,
        ..Default::default()
    };
    let report = mechknow::sim::run(&data, &options, Some(&planner), &mut |_| {}).unwrap();
    assert_eq!(report.tasks[0].trials, 3);
    for r in &report.records {
        assert_eq!(r.task, Task::Contain);
        assert_eq!(r.success, r.cause.is_none(), "{r:?}");
        assert_eq!(r.cause.is_some(), r.detail.is_some(), "{r:?}");
        // A harness fault (the clouds, the world) is not a network failure.
        assert!(
            !matches!(
                r.cause.as_deref(),
                Some("plan failed" | "world" | "simulation diverged" | "inference failed")
            ),
            "{r:?}"
        );
        assert!(r.inference_s > 0.0, "{r:?}");
    }

    // The closed twin's cloud: inside the twin placed as the scene placed the open
    // drawer, and shut: the open drawer's cloud reaches the opening further out.
    let index = truth.records[0].scene;
    let drawer = loaded.sources[index][0].unwrap();
    let mut clouds = ChainClouds::new(loaded.config.clone());
    let closed = clouds.closed_cloud(gpu, &drawer, 1).unwrap();
    let twin = clouds.closed_object(&drawer).unwrap();
    assert!(closed.len() > 100, "{}", closed.len());
    for p in &closed {
        let p = Vec3::from(*p);
        assert!(
            p.cmpge(twin.min - 0.01).all() && p.cmple(twin.max + 0.01).all(),
            "{p} outside {}..{}",
            twin.min,
            twin.max
        );
    }
    let outward = Quat::from_rotation_z(drawer.placement.yaw) * Vec3::Y;
    let reach =
        |pts: &mut dyn Iterator<Item = Vec3>| pts.map(|p| p.dot(outward)).fold(f32::MIN, f32::max);
    let n = loaded.set.num_points;
    let open = &loaded.set.points[index * n * 4..(index + 1) * n * 4];
    let open_reach = reach(
        &mut open
            .chunks_exact(4)
            .filter(|p| p[3] > 0.5)
            .map(|p| Vec3::new(p[0], p[1], p[2])),
    );
    let closed_reach = reach(&mut closed.iter().map(|p| Vec3::from(*p)));
    let opening =
        drawer_opening(drawer.index as usize, loaded.config.seed) as f32 * drawer.placement.scale;
    assert!(
        open_reach - closed_reach > 0.5 * opening,
        "open reaches {open_reach}, closed {closed_reach}, opening {opening}"
    );

    // With the true handle and axis, the chain's crop (from the closed twin's cloud)
    // keeps the drawer's interior: the scene's points labelled contain on the open
    // drawer, so the twin and the open drawer share their frame.
    let (lo, hi) = twin.part_bounds(Part::Handle).unwrap();
    let handle = 0.5 * (lo + hi);
    let b = mechknow::infer::chain::open_drawer_box(&closed, handle, outward, opening).unwrap();
    let labels = &loaded.set.labels[index * n..(index + 1) * n];
    let interior: Vec<[f32; 3]> = open
        .chunks_exact(4)
        .zip(labels)
        .filter(|(p, l)| p[3] > 0.5 && **l == 5)
        .map(|(p, _)| [p[0], p[1], p[2]])
        .collect();
    let kept = interior.iter().filter(|p| b.contains(**p)).count();
    assert!(
        interior.len() >= 10 && kept as f32 >= 0.75 * interior.len() as f32,
        "the crop keeps {kept} of {} interior points: {b:?}",
        interior.len()
    );

    // Bad input, before any trial.
    let icp = SuccessOptions {
        tasks: vec![Task::Contain],
        method: Method::Icp,
        ..Default::default()
    };
    let e = icp.validate().unwrap_err().to_string();
    assert!(e.contains("not supported for the contain task"), "{e}");
    assert_eq!(Task::parse_list("contain").unwrap(), vec![Task::Contain]);
    assert!(!Task::parse_list("all").unwrap().contains(&Task::Contain));
    // A comma list keeps its order; each task's scenes are drawn by its own seed.
    assert_eq!(
        Task::parse_list("pound, place").unwrap(),
        vec![Task::Pound, Task::Place]
    );
    for (list, want) in [
        ("pound,juggle", "unknown task 'juggle'"),
        ("pour,pour", "task 'pour' given twice"),
    ] {
        let e = Task::parse_list(list).unwrap_err().to_string();
        assert!(e.contains(want), "{list}: {e}");
    }
    let grasps = tmp.path().join("grasps");
    std::fs::create_dir_all(&grasps).unwrap();
    let no_contain = common::generate(
        &grasps,
        &tiny_contain_config(r#""grasp(drawer)", "grasp(case)""#, 1),
    );
    let options = SuccessOptions {
        tasks: vec![Task::Contain],
        method: Method::Truth,
        ..Default::default()
    };
    let e = mechknow::sim::run(&no_contain, &options, None, &mut |_| {})
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("assets/configs/data-contain.toml"), "{e}");
}
