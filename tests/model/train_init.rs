//! Fine-tuning: `--init-from` (fresh optimizer, widened logits, parent recorded),
//! frozen backbones, replay of an old dataset, and vocabularies read from the data
//! (a sixth class trained, evaluated and named). Tiny preset: seconds on lavapipe.

use std::path::Path;

use crate::common::{gpu, Rng};
use mechknow::data::pairs::PAIR_TYPES;
use mechknow::data::shard::{
    load_split, sha256_hex, write_dataset, SceneExtras, SceneSet, Split, NO_PAIR_TYPE,
};
use mechknow::nn::Parameters;
use mechknow::train::checkpoint::Checkpoint;
use mechknow::train::init::init_parameters;
use mechknow::train::run::{self, LAST_CHECKPOINT, LOG_CSV, LOG_JSONL};
use mechknow::train::{TrainConfig, TrainOptions};
use mechknow::vocab::{Function, Vocabulary};

const TINY: &str = include_str!("../../assets/configs/tiny.toml");

fn config(overrides: &[&str]) -> TrainConfig {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    TrainConfig::from_toml_str(TINY, "tiny.toml", &o).unwrap()
}

/// Two-object scenes of class `class`: activated object on the left, associated on
/// the right, the top of both labelled `class`; unit quaternions so the scenes
/// also pass the shard checks.
fn scenes(count: usize, n: usize, seed: u64, class: u8) -> SceneSet {
    let mut rng = Rng::new(seed);
    let mut set = SceneSet {
        num_points: n,
        ..SceneSet::default()
    };
    for s in 0..count {
        for i in 0..n {
            let activated = i < n / 2;
            let x = rng.uniform(0.0, 0.3) + if activated { -0.5 } else { 0.5 };
            let z = rng.uniform(0.0, 0.3);
            set.points
                .extend([x, rng.uniform(-0.2, 0.2), z, f32::from(u8::from(activated))]);
            set.labels.push(if z > 0.2 { class } else { 0 });
        }
        let pose: Vec<f32> = (0..21)
            .map(|k| match k % 7 {
                6 => 1.0,
                3..=5 => 0.0,
                _ => rng.uniform(-0.1, 0.1),
            })
            .collect();
        set.states.extend(&pose);
        set.offsets.extend(&pose);
        set.function.push(class);
        set.instances.push(format!("scene{s}+other{s}"));
    }
    set
}

fn quiet() -> TrainOptions {
    TrainOptions {
        progress: false,
        ..TrainOptions::default()
    }
}

/// A one-epoch tiny run (7 scenes, batch 3) in `dir`; returns its last checkpoint path.
fn parent_run(dir: &Path) -> std::path::PathBuf {
    let cfg = config(&["epochs=1", "batch=3"]);
    let (train, val) = (scenes(7, 64, 1, 2), scenes(3, 64, 2, 2));
    run::train(gpu(), &cfg, &train, &val, dir, &quiet()).unwrap();
    dir.join(LAST_CHECKPOINT)
}

/// A parent checkpoint of `cfg`'s network, initialised with seed 7, without Adam state.
fn parent_checkpoint(cfg: &TrainConfig) -> Checkpoint {
    Checkpoint {
        params: Parameters::init(&cfg.model, 7),
        config: cfg.clone(),
        adam_m: Vec::new(),
        adam_v: Vec::new(),
        epoch: 1,
        step: 1,
        samples_seen: 1,
        val_loss: None,
        best_val_loss: None,
        best_val_accuracy: None,
        dataset: None,
        parent: None,
        vocabulary: None,
    }
}

fn contain_vocabulary() -> Vocabulary {
    let mut v = Vocabulary::default();
    v.functions.push("contain".into());
    v.like.insert("contain".into(), Function::Support);
    v
}

#[test]
fn init_from_starts_a_fresh_run_freezes_the_backbone_and_records_its_parent() {
    let tmp = tempfile::tempdir().unwrap();
    let parent_path = parent_run(&tmp.path().join("parent"));
    let parent = Checkpoint::load(&parent_path).unwrap();
    assert_eq!((parent.epoch, parent.step), (1, 3));
    assert_eq!(parent.parent, None);

    // Fine-tune on other scenes: a new run, step 0, fresh moments.
    let cfg = config(&["epochs=1", "batch=3", "freeze=\"backbone\""]);
    let (train, val) = (scenes(5, 64, 3, 2), scenes(3, 64, 4, 2));
    let out = tmp.path().join("fine");
    let options = TrainOptions {
        init_from: Some(parent_path.clone()),
        ..quiet()
    };
    run::train(gpu(), &cfg, &train, &val, &out, &options).unwrap();
    let fine = Checkpoint::load(&out.join(LAST_CHECKPOINT)).unwrap();
    assert_eq!((fine.epoch, fine.step, fine.samples_seen), (1, 2, 5));
    let recorded = fine.parent.clone().expect("parent recorded");
    assert_eq!(recorded.path, parent_path.display().to_string());
    assert_eq!(
        recorded.sha256,
        sha256_hex(&std::fs::read(&parent_path).unwrap())
    );
    assert_eq!(fine.vocabulary, Some(Vocabulary::default()));
    assert!(out.join(LOG_JSONL).exists() && out.join(LOG_CSV).exists());

    // Frozen tensors are bit for bit the parent's with zero moments; heads moved.
    let mut heads_changed = 0;
    for (i, (new, old)) in fine
        .params
        .tensors
        .iter()
        .zip(&parent.params.tensors)
        .enumerate()
    {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let head = new.name.starts_with("head.") || new.name.starts_with("pose.");
        if head {
            heads_changed += usize::from(bits(&new.data) != bits(&old.data));
            assert!(fine.adam_v[i].iter().any(|v| *v != 0.0), "{}", new.name);
        } else {
            assert_eq!(bits(&new.data), bits(&old.data), "{} moved", new.name);
            assert!(
                fine.adam_m[i]
                    .iter()
                    .chain(&fine.adam_v[i])
                    .all(|v| *v == 0.0),
                "{}: frozen moments",
                new.name
            );
        }
    }
    // Every head weight moves; a bias can stay (e.g. a dead ReLU unit's).
    let head_weights = fine
        .params
        .tensors
        .iter()
        .filter(|t| {
            (t.name.starts_with("head.") || t.name.starts_with("pose."))
                && t.name.ends_with("weight")
        })
        .count();
    assert!(
        heads_changed >= head_weights,
        "{heads_changed} head tensors changed"
    );

    // Unfrozen, the backbone moves too (so the check above can fail).
    let cfg = config(&["epochs=1", "batch=3"]);
    let free = tmp.path().join("free");
    run::train(gpu(), &cfg, &train, &val, &free, &options).unwrap();
    let free = Checkpoint::load(&free.join(LAST_CHECKPOINT)).unwrap();
    assert_ne!(free.params.tensors[0].data, parent.params.tensors[0].data);

    // --init-from and --resume together are refused, and change nothing.
    let both = TrainOptions {
        resume: true,
        ..options
    };
    let e = run::train(gpu(), &cfg, &train, &val, &out, &both).unwrap_err();
    assert!(e.to_string().contains("only one of them"), "{e}");
    assert_eq!(Checkpoint::load(&out.join(LAST_CHECKPOINT)).unwrap(), fine);
}

#[test]
fn widened_logits_keep_the_old_rows_and_mismatches_name_the_tensor() {
    let old_cfg = config(&[]);
    let old = parent_checkpoint(&old_cfg);
    let wide = config(&["model.classes=6"]);
    let params = init_parameters(&wide.model, 11, &old, "old.safetensors").unwrap();
    let fresh = Parameters::init(&wide.model, 11);
    for ((p, o), f) in params
        .tensors
        .iter()
        .zip(&old.params.tensors)
        .zip(&fresh.tensors)
    {
        if p.shape == o.shape {
            assert_eq!(p.data, o.data, "{}", p.name);
            continue;
        }
        // Only the logits layer grows: old rows exactly, the new row as initialised.
        assert!(p.name == "head.conv.1.weight" || p.name == "head.conv.1.bias");
        assert_eq!(p.shape[0], 6);
        assert_eq!(p.data[..o.data.len()], o.data[..], "{}: old rows", p.name);
        assert_eq!(p.data[o.data.len()..], f.data[o.data.len()..], "{}", p.name);
    }
    assert_eq!(params.tensors[0].data, old.params.tensors[0].data);

    // Another sa1 width is refused, naming the tensor and both shapes.
    let other = config(&["model.sa1.mlp=[16, 16, 32]"]);
    let e = init_parameters(&other.model, 0, &old, "old.safetensors")
        .unwrap_err()
        .to_string();
    let sa1 = old.params.tensors[0].shape.clone();
    assert!(
        e.contains("old.safetensors")
            && e.contains("'sa1.mlp.0.weight'")
            && e.contains(&format!("{sa1:?}"))
            && e.contains("[16, 4]"),
        "{e}"
    );
    // Fewer classes than the checkpoint is a mismatch too (rows would be lost).
    let narrow = config(&["model.classes=4"]);
    let e = init_parameters(&narrow.model, 0, &old, "old.safetensors")
        .unwrap_err()
        .to_string();
    assert!(e.contains("head.conv.1.weight"), "{e}");
}

#[test]
fn replay_draws_its_share_of_every_batch_from_the_old_data() {
    let tmp = tempfile::tempdir().unwrap();
    let (old, new, val) = (
        scenes(6, 64, 5, 2),
        scenes(7, 64, 6, 2),
        scenes(3, 64, 7, 2),
    );
    let replay = [
        "epochs=1",
        "batch=4",
        "replay.data=\"old\"",
        "replay.share=0.5",
    ];
    let cfg = config(&replay);
    run::train_with_replay(gpu(), &cfg, &new, &val, Some(&old), tmp.path(), &quiet()).unwrap();
    let ckpt = Checkpoint::load(&tmp.path().join(LAST_CHECKPOINT)).unwrap();
    // 2 new scenes per batch: 4 steps for 7 scenes, each with 2 old ones.
    assert_eq!((ckpt.step, ckpt.samples_seen), (4, 7 + 4 * 2));
    assert!(ckpt.config.to_toml().contains("share = 0.5"));

    // The config and the scenes must agree; a share that leaves no old sample is refused.
    let e = run::train(gpu(), &cfg, &new, &val, &tmp.path().join("a"), &quiet()).unwrap_err();
    assert!(e.to_string().contains("no replay scenes"), "{e}");
    let o: Vec<String> = ["batch=4", "replay.data=\"old\"", "replay.share=0.1"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let e = TrainConfig::from_toml_str(TINY, "tiny.toml", &o).unwrap_err();
    assert!(e.to_string().contains("replay.share"), "{e}");
}

#[test]
fn a_sixth_class_from_the_data_trains_evaluates_and_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let parent_path = parent_run(&tmp.path().join("parent"));
    // A new task's dataset: "contain" scenes (class 5) and some old pour scenes.
    let vocab = contain_vocabulary();
    let data = tmp.path().join("contain-data");
    let mut train = scenes(4, 64, 8, 5);
    let pour = scenes(3, 64, 9, 2);
    // Pour scenes as a pour pair type; contain scenes have none.
    let pour_pair = PAIR_TYPES
        .iter()
        .find(|p| p.function == Function::Pour)
        .copied()
        .unwrap();
    let pour_objects = [
        pour_pair.activated.id(),
        pour_pair.associated.map_or(255, |c| c.id()),
    ];
    let extras = |set: &SceneSet| SceneExtras {
        objects: set
            .function
            .iter()
            .map(|&f| if f == 5 { [3, 2] } else { pour_objects })
            .collect(),
        pair_types: set
            .function
            .iter()
            .map(|&f| if f == 5 { NO_PAIR_TYPE } else { pour_pair.id() })
            .collect(),
        sources: None,
    };
    for (a, b) in [
        (&mut train.points, &pour.points),
        (&mut train.offsets, &pour.offsets),
        (&mut train.states, &pour.states),
    ] {
        a.extend(b);
    }
    train.labels.extend(&pour.labels);
    train.function.extend(&pour.function);
    train.instances.extend(pour.instances.iter().cloned());
    let val = scenes(3, 64, 10, 5);
    let (te, ve) = (extras(&train), extras(&val));
    write_dataset(
        &data,
        &[
            (Split::Train, &train, &te),
            (Split::Val, &val, &ve),
            (Split::Test, &val, &ve),
        ],
        &vocab,
        "{\"source\": \"test\"}",
    )
    .unwrap();
    let loaded = load_split(&data, Split::Train).unwrap();
    assert_eq!(loaded.function, train.function);
    assert_eq!(
        mechknow::data::shard::dataset_vocabulary(&data).unwrap(),
        Some(vocab.clone())
    );

    // model.classes must be the vocabulary's size, up front.
    let five = config(&["epochs=1", "batch=3"]);
    let options = TrainOptions {
        init_from: Some(parent_path.clone()),
        vocabulary: Some(vocab.clone()),
        ..quiet()
    };
    let out = tmp.path().join("contain");
    let e = run::train(gpu(), &five, &loaded, &val, &out, &options).unwrap_err();
    assert!(e.to_string().contains("set model.classes = 6"), "{e}");
    assert!(!out.join(LAST_CHECKPOINT).exists());

    // Six classes from the five-class parent: trains and records its vocabulary.
    let six = config(&["epochs=1", "batch=3", "model.classes=6"]);
    run::train(gpu(), &six, &loaded, &val, &out, &options).unwrap();
    let ckpt_path = out.join(LAST_CHECKPOINT);
    let ckpt = Checkpoint::load(&ckpt_path).unwrap();
    assert_eq!(ckpt.vocabulary, Some(vocab.clone()));
    let log = std::fs::read_to_string(out.join(LOG_JSONL)).unwrap();
    assert!(log.contains("\"contain\""), "{log}");
    let csv = std::fs::read_to_string(out.join(LOG_CSV)).unwrap();
    assert!(csv
        .lines()
        .next()
        .unwrap()
        .ends_with(",acc_support,acc_contain"));

    // Eval names the class in JSON and markdown, and the parent.
    let options_eval = mechknow::train::eval::EvalOptions::default();
    let report = mechknow::train::eval::run(
        gpu(),
        std::slice::from_ref(&ckpt_path),
        &data,
        &options_eval,
    )
    .unwrap();
    let json = serde_json::to_value(&report).unwrap();
    assert!(json["function_accuracy"].get("contain").is_some(), "{json}");
    assert!(json["mae_cm"].get("contain").is_some(), "{json}");
    assert_eq!(json["models"][0]["metrics"]["classes"][5], "contain");
    assert!(json["models"][0]["parent"]
        .as_str()
        .unwrap()
        .contains(&parent_path.display().to_string()));
    let md = mechknow::train::eval::markdown(&report);
    assert!(md.contains("| contain |"), "{md}");
    // The five-class parent cannot be evaluated on six-class data.
    let e = mechknow::train::eval::run(
        gpu(),
        std::slice::from_ref(&parent_path),
        &data,
        &options_eval,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("'contain' is dropped"), "{e}");

    // Inference reads the added class from the checkpoint (fused by its rule,
    // tests/chain_contain.rs).
    let inference = mechknow::infer::Inference::load(gpu(), &ckpt_path).unwrap();
    assert_eq!(inference.vocabulary, vocab);

    // The preview's legend has a swatch per class and names them in the PNG.
    let png = tmp.path().join("preview.png");
    let preview = mechknow::commands::preview::PreviewOptions {
        count: 2,
        tile: 64,
        ..Default::default()
    };
    mechknow::commands::preview::preview(gpu(), &data, Split::Val, &png, &preview).unwrap();
    let bytes = std::fs::read(&png).unwrap();
    let text = mechknow::render::png_text(&bytes);
    assert_eq!(
        text,
        [(
            "legend".to_string(),
            "0 no_function, 1 grasp, 2 pour, 3 pound, 4 support, 5 contain".to_string()
        )]
    );
    let image = image::load_from_memory(&bytes).unwrap().to_rgba8();
    let [r, g, b] = mechknow::render::class_colour(5);
    assert!(
        image.pixels().any(|p| p.0 == [r, g, b, 255]),
        "contain swatch"
    );
    assert_ne!(
        mechknow::render::class_colour(5),
        mechknow::render::class_colour(4)
    );

    // A vocabulary that reorders the parent's classes is refused.
    let mut swapped = vocab.clone();
    swapped.functions.swap(1, 5);
    swapped.like = [("grasp_like".to_string(), Function::Grasp)].into();
    swapped.functions[5] = "grasp_like".into();
    swapped.functions[1] = "contain".into();
    swapped.like.insert("contain".into(), Function::Support);
    let options = TrainOptions {
        init_from: Some(parent_path),
        vocabulary: Some(swapped),
        ..quiet()
    };
    let e = run::train(gpu(), &six, &loaded, &val, &tmp.path().join("x"), &options)
        .unwrap_err()
        .to_string();
    assert!(e.contains("class 1 is 'contain' but was 'grasp'"), "{e}");
}

/// Random two-object clouds for the tiny preset, `[B, N, 4]`.
fn clouds(batch: usize, n: usize, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    (0..batch * n)
        .flat_map(|i| {
            let activated = i % n < n / 2;
            let x = rng.uniform(0.0, 0.3) + if activated { -0.4 } else { 0.4 };
            [
                x,
                rng.uniform(-0.2, 0.2),
                rng.uniform(0.0, 0.3),
                f32::from(u8::from(activated)),
            ]
        })
        .collect()
}

/// A parent checkpoint of `cfg` with biases away from zero (drawn from `seed`), so
/// that a coordinate or feature term is not the only one left.
fn biased_parent(cfg: &TrainConfig, seed: u64) -> Checkpoint {
    let mut old = parent_checkpoint(cfg);
    let mut rng = Rng::new(seed);
    for t in old
        .params
        .tensors
        .iter_mut()
        .filter(|t| t.name.ends_with(".bias"))
    {
        t.data.iter_mut().for_each(|v| *v = rng.uniform(-0.1, 0.1));
    }
    old
}

#[test]
fn a_new_input_scale_starts_as_the_parents_function() {
    use mechknow::nn::cpu;
    let old_cfg = config(&[]);
    let old = biased_parent(&old_cfg, 3);
    let scaled = config(&["model.input_scale=10.0"]);
    let n = old_cfg.model.num_points;
    let points = clouds(2, n, 5);
    let before = cpu::forward(&old_cfg.model, &old.params, &points, 2).unwrap();
    let params = init_parameters(&scaled.model, 0, &old, "old.safetensors").unwrap();
    let after = cpu::forward(&scaled.model, &params, &points, 2).unwrap();
    let diff = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs() / (1.0 + x.abs()))
            .fold(0f32, f32::max)
    };
    let (dl, dp) = (
        diff(&before.logits, &after.logits),
        diff(&before.poses, &after.poses),
    );
    assert!(dl < 1e-4 && dp < 1e-4, "logits {dl}, poses {dp}");
    // The weights copied as they are would be another function.
    let verbatim = cpu::forward(&scaled.model, &old.params, &points, 2).unwrap();
    let d = diff(&before.logits, &verbatim.logits);
    assert!(
        d > 1e-2,
        "unscaled weights at input_scale 10 differ by only {d}"
    );
    // Only the coordinate columns changed, by the factor.
    for (p, o) in params.tensors.iter().zip(&old.params.tensors) {
        let cols = mechknow::train::init::coordinate_columns(&scaled.model)
            .into_iter()
            .find(|(name, _)| *name == p.name);
        for (i, (a, b)) in p.data.iter().zip(&o.data).enumerate() {
            let scaled_column = cols
                .as_ref()
                .is_some_and(|(_, first)| (first..&(first + 3)).contains(&&(i % p.shape[1])));
            let want = if scaled_column { b * 0.1 } else { *b };
            assert_eq!(*a, want, "{} [{i}]", p.name);
        }
    }
}

#[test]
fn an_added_radial_feature_starts_as_the_parents_function() {
    use mechknow::nn::cpu;
    let old_cfg = config(&[]);
    let old = biased_parent(&old_cfg, 4);
    let radial = config(&["model.radial_feature=true"]);
    assert!(radial
        .model
        .to_toml_string()
        .unwrap()
        .contains("radial_feature = true"));
    assert!(!old_cfg.model.to_toml_string().unwrap().contains("radial"));
    let n = old_cfg.model.num_points;
    let points = clouds(2, n, 6);
    let before = cpu::forward(&old_cfg.model, &old.params, &points, 2).unwrap();
    let params = init_parameters(&radial.model, 0, &old, "old.safetensors").unwrap();
    let after = cpu::forward(&radial.model, &params, &points, 2).unwrap();
    assert_eq!(before.logits, after.logits);
    assert_eq!(before.poses, after.poses);
    // The new columns are zero, the others the parent's.
    for (p, o) in params.tensors.iter().zip(&old.params.tensors) {
        if p.shape == o.shape {
            assert_eq!(p.data, o.data, "{}", p.name);
            continue;
        }
        let (cin, cin_old) = (p.shape[1], o.shape[1]);
        assert_eq!(cin, cin_old + 1, "{}", p.name);
        for (row, old_row) in p.data.chunks_exact(cin).zip(o.data.chunks_exact(cin_old)) {
            assert_eq!(&row[..cin_old], old_row, "{}", p.name);
            assert_eq!(row[cin_old], 0.0, "{}", p.name);
        }
    }
    // A radial parent cannot start a network without it.
    let radial_parent = parent_checkpoint(&radial);
    let e = init_parameters(&old_cfg.model, 0, &radial_parent, "radial.safetensors")
        .unwrap_err()
        .to_string();
    assert!(e.contains("sa1.mlp.0.weight"), "{e}");
}

#[test]
fn input_scale_is_checked_and_left_out_of_the_stored_config_at_one() {
    for bad in ["0.0", "-1.0", "nan", "1e9"] {
        let o = vec![format!("model.input_scale={bad}")];
        let e = TrainConfig::from_toml_str(TINY, "tiny.toml", &o)
            .unwrap_err()
            .to_string();
        assert!(e.contains("input_scale"), "{bad}: {e}");
    }
    let plain = config(&[]).model.to_toml_string().unwrap();
    assert!(!plain.contains("input_scale"), "{plain}");
    let ten = config(&["model.input_scale=10.0"]).model;
    assert!(ten.to_toml_string().unwrap().contains("input_scale = 10.0"));
    assert_eq!(ten.network_radius(&ten.sa1), 10.0 * ten.sa1.radius);
}
