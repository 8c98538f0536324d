//! The dataset generation pipeline behind `mechknow generate`.
//!
//! Two stages. The expensive one, per instance a job needs and once per instance:
//! catalogue or file mesh -> `sample_surface` -> GPU `partial_views` -> [`ObjectModel`]
//! (the views and the geometry of the full sample; the full sample is dropped); a
//! scan file is its own single view and full sample. File objects
//! (`data::objects`) are loaded and checked before it, so a bad file stops a run
//! before any GPU work. The cheap
//! one, per scene: [`build_scene`] on the instances of the scene's split, seeded from
//! `(seed, split, scene index)` only, so a scene does not depend on which job builds it
//! or on the shard size.
//!
//! Scene `i` of a split has pair type `PAIR_TYPES[i % 24]` (every shard mixes all pair
//! types); with `augmentation.upside_down` and `augmentation.reversed_pairs`, the
//! table `pairs::pair_types` gives for the two (32 with the 8 that have a bottle, cup
//! or bowl upside down, 30 with the 6 reversed container pairs, 38 with both), or the
//! config's `pair_types` list (e.g. the drawer and case types, whose open drawers are
//! catalogue drawers pulled out, `catalogue::open_instance`, with their own views). The
//! upside-down ones draw from upside-down instances: the
//! instance's mesh turned over (180 degrees about x) and its views rendered again from
//! the same camera distribution, so they show the inverted object as a camera sees it. Shards hold `shard_size` consecutive scenes; all shards of all splits are
//! numbered globally in the order train, val, test, and job `K` of `N` (`K` counts from
//! 0) writes the shards whose global number is `K mod N`. Files are named by split and
//! shard index within the split, so jobs never collide. `merge` checks that every
//! planned shard is present and consistent and writes `dataset.json`.

use std::collections::{BTreeMap, HashMap};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use rand::{seq::SliceRandom, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use super::config::GenerateConfig;
use super::objects::{FileObject, Shape};
use super::pairs::{PairType, PAIR_TYPES};
use super::scene::{build_scene, Candidates, ObjectModel, Scene, SceneConfig};
use super::shard::{
    decode_shard_file, sha256_hex, shard_file_name, split_files, write_atomic,
    write_shard_with_sources, ObjectSource, SceneSources, ShardEntry, ShardInfo, SourceKind, Split,
    SCHEMA_VERSION,
};
use super::{catalogue, surface, views, Category};
use crate::gpu::Gpu;
use crate::{Error, Result};

/// File name of the merged manifest.
pub const MANIFEST: &str = super::shard::MANIFEST;

/// One instance: a catalogue instance (`index` within its category) or a file object
/// (`index` into `config.objects`), upright or turned upside down. Sorts by category,
/// catalogue before files, index, upright first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct InstanceRef {
    pub category: Category,
    pub source: Source,
    pub index: usize,
    /// The mesh turned over, mouth down ([`turn_upside_down`]); only with
    /// `augmentation.upside_down`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub upside_down: bool,
    /// A catalogue drawer in its open state (`catalogue::open_instance`); only with
    /// a pair type that shows one open.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub open: bool,
}

/// Where an instance comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    Catalogue,
    File,
}

impl std::fmt::Display for InstanceRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.source {
            Source::Catalogue => write!(f, "{} {}", self.category, self.index)?,
            Source::File => write!(f, "objects[{}] ({})", self.index, self.category)?,
        }
        if self.upside_down {
            write!(f, " upside down")?;
        }
        if self.open {
            write!(f, " open")?;
        }
        Ok(())
    }
}

/// One job of a sharded run: `index` of `count` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Job {
    pub index: usize,
    pub count: usize,
}

impl Job {
    pub const SINGLE: Job = Job { index: 0, count: 1 };

    /// Parses `K/N` with `0 <= K < N`.
    pub fn parse(text: &str) -> Result<Job> {
        let bad = || {
            Error::Invalid(format!(
                "--shard '{text}': expected K/N with 0 <= K < N, e.g. 0/4"
            ))
        };
        let (k, n) = text.split_once('/').ok_or_else(bad)?;
        let index: usize = k.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Job { index, count })
    }
}

/// SplitMix64 finaliser: decorrelates the seeds of neighbouring streams.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seed derived from the config seed and a path of stream ids.
pub fn derive_seed(seed: u64, path: &[u64]) -> u64 {
    path.iter().fold(mix(seed), |acc, &p| mix(acc ^ mix(p)))
}

const STREAM_SPLIT: u64 = 1;
const STREAM_SURFACE: u64 = 2;
const STREAM_VIEWS: u64 = 3;
const STREAM_SCENE: u64 = 4;
const STREAM_FILE_SURFACE: u64 = 5;
const STREAM_FILE_VIEWS: u64 = 6;
const STREAM_UPSIDE_DOWN_VIEWS: u64 = 7;
const STREAM_FILE_UPSIDE_DOWN_VIEWS: u64 = 8;
const STREAM_OPEN_VIEWS: u64 = 9;

/// The seeds of a catalogue instance's surface sample and of its views' cameras, as
/// [`prepare_instance`] draws them (`views::sample_cameras` with the second gives the
/// cameras of its views).
pub fn catalogue_seeds(seed: u64, instance: &InstanceRef) -> (u64, u64) {
    let id = [u64::from(instance.category.id()), instance.index as u64];
    let views_stream = if instance.upside_down {
        STREAM_UPSIDE_DOWN_VIEWS
    } else if instance.open {
        STREAM_OPEN_VIEWS
    } else {
        STREAM_VIEWS
    };
    (
        derive_seed(seed, &[STREAM_SURFACE, id[0], id[1]]),
        derive_seed(seed, &[views_stream, id[0], id[1]]),
    )
}

/// The seed of scene `index` of `split`.
pub fn scene_seed(seed: u64, split: Split, index: usize) -> u64 {
    derive_seed(seed, &[STREAM_SCENE, split.id(), index as u64])
}

/// Pair type of scene `index` (all 24 interleaved).
pub fn scene_pair(index: usize) -> PairType {
    PAIR_TYPES[index % PAIR_TYPES.len()]
}

/// Pair type of scene `index` under `config`: [`scene_pair`], or the larger table of
/// `augmentation.upside_down` and `augmentation.reversed_pairs`, interleaved.
pub fn scene_pair_in(config: &GenerateConfig, index: usize) -> PairType {
    let types = config.pair_types();
    types[index % types.len()]
}

/// Name suffix of an upside-down instance's model.
pub const UPSIDE_DOWN_SUFFIX: &str = "_upside_down";

/// `mesh` turned 180 degrees about the x axis through its origin (mouth down): `(x, y,
/// z) -> (x, -y, -z)`, a rotation, so triangle winding stays outward and the part
/// labels stay on their triangles. Catalogue origins are surface centroids, so the
/// centroid stays put.
pub fn turn_upside_down(mesh: &super::Mesh) -> super::Mesh {
    let mut out = mesh.clone();
    for p in &mut out.positions {
        *p = [p[0], -p[1], -p[2]];
    }
    out.name = format!("{}{UPSIDE_DOWN_SUFFIX}", mesh.name);
    out
}

/// The members of a split's scenes: its instances (`assignment`), with
/// `augmentation.upside_down` the upside-down twins of its bottles, cups and bowls
/// that can be turned over (catalogue instances and mesh files), and with a pair type
/// that shows a drawer open the open twins of its catalogue drawers. Sorted.
pub fn split_members(config: &GenerateConfig, assignment: &[InstanceRef]) -> Vec<InstanceRef> {
    let mut out = assignment.to_vec();
    let types = config.pair_types();
    if types.iter().any(|p| p.open.is_some()) {
        out.extend(
            assignment
                .iter()
                .filter(|r| r.category == Category::Drawer && r.source == Source::Catalogue)
                .map(|r| InstanceRef { open: true, ..*r }),
        );
    }
    if types.iter().any(|p| p.upside_down.is_some()) {
        out.extend(
            assignment
                .iter()
                .filter(|r| super::pairs::UPSIDE_DOWN_CATEGORIES.contains(&r.category))
                .filter(|r| match r.source {
                    Source::Catalogue => true,
                    Source::File => config
                        .objects
                        .get(r.index)
                        .is_some_and(GenerateConfig::can_turn_upside_down),
                })
                .map(|r| InstanceRef {
                    upside_down: true,
                    ..*r
                }),
        );
    }
    out.sort();
    out
}

/// Which instances belong to which split: per category a seeded shuffle of the
/// catalogue instances, the first `held_out.val` go to validation, the next
/// `held_out.test` to test, the rest to train; file objects go to the split their
/// entry names. Each list is sorted.
pub fn split_assignment(config: &GenerateConfig) -> Result<BTreeMap<Split, Vec<InstanceRef>>> {
    config.validate()?;
    let mut out: BTreeMap<Split, Vec<InstanceRef>> =
        Split::ALL.iter().map(|s| (*s, Vec::new())).collect();
    for category in Category::ALL {
        // Validation allows a category without catalogue instances only when files
        // supply every split, and then nothing is held out.
        if config.catalogue.get(category) == 0 {
            continue;
        }
        let mut order: Vec<usize> = (0..config.catalogue.get(category)).collect();
        let mut rng = Pcg64Mcg::seed_from_u64(derive_seed(
            config.seed,
            &[STREAM_SPLIT, u64::from(category.id())],
        ));
        order.shuffle(&mut rng);
        let (val, rest) = order.split_at(config.held_out.val);
        let (test, train) = rest.split_at(config.held_out.test);
        for (split, list) in [
            (Split::Val, val),
            (Split::Test, test),
            (Split::Train, train),
        ] {
            let entry = out.get_mut(&split).expect("all splits present");
            entry.extend(list.iter().map(|&index| InstanceRef {
                category,
                source: Source::Catalogue,
                index,
                upside_down: false,
                open: false,
            }));
        }
    }
    for (index, e) in config.objects.iter().enumerate() {
        let entry = out.get_mut(&e.split).expect("all splits present");
        entry.push(InstanceRef {
            category: e.category,
            source: Source::File,
            index,
            upside_down: false,
            open: false,
        });
    }
    for list in out.values_mut() {
        list.sort();
    }
    Ok(out)
}

/// One shard of the plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShardSpec {
    pub split: Split,
    pub shard_index: usize,
    /// Index of its first scene in the split.
    pub first_scene: usize,
    pub scenes: usize,
    /// Position in the global shard order (train, val, test).
    pub global_index: usize,
}

/// Every shard of every split, in global order.
pub fn shard_plan(config: &GenerateConfig) -> Vec<ShardSpec> {
    let mut plan = Vec::new();
    for split in Split::ALL {
        let total = config.scenes_in(split);
        let mut first = 0;
        while first < total {
            let scenes = config.shard_size.min(total - first);
            plan.push(ShardSpec {
                split,
                shard_index: first / config.shard_size,
                first_scene: first,
                scenes,
                global_index: plan.len(),
            });
            first += scenes;
        }
    }
    plan
}

/// The shards job `job` writes.
pub fn job_shards(config: &GenerateConfig, job: Job) -> Vec<ShardSpec> {
    shard_plan(config)
        .into_iter()
        .filter(|s| s.global_index % job.count == job.index)
        .collect()
}

/// The instances job `job` needs (all members of the splits it writes,
/// [`split_members`]), sorted.
pub fn needed_instances(config: &GenerateConfig, job: Job) -> Result<Vec<InstanceRef>> {
    let assignment = split_assignment(config)?;
    let mut splits: Vec<Split> = job_shards(config, job).iter().map(|s| s.split).collect();
    splits.dedup();
    let mut out: Vec<InstanceRef> = splits
        .iter()
        .flat_map(|s| split_members(config, &assignment[s]))
        .collect();
    out.sort();
    Ok(out)
}

/// Stage reporting: an indicatif bar on a terminal, plain lines otherwise.
pub struct Progress {
    terminal: bool,
    quiet: bool,
}

impl Progress {
    /// Reports to stderr (a bar when it is a terminal).
    pub fn stderr() -> Progress {
        Progress {
            terminal: std::io::stderr().is_terminal(),
            quiet: false,
        }
    }
    /// Reports nothing (tests).
    pub fn quiet() -> Progress {
        Progress {
            terminal: false,
            quiet: true,
        }
    }
    /// A warning line on stderr (none when quiet).
    pub fn warn(&self, message: &str) {
        if !self.quiet {
            eprintln!("warning: {message}");
        }
    }
    fn stage(&self, name: &str, total: u64) -> Stage {
        let bar = if self.terminal && !self.quiet {
            let bar = indicatif::ProgressBar::new(total);
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{msg:>10} [{bar:40}] {pos}/{len} {elapsed_precise} ETA {eta}",
            ) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar.set_message(name.to_string());
            Some(bar)
        } else {
            if !self.quiet {
                eprintln!("{name}: {total} to do");
            }
            None
        };
        Stage {
            bar,
            name: name.to_string(),
            quiet: self.quiet,
            started: std::time::Instant::now(),
            done: 0,
        }
    }
}

struct Stage {
    bar: Option<indicatif::ProgressBar>,
    name: String,
    quiet: bool,
    started: std::time::Instant,
    done: u64,
}

impl Stage {
    fn inc(&mut self, n: u64) {
        self.done += n;
        if let Some(bar) = &self.bar {
            bar.inc(n);
        }
    }
    fn finish(self) {
        let secs = self.started.elapsed().as_secs_f64();
        if let Some(bar) = self.bar {
            bar.finish_with_message(self.name.clone());
        } else if !self.quiet {
            eprintln!("{}: {} done in {secs:.1} s", self.name, self.done);
        }
    }
}

/// The expensive stage for one instance: mesh, surface sample, partial views.
/// `files` are the loaded `config.objects` (`objects::load_objects`).
pub fn prepare_instance(
    gpu: &Gpu,
    config: &GenerateConfig,
    instance: InstanceRef,
    files: &[FileObject],
) -> Result<ObjectModel> {
    let InstanceRef {
        category,
        source,
        index,
        upside_down,
        open,
    } = instance;
    if source == Source::File {
        let file = files
            .get(index)
            .filter(|f| f.entry == index)
            .ok_or_else(|| {
                Error::Invalid(format!("{instance} was not loaded (objects::load_objects)"))
            })?;
        return prepare_file(gpu, config, file, upside_down)
            .map_err(|e| Error::Invalid(format!("{}: {e}", file.label)));
    }
    let mut mesh = if open {
        catalogue::open_instance(category, index, config.seed)?
    } else {
        catalogue::instance(category, index, config.seed)?
    };
    if upside_down {
        mesh = turn_upside_down(&mesh);
    }
    // The same surface seed: the upside-down sample is the upright one turned over.
    let (surface_seed, views_seed) = catalogue_seeds(config.seed, &instance);
    let cloud = surface::sample_surface(&mesh, config.samples_per_instance, surface_seed)?;
    let clouds = views::visible_clouds(gpu, &mesh, &cloud, &config.views, views_seed, None)?;
    let model = ObjectModel::new(&mesh.name, category, &cloud, clouds)?
        .with_upside_down(upside_down)
        .with_open(open);
    if !(open && config.augmentation.crop_open_drawer) {
        return Ok(model);
    }
    // The closed twin seen from the open views' cameras: the scan the chain's crop
    // box starts from (as `sim::contain::ChainClouds` renders it).
    let closed = catalogue::instance(category, index, config.seed)?;
    let twin = super::drawer::closed_in_open_frame(&mesh, &closed)?;
    let twin_cloud = surface::sample_surface(&twin, config.samples_per_instance, surface_seed)?;
    let twin_views =
        views::visible_clouds(gpu, &twin, &twin_cloud, &config.views, views_seed, None)?;
    let opening = catalogue::drawer_opening(index, config.seed) as f32;
    let crop = super::drawer::OpenDrawerCrop::new(&mesh.name, &twin_views, &twin_cloud, opening)?;
    model.with_crop(crop)
}

/// The expensive stage for a file object: a mesh as a catalogue instance (own seed
/// streams, by entry index), a scan as its own single view and full sample.
fn prepare_file(
    gpu: &Gpu,
    config: &GenerateConfig,
    file: &FileObject,
    upside_down: bool,
) -> Result<ObjectModel> {
    let id = file.entry as u64;
    match &file.shape {
        Shape::Mesh(mesh) => {
            let turned;
            let (mesh, name, views_stream) = if upside_down {
                turned = turn_upside_down(mesh);
                (
                    &turned,
                    format!("{}{UPSIDE_DOWN_SUFFIX}", file.name),
                    STREAM_FILE_UPSIDE_DOWN_VIEWS,
                )
            } else {
                (mesh, file.name.clone(), STREAM_FILE_VIEWS)
            };
            let cloud = surface::sample_surface(
                mesh,
                config.samples_per_instance,
                derive_seed(config.seed, &[STREAM_FILE_SURFACE, id]),
            )?;
            let clouds = views::visible_clouds(
                gpu,
                mesh,
                &cloud,
                &config.views,
                derive_seed(config.seed, &[views_stream, id]),
                None,
            )?;
            Ok(ObjectModel::new(&name, file.category, &cloud, clouds)?
                .with_upside_down(upside_down))
        }
        Shape::Scan(_) if upside_down => Err(Error::Invalid(
            "a scan cannot be turned upside down (its single view is fixed); augmentation.upside_down turns mesh files (.obj, .stl, .off) only".into(),
        )),
        Shape::Scan(scan) => ObjectModel::new(&file.name, file.category, scan, vec![scan.clone()]),
    }
}

/// Runs the expensive stage for every instance in `instances`.
pub fn prepare_models(
    gpu: &Gpu,
    config: &GenerateConfig,
    instances: &[InstanceRef],
    files: &[FileObject],
    progress: &Progress,
) -> Result<HashMap<InstanceRef, ObjectModel>> {
    let mut stage = progress.stage("instances", instances.len() as u64);
    let mut out = HashMap::with_capacity(instances.len());
    for &instance in instances {
        out.insert(instance, prepare_instance(gpu, config, instance, files)?);
        stage.inc(1);
    }
    stage.finish();
    Ok(out)
}

/// The scenes of one planned shard.
pub fn assemble_shard(
    config: &GenerateConfig,
    spec: &ShardSpec,
    candidates: &Candidates<'_>,
) -> Result<Vec<Scene>> {
    let scene_config = SceneConfig {
        num_points: config.points_per_scene,
        padding: config.padding,
        augmentation: config.augmentation,
    };
    (spec.first_scene..spec.first_scene + spec.scenes)
        .map(|i| {
            build_scene(
                &scene_pair_in(config, i),
                candidates,
                &scene_config,
                scene_seed(config.seed, spec.split, i),
            )
            .map_err(|e| Error::Invalid(format!("{} scene {i}: {e}", spec.split.name())))
        })
        .collect()
}

/// The generation config as stored in shard metadata and the manifest.
pub fn config_json(config: &GenerateConfig) -> Result<String> {
    serde_json::to_string(config).map_err(|e| Error::Invalid(format!("config to JSON: {e}")))
}

/// The cheap stage: assembles and writes the shards of `job` from prepared `models`
/// (which must hold every instance of [`needed_instances`]). Returns the files written.
pub fn write_job(
    config: &GenerateConfig,
    models: &HashMap<InstanceRef, ObjectModel>,
    out: &Path,
    job: Job,
    progress: &Progress,
) -> Result<Vec<PathBuf>> {
    let assignment = split_assignment(config)?;
    let json = config_json(config)?;
    std::fs::create_dir_all(out).map_err(|source| Error::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let shards = job_shards(config, job);
    let mut stage = progress.stage("scenes", shards.iter().map(|s| s.scenes as u64).sum());
    let mut written = Vec::with_capacity(shards.len());
    for spec in &shards {
        let refs = split_members(config, &assignment[&spec.split]);
        let members = refs
            .iter()
            .map(|r| {
                models.get(r).ok_or_else(|| {
                    Error::Invalid(format!(
                        "{} instance {r} was not prepared",
                        spec.split.name()
                    ))
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let by_name = instances_by_name(&refs, &members);
        let candidates = Candidates::from_models(members);
        let scenes = assemble_shard(config, spec, &candidates)?;
        let sources: Vec<SceneSources> =
            scenes.iter().map(|s| scene_sources(s, &by_name)).collect();
        let info = ShardInfo {
            split: spec.split,
            shard_index: spec.shard_index,
            first_scene: spec.first_scene,
            config_json: json.clone(),
        };
        written.push(write_shard_with_sources(
            out,
            &scenes,
            Some(&sources),
            &info,
        )?);
        stage.inc(spec.scenes as u64);
    }
    stage.finish();
    Ok(written)
}

/// The instance of each model name of a split (`None`: the name is not unique, so a
/// scene's object cannot be identified by it).
fn instances_by_name<'a>(
    refs: &[InstanceRef],
    models: &[&'a ObjectModel],
) -> HashMap<&'a str, Option<InstanceRef>> {
    let mut out: HashMap<&str, Option<InstanceRef>> = HashMap::new();
    for (r, m) in refs.iter().zip(models) {
        out.entry(m.name.as_str())
            .and_modify(|e| *e = None)
            .or_insert(Some(*r));
    }
    out
}

/// Where each object of `scene` came from, for rebuilding it (`shard::ObjectSource`).
fn scene_sources(scene: &Scene, by_name: &HashMap<&str, Option<InstanceRef>>) -> SceneSources {
    let (first, second) = scene
        .instances
        .split_once('+')
        .unwrap_or((scene.instances.as_str(), ""));
    let mut out: SceneSources = [None, None];
    for (k, name) in [first, second].into_iter().enumerate() {
        // An upside-down object is not rebuilt from a source record (it would come
        // back upright), so it has none. An open drawer has one: the pair type says
        // which object is open (`PairType::open`), so it is rebuilt open.
        let (Some(Some(r)), Some(&view), Some(&placement)) = (
            by_name.get(name),
            scene.views.get(k),
            scene.placements.get(k),
        ) else {
            continue;
        };
        if r.upside_down {
            continue;
        }
        out[k] = Some(ObjectSource {
            category: r.category,
            kind: match r.source {
                Source::Catalogue => SourceKind::Catalogue,
                Source::File => SourceKind::File,
            },
            index: r.index as u32,
            view: view as u32,
            placement,
        });
    }
    out
}

/// Checks that `out` can be a dataset directory before any work: it is a directory
/// or can be created, and it is writable. Creates it.
pub fn check_out_dir(out: &Path) -> Result<()> {
    // The generic check's first refusal, worded for `generate --out`.
    if out.exists() && !out.is_dir() {
        return Err(Error::Invalid(format!(
            "--out {}: exists and is not a directory; give a directory for the shards",
            out.display()
        )));
    }
    crate::io::atomic::check_output_dir(out)
}

/// Makes `out` ready for a job of `config` (after [`check_out_dir`], before the
/// instance stage): a directory holding shards or a manifest of another dataset (other
/// config, or files that cannot be read) is refused unless `force`, which deletes
/// every shard and the manifest first. A manifest of the same dataset is removed too:
/// it is valid again only after this run's merge.
pub fn prepare_out(out: &Path, config: &GenerateConfig, force: bool) -> Result<()> {
    let remove = |p: &Path| {
        std::fs::remove_file(p).map_err(|source| Error::Io {
            path: p.to_path_buf(),
            source,
        })
    };
    for p in replaced_files(out, config, force)? {
        remove(&p)?;
    }
    Ok(())
}

/// The files of `out` that a new dataset of `config` replaces (its manifest, and
/// with `force` the shards of another dataset), after the same checks as
/// [`prepare_out`]; nothing is removed.
pub fn replaced_files(out: &Path, config: &GenerateConfig, force: bool) -> Result<Vec<PathBuf>> {
    check_out_dir(out)?;
    let json = config_json(config)?;
    let want: serde_json::Value =
        serde_json::from_str(&json).map_err(|e| Error::Invalid(format!("config to JSON: {e}")))?;
    let mut files = Vec::new();
    for split in Split::ALL {
        files.extend(split_files(out, split)?.into_iter().map(|(_, p)| p));
    }
    let manifest = out.join(MANIFEST);
    // The first file that shows another dataset, and why.
    let mut other: Option<(PathBuf, &str)> =
        files
            .iter()
            .find_map(|p| match super::shard::read_shard_config(p) {
                Some(c) if c == json => None,
                Some(_) => Some((p.clone(), "was generated with a different config")),
                None => Some((p.clone(), "is not a readable shard")),
            });
    if other.is_none() && manifest.exists() {
        let same = std::fs::read(&manifest)
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .is_some_and(|m| m["config"] == want);
        if !same {
            other = Some((
                manifest.clone(),
                "describes a dataset of a different config",
            ));
        }
    }
    if let Some((path, why)) = &other {
        if !force {
            return Err(Error::Invalid(format!(
                "{} holds another dataset: {} {why}; pass --force to delete its shards and {MANIFEST} first, or choose another --out",
                out.display(),
                path.display()
            )));
        }
    }
    let mut replaced = Vec::new();
    if manifest.exists() {
        replaced.push(manifest);
    }
    if force {
        replaced.extend(files);
    }
    Ok(replaced)
}

/// Counts of one split in the manifest.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SplitSummary {
    pub scenes: usize,
    pub instances: usize,
    /// Every shard with its scene count and SHA-256; the loader checks the files
    /// against this list.
    pub shards: Vec<ShardEntry>,
    /// Scenes per function class name.
    pub functions: BTreeMap<String, usize>,
    /// Scenes per pair type name.
    pub pair_types: BTreeMap<String, usize>,
}

/// `dataset.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub schema_version: String,
    pub config: GenerateConfig,
    pub splits: BTreeMap<String, SplitSummary>,
    /// The function classes and categories of the labels
    /// (`GenerateConfig::vocabulary`: the default unless the pair types add classes
    /// or categories); absent in older manifests.
    #[serde(default)]
    pub vocabulary: crate::vocab::Vocabulary,
}

/// Checks that every planned shard of the config stored in the shards is present and
/// consistent, then writes `dir/dataset.json` (atomically).
pub fn merge(dir: &Path) -> Result<Manifest> {
    let mut found = Vec::new();
    for split in Split::ALL {
        found.extend(split_files(dir, split)?.into_iter().map(|f| (split, f)));
    }
    let Some((_, (_, first))) = found.first() else {
        return Err(Error::Invalid(format!(
            "{}: no shards (*-NNNNN.safetensors) to merge",
            dir.display()
        )));
    };
    // From the header alone: the shard's labels are checked below against the
    // vocabulary of the config it records.
    let reference = super::shard::read_shard_config(first).ok_or_else(|| {
        Error::Invalid(format!(
            "{}: not a readable shard (no safetensors header with a 'config')",
            first.display()
        ))
    })?;
    let config: GenerateConfig = serde_json::from_str(&reference).map_err(|e| {
        Error::Invalid(format!(
            "{}: metadata 'config' is not a generation config: {e}",
            first.display()
        ))
    })?;
    let plan = shard_plan(&config);
    let assignment = split_assignment(&config)?;
    let vocabulary = config.vocabulary();
    let mut splits = BTreeMap::new();
    for split in Split::ALL {
        let specs: Vec<&ShardSpec> = plan.iter().filter(|s| s.split == split).collect();
        let files: Vec<&(usize, PathBuf)> = found
            .iter()
            .filter(|(s, _)| *s == split)
            .map(|(_, f)| f)
            .collect();
        if let Some((index, path)) = files.iter().find(|(i, _)| *i >= specs.len()) {
            return Err(Error::Invalid(format!(
                "{}: shard {index} is not in the plan ({} {} shards for this config)",
                path.display(),
                specs.len(),
                split.name()
            )));
        }
        let mut summary = SplitSummary {
            instances: assignment[&split].len(),
            ..Default::default()
        };
        for spec in specs {
            let path = dir.join(shard_file_name(split, spec.shard_index));
            if !path.exists() {
                return Err(Error::Invalid(format!(
                    "{}: missing (job {} of the run writes it)",
                    path.display(),
                    spec.global_index
                )));
            }
            let bytes = std::fs::read(&path).map_err(|source| Error::Io {
                path: path.clone(),
                source,
            })?;
            let sha256 = sha256_hex(&bytes);
            let shard = decode_shard_file(bytes, &path, split, &vocabulary)?;
            let bad = |m: String| Err(Error::Invalid(format!("{}: {m}", path.display())));
            if shard.info.config_json != reference {
                return bad(format!(
                    "generated with a different config than {}",
                    first.display()
                ));
            }
            if shard.info.shard_index != spec.shard_index
                || shard.info.first_scene != spec.first_scene
                || shard.scenes.len() != spec.scenes
            {
                return bad(format!(
                    "holds {} scenes from {} (shard index {}), the plan has {} from {}",
                    shard.scenes.len(),
                    shard.info.first_scene,
                    shard.info.shard_index,
                    spec.scenes,
                    spec.first_scene
                ));
            }
            if shard.scenes.num_points != config.points_per_scene && spec.scenes > 0 {
                return bad(format!(
                    "{} points per scene, the config has {}",
                    shard.scenes.num_points, config.points_per_scene
                ));
            }
            for (f, p) in shard.scenes.function.iter().zip(&shard.extras.pair_types) {
                let name = vocabulary.name(usize::from(*f));
                *summary.functions.entry(name).or_default() += 1;
                let pair = PairType::from_id(*p).map_or("?".into(), |p| p.name());
                *summary.pair_types.entry(pair).or_default() += 1;
            }
            summary.scenes += shard.scenes.len();
            summary.shards.push(ShardEntry {
                file: shard_file_name(split, spec.shard_index),
                scenes: shard.scenes.len(),
                sha256,
            });
        }
        splits.insert(split.name().to_string(), summary);
    }
    let manifest = Manifest {
        schema_version: SCHEMA_VERSION.to_string(),
        config,
        splits,
        vocabulary,
    };
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| Error::Invalid(format!("manifest to JSON: {e}")))?;
    write_atomic(&dir.join(MANIFEST), format!("{text}\n").as_bytes())?;
    Ok(manifest)
}

/// Markdown table: scenes per function class (rows) and split (columns).
pub fn summary_table(manifest: &Manifest) -> String {
    let mut out = String::from("| function | train | val | test |\n|---|---:|---:|---:|\n");
    let get = |split: Split, f: &str| {
        manifest
            .splits
            .get(split.name())
            .and_then(|s| s.functions.get(f))
            .copied()
            .unwrap_or(0)
    };
    for f in &manifest.vocabulary.functions {
        out += &format!(
            "| {f} | {} | {} | {} |\n",
            get(Split::Train, f),
            get(Split::Val, f),
            get(Split::Test, f)
        );
    }
    let total = |split: Split| manifest.splits.get(split.name()).map_or(0, |s| s.scenes);
    out += &format!(
        "| **all** | {} | {} | {} |\n",
        total(Split::Train),
        total(Split::Val),
        total(Split::Test)
    );
    out
}
