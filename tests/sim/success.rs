//! `mechknow success`: the physics criteria on hand-built worlds (a success and a
//! failure each), truth plans against deliberately wrong ones on a tiny generated
//! dataset, and bad input.

use crate::common;
use glam::Vec3;
use mechknow::data::config::PourApproach;
use mechknow::data::pairs::PairType;
use mechknow::data::states::{state_poses, ObjectGeometry, PlacedObject, Placement};
use mechknow::data::{catalogue, surface, Category, Function};
use mechknow::infer::fusion::ObjectRole;
use mechknow::infer::Pose;
use mechknow::sim::tasks::{self, check_grasp, HandPath};
use mechknow::sim::trials::{plan_path, TrialPlan};
use mechknow::sim::world::SimObject;
use mechknow::sim::{Method, SuccessOptions, Task};

struct Placed {
    object: SimObject,
    geometry: ObjectGeometry,
    placement: Placement,
    index: usize,
}

fn placed(category: Category, index: usize, at: [f32; 3]) -> Placed {
    placed_turned(category, index, at, 0.0)
}

fn placed_turned(category: Category, index: usize, at: [f32; 3], yaw: f32) -> Placed {
    let mesh = catalogue::instance(category, index, 3).unwrap();
    let cloud = surface::sample_surface(&mesh, 20_000, 1).unwrap();
    let placement = Placement {
        scale: 1.0,
        yaw,
        translation: at,
    };
    Placed {
        object: SimObject::placed(&mesh, &placement).unwrap(),
        geometry: ObjectGeometry::from_cloud(&cloud).unwrap(),
        placement,
        index,
    }
}

fn pose(v: [f32; 7]) -> Pose {
    Pose::from_array7(&v, "test").unwrap()
}

fn rule_grasp(o: &Placed) -> Pose {
    let single = PairType {
        function: Function::Grasp,
        activated: o.object.category,
        associated: None,
        upside_down: None,
        open: None,
        class: None,
    };
    let p = [PlacedObject {
        category: o.object.category,
        has_handle: catalogue::cup_has_handle(o.index) || o.object.category != Category::Cup,
        geometry: &o.geometry,
        placement: o.placement,
    }];
    pose(state_poses(&single, &p, PourApproach::XSides).unwrap()[0])
}

/// The rule plan of a pair (activated, associated), optionally with the goal states shifted.
fn rule_plan(
    function: Function,
    a: &Placed,
    b: &Placed,
    shift: Option<[f32; 3]>,
) -> (TrialPlan, HandPath) {
    let pair = PairType {
        function,
        activated: a.object.category,
        associated: Some(b.object.category),
        upside_down: None,
        open: None,
        class: None,
    };
    let objects = [a, b].map(|o| PlacedObject {
        category: o.object.category,
        has_handle: o.object.has_handle,
        geometry: &o.geometry,
        placement: o.placement,
    });
    let states: Vec<Pose> = state_poses(&pair, &objects, PourApproach::XSides)
        .unwrap()
        .iter()
        .map(|s| pose(*s))
        .collect();
    let role = pair.moving_object().unwrap();
    let moving = if role == ObjectRole::Activated { a } else { b };
    let plan = plan_path(function, role, states, rule_grasp(moving), shift).unwrap();
    let path = HandPath::new(&plan.path).unwrap();
    (plan, path)
}

#[test]
fn grasp_on_the_part_succeeds_and_a_miss_or_a_pass_through_fails() {
    let bottle = placed(Category::Bottle, 0, [0.6, 0.2, 0.1]);
    let g = rule_grasp(&bottle);
    check_grasp(&bottle.object, &g, true).unwrap();
    let mut far = g;
    far.position += Vec3::new(0.0, 0.0, 0.2);
    let e = check_grasp(&bottle.object, &far, true).unwrap_err();
    assert!(e.kind.contains("grasp"), "{e:?}");
    // A cup with a handle, grasped at its handle but approached from the far side:
    // the hand passes through the cup's body first.
    let cup = placed(Category::Cup, 0, [0.5, 0.0, 0.0]);
    let mut g = rule_grasp(&cup);
    check_grasp(&cup.object, &g, false).unwrap();
    let handle = cup
        .object
        .part_bounds(mechknow::data::Part::Handle)
        .unwrap();
    let handle_x = 0.5 * (handle.0.x + handle.1.x);
    let body_x = cup.object.origin.x;
    let towards_body = if handle_x > body_x {
        Vec3::NEG_X
    } else {
        Vec3::X
    };
    g.orientation = mechknow::data::states::grasp_orientation(-towards_body);
    let e = check_grasp(&cup.object, &g, true).unwrap_err();
    assert_eq!(e.kind, "approach through the object", "{e:?}");
}

#[test]
fn a_views_graspable_points_are_those_on_the_handle() {
    use mechknow::data::Part;
    // Cup 0 has a handle; its surface points carry the part they were drawn on.
    let mesh = catalogue::instance(Category::Cup, 0, 3).unwrap();
    let cloud = surface::sample_surface(&mesh, 5000, 2).unwrap();
    let at = Vec3::new(0.3, -0.2, 0.5);
    let placement = Placement {
        scale: 1.0,
        yaw: 0.0,
        translation: at.to_array(),
    };
    let object = SimObject::placed(&mesh, &placement).unwrap();
    let (handle, rest): (Vec<_>, Vec<_>) = cloud
        .points
        .iter()
        .zip(&cloud.parts)
        .map(|(p, &part)| (Vec3::from(*p) + at, part))
        .partition(|(_, part)| *part == Part::Handle);
    let handle: Vec<Vec3> = handle.into_iter().map(|(p, _)| p).collect();
    let rest: Vec<Vec3> = rest.into_iter().map(|(p, _)| p).collect();
    assert!(handle.len() > 50, "{} handle points", handle.len());
    // Every handle point counts; of the others only a few at the handle's roots do.
    assert_eq!(
        object.graspable_points(handle.iter().copied()),
        handle.len()
    );
    let stray = object.graspable_points(rest.iter().copied());
    assert!(
        stray * 50 < rest.len(),
        "{stray} of {} body points",
        rest.len()
    );
    // A cloud 20 cm above the handle, or none, shows none of it.
    let off = handle.iter().map(|p| *p + Vec3::new(0.0, 0.0, 0.2));
    assert_eq!(object.graspable_points(off), 0);
    assert_eq!(object.graspable_points(std::iter::empty()), 0);
}

#[test]
fn a_body_grasp_may_wrap_the_cavity_but_a_handle_grasp_may_not() {
    // Cup 3 has no handle: its rule grasp is the body's centroid, in the cavity, where
    // fingers closing from every side meet the body.
    let plain = placed(Category::Cup, 3, [0.5, 0.0, 0.0]);
    assert!(!plain.object.has_handle);
    let g = rule_grasp(&plain);
    assert!(!plain.object.inside_local(g.position - plain.object.origin));
    check_grasp(&plain.object, &g, true).unwrap();
    // Beside it (6 cm out of the rim) and above it, a finger closes on nothing.
    let r = 0.5 * (plain.object.max - plain.object.min).x;
    for shift in [Vec3::new(r + 0.06, 0.0, 0.0), Vec3::new(0.0, 0.0, 0.2)] {
        let mut off = g;
        off.position = plain.object.origin + shift;
        let e = check_grasp(&plain.object, &off, false).unwrap_err();
        assert!(e.kind.starts_with("grasp"), "{shift}: {e:?}");
    }
    // Cup 0 has a handle, the only part it may be grasped by: its cavity is wrong.
    let handled = placed(Category::Cup, 0, [0.5, 0.0, 0.0]);
    let mut g = rule_grasp(&handled);
    g.position = handled.object.origin;
    let e = check_grasp(&handled.object, &g, false).unwrap_err();
    assert_eq!(e.kind, "grasp on the wrong part", "{e:?}");
    // A bowl is no grasp object: wrapping it is not a grasp either.
    let bowl = placed(Category::Bowl, 0, [0.5, 0.0, 0.0]);
    assert!(!bowl.object.wrap_grasped());
    assert_eq!(bowl.object.wrap_width_local(Vec3::ZERO), None);
}

#[test]
fn a_handle_is_approached_from_outside_whichever_way_it_faces() {
    for k in 0..8 {
        let yaw = k as f32 * std::f32::consts::FRAC_PI_4;
        let cup = placed_turned(Category::Cup, 0, [0.5, 0.1, 0.0], yaw);
        assert!(cup.object.has_handle);
        let g = rule_grasp(&cup);
        check_grasp(&cup.object, &g, true).unwrap_or_else(|e| panic!("yaw {yaw}: {e:?}"));
    }
}

#[test]
fn pound_strikes_the_top_and_a_shifted_goal_misses() {
    let hammer = placed(Category::Hammer, 0, [0.0, 0.3, 0.2]);
    let food = placed(Category::Food, 1, [0.6, -0.2, 0.0]);
    let (_, path) = rule_plan(Function::Pound, &hammer, &food, None);
    tasks::pound(&hammer.object, &food.object, &path, None).unwrap();
    let (_, path) = rule_plan(Function::Pound, &hammer, &food, Some([0.0, 0.2, 0.0]));
    let e = tasks::pound(&hammer.object, &food.object, &path, None).unwrap_err();
    assert!(
        ["no strike", "handle hit first", "missed the top"].contains(&e.kind),
        "{e:?}"
    );
}

#[test]
fn place_settles_on_the_plate_and_off_it_fails() {
    let plate = placed(Category::Plate, 0, [0.5, 0.0, 0.0]);
    let cup = placed(Category::Cup, 3, [0.0, 0.4, 0.1]);
    let (_, path) = rule_plan(Function::Support, &plate, &cup, None);
    let (v, end) = tasks::place(&cup.object, &plate.object, &path, None);
    v.unwrap();
    assert!(
        end.settled_after_s.is_some() && end.tilt_deg < mechknow::sim::TOPPLE_DEG,
        "{end:?}"
    );
    let (_, path) = rule_plan(Function::Support, &plate, &cup, Some([0.2, 0.0, 0.0]));
    let (v, end) = tasks::place(&cup.object, &plate.object, &path, None);
    let e = v.unwrap_err();
    assert!(
        ["off the support surface", "toppled"].contains(&e.kind),
        "{e:?} {end:?}"
    );
    // Let go 3 cm up, it still lands on the plate; 10 cm up is a drop.
    let (_, path) = rule_plan(Function::Support, &plate, &cup, Some([0.0, 0.0, 0.03]));
    let (v, end) = tasks::place(&cup.object, &plate.object, &path, None);
    v.unwrap();
    assert!(end.drop_m > 0.025, "{end:?}");
    let (_, path) = rule_plan(Function::Support, &plate, &cup, Some([0.0, 0.0, 0.1]));
    let (v, end) = tasks::place(&cup.object, &plate.object, &path, None);
    assert_eq!(v.unwrap_err().kind, "released too high", "{end:?}");
    // Food lands on the plate; off the plate it fails like any object.
    let food = placed(Category::Food, 0, [0.0, 0.4, 0.1]);
    let (_, path) = rule_plan(Function::Support, &plate, &food, None);
    let (v, end) = tasks::place(&food.object, &plate.object, &path, None);
    assert!(v.is_ok(), "{v:?} {end:?}");
    let (_, path) = rule_plan(Function::Support, &plate, &food, Some([0.2, 0.0, 0.0]));
    let (v, end) = tasks::place(&food.object, &plate.object, &path, None);
    assert_eq!(v.unwrap_err().kind, "off the support surface", "{end:?}");
}

#[test]
fn pour_fills_the_pourer_and_judges_where_particles_end() {
    let cup = placed(Category::Cup, 1, [0.0, 0.0, 0.0]);
    let start = tasks::particle_start(&cup.object);
    assert_eq!(start.len(), mechknow::sim::PARTICLES);
    // Every start cell is in the cavity, none outside the cup.
    assert!(start.iter().all(|p| tasks::holds(&cup.object, *p)));
    assert!(!tasks::holds(&cup.object, Vec3::new(0.3, 0.0, 0.0)));
    assert!(!tasks::holds(
        &cup.object,
        cup.object.max - cup.object.origin + Vec3::Z * 0.05
    ));
}

#[test]
fn pour_truth_fills_the_receiver_and_a_shifted_goal_spills() {
    // Side by side on one table: a short carry keeps the test quick.
    let cup = placed(Category::Cup, 1, [0.0, 0.0, 0.0]);
    let bowl = placed(Category::Bowl, 0, [0.22, 0.0, 0.0]);
    let (_, path) = rule_plan(Function::Pour, &cup, &bowl, None);
    let (v, counts) = tasks::pour(&cup.object, &bowl.object, &path, None);
    v.unwrap_or_else(|e| panic!("{e:?} {counts:?}"));
    assert!(2 * counts.received >= counts.particles, "{counts:?}");
    let (_, path) = rule_plan(Function::Pour, &cup, &bowl, Some([0.2, 0.0, 0.0]));
    let (v, counts) = tasks::pour(&cup.object, &bowl.object, &path, None);
    let e = v.unwrap_err();
    assert!(
        ["spilled", "too little poured in"].contains(&e.kind),
        "{e:?} {counts:?}"
    );
}

#[test]
fn an_upright_carry_keeps_the_content_and_a_long_transit_still_pours() {
    // Carried upright and away from the receiver the content rides along rigidly; it
    // must come back where the pourer took it, not where it was left.
    let cup = placed(Category::Cup, 1, [0.0, 0.0, 0.0]);
    let bowl = placed(Category::Bowl, 0, [0.4, 0.0, 0.0]);
    let grasp = rule_grasp(&cup);
    let mut away = grasp;
    away.position += Vec3::new(-0.3, 0.2, 0.05);
    let path = HandPath::new(&[grasp, away]).unwrap();
    let (v, counts) = tasks::pour(&cup.object, &bowl.object, &path, None);
    assert_eq!(v.unwrap_err().kind, "too little poured in", "{counts:?}");
    // A few particles settle on the rim at the start, where no container holds them.
    assert!(10 * counts.kept >= 9 * counts.particles, "{counts:?}");
    // A long upright transit, then the pour over the bowl.
    let far = placed(Category::Cup, 1, [-0.5, 0.3, 0.0]);
    let (_, path) = rule_plan(Function::Pour, &far, &bowl, None);
    let (v, counts) = tasks::pour(&far.object, &bowl.object, &path, None);
    v.unwrap_or_else(|e| panic!("{e:?} {counts:?}"));
}

#[test]
fn truth_succeeds_where_shifted_states_fail_and_bad_input_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let data = common::generate(tmp.path(), &common::tiny_data_config(1, 2));
    let tasks = vec![Task::Pound, Task::Place, Task::Grasp];
    let run = |shift: Option<[f32; 3]>| {
        let options = SuccessOptions {
            tasks: tasks.clone(),
            trials: 30,
            method: Method::Truth,
            goal_shift_m: shift,
            ..Default::default()
        };
        mechknow::sim::run(&data, &options, None, &mut |_| {}).unwrap()
    };
    let truth = run(None);
    let shifted = run(Some([0.2, 0.0, 0.0]));
    for (t, s) in truth.tasks.iter().zip(&shifted.tasks) {
        assert!(t.trials >= 2, "{t:?}");
        assert!(s.rate < 0.5, "shifted {:?} still succeeds: {s:?}", s.task);
        // Truth pound and grasp fail where the state rules do (README, "Task success").
        assert!(t.rate >= 0.5 && t.rate > s.rate, "{t:?} vs {s:?}");
        if t.task == Task::Place {
            assert_eq!(t.rate, 1.0, "{t:?}");
        }
    }
    // Every trial moves an object and counts the view's points on its graspable part;
    // a task's hidden-part trials are those with fewer than the part anchor needs.
    assert!(truth
        .records
        .iter()
        .all(|r| r.grasp_part_points.is_some_and(|n| n <= 2400)));
    for t in &truth.tasks {
        let hidden: Vec<_> = truth
            .records
            .iter()
            .filter(|r| r.task == t.task)
            .filter(|r| r.grasp_part_points.unwrap() < mechknow::sim::trials::HIDDEN_PART_POINTS)
            .collect();
        assert_eq!(t.hidden_grasp_part, hidden.len(), "{t:?}");
        let won = hidden.iter().filter(|r| r.success).count();
        assert_eq!(t.hidden_grasp_part_successes, won, "{t:?}");
    }
    let json = truth.to_json();
    assert!(json["success_rate"]["place"].is_number());
    assert!(json["records"][0]["grasp_part_points"].is_number());
    assert!(json["records"].as_array().unwrap().len() >= 6);
    assert!(truth.strips.is_empty(), "recorded without being asked");

    // Recorded trials: start, middle and end of each execution, then the picture.
    let options = SuccessOptions {
        tasks: vec![Task::Place, Task::Grasp],
        trials: 3,
        method: Method::Truth,
        strip_trials: 1,
        ..Default::default()
    };
    let recorded = mechknow::sim::run(&data, &options, None, &mut |_| {}).unwrap();
    assert_eq!(
        recorded.strips.len(),
        1,
        "one place trial; grasp executes nothing"
    );
    let strip = &recorded.strips[0];
    assert_eq!(strip.task, Task::Place);
    assert_eq!(strip.frames.len(), 3);
    assert!(strip.frames.windows(2).all(|w| w[0].time_s < w[1].time_s));
    let centre = |f: &mechknow::sim::trials::StripFrame| {
        f.moving.iter().copied().sum::<Vec3>() / f.moving.len() as f32
    };
    let (first, last) = (&strip.frames[0], &strip.frames[2]);
    assert_eq!(first.moving.len(), mechknow::sim::trials::STRIP_POINTS);
    assert!(
        centre(first).distance(centre(last)) > 0.05,
        "the placed object did not move"
    );
    assert_eq!(first.other, last.other, "the plate is static");
    let comparison = mechknow::commands::success::Comparison {
        reports: vec![recorded],
    };
    let (image, rows) = mechknow::commands::success::strip(None, &comparison).unwrap();
    assert_eq!(rows.len(), 1);
    assert!(rows[0].starts_with("truth place scene"), "{rows:?}");
    let tile = mechknow::commands::success::STRIP_TILE;
    assert!(image.width() >= 3 * tile && image.height() >= tile);
    let empty = mechknow::commands::success::Comparison {
        reports: vec![truth.clone()],
    };
    assert!(mechknow::commands::success::strip(None, &empty).is_err());

    // Through the binary: the table, and bad input before any work.
    let out = common::mechknow()
        .args([
            "success", "--method", "truth", "--task", "grasp", "--trials", "3", "--data",
        ])
        .arg(&data)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && text.contains("| grasp |"), "{text}");
    assert!(text.contains("graspable part hidden"), "{text}");
    for (args, needle) in [
        (
            vec!["--method", "truth", "--trials", "0"],
            "--trials must be at least 1",
        ),
        (
            vec!["--method", "truth", "--task", "juggle"],
            "unknown task 'juggle'",
        ),
        (vec!["--method", "guess"], "unknown method 'guess'"),
    ] {
        let out = common::mechknow()
            .args(["success", "--data"])
            .arg(&data)
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(needle),
            "{args:?}: {err}"
        );
    }
    // A dataset without source records (shards of an older generator).
    let old = tmp.path().join("old");
    std::fs::create_dir_all(&old).unwrap();
    let pair = mechknow::data::pairs::PAIR_TYPES[0];
    let scene = mechknow::data::scene::Scene {
        pair_type: pair,
        points: vec![[0.5, 0.0, 0.0, 1.0]; 8],
        labels: vec![Function::Grasp.class_id(); 8],
        states: [[0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]; 3],
        offsets: [[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]; 3],
        objects: [pair.activated.id(), 255],
        instances: format!("{}_000+", pair.activated.name()),
        views: vec![0],
        placements: vec![Placement {
            scale: 1.0,
            yaw: 0.0,
            translation: [0.5, 0.0, 0.0],
        }],
    };
    let info = mechknow::data::shard::ShardInfo {
        split: mechknow::data::shard::Split::Test,
        shard_index: 0,
        first_scene: 0,
        config_json: "{}".into(),
    };
    mechknow::data::shard::write_shard(&old, &[scene], &info).unwrap();
    let err = mechknow::sim::trials::load(&old, mechknow::data::shard::Split::Test)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("regenerate the dataset"), "{err}");
}
