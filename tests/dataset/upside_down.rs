//! Upside-down containers (`augmentation.upside_down`): with the option off the pair
//! table and the generated data are those of the paper's dataset; with it on, scenes
//! with a bottle, cup or bowl mouth down exist, their would-be pours are no function,
//! and the inverted instances' views are rendered from the turned-over mesh.

use crate::common;
use std::collections::HashMap;
use std::path::Path;

use mechknow::data::config::GenerateConfig;
use mechknow::data::generate::{self, InstanceRef, Job, Progress, Source};
use mechknow::data::pairs::{pair_types, PairType, ALL_PAIR_TYPES, PAIR_TYPES};
use mechknow::data::scene::ObjectModel;
use mechknow::data::shard::{self, sha256_hex, Split};
use mechknow::data::{catalogue, Category, Function, LabelledCloud, Part};
use mechknow::infer::ObjectRole;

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

/// A cylinder of `body` points (z in [-0.05, 0.03]) with a top ring (z in [0.03,
/// 0.05]) of the category's function part: every part the state rules need.
fn synthetic_cloud(category: Category, index: usize) -> LabelledCloud {
    let mut rng = Lcg(index as u64 * 31 + category.id() as u64 + 1);
    let (body, top) = match category {
        Category::Bottle | Category::Bowl => (Part::Body, Part::Mouth),
        Category::Cup => (Part::Handle, Part::Mouth),
        Category::Hammer => (Part::Handle, Part::Head),
        Category::Plate => (Part::Other, Part::SupportSurface),
        Category::Food | Category::Case => (Part::Body, Part::Body),
        Category::Drawer => (Part::Body, Part::Handle),
    };
    let r = 0.04 * (1.0 + 0.05 * index as f32);
    let mut c = LabelledCloud::default();
    for (n, z, part) in [(600, [-0.05, 0.03], body), (300, [0.03, 0.05], top)] {
        for _ in 0..n {
            let a = rng.next() * std::f32::consts::TAU;
            let h = z[0] + (z[1] - z[0]) * rng.next();
            c.points.push([r * a.cos(), r * a.sin(), h]);
            c.parts.push(part);
        }
    }
    c
}

/// Views of `full` from cameras above at three azimuths: the front half and the top.
fn synthetic_model(name: &str, category: Category, full: &LabelledCloud) -> ObjectModel {
    let views = (0..3)
        .map(|v| {
            let a = v as f32 * 1.3;
            let mut view = LabelledCloud::default();
            for (p, part) in full.points.iter().zip(&full.parts) {
                if p[0] * a.cos() + p[1] * a.sin() > -0.01 || p[2] > 0.02 {
                    view.points.push(*p);
                    view.parts.push(*part);
                }
            }
            view
        })
        .collect();
    ObjectModel::new(name, category, full, views).unwrap()
}

/// A synthetic model per needed instance; an upside-down one is the cloud turned over
/// (x, -y, -z) and seen by the same cameras, as the generator renders it.
fn synthetic_models(config: &GenerateConfig) -> HashMap<InstanceRef, ObjectModel> {
    generate::needed_instances(config, Job::SINGLE)
        .unwrap()
        .into_iter()
        .map(|r| {
            let mut full = synthetic_cloud(r.category, r.index);
            let mut name = format!("{}_{:03}", r.category.name(), r.index);
            if r.upside_down {
                full.points
                    .iter_mut()
                    .for_each(|p| *p = [p[0], -p[1], -p[2]]);
                name += generate::UPSIDE_DOWN_SUFFIX;
            }
            let model = synthetic_model(&name, r.category, &full).with_upside_down(r.upside_down);
            (r, model)
        })
        .collect()
}

fn tiny_config() -> GenerateConfig {
    let mut c = GenerateConfig {
        seed: 3,
        catalogue: catalogue::CatalogueCounts {
            bottle: 3,
            bowl: 3,
            cup: 3,
            plate: 3,
            hammer: 3,
            food: 3,
            ..Default::default()
        },
        points_per_scene: 96,
        shard_size: 16,
        ..Default::default()
    };
    c.held_out.val = 1;
    c.held_out.test = 1;
    c.scenes_per_pair.train = 2;
    c.scenes_per_pair.val = 1;
    c.scenes_per_pair.test = 1;
    c
}

fn write(config: &GenerateConfig, dir: &Path) -> generate::Manifest {
    let models = synthetic_models(config);
    generate::write_job(config, &models, dir, Job::SINGLE, &Progress::quiet()).unwrap();
    generate::merge(dir).unwrap()
}

/// SHA-256 of every split's scene tensors (points, labels, states, offsets,
/// functions, instance names, objects and pair types), shard metadata aside.
fn data_digest(dir: &Path) -> String {
    let mut bytes = Vec::new();
    for split in Split::ALL {
        let (set, extras) = shard::load_shards(dir, split).unwrap();
        for v in set.points.iter().chain(&set.states).chain(&set.offsets) {
            bytes.extend(v.to_le_bytes());
        }
        bytes.extend(&set.labels);
        bytes.extend(&set.function);
        for name in &set.instances {
            bytes.extend(name.as_bytes());
            bytes.push(0);
        }
        for o in &extras.objects {
            bytes.extend(o);
        }
        bytes.extend(&extras.pair_types);
    }
    sha256_hex(&bytes)
}

/// The digest of [`tiny_config`]'s data with the option off: turning it off must not
/// change a single scene. Written by the generator whose state rules approach a cup
/// handle from outside and strike a bowl on its rim (docs/state-labels.md); it changes
/// only when a state rule or the scene draw does.
const TINY_DIGEST: &str = "dfefaf74bd9bf41b717c0679e34bb10870248c8fd0dc7b588f775366c8affb50";

#[test]
fn option_off_keeps_the_pair_table_and_the_data() {
    assert_eq!(pair_types(false, false), &PAIR_TYPES[..]);
    assert_eq!(&ALL_PAIR_TYPES[..24], &PAIR_TYPES[..]);
    let config = tiny_config();
    assert!(!config.augmentation.upside_down);
    assert_eq!(config.scenes_in(Split::Train), 48);
    let json = generate::config_json(&config).unwrap();
    assert!(!json.contains("upside_down"), "{json}");
    // Written as false, the config is the same dataset.
    let explicit = GenerateConfig::from_toml(
        "seed = 3\n[augmentation]\nupside_down = false\n",
        "explicit.toml",
    )
    .unwrap();
    let default = GenerateConfig::from_toml("seed = 3\n", "default.toml").unwrap();
    assert_eq!(explicit, default);

    let dir = tempfile::tempdir().unwrap();
    let manifest = write(&config, dir.path());
    assert_eq!(manifest.splits["train"].pair_types.len(), 24);
    assert!(manifest.splits["train"]
        .pair_types
        .keys()
        .all(|k| !k.contains("upside_down")));
    assert_eq!(data_digest(dir.path()), TINY_DIGEST);
}

#[test]
fn option_on_adds_upside_down_scenes_labelled_no_function() {
    let mut config = tiny_config();
    config.augmentation.upside_down = true;
    config.validate().unwrap();
    assert_eq!(config.scenes_in(Split::Train), 64);
    let needed = generate::needed_instances(&config, Job::SINGLE).unwrap();
    let turned: Vec<&InstanceRef> = needed.iter().filter(|r| r.upside_down).collect();
    // Three bottles, cups and bowls each, in all splits.
    assert_eq!(turned.len(), 9);
    assert!(turned.iter().all(|r| matches!(
        r.category,
        Category::Bottle | Category::Cup | Category::Bowl
    ) && r.source == Source::Catalogue));

    let dir = tempfile::tempdir().unwrap();
    let manifest = write(&config, dir.path());
    assert_eq!(manifest.splits["train"].pair_types.len(), 32);
    assert_eq!(
        manifest.splits["train"].pair_types["no_function(bottle,cup_upside_down)"],
        2
    );
    let models = synthetic_models(&config);
    let by_name: HashMap<&str, &ObjectModel> =
        models.values().map(|m| (m.name.as_str(), m)).collect();
    let mut seen = [0usize; 8];
    for split in Split::ALL {
        let (set, extras) = shard::load_shards(dir.path(), split).unwrap();
        let sources = extras.sources.unwrap();
        let n = set.num_points;
        for s in 0..set.len() {
            let pair = PairType::from_id(extras.pair_types[s]).unwrap();
            assert_eq!(set.function[s], pair.function.class_id());
            let Some(role) = pair.upside_down else {
                assert!(!set.instances[s].contains("upside_down"));
                continue;
            };
            seen[extras.pair_types[s] as usize - 24] += 1;
            let names: Vec<&str> = set.instances[s].split('+').collect();
            let k = usize::from(role == ObjectRole::Associated);
            for (j, name) in names.iter().enumerate().filter(|(_, n)| !n.is_empty()) {
                let model = by_name[name];
                assert_eq!(model.upside_down, j == k, "{name} in {}", pair.name());
                // No source record: it would rebuild the object upright.
                assert_eq!(sources[s][j].is_none(), j == k);
            }
            // The inverted object's mouth is below its centroid.
            let geometry = &by_name[names[k]].geometry;
            let mouth = geometry.part(Part::Mouth).unwrap().centroid[2];
            assert!(mouth < geometry.whole.centroid[2] - 0.02, "{mouth}");
            let labels = &set.labels[s * n..(s + 1) * n];
            let states = &set.states[s * 21..(s + 1) * 21];
            if pair.function == Function::Grasp {
                assert!(labels.contains(&Function::Grasp.class_id()));
                assert!(states.iter().any(|v| *v != 0.0));
            } else {
                assert_eq!(pair.function, Function::NoFunction);
                assert!(
                    labels.iter().all(|l| *l == Function::NoFunction.class_id()),
                    "{}: every point is no function",
                    pair.name()
                );
                assert!(states.iter().all(|v| *v == 0.0));
                assert!(set.offsets[s * 21..(s + 1) * 21].iter().all(|v| *v == 0.0));
            }
        }
    }
    // Every upside-down type in every split (4 scenes each: 2 + 1 + 1).
    assert_eq!(seen, [4; 8]);
}

#[test]
fn upside_down_needs_containers_that_can_be_turned() {
    // The train split's only cup is a scan: it cannot be turned over.
    let text = "[catalogue]\ncup = 0\n[scenes_per_pair]\nval = 0\ntest = 0\n[augmentation]\nupside_down = true\n\n[[objects]]\nfile = \"a.pcd\"\ncategory = \"cup\"\nsplit = \"train\"\n";
    let err = GenerateConfig::from_toml(text, "scan.toml")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("scan.toml") && err.contains("upside_down") && err.contains("cup"),
        "{err}"
    );
    // Without the option the same config is fine.
    let off = text.replace("upside_down = true", "upside_down = false");
    GenerateConfig::from_toml(&off, "scan.toml").unwrap();
    assert!(
        GenerateConfig::from_toml("[augmentation]\nupside_down = \"yes\"\n", "typed.toml")
            .unwrap_err()
            .to_string()
            .contains("upside_down")
    );
}

/// The GPU renders the turned-over catalogue mesh: the mouth lies below the body in
/// the geometry and in every view, and the views are not the upright views flipped.
#[test]
fn upside_down_views_are_rendered_from_the_inverted_mesh() {
    let mut config = GenerateConfig {
        samples_per_instance: 6000,
        ..Default::default()
    };
    config.views.views = 3;
    config.views.supersampling = 1;
    config.views.intrinsics = mechknow::data::views::Intrinsics {
        width: 160,
        height: 120,
        fx: 138.6,
        fy: 138.6,
        cx: 80.5,
        cy: 60.5,
    };
    config.augmentation.upside_down = true;
    let gpu = common::gpu();
    for category in [Category::Cup, Category::Bowl, Category::Bottle] {
        let r = InstanceRef {
            category,
            source: Source::Catalogue,
            index: 0,
            upside_down: false,
            open: false,
        };
        let up = generate::prepare_instance(gpu, &config, r, &[]).unwrap();
        let down = generate::prepare_instance(
            gpu,
            &config,
            InstanceRef {
                upside_down: true,
                ..r
            },
            &[],
        )
        .unwrap();
        assert!(down.upside_down && !up.upside_down);
        assert!(down.name.ends_with("_upside_down"), "{}", down.name);
        let z = |m: &ObjectModel, part: Part| m.geometry.part(part).unwrap().centroid[2];
        let whole = |m: &ObjectModel| m.geometry.whole.centroid[2];
        assert!(
            z(&up, Part::Mouth) > whole(&up),
            "{category}: upright mouth up"
        );
        assert!(
            z(&down, Part::Mouth) < whole(&down),
            "{category}: inverted mouth down"
        );
        // Same parts, turned over.
        assert_eq!(
            up.geometry.parts.map(|p| p.map(|p| p.count)),
            down.geometry.parts.map(|p| p.map(|p| p.count))
        );
        for view in &down.views {
            let mean = |part: Option<Part>| {
                let pts: Vec<f32> = view
                    .points
                    .iter()
                    .zip(&view.parts)
                    .filter(|(_, q)| part.is_none_or(|p| **q == p))
                    .map(|(p, _)| p[2])
                    .collect();
                pts.iter().sum::<f32>() / pts.len().max(1) as f32
            };
            assert!(
                mean(Some(Part::Mouth)) < mean(None),
                "{category}: view mouth below"
            );
        }
        // Cameras above an upright container look into its mouth; above the inverted
        // one they see its base, so the visible share of mouth points drops.
        let mouth_share = |m: &ObjectModel| {
            let (mouth, all) = m.views.iter().fold((0, 0), |(a, b), v| {
                (
                    a + v.parts.iter().filter(|p| **p == Part::Mouth).count(),
                    b + v.len(),
                )
            });
            mouth as f32 / all as f32
        };
        assert!(
            mouth_share(&down) < mouth_share(&up),
            "{category}: {} vs {}",
            mouth_share(&down),
            mouth_share(&up)
        );
    }
}

#[test]
fn knowledge_config_is_data_varied_with_upside_down() {
    let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/configs");
    let varied = GenerateConfig::load(&configs.join("data-varied.toml")).unwrap();
    let knowledge = GenerateConfig::load(&configs.join("data-knowledge.toml")).unwrap();
    assert!(!varied.augmentation.upside_down && knowledge.augmentation.upside_down);
    let mut turned = varied.clone();
    turned.augmentation.upside_down = true;
    assert_eq!(turned, knowledge);
    assert_eq!(knowledge.scenes_in(Split::Train), 32_000);
}

/// A small GPU config: few samples and views, a small image.
fn gpu_config() -> GenerateConfig {
    let mut config = GenerateConfig {
        samples_per_instance: 6000,
        ..Default::default()
    };
    config.views.views = 3;
    config.views.supersampling = 1;
    config.views.intrinsics = mechknow::data::views::Intrinsics {
        width: 160,
        height: 120,
        fx: 138.6,
        fy: 138.6,
        cx: 80.5,
        cy: 60.5,
    };
    config
}

/// Full clouds hold the underside of the base, which no camera above the table
/// sees; partial views do not. The default stays partial and out of the metadata.
#[test]
fn full_visibility_covers_both_sides_partial_does_not() {
    use mechknow::data::views::Visibility;
    let partial = gpu_config();
    assert_eq!(partial.views.visibility, Visibility::Partial);
    assert!(!generate::config_json(&partial)
        .unwrap()
        .contains("visibility"));
    let mut full = partial.clone();
    full.views.visibility = Visibility::Full;
    assert!(generate::config_json(&full)
        .unwrap()
        .contains("\"visibility\":\"full\""));
    let parsed =
        GenerateConfig::from_toml("[views]\nvisibility = \"full\"\n", "full.toml").unwrap();
    assert_eq!(parsed.views.visibility, Visibility::Full);
    assert!(
        GenerateConfig::from_toml("[views]\nvisibility = \"half\"\n", "bad.toml")
            .unwrap_err()
            .to_string()
            .contains("bad.toml")
    );
    let gpu = common::gpu();
    for category in [Category::Cup, Category::Bowl, Category::Bottle] {
        let r = InstanceRef {
            category,
            source: Source::Catalogue,
            index: 1,
            upside_down: false,
            open: false,
        };
        let seen = generate::prepare_instance(gpu, &partial, r, &[]).unwrap();
        let whole = generate::prepare_instance(gpu, &full, r, &[]).unwrap();
        assert_eq!(whole.views.len(), 1);
        assert_eq!(whole.views[0].len(), 6000, "{category}: the whole sample");
        assert_eq!(whole.geometry, seen.geometry, "same labels and states");
        // The underside of the base: the lowest millimetre, near the axis; its
        // normal points down, away from every camera (elevation 10 to 60 degrees).
        let g = &whole.geometry.whole;
        let underside = |view: &LabelledCloud| {
            view.points
                .iter()
                .filter(|p| {
                    let r =
                        ((p[0] - g.centroid[0]).powi(2) + (p[1] - g.centroid[1]).powi(2)).sqrt();
                    p[2] < g.min[2] + 0.001 && r < 0.5 * g.mean_radius
                })
                .count()
        };
        assert!(
            underside(&whole.views[0]) > 10,
            "{category}: full has the underside"
        );
        for (v, view) in seen.views.iter().enumerate() {
            assert_eq!(underside(view), 0, "{category}: partial view {v}");
        }
    }
}

#[test]
fn judge_fails_a_pour_into_the_upside_down_cup() {
    use mechknow::commands::upside_down::{judge, Decision};
    // Objects: 0 bottle, 1 upright cup, 2 upside-down cup.
    let pairs = |f02: Function| {
        vec![
            (0, 1, Some(Function::Pour)),
            (0, 2, Some(f02)),
            (1, 0, Some(Function::NoFunction)),
            (1, 2, Some(Function::NoFunction)),
            (2, 0, Some(Function::NoFunction)),
            (2, 1, None),
        ]
    };
    let right = Decision {
        function: Function::Pour,
        chosen: Some((0, 1)),
        pairs: pairs(Function::NoFunction),
    };
    let verdict = judge(&right, 2);
    assert!(verdict.success, "{verdict:?}");
    // Pours into the inverted cup: chosen, or only fused for another pair.
    let into_inverted = Decision {
        chosen: Some((0, 2)),
        pairs: pairs(Function::Pour),
        ..right.clone()
    };
    let verdict = judge(&into_inverted, 2);
    assert!(
        !verdict.success && verdict.reason.contains("(0, 2)"),
        "{verdict:?}"
    );
    let also = Decision {
        pairs: pairs(Function::Pour),
        ..right.clone()
    };
    assert!(!judge(&also, 2).success);
    // Pouring out of the inverted cup fails too.
    let mut out_of = right.clone();
    out_of.pairs[4].2 = Some(Function::Pour);
    assert!(!judge(&out_of, 2).success);
    // No pour at all is no success.
    let nothing = Decision {
        function: Function::NoFunction,
        chosen: Some((0, 1)),
        pairs: pairs(Function::NoFunction),
    };
    assert!(!judge(&nothing, 2).success);
    // The same answer is wrong when the cup it pours into is the inverted one.
    assert!(!judge(&right, 1).success);
}

/// The case scenes: three objects from the test split, one container upside down
/// (mouth down), deterministic, scene k independent of the count, and their instance
/// clouds read back as `mechknow infer --instance-cloud` reads them.
#[test]
fn upside_down_case_scenes_are_test_instances_with_one_container_inverted() {
    use mechknow::data::upside_down::{case_instances, make_scenes, prepare_case_models};
    use mechknow::infer::input::{load_scene, SceneInput};
    let mut config = gpu_config();
    config.catalogue = catalogue::CatalogueCounts {
        bottle: 6,
        bowl: 6,
        cup: 6,
        plate: 6,
        hammer: 6,
        food: 6,
        ..Default::default()
    };
    let test: Vec<InstanceRef> = generate::split_assignment(&config).unwrap()[&Split::Test].clone();
    let refs = case_instances(&config).unwrap();
    // Two test bottles, cups and bowls; the containers also upside down.
    assert_eq!(refs.len(), 10);
    assert!(refs.iter().all(|r| test.contains(&InstanceRef {
        upside_down: false,
        ..*r
    })));
    let models = prepare_case_models(common::gpu(), &config, &[], &Progress::quiet()).unwrap();
    let scenes = make_scenes(&config, &models, 6, 5).unwrap();
    assert_eq!(scenes, make_scenes(&config, &models, 6, 5).unwrap());
    assert_eq!(
        scenes[..3],
        make_scenes(&config, &models, 3, 5).unwrap()[..]
    );
    assert_ne!(scenes, make_scenes(&config, &models, 6, 6).unwrap());
    let by_name: HashMap<&str, &ObjectModel> =
        models.values().map(|m| (m.name.as_str(), m)).collect();
    let dir = tempfile::tempdir().unwrap();
    let camera = mechknow::infer::neutral_camera_pose();
    for (k, s) in scenes.iter().enumerate() {
        assert_eq!(s.objects.len(), 3);
        let categories: Vec<Category> = s.objects.iter().map(|o| o.category).collect();
        let second = if k % 2 == 0 {
            Category::Cup
        } else {
            Category::Bowl
        };
        assert_eq!(
            categories
                .iter()
                .filter(|c| **c == Category::Bottle)
                .count(),
            1
        );
        assert!(categories.contains(&Category::Cup) && categories.contains(&second));
        assert_eq!(s.objects.iter().filter(|o| o.upside_down).count(), 1);
        let inverted = &s.objects[s.inverted()];
        assert_ne!(inverted.category, Category::Bottle);
        assert!(!s.objects[s.upright()].upside_down);
        let model = by_name[inverted.instance.as_str()];
        let mouth = model.geometry.part(Part::Mouth).unwrap().centroid[2];
        assert!(mouth < model.geometry.whole.centroid[2], "{}", s.describe());
        let path = dir.path().join(format!("scene{k}.ply"));
        let to_camera = camera.inverse();
        s.write_instance_cloud(&path, |p| to_camera.transform_point(p))
            .unwrap();
        let objects = load_scene(&SceneInput::InstanceCloud(path)).unwrap();
        assert_eq!(objects.objects.len(), 3);
        for (read, o) in objects.objects.iter().zip(&s.objects) {
            assert_eq!(read.points.len(), o.points.len());
            let back = camera.transform_point(glam::Vec3::from(read.points[0]));
            assert!(back.distance(glam::Vec3::from(o.points[0])) < 1e-4);
        }
    }
    // Which container is inverted varies.
    assert!(scenes
        .iter()
        .any(|s| s.objects[s.inverted()].category == Category::Cup));
    assert!(scenes
        .iter()
        .any(|s| s.objects[s.inverted()].category == Category::Bowl));
}

/// The paper's Fig. 8 with the shipped model: the bottle pours into the upright
/// container and nothing pours into or out of the inverted one, in at least 9 of 10
/// scenes.
#[test]
fn upside_down_cup_gets_no_pour() {
    use mechknow::commands::upside_down::{run_case, CaseRequest};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let request = CaseRequest {
        model: root.join("assets/models/lite.safetensors"),
        config: root.join("assets/configs/data-knowledge.toml"),
        scenes: 10,
        seed: 0,
        out: None,
    };
    let report = run_case(common::gpu(), &request, &Progress::quiet()).unwrap();
    for s in &report.scenes {
        eprintln!("{}", s.line());
    }
    assert!(report.successes >= 9, "{} of 10", report.successes);
}
