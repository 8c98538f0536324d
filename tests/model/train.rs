//! Training loop: exact resume, NaN stop keeping the last good checkpoint, config
//! and checkpoint errors. Tiny preset, synthetic scenes: seconds on lavapipe.

use crate::common::{gpu, Rng};
use mechknow::data::shard::SceneSet;
use mechknow::train::checkpoint::Checkpoint;
use mechknow::train::run::{self, LAST_CHECKPOINT, LOG_CSV, LOG_JSONL, PLOT_PNG};
use mechknow::train::{TrainConfig, TrainOptions};

const TINY: &str = include_str!("../../assets/configs/tiny.toml");

fn config(overrides: &[&str]) -> TrainConfig {
    let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    TrainConfig::from_toml_str(TINY, "tiny.toml", &o).unwrap()
}

/// Two-object scenes: activated object on the left half with pour labels on its
/// top, associated on the right; offsets and states are arbitrary but fixed.
fn scenes(count: usize, n: usize, seed: u64) -> SceneSet {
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
            set.labels.push(if z > 0.2 { 2 } else { 0 });
        }
        let pose: Vec<f32> = (0..21)
            .map(|k| {
                if k % 7 == 6 {
                    1.0
                } else {
                    rng.uniform(-0.1, 0.1)
                }
            })
            .collect();
        set.states.extend(&pose);
        set.offsets.extend(&pose);
        set.function.push(2);
        set.instances.push(format!("scene{s}"));
    }
    set
}

fn quiet() -> TrainOptions {
    TrainOptions {
        progress: false,
        ..TrainOptions::default()
    }
}

#[test]
fn resume_is_bit_exact() {
    let gpu = gpu();
    let cfg = config(&["epochs=2", "batch=3"]);
    let (train, val) = (scenes(7, 64, 1), scenes(3, 64, 2));
    let straight = tempfile::tempdir().unwrap();
    run::train(gpu, &cfg, &train, &val, straight.path(), &quiet()).unwrap();

    let split = tempfile::tempdir().unwrap();
    let first = TrainOptions {
        stop_after_epochs: Some(1),
        ..quiet()
    };
    let s1 = run::train(gpu, &cfg, &train, &val, split.path(), &first).unwrap();
    assert_eq!(s1.epochs_done, 1);
    let after_one = Checkpoint::load(&split.path().join(LAST_CHECKPOINT)).unwrap();
    assert_eq!((after_one.epoch, after_one.step), (1, 3));
    // A fresh run refuses to overwrite the run directory.
    let err = run::train(gpu, &cfg, &train, &val, split.path(), &quiet()).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");
    let resume = TrainOptions {
        resume: true,
        ..quiet()
    };
    let s2 = run::train(gpu, &cfg, &train, &val, split.path(), &resume).unwrap();
    assert_eq!(s2.epochs_done, 2);

    let a = Checkpoint::load(&straight.path().join(LAST_CHECKPOINT)).unwrap();
    let b = Checkpoint::load(&split.path().join(LAST_CHECKPOINT)).unwrap();
    assert_eq!((a.epoch, a.step, a.samples_seen), (2, 6, 14));
    assert_eq!((b.epoch, b.step, b.samples_seen), (2, 6, 14));
    for (pa, pb) in a.params.tensors.iter().zip(&b.params.tensors) {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&pa.data), bits(&pb.data), "parameter {}", pa.name);
    }
    assert_eq!(a.adam_m, b.adam_m);
    assert_eq!(a.adam_v, b.adam_v);
    assert_eq!(a.val_loss, b.val_loss);
    assert_ne!(
        a.params.tensors[0].data, after_one.params.tensors[0].data,
        "the second epoch changed the weights"
    );
    // Logs: one line per epoch in both runs, and the curves exist.
    for dir in [straight.path(), split.path()] {
        let jsonl = std::fs::read_to_string(dir.join(LOG_JSONL)).unwrap();
        assert_eq!(jsonl.lines().count(), 2);
        let csv = std::fs::read_to_string(dir.join(LOG_CSV)).unwrap();
        assert_eq!(csv.lines().count(), 3, "header + 2 epochs");
        assert!(image::open(dir.join(PLOT_PNG)).is_ok());
    }
}

#[test]
fn non_finite_loss_stops_and_keeps_the_last_good_checkpoint() {
    let gpu = gpu();
    let (train, val) = (scenes(4, 64, 3), scenes(2, 64, 4));
    let dir = tempfile::tempdir().unwrap();
    let first = TrainOptions {
        stop_after_epochs: Some(1),
        ..quiet()
    };
    run::train(
        gpu,
        &config(&["epochs=3", "batch=2"]),
        &train,
        &val,
        dir.path(),
        &first,
    )
    .unwrap();
    let good = std::fs::read(dir.path().join(LAST_CHECKPOINT)).unwrap();
    // Poisoned data: a NaN point reaches the loss (the model rejects it up front).
    let mut bad = train.clone();
    bad.points[5] = f32::NAN;
    let resume = TrainOptions {
        resume: true,
        ..quiet()
    };
    let err = run::train(
        gpu,
        &config(&["epochs=3", "batch=2"]),
        &bad,
        &val,
        dir.path(),
        &resume,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("epoch 2") && err.contains(LAST_CHECKPOINT),
        "{err}"
    );
    // An exploding learning rate makes the loss itself non-finite.
    let err = run::train(
        gpu,
        &config(&["epochs=3", "batch=2", "learning_rate=1e30"]),
        &train,
        &val,
        dir.path(),
        &resume,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("finite"), "{err}");
    assert_eq!(
        std::fs::read(dir.path().join(LAST_CHECKPOINT)).unwrap(),
        good
    );
}

#[test]
fn config_errors_name_the_problem() {
    let err = TrainConfig::from_toml_str(TINY, "tiny.toml", &["epochz=3".into()]).unwrap_err();
    assert!(err.to_string().contains("epochz"), "{err}");
    let err = TrainConfig::from_toml_str(TINY, "tiny.toml", &["batch=\"big\"".into()]).unwrap_err();
    assert!(
        err.to_string().contains("batch") || err.to_string().contains("integer"),
        "{err}"
    );
    let err = TrainConfig::from_toml_str("model = \"huge\"", "x.toml", &[]).unwrap_err();
    assert!(err.to_string().contains("huge"), "{err}");
    let err = TrainConfig::from_toml_str("epochs = 3", "x.toml", &[]).unwrap_err();
    assert!(err.to_string().contains("model"), "{err}");
    let err = TrainConfig::from_toml_str(TINY, "tiny.toml", &["batch=0".into()]).unwrap_err();
    assert!(err.to_string().contains("batch"), "{err}");
    // Overrides reach nested model values of a preset.
    let c = config(&["model.sa1.npoint=12", "pose_target=original"]);
    assert_eq!(c.model.sa1.npoint, 12);
    assert_eq!(c.pose_target, mechknow::train::PoseTarget::Original);
    // Group compaction is a speed setting for A/B runs; a wrong value names the key's type.
    use mechknow::nn::GroupCompaction;
    assert_eq!(config(&[]).group_compaction, GroupCompaction::Auto);
    assert_eq!(
        config(&["group_compaction=never"]).group_compaction,
        GroupCompaction::Never
    );
    let err = TrainConfig::from_toml_str(TINY, "tiny.toml", &["group_compaction=sometimes".into()])
        .unwrap_err();
    assert!(err.to_string().contains("sometimes"), "{err}");
    // The function point share: off by default and left out of the stored
    // config; a value outside [0, 1] or not finite names the key.
    assert_eq!(config(&[]).function_point_share, 0.0);
    assert!(!toml::to_string(&config(&[]))
        .unwrap()
        .contains("function_point_share"));
    assert_eq!(
        config(&["function_point_share=0.25"]).function_point_share,
        0.25
    );
    for bad in [
        "function_point_share=1.5",
        "function_point_share=-0.1",
        "function_point_share=nan",
    ] {
        let err = TrainConfig::from_toml_str(TINY, "tiny.toml", &[bad.into()]).unwrap_err();
        assert!(
            err.to_string().contains("function_point_share"),
            "{bad}: {err}"
        );
    }
    // Class weights: empty by default (the paper's loss), one per class.
    assert!(config(&[]).class_weights.is_empty());
    assert_eq!(
        config(&["class_weights=[1, 1, 4, 2, 1]"]).class_weights,
        vec![1.0, 1.0, 4.0, 2.0, 1.0]
    );
    for (bad, want) in [
        ("class_weights=[1, 2]", "2 weights given for 5 classes"),
        ("class_weights=[1, 1, -1, 1, 1]", "class 2"),
    ] {
        let err = TrainConfig::from_toml_str(TINY, "tiny.toml", &[bad.into()]).unwrap_err();
        assert!(err.to_string().contains(want), "{bad}: {err}");
    }
    // Staircase decay with a floor.
    let c = config(&["decay_step_samples=10"]);
    assert_eq!(c.learning_rate_at(9), 1e-3);
    assert!((c.learning_rate_at(10) - 7e-4).abs() < 1e-9);
    assert_eq!(c.learning_rate_at(10_000), 1e-5);
}

#[test]
fn checkpoint_errors_name_the_problem() {
    let gpu = gpu();
    let (train, val) = (scenes(2, 64, 5), scenes(1, 64, 6));
    let dir = tempfile::tempdir().unwrap();
    run::train(
        gpu,
        &config(&["epochs=1", "batch=2"]),
        &train,
        &val,
        dir.path(),
        &quiet(),
    )
    .unwrap();
    let path = dir.path().join(LAST_CHECKPOINT);
    let bytes = std::fs::read(&path).unwrap();
    let mut ckpt = Checkpoint::from_bytes(&bytes, "ok").unwrap();
    // Another architecture: the stored config says 'lite' but the tensors are tiny's.
    ckpt.config.model = mechknow::nn::ModelConfig::preset("lite").unwrap();
    let other = ckpt.to_bytes().unwrap();
    let err = Checkpoint::from_bytes(&other, "other.safetensors")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("other.safetensors") && err.contains("shape"),
        "{err}"
    );
    for cut in [0, 7, bytes.len() / 2, bytes.len() - 1] {
        let err = Checkpoint::from_bytes(&bytes[..cut], "cut")
            .unwrap_err()
            .to_string();
        assert!(err.contains("cut"), "{err}");
    }
    let mut flipped = bytes.clone();
    let last = flipped.len() - 2;
    flipped[last] = 0xff; // a float in the last tensor becomes NaN-ish or huge
    flipped[last + 1] = 0x7f;
    let r = Checkpoint::from_bytes(&flipped, "flipped");
    assert!(r.is_err(), "a non-finite parameter must be rejected");
    // Wrong point count in the data.
    let err = run::train(
        gpu,
        &config(&["epochs=1"]),
        &scenes(2, 32, 7),
        &val,
        tempfile::tempdir().unwrap().path(),
        &quiet(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("32 points"), "{err}");
}

#[test]
fn the_shipped_model_is_the_documented_recipe_and_loads() {
    // The model card's resume command passes lite-shipped.toml: its config must be
    // the one the shipped checkpoints were trained with, or --resume refuses it.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let shipped = root.join("assets/configs/lite-shipped.toml");
    // The default model and the resume point are the recipe's current stage. The
    // run in decimetres and the grasp network have their own recipe files.
    let decimetres = root.join("assets/configs/lite-decimetres.toml");
    let grasp = root.join("assets/configs/lite-grasp.toml");
    // The contain fine-tunes: their recipe files with the card's --set and --replay.
    let contain: Vec<String> = [
        "model.classes=6",
        "class_weights=[1.0,4.0,8.0,1.0,1.0,2.0]",
        "replay.data=\"data/orders\"",
        "replay.share=0.5",
    ]
    .map(String::from)
    .to_vec();
    let contain_grasp: Vec<String> = [
        "oversample={}",
        "function_point_share=0.25",
        "class_weights=[1.0,1.0,1.0,1.0,1.0]",
        "replay.data=\"data/grasp\"",
        "replay.share=0.5",
    ]
    .map(String::from)
    .to_vec();
    for (file, path, overrides) in [
        ("lite.safetensors", &shipped, &[][..]),
        ("lite-last.safetensors", &shipped, &[][..]),
        ("lite-decimetres-last.safetensors", &decimetres, &[][..]),
        ("lite-grasp.safetensors", &grasp, &[][..]),
        ("contain.safetensors", &shipped, &contain[..]),
        ("contain-grasp.safetensors", &grasp, &contain_grasp[..]),
    ] {
        let recipe = TrainConfig::load(path, overrides).unwrap();
        assert!(recipe.model.center_input);
        let ckpt = Checkpoint::load(&root.join("assets/models").join(file)).unwrap();
        // The run's length (`--epochs`) is no part of the recipe: a resume may set any.
        let recipe = TrainConfig {
            epochs: ckpt.config.epochs,
            ..recipe.clone()
        };
        assert_eq!(
            ckpt.config, recipe,
            "{file} was trained with another config"
        );
        assert!(
            !ckpt.adam_m.is_empty(),
            "{file} keeps its Adam state for resuming"
        );
        assert!(ckpt.epoch >= 1 && ckpt.samples_seen >= 8000);
    }
}

#[test]
fn oversample_repeats_the_named_pair_types_in_every_shuffle() {
    use mechknow::data::pairs::PairType;
    // Every count 1 is the plain shuffle.
    assert_eq!(
        run::epoch_order_repeated(&[1; 9], 5, 3),
        run::epoch_order(9, 5, 3)
    );
    let cup = PairType::from_name("grasp(cup)").unwrap().id();
    let bottle = PairType::from_name("grasp(bottle)").unwrap().id();
    let cfg = config(&["oversample={\"grasp(cup)\" = 3}"]);
    let types = [bottle, cup, bottle, cup];
    let repeats = run::scene_repeats(&cfg, Some(&types), 4).unwrap().unwrap();
    assert_eq!(repeats, [1, 3, 1, 3]);
    let order = run::epoch_order_repeated(&repeats, 0, 1);
    assert_eq!(order.len(), 8);
    for (scene, want) in [(0, 1), (1, 3), (2, 1), (3, 3)] {
        assert_eq!(order.iter().filter(|&&i| i == scene).count(), want);
    }
    // Without the setting nothing is repeated, and pair types are not needed.
    assert_eq!(run::scene_repeats(&config(&[]), None, 4).unwrap(), None);
    // Errors name the problem before any step.
    for (types, scenes, want) in [
        (None, 4, "needs the training split's pair types"),
        (Some(&types[..3]), 4, "3 pair types for 4"),
        (
            Some(&[bottle; 4][..]),
            4,
            "no training scene is a grasp(cup)",
        ),
    ] {
        let e = run::scene_repeats(&cfg, types, scenes)
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{e}");
    }
    for (set, want) in [
        (
            "oversample={\"grasp(mug)\" = 2}",
            "unknown pair type 'grasp(mug)'",
        ),
        ("oversample={\"grasp(cup)\" = 0}", "must be in 1..=64"),
    ] {
        let e = TrainConfig::from_toml_str(TINY, "tiny.toml", &[set.to_string()])
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{set}: {e}");
    }
    // Left out of the stored config when empty, so older checkpoints still match.
    assert!(!config(&[]).to_toml().contains("oversample"));
}
