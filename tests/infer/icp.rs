//! The ICP estimation baseline: registration recovers a known yaw and shift
//! (point-to-point and point-to-plane), a different shape fits worse, bad clouds are
//! errors, and on a tiny generated dataset a scene registered against its own
//! training twin gets the truth states back, through the library and the binary.

use crate::common;
use glam::{Quat, Vec3};
use mechknow::data::pairs::PairType;
use mechknow::data::shard::Split;
use mechknow::data::{catalogue, surface, Category};
use mechknow::infer::icp::{register, IcpError, IcpOptions, IcpTarget};
use mechknow::infer::Pose;
use mechknow::sim::trials::{self, icp_plan, truth_plan, IcpPlanner, MeshSource};
use mechknow::sim::Task;

fn cloud(category: Category, index: usize, n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mesh = catalogue::instance(category, index, 3).unwrap();
    surface::sample_surface(&mesh, n, seed).unwrap().points
}

fn moved(points: &[[f32; 3]], t: &Pose) -> Vec<[f32; 3]> {
    points
        .iter()
        .map(|p| t.transform_point(Vec3::from_array(*p)).to_array())
        .collect()
}

/// Angle (degrees) and distance (metres) between two transforms.
fn error(a: &Pose, b: &Pose) -> (f32, f32) {
    (
        a.orientation.angle_between(b.orientation).to_degrees(),
        (a.position - b.position).length(),
    )
}

fn known() -> Pose {
    Pose {
        position: Vec3::new(0.3, -0.2, 0.05),
        orientation: Quat::from_rotation_z(100f32.to_radians()),
    }
}

#[test]
fn a_turned_and_shifted_copy_is_recovered() {
    // A cup with a handle: not symmetric about its axis.
    let index = (0..10).find(|&i| catalogue::cup_has_handle(i)).unwrap();
    let source = cloud(Category::Cup, index, 1500, 1);
    let truth = known();
    let copy = moved(&source, &truth);
    // Another surface sample (of a hammer: a cup is nearly symmetric about its axis,
    // all but the handle): no point has an exact partner.
    let hammer = cloud(Category::Hammer, 0, 1500, 1);
    let resampled = moved(&cloud(Category::Hammer, 0, 1500, 2), &truth);
    for point_to_plane in [false, true] {
        let options = IcpOptions {
            point_to_plane,
            ..Default::default()
        };
        let target = IcpTarget::new(&copy, &options, "copy").unwrap();
        let r = register(&source, &target, &options, "cup").unwrap();
        let (deg, m) = error(&r.transform, &truth);
        assert!(
            deg < 0.5 && m < 0.002,
            "point_to_plane {point_to_plane}: {deg} deg, {m} m"
        );
        assert!(
            r.fitness.score_m2 < 1e-6 && r.fitness.inlier_ratio > 0.99,
            "{r:?}"
        );

        let target = IcpTarget::new(&resampled, &options, "resampled").unwrap();
        let r = register(&hammer, &target, &options, "hammer").unwrap();
        let (deg, m) = error(&r.transform, &truth);
        assert!(
            deg < 2.0 && m < 0.005,
            "point_to_plane {point_to_plane}, resampled: {deg} deg, {m} m"
        );
        // A single start from the centroids (no yaw search) lands 100 deg off.
        let single = IcpOptions {
            yaw_starts: 1,
            ..options
        };
        let r1 = register(&hammer, &target, &single, "hammer").unwrap();
        let (deg1, _) = error(&r1.transform, &truth);
        assert!(
            deg1 > 20.0 && r1.fitness.score_m2 > r.fitness.score_m2,
            "single start: {deg1} deg, {r1:?} vs {r:?}"
        );
    }
}

#[test]
fn a_different_shape_fits_worse_and_bad_clouds_are_errors() {
    let index = (0..10).find(|&i| catalogue::cup_has_handle(i)).unwrap();
    let options = IcpOptions::default();
    let input = moved(&cloud(Category::Cup, index, 1500, 2), &known());
    let target = IcpTarget::new(&input, &options, "input").unwrap();
    let same = register(
        &cloud(Category::Cup, index, 1500, 1),
        &target,
        &options,
        "cup",
    )
    .unwrap();
    let other = register(
        &cloud(Category::Hammer, 0, 1500, 1),
        &target,
        &options,
        "hammer",
    )
    .unwrap();
    assert!(
        other.fitness.score_m2 > 4.0 * same.fitness.score_m2,
        "hammer {other:?} vs cup {same:?}"
    );

    let e = IcpTarget::new(&[], &options, "input").err().unwrap();
    assert!(matches!(e, IcpError::Empty { .. }), "{e}");
    let mut bad = input.clone();
    bad[7][1] = f32::NAN;
    let e = IcpTarget::new(&bad, &options, "input").err().unwrap();
    assert!(matches!(e, IcpError::NonFinite { index: 7, .. }), "{e}");
    let e = register(&bad, &target, &options, "source").unwrap_err();
    assert!(e.to_string().contains("source: point 7"), "{e}");
    let e = register(&[], &target, &options, "source").unwrap_err();
    assert!(matches!(e, IcpError::Empty { .. }), "{e}");
    let e = IcpTarget::new(
        &input,
        &IcpOptions {
            max_correspondence_m: 0.0,
            ..options
        },
        "input",
    )
    .err()
    .unwrap();
    assert!(e.to_string().contains("max_correspondence_m"), "{e}");
}

/// Largest position distance (metres) and angle (degrees) between two state lists.
fn state_error(a: &[Pose], b: &[Pose]) -> (f32, f32) {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold((0.0, 0.0), |(m, d), (x, y)| {
        let (deg, dist) = error(x, y);
        (f32::max(m, dist), f32::max(d, deg))
    })
}

#[test]
fn a_scene_matched_to_its_training_twin_gets_the_truth_states() {
    let tmp = tempfile::tempdir().unwrap();
    let data = common::generate(tmp.path(), &common::tiny_data_config(1, 1));
    // One training scene per pair type: each scene's library holds the scene itself.
    let planner = IcpPlanner::load(&data, 4, 0).unwrap();
    let train = trials::load(&data, Split::Train).unwrap();
    let mut meshes = MeshSource::new(train.config.clone());
    let mut checked = 0;
    let mut worst = (0f32, 0f32);
    for task in [Task::Pour, Task::Pound, Task::Place, Task::Grasp] {
        let (_, scenes) = trials::draw_scenes(&train.set, &train.sources, task, 30, 0);
        for index in scenes {
            let pair = PairType::from_id(train.pair_types[index]).unwrap();
            let scene = meshes
                .scene(pair, &train.sources[index], &train.set.instances[index])
                .unwrap();
            let (_, role, truth, truth_grasp) = truth_plan(&train.set, index, &scene).unwrap();
            let (function, moving, states, grasp) =
                icp_plan(&planner, &train.set, index, pair).unwrap();
            assert_eq!((function, moving), (pair.function, role));
            let e = state_error(&states[..truth.len()], &truth);
            worst = (worst.0.max(e.0), worst.1.max(e.1));
            if task == Task::Grasp {
                let e = state_error(&[grasp], &[truth_grasp]);
                worst = (worst.0.max(e.0), worst.1.max(e.1));
            }
            checked += 1;
        }
    }
    assert!(checked >= 10, "{checked} scenes");
    eprintln!("{checked} twins, worst state error {worst:?} (m, deg)");
    assert!(worst.0 < 1e-3 && worst.1 < 0.1, "worst {worst:?}");

    // The same check fails when the twins are not in the library: test scenes against
    // the training samples are other instances and placements.
    let test = trials::load(&data, Split::Test).unwrap();
    let mut meshes = MeshSource::new(test.config.clone());
    let mut far = 0;
    let (_, scenes) = trials::draw_scenes(&test.set, &test.sources, Task::Pound, 30, 0);
    for &index in &scenes {
        let pair = PairType::from_id(test.pair_types[index]).unwrap();
        let scene = meshes
            .scene(pair, &test.sources[index], &test.set.instances[index])
            .unwrap();
        let (_, _, truth, _) = truth_plan(&test.set, index, &scene).unwrap();
        let (_, _, states, _) = icp_plan(&planner, &test.set, index, pair).unwrap();
        if state_error(&states, &truth).0 > 0.01 {
            far += 1;
        }
    }
    assert!(
        far > 0,
        "{} pound test scenes all matched the truth",
        scenes.len()
    );

    // Through the binary: one method keeps its table, a comma list is side by side.
    let out = common::mechknow()
        .args([
            "success", "--method", "icp", "--task", "grasp", "--trials", "2", "--data",
        ])
        .arg(&data)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("| grasp |"),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = common::mechknow()
        .args([
            "success",
            "--method",
            "truth,icp",
            "--task",
            "grasp",
            "--trials",
            "2",
            "--json",
            "--figure",
        ])
        .arg(tmp.path().join("fig.png"))
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for m in ["truth", "icp"] {
        assert!(json["success_rate"][m]["grasp"].is_number(), "{json}");
        assert_eq!(json["trials"][m]["grasp"], 2, "{json}");
    }
    // One row (grasp), a column per method, the columns named in the PNG.
    let png = std::fs::read(tmp.path().join("fig.png")).unwrap();
    let text = mechknow::render::png_text(&png);
    assert!(
        text.contains(&("columns".to_string(), "truth, icp".to_string())),
        "{text:?}"
    );
    let image = image::load_from_memory(&png).unwrap();
    assert!(image.width() > 2 * mechknow::commands::success::FIGURE_TILE);
    for (args, needle) in [
        (vec!["--method", "guess"], "expected network, truth or icp"),
        (
            vec!["--method", "icp", "--icp-samples", "0"],
            "--icp-samples",
        ),
        (vec!["--method", "icp,icp"], "given twice"),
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
}

#[test]
fn split_objects_keeps_pad_points_out_of_both_objects() {
    let points = [
        0.1, 0.2, 0.3, 1.0, // activated
        0.4, 0.5, 0.6, 0.0, // associated
        0.0, 0.0, 0.0, 0.0, // a zero pad point
        0.0, 0.0, 0.0, 1.0, // an activated point at the origin is real
    ];
    let [activated, associated] = mechknow::infer::icp::split_objects(&points);
    assert_eq!(activated, vec![[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]);
    assert_eq!(associated, vec![[0.4, 0.5, 0.6]]);
}
