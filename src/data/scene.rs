//! Scene assembly: one or two partial views, augmented, labelled, resampled, with state
//! labels and offsets. Pure CPU and seeded, so it is tested on synthetic views.
//!
//! Scene frame: metres, gravity-aligned (+z up), the frame of the object views (which
//! are in their object frame, +z up, origin at the object centroid) after each object's
//! augmentation `p' = R_z(yaw) (scale * p) + t` (scale uniform in `augmentation.scale`,
//! yaw uniform in `augmentation.yaw_deg`, each axis of `t` uniform in
//! `augmentation.translation_m`), then optional sensor noise (holes, Gaussian jitter) on
//! the points only. The states are expressed in the same frame. With
//! `augmentation.crop_open_drawer`, an open drawer's noisy points are then cropped to
//! the box the contain chain would crop them to ([`open_drawer_crop_box`]); its
//! states keep the whole drawer's geometry.
//!
//! Offsets follow `infer::fusion` exactly: each state's position minus the centroid
//! (f64 sum of the f32 points, divided, rounded to f32) of its anchor set among the
//! final resampled points, where the role of a point is its activated flag and its
//! class is its label:
//!
//! | function | state 1 anchor | states 2, 3 anchor |
//! |----------|----------------|--------------------|
//! | grasp    | all activated points | all activated points |
//! | pour, pound | activated points labelled with the function | associated points labelled with the function |
//! | support  | associated points labelled support | activated (plate) points labelled support |
//! | none     | zeros          | zeros              |
//!
//! A draw whose anchor set is empty after resampling (e.g. a mouth hidden in the view),
//! or a grasp scene without a visible graspable part, is re-drawn with new views and
//! placements.

use glam::{DVec3, Vec3};
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::config::Augmentation;
use super::drawer::{open_drawer_box, OpenDrawerCrop};
use super::pairs::{point_class, PairType};
use super::resample::{resample_indices, Padding};
use super::states::{state_poses, ObjectGeometry, PlacedObject, Placement};
use super::{Category, Function, LabelledCloud, Part};
use crate::io::crop::CropBox;
use crate::vocab::ObjectRole;
use crate::{Error, Result};

/// One instance ready for scene assembly: its partial views and the geometry of its
/// full surface sample (the full sample itself is not kept).
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectModel {
    pub name: String,
    pub category: Category,
    /// Whether the full sample has handle points (decides a cup's grasp part).
    pub has_handle: bool,
    pub geometry: ObjectGeometry,
    pub views: Vec<LabelledCloud>,
    /// The instance turned over, mouth down (drawn by upside-down pair types only).
    pub upside_down: bool,
    /// The instance in its open state (a drawer pulled out; drawn by pair types with
    /// an open object only).
    pub open: bool,
    /// For an open drawer with `augmentation.crop_open_drawer`: how its views are
    /// cropped as the contain chain crops its scan ([`build_scene`]).
    pub crop: Option<OpenDrawerCrop>,
}

impl ObjectModel {
    /// Checks the views (non-empty, finite, one part per point).
    pub fn new(
        name: &str,
        category: Category,
        full: &LabelledCloud,
        views: Vec<LabelledCloud>,
    ) -> Result<ObjectModel> {
        let geometry = ObjectGeometry::from_cloud(full)
            .map_err(|e| Error::Invalid(format!("instance '{name}': full sample: {e}")))?;
        if views.is_empty() {
            return Err(Error::Invalid(format!("instance '{name}' has no views")));
        }
        for (v, view) in views.iter().enumerate() {
            if view.is_empty() {
                return Err(Error::Invalid(format!(
                    "instance '{name}': view {v} has no points"
                )));
            }
            ObjectGeometry::from_cloud(view)
                .map_err(|e| Error::Invalid(format!("instance '{name}': view {v}: {e}")))?;
        }
        Ok(ObjectModel {
            name: name.to_string(),
            category,
            has_handle: full.parts.contains(&Part::Handle),
            geometry,
            views,
            upside_down: false,
            open: false,
            crop: None,
        })
    }

    /// Marks the model as an upside-down instance (its views and geometry must be
    /// those of the turned-over mesh).
    pub fn with_upside_down(mut self, upside_down: bool) -> ObjectModel {
        self.upside_down = upside_down;
        self
    }

    /// Marks the model as an instance in its open state (its views and geometry must
    /// be those of the open mesh).
    pub fn with_open(mut self, open: bool) -> ObjectModel {
        self.open = open;
        self
    }

    /// Crops the views in scenes by `crop` (one closed view per view of the model).
    pub fn with_crop(mut self, crop: OpenDrawerCrop) -> Result<ObjectModel> {
        if crop.closed_views.len() != self.views.len() {
            return Err(Error::Invalid(format!(
                "instance '{}': {} closed views for the crop, {} views",
                self.name,
                crop.closed_views.len(),
                self.views.len()
            )));
        }
        self.crop = Some(crop);
        Ok(self)
    }
}

/// The box [`OpenDrawerCrop`] gives view `view` placed by `placement`: the closed
/// twin's view, the handle and the opening placed (scaled) as the scene places the
/// open drawer, the outward axis (the mesh's +y) turned by its yaw.
pub fn open_drawer_crop_box(
    crop: &OpenDrawerCrop,
    view: usize,
    placement: &Placement,
) -> Result<CropBox> {
    let closed: Vec<[f32; 3]> = crop
        .closed_views
        .get(view)
        .ok_or_else(|| Error::Invalid(format!("crop: no closed view {view}")))?
        .iter()
        .map(|p| placement.apply(*p))
        .collect();
    let handle = Vec3::from(placement.apply(crop.handle));
    let outward = glam::Quat::from_rotation_z(placement.yaw) * Vec3::Y;
    open_drawer_box(&closed, handle, outward, crop.opening_m * placement.scale)
}

const CATEGORIES: usize = Category::ALL.len();

/// The instances a split may draw from, per category (in `Category::ALL` order):
/// as they stand, upside down, and open.
#[derive(Clone, Debug, Default)]
pub struct Candidates<'a> {
    pub per_category: [Vec<&'a ObjectModel>; CATEGORIES],
    pub upside_down: [Vec<&'a ObjectModel>; CATEGORIES],
    pub open: [Vec<&'a ObjectModel>; CATEGORIES],
}

impl<'a> Candidates<'a> {
    pub fn from_models(models: impl IntoIterator<Item = &'a ObjectModel>) -> Self {
        let mut out = Candidates::default();
        for m in models {
            let lists = if m.upside_down {
                &mut out.upside_down
            } else if m.open {
                &mut out.open
            } else {
                &mut out.per_category
            };
            lists[m.category.id() as usize].push(m);
        }
        out
    }
    fn of(&self, category: Category, upside_down: bool, open: bool) -> Result<&[&'a ObjectModel]> {
        let (list, how) = if upside_down {
            (&self.upside_down[category.id() as usize], "upside-down ")
        } else if open {
            (&self.open[category.id() as usize], "open ")
        } else {
            (&self.per_category[category.id() as usize], "")
        };
        if list.is_empty() {
            Err(Error::Invalid(format!(
                "no {how}{category} instance to draw from in this split"
            )))
        } else {
            Ok(list)
        }
    }
}

/// How a scene is assembled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneConfig {
    pub num_points: usize,
    pub padding: Padding,
    pub augmentation: Augmentation,
}

/// One labelled scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub pair_type: PairType,
    /// `[x, y, z, activated]` per point (`num_points` of them).
    pub points: Vec<[f32; 4]>,
    /// Function class id per point.
    pub labels: Vec<u8>,
    pub states: [[f32; 7]; 3],
    pub offsets: [[f32; 7]; 3],
    /// Category ids of the activated and associated object (255: none).
    pub objects: [u8; 2],
    /// `first+second` instance names (second empty for single objects).
    pub instances: String,
    /// Index of the view used per object.
    pub views: Vec<usize>,
    pub placements: Vec<Placement>,
}

impl Scene {
    /// The built-in function whose rules the scene follows (its class id, which may
    /// be an added class, is `pair_type.class_id()`).
    pub fn function(&self) -> Function {
        self.pair_type.function
    }
}

/// Centroid of the points of `role` (by activated flag, as `infer::fusion` decides
/// it) whose label is `class` (`None`: any), computed as the fusion does.
pub fn anchor_centroid(
    points: &[[f32; 4]],
    labels: &[u8],
    role: ObjectRole,
    class: Option<Function>,
) -> Option<[f32; 3]> {
    anchor_centroid_of(points, labels, role, class.map(Function::class_id))
}

/// [`anchor_centroid`] for a class id (a class added after the built-in ones anchors
/// on its own label).
pub fn anchor_centroid_of(
    points: &[[f32; 4]],
    labels: &[u8],
    role: ObjectRole,
    class: Option<u8>,
) -> Option<[f32; 3]> {
    let mut sum = DVec3::ZERO;
    let mut n = 0usize;
    for (p, &l) in points.iter().zip(labels) {
        let r = if p[3] >= 0.5 {
            ObjectRole::Activated
        } else {
            ObjectRole::Associated
        };
        if r == role && class.is_none_or(|c| c == l) {
            sum += Vec3::new(p[0], p[1], p[2]).as_dvec3();
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64).as_vec3().to_array())
}

/// The anchor set of state `index` (0..3) for `function`: role and class (module table).
pub fn anchor(function: Function, index: usize) -> Option<(ObjectRole, Option<Function>)> {
    use ObjectRole::{Activated, Associated};
    match function {
        Function::NoFunction => None,
        Function::Grasp => Some((Activated, None)),
        Function::Pour | Function::Pound => Some((
            if index == 0 { Activated } else { Associated },
            Some(function),
        )),
        Function::Support => Some((
            if index == 0 { Associated } else { Activated },
            Some(function),
        )),
    }
}

fn uniform(rng: &mut Pcg64Mcg, [lo, hi]: [f32; 2]) -> f32 {
    if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    }
}

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut Pcg64Mcg) -> f32 {
    let u1: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
    let u2: f32 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Which points of `view` survive `aug.holes` holes (all when there are none): each
/// hole is a ball of radius uniform in `aug.hole_radius_m` about a random view point.
fn hole_mask(view: &LabelledCloud, aug: &Augmentation, rng: &mut Pcg64Mcg) -> Vec<bool> {
    let mut kept = vec![true; view.points.len()];
    for _ in 0..aug.holes {
        let centre = Vec3::from(view.points[rng.random_range(0..view.points.len())]);
        let r = uniform(rng, aug.hole_radius_m);
        for (k, p) in kept.iter_mut().zip(&view.points) {
            if Vec3::from(*p).distance_squared(centre) <= r * r {
                *k = false;
            }
        }
    }
    kept
}

/// The points of `view` as a scene shows them: placed by `placement`, then the
/// sensor noise of `aug` (holes, Gaussian jitter), as [`build_scene`] applies them.
/// For assembling test scenes outside the pair types (e.g. three objects).
pub fn noisy_placed_points(
    view: &LabelledCloud,
    placement: &Placement,
    aug: &Augmentation,
    rng: &mut Pcg64Mcg,
) -> Vec<[f32; 3]> {
    let kept = hole_mask(view, aug, rng);
    let mut out = Vec::with_capacity(view.points.len());
    for (p, _) in view.points.iter().zip(&kept).filter(|(_, k)| **k) {
        let [mut x, mut y, mut z] = placement.apply(*p);
        if aug.jitter_m > 0.0 {
            x += aug.jitter_m * gaussian(rng);
            y += aug.jitter_m * gaussian(rng);
            z += aug.jitter_m * gaussian(rng);
        }
        out.push([x, y, z]);
    }
    out
}

/// Centroid of a view's points (f64 sum).
pub fn view_centroid(view: &LabelledCloud) -> Vec3 {
    let mut sum = DVec3::ZERO;
    for p in &view.points {
        sum += Vec3::from(*p).as_dvec3();
    }
    (sum / view.points.len().max(1) as f64).as_vec3()
}

/// Builds one scene of `pair` from `candidates`; deterministic for `seed`.
pub fn build_scene(
    pair: &PairType,
    candidates: &Candidates<'_>,
    config: &SceneConfig,
    seed: u64,
) -> Result<Scene> {
    let aug = &config.augmentation;
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let categories: Vec<(Category, ObjectRole)> =
        std::iter::once((pair.activated, ObjectRole::Activated))
            .chain(pair.associated.map(|c| (c, ObjectRole::Associated)))
            .collect();
    let pools = categories
        .iter()
        .map(|&(c, role)| candidates.of(c, pair.is_upside_down(role), pair.is_open(role)))
        .collect::<Result<Vec<_>>>()?;
    for _ in 0..aug.max_attempts {
        let mut chosen = Vec::with_capacity(2);
        for pool in &pools {
            let model = pool[rng.random_range(0..pool.len())];
            let view = rng.random_range(0..model.views.len());
            chosen.push((model, view));
        }
        let scales: Vec<f32> = chosen
            .iter()
            .map(|_| uniform(&mut rng, aug.scale))
            .collect();
        let yaws: Vec<f32> = chosen
            .iter()
            .map(|_| uniform(&mut rng, aug.yaw_deg).to_radians())
            .collect();
        let centroids: Vec<Vec3> = chosen
            .iter()
            .map(|(m, v)| view_centroid(&m.views[*v]))
            .collect();
        let mut placements = None;
        for _ in 0..aug.max_attempts {
            let candidate: Vec<Placement> = scales
                .iter()
                .zip(&yaws)
                .map(|(&scale, &yaw)| Placement {
                    scale,
                    yaw,
                    translation: [0; 3].map(|_| uniform(&mut rng, aug.translation_m)),
                })
                .collect();
            let far_enough = candidate.len() < 2 || {
                let a = Vec3::from(candidate[0].apply(centroids[0].to_array()));
                let b = Vec3::from(candidate[1].apply(centroids[1].to_array()));
                a.distance(b) >= aug.min_centroid_distance_m
            };
            if far_enough {
                placements = Some(candidate);
                break;
            }
        }
        let Some(placements) = placements else {
            return Err(Error::Invalid(format!(
                "{}: no placement with centroids {} m apart in {} draws (translation range {:?})",
                pair.name(),
                aug.min_centroid_distance_m,
                aug.max_attempts,
                aug.translation_m
            )));
        };

        let mut all_points = Vec::new();
        let mut all_labels = Vec::new();
        let mut per_object = Vec::with_capacity(2);
        for (k, ((model, view), placement)) in chosen.iter().zip(&placements).enumerate() {
            let role = if k == 0 {
                ObjectRole::Activated
            } else {
                ObjectRole::Associated
            };
            let flag = if k == 0 { 1.0 } else { 0.0 };
            let cloud = &model.views[*view];
            let kept = hole_mask(cloud, aug, &mut rng);
            // After the noise, as the chain crops the scan it gets.
            let crop = match (&model.crop, aug.crop_open_drawer) {
                (Some(c), true) => Some(
                    open_drawer_crop_box(c, *view, placement)
                        .map_err(|e| Error::Invalid(format!("{}: {e}", model.name)))?,
                ),
                _ => None,
            };
            for ((p, part), _) in cloud
                .points
                .iter()
                .zip(&cloud.parts)
                .zip(&kept)
                .filter(|(_, k)| **k)
            {
                let [mut x, mut y, mut z] = placement.apply(*p);
                if aug.jitter_m > 0.0 {
                    x += aug.jitter_m * gaussian(&mut rng);
                    y += aug.jitter_m * gaussian(&mut rng);
                    z += aug.jitter_m * gaussian(&mut rng);
                }
                if crop.is_some_and(|b| !b.contains([x, y, z])) {
                    continue;
                }
                all_points.push([x, y, z, flag]);
                all_labels.push(point_class(
                    pair,
                    role,
                    model.category,
                    *part,
                    model.has_handle,
                ));
            }
            per_object.push(all_points.len() - per_object.iter().sum::<usize>());
        }
        // Holes (or the crop) may empty a view: re-draw rather than lose an object.
        if per_object.contains(&0) {
            continue;
        }
        let indices = resample_indices(
            all_points.len(),
            config.num_points,
            config.padding,
            rng.random::<u64>(),
        )?;
        let points: Vec<[f32; 4]> = indices
            .iter()
            .map(|i| i.map_or([0.0; 4], |i| all_points[i]))
            .collect();
        let labels: Vec<u8> = indices
            .iter()
            .map(|i| i.map_or(Function::NoFunction.class_id(), |i| all_labels[i]))
            .collect();

        let placed: Vec<PlacedObject<'_>> = chosen
            .iter()
            .zip(&placements)
            .map(|((m, _), p)| PlacedObject {
                category: m.category,
                has_handle: m.has_handle,
                geometry: &m.geometry,
                placement: *p,
            })
            .collect();
        let states = state_poses(pair, &placed, aug.pour_approach).map_err(|e| {
            let names: Vec<&str> = chosen.iter().map(|(m, _)| m.name.as_str()).collect();
            Error::Invalid(format!("{} ({}): {e}", pair.name(), names.join("+")))
        })?;
        let mut offsets = states;
        let mut complete = true;
        for (i, offset) in offsets.iter_mut().enumerate() {
            if let Some((role, class)) = anchor(pair.function, i) {
                let class = class.map(|_| pair.class_id());
                match anchor_centroid_of(&points, &labels, role, class) {
                    Some(c) => (0..3).for_each(|d| offset[d] -= c[d]),
                    None => complete = false,
                }
            }
        }
        // A grasp scene must show its graspable part (a hidden cup handle is re-drawn).
        let labelled = pair.function == Function::NoFunction || labels.contains(&pair.class_id());
        if !complete || !labelled {
            continue;
        }
        let objects = [pair.activated.id(), pair.associated.map_or(255, |c| c.id())];
        let instances = format!(
            "{}+{}",
            chosen[0].0.name,
            chosen.get(1).map_or("", |(m, _)| m.name.as_str())
        );
        return Ok(Scene {
            pair_type: *pair,
            points,
            labels,
            states,
            offsets,
            objects,
            instances,
            views: chosen.iter().map(|(_, v)| *v).collect(),
            placements,
        });
    }
    Err(Error::Invalid(format!(
        "{}: every one of {} draws left a state's anchor part without points (is the function part visible in the views?)",
        pair.name(),
        aug.max_attempts
    )))
}

/// Turns a scene by `angle` radians about the vertical axis through `centre` (x, y):
/// points (`[x, y, z, flag]`), state poses and offsets together, so the labels keep
/// their relation to the parts. Offsets turn as vectors (their anchors turn with the
/// points); quaternions are conjugated, since they are rotations relative to each
/// object's placed pose expressed in the scene frame, except with `hand_orientation`
/// (a grasp scene, whose states are the hand's orientation in the scene frame), where
/// they are turned from the left. All-zero states (no function) stay zero.
pub fn rotate_about_vertical(
    points: &mut [[f32; 4]],
    states: &mut [[f32; 7]],
    offsets: &mut [[f32; 7]],
    centre: [f32; 2],
    angle: f32,
    hand_orientation: bool,
) {
    let r = glam::Quat::from_rotation_z(angle);
    let c = Vec3::new(centre[0], centre[1], 0.0);
    for p in points.iter_mut() {
        let q = r * (Vec3::new(p[0], p[1], p[2]) - c) + c;
        p[..3].copy_from_slice(&q.to_array());
    }
    let turn_quaternion = |s: &mut [f32; 7]| {
        let q = glam::Quat::from_xyzw(s[3], s[4], s[5], s[6]);
        if q.length_squared() > 0.0 {
            let turned = if hand_orientation {
                r * q
            } else {
                r * q * r.conjugate()
            };
            let mut t = turned.normalize();
            if t.w < 0.0 {
                t = -t;
            }
            s[3..].copy_from_slice(&t.to_array());
        }
    };
    for s in states.iter_mut() {
        if s.iter().all(|v| *v == 0.0) {
            continue;
        }
        let q = r * (Vec3::new(s[0], s[1], s[2]) - c) + c;
        s[..3].copy_from_slice(&q.to_array());
        turn_quaternion(s);
    }
    for o in offsets.iter_mut() {
        if o.iter().all(|v| *v == 0.0) {
            continue;
        }
        let q = r * Vec3::new(o[0], o[1], o[2]);
        o[..3].copy_from_slice(&q.to_array());
        turn_quaternion(o);
    }
}
