//! Mutation fuzzing of every reader of user files: PLY (cloud and mesh), PCD, OBJ,
//! STL, OFF, safetensors checkpoints and the TOML configs (data, training).
//!
//! Each reader gets `MECHKNOW_FUZZ_CASES` (default 10,000) inputs made by stacking
//! one to four mutations (bit flips, interesting bytes, deleted, repeated or inserted
//! runs, truncation, splices, and header numbers replaced by huge, negative or
//! non-finite ones) on a seed corpus: valid files written by this project's writers,
//! the fixtures in `tests/data/`, and every file in `tests/data/fuzz/<reader>/`
//! (the crashes found so far, replayed first). A reader may accept or reject an
//! input; it must not panic. A panicking input is saved into
//! `tests/data/fuzz/<reader>/` so that it stays in the corpus, and the test fails.
//! The mutation stream is a pure function of `MECHKNOW_FUZZ_SEED` (default 0).

use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use mechknow::data::config::GenerateConfig;
use mechknow::io::{cloud, obj, off, pcd, ply, ply_mesh, stl};
use mechknow::nn::Parameters;
use mechknow::train::{Checkpoint, TrainConfig};

const TINY: &str = include_str!("../../assets/configs/tiny.toml");
const LITE_SHIPPED: &str = include_str!("../../assets/configs/lite-shipped.toml");
const DATA_SMALL: &str = include_str!("../../assets/configs/data-small.toml");
const DATA_VARIED: &str = include_str!("../../assets/configs/data-varied.toml");

/// SplitMix64: the stream of mutation choices.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

const BYTES: [u8; 12] = [
    0, 0xff, 0x7f, 0x80, b'0', b'9', b'-', b' ', b'\n', b'.', b'e', b'#',
];
const NUMBERS: [&str; 12] = [
    "0",
    "-1",
    "1",
    "4294967295",
    "4294967296",
    "99999999999",
    "18446744073709551615",
    "1e38",
    "-1e38",
    "nan",
    "inf",
    "0.000001",
];

/// Spans of ASCII digits (with sign and dot) in the first 4 KiB: header counts.
fn number_spans(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut start = None;
    for (i, &b) in bytes.iter().take(4096).enumerate() {
        let digit = b.is_ascii_digit() || b == b'.' || b == b'-';
        match (digit, start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                spans.push((s, i));
                start = None;
            }
            _ => {}
        }
    }
    spans
}

fn mutate(seed: &[u8], corpus: &[Vec<u8>], rng: &mut Rng) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..1 + rng.below(4) {
        let n = v.len();
        match rng.below(9) {
            0 if n > 0 => {
                let i = rng.below(n);
                v[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                v[i] = BYTES[rng.below(BYTES.len())];
            }
            2 if n > 0 => {
                let i = rng.below(n);
                let len = (1 + rng.below(32)).min(n - i);
                v.drain(i..i + len);
            }
            3 if n > 0 => {
                let i = rng.below(n);
                let len = (1 + rng.below(64)).min(n - i);
                let run = v[i..i + len].to_vec();
                let at = rng.below(n + 1);
                v.splice(at..at, run);
            }
            4 => {
                let at = rng.below(n + 1);
                let run: Vec<u8> = (0..1 + rng.below(16)).map(|_| rng.next() as u8).collect();
                v.splice(at..at, run);
            }
            5 => v.truncate(rng.below(n + 1)),
            6 => {
                let spans = number_spans(&v);
                if !spans.is_empty() {
                    let (s, e) = spans[rng.below(spans.len())];
                    let number = NUMBERS[rng.below(NUMBERS.len())].as_bytes().to_vec();
                    v.splice(s..e, number);
                }
            }
            7 => {
                let other = &corpus[rng.below(corpus.len())];
                let cut = rng.below(n + 1);
                let from = rng.below(other.len() + 1);
                v.truncate(cut);
                v.extend_from_slice(&other[from..]);
            }
            _ if n >= 4 => {
                // A little-endian u32 or u64 field set to an extreme: binary counts.
                let i = rng.below(n - 3);
                let value: u32 = [0, 1, u32::MAX, 0x7fff_ffff, 0x8000_0000][rng.below(5)];
                v[i..i + 4].copy_from_slice(&value.to_le_bytes());
            }
            _ => {}
        }
    }
    v
}

fn fuzz_dir(reader: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/fuzz")
        .join(reader)
}

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data")
            .join(name),
    )
    .unwrap()
}

/// The saved corpus of a reader: files in `tests/data/fuzz/<reader>/`, sorted.
fn saved(reader: &str) -> Vec<(String, Vec<u8>)> {
    let Ok(entries) = std::fs::read_dir(fuzz_dir(reader)) else {
        return Vec::new();
    };
    let mut files: Vec<(String, Vec<u8>)> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_file())
        .map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            (name, std::fs::read(e.path()).unwrap())
        })
        .collect();
    files.sort();
    files
}

fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

thread_local! {
    static QUIET: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Fuzzing threads panic on purpose: silence their messages only, since tests of one
/// binary share the process-wide hook.
fn quiet_panics_on_this_thread() {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let default = panic::take_hook();
        panic::set_hook(Box::new(move |info| {
            if !QUIET.with(|q| q.get()) {
                default(info);
            }
        }));
    });
    QUIET.with(|q| q.set(true));
}

struct Tally {
    inputs: usize,
    accepted: usize,
    panics: Vec<String>,
    first_message: String,
}

/// Runs `read` over the saved corpus, the seeds and their mutations; panicking
/// inputs are saved under `tests/data/fuzz/<reader>/`.
fn fuzz(reader: &str, seeds: Vec<Vec<u8>>, read: impl Fn(&[u8]) -> bool) -> Tally {
    let cases: usize = std::env::var("MECHKNOW_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000);
    let seed: u64 = std::env::var("MECHKNOW_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let saved = saved(reader);
    let mut corpus: Vec<Vec<u8>> = saved.iter().map(|(_, b)| b.clone()).collect();
    corpus.extend(seeds);
    assert!(!corpus.is_empty(), "{reader}: no seed input");
    let mut tally = Tally {
        inputs: 0,
        accepted: 0,
        panics: Vec::new(),
        first_message: String::new(),
    };
    let mut rng = Rng(seed ^ fnv(reader.as_bytes()));
    let run = |input: &[u8], tally: &mut Tally| {
        tally.inputs += 1;
        match panic::catch_unwind(AssertUnwindSafe(|| read(input))) {
            Ok(ok) => tally.accepted += ok as usize,
            Err(payload) => {
                let message = payload
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                if tally.first_message.is_empty() {
                    tally.first_message = message;
                }
                let dir = fuzz_dir(reader);
                std::fs::create_dir_all(&dir).unwrap();
                let path = dir.join(format!("crash-{:016x}", fnv(input)));
                std::fs::write(&path, input).unwrap();
                tally.panics.push(path.display().to_string());
            }
        }
    };
    quiet_panics_on_this_thread();
    for input in &corpus.clone() {
        run(input, &mut tally);
    }
    for _ in 0..cases {
        let base = &corpus[rng.below(corpus.len())];
        let input = mutate(base, &corpus, &mut rng);
        run(&input, &mut tally);
    }
    QUIET.with(|q| q.set(false));
    println!(
        "fuzz {reader}: {} inputs, {} accepted, {} rejected with an error, {} panics",
        tally.inputs,
        tally.accepted,
        tally.inputs - tally.accepted - tally.panics.len(),
        tally.panics.len()
    );
    tally
}

fn check(reader: &str, seeds: Vec<Vec<u8>>, read: impl Fn(&[u8]) -> bool) {
    let tally = fuzz(reader, seeds, read);
    let mut saved = tally.panics.clone();
    saved.sort();
    saved.dedup();
    assert!(
        tally.panics.is_empty(),
        "{reader}: {} inputs panicked (first: {}); {} saved, e.g. {:?}",
        tally.panics.len(),
        tally.first_message,
        saved.len(),
        &saved[..saved.len().min(3)]
    );
    // The seeds parse: a reader that rejects everything would make the run vacuous.
    assert!(tally.accepted > 0, "{reader}: no input was accepted");
}

fn sample_cloud() -> cloud::PointCloud {
    let xyz: Vec<[f32; 3]> = (0..40)
        .map(|i| {
            let t = i as f32 * 0.3;
            [t.cos() * 0.05, t.sin() * 0.05, i as f32 * 0.002]
        })
        .collect();
    let label = Some((0..40).map(|i| (i % 3) as i64).collect());
    let rgb = Some((0..40).map(|i| [i as u8 * 6, 255, 0]).collect());
    cloud::PointCloud {
        xyz,
        rgb,
        label,
        label_name: Some("label".into()),
        ..Default::default()
    }
}

fn box_mesh() -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let p: Vec<[f32; 3]> = (0..8)
        .map(|i| {
            [
                (i & 1) as f32 * 0.1,
                ((i >> 1) & 1) as f32 * 0.1,
                ((i >> 2) & 1) as f32 * 0.1,
            ]
        })
        .collect();
    let t = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    (p, t)
}

#[test]
fn ply_cloud_reader_never_panics() {
    let c = sample_cloud();
    let prop = |name: &str, ty| ply::Property {
        name: name.into(),
        ty,
    };
    let table = ply::PointCloud {
        properties: vec![
            prop("x", ply::PropertyType::F32),
            prop("y", ply::PropertyType::F32),
            prop("z", ply::PropertyType::F32),
            prop("label", ply::PropertyType::U8),
        ],
        columns: vec![
            c.xyz.iter().map(|p| p[0] as f64).collect(),
            c.xyz.iter().map(|p| p[1] as f64).collect(),
            c.xyz.iter().map(|p| p[2] as f64).collect(),
            c.label
                .as_ref()
                .unwrap()
                .iter()
                .map(|&l| l as f64)
                .collect(),
        ],
        comments: vec!["written by mechknow".into()],
    };
    let mut seeds = vec![
        fixture("meshlab_lemon_scan.ply"),
        fixture("open3d_hammer.ply"),
    ];
    for format in [
        ply::Format::Ascii,
        ply::Format::BinaryLittleEndian,
        ply::Format::BinaryBigEndian,
    ] {
        let mut bytes = Vec::new();
        ply::write_ply(&table, format, &mut bytes).unwrap();
        seeds.push(bytes);
    }
    check("ply", seeds, |b| ply::read_ply(b).is_ok());
}

#[test]
fn ply_mesh_reader_never_panics() {
    let (p, t) = box_mesh();
    let labels: Vec<u8> = (0..8).collect();
    let mut seeds = vec![fixture("meshlab_plate.ply"), fixture("open3d_hammer.ply")];
    for format in [
        ply_mesh::PlyMeshFormat::Ascii,
        ply_mesh::PlyMeshFormat::BinaryLittleEndian,
    ] {
        seeds.push(ply_mesh::write_ply_mesh(&p, &t, Some(&labels), format));
    }
    check("ply_mesh", seeds, |b| ply_mesh::read_ply_mesh(b).is_ok());
}

#[test]
fn pcd_reader_never_panics() {
    let c = sample_cloud();
    let mut seeds = vec![fixture("pcl_bottle.pcd")];
    for data in [
        pcd::PcdData::Ascii,
        pcd::PcdData::Binary,
        pcd::PcdData::BinaryCompressed,
    ] {
        let mut bytes = Vec::new();
        pcd::write_pcd(&c, data, &mut bytes).unwrap();
        seeds.push(bytes);
    }
    check("pcd", seeds, |b| pcd::read_pcd(b).is_ok());
}

#[test]
fn obj_reader_never_panics() {
    let (p, t) = box_mesh();
    let seeds = vec![
        obj::write_obj(&p, &t),
        fixture("blender_cup.obj"),
        fixture("defects_potato.obj"),
    ];
    check("obj", seeds, |b| obj::read_obj(b).is_ok());
}

#[test]
fn stl_reader_never_panics() {
    let (p, t) = box_mesh();
    let seeds = vec![stl::write_stl_ascii(&p, &t), stl::write_stl_binary(&p, &t)];
    check("stl", seeds, |b| stl::read_stl(b).is_ok());
}

#[test]
fn off_reader_never_panics() {
    let (p, t) = box_mesh();
    let seeds = vec![off::write_off(&p, &t), fixture("modelnet_bowl.off")];
    check("off", seeds, |b| off::read_off(b).is_ok());
}

#[test]
fn checkpoint_reader_never_panics() {
    let config = TrainConfig::from_toml_str(TINY, "tiny.toml", &[]).unwrap();
    let params = Parameters::init(&config.model, 0);
    let adam: Vec<Vec<f32>> = params
        .tensors
        .iter()
        .map(|t| vec![0.0; t.data.len()])
        .collect();
    let checkpoint = Checkpoint {
        config,
        params,
        adam_m: adam.clone(),
        adam_v: adam,
        epoch: 1,
        step: 3,
        samples_seen: 12,
        val_loss: Some(0.5),
        best_val_loss: Some(0.5),
        best_val_accuracy: Some(0.25),
        dataset: Some("0123456789abcdef".into()),
        parent: None,
        vocabulary: None,
    };
    let seeds = vec![checkpoint.to_bytes().unwrap()];
    check("checkpoint", seeds, |b| {
        Checkpoint::from_bytes(b, "fuzzed.safetensors").is_ok()
    });
}

#[test]
fn config_readers_never_panic() {
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    check("train_toml", vec![TINY.into(), LITE_SHIPPED.into()], |b| {
        TrainConfig::from_toml_str(&text(b), "fuzzed.toml", &[]).is_ok()
    });
    check(
        "data_toml",
        vec![DATA_SMALL.into(), DATA_VARIED.into()],
        |b| GenerateConfig::from_toml(&text(b), "fuzzed.toml").is_ok(),
    );
}

/// The harness itself can fail: a reader that panics on some inputs is caught, and
/// the input is saved (to a scratch reader name, removed afterwards).
#[test]
fn a_panicking_reader_is_caught_and_its_input_saved() {
    let reader = "selftest-scratch";
    let _ = std::fs::remove_dir_all(fuzz_dir(reader));
    let tally = fuzz(reader, vec![b"ply\nformat ascii 1.0\n".to_vec()], |b| {
        assert!(b.len() != 7, "seven bytes");
        b.len() % 2 == 0
    });
    let saved = saved(reader);
    let _ = std::fs::remove_dir_all(fuzz_dir(reader));
    assert!(!tally.panics.is_empty(), "no mutated input had 7 bytes");
    assert!(saved.iter().all(|(_, b)| b.len() == 7));
    assert_eq!(saved.len(), {
        let mut unique = tally.panics.clone();
        unique.sort();
        unique.dedup();
        unique.len()
    });
}
