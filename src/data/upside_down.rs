//! The upside-down test case (the paper's Fig. 8): a bottle and two containers, one of
//! them standing upside down, from the held-out test instances of a generation config.
//! The bottle may pour into the upright container only.
//!
//! Scene `k` of a seed: two cups when `k` is even, a cup and a bowl when odd; which
//! container is inverted, the instances, their views, scales, yaws and translations
//! (the config's augmentation ranges, every two centroids at least
//! `min_centroid_distance_m` apart) and the sensor noise are drawn from a stream of
//! `(seed, k)` alone, so scene `k` is the same whatever the number of scenes. The
//! object order is shuffled. Points are in the scene frame (gravity-aligned, taken as
//! `base_footprint`); [`CaseScene::write_instance_cloud`] writes them, in the head
//! camera frame, as the instance cloud `mechknow infer --instance-cloud` reads
//! (instance ids 1, 2, 3 in object order).

use std::collections::HashMap;
use std::path::Path;

use glam::Vec3;
use rand::{seq::SliceRandom, RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::config::GenerateConfig;
use super::generate::{
    derive_seed, prepare_models, split_assignment, InstanceRef, Progress, Source,
};
use super::objects::FileObject;
use super::scene::{noisy_placed_points, view_centroid, ObjectModel};
use super::shard::Split;
use super::states::Placement;
use super::Category;
use crate::gpu::Gpu;
use crate::io::ply::{write_ply_file, Format, PointCloud, PropertyType};
use crate::{Error, Result};

const STREAM_CASE: u64 = 20;

/// One object of a case scene.
#[derive(Clone, Debug, PartialEq)]
pub struct CaseObject {
    pub category: Category,
    /// Model name (ends in `_upside_down` when inverted).
    pub instance: String,
    pub upside_down: bool,
    /// Scene frame (`base_footprint`), metres.
    pub points: Vec<[f32; 3]>,
}

/// One scene of the case: three objects, exactly one of them upside down.
#[derive(Clone, Debug, PartialEq)]
pub struct CaseScene {
    pub index: usize,
    pub objects: Vec<CaseObject>,
}

impl CaseScene {
    /// Index of the bottle.
    pub fn bottle(&self) -> usize {
        self.objects
            .iter()
            .position(|o| o.category == Category::Bottle)
            .unwrap_or(0)
    }

    /// Index of the upside-down container.
    pub fn inverted(&self) -> usize {
        self.objects.iter().position(|o| o.upside_down).unwrap_or(0)
    }

    /// Index of the upright container.
    pub fn upright(&self) -> usize {
        self.objects
            .iter()
            .position(|o| o.category != Category::Bottle && !o.upside_down)
            .unwrap_or(0)
    }

    /// e.g. `bottle, cup, cup (upside down)` in object order.
    pub fn describe(&self) -> String {
        self.objects
            .iter()
            .map(|o| {
                if o.upside_down {
                    format!("{} (upside down)", o.category)
                } else {
                    o.category.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Writes the scene as one binary PLY with `x, y, z` in the head camera frame
    /// (`to_camera` maps a scene-frame point there, e.g. the inverse of the
    /// inference's `camera_in_base`) and an `instance` property 1, 2, 3 in object
    /// order: the input of `mechknow infer --instance-cloud`. A map rather than
    /// `infer::Pose`, which sits above this layer.
    pub fn write_instance_cloud(
        &self,
        path: &Path,
        to_camera: impl Fn(Vec3) -> Vec3,
    ) -> Result<()> {
        let mut xyz = Vec::new();
        let mut ids = Vec::new();
        for (k, o) in self.objects.iter().enumerate() {
            for p in &o.points {
                xyz.extend(to_camera(Vec3::from(*p)).to_array());
                ids.push((k + 1) as f64);
            }
        }
        let mut cloud = PointCloud::from_xyz(&xyz);
        cloud
            .push_property("instance", PropertyType::U8, ids)
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))?;
        write_ply_file(&cloud, Format::BinaryLittleEndian, path)
            .map_err(|e| Error::Invalid(format!("{}: {e}", path.display())))
    }
}

/// The test split's bottles, cups and bowls of `config`, each upright and upside
/// down (the expensive GPU stage of `mechknow generate`, for these instances only).
pub fn prepare_case_models(
    gpu: &Gpu,
    config: &GenerateConfig,
    files: &[FileObject],
    progress: &Progress,
) -> Result<HashMap<InstanceRef, ObjectModel>> {
    let refs = case_instances(config)?;
    prepare_models(gpu, config, &refs, files, progress)
}

/// The instances [`prepare_case_models`] prepares, sorted.
pub fn case_instances(config: &GenerateConfig) -> Result<Vec<InstanceRef>> {
    let assignment = split_assignment(config)?;
    let mut out = Vec::new();
    for r in &assignment[&Split::Test] {
        if !matches!(
            r.category,
            Category::Bottle | Category::Cup | Category::Bowl
        ) {
            continue;
        }
        out.push(*r);
        let turnable = match r.source {
            Source::Catalogue => true,
            Source::File => config
                .objects
                .get(r.index)
                .is_some_and(GenerateConfig::can_turn_upside_down),
        };
        if r.category != Category::Bottle && turnable {
            out.push(InstanceRef {
                upside_down: true,
                ..*r
            });
        }
    }
    for category in [Category::Bottle, Category::Cup, Category::Bowl] {
        if !out.iter().any(|r| r.category == category) {
            return Err(Error::Invalid(format!(
                "the upside-down case needs a held-out test {category}: the config has none (held_out.test = {})",
                config.held_out.test
            )));
        }
    }
    for category in [Category::Cup, Category::Bowl] {
        if !out.iter().any(|r| r.category == category && r.upside_down) {
            return Err(Error::Invalid(format!(
                "the upside-down case needs a test {category} that can be turned upside down (a catalogue instance or a mesh file)"
            )));
        }
    }
    out.sort();
    Ok(out)
}

/// `count` case scenes from `models` ([`prepare_case_models`]); deterministic for
/// `(config, models, seed)`, scene `k` independent of `count` (module docs).
pub fn make_scenes(
    config: &GenerateConfig,
    models: &HashMap<InstanceRef, ObjectModel>,
    count: usize,
    seed: u64,
) -> Result<Vec<CaseScene>> {
    crate::limits::check("scenes", count, crate::limits::SCENES_PER_PAIR)?;
    let mut sorted: Vec<(&InstanceRef, &ObjectModel)> = models.iter().collect();
    sorted.sort_by_key(|(r, _)| **r);
    let pool = |category: Category, upside_down: bool| -> Result<Vec<&ObjectModel>> {
        let list: Vec<&ObjectModel> = sorted
            .iter()
            .filter(|(r, m)| r.category == category && m.upside_down == upside_down)
            .map(|(_, m)| *m)
            .collect();
        if list.is_empty() {
            return Err(Error::Invalid(format!(
                "no {}{category} model to draw from (prepare_case_models makes them)",
                if upside_down { "upside-down " } else { "" }
            )));
        }
        Ok(list)
    };
    let bottles = pool(Category::Bottle, false)?;
    let pools = [Category::Cup, Category::Bowl].map(|c| (pool(c, false), pool(c, true)));
    let [(cups, cups_down), (bowls, bowls_down)] = pools;
    let (cups, cups_down, bowls, bowls_down) = (cups?, cups_down?, bowls?, bowls_down?);
    (0..count)
        .map(|k| {
            let mut rng = Pcg64Mcg::seed_from_u64(derive_seed(seed, &[STREAM_CASE, k as u64]));
            let second = if k % 2 == 0 {
                Category::Cup
            } else {
                Category::Bowl
            };
            // Containers: a cup, then a cup or a bowl; one of the two inverted.
            let flip_first = rng.random_bool(0.5);
            let pick = |rng: &mut Pcg64Mcg, list: &[&ObjectModel]| -> ObjectModel {
                list[rng.random_range(0..list.len())].clone()
            };
            let bottle = pick(&mut rng, &bottles);
            let first = if flip_first {
                pick(&mut rng, &cups_down)
            } else {
                pick(&mut rng, &cups)
            };
            let (up, down) = if second == Category::Cup {
                (&cups, &cups_down)
            } else {
                (&bowls, &bowls_down)
            };
            let other = if flip_first {
                pick(&mut rng, up)
            } else {
                pick(&mut rng, down)
            };
            let mut chosen = vec![bottle, first, other];
            chosen.shuffle(&mut rng);
            place(config, &chosen, &mut rng).map(|objects| CaseScene { index: k, objects })
        })
        .collect()
}

/// Places `models` (one view each) with the config's augmentation and noise.
fn place(
    config: &GenerateConfig,
    models: &[ObjectModel],
    rng: &mut Pcg64Mcg,
) -> Result<Vec<CaseObject>> {
    let aug = &config.augmentation;
    let uniform = |rng: &mut Pcg64Mcg, [lo, hi]: [f32; 2]| {
        if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        }
    };
    let views: Vec<usize> = models
        .iter()
        .map(|m| rng.random_range(0..m.views.len()))
        .collect();
    let centroids: Vec<Vec3> = models
        .iter()
        .zip(&views)
        .map(|(m, &v)| view_centroid(&m.views[v]))
        .collect();
    for _ in 0..aug.max_attempts {
        let placements: Vec<Placement> = models
            .iter()
            .map(|_| Placement {
                scale: uniform(rng, aug.scale),
                yaw: uniform(rng, aug.yaw_deg).to_radians(),
                translation: [0; 3].map(|_| uniform(rng, aug.translation_m)),
            })
            .collect();
        let placed: Vec<Vec3> = placements
            .iter()
            .zip(&centroids)
            .map(|(p, c)| Vec3::from(p.apply(c.to_array())))
            .collect();
        let apart = (0..placed.len()).all(|i| {
            (i + 1..placed.len())
                .all(|j| placed[i].distance(placed[j]) >= aug.min_centroid_distance_m)
        });
        if !apart {
            continue;
        }
        let objects: Vec<CaseObject> = models
            .iter()
            .zip(&views)
            .zip(&placements)
            .map(|((m, &v), p)| CaseObject {
                category: m.category,
                instance: m.name.clone(),
                upside_down: m.upside_down,
                points: noisy_placed_points(&m.views[v], p, aug, rng),
            })
            .collect();
        // Holes may empty a view: draw again rather than lose an object.
        if objects.iter().all(|o| !o.points.is_empty()) {
            return Ok(objects);
        }
    }
    Err(Error::Invalid(format!(
        "no placement of 3 objects with centroids {} m apart in {} draws (translation range {:?})",
        aug.min_centroid_distance_m, aug.max_attempts, aug.translation_m
    )))
}
