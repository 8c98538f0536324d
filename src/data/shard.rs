//! Safetensors shards of labelled scenes.
//!
//! Tensors per shard: `points` [S, N, 4] f32 (x, y, z, activated), `labels` [S, N] u8
//! (function class ids), `states` [S, 3, 7] f32, `offsets` [S, 3, 7] f32, `function`
//! `[S]` u8, `objects` `[S, 2]` u8 (category ids of the activated and associated object,
//! 255 for none), `pair_type` `[S]` u8 (index in `pairs::ALL_PAIR_TYPES`). Optional (written
//! by the generator, absent in older shards), where each object came from, enough to
//! rebuild its mesh and pose ([`ObjectSource`]): `source_instance` [S, 2, 3] u32
//! (category id, 0 catalogue / 1 `[[objects]]` file, index), `source_view` [S, 2] u32,
//! `source_placement` [S, 2, 5] f32 (scale, yaw in radians, translation x, y, z); an
//! object without a record (none, or not identifiable) is `u32::MAX` in all three u32
//! fields and zeros in the placement. Metadata (all
//! strings): `schema_version`, `split`, `shard_index`, `first_scene` (index of the
//! shard's first scene in its split), `config` (the generation config as JSON) and
//! `instances` (JSON list of `first+second` instance names, one per scene).
//!
//! Files are named `{split}-{shard_index:05}.safetensors`; `load_split` reads all of a
//! split in shard order.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use safetensors::{tensor::TensorView, Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use super::pairs::PairType;
use super::scene::Scene;
use super::states::Placement;
use super::{Category, Function};
use crate::vocab::Vocabulary;
use crate::{Error, Result};

/// Version of the tensor layout and metadata keys above.
pub const SCHEMA_VERSION: &str = "1";

/// States per scene and values per state.
pub const STATES: usize = 3;
pub const POSE_LEN: usize = 7;

/// Dataset splits (by instance).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    pub fn id(self) -> u64 {
        match self {
            Split::Train => 0,
            Split::Val => 1,
            Split::Test => 2,
        }
    }
}

impl std::str::FromStr for Split {
    type Err = Error;
    fn from_str(s: &str) -> Result<Split> {
        Split::ALL
            .into_iter()
            .find(|x| x.name() == s.trim())
            .ok_or_else(|| {
                Error::Invalid(format!("unknown split '{s}' (expected train, val or test)"))
            })
    }
}

/// All scenes of one split, in memory, flat row-major arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneSet {
    /// Points per scene (N).
    pub num_points: usize,
    /// [S, N, 4]
    pub points: Vec<f32>,
    /// [S, N]
    pub labels: Vec<u8>,
    /// [S, 3, 7] original state poses.
    pub states: Vec<f32>,
    /// [S, 3, 7] state poses with positions relative to their anchor part centroid.
    pub offsets: Vec<f32>,
    /// `[S]` scene function class id.
    pub function: Vec<u8>,
    /// `[S]` "first+second" instance names (second empty for single objects).
    pub instances: Vec<String>,
}

impl SceneSet {
    pub fn len(&self) -> usize {
        self.function.len()
    }
    pub fn is_empty(&self) -> bool {
        self.function.is_empty()
    }

    /// Every scene turned by `degrees` about the vertical axis through its point
    /// centroid, states and offsets with it (`scene::rotate_about_vertical`).
    pub fn rotated(&self, degrees: f32) -> SceneSet {
        let mut out = self.clone();
        let n = self.num_points;
        for s in 0..self.len() {
            let points: &mut [[f32; 4]] =
                bytemuck::cast_slice_mut(&mut out.points[s * n * 4..(s + 1) * n * 4]);
            let mut sum = [0f64; 2];
            for p in points.iter() {
                sum[0] += f64::from(p[0]);
                sum[1] += f64::from(p[1]);
            }
            let centre = sum.map(|v| (v / n.max(1) as f64) as f32);
            let states: &mut [[f32; 7]] =
                bytemuck::cast_slice_mut(&mut out.states[s * 21..(s + 1) * 21]);
            let offsets: &mut [[f32; 7]] =
                bytemuck::cast_slice_mut(&mut out.offsets[s * 21..(s + 1) * 21]);
            super::scene::rotate_about_vertical(
                points,
                states,
                offsets,
                centre,
                degrees.to_radians(),
                self.function[s] == Function::Grasp.class_id(),
            );
        }
        out
    }
}

/// Where one object of a scene came from: enough to rebuild its mesh and its pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObjectSource {
    pub category: Category,
    pub kind: SourceKind,
    /// Catalogue index within the category, or the `[[objects]]` entry index.
    pub index: u32,
    /// Which of the instance's partial views the scene used.
    pub view: u32,
    pub placement: Placement,
}

/// Whether an object is a procedural catalogue instance or a mesh/scan file entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    Catalogue,
    File,
}

/// The recorded sources of one scene: activated, associated (`None`: no such object
/// or no record).
pub type SceneSources = [Option<ObjectSource>; 2];

/// Per-scene tensors of a shard that `SceneSet` does not hold.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneExtras {
    /// `[S]` category ids of the activated and associated object (255: none).
    pub objects: Vec<[u8; 2]>,
    /// `[S]` pair type ids.
    pub pair_types: Vec<u8>,
    /// `[S]` where the objects came from; `None` for shards written before the
    /// generator recorded it (every shard of a split must have it for `Some`).
    pub sources: Option<Vec<SceneSources>>,
}

/// Metadata of one shard.
#[derive(Clone, Debug, PartialEq)]
pub struct ShardInfo {
    pub split: Split,
    pub shard_index: usize,
    pub first_scene: usize,
    /// The generation config as JSON text (compared verbatim across shards).
    pub config_json: String,
}

/// One decoded and validated shard.
#[derive(Clone, Debug, PartialEq)]
pub struct Shard {
    pub info: ShardInfo,
    pub scenes: SceneSet,
    pub extras: SceneExtras,
}

/// `{split}-{index:05}.safetensors`.
pub fn shard_file_name(split: Split, shard_index: usize) -> String {
    format!("{}-{shard_index:05}.safetensors", split.name())
}

/// Atomic writes (temp file in the same directory, fsync, rename).
pub use crate::io::atomic::write_bytes as write_atomic;

fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> Result<TensorView<'_>> {
    TensorView::new(dtype, shape, data).map_err(|e| Error::Invalid(format!("shard: {e}")))
}

fn f32_bytes(values: impl Iterator<Item = f32>) -> Vec<u8> {
    values.flat_map(f32::to_le_bytes).collect()
}

/// Encodes scenes as a shard (all scenes must have the same point count), without
/// source records.
pub fn encode_shard(scenes: &[Scene], info: &ShardInfo) -> Result<Vec<u8>> {
    encode_shard_with_sources(scenes, None, info)
}

const NO_SOURCE: u32 = u32::MAX;

/// The three source tensors' bytes: instance [S, 2, 3] u32, view [S, 2] u32,
/// placement [S, 2, 5] f32.
fn source_bytes(sources: &[SceneSources]) -> [Vec<u8>; 3] {
    let mut instance = Vec::with_capacity(sources.len() * 24);
    let mut view = Vec::with_capacity(sources.len() * 8);
    let mut placement = Vec::with_capacity(sources.len() * 40);
    for o in sources.iter().flatten() {
        let (ids, v, p) = match o {
            Some(o) => (
                [
                    u32::from(o.category.id()),
                    match o.kind {
                        SourceKind::Catalogue => 0,
                        SourceKind::File => 1,
                    },
                    o.index,
                ],
                o.view,
                [
                    o.placement.scale,
                    o.placement.yaw,
                    o.placement.translation[0],
                    o.placement.translation[1],
                    o.placement.translation[2],
                ],
            ),
            None => ([NO_SOURCE; 3], NO_SOURCE, [0.0; 5]),
        };
        instance.extend(ids.iter().flat_map(|x| x.to_le_bytes()));
        view.extend(v.to_le_bytes());
        placement.extend(p.iter().flat_map(|x| x.to_le_bytes()));
    }
    [instance, view, placement]
}

/// [`encode_shard`] with a source record per scene (`sources.len()` must be the
/// scene count).
pub fn encode_shard_with_sources(
    scenes: &[Scene],
    sources: Option<&[SceneSources]>,
    info: &ShardInfo,
) -> Result<Vec<u8>> {
    let s = scenes.len();
    if let Some(src) = sources {
        if src.len() != s {
            return Err(Error::Invalid(format!(
                "{} source records for {s} scenes",
                src.len()
            )));
        }
    }
    let n = scenes.first().map_or(0, |x| x.points.len());
    if let Some((i, bad)) = scenes
        .iter()
        .enumerate()
        .find(|(_, x)| x.points.len() != n || x.labels.len() != n)
    {
        return Err(Error::Invalid(format!(
            "scene {i} has {} points and {} labels, the shard's first has {n}",
            bad.points.len(),
            bad.labels.len()
        )));
    }
    let points = f32_bytes(
        scenes
            .iter()
            .flat_map(|x| x.points.iter().flatten().copied()),
    );
    let labels: Vec<u8> = scenes
        .iter()
        .flat_map(|x| x.labels.iter().copied())
        .collect();
    let states = f32_bytes(
        scenes
            .iter()
            .flat_map(|x| x.states.iter().flatten().copied()),
    );
    let offsets = f32_bytes(
        scenes
            .iter()
            .flat_map(|x| x.offsets.iter().flatten().copied()),
    );
    let function: Vec<u8> = scenes.iter().map(|x| x.pair_type.class_id()).collect();
    let objects: Vec<u8> = scenes.iter().flat_map(|x| x.objects).collect();
    let pair_type: Vec<u8> = scenes.iter().map(|x| x.pair_type.id()).collect();
    let instances: Vec<&str> = scenes.iter().map(|x| x.instances.as_str()).collect();

    let mut tensors: Vec<TensorBytes> = vec![
        ("points", Dtype::F32, vec![s, n, 4], &points),
        ("labels", Dtype::U8, vec![s, n], &labels),
        ("states", Dtype::F32, vec![s, STATES, POSE_LEN], &states),
        ("offsets", Dtype::F32, vec![s, STATES, POSE_LEN], &offsets),
        ("function", Dtype::U8, vec![s], &function),
        ("objects", Dtype::U8, vec![s, 2], &objects),
        ("pair_type", Dtype::U8, vec![s], &pair_type),
    ];
    let source = sources.map(source_bytes);
    if let Some([instance, view, placement]) = &source {
        tensors.push(("source_instance", Dtype::U32, vec![s, 2, 3], instance));
        tensors.push(("source_view", Dtype::U32, vec![s, 2], view));
        tensors.push(("source_placement", Dtype::F32, vec![s, 2, 5], placement));
    }
    assemble(&tensors, info, &instances)
}

/// One tensor of a shard being written: name, dtype, shape, bytes.
type TensorBytes<'a> = (&'a str, Dtype, Vec<usize>, &'a [u8]);

/// The shard file: canonical header (metadata from `info` and `instances`), then
/// the tensors' bytes in order.
fn assemble(tensors: &[TensorBytes], info: &ShardInfo, instances: &[&str]) -> Result<Vec<u8>> {
    let json = |e: serde_json::Error| Error::Invalid(format!("shard metadata: {e}"));
    let metadata = BTreeMap::from([
        ("schema_version", SCHEMA_VERSION.to_string()),
        ("split", info.split.name().to_string()),
        ("shard_index", info.shard_index.to_string()),
        ("first_scene", info.first_scene.to_string()),
        ("config", info.config_json.clone()),
        ("instances", serde_json::to_string(instances).map_err(json)?),
    ]);
    // The header is written here rather than by `safetensors::serialize`, whose
    // metadata is a HashMap with random order: shards must be identical bit for bit
    // for a seed. serde_json maps are sorted, so the header is canonical.
    let mut header = serde_json::Map::new();
    header.insert(
        "__metadata__".into(),
        serde_json::to_value(&metadata).map_err(json)?,
    );
    let mut offset = 0usize;
    for (name, dtype, shape, data) in tensors {
        // Checks that the byte count matches the shape.
        view(*dtype, shape.clone(), data)?;
        header.insert(
            name.to_string(),
            serde_json::json!({
                "dtype": format!("{dtype:?}"),
                "shape": shape,
                "data_offsets": [offset, offset + data.len()],
            }),
        );
        offset += data.len();
    }
    let mut header = serde_json::to_vec(&serde_json::Value::Object(header)).map_err(json)?;
    // Pad with spaces to 8-byte alignment, as the safetensors writer does.
    header.resize(header.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + header.len() + offset);
    out.extend((header.len() as u64).to_le_bytes());
    out.extend(header);
    for (_, _, _, data) in tensors {
        out.extend_from_slice(data);
    }
    Ok(out)
}

/// Encodes a split held as flat arrays (hand-labelled or converted scenes, e.g. a
/// new task's few examples) as one shard without source records. `extras` gives
/// the objects and pair types per scene ([`NO_PAIR_TYPE`] for scenes of classes the
/// vocabulary adds).
pub fn encode_scene_set(set: &SceneSet, extras: &SceneExtras, info: &ShardInfo) -> Result<Vec<u8>> {
    let (s, n) = (set.len(), set.num_points);
    let sizes = [
        ("points", set.points.len(), s * n * 4),
        ("labels", set.labels.len(), s * n),
        ("states", set.states.len(), s * STATES * POSE_LEN),
        ("offsets", set.offsets.len(), s * STATES * POSE_LEN),
        ("instances", set.instances.len(), s),
        ("objects", extras.objects.len(), s),
        ("pair_types", extras.pair_types.len(), s),
    ];
    if let Some((name, have, want)) = sizes.iter().find(|(_, have, want)| have != want) {
        return Err(Error::Invalid(format!(
            "scene set: '{name}' has {have} values, {s} scenes of {n} points need {want}"
        )));
    }
    let points = f32_bytes(set.points.iter().copied());
    let states = f32_bytes(set.states.iter().copied());
    let offsets = f32_bytes(set.offsets.iter().copied());
    let objects: Vec<u8> = extras.objects.iter().flatten().copied().collect();
    let tensors: Vec<TensorBytes> = vec![
        ("points", Dtype::F32, vec![s, n, 4], &points),
        ("labels", Dtype::U8, vec![s, n], &set.labels),
        ("states", Dtype::F32, vec![s, STATES, POSE_LEN], &states),
        ("offsets", Dtype::F32, vec![s, STATES, POSE_LEN], &offsets),
        ("function", Dtype::U8, vec![s], &set.function),
        ("objects", Dtype::U8, vec![s, 2], &objects),
        ("pair_type", Dtype::U8, vec![s], &extras.pair_types),
    ];
    let instances: Vec<&str> = set.instances.iter().map(String::as_str).collect();
    assemble(&tensors, info, &instances)
}

/// Writes a dataset directory from flat splits: one shard per split and a
/// `dataset.json` listing them (checksums included) with `vocabulary`. Every shard
/// is decoded back first, so the result loads with [`load_split`]. `config_json`
/// goes into every shard's metadata (e.g. where the scenes came from).
pub fn write_dataset(
    dir: &Path,
    splits: &[(Split, &SceneSet, &SceneExtras)],
    vocabulary: &Vocabulary,
    config_json: &str,
) -> Result<()> {
    vocabulary.validate()?;
    std::fs::create_dir_all(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut listing = serde_json::Map::new();
    for (split, set, extras) in splits {
        let info = ShardInfo {
            split: *split,
            shard_index: 0,
            first_scene: 0,
            config_json: config_json.to_string(),
        };
        let bytes = encode_scene_set(set, extras, &info)?;
        let file = shard_file_name(*split, 0);
        decode_shard_with(&bytes, &file, Some(*split), vocabulary)?;
        write_atomic(&dir.join(&file), &bytes)?;
        listing.insert(
            split.name().to_string(),
            serde_json::json!({
                "scenes": set.len(),
                "shards": [ShardEntry { file, scenes: set.len(), sha256: sha256_hex(&bytes) }],
            }),
        );
    }
    let manifest = serde_json::json!({
        "schema_version": SCHEMA_VERSION,
        "splits": listing,
        "vocabulary": vocabulary,
    });
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| Error::Invalid(format!("manifest to JSON: {e}")))?;
    write_atomic(&dir.join(MANIFEST), format!("{text}\n").as_bytes())
}

/// Writes scenes as the shard `dir/{split}-{index}.safetensors`, atomically; returns the path.
pub fn write_shard(dir: &Path, scenes: &[Scene], info: &ShardInfo) -> Result<PathBuf> {
    write_shard_with_sources(dir, scenes, None, info)
}

/// [`write_shard`] with a source record per scene.
pub fn write_shard_with_sources(
    dir: &Path,
    scenes: &[Scene],
    sources: Option<&[SceneSources]>,
    info: &ShardInfo,
) -> Result<PathBuf> {
    let bytes = encode_shard_with_sources(scenes, sources, info)?;
    let path = dir.join(shard_file_name(info.split, info.shard_index));
    write_atomic(&path, &bytes)?;
    Ok(path)
}

fn tensor<'a>(
    st: &SafeTensors<'a>,
    name: &str,
    dtype: Dtype,
    shape: &[Option<usize>],
) -> std::result::Result<(TensorView<'a>, Vec<usize>), String> {
    let t = st
        .tensor(name)
        .map_err(|_| format!("tensor '{name}' is missing"))?;
    if t.dtype() != dtype {
        return Err(format!(
            "tensor '{name}' has dtype {:?}, expected {dtype:?}",
            t.dtype()
        ));
    }
    let ok = t.shape().len() == shape.len()
        && t.shape()
            .iter()
            .zip(shape)
            .all(|(have, want)| want.is_none_or(|w| w == *have));
    if !ok {
        let want: Vec<String> = shape
            .iter()
            .map(|d| d.map_or("*".into(), |d| d.to_string()))
            .collect();
        return Err(format!(
            "tensor '{name}' has shape {:?}, expected [{}]",
            t.shape(),
            want.join(", ")
        ));
    }
    let shape = t.shape().to_vec();
    Ok((t, shape))
}

fn f32s(data: &[u8]) -> Vec<f32> {
    data.chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// Quaternion norms within this of 1 count as unit (f32 storage, normalised in f32).
const UNIT_TOLERANCE: f32 = 1e-3;

/// `pair_type` of a scene that comes from no pair type: hand-labelled scenes of a
/// class the vocabulary adds (the pair types know the built-in functions only).
pub const NO_PAIR_TYPE: u8 = 255;

fn decode(
    bytes: &[u8],
    expected_split: Option<Split>,
    vocabulary: &Vocabulary,
) -> std::result::Result<Shard, String> {
    let classes = vocabulary.classes();
    let st = SafeTensors::deserialize(bytes).map_err(|e| format!("not a safetensors file: {e}"))?;
    let (_, header) =
        SafeTensors::read_metadata(bytes).map_err(|e| format!("not a safetensors file: {e}"))?;
    let empty = HashMap::new();
    let meta = header.metadata().as_ref().unwrap_or(&empty);
    let key = |k: &str| {
        meta.get(k)
            .ok_or_else(|| format!("metadata key '{k}' is missing"))
    };
    let version = key("schema_version")?;
    if version != SCHEMA_VERSION {
        return Err(format!(
            "schema_version is '{version}', this build reads '{SCHEMA_VERSION}'"
        ));
    }
    let split: Split = key("split")?
        .parse()
        .map_err(|e: Error| format!("metadata 'split': {e}"))?;
    if let Some(want) = expected_split {
        if split != want {
            return Err(format!(
                "metadata says split '{}', expected '{}'",
                split.name(),
                want.name()
            ));
        }
    }
    let number = |k: &str| -> std::result::Result<usize, String> {
        key(k)?
            .parse()
            .map_err(|_| format!("metadata '{k}' is not a number"))
    };
    let info = ShardInfo {
        split,
        shard_index: number("shard_index")?,
        first_scene: number("first_scene")?,
        config_json: key("config")?.clone(),
    };
    let instances: Vec<String> = serde_json::from_str(key("instances")?)
        .map_err(|e| format!("metadata 'instances' is not a JSON list of strings: {e}"))?;

    let (points, shape) = tensor(&st, "points", Dtype::F32, &[None, None, Some(4)])?;
    let (s, n) = (shape[0], shape[1]);
    if s > 0 && n == 0 {
        return Err("tensor 'points' has 0 points per scene".into());
    }
    let (labels, _) = tensor(&st, "labels", Dtype::U8, &[Some(s), Some(n)])?;
    let pose_shape = [Some(s), Some(STATES), Some(POSE_LEN)];
    let (states, _) = tensor(&st, "states", Dtype::F32, &pose_shape)?;
    let (offsets, _) = tensor(&st, "offsets", Dtype::F32, &pose_shape)?;
    let (function, _) = tensor(&st, "function", Dtype::U8, &[Some(s)])?;
    let (objects, _) = tensor(&st, "objects", Dtype::U8, &[Some(s), Some(2)])?;
    let (pair_type, _) = tensor(&st, "pair_type", Dtype::U8, &[Some(s)])?;
    if instances.len() != s {
        return Err(format!(
            "metadata 'instances' has {} names for {s} scenes",
            instances.len()
        ));
    }

    let points = f32s(points.data());
    for (i, p) in points.chunks_exact(4).enumerate() {
        let (scene, point) = (i / n.max(1), i % n.max(1));
        if !p[..3].iter().all(|v| v.is_finite()) {
            return Err(format!(
                "tensor 'points': scene {scene} point {point} is not finite: {p:?}"
            ));
        }
        if p[3] != 0.0 && p[3] != 1.0 {
            return Err(format!(
                "tensor 'points': scene {scene} point {point} has activated flag {}, expected 0 or 1",
                p[3]
            ));
        }
    }
    let labels = labels.data().to_vec();
    if let Some(i) = labels.iter().position(|&l| usize::from(l) >= classes) {
        return Err(format!(
            "tensor 'labels': scene {} point {} has class {}, expected 0..={} (the vocabulary's {classes} classes)",
            i / n.max(1),
            i % n.max(1),
            labels[i],
            classes - 1
        ));
    }
    let function = function.data().to_vec();
    let pair_types = pair_type.data().to_vec();
    let objects: Vec<[u8; 2]> = objects
        .data()
        .chunks_exact(2)
        .map(|c| [c[0], c[1]])
        .collect();
    let states = f32s(states.data());
    let offsets = f32s(offsets.data());
    for i in 0..s {
        let id = usize::from(function[i]);
        if id >= classes {
            return Err(format!(
                "tensor 'function': scene {i} has class {id}, expected 0..={} (the vocabulary's {classes} classes)",
                classes - 1
            ));
        }
        // A class of the vocabulary that is not built in: no pair type to check
        // against, only its rule (for the zero states of "no function").
        let built_in =
            Function::from_class_id(function[i]).filter(|f| vocabulary.functions[id] == f.name());
        // A class the pair types add (`pairs::AddedClass`) has a pair type of that
        // class; a hand-labelled scene of any other added class has none.
        let added_pair = PairType::from_id(pair_types[i])
            .filter(|p| p.class.is_some() && usize::from(p.class_id()) == id);
        let f = match built_in {
            Some(f) => f,
            None if added_pair.is_some_and(|p| p.class_name() == vocabulary.functions[id]) => {
                vocabulary.rule(id).unwrap_or(Function::NoFunction)
            }
            None => {
                if pair_types[i] != NO_PAIR_TYPE {
                    return Err(format!(
                        "tensor 'pair_type': scene {i} is of class '{}', which is not built in, so its pair type must be one of that class or {NO_PAIR_TYPE} (none), got {}",
                        vocabulary.functions[id], pair_types[i]
                    ));
                }
                if let Some(&c) = objects[i]
                    .iter()
                    .find(|&&c| c != 255 && usize::from(c) >= vocabulary.categories.len())
                {
                    return Err(format!(
                        "tensor 'objects': scene {i} has category {c}, the vocabulary has {}",
                        vocabulary.categories.len()
                    ));
                }
                vocabulary.rule(id).unwrap_or(Function::NoFunction)
            }
        };
        if built_in.is_some() || pair_types[i] != NO_PAIR_TYPE {
            let pair = PairType::from_id(pair_types[i]).ok_or_else(|| {
                format!(
                    "tensor 'pair_type': scene {i} has id {}, expected 0..{}",
                    pair_types[i],
                    super::pairs::NUM_PAIR_TYPES
                )
            })?;
            if pair.class_id() != function[i] {
                return Err(format!(
                    "scene {i}: tensor 'function' says {} but pair type {} is {}",
                    vocabulary.name(id),
                    pair.name(),
                    pair.class_name()
                ));
            }
            let want = [pair.activated.id(), pair.associated.map_or(255, |c| c.id())];
            if objects[i] != want {
                return Err(format!(
                    "tensor 'objects': scene {i} has {:?}, pair type {} needs {want:?}",
                    objects[i],
                    pair.name()
                ));
            }
        }
        for k in 0..STATES {
            let at = (i * STATES + k) * POSE_LEN;
            let (st7, off7) = (&states[at..at + POSE_LEN], &offsets[at..at + POSE_LEN]);
            for (name, pose) in [("states", st7), ("offsets", off7)] {
                if !pose.iter().all(|v| v.is_finite()) {
                    return Err(format!(
                        "tensor '{name}': scene {i} state {k} is not finite: {pose:?}"
                    ));
                }
                if f == Function::NoFunction {
                    if pose.iter().any(|v| *v != 0.0) {
                        return Err(format!(
                            "tensor '{name}': scene {i} is no function but state {k} is not zero: {pose:?}"
                        ));
                    }
                    continue;
                }
                let norm = pose[3..].iter().map(|v| v * v).sum::<f32>().sqrt();
                if (norm - 1.0).abs() > UNIT_TOLERANCE || pose[6] < 0.0 {
                    return Err(format!(
                        "tensor '{name}': scene {i} state {k} quaternion {:?} is not unit with w >= 0",
                        &pose[3..]
                    ));
                }
            }
            if st7[3..] != off7[3..] {
                return Err(format!(
                    "scene {i} state {k}: 'states' and 'offsets' quaternions differ"
                ));
            }
        }
    }
    let sources = decode_sources(&st, s, &objects)?;
    Ok(Shard {
        info,
        scenes: SceneSet {
            num_points: n,
            points,
            labels,
            states,
            offsets,
            function,
            instances,
        },
        extras: SceneExtras {
            objects,
            pair_types,
            sources,
        },
    })
}

fn u32s(data: &[u8]) -> Vec<u32> {
    data.chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

/// The optional source tensors: all three or none; each record must agree with the
/// scene's `objects` categories.
fn decode_sources(
    st: &SafeTensors<'_>,
    s: usize,
    objects: &[[u8; 2]],
) -> std::result::Result<Option<Vec<SceneSources>>, String> {
    let names = ["source_instance", "source_view", "source_placement"];
    let present: Vec<bool> = names.iter().map(|n| st.tensor(n).is_ok()).collect();
    if present.iter().all(|p| !p) {
        return Ok(None);
    }
    if let Some(i) = present.iter().position(|p| !p) {
        return Err(format!(
            "tensor '{}' is missing (the source tensors come together)",
            names[i]
        ));
    }
    let (instance, _) = tensor(st, names[0], Dtype::U32, &[Some(s), Some(2), Some(3)])?;
    let (view, _) = tensor(st, names[1], Dtype::U32, &[Some(s), Some(2)])?;
    let (placement, _) = tensor(st, names[2], Dtype::F32, &[Some(s), Some(2), Some(5)])?;
    let (instance, view, placement) = (
        u32s(instance.data()),
        u32s(view.data()),
        f32s(placement.data()),
    );
    let mut out = Vec::with_capacity(s);
    for (i, scene_objects) in objects.iter().enumerate().take(s) {
        let mut record: SceneSources = [None, None];
        for (k, slot) in record.iter_mut().enumerate() {
            let at = i * 2 + k;
            let ids = &instance[at * 3..at * 3 + 3];
            if ids[0] == NO_SOURCE {
                continue;
            }
            let bad =
                |what: String| format!("tensor 'source_instance': scene {i} object {k}: {what}");
            let category = u8::try_from(ids[0])
                .ok()
                .and_then(Category::from_id)
                .ok_or_else(|| bad(format!("category id {}", ids[0])))?;
            if category.id() != scene_objects[k] {
                return Err(bad(format!(
                    "category {category} but tensor 'objects' says {}",
                    scene_objects[k]
                )));
            }
            let kind = match ids[1] {
                0 => SourceKind::Catalogue,
                1 => SourceKind::File,
                other => return Err(bad(format!("source kind {other}, expected 0 or 1"))),
            };
            let p = &placement[at * 5..at * 5 + 5];
            if !p.iter().all(|v| v.is_finite()) || p[0] <= 0.0 {
                return Err(format!(
                    "tensor 'source_placement': scene {i} object {k} is not a placement: {p:?}"
                ));
            }
            *slot = Some(ObjectSource {
                category,
                kind,
                index: ids[2],
                view: view[at],
                placement: Placement {
                    scale: p[0],
                    yaw: p[1],
                    translation: [p[2], p[3], p[4]],
                },
            });
        }
        out.push(record);
    }
    Ok(Some(out))
}

/// Decodes and validates shard bytes; `origin` names the file in errors.
pub fn decode_shard(bytes: &[u8], origin: &str, split: Option<Split>) -> Result<Shard> {
    decode_shard_with(bytes, origin, split, &Vocabulary::default())
}

/// [`decode_shard`] for a dataset of `vocabulary` (labels and functions up to its
/// class count, hand-labelled scenes of added classes).
pub fn decode_shard_with(
    bytes: &[u8],
    origin: &str,
    split: Option<Split>,
    vocabulary: &Vocabulary,
) -> Result<Shard> {
    decode(bytes, split, vocabulary).map_err(|e| Error::dataset(origin, e.to_string()))
}

/// [`decode_shard_with`] of `bytes`, read from the shard file `path` of `split`.
/// Takes the bytes so that they are freed once decoded: a split's files are read
/// one by one, and only one file's bytes need to be held at a time.
pub(crate) fn decode_shard_file(
    bytes: Vec<u8>,
    path: &Path,
    split: Split,
    vocabulary: &Vocabulary,
) -> Result<Shard> {
    decode_shard_with(&bytes, &path.display().to_string(), Some(split), vocabulary)
}

/// Reads and validates one shard file.
pub fn read_shard(path: &Path, split: Option<Split>) -> Result<Shard> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_shard(&bytes, &path.display().to_string(), split)
}

/// The generation config (JSON text) a shard file's metadata records, read from its
/// header alone; `None` when the file is not a readable shard.
pub fn read_shard_config(path: &Path) -> Option<String> {
    use std::io::Read;
    let mut file = std::fs::File::open(path).ok()?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).ok()?;
    let len = u64::from_le_bytes(len);
    // safetensors' own header limit: a larger value is not a shard.
    if len > 100_000_000 {
        return None;
    }
    let mut header = vec![0u8; len as usize];
    file.read_exact(&mut header).ok()?;
    let header: serde_json::Value = serde_json::from_slice(&header).ok()?;
    header["__metadata__"]["config"]
        .as_str()
        .map(str::to_string)
}

/// The shard files of `split` in `dir`, by shard index.
pub fn split_files(dir: &Path, split: Split) -> Result<Vec<(usize, PathBuf)>> {
    let entries = std::fs::read_dir(dir).map_err(|source| Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let prefix = format!("{}-", split.name());
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| Error::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(index) = name
            .strip_prefix(&prefix)
            .and_then(|r| r.strip_suffix(".safetensors"))
        else {
            continue;
        };
        let index: usize = index.parse().map_err(|_| {
            Error::Invalid(format!(
                "{}: shard file name does not end in a number",
                entry.path().display()
            ))
        })?;
        files.push((index, entry.path()));
    }
    files.sort();
    Ok(files)
}

fn append(into: &mut SceneSet, extras: &mut SceneExtras, shard: Shard) {
    into.points.extend(shard.scenes.points);
    into.labels.extend(shard.scenes.labels);
    into.states.extend(shard.scenes.states);
    into.offsets.extend(shard.scenes.offsets);
    into.function.extend(shard.scenes.function);
    into.instances.extend(shard.scenes.instances);
    // A split has sources only when every shard of it has them.
    let first = extras.objects.is_empty();
    extras.objects.extend(shard.extras.objects);
    extras.pair_types.extend(shard.extras.pair_types);
    extras.sources = match (first, extras.sources.take(), shard.extras.sources) {
        (true, _, new) => new,
        (false, Some(mut old), Some(new)) => {
            old.extend(new);
            Some(old)
        }
        _ => None,
    };
}

/// `load_split` with the object and pair type tensors: `dir/dataset.json` is checked
/// first (every listed shard of every split present, none unlisted; this split's
/// shards with their scene counts and checksums as they are read), so a partial or
/// mixed dataset is an error naming the shard.
pub fn load_split_with_extras(dir: &Path, split: Split) -> Result<(SceneSet, SceneExtras)> {
    let manifest = ManifestListing::read(dir)?;
    manifest.check_files(dir)?;
    load_listed(dir, split, Some(&manifest))
}

/// Loads the shards of `split` in `dir` without a manifest (shard-level tools and
/// tests): each shard is validated, but a missing last shard or a shard of another
/// dataset with the same config cannot be noticed. Commands use [`load_split`].
pub fn load_shards(dir: &Path, split: Split) -> Result<(SceneSet, SceneExtras)> {
    load_listed(dir, split, None)
}

fn load_listed(
    dir: &Path,
    split: Split,
    manifest: Option<&ManifestListing>,
) -> Result<(SceneSet, SceneExtras)> {
    let files = split_files(dir, split)?;
    if files.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no {} shards ({}-*.safetensors)",
            dir.display(),
            split.name(),
            split.name()
        )));
    }
    let mut set = SceneSet::default();
    let mut extras = SceneExtras::default();
    let mut config: Option<String> = None;
    for (index, path) in files {
        let bytes = std::fs::read(&path).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        let listed = manifest.and_then(|m| m.entry(split, &path));
        if let Some(entry) = listed {
            entry.check_bytes(dir, &path, &bytes)?;
        }
        let vocabulary = manifest
            .and_then(|m| m.vocabulary.clone())
            .unwrap_or_default();
        let shard = decode_shard_file(bytes, &path, split, &vocabulary)?;
        if let Some(entry) = listed {
            entry.check_scenes(dir, &path, shard.scenes.len())?;
        }
        let bad = |m: String| Err(Error::dataset(path.display(), m));
        if shard.info.shard_index != index {
            return bad(format!(
                "metadata shard_index {} does not match the file name",
                shard.info.shard_index
            ));
        }
        if shard.info.first_scene != set.len() {
            return bad(format!(
                "first scene is {} but the shards before it hold {} scenes (a shard is missing?)",
                shard.info.first_scene,
                set.len()
            ));
        }
        match &config {
            Some(c) if *c != shard.info.config_json => {
                return bad("generated with a different config than the shards before it".into())
            }
            _ => config = Some(shard.info.config_json.clone()),
        }
        if set.num_points == 0 {
            set.num_points = shard.scenes.num_points;
        } else if shard.scenes.num_points != set.num_points && !shard.scenes.is_empty() {
            return bad(format!(
                "{} points per scene, the shards before it have {}",
                shard.scenes.num_points, set.num_points
            ));
        }
        append(&mut set, &mut extras, shard);
    }
    if let Some(m) = manifest {
        m.check_total(dir, split, set.len())?;
    }
    Ok((set, extras))
}

/// File name of the manifest `mechknow generate` writes beside the shards.
pub const MANIFEST: &str = "dataset.json";

/// One shard as `dataset.json` lists it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardEntry {
    /// File name inside the dataset directory.
    pub file: String,
    pub scenes: usize,
    /// SHA-256 of the whole file, lowercase hex.
    pub sha256: String,
}

/// Lowercase hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// How to make a consistent dataset again, for the errors below.
fn regenerate_hint(dir: &Path) -> String {
    format!(
        "regenerate the dataset (mechknow generate --config FILE --out {} --force)",
        dir.display()
    )
}

/// A manifest's shard as the loader reads it: an entry, or a bare file name in
/// manifests written before checksums were recorded.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
enum Listed {
    Entry(ShardEntry),
    Name(String),
}

impl Listed {
    fn file(&self) -> &str {
        match self {
            Listed::Entry(e) => &e.file,
            Listed::Name(n) => n,
        }
    }

    fn check_bytes(&self, dir: &Path, path: &Path, bytes: &[u8]) -> Result<()> {
        let Listed::Entry(e) = self else {
            return Ok(());
        };
        let have = sha256_hex(bytes);
        if have != e.sha256 {
            return Err(Error::Invalid(format!(
                "{}: its SHA-256 is {} but {} lists {}: the shard was changed or belongs to another dataset; {}",
                path.display(),
                short(&have),
                dir.join(MANIFEST).display(),
                short(&e.sha256),
                regenerate_hint(dir)
            )));
        }
        Ok(())
    }

    fn check_scenes(&self, dir: &Path, path: &Path, scenes: usize) -> Result<()> {
        match self {
            Listed::Entry(e) if e.scenes != scenes => Err(Error::Invalid(format!(
                "{}: holds {scenes} scenes but {} lists {}; {}",
                path.display(),
                dir.join(MANIFEST).display(),
                e.scenes,
                regenerate_hint(dir)
            ))),
            _ => Ok(()),
        }
    }
}

fn short(hash: &str) -> &str {
    hash.get(..12).unwrap_or(hash)
}

#[derive(Clone, Debug, Default, Deserialize)]
struct ListedSplit {
    #[serde(default)]
    scenes: usize,
    #[serde(default)]
    shards: Vec<Listed>,
}

/// The part of `dataset.json` the loader checks: the shards of each split. Other
/// keys (the config, counts per function) are ignored here.
#[derive(Clone, Debug, Deserialize)]
struct ManifestListing {
    splits: BTreeMap<String, ListedSplit>,
    /// Absent in manifests written before it was recorded (the default).
    #[serde(default)]
    vocabulary: Option<Vocabulary>,
    #[serde(skip)]
    identity: String,
}

impl ManifestListing {
    fn read(dir: &Path) -> Result<ManifestListing> {
        let path = dir.join(MANIFEST);
        if !dir.is_dir() {
            return Err(Error::dataset(dir.display(), "no such dataset directory"));
        }
        let bytes = match std::fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(Error::Invalid(format!(
                    "{} is missing: the dataset was not merged or its generation did not finish; run `mechknow generate --merge {}` once every job is done, or {}",
                    path.display(),
                    dir.display(),
                    regenerate_hint(dir)
                )))
            }
            Err(source) => return Err(Error::Io { path, source }),
        };
        let mut listing: ManifestListing = serde_json::from_slice(&bytes).map_err(|e| {
            Error::dataset(
                path.display(),
                format!("not a dataset manifest ({e}); {}", regenerate_hint(dir)),
            )
        })?;
        listing.identity = listing.fingerprint(&bytes);
        if let Some(v) = &listing.vocabulary {
            v.validate()
                .map_err(|e| Error::dataset(path.display(), e.to_string()))?;
        }
        Ok(listing)
    }

    /// The dataset's identity: SHA-256 over every listed shard's split, name, scene
    /// count and checksum, so that it names the data, not the manifest's layout.
    /// Manifests without checksums fall back to the hash of their bytes.
    fn fingerprint(&self, bytes: &[u8]) -> String {
        let mut text = String::new();
        for (split, listed) in &self.splits {
            for shard in &listed.shards {
                match shard {
                    Listed::Entry(e) => {
                        text += &format!("{split} {} {} {}\n", e.file, e.scenes, e.sha256)
                    }
                    Listed::Name(_) => return sha256_hex(bytes),
                }
            }
        }
        sha256_hex(text.as_bytes())
    }

    fn split(&self, split: Split) -> Option<&ListedSplit> {
        self.splits.get(split.name())
    }

    fn entry(&self, split: Split, path: &Path) -> Option<&Listed> {
        let name = path.file_name()?.to_str()?;
        self.split(split)?.shards.iter().find(|l| l.file() == name)
    }

    /// Every listed shard is in `dir` and every shard file there is listed, all splits
    /// (a directory listing: cheap, unlike the checksums).
    fn check_files(&self, dir: &Path) -> Result<()> {
        let all = self.splits.values().flat_map(|s| &s.shards);
        if all.into_iter().any(|l| matches!(l, Listed::Name(_))) {
            eprintln!(
                "warning: {} lists no shard checksums (written by an older mechknow): shards are checked by name and count only; `mechknow generate --merge {}` adds them",
                dir.join(MANIFEST).display(),
                dir.display()
            );
        }
        for split in Split::ALL {
            self.check_split_files(dir, split)?;
        }
        Ok(())
    }

    fn check_split_files(&self, dir: &Path, split: Split) -> Result<()> {
        let listed: Vec<&Listed> = self
            .split(split)
            .map_or(Vec::new(), |s| s.shards.iter().collect());
        let on_disk = split_files(dir, split)?;
        for l in &listed {
            let path = dir.join(l.file());
            if !path.is_file() {
                return Err(Error::Invalid(format!(
                    "{}: listed in {} but missing, so the dataset is incomplete; {}",
                    path.display(),
                    dir.join(MANIFEST).display(),
                    regenerate_hint(dir)
                )));
            }
        }
        for (_, path) in &on_disk {
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if !listed.iter().any(|l| l.file() == name) {
                return Err(Error::Invalid(format!(
                    "{}: not listed in {} (left from another dataset?); remove it, or {}",
                    path.display(),
                    dir.join(MANIFEST).display(),
                    regenerate_hint(dir)
                )));
            }
        }
        Ok(())
    }

    fn check_total(&self, dir: &Path, split: Split, scenes: usize) -> Result<()> {
        let want = self.split(split).map_or(0, |s| s.scenes);
        if want != scenes {
            return Err(Error::Invalid(format!(
                "{}: the {} split holds {scenes} scenes but {} lists {want}; {}",
                dir.display(),
                split.name(),
                dir.join(MANIFEST).display(),
                regenerate_hint(dir)
            )));
        }
        Ok(())
    }
}

/// The identity of the dataset in `dir`: a SHA-256 of its manifest's shard list
/// (names, scene counts, checksums), recorded in checkpoints so that a resumed run
/// can tell that its data changed.
pub fn dataset_identity(dir: &Path) -> Result<String> {
    ManifestListing::read(dir).map(|m| m.identity)
}

/// The vocabulary `dir/dataset.json` records; `None` for manifests written before
/// it was recorded (their data has the default vocabulary, see `vocab::or_default`).
pub fn dataset_vocabulary(dir: &Path) -> Result<Option<Vocabulary>> {
    ManifestListing::read(dir).map(|m| m.vocabulary)
}

/// Loads and validates every shard of `split` under `dir` (shapes, dtypes, ranges);
/// an error names the bad shard.
pub fn load_split(dir: &Path, split: Split) -> Result<SceneSet> {
    load_split_with_extras(dir, split).map(|(set, _)| set)
}
