//! `[[objects]]` in `mechknow generate`: meshes and scans from files in the styles
//! other programs write (tests/data/README.md), mixed with the catalogue and alone;
//! every bad entry stops a run before the GPU stage with an error naming it.

use crate::common;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use mechknow::commands::generate::generate as generate_command;
use mechknow::data::config::GenerateConfig;
use mechknow::data::generate::{self, Job, Progress, Source};
use mechknow::data::objects::{load_objects, required_parts, FileObject, Shape};
use mechknow::data::shard::{load_split, SceneSet, Split};
use mechknow::data::{Category, Function, Part};
use mechknow::io::ply_mesh::{write_ply_mesh, PlyMeshFormat};

/// Small and fast: few samples, two low-resolution views, short scenes.
const BASE: &str = r#"
seed = 3
samples_per_instance = 3000
points_per_scene = 256
shard_size = 16

[views]
views = 2
supersampling = 2

[views.intrinsics]
width = 160
height = 120
fx = 138.6
fy = 138.6
cx = 80.5
cy = 60.5
"#;

const FIXTURES: [&str; 7] = [
    "blender_cup.obj",
    "modelnet_bowl.off",
    "meshlab_plate.ply",
    "open3d_hammer.ply",
    "pcl_bottle.pcd",
    "meshlab_lemon_scan.ply",
    "defects_potato.obj",
];

/// `objects[k]` entries for the fixtures, in `FIXTURES` order.
fn entry(k: usize, split: &str) -> String {
    let (category, extra) = match k {
        0 => ("cup", "up = \"+y\"\n"),
        1 => ("bowl", "scale = 0.01\n"),
        2 => ("plate", ""),
        3 => ("hammer", ""),
        4 => ("bottle", ""),
        5 => ("food", ""),
        _ => ("food", "scale = 1\nup = \"+z\"\n"),
    };
    format!(
        "\n[[objects]]\nfile = \"meshes/{}\"\ncategory = \"{category}\"\nsplit = \"{split}\"\n{extra}",
        FIXTURES[k]
    )
}

/// A temp dir with the fixtures copied under `meshes/` and `config.toml` holding
/// `text`, so that relative paths resolve against the config's directory.
fn workspace(text: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let meshes = dir.path().join("meshes");
    std::fs::create_dir(&meshes).unwrap();
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    for f in FIXTURES {
        std::fs::copy(data.join(f), meshes.join(f)).unwrap();
    }
    let config = dir.path().join("config.toml");
    std::fs::write(&config, text).unwrap();
    (dir, config)
}

fn category_of_file(k: usize) -> Category {
    [
        Category::Cup,
        Category::Bowl,
        Category::Plate,
        Category::Hammer,
        Category::Bottle,
        Category::Food,
        Category::Food,
    ][k]
}

/// `objects[k]:stem` -> k.
fn file_index(name: &str) -> Option<usize> {
    name.strip_prefix("objects[")?
        .split(']')
        .next()?
        .parse()
        .ok()
}

/// Per scene: (activated points labelled with the function, activated points,
/// associated points labelled, associated points).
fn label_counts(set: &SceneSet, scene: usize) -> [usize; 4] {
    let n = set.num_points;
    let f = set.function[scene];
    let mut c = [0; 4];
    for i in 0..n {
        let activated = set.points[(scene * n + i) * 4 + 3] >= 0.5;
        let labelled = set.labels[scene * n + i] == f;
        let k = if activated { 0 } else { 2 };
        c[k] += usize::from(labelled);
        c[k + 1] += 1;
    }
    c
}

#[test]
fn loading_takes_each_format_and_reports_what_it_dropped() {
    let mut text = BASE.to_string();
    for k in 0..FIXTURES.len() {
        text += &entry(k, "train");
    }
    let (dir, path) = workspace(&text);
    let mut config = GenerateConfig::load(&path).unwrap();
    let loaded = load_objects(&mut config, &Progress::quiet()).unwrap();
    assert_eq!(loaded.len(), 7);
    for (k, o) in loaded.iter().enumerate() {
        let e = &config.objects[k];
        assert_eq!(o.category, category_of_file(k));
        assert_eq!(
            e.path.as_deref(),
            Some(&*dir.path().join("meshes").join(FIXTURES[k]))
        );
        let stamp = e.stamp.as_ref().unwrap();
        let bytes = std::fs::read(e.path.as_ref().unwrap()).unwrap();
        assert_eq!(stamp.bytes, bytes.len() as u64);
        assert_eq!(stamp.sha256.len(), 64);
        let has_handle = o.parts().contains(&Part::Handle);
        for p in required_parts(o.category, has_handle) {
            assert!(o.parts().contains(&p), "{}: no {p:?}", o.label);
        }
        let is_scan = matches!(o.shape, Shape::Scan(_));
        assert_eq!(is_scan, k == 4 || k == 5, "{}", o.label);
    }
    let mesh = |o: &FileObject| match &o.shape {
        Shape::Mesh(m) => m.clone(),
        Shape::Scan(_) => panic!("{} is a scan", o.label),
    };
    // The Blender cup is y-up in the file; turned, it stands 9 cm tall and 8 cm wide.
    let cup = mesh(&loaded[0]);
    let (lo, hi) = mechknow::data::validate::bounds(&cup);
    assert!(((hi[2] - lo[2]) - 0.09).abs() < 1e-4, "{lo:?} {hi:?}");
    assert!(((hi[0] - lo[0]) - 0.08).abs() < 1e-4, "{lo:?} {hi:?}");
    assert!(cup.triangle_parts.contains(&Part::Mouth));
    assert!(!cup.triangle_parts.contains(&Part::Handle));
    // The ModelNet bowl is in centimetres: 16 cm across after scale = 0.01.
    let (lo, hi) = mechknow::data::validate::bounds(&mesh(&loaded[1]));
    assert!(((hi[0] - lo[0]) - 0.16).abs() < 1e-3, "{lo:?} {hi:?}");
    // MeshLab's blue marks are the plate's support surface: exactly the floor.
    let plate = mesh(&loaded[2]);
    let support: Vec<bool> = plate
        .triangle_parts
        .iter()
        .map(|p| *p == Part::SupportSurface)
        .collect();
    assert_eq!(
        support.iter().filter(|s| **s).count(),
        54,
        "the floor: 18 quads and a fan of 18"
    );
    // Open3D's grey colours mark nothing: the hammer rule finds head and handle.
    let hammer = mesh(&loaded[3]);
    assert!(hammer.triangle_parts.contains(&Part::Head));
    assert!(hammer.triangle_parts.contains(&Part::Handle));
    // The PCL scan: NaN points skipped and counted, mouth from the blue marks.
    match &loaded[4].shape {
        Shape::Scan(s) => {
            assert_eq!(s.len(), 580);
            let mouth = s.parts.iter().filter(|p| **p == Part::Mouth).count();
            assert_eq!(mouth, 84, "rim, inner lip and the neck's top ring");
        }
        Shape::Mesh(_) => unreachable!(),
    }
    assert_eq!(
        loaded[4].warnings,
        ["skipped 2 of 582 points with a non-finite coordinate"]
    );
    // An unmarked food scan is all body.
    match &loaded[5].shape {
        Shape::Scan(s) => assert!(s.parts.iter().all(|p| *p == Part::Body)),
        Shape::Mesh(_) => unreachable!(),
    }
    // The potato's defects are dropped or counted, not errors.
    let w = loaded[6].warnings.join("\n");
    assert!(w.contains("dropped 2 of 67 triangles as degenerate"), "{w}");
    assert!(
        w.contains("1 edge is shared by more than two triangles"),
        "{w}"
    );
    assert_eq!(mesh(&loaded[6]).triangles.len(), 65);
    for o in &loaded[..6] {
        assert!(
            o.warnings.is_empty() || o.entry == 4,
            "{}: {:?}",
            o.label,
            o.warnings
        );
    }

    // The stored config names each file with its stamp; without files, nothing changes.
    let json = generate::config_json(&config).unwrap();
    assert!(
        json.contains("\"sha256\"") && json.contains("blender_cup.obj"),
        "{json}"
    );
    let back: GenerateConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, config);
    let plain = generate::config_json(&GenerateConfig::default()).unwrap();
    assert!(!plain.contains("objects"), "{plain}");
}

#[test]
fn mixed_catalogue_and_files_dataset() {
    // One catalogue instance per category trains; validation is files only; one file
    // joins the catalogue's food in training.
    let mut text = BASE.to_string();
    text += "\n[catalogue]\nbottle = 1\nbowl = 1\ncup = 1\nplate = 1\nhammer = 1\nfood = 1\n";
    text += "\n[held_out]\nval = 0\ntest = 0\n";
    text += "\n[scenes_per_pair]\ntrain = 2\nval = 1\ntest = 0\n";
    for k in 0..6 {
        text += &entry(k, "val");
    }
    text += &entry(6, "train");
    let (dir, path) = workspace(&text);
    let out = dir.path().join("data");
    let quiet = Progress::quiet();
    let report = generate_command(common::gpu(), &path, &out, Job::SINGLE, false, &quiet)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(report.file_objects, 7);
    assert_eq!(report.instances, 6 + 7);
    let manifest = report.manifest.unwrap();
    assert_eq!(manifest.splits["train"].instances, 7);
    assert_eq!(manifest.splits["val"].instances, 6);
    assert_eq!(manifest.splits["val"].scenes, 24);
    assert_eq!(manifest.config.objects.len(), 7);
    assert!(manifest.config.objects.iter().all(|e| e.stamp.is_some()));

    let val = load_split(&out, Split::Val).unwrap();
    let mut seen = [false; 6];
    for s in 0..val.len() {
        let names: Vec<&str> = val.instances[s]
            .split('+')
            .filter(|n| !n.is_empty())
            .collect();
        for name in &names {
            let k =
                file_index(name).unwrap_or_else(|| panic!("val scene {s}: {name} is not a file"));
            assert!(k < 6, "{name}");
            seen[k] = true;
        }
        let function = Function::from_class_id(val.function[s]).unwrap();
        let [fa, a, fb, b] = label_counts(&val, s);
        let first = category_of_file(file_index(names[0]).unwrap());
        match function {
            Function::Pour => assert!(fa > 0 && fb > 0 && fa < a && fb < b, "{names:?}"),
            // The hammer's head, the whole other object.
            Function::Pound => {
                assert_eq!(first, Category::Hammer);
                assert!(fa > 0 && fa < a && fb == b, "{names:?}: {fa}/{a} {fb}/{b}")
            }
            // The plate's floor, the whole supported object.
            Function::Support => {
                assert_eq!(first, Category::Plate);
                assert!(fa > 0 && fa < a && fb == b, "{names:?}: {fa}/{a} {fb}/{b}")
            }
            Function::Grasp => {
                assert!(fa > 0, "{names:?}");
                // Food and the handleless fixture cup are labelled whole; the others
                // by a part.
                let whole = matches!(first, Category::Food | Category::Cup);
                assert_eq!(fa == a, whole, "{names:?}: {fa}/{a}");
            }
            // Every point is labelled "no function".
            Function::NoFunction => assert!(fa == a && fb == b, "{names:?}"),
        }
    }
    assert_eq!(seen, [true; 6], "every file object appears in val");

    let train = load_split(&out, Split::Train).unwrap();
    let mut potato = 0;
    for names in &train.instances {
        for name in names.split('+').filter(|n| !n.is_empty()) {
            match file_index(name) {
                Some(6) => potato += 1,
                Some(k) => panic!("objects[{k}] is a val object but appears in train"),
                None => assert!(!name.starts_with("objects"), "{name}"),
            }
        }
    }
    assert!(potato > 0, "the train file object joins the food pool");
    let table = generate::summary_table(&manifest);
    assert!(table.contains("| **all** | 48 | 24 | 0 |"), "{table}");
}

#[test]
fn files_only_dataset_is_the_same_from_one_or_two_jobs_and_notices_a_changed_file() {
    let mut text = BASE.to_string();
    text += "\n[catalogue]\nbottle = 0\nbowl = 0\ncup = 0\nplate = 0\nhammer = 0\nfood = 0\n";
    text += "\n[scenes_per_pair]\ntrain = 1\nval = 0\ntest = 0\n";
    for k in 0..6 {
        text += &entry(k, "train");
    }
    let (dir, path) = workspace(&text);
    let quiet = Progress::quiet();
    let mut config = GenerateConfig::load(&path).unwrap();
    let loaded = load_objects(&mut config, &quiet).unwrap();
    let assignment = generate::split_assignment(&config).unwrap();
    assert!(assignment[&Split::Val].is_empty() && assignment[&Split::Test].is_empty());
    assert_eq!(assignment[&Split::Train].len(), 6);
    assert!(assignment[&Split::Train]
        .iter()
        .all(|r| r.source == Source::File));
    let instances = generate::needed_instances(&config, Job::SINGLE).unwrap();
    let models =
        generate::prepare_models(common::gpu(), &config, &instances, &loaded, &quiet).unwrap();
    // The scans are their own single view; the meshes have the configured two.
    let views: HashMap<usize, usize> = instances
        .iter()
        .map(|r| (r.index, models[r].views.len()))
        .collect();
    assert_eq!(
        views,
        HashMap::from([(0, 2), (1, 2), (2, 2), (3, 2), (4, 1), (5, 1)])
    );

    let one = dir.path().join("one");
    let files = generate::write_job(&config, &models, &one, Job::SINGLE, &quiet).unwrap();
    assert_eq!(files.len(), 2, "24 scenes in shards of 16");
    let manifest = generate::merge(&one).unwrap();
    assert_eq!(manifest.splits["train"].scenes, 24);
    let train = load_split(&one, Split::Train).unwrap();
    for (s, names) in train.instances.iter().enumerate() {
        for name in names.split('+').filter(|n| !n.is_empty()) {
            let k = file_index(name).unwrap_or_else(|| panic!("scene {s}: {name}"));
            assert!(k < 6, "{name}");
        }
    }

    let two = dir.path().join("two");
    for index in 0..2 {
        generate::write_job(&config, &models, &two, Job { index, count: 2 }, &quiet).unwrap();
    }
    for f in &files {
        let name = f.file_name().unwrap();
        let same = std::fs::read(f).unwrap() == std::fs::read(two.join(name)).unwrap();
        assert!(same, "{name:?} differs between 1 and 2 jobs");
    }
    assert_eq!(generate::merge(&two).unwrap(), manifest);

    // The second job of a run reads an edited file: merge refuses the mix.
    let cup = dir.path().join("meshes/blender_cup.obj");
    let mut bytes = std::fs::read(&cup).unwrap();
    bytes.extend_from_slice(b"# edited\n");
    std::fs::write(&cup, bytes).unwrap();
    let mut edited = GenerateConfig::load(&path).unwrap();
    load_objects(&mut edited, &quiet).unwrap();
    assert_ne!(edited.objects[0].stamp, config.objects[0].stamp);
    assert_eq!(edited.objects[1].stamp, config.objects[1].stamp);
    generate::write_job(&edited, &models, &two, Job { index: 1, count: 2 }, &quiet).unwrap();
    let e = generate::merge(&two).unwrap_err().to_string();
    assert!(e.contains("different config"), "{e}");
}

fn config_error(text: &str) -> String {
    GenerateConfig::from_toml_in(text, "cfg.toml", Path::new("/data"))
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_entries_are_errors_that_name_them() {
    let files_only = "[catalogue]\nbottle = 0\nbowl = 0\ncup = 0\nplate = 0\nhammer = 0\nfood = 0\n[scenes_per_pair]\ntrain = 1\nval = 0\ntest = 0\n";
    let ok = "\n[[objects]]\nfile = \"a.obj\"\ncategory = \"cup\"\nsplit = \"train\"\n";
    for (entry, needles) in [
        (
            "file = \"meshes/mug.obj\"\ncategory = \"spaceship\"\nsplit = \"train\"\n",
            &[
                "objects[1] (meshes/mug.obj)",
                "unknown category 'spaceship'",
            ][..],
        ),
        (
            "file = \"mug.obj\"\ncategory = \"cup\"\nsplit = \"train\"\nup = \"-z\"\n",
            &["objects[1] (mug.obj)", "up = '-z'", "\"+y\""],
        ),
        (
            "file = \"mug.obj\"\ncategory = \"cup\"\nsplit = \"training\"\n",
            &["objects[1] (mug.obj)", "unknown split 'training'"],
        ),
        (
            "file = \"mug.obj\"\ncategory = \"cup\"\n",
            &["objects[1] (mug.obj)", "missing 'split'"],
        ),
        (
            "category = \"cup\"\nsplit = \"train\"\n",
            &["objects[1]", "missing 'file'"],
        ),
        (
            "file = \"mug.obj\"\ncategory = \"cup\"\nsplit = \"train\"\nscal = 2\n",
            &["objects[1] (mug.obj)", "unknown key 'scal'"],
        ),
        (
            "file = \"mug.obj\"\ncategory = \"cup\"\nsplit = \"train\"\nscale = 0\n",
            &["objects[1] (mug.obj)", "scale = 0"],
        ),
        (
            "file = \"mug.obj\"\ncategory = \"cup\"\nsplit = \"train\"\nscale = \"big\"\n",
            &["objects[1] (mug.obj)", "scale = \"big\""],
        ),
        (
            "file = \"mug.3ds\"\ncategory = \"cup\"\nsplit = \"train\"\n",
            &["objects[1] (mug.3ds)", "'.3ds'", ".pcd"],
        ),
        (
            "file = \"mug.obj\"\ncategory = \"cup\"\nsplit = \"train\"\npath = \"/x/mug.obj\"\n",
            &["objects[1] (mug.obj)", "'path' and 'stamp' are recorded"],
        ),
    ] {
        let e = config_error(&format!("{files_only}{ok}\n[[objects]]\n{entry}"));
        for n in needles {
            assert!(e.contains(n), "'{n}' not in: {e}");
        }
        assert!(e.contains("cfg.toml"), "{e}");
    }
    // Every split with scenes needs every category: named by category and split.
    let e = config_error(&format!("{files_only}{ok}"));
    assert!(e.contains("no bottle instance for the train split"), "{e}");
    let mut all = files_only.to_string();
    for c in ["bottle", "bowl", "cup", "plate", "hammer", "food"] {
        all +=
            &format!("\n[[objects]]\nfile = \"{c}.ply\"\ncategory = \"{c}\"\nsplit = \"train\"\n");
    }
    let config = GenerateConfig::from_toml_in(&all, "cfg.toml", Path::new("/data")).unwrap();
    assert_eq!(
        config.objects[0].path.as_deref(),
        Some(Path::new("/data/bottle.ply"))
    );
    let with_val = all.replace("val = 0", "val = 1");
    let e = config_error(&with_val);
    assert!(e.contains("no bottle instance for the val split"), "{e}");
    // With a catalogue, files may stand in for a split's held-out instances.
    let mixed = "[catalogue]\nbottle = 2\nbowl = 2\ncup = 2\nplate = 2\nhammer = 2\nfood = 2\n[held_out]\nval = 0\ntest = 0\n[scenes_per_pair]\ntrain = 1\nval = 1\ntest = 0\n";
    let e = config_error(&format!("{mixed}{ok}"));
    assert!(
        e.contains("held_out.val is 0") && e.contains("bottle"),
        "{e}"
    );
    let mut val_files = mixed.to_string();
    for c in ["bottle", "bowl", "cup", "plate", "hammer", "food"] {
        val_files +=
            &format!("\n[[objects]]\nfile = \"{c}.obj\"\ncategory = \"{c}\"\nsplit = \"val\"\n");
    }
    GenerateConfig::from_toml_in(&val_files, "cfg.toml", Path::new("/data")).unwrap();
    // Without a base, relative paths are the current directory's.
    let here = GenerateConfig::from_toml(&all, "cfg.toml").unwrap();
    let cwd = std::env::current_dir().unwrap();
    assert_eq!(here.objects[2].path.as_deref(), Some(&*cwd.join("cup.ply")));
}

/// A files-only config whose first entry is `first` (the others are good fixtures).
fn load_error(first: &str, extra_files: &[(&str, Vec<u8>)]) -> String {
    let mut text = BASE.to_string();
    text += "\n[catalogue]\nbottle = 0\nbowl = 0\ncup = 0\nplate = 0\nhammer = 0\nfood = 0\n";
    text += "\n[scenes_per_pair]\ntrain = 1\nval = 0\ntest = 0\n";
    text += &format!("\n[[objects]]\n{first}split = \"train\"\n");
    for k in 0..6 {
        text += &entry(k, "train");
    }
    let (dir, path) = workspace(&text);
    for (name, bytes) in extra_files {
        std::fs::write(dir.path().join("meshes").join(name), bytes).unwrap();
    }
    let mut config = GenerateConfig::load(&path).unwrap();
    load_objects(&mut config, &Progress::quiet())
        .unwrap_err()
        .to_string()
}

#[test]
fn files_that_do_not_load_or_cannot_be_labelled_name_the_entry() {
    let e = load_error("file = \"meshes/missing.obj\"\ncategory = \"cup\"\n", &[]);
    assert!(
        e.contains("objects[0] (meshes/missing.obj): cannot read")
            && e.contains("config file's directory"),
        "{e}"
    );
    let e = load_error(
        "file = \"meshes/broken.obj\"\ncategory = \"cup\"\n",
        &[("broken.obj", b"v 0 0 0\nv 1 0 0\nf 1 2 9\n".to_vec())],
    );
    assert!(
        e.contains("objects[0] (meshes/broken.obj)") && e.contains("OBJ line 3"),
        "{e}"
    );
    // Millimetres read as metres.
    let e = load_error(
        "file = \"meshes/blender_cup.obj\"\ncategory = \"cup\"\nup = \"+y\"\nscale = 1000\n",
        &[],
    );
    assert!(
        e.contains("objects[0] (meshes/blender_cup.obj)") && e.contains("millimetres"),
        "{e}"
    );
    // An open disc facing down: the plate rule finds no up-facing floor, and says
    // that it needs a closed, outward-facing surface.
    let mut disc = String::from("v 0 0 0\n");
    for k in 0..12 {
        let a = std::f32::consts::TAU * k as f32 / 12.0;
        disc += &format!("v {} {} 0\n", 0.1 * a.cos(), 0.1 * a.sin());
    }
    for k in 0..12 {
        disc += &format!("f 1 {} {}\n", (k + 1) % 12 + 2, k + 2);
    }
    let e = load_error(
        "file = \"meshes/disc.obj\"\ncategory = \"plate\"\n",
        &[("disc.obj", disc.into_bytes())],
    );
    for n in [
        "objects[0] (meshes/disc.obj)",
        "the plate support rule",
        "no support_surface triangle",
        "closed, outward-oriented surface",
        "open (12 boundary edges)",
    ] {
        assert!(e.contains(n), "'{n}' not in: {e}");
    }
    // Labels in the file that lack the part: named as the file's labels.
    let cup = mechknow::data::catalogue::instance(Category::Bowl, 0, 1).unwrap();
    let body = vec![Part::Body as u8; cup.positions.len()];
    let ply = write_ply_mesh(
        &cup.positions,
        &cup.triangles,
        Some(&body),
        PlyMeshFormat::Ascii,
    );
    let e = load_error(
        "file = \"meshes/bowl.ply\"\ncategory = \"bowl\"\n",
        &[("bowl.ply", ply)],
    );
    assert!(
        e.contains("objects[0] (meshes/bowl.ply)")
            && e.contains("part labels give no triangle the bowl's mouth"),
        "{e}"
    );
    // A scan of a category that needs a marked part, without marks.
    let e = load_error(
        "file = \"meshes/meshlab_lemon_scan.ply\"\ncategory = \"bowl\"\n",
        &[],
    );
    for n in [
        "objects[0] (meshes/meshlab_lemon_scan.ply)",
        "no mouth point",
        "no blue-255 colour marks",
    ] {
        assert!(e.contains(n), "'{n}' not in: {e}");
    }
}

#[test]
fn generate_command_stops_on_a_bad_entry_before_the_gpu_stage() {
    let mut text = BASE.to_string();
    text += "\n[catalogue]\nbottle = 0\nbowl = 0\ncup = 0\nplate = 0\nhammer = 0\nfood = 0\n";
    text += "\n[scenes_per_pair]\ntrain = 1\nval = 0\ntest = 0\n";
    for k in 0..6 {
        text += &entry(k, "train");
    }
    text += "\n[[objects]]\nfile = \"meshes/gone.stl\"\ncategory = \"food\"\nsplit = \"train\"\n";
    let (dir, path) = workspace(&text);
    let out = dir.path().join("data");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_mechknow"))
        .args(["generate", "--config"])
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "{stderr}");
    assert!(
        stderr.contains("objects[6] (meshes/gone.stl): cannot read"),
        "{stderr}"
    );
    // The entries before it were loaded (the scan's warning); no instance was
    // prepared and nothing written.
    assert!(
        stderr.contains("warning: objects[4] (meshes/pcl_bottle.pcd): skipped 2 of 582 points"),
        "{stderr}"
    );
    assert!(!stderr.contains("instances:"), "{stderr}");
    let written = std::fs::read_dir(&out).map_or(0, |d| d.count());
    assert_eq!(written, 0, "{stderr}");
}
