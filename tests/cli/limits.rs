//! The size limits of `mechknow::limits` as the config parsers apply them: each
//! key at its limit passes and one above fails naming the key, the value and the
//! limit. (Outside the library: `limits` sits below the configs that use it.)

use mechknow::data::config::GenerateConfig;
use mechknow::limits::*;
use mechknow::train::TrainConfig;

fn generate_error(toml: &str) -> Option<String> {
    GenerateConfig::from_toml(toml, "data.toml")
        .err()
        .map(|e| e.to_string())
}

fn train_error(sets: &[String]) -> Option<String> {
    TrainConfig::from_toml_str("model = \"tiny\"", "train.toml", sets)
        .err()
        .map(|e| e.to_string())
}

fn sets(items: &[&str]) -> Vec<String> {
    items.iter().map(|s| s.to_string()).collect()
}

/// Each data config key at its limit passes and one above fails naming the key,
/// the value and the limit.
#[test]
fn data_config_keys_at_their_limit_plus_one_are_refused() {
    let intrinsics = |w: u32, h: u32| {
        format!("[views.intrinsics]\nwidth = {w}\nheight = {h}\nfx = 554.38\nfy = 554.38\ncx = 8.5\ncy = 8.5\n")
    };
    let cases: Vec<(&str, String, String)> = vec![
        (
            "samples_per_instance",
            format!("samples_per_instance = {SURFACE_POINTS}"),
            format!("samples_per_instance = {}", SURFACE_POINTS + 1),
        ),
        (
            "points_per_scene",
            format!("points_per_scene = {POINTS_PER_SCENE}\nshard_size = 10"),
            format!("points_per_scene = {}", POINTS_PER_SCENE + 1),
        ),
        (
            "shard_size",
            format!("shard_size = {SHARD_SIZE}"),
            format!("shard_size = {}", SHARD_SIZE + 1),
        ),
        (
            "shard_size * points_per_scene",
            format!(
                "shard_size = {}\npoints_per_scene = 4096",
                SHARD_POINTS / 4096
            ),
            format!(
                "shard_size = {}\npoints_per_scene = 4096",
                SHARD_POINTS / 4096 + 1
            ),
        ),
        (
            "views.views",
            // Small images, so that all views fit one depth buffer.
            format!("[views]\nviews = {VIEWS}\n{}", intrinsics(16, 16)),
            format!("[views]\nviews = {}", VIEWS + 1),
        ),
        (
            "views.intrinsics.width",
            intrinsics(IMAGE_SIDE, 16),
            intrinsics(IMAGE_SIDE + 1, 16),
        ),
        (
            "views.intrinsics.height",
            intrinsics(16, IMAGE_SIDE),
            intrinsics(16, IMAGE_SIDE + 1),
        ),
        (
            "scenes_per_pair.train",
            format!("[scenes_per_pair]\ntrain = {SCENES_PER_PAIR}"),
            format!("[scenes_per_pair]\ntrain = {}", SCENES_PER_PAIR + 1),
        ),
        (
            "catalogue.bottle",
            format!("[catalogue]\nbottle = {CATALOGUE_INSTANCES}"),
            format!("[catalogue]\nbottle = {}", CATALOGUE_INSTANCES + 1),
        ),
    ];
    for (key, at, over) in cases {
        assert_eq!(generate_error(&at), None, "{key} at its limit: {at}");
        let e = generate_error(&over).unwrap_or_else(|| panic!("{key} over its limit passed"));
        assert!(
            e.contains(key) && e.contains("over the limit") && e.contains("data.toml"),
            "{key}: {e}"
        );
    }
}

#[test]
fn training_and_model_keys_at_their_limit_plus_one_are_refused() {
    let big = "model.num_points=100000";
    let cases: Vec<(&str, Vec<String>, Vec<String>)> = vec![
        ("batch", sets(&["batch=1024"]), sets(&["batch=1025"])),
        (
            "num_points",
            sets(&["model.num_points=100000"]),
            sets(&["model.num_points=100001"]),
        ),
        (
            "sa1.nsample",
            sets(&[big, "model.sa1.nsample=1024"]),
            sets(&[big, "model.sa1.nsample=1025"]),
        ),
        (
            "sa1.npoint * sa1.nsample",
            sets(&[
                big,
                "model.sa1.npoint=4096",
                "model.sa1.nsample=1024",
                "batch=1",
            ]),
            sets(&[
                big,
                "model.sa1.npoint=4097",
                "model.sa1.nsample=1024",
                "batch=1",
            ]),
        ),
        (
            "batch * model.sa1.npoint * model.sa1.nsample",
            sets(&[
                big,
                "model.sa1.npoint=4096",
                "model.sa1.nsample=1023",
                "batch=1024",
            ]),
            sets(&[
                big,
                "model.sa1.npoint=4096",
                "model.sa1.nsample=1024",
                "batch=1024",
            ]),
        ),
        (
            "fp1[0]",
            sets(&["model.fp1=[8192]"]),
            sets(&["model.fp1=[8193]"]),
        ),
        (
            "head_hidden",
            sets(&["model.head_hidden=8192"]),
            sets(&["model.head_hidden=8193"]),
        ),
        (
            "pose_hidden[1]",
            sets(&["model.pose_hidden=[4,8192]"]),
            sets(&["model.pose_hidden=[4,8193]"]),
        ),
        (
            "classes",
            sets(&["model.classes=256"]),
            sets(&["model.classes=257"]),
        ),
        (
            "states",
            sets(&["model.states=64"]),
            sets(&["model.states=65"]),
        ),
        // npoint's limit is the points it samples from.
        (
            "sa1.npoint",
            sets(&["model.sa1.npoint=64"]),
            sets(&["model.sa1.npoint=65"]),
        ),
        // nsample's other limit: the points it groups.
        (
            "sa1.nsample",
            sets(&["model.sa1.nsample=64"]),
            sets(&["model.sa1.nsample=65"]),
        ),
        (
            "sa2.nsample",
            sets(&["model.sa2.nsample=16"]),
            sets(&["model.sa2.nsample=17"]),
        ),
    ];
    for (key, at, over) in cases {
        assert_eq!(train_error(&at), None, "{key} at its limit: {at:?}");
        let e = train_error(&over).unwrap_or_else(|| panic!("{key} over its limit passed"));
        assert!(e.contains(key) && e.contains("train.toml"), "{key}: {e}");
    }
    let e = train_error(&sets(&["model.sa2.nsample=100"])).unwrap();
    assert!(e.contains("sa1.npoint"), "{e}");
}

#[test]
fn adam_keys_are_checked_by_name() {
    for (set, want) in [
        ("adam_beta1=5", "adam_beta1 = 5 is outside [0, 1)"),
        ("adam_beta2=1", "adam_beta2 = 1 is outside [0, 1)"),
        ("adam_beta1=-0.1", "adam_beta1 = -0.1 is outside [0, 1)"),
        ("adam_epsilon=0", "adam_epsilon = 0"),
    ] {
        let e = train_error(&sets(&[set])).unwrap_or_else(|| panic!("{set} passed"));
        assert!(e.contains(want) && !e.contains("AdamConfig"), "{e}");
    }
    assert_eq!(
        train_error(&sets(&["adam_beta1=0", "adam_beta2=0.5"])),
        None
    );
}
