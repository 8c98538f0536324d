//! Scene assembly, state labels, shards and the generation pipeline on synthetic views
//! (no GPU: the views are cut from hand-made labelled clouds).

use std::collections::HashMap;
use std::path::Path;

use mechknow::data::config::{Augmentation, GenerateConfig};
use mechknow::data::generate::{self, InstanceRef, Job, Progress};
use mechknow::data::pairs::{point_label, PAIR_TYPES};
use mechknow::data::resample::Padding;
use mechknow::data::scene::{anchor, build_scene, Candidates, ObjectModel, Scene, SceneConfig};
use mechknow::data::shard::{self, load_split, ShardInfo, Split};
use mechknow::data::views::Visibility;
use mechknow::data::{Category, Function, LabelledCloud, Part};
use mechknow::infer::{fuse, FusionConfig, NetworkOutput, ObjectRole};

/// Deterministic pseudo-random unit floats.
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn push_cylinder(
    cloud: &mut LabelledCloud,
    rng: &mut Lcg,
    n: usize,
    center: [f32; 2],
    radius: f32,
    z: [f32; 2],
    part: Part,
) {
    for _ in 0..n {
        let a = rng.next() * std::f32::consts::TAU;
        let h = z[0] + (z[1] - z[0]) * rng.next();
        cloud.points.push([
            center[0] + radius * a.cos(),
            center[1] + radius * a.sin(),
            h,
        ]);
        cloud.parts.push(part);
    }
}

fn push_box(
    cloud: &mut LabelledCloud,
    rng: &mut Lcg,
    n: usize,
    lo: [f32; 3],
    hi: [f32; 3],
    part: Part,
) {
    for _ in 0..n {
        let p = [0, 1, 2].map(|d| lo[d] + (hi[d] - lo[d]) * rng.next());
        cloud.points.push(p);
        cloud.parts.push(part);
    }
}

/// A labelled full cloud of `category` (sizes vary with `index`); parts are big enough
/// that every function part keeps > 100 of 2400 points.
fn synthetic_cloud(category: Category, index: usize) -> LabelledCloud {
    let mut rng = Lcg(index as u64 * 31 + category.id() as u64 + 1);
    let mut c = LabelledCloud::default();
    let k = 1.0 + 0.05 * index as f32;
    match category {
        Category::Bottle => {
            push_cylinder(
                &mut c,
                &mut rng,
                900,
                [0.0, 0.0],
                0.04 * k,
                [-0.1, 0.04],
                Part::Body,
            );
            push_cylinder(
                &mut c,
                &mut rng,
                200,
                [0.0, 0.0],
                0.025 * k,
                [0.04, 0.07],
                Part::Shoulder,
            );
            push_cylinder(
                &mut c,
                &mut rng,
                200,
                [0.0, 0.0],
                0.015 * k,
                [0.07, 0.1],
                Part::Neck,
            );
            push_cylinder(
                &mut c,
                &mut rng,
                400,
                [0.0, 0.0],
                0.015 * k,
                [0.1, 0.11],
                Part::Mouth,
            );
        }
        Category::Cup | Category::Bowl => {
            push_cylinder(
                &mut c,
                &mut rng,
                800,
                [0.0, 0.0],
                0.05 * k,
                [-0.04, 0.03],
                Part::Body,
            );
            push_cylinder(
                &mut c,
                &mut rng,
                500,
                [0.0, 0.0],
                0.048 * k,
                [0.03, 0.045],
                Part::Mouth,
            );
            push_box(
                &mut c,
                &mut rng,
                200,
                [-0.04, -0.04, -0.045],
                [0.04, 0.04, -0.04],
                Part::Other,
            );
            // Odd cups have a handle.
            if category == Category::Cup && index % 2 == 1 {
                push_box(
                    &mut c,
                    &mut rng,
                    300,
                    [0.05, -0.01, -0.02],
                    [0.07, 0.01, 0.02],
                    Part::Handle,
                );
            }
        }
        Category::Plate => {
            push_box(
                &mut c,
                &mut rng,
                1200,
                [-0.1, -0.1, -0.005],
                [0.1, 0.1, 0.0],
                Part::SupportSurface,
            );
            push_cylinder(
                &mut c,
                &mut rng,
                300,
                [0.0, 0.0],
                0.11,
                [0.0, 0.015],
                Part::Other,
            );
        }
        Category::Hammer => {
            push_box(
                &mut c,
                &mut rng,
                800,
                [-0.15, -0.012, -0.012],
                [0.08, 0.012, 0.012],
                Part::Handle,
            );
            push_box(
                &mut c,
                &mut rng,
                700,
                [0.08, -0.05, -0.02],
                [0.12, 0.05, 0.02],
                Part::Head,
            );
        }
        Category::Drawer => {
            // A cabinet, the exposed floor of its open drawer in front (+y), a handle.
            let body = ([-0.2, -0.2, -0.1], [0.2, 0.2, 0.1]);
            push_box(&mut c, &mut rng, 900, body.0, body.1, Part::Body);
            let floor = ([-0.15, 0.2, -0.08], [0.15, 0.2 + 0.2 * k, -0.07]);
            push_box(
                &mut c,
                &mut rng,
                600,
                floor.0,
                floor.1,
                Part::DrawerInterior,
            );
            let handle = ([-0.05, 0.41, 0.0], [0.05, 0.43, 0.02]);
            push_box(&mut c, &mut rng, 300, handle.0, handle.1, Part::Handle);
        }
        Category::Case => {
            let (lo, hi) = ([-0.08 * k, -0.03, -0.02], [0.08 * k, 0.03, 0.02]);
            push_box(&mut c, &mut rng, 1000, lo, hi, Part::Body);
        }
        Category::Food => {
            for _ in 0..1200 {
                let u = rng.next() * 2.0 - 1.0;
                let a = rng.next() * std::f32::consts::TAU;
                let s = (1.0 - u * u).sqrt();
                let r = 0.04 * k;
                c.points.push([r * s * a.cos(), r * s * a.sin(), r * u]);
                c.parts.push(Part::Body);
            }
        }
    }
    c
}

/// Views: the points facing a camera above the object at four azimuths.
fn synthetic_model(category: Category, index: usize, views: usize) -> ObjectModel {
    let full = synthetic_cloud(category, index);
    let clouds = (0..views)
        .map(|v| {
            let a = v as f32 * 1.3;
            let dir = [a.cos() * 0.8, a.sin() * 0.8, 0.6];
            let mut view = LabelledCloud::default();
            for (p, part) in full.points.iter().zip(&full.parts) {
                // Keep the front half, plus everything near the top (mouths stay visible).
                if p[0] * dir[0] + p[1] * dir[1] > -0.01 || p[2] > 0.02 {
                    view.points.push(*p);
                    view.parts.push(*part);
                }
            }
            view
        })
        .collect();
    ObjectModel::new(
        &format!("{}_{index:03}", category.name()),
        category,
        &full,
        clouds,
    )
    .unwrap()
}

fn models(per_category: usize) -> Vec<ObjectModel> {
    Category::ALL
        .iter()
        .flat_map(|c| (0..per_category).map(|i| synthetic_model(*c, i, 3)))
        .collect()
}

fn scene_config(padding: Padding) -> SceneConfig {
    SceneConfig {
        num_points: 2400,
        padding,
        augmentation: Augmentation::default(),
    }
}

/// Source part of every scene point, found by exact coordinates.
fn source_parts(scene: &Scene, models: &[ObjectModel]) -> HashMap<[u32; 4], Part> {
    let names: Vec<&str> = scene.instances.split('+').collect();
    let mut map = HashMap::new();
    for (k, name) in names.iter().enumerate().filter(|(_, n)| !n.is_empty()) {
        let model = models.iter().find(|m| m.name == *name).unwrap();
        let view = &model.views[scene.views[k]];
        for (p, part) in view.points.iter().zip(&view.parts) {
            let [x, y, z] = scene.placements[k].apply(*p);
            let flag = if k == 0 { 1.0f32 } else { 0.0 };
            map.insert([x, y, z, flag].map(f32::to_bits), *part);
        }
    }
    map
}

#[test]
fn labels_follow_the_pair_rules() {
    let models = models(2);
    let candidates = Candidates::from_models(&models);
    for (t, pair) in PAIR_TYPES.iter().enumerate() {
        for seed in 0..3u64 {
            let scene = build_scene(
                pair,
                &candidates,
                &scene_config(Padding::Repeat),
                seed + 10 * t as u64,
            )
            .unwrap();
            let parts = source_parts(&scene, &models);
            let mut labelled = 0;
            for (p, &label) in scene.points.iter().zip(&scene.labels) {
                let part = parts[&p.map(f32::to_bits)];
                let (role, category, name) = if p[3] == 1.0 {
                    (
                        ObjectRole::Activated,
                        pair.activated,
                        scene.instances.split('+').next().unwrap(),
                    )
                } else {
                    (
                        ObjectRole::Associated,
                        pair.associated.unwrap(),
                        scene.instances.split('+').nth(1).unwrap(),
                    )
                };
                let has_handle = models.iter().find(|m| m.name == name).unwrap().has_handle;
                assert_eq!(
                    label,
                    point_label(pair, role, category, part, has_handle).class_id(),
                    "{}",
                    pair.name()
                );
                labelled += usize::from(label != 0);
            }
            match pair.function {
                Function::NoFunction => assert_eq!(labelled, 0, "{}", pair.name()),
                _ => assert!(
                    labelled > 100,
                    "{}: {labelled} labelled points",
                    pair.name()
                ),
            }
            assert!(scene
                .labels
                .iter()
                .all(|&l| l == 0 || l == pair.function.class_id()));
        }
    }
}

#[test]
fn label_rule_table() {
    use Category::*;
    use ObjectRole::{Activated as A, Associated as B};
    let pour = PAIR_TYPES[4];
    assert_eq!(
        point_label(&pour, A, Bottle, Part::Mouth, false),
        Function::Pour
    );
    assert_eq!(
        point_label(&pour, B, Cup, Part::Mouth, false),
        Function::Pour
    );
    assert_eq!(
        point_label(&pour, A, Bottle, Part::Neck, false),
        Function::NoFunction
    );
    let pound = PAIR_TYPES[10];
    assert_eq!(
        point_label(&pound, A, Hammer, Part::Head, false),
        Function::Pound
    );
    assert_eq!(
        point_label(&pound, A, Hammer, Part::Handle, false),
        Function::NoFunction
    );
    assert_eq!(
        point_label(&pound, B, Food, Part::Body, false),
        Function::Pound
    );
    let support = PAIR_TYPES[11];
    assert_eq!(
        point_label(&support, A, Plate, Part::SupportSurface, false),
        Function::Support
    );
    assert_eq!(
        point_label(&support, A, Plate, Part::Other, false),
        Function::NoFunction
    );
    assert_eq!(
        point_label(&support, B, Cup, Part::Handle, true),
        Function::Support
    );
    let grasp_cup = PAIR_TYPES[1];
    assert_eq!(
        point_label(&grasp_cup, A, Cup, Part::Handle, true),
        Function::Grasp
    );
    assert_eq!(
        point_label(&grasp_cup, A, Cup, Part::Body, true),
        Function::NoFunction
    );
    assert_eq!(
        point_label(&grasp_cup, A, Cup, Part::Body, false),
        Function::Grasp
    );
    assert_eq!(
        point_label(&PAIR_TYPES[0], A, Bottle, Part::Body, false),
        Function::Grasp
    );
    assert_eq!(
        point_label(&PAIR_TYPES[0], A, Bottle, Part::Mouth, false),
        Function::NoFunction
    );
    assert_eq!(
        point_label(&PAIR_TYPES[2], A, Hammer, Part::Handle, false),
        Function::Grasp
    );
    assert_eq!(
        point_label(&PAIR_TYPES[3], A, Food, Part::Other, false),
        Function::Grasp
    );
    for nf in PAIR_TYPES
        .iter()
        .filter(|p| p.function == Function::NoFunction)
    {
        for part in Part::ALL {
            assert_eq!(
                point_label(nf, A, nf.activated, part, true),
                Function::NoFunction
            );
            assert_eq!(
                point_label(nf, B, nf.associated.unwrap(), part, true),
                Function::NoFunction
            );
        }
    }
}

fn centroid_of(scene: &Scene, role: ObjectRole, class: Option<Function>) -> [f64; 3] {
    let mut sum = [0.0f64; 3];
    let mut n = 0;
    for (p, &l) in scene.points.iter().zip(&scene.labels) {
        let r = if p[3] >= 0.5 {
            ObjectRole::Activated
        } else {
            ObjectRole::Associated
        };
        if r == role && class.is_none_or(|c| c.class_id() == l) {
            (0..3).for_each(|d| sum[d] += f64::from(p[d]));
            n += 1;
        }
    }
    assert!(n > 0);
    sum.map(|s| s / n as f64)
}

#[test]
fn offsets_plus_anchor_centroid_give_states_and_fusion_recovers_them() {
    let models = models(2);
    let candidates = Candidates::from_models(&models);
    for (t, pair) in PAIR_TYPES.iter().enumerate() {
        let scene = build_scene(
            pair,
            &candidates,
            &scene_config(Padding::Repeat),
            100 + t as u64,
        )
        .unwrap();
        for k in 0..3 {
            let (s, o) = (scene.states[k], scene.offsets[k]);
            assert_eq!(s[3..], o[3..], "quaternion is shared");
            match anchor(pair.function, k) {
                None => assert_eq!((s, o), ([0.0; 7], [0.0; 7])),
                Some((role, class)) => {
                    let c = centroid_of(&scene, role, class);
                    for d in 0..3 {
                        let got = f64::from(o[d]) + c[d];
                        assert!(
                            (got - f64::from(s[d])).abs() < 1e-5,
                            "{} state {k}: {got} vs {}",
                            pair.name(),
                            s[d]
                        );
                    }
                    let q = &s[3..];
                    let norm: f32 = q.iter().map(|v| v * v).sum::<f32>().sqrt();
                    assert!((norm - 1.0).abs() < 1e-5 && q[3] >= 0.0, "{q:?}");
                }
            }
        }
        // The inference fusion, fed the ground truth, recovers the states.
        let output = NetworkOutput {
            points: scene.points.clone(),
            labels: scene.labels.clone(),
            offsets: scene.offsets,
        };
        let outcome = fuse(&output, &FusionConfig::default()).unwrap();
        assert_eq!(outcome.function, pair.function, "{}", pair.name());
        assert_eq!(outcome.moving_object, pair.moving_object());
        for (k, state) in outcome.states.iter().enumerate() {
            for d in 0..3 {
                assert!(
                    (state.position[d] - scene.states[k][d]).abs() < 1e-5,
                    "{} state {k}",
                    pair.name()
                );
            }
            let q = state.orientation;
            let want = &scene.states[k][3..];
            let dot = (q.x * want[0] + q.y * want[1] + q.z * want[2] + q.w * want[3]).abs();
            assert!(dot > 1.0 - 1e-5);
        }
    }
}

#[test]
fn state_rules_pour_side_grasp_approach_support_and_pound_heights() {
    let models = models(2);
    let candidates = Candidates::from_models(&models);
    let cfg = scene_config(Padding::Repeat);
    let mut sides = [0, 0];
    for seed in 0..40 {
        let scene = build_scene(&PAIR_TYPES[4], &candidates, &cfg, seed).unwrap();
        let a = scene.placements[0].translation;
        let b = scene.placements[1].translation;
        let [s1, s2, s3] = scene.states;
        assert_eq!(s1[3..], [0.0, 0.0, 0.0, 1.0], "start upright");
        // Rotated +z of the goal pose leans towards the associated object.
        let q = glam::Quat::from_xyzw(s3[3], s3[4], s3[5], s3[6]);
        let lean = (q * glam::Vec3::Z).x;
        let toward = b[0] - a[0];
        assert!(
            lean * toward > 0.0 || toward.abs() < 0.01,
            "lean {lean}, toward {toward}"
        );
        sides[usize::from(toward > 0.0)] += 1;
        assert!(s2[2] > s3[2], "middle above goal");
        assert!(s3[2] > b[2], "goal above the associated mouth region");
        let q2 = glam::Quat::from_xyzw(s2[3], s2[4], s2[5], s2[6]);
        assert!(
            (q2 * glam::Vec3::Z).z > (q * glam::Vec3::Z).z,
            "tilted further at the goal"
        );
    }
    assert!(sides[0] > 0 && sides[1] > 0, "both sides occur: {sides:?}");

    for seed in 0..10 {
        let scene = build_scene(&PAIR_TYPES[0], &candidates, &cfg, seed).unwrap();
        assert_eq!(scene.states[0], scene.states[1]);
        assert_eq!(scene.states[0], scene.states[2]);
        let s = scene.states[0];
        let q = glam::Quat::from_xyzw(s[3], s[4], s[5], s[6]);
        let approach = q * glam::Vec3::Z;
        assert!(approach.z.abs() < 1e-5, "horizontal approach");
        let away = glam::Vec3::new(s[0], s[1], 0.0).normalize();
        assert!(approach.dot(away) > 0.999, "approach from the origin side");
    }

    for seed in 0..10 {
        let scene = build_scene(&PAIR_TYPES[11], &candidates, &cfg, seed).unwrap();
        let [s1, s2, s3] = scene.states;
        let plate_t = scene.placements[0].translation;
        assert!((s3[0] - s2[0]).abs() < 1e-6 && (s2[2] - s3[2] - 0.15).abs() < 1e-5);
        assert!((s3[0] - plate_t[0]).abs() < 0.02 * 1.2 && s3[2] > plate_t[2]);
        assert!((s1[0] - scene.placements[1].translation[0]).abs() < 0.02);
        let scene = build_scene(&PAIR_TYPES[10], &candidates, &cfg, seed).unwrap();
        let [_, p2, p3] = scene.states;
        let food_t = scene.placements[1].translation;
        let food_top = food_t[2] + 0.04 * 1.05 * scene.placements[1].scale;
        assert!(p3[2] > food_top - 1e-3 && (p2[2] - p3[2] - 0.15).abs() < 1e-5);
    }
}

#[test]
fn augmentation_ranges_and_minimum_distance() {
    let models = models(2);
    let candidates = Candidates::from_models(&models);
    let cfg = scene_config(Padding::Repeat);
    let (mut min_scale, mut max_scale) = (f32::MAX, f32::MIN);
    for seed in 0..200 {
        let pair = &PAIR_TYPES[4 + (seed as usize) % 20];
        let scene = build_scene(pair, &candidates, &cfg, seed).unwrap();
        for p in &scene.placements {
            assert!((0.8..=1.2).contains(&p.scale));
            assert!(p.translation.iter().all(|t| (-1.0..=1.0).contains(t)));
            min_scale = min_scale.min(p.scale);
            max_scale = max_scale.max(p.scale);
        }
        let names: Vec<&str> = scene.instances.split('+').collect();
        let c: Vec<glam::Vec3> = (0..2)
            .map(|k| {
                let m = models.iter().find(|m| m.name == names[k]).unwrap();
                let v = &m.views[scene.views[k]];
                let sum: glam::Vec3 = v
                    .points
                    .iter()
                    .map(|p| glam::Vec3::from(scene.placements[k].apply(*p)))
                    .sum();
                sum / v.points.len() as f32
            })
            .collect();
        assert!(
            c[0].distance(c[1]) >= 0.2 - 1e-4,
            "seed {seed}: {}",
            c[0].distance(c[1])
        );
    }
    assert!(
        min_scale < 0.85 && max_scale > 1.15,
        "{min_scale} {max_scale}"
    );

    // A translation range that cannot separate the objects is an error, not a hang.
    let mut tight = cfg;
    tight.augmentation.translation_m = [0.0, 0.0];
    tight.augmentation.max_attempts = 5;
    let err = build_scene(&PAIR_TYPES[4], &candidates, &tight, 1)
        .unwrap_err()
        .to_string();
    assert!(err.contains("0.2 m apart"), "{err}");
}

#[test]
fn padding_modes_and_point_count() {
    // Tiny views: 2 x ~60 points, padded to 2400.
    let small: Vec<ObjectModel> = Category::ALL
        .iter()
        .map(|&c| {
            let full = synthetic_cloud(c, 0);
            let view = LabelledCloud {
                points: full.points.iter().step_by(25).copied().collect(),
                parts: full.parts.iter().step_by(25).copied().collect(),
            };
            ObjectModel::new(c.name(), c, &full, vec![view]).unwrap()
        })
        .collect();
    let candidates = Candidates::from_models(&small);
    let pair = &PAIR_TYPES[13]; // support(plate, food)
    let real = small[3].views[0].len() + small[5].views[0].len();
    let repeat = build_scene(pair, &candidates, &scene_config(Padding::Repeat), 5).unwrap();
    let zeros = build_scene(pair, &candidates, &scene_config(Padding::Zeros), 5).unwrap();
    for s in [&repeat, &zeros] {
        assert_eq!(s.points.len(), 2400);
        assert_eq!(s.labels.len(), 2400);
    }
    let parts = source_parts(&repeat, &small);
    assert!(
        repeat
            .points
            .iter()
            .all(|p| parts.contains_key(&p.map(f32::to_bits))),
        "repeat pads with real points"
    );
    let pads = zeros.points.iter().filter(|p| **p == [0.0; 4]).count();
    assert_eq!(pads, 2400 - real);
    assert!(zeros.points[real..].iter().all(|p| *p == [0.0; 4]));
    assert!(zeros.labels[real..].iter().all(|&l| l == 0));

    // Larger clouds are subsampled to exactly N.
    let models = models(1);
    let candidates = Candidates::from_models(&models);
    let mut cfg = scene_config(Padding::Zeros);
    cfg.num_points = 700;
    let s = build_scene(&PAIR_TYPES[5], &candidates, &cfg, 3).unwrap();
    assert_eq!(s.points.len(), 700);
    assert!(s.points.iter().all(|p| *p != [0.0; 4]));
}

#[test]
fn scenes_are_deterministic_for_a_seed() {
    let models = models(2);
    let candidates = Candidates::from_models(&models);
    let cfg = scene_config(Padding::Repeat);
    let a = build_scene(&PAIR_TYPES[7], &candidates, &cfg, 9).unwrap();
    assert_eq!(
        a,
        build_scene(&PAIR_TYPES[7], &candidates, &cfg, 9).unwrap()
    );
    assert_ne!(
        a.points,
        build_scene(&PAIR_TYPES[7], &candidates, &cfg, 10)
            .unwrap()
            .points
    );
}

fn sample_scenes(count: usize) -> Vec<Scene> {
    let models = models(2);
    let candidates = Candidates::from_models(&models);
    let mut cfg = scene_config(Padding::Repeat);
    cfg.num_points = 64;
    (0..count)
        .map(|i| build_scene(&PAIR_TYPES[i % 24], &candidates, &cfg, i as u64).unwrap())
        .collect()
}

fn info(split: Split, index: usize, first: usize) -> ShardInfo {
    ShardInfo {
        split,
        shard_index: index,
        first_scene: first,
        config_json: "{}".into(),
    }
}

#[test]
fn shard_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = sample_scenes(30);
    shard::write_shard(dir.path(), &scenes[..20], &info(Split::Val, 0, 0)).unwrap();
    shard::write_shard(dir.path(), &scenes[20..], &info(Split::Val, 1, 20)).unwrap();
    // Shards written by hand have no manifest: the shard-level loader reads them.
    let (set, extras) = shard::load_shards(dir.path(), Split::Val).unwrap();
    assert_eq!(set.len(), 30);
    assert_eq!(set.num_points, 64);
    let flat: Vec<f32> = scenes
        .iter()
        .flat_map(|s| s.points.iter().flatten().copied())
        .collect();
    assert_eq!(set.points, flat);
    assert_eq!(
        set.labels,
        scenes
            .iter()
            .flat_map(|s| s.labels.clone())
            .collect::<Vec<_>>()
    );
    assert_eq!(
        set.states,
        scenes
            .iter()
            .flat_map(|s| s.states.iter().flatten().copied())
            .collect::<Vec<_>>()
    );
    assert_eq!(
        set.offsets,
        scenes
            .iter()
            .flat_map(|s| s.offsets.iter().flatten().copied())
            .collect::<Vec<_>>()
    );
    assert_eq!(
        set.function,
        scenes
            .iter()
            .map(|s| s.function().class_id())
            .collect::<Vec<_>>()
    );
    assert_eq!(
        set.instances,
        scenes
            .iter()
            .map(|s| s.instances.clone())
            .collect::<Vec<_>>()
    );
    assert_eq!(
        extras.pair_types,
        (0..30).map(|i| (i % 24) as u8).collect::<Vec<_>>()
    );
    assert_eq!(extras.objects[0], [Category::Bottle.id(), 255]);
    assert_eq!(set, shard::load_shards(dir.path(), Split::Val).unwrap().0);
    // No temp files left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
}

fn expect_error(dir: &Path, split: Split, needles: &[&str]) {
    let err = shard::load_shards(dir, split).unwrap_err().to_string();
    for n in needles {
        assert!(err.contains(n), "'{err}' should mention '{n}'");
    }
}

#[test]
fn load_split_names_bad_shards_and_tensors() {
    let scenes = sample_scenes(4);
    let base = tempfile::tempdir().unwrap();
    let missing = base.path().join("nope");
    expect_error(&missing, Split::Train, &["nope"]);
    expect_error(base.path(), Split::Train, &["no train shards"]);

    let write = |mutate: &dyn Fn(&mut Vec<Scene>)| {
        let dir = tempfile::tempdir().unwrap();
        let mut s = scenes.clone();
        mutate(&mut s);
        shard::write_shard(dir.path(), &s, &info(Split::Train, 0, 0)).unwrap();
        dir
    };
    let d = write(&|s| s[1].labels[3] = 7);
    expect_error(
        d.path(),
        Split::Train,
        &["train-00000.safetensors", "'labels'", "scene 1 point 3"],
    );
    let d = write(&|s| s[2].points[5][1] = f32::NAN);
    expect_error(
        d.path(),
        Split::Train,
        &["train-00000.safetensors", "'points'", "not finite"],
    );
    let d = write(&|s| s[2].points[5][3] = 0.5);
    expect_error(d.path(), Split::Train, &["'points'", "activated flag"]);
    let d = write(&|s| s[0].states[1][6] = 3.0);
    expect_error(d.path(), Split::Train, &["'states'", "not unit"]);
    let d = write(&|s| s[4 % 4].offsets[0][0] = f32::INFINITY);
    expect_error(d.path(), Split::Train, &["'offsets'"]);
    // Wrong split name in the file's metadata.
    let d = tempfile::tempdir().unwrap();
    let bytes = shard::encode_shard(&scenes, &info(Split::Val, 0, 0)).unwrap();
    std::fs::write(d.path().join("train-00000.safetensors"), bytes).unwrap();
    expect_error(d.path(), Split::Train, &["split 'val'"]);

    // Bad shape: points with 3 channels, written by hand.
    let d = tempfile::tempdir().unwrap();
    let pts = vec![0u8; 4 * 2 * 3 * 4];
    let lab = vec![0u8; 4 * 2];
    let pose = vec![0u8; 4 * 21 * 4];
    let fun = vec![0u8; 4];
    let obj = vec![0u8; 8];
    use safetensors::{tensor::TensorView, Dtype};
    let tensors = vec![
        (
            "points",
            TensorView::new(Dtype::F32, vec![4, 2, 3], &pts).unwrap(),
        ),
        (
            "labels",
            TensorView::new(Dtype::U8, vec![4, 2], &lab).unwrap(),
        ),
        (
            "states",
            TensorView::new(Dtype::F32, vec![4, 3, 7], &pose).unwrap(),
        ),
        (
            "offsets",
            TensorView::new(Dtype::F32, vec![4, 3, 7], &pose).unwrap(),
        ),
        (
            "function",
            TensorView::new(Dtype::U8, vec![4], &fun).unwrap(),
        ),
        (
            "objects",
            TensorView::new(Dtype::U8, vec![4, 2], &obj).unwrap(),
        ),
        (
            "pair_type",
            TensorView::new(Dtype::U8, vec![4], &fun).unwrap(),
        ),
    ];
    let meta: HashMap<String, String> = [
        ("schema_version", "1"),
        ("split", "test"),
        ("shard_index", "0"),
        ("first_scene", "0"),
        ("config", "{}"),
        ("instances", "[\"a+\",\"a+\",\"a+\",\"a+\"]"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    let bytes = safetensors::serialize(tensors, Some(meta)).unwrap();
    std::fs::write(d.path().join("test-00000.safetensors"), &bytes).unwrap();
    expect_error(
        d.path(),
        Split::Test,
        &["test-00000.safetensors", "'points'", "shape [4, 2, 3]"],
    );

    // A gap in the shard sequence.
    let d = tempfile::tempdir().unwrap();
    shard::write_shard(d.path(), &scenes, &info(Split::Train, 0, 0)).unwrap();
    shard::write_shard(d.path(), &scenes, &info(Split::Train, 2, 8)).unwrap();
    expect_error(d.path(), Split::Train, &["train-00002", "missing"]);
}

fn small_config() -> GenerateConfig {
    let mut c = GenerateConfig {
        seed: 7,
        catalogue: mechknow::data::catalogue::CatalogueCounts {
            bottle: 4,
            bowl: 4,
            cup: 4,
            plate: 4,
            hammer: 4,
            food: 4,
            ..Default::default()
        },
        points_per_scene: 128,
        shard_size: 10,
        ..Default::default()
    };
    c.held_out.val = 1;
    c.held_out.test = 1;
    c.scenes_per_pair.train = 2;
    c.scenes_per_pair.val = 1;
    c.scenes_per_pair.test = 1;
    c
}

fn synthetic_models_for(config: &GenerateConfig, job: Job) -> HashMap<InstanceRef, ObjectModel> {
    generate::needed_instances(config, job)
        .unwrap()
        .into_iter()
        .map(|r| (r, synthetic_model(r.category, r.index, 2)))
        .collect()
}

#[test]
fn sharded_generation_equals_one_job_bit_for_bit() {
    let config = small_config();
    let one = tempfile::tempdir().unwrap();
    let models = synthetic_models_for(&config, Job::SINGLE);
    let files = generate::write_job(
        &config,
        &models,
        one.path(),
        Job::SINGLE,
        &Progress::quiet(),
    )
    .unwrap();
    // 48 train scenes in 5 shards, 24 val in 3, 24 test in 3.
    assert_eq!(files.len(), 11);
    let many = tempfile::tempdir().unwrap();
    for k in 0..3 {
        let job = Job { index: k, count: 3 };
        let models = synthetic_models_for(&config, job);
        generate::write_job(&config, &models, many.path(), job, &Progress::quiet()).unwrap();
        if k == 0 {
            let err = generate::merge(many.path()).unwrap_err().to_string();
            assert!(err.contains("missing"), "{err}");
        }
    }
    for f in &files {
        let name = f.file_name().unwrap();
        let same = std::fs::read(f).unwrap() == std::fs::read(many.path().join(name)).unwrap();
        assert!(same, "{name:?} differs between 1 and 3 jobs");
    }
    let m1 = generate::merge(one.path()).unwrap();
    let m3 = generate::merge(many.path()).unwrap();
    assert_eq!(m1, m3);
    assert_eq!(m1.splits["train"].scenes, 48);
    assert_eq!(m1.splits["train"].functions["no_function"], 20);
    assert_eq!(m1.splits["val"].pair_types.len(), 24);
    assert!(one.path().join("dataset.json").exists());
    let table = generate::summary_table(&m1);
    assert!(table.contains("| grasp | 8 | 4 | 4 |"), "{table}");

    // Instances never cross splits.
    let train = load_split(one.path(), Split::Train).unwrap();
    let val = load_split(one.path(), Split::Val).unwrap();
    let names = |s: &mechknow::data::shard::SceneSet| -> std::collections::HashSet<String> {
        s.instances
            .iter()
            .flat_map(|i| i.split('+').map(str::to_string))
            .filter(|n| !n.is_empty())
            .collect()
    };
    assert!(names(&train).is_disjoint(&names(&val)));
    assert_eq!(train.num_points, 128);

    // A different shard size gives the same scenes.
    let mut resharded = config.clone();
    resharded.shard_size = 7;
    let other = tempfile::tempdir().unwrap();
    generate::write_job(
        &resharded,
        &models,
        other.path(),
        Job::SINGLE,
        &Progress::quiet(),
    )
    .unwrap();
    let again = shard::load_shards(other.path(), Split::Train).unwrap().0;
    assert_eq!(again.points, train.points);
    assert_eq!(again.offsets, train.offsets);
}

#[test]
fn cli_merge_prints_the_summary_and_rejects_bad_input() {
    let config = small_config();
    let dir = tempfile::tempdir().unwrap();
    let models = synthetic_models_for(&config, Job::SINGLE);
    generate::write_job(
        &config,
        &models,
        dir.path(),
        Job::SINGLE,
        &Progress::quiet(),
    )
    .unwrap();
    let bin = env!("CARGO_BIN_EXE_mechknow");
    let out = std::process::Command::new(bin)
        .args(["generate", "--merge"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("| no_function | 20 | 10 | 10 |"), "{table}");
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("dataset.json")).unwrap()).unwrap();
    assert_eq!(manifest["splits"]["test"]["scenes"], 24);
    assert_eq!(manifest["config"]["seed"], 7);

    std::fs::remove_file(dir.path().join("val-00001.safetensors")).unwrap();
    let out = std::process::Command::new(bin)
        .args(["generate", "--merge"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("val-00001.safetensors: missing"));
    let out = std::process::Command::new(bin)
        .args([
            "generate", "--config", "x.toml", "--out", "y", "--shard", "2/2",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--shard '2/2'"));
}

#[test]
fn split_assignment_holds_out_instances() {
    let config = GenerateConfig::default();
    let a = generate::split_assignment(&config).unwrap();
    let count = |s: Split, c: Category| a[&s].iter().filter(|r| r.category == c).count();
    assert_eq!(count(Split::Val, Category::Hammer), 3);
    assert_eq!(count(Split::Test, Category::Hammer), 2);
    assert_eq!(count(Split::Train, Category::Hammer), 3);
    assert_eq!(count(Split::Train, Category::Bottle), 25);
    assert_eq!(a.values().map(Vec::len).sum::<usize>(), 146);
    assert_eq!(config.scenes_in(Split::Train), 12_000);
    assert_eq!(config.scenes_in(Split::Val), 1_200);
    assert_eq!(generate::shard_plan(&config).len(), 12 + 2 + 2);
    assert!(Job::parse("3/4").is_ok());
    for bad in ["4/4", "1", "a/b", "0/0"] {
        assert!(Job::parse(bad).is_err(), "{bad}");
    }
}

#[test]
fn config_files_and_errors() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/configs");
    let paper = GenerateConfig::load(&root.join("data-paper.toml")).unwrap();
    assert_eq!(paper, GenerateConfig::default());
    let small = GenerateConfig::load(&root.join("data-small.toml")).unwrap();
    assert!(small.scenes_in(Split::Train) < paper.scenes_in(Split::Train));
    generate::split_assignment(&small).unwrap();
    let varied = GenerateConfig::load(&root.join("data-varied.toml")).unwrap();
    assert_eq!(varied.augmentation.yaw_deg, [0.0, 360.0]);
    generate::split_assignment(&varied).unwrap();
    // Table I's fully visible twin of the shipped model's data differs in that alone.
    let orders = GenerateConfig::load(&root.join("data-orders.toml")).unwrap();
    let mut full = GenerateConfig::load(&root.join("data-orders-full.toml")).unwrap();
    assert_eq!(full.views.visibility, Visibility::Full);
    assert_eq!(orders.views.visibility, Visibility::Partial);
    full.views.visibility = Visibility::Partial;
    assert_eq!(full, orders);
    // The paper's few-shot view counts, one view of each of 7 drawers and 15 cases.
    let few = GenerateConfig::load(&root.join("data-contain-varied.toml")).unwrap();
    let train = &generate::split_assignment(&few).unwrap()[&Split::Train];
    let count = |c: Category| train.iter().filter(|i| i.category == c && !i.open).count();
    assert_eq!(few.views.views, 1);
    assert_eq!((count(Category::Drawer), count(Category::Case)), (7, 15));
    for (text, key) in [
        ("[augmentation]\nyaw_deg = [10.0, 0.0]\n", "yaw_deg"),
        ("[augmentation]\nyaw_deg = [0.0, 720.0]\n", "yaw_deg"),
        ("[augmentation]\njitter_m = 0.5\n", "jitter_m"),
        ("[augmentation]\njitter_m = nan\n", "jitter_m"),
        ("[augmentation]\nholes = 100\n", "holes"),
        (
            "[augmentation]\nhole_radius_m = [0.0, 0.01]\n",
            "hole_radius_m",
        ),
        (
            "[augmentation]\npour_approach = \"north\"\n",
            "pour_approach",
        ),
    ] {
        let err = GenerateConfig::from_toml(text, "aug.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("aug.toml") && err.contains(key),
            "{text}: {err}"
        );
    }

    let err = GenerateConfig::from_toml("seed = 1\nshards_size = 3\n", "cfg.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("cfg.toml") && err.contains("shards_size"),
        "{err}"
    );
    let err = GenerateConfig::from_toml("[augmentation]\nscale = \"big\"\n", "cfg.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("cfg.toml") && err.contains("scale"), "{err}");
    let err = GenerateConfig::from_toml("[catalogue]\nhammer = 4\n", "cfg.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("hammer"), "{err}");
    let err = GenerateConfig::from_toml("padding = \"mirror\"\n", "x.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("padding") || err.contains("mirror"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let err = GenerateConfig::load(&dir.path().join("absent.toml"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("absent.toml"), "{err}");
}

mod corrupt {
    use super::*;
    use proptest::prelude::*;

    fn valid_bytes() -> &'static [u8] {
        static BYTES: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
        BYTES.get_or_init(|| {
            shard::encode_shard(&sample_scenes(3), &info(Split::Train, 0, 0)).unwrap()
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        #[test]
        fn truncated_shards_are_errors(cut in 0usize..1_000_000) {
            let bytes = valid_bytes();
            let cut = cut % bytes.len();
            prop_assert!(shard::decode_shard(&bytes[..cut], "cut", None).is_err());
        }

        #[test]
        fn mutated_shards_never_panic(flips in proptest::collection::vec((0usize..1_000_000, any::<u8>()), 1..8)) {
            let mut bytes = valid_bytes().to_vec();
            let len = bytes.len();
            // Most flips land in the header, where the parser is most exposed.
            for (i, v) in flips {
                let at = if i % 2 == 0 { i % 600.min(len) } else { i % len };
                bytes[at] = v;
            }
            let _ = shard::decode_shard(&bytes, "mutated", None);
        }
    }
}

fn varied_config() -> SceneConfig {
    let mut cfg = scene_config(Padding::Repeat);
    cfg.augmentation.yaw_deg = [0.0, 360.0];
    cfg.augmentation.pour_approach = mechknow::data::config::PourApproach::Facing;
    cfg.augmentation.jitter_m = 0.002;
    cfg.augmentation.holes = 2;
    cfg
}

/// Centroid of the scene points of `role` labelled `function`, as f32 xyz.
fn labelled_centroid(
    points: &[[f32; 4]],
    labels: &[u8],
    role: ObjectRole,
    f: Function,
) -> glam::Vec3 {
    let mut sum = glam::DVec3::ZERO;
    let mut n = 0;
    for (p, &l) in points.iter().zip(labels) {
        let activated = p[3] >= 0.5;
        if activated == (role == ObjectRole::Activated) && l == f.class_id() {
            sum += glam::Vec3::new(p[0], p[1], p[2]).as_dvec3();
            n += 1;
        }
    }
    assert!(n > 0, "no {f:?} points on the {role:?} object");
    (sum / n as f64).as_vec3()
}

/// The relations the state rules promise, checked on a scene's own points: pour
/// approaches the associated mouth from the activated mouth's side and tilts towards
/// it; the pound goal is above the target within its footprint; the support goal is
/// above the plate's support surface; offsets plus anchors give the states.
fn check_state_relations(
    name: &str,
    points: &[[f32; 4]],
    labels: &[u8],
    function: Function,
    states: &[[f32; 7]; 3],
    offsets: &[[f32; 7]; 3],
) {
    use glam::{Quat, Vec3};
    let pos = |s: &[f32; 7]| Vec3::new(s[0], s[1], s[2]);
    let quat = |s: &[f32; 7]| Quat::from_xyzw(s[3], s[4], s[5], s[6]);
    for k in 0..3 {
        if let Some((role, class)) = anchor(function, k) {
            let c = mechknow::data::scene::anchor_centroid(points, labels, role, class).unwrap();
            for d in 0..3 {
                assert!(
                    (offsets[k][d] + c[d] - states[k][d]).abs() < 1e-4,
                    "{name}: state {k} axis {d}: offset + anchor != state"
                );
            }
        }
    }
    let bounds = |role: ObjectRole, f: Option<Function>| {
        let (mut lo, mut hi) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
        for (p, &l) in points.iter().zip(labels) {
            let activated = p[3] >= 0.5;
            if activated == (role == ObjectRole::Activated) && f.is_none_or(|f| f.class_id() == l) {
                lo = lo.min(Vec3::new(p[0], p[1], p[2]));
                hi = hi.max(Vec3::new(p[0], p[1], p[2]));
            }
        }
        (lo, hi)
    };
    match function {
        Function::Pour => {
            let a = labelled_centroid(points, labels, ObjectRole::Activated, Function::Pour);
            let b = labelled_centroid(points, labels, ObjectRole::Associated, Function::Pour);
            let toward = (b - a).truncate().normalize();
            let lean = (quat(&states[2]) * Vec3::Z).truncate().normalize();
            assert!(
                lean.dot(toward) > 0.99,
                "{name}: the goal tilts towards the associated mouth ({lean} vs {toward})"
            );
            let back = (pos(&states[1]) - b).truncate().normalize();
            assert!(
                back.dot(toward) < -0.9,
                "{name}: the middle state is on the activated side ({back} vs {toward})"
            );
            assert!(
                states[1][2] > states[2][2] && states[2][2] > b.z,
                "{name}: heights"
            );
            assert!(
                (pos(&states[0]) - a).length() < 0.03,
                "{name}: the start is at the activated mouth"
            );
        }
        Function::Pound => {
            let (lo, hi) = bounds(ObjectRole::Associated, None);
            let goal = pos(&states[2]);
            assert!(
                goal.x >= lo.x && goal.x <= hi.x && goal.y >= lo.y && goal.y <= hi.y,
                "{name}: the strike lands within the target's footprint"
            );
            assert!(
                goal.z > hi.z - 0.01,
                "{name}: the head ends on top of the target"
            );
            let head = labelled_centroid(points, labels, ObjectRole::Activated, Function::Pound);
            assert!(
                (pos(&states[0]) - head).length() < 0.03,
                "{name}: the start is at the head"
            );
        }
        Function::Support => {
            let (lo, hi) = bounds(ObjectRole::Activated, Some(Function::Support));
            let goal = pos(&states[2]);
            assert!(
                goal.x >= lo.x - 0.01
                    && goal.x <= hi.x + 0.01
                    && goal.y >= lo.y - 0.01
                    && goal.y <= hi.y + 0.01,
                "{name}: the object lands over the support surface"
            );
            assert!(goal.z > hi.z, "{name}: above the surface");
        }
        Function::Grasp => {
            // The hand's orientation: +x down, +z (the approach) horizontal.
            for (k, s) in states.iter().enumerate() {
                let q = quat(s);
                assert!(
                    (q * Vec3::X).z < -0.999 && (q * Vec3::Z).z.abs() < 1e-3,
                    "{name}: state {k}: the hand points down and approaches level"
                );
            }
        }
        _ => {}
    }
}

#[test]
fn pose_variety_turns_states_with_their_objects() {
    let models = models(2);
    let candidates = Candidates::from_models(&models);
    let cfg = varied_config();
    let mut yaw_quadrants = [0usize; 4];
    let mut pour_quadrants = [0usize; 4];
    // The four grasp types first (seeds 0-11), then the 20 pair types.
    for seed in 0..132u64 {
        let pair = if seed < 12 {
            &PAIR_TYPES[(seed as usize) % 4]
        } else {
            &PAIR_TYPES[4 + (seed as usize - 12) % 20]
        };
        let scene = build_scene(pair, &candidates, &cfg, 1000 + seed).unwrap();
        for p in &scene.placements {
            assert!((0.0..=std::f32::consts::TAU).contains(&p.yaw));
            yaw_quadrants[(p.yaw / std::f32::consts::FRAC_PI_2) as usize % 4] += 1;
        }
        let name = format!("{} seed {seed}", pair.name());
        check_state_relations(
            &name,
            &scene.points,
            &scene.labels,
            pair.function,
            &scene.states,
            &scene.offsets,
        );
        if pair.function == Function::Pour {
            let q = glam::Quat::from_xyzw(
                scene.states[2][3],
                scene.states[2][4],
                scene.states[2][5],
                scene.states[2][6],
            );
            let lean = q * glam::Vec3::Z;
            let angle = lean.y.atan2(lean.x).rem_euclid(std::f32::consts::TAU);
            pour_quadrants[(angle / std::f32::consts::FRAC_PI_2) as usize % 4] += 1;
        }
        // Turned about the vertical through any point, the relations still hold.
        for degrees in [90.0f32, 180.0, 237.0] {
            let (mut points, mut states, mut offsets) =
                (scene.points.clone(), scene.states, scene.offsets);
            mechknow::data::scene::rotate_about_vertical(
                &mut points,
                &mut states,
                &mut offsets,
                [0.3, -0.2],
                degrees.to_radians(),
                pair.function == Function::Grasp,
            );
            check_state_relations(
                &format!("{name} turned {degrees}"),
                &points,
                &scene.labels,
                pair.function,
                &states,
                &offsets,
            );
        }
    }
    assert!(
        yaw_quadrants.iter().all(|&n| n > 10),
        "yaws cover the circle: {yaw_quadrants:?}"
    );
    assert!(
        pour_quadrants.iter().all(|&n| n > 0),
        "pour comes from every quadrant: {pour_quadrants:?}"
    );

    // The paper's data is unchanged by the new keys at their defaults: no yaw, pour
    // along x only.
    let paper = scene_config(Padding::Repeat);
    for seed in 0..30 {
        let scene = build_scene(&PAIR_TYPES[4], &candidates, &paper, seed).unwrap();
        assert!(scene.placements.iter().all(|p| p.yaw == 0.0));
        let q = glam::Quat::from_xyzw(
            scene.states[2][3],
            scene.states[2][4],
            scene.states[2][5],
            scene.states[2][6],
        );
        assert!(
            (q * glam::Vec3::Z).y.abs() < 1e-6,
            "pour tilts about y only"
        );
    }
}

#[test]
fn a_wrong_state_fails_the_relation_check() {
    // The checks above can fail: a pour goal tilted away from the associated mouth,
    // and a pound goal moved off the target, are both caught.
    let models = models(2);
    let candidates = Candidates::from_models(&models);
    let cfg = varied_config();
    let scene = build_scene(&PAIR_TYPES[4], &candidates, &cfg, 7).unwrap();
    let mut states = scene.states;
    let q = glam::Quat::from_xyzw(states[2][3], states[2][4], states[2][5], states[2][6]);
    let flipped = glam::Quat::from_rotation_z(std::f32::consts::PI) * q;
    states[2][3..].copy_from_slice(&flipped.to_array());
    let r = std::panic::catch_unwind(|| {
        check_state_relations(
            "flipped",
            &scene.points,
            &scene.labels,
            Function::Pour,
            &states,
            &scene.offsets,
        )
    });
    assert!(r.is_err(), "a pour tilted away passes");
    let pound = PAIR_TYPES
        .iter()
        .position(|p| p.function == Function::Pound)
        .unwrap();
    let scene = build_scene(&PAIR_TYPES[pound], &candidates, &cfg, 7).unwrap();
    let mut states = scene.states;
    let mut offsets = scene.offsets;
    states[2][0] += 0.5;
    offsets[2][0] += 0.5;
    let r = std::panic::catch_unwind(|| {
        check_state_relations(
            "moved",
            &scene.points,
            &scene.labels,
            Function::Pound,
            &states,
            &offsets,
        )
    });
    assert!(r.is_err(), "a strike beside the target passes");
}

/// Contain follows support: the open drawer's interior and the whole case carry the
/// added class (id 5), the case moves from its place to above the drawer's exposed
/// floor and onto it, turned along the drawer's width; offsets are anchored on the
/// class-5 points as the fusion anchors support.
#[test]
fn contain_scenes_label_the_interior_and_the_case_and_lower_it_in() {
    use mechknow::data::pairs::CONTAIN_PAIR_TYPES;
    use mechknow::data::scene::anchor_centroid_of;
    let contain = CONTAIN_PAIR_TYPES[2];
    let closed = synthetic_model(Category::Drawer, 0, 3);
    let open = synthetic_model(Category::Drawer, 1, 3).with_open(true);
    let case = synthetic_model(Category::Case, 0, 3);
    let config = SceneConfig {
        num_points: 2400,
        padding: Padding::Repeat,
        augmentation: Augmentation {
            yaw_deg: [0.0, 360.0],
            ..Augmentation::default()
        },
    };
    // Without an open drawer there is nothing to draw from.
    let only_closed = Candidates::from_models([&closed, &case]);
    let e = build_scene(&contain, &only_closed, &config, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no open drawer"), "{e}");
    let candidates = Candidates::from_models([&closed, &open, &case]);
    for seed in 0..4 {
        let s = build_scene(&contain, &candidates, &config, seed).unwrap();
        assert!(
            s.instances.starts_with(&format!("{}+", open.name)),
            "{}",
            s.instances
        );
        assert!(s.labels.iter().all(|&l| l == 0 || l == 5));
        // Every case point is contain; the drawer's are contain only on its interior.
        let case_points = s.points.iter().zip(&s.labels).filter(|(p, _)| p[3] == 0.0);
        assert!(case_points.clone().count() > 100);
        assert!(case_points.clone().all(|(_, &l)| l == 5));
        let drawer_contain = s
            .points
            .iter()
            .zip(&s.labels)
            .filter(|(p, &l)| p[3] == 1.0 && l == 5)
            .count();
        let drawer_all = s.points.iter().filter(|p| p[3] == 1.0).count();
        assert!(
            drawer_contain > 50 && drawer_contain < drawer_all,
            "{drawer_contain} of {drawer_all}"
        );
        // States: S1 the case's centroid at its place, S3 on the interior floor, S2
        // straight above S3; S2 and S3 turned by the same yaw, S1 not.
        let (drawer_p, case_p) = (s.placements[0], s.placements[1]);
        let floor_z = drawer_p.translation[2] + drawer_p.scale * (-0.08 - 0.0);
        let case_height = case_p.scale * 0.02;
        let [s1, s2, s3] = s.states;
        assert_eq!(&s1[3..], &[0.0, 0.0, 0.0, 1.0]);
        assert!(
            (s3[2] - floor_z - case_height).abs() < 0.01,
            "{s3:?} floor {floor_z}"
        );
        assert!((s2[2] - s3[2] - 0.15).abs() < 1e-5 && s2[0] == s3[0] && s2[1] == s3[1]);
        assert_eq!(&s2[3..], &s3[3..]);
        let yaw = 2.0 * s3[5].atan2(s3[6]);
        let mut d = (drawer_p.yaw - case_p.yaw - yaw).rem_euclid(std::f32::consts::PI);
        if d > 1.0 {
            d -= std::f32::consts::PI;
        }
        assert!(
            d.abs() < 1e-3,
            "yaw {yaw} aligns the case with the drawer ({d})"
        );
        assert!(
            yaw.abs() <= std::f32::consts::FRAC_PI_2 + 1e-4,
            "the smaller turn: {yaw}"
        );
        // Offsets: S1 from the case's contain points, S2 and S3 from the drawer's.
        use mechknow::infer::ObjectRole::{Activated, Associated};
        for (k, role) in [(0, Associated), (1, Activated), (2, Activated)] {
            let c = anchor_centroid_of(&s.points, &s.labels, role, Some(5)).unwrap();
            for (d, c) in c.iter().enumerate() {
                assert!(
                    (s.offsets[k][d] + c - s.states[k][d]).abs() < 1e-5,
                    "state {k}"
                );
            }
        }
    }
    // The grasp types: the drawer's handle and the whole case, class grasp.
    for (pair, model) in [
        (CONTAIN_PAIR_TYPES[0], &closed),
        (CONTAIN_PAIR_TYPES[1], &case),
    ] {
        let s = build_scene(&pair, &candidates, &config, 3).unwrap();
        assert!(s.instances.starts_with(&model.name), "{}", s.instances);
        assert!(s.labels.contains(&1));
    }
}

/// `augmentation.crop_open_drawer`: the open drawer's points are those inside the
/// chain's crop box (from the closed twin's view, the handle and the opening, placed
/// as the scene placed the drawer): the cabinet goes, the exposed interior stays.
/// Off, a model with crop data gives the scenes it gave without.
#[test]
fn crop_open_drawer_keeps_what_the_chain_crop_keeps() {
    use mechknow::data::drawer::OpenDrawerCrop;
    use mechknow::data::pairs::CONTAIN_PAIR_TYPES;
    use mechknow::data::scene::open_drawer_crop_box;
    let contain = CONTAIN_PAIR_TYPES[2];
    let plain = synthetic_model(Category::Drawer, 1, 3).with_open(true);
    // The closed twin: the cabinet (front at y = 0.2) seen as the open views see it,
    // its handle just in front of the front, the drawer pulled out by 0.2 m.
    let closed_views: Vec<Vec<[f32; 3]>> = plain
        .views
        .iter()
        .map(|v| {
            v.points
                .iter()
                .zip(&v.parts)
                .filter(|(_, p)| **p == Part::Body)
                .map(|(q, _)| *q)
                .collect()
        })
        .collect();
    let crop = OpenDrawerCrop {
        closed_views,
        handle: [0.0, 0.21, 0.01],
        opening_m: 0.2,
    };
    let cropped_model = plain.clone().with_crop(crop.clone()).unwrap();
    let case = synthetic_model(Category::Case, 0, 3);
    let config = |on: bool| SceneConfig {
        num_points: 2400,
        padding: Padding::Repeat,
        augmentation: Augmentation {
            yaw_deg: [0.0, 360.0],
            crop_open_drawer: on,
            ..Augmentation::default()
        },
    };
    let with_crop = Candidates::from_models([&cropped_model, &case]);
    let without = Candidates::from_models([&plain, &case]);
    for seed in 0..4 {
        // Off: the crop data changes nothing; on without crop data: nothing either.
        let off = build_scene(&contain, &with_crop, &config(false), seed).unwrap();
        assert_eq!(
            off,
            build_scene(&contain, &without, &config(false), seed).unwrap()
        );
        assert_eq!(
            off,
            build_scene(&contain, &without, &config(true), seed).unwrap()
        );
        let s = build_scene(&contain, &with_crop, &config(true), seed).unwrap();
        let b = open_drawer_crop_box(&crop, s.views[0], &s.placements[0]).unwrap();
        let drawer: Vec<&[f32; 4]> = s.points.iter().filter(|p| p[3] == 1.0).collect();
        assert!(drawer.iter().all(|p| b.contains([p[0], p[1], p[2]])));
        // In the drawer's frame: nothing of the cabinet's body behind its front half
        // (the front face is the view's 98th percentile along y, near y = 0.2).
        let to_drawer = |p: &[f32; 4]| {
            let pl = s.placements[0];
            let q = glam::Vec3::new(p[0], p[1], p[2]) - glam::Vec3::from(pl.translation);
            glam::Quat::from_rotation_z(-pl.yaw) * q / pl.scale
        };
        assert!(drawer.iter().all(|p| to_drawer(p).y > 0.1), "seed {seed}");
        let contain_points = s
            .points
            .iter()
            .zip(&s.labels)
            .filter(|(p, &l)| p[3] == 1.0 && l == 5)
            .count();
        assert!(
            contain_points > 50 && drawer.len() > contain_points,
            "{contain_points} of {} (the handle stays too)",
            drawer.len()
        );
        // The off scene shows the cabinet.
        assert!(off
            .points
            .iter()
            .filter(|p| p[3] == 1.0)
            .any(|p| !b.contains([p[0], p[1], p[2]])));
    }
    // Crop data for another number of views is refused.
    let mut short = crop;
    short.closed_views.pop();
    let e = plain.with_crop(short).unwrap_err().to_string();
    assert!(e.contains("closed views"), "{e}");
}
