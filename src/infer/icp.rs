//! The paper's ICP estimation baseline (Sec. IV-D, Table III): each input object is
//! registered by rigid ICP against the same-role object of every relevant training
//! sample (same pair type), the sample that fits best is kept, and its state labels
//! are carried over through the found transforms.
//!
//! Registration ([`register`]) maps a *source* cloud (the training object) onto a
//! *target* cloud (the input object, [`IcpTarget`], whose k-d tree and normals are
//! built once and shared by all samples):
//! - start: the source centroid on the target centroid, turned about the vertical
//!   axis through it by each of [`IcpOptions::yaw_starts`] evenly spaced yaws; the
//!   objects in the data are turned by any yaw in 0-360 deg, and ICP from a single
//!   start only finds the nearest local minimum. Each start runs
//!   [`IcpOptions::start_iterations`]; the best continues to
//!   [`IcpOptions::max_iterations`].
//! - step: nearest target point per source point (`kiddo`), pairs farther than
//!   [`IcpOptions::max_correspondence_m`] dropped; point-to-point (Kabsch, SVD) or
//!   point-to-plane (linearised, target normals by PCA of k neighbours).
//! - fitness ([`Fitness`]): the inlier ratio, the mean squared distance of the
//!   inliers, and one score to rank by, the mean over all source points of the squared
//!   distance clamped at the correspondence limit (`ratio * mse + (1 - ratio) * c^2`):
//!   lower is better, and a source that only partly overlaps pays for what is left out.
//!   The paper ranks by the sum of squared distances; the clamp keeps one far outlier
//!   from deciding the ranking.
//!
//! The registration is rigid (no scale): the data scales objects by 0.8-1.2, so a
//! training object of another size never fits exactly, as in the paper.
//!
//! Transfer ([`estimate`]): states are stored in the scene frame, positions absolute
//! and orientations as rotations relative to the placed object, expressed in the scene
//! frame (docs/state-labels.md). So a state anchored on an object moves with that
//! object's transform `T = (R, t)` as `(R p + t, R q R^-1)`: S1 with the moving
//! object's transform, S2 and S3 with the other object's. A grasp state is an absolute
//! hand pose and moves as `T * G`.

use std::collections::{BTreeMap, BinaryHeap};
use std::num::NonZero;
use std::path::Path;

use glam::{Mat3, Quat, Vec3};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

use super::fusion::ObjectRole;
use super::{Function, Pose};
use crate::data::pairs::PairType;
use crate::data::resample::is_pad;
use crate::data::shard::{read_shard, split_files, Split, POSE_LEN, STATES};

/// Why a registration could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IcpError {
    #[error("{what}: the cloud has no points")]
    Empty { what: String },
    #[error("{what}: point {index} = {point:?} is not finite")]
    NonFinite {
        what: String,
        index: usize,
        point: [f32; 3],
    },
    #[error("ICP options: {0}")]
    Options(String),
    #[error("{what}: state {state} {values:?} is not a pose")]
    BadState {
        what: String,
        state: usize,
        values: [f32; 7],
    },
    #[error("no training samples of pair type {pair} to register against")]
    NoSamples { pair: String },
}

impl From<IcpError> for crate::Error {
    fn from(e: IcpError) -> Self {
        crate::Error::Invalid(e.to_string())
    }
}

/// Registration parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOptions {
    /// Iterations of the best start after the start round (default 30).
    pub max_iterations: usize,
    /// Iterations of every yaw start before the best is picked (default 8).
    pub start_iterations: usize,
    /// Pairs farther apart are not correspondences; also the clamp of the score,
    /// metres (default 0.05).
    pub max_correspondence_m: f32,
    /// Initial yaws, evenly spaced over 360 deg (default 8; 1 = the centroid start only).
    pub yaw_starts: usize,
    /// Point-to-plane steps (target normals) instead of point-to-point (default true).
    pub point_to_plane: bool,
    /// Neighbours of the PCA normal estimate (default 10).
    pub normal_neighbours: usize,
    /// Source clouds are thinned (evenly by index) to at most this many points
    /// (default 300): the cost is linear in it.
    pub max_source_points: usize,
    /// An update moving no point farther than this ends the iterations, metres
    /// (default 1e-5).
    pub converged_m: f32,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions {
            max_iterations: 30,
            start_iterations: 8,
            max_correspondence_m: 0.05,
            yaw_starts: 8,
            point_to_plane: true,
            normal_neighbours: 10,
            max_source_points: 300,
            converged_m: 1e-5,
        }
    }
}

impl IcpOptions {
    pub fn validate(&self) -> Result<(), IcpError> {
        let bad = |m: &str| Err(IcpError::Options(m.to_string()));
        if !(self.max_correspondence_m.is_finite() && self.max_correspondence_m > 0.0) {
            return bad("max_correspondence_m must be finite and > 0");
        }
        if !(self.converged_m.is_finite() && self.converged_m >= 0.0) {
            return bad("converged_m must be finite and >= 0");
        }
        if self.yaw_starts == 0 {
            return bad("yaw_starts must be at least 1");
        }
        if self.max_source_points < 3 {
            return bad("max_source_points must be at least 3");
        }
        if self.point_to_plane && self.normal_neighbours < 3 {
            return bad("normal_neighbours must be at least 3 for point-to-plane");
        }
        Ok(())
    }
}

/// How well a registered source fits its target (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Fitness {
    /// Share of source points with a target point within the correspondence limit.
    pub inlier_ratio: f32,
    /// Mean squared distance of those points, m^2 (0 without inliers).
    pub inlier_mse_m2: f32,
    /// Mean squared distance clamped at the limit, m^2: the ranking score, lower is better.
    pub score_m2: f32,
}

/// One registration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Registration {
    /// Maps source points onto the target (`target ~ transform * source`).
    pub transform: Pose,
    pub fitness: Fitness,
    /// The initial yaw that won, radians.
    pub start_yaw_rad: f32,
    /// Iterations run for the winning start (start round included).
    pub iterations: usize,
}

fn check_cloud(points: &[[f32; 3]], what: &str) -> Result<(), IcpError> {
    if points.is_empty() {
        return Err(IcpError::Empty {
            what: what.to_string(),
        });
    }
    if let Some((index, p)) = points
        .iter()
        .enumerate()
        .find(|(_, p)| !p.iter().all(|v| v.is_finite()))
    {
        return Err(IcpError::NonFinite {
            what: what.to_string(),
            index,
            point: *p,
        });
    }
    Ok(())
}

fn centroid(points: &[Vec3]) -> Vec3 {
    let sum: glam::DVec3 = points.iter().map(|p| p.as_dvec3()).sum();
    (sum / points.len().max(1) as f64).as_vec3()
}

/// The input side of registrations: points, their k-d tree and (for point-to-plane)
/// normals, built once.
pub struct IcpTarget {
    points: Vec<Vec3>,
    tree: ImmutableKdTree<f32, 3>,
    normals: Vec<Vec3>,
    centroid: Vec3,
}

impl IcpTarget {
    /// Errors on an empty cloud or a non-finite point; `what` names the cloud.
    pub fn new(points: &[[f32; 3]], options: &IcpOptions, what: &str) -> Result<Self, IcpError> {
        options.validate()?;
        check_cloud(points, what)?;
        let tree = ImmutableKdTree::new_from_slice(points);
        let pts: Vec<Vec3> = points.iter().map(|p| Vec3::from_array(*p)).collect();
        let normals = if options.point_to_plane {
            let k = options.normal_neighbours.min(pts.len());
            pts.iter().map(|p| pca_normal(&tree, &pts, *p, k)).collect()
        } else {
            Vec::new()
        };
        Ok(IcpTarget {
            centroid: centroid(&pts),
            points: pts,
            tree,
            normals,
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The PCA normal of every point (empty unless built for point-to-plane).
    pub fn normals(&self) -> &[Vec3] {
        &self.normals
    }
}

/// The eigenvector of the smallest eigenvalue of the neighbourhood's covariance
/// (+z where the neighbourhood is degenerate).
fn pca_normal(tree: &ImmutableKdTree<f32, 3>, points: &[Vec3], p: Vec3, k: usize) -> Vec3 {
    let Some(k) = NonZero::new(k) else {
        return Vec3::Z;
    };
    let near = tree.nearest_n::<SquaredEuclidean>(&p.to_array(), k);
    let idx: Vec<usize> = near.iter().map(|n| n.item as usize).collect();
    let c = idx
        .iter()
        .map(|&i| points[i].as_dvec3())
        .sum::<glam::DVec3>()
        / idx.len() as f64;
    let mut cov = Matrix3::<f64>::zeros();
    for &i in &idx {
        let d = points[i].as_dvec3() - c;
        let v = Vector3::new(d.x, d.y, d.z);
        cov += v * v.transpose();
    }
    let eig = cov.symmetric_eigen();
    let (j, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold(
            (0, f64::INFINITY),
            |b, (j, &l)| if l < b.1 { (j, l) } else { b },
        );
    let n = eig.eigenvectors.column(j);
    let n = Vec3::new(n[0] as f32, n[1] as f32, n[2] as f32);
    if n.is_finite() && n.length_squared() > 0.5 {
        n.normalize()
    } else {
        Vec3::Z
    }
}

/// Evenly spaced (by index) subset of at most `max` points.
fn thin(points: &[[f32; 3]], max: usize) -> Vec<Vec3> {
    let n = points.len();
    let take = n.min(max);
    (0..take)
        .map(|i| Vec3::from_array(points[i * n / take]))
        .collect()
}

/// Correspondences of the moved source and the fitness at `t`.
fn correspond(
    source: &[Vec3],
    t: &Pose,
    target: &IcpTarget,
    c2: f32,
    pairs: &mut Vec<(Vec3, usize)>,
) -> Fitness {
    pairs.clear();
    let mut inlier = 0f64;
    let mut clamped = 0f64;
    for p in source {
        let moved = t.transform_point(*p);
        let nn = target
            .tree
            .nearest_one::<SquaredEuclidean>(&moved.to_array());
        if nn.distance <= c2 {
            inlier += f64::from(nn.distance);
            clamped += f64::from(nn.distance);
            pairs.push((moved, nn.item as usize));
        } else {
            clamped += f64::from(c2);
        }
    }
    let n = source.len().max(1) as f64;
    Fitness {
        inlier_ratio: (pairs.len() as f64 / n) as f32,
        inlier_mse_m2: if pairs.is_empty() {
            0.0
        } else {
            (inlier / pairs.len() as f64) as f32
        },
        score_m2: (clamped / n) as f32,
    }
}

fn rotation_to_quat(r: &Matrix3<f64>) -> Quat {
    let col = |j: usize| Vec3::new(r[(0, j)] as f32, r[(1, j)] as f32, r[(2, j)] as f32);
    Quat::from_mat3(&Mat3::from_cols(col(0), col(1), col(2))).normalize()
}

/// Kabsch: the rigid motion best mapping the moved source points onto their matches.
fn point_step(pairs: &[(Vec3, usize)], target: &IcpTarget) -> Option<Pose> {
    if pairs.len() < 3 {
        return None;
    }
    let n = pairs.len() as f64;
    let (mut ps, mut qs) = (glam::DVec3::ZERO, glam::DVec3::ZERO);
    for (p, j) in pairs {
        ps += p.as_dvec3();
        qs += target.points[*j].as_dvec3();
    }
    let (pc, qc) = (ps / n, qs / n);
    let mut h = Matrix3::<f64>::zeros();
    for (p, j) in pairs {
        let a = p.as_dvec3() - pc;
        let b = target.points[*j].as_dvec3() - qc;
        h += Vector3::new(a.x, a.y, a.z) * Vector3::new(b.x, b.y, b.z).transpose();
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let v = v_t.transpose();
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let q = rotation_to_quat(&r);
    if !q.is_finite() {
        return None;
    }
    let t = qc.as_vec3() - q * pc.as_vec3();
    Some(Pose {
        position: t,
        orientation: q,
    })
}

/// Linearised point-to-plane step: minimises sum ((p + w x p + t - q) . n)^2 over the
/// small rotation `w` and the translation `t`.
fn plane_step(pairs: &[(Vec3, usize)], target: &IcpTarget) -> Option<Pose> {
    if pairs.len() < 6 {
        return None;
    }
    let mut ata = Matrix6::<f64>::zeros();
    let mut atb = Vector6::<f64>::zeros();
    for (p, j) in pairs {
        let n = target.normals[*j].as_dvec3();
        let p = p.as_dvec3();
        let q = target.points[*j].as_dvec3();
        let c = p.cross(n);
        let a = Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z);
        let b = (q - p).dot(n);
        ata += a * a.transpose();
        atb += a * b;
    }
    // A little damping keeps directions the normals do not constrain (a flat or
    // cylindrical patch) from running off.
    let damping = 1e-6 * ata.trace().max(1e-12) / 6.0;
    ata += Matrix6::identity() * damping;
    let x = ata.cholesky()?.solve(&atb);
    let w = Vec3::new(x[0] as f32, x[1] as f32, x[2] as f32);
    let t = Vec3::new(x[3] as f32, x[4] as f32, x[5] as f32);
    if !(w.is_finite() && t.is_finite()) {
        return None;
    }
    Some(Pose {
        position: t,
        orientation: Quat::from_scaled_axis(w),
    })
}

/// Iterates from `start`; returns the best pose seen, its fitness and the iterations run.
fn iterate(
    source: &[Vec3],
    radius: f32,
    target: &IcpTarget,
    start: Pose,
    iterations: usize,
    options: &IcpOptions,
) -> (Pose, Fitness, usize) {
    let c2 = options.max_correspondence_m * options.max_correspondence_m;
    let mut pairs = Vec::with_capacity(source.len());
    let mut t = start;
    let mut best = (t, correspond(source, &t, target, c2, &mut pairs));
    let mut run = 0;
    while run < iterations {
        let step = if options.point_to_plane {
            plane_step(&pairs, target).or_else(|| point_step(&pairs, target))
        } else {
            point_step(&pairs, target)
        };
        let Some(step) = step else { break };
        t = step * t;
        run += 1;
        let fit = correspond(source, &t, target, c2, &mut pairs);
        if fit.score_m2 < best.1.score_m2 {
            best = (t, fit);
        }
        let moved =
            step.position.length() + step.orientation.angle_between(Quat::IDENTITY) * radius;
        if moved <= options.converged_m {
            break;
        }
    }
    (best.0, best.1, run)
}

/// Registers `source` onto `target` (see the module docs); `what` names the source.
pub fn register(
    source: &[[f32; 3]],
    target: &IcpTarget,
    options: &IcpOptions,
    what: &str,
) -> Result<Registration, IcpError> {
    options.validate()?;
    check_cloud(source, what)?;
    let src = thin(source, options.max_source_points);
    let sc = centroid(&src);
    let radius = src.iter().map(|p| (*p - sc).length()).fold(0.0, f32::max);
    let starts: Vec<(f32, (Pose, Fitness, usize))> = (0..options.yaw_starts)
        .map(|k| {
            let yaw = std::f32::consts::TAU * k as f32 / options.yaw_starts as f32;
            let q = Quat::from_rotation_z(yaw);
            let start = Pose {
                position: target.centroid - q * sc,
                orientation: q,
            };
            let iters = if options.yaw_starts == 1 {
                0
            } else {
                options.start_iterations
            };
            (yaw, iterate(&src, radius, target, start, iters, options))
        })
        .collect();
    let (yaw, (pose, _, first)) = starts
        .into_iter()
        .min_by(|a, b| a.1 .1.score_m2.total_cmp(&b.1 .1.score_m2))
        .unwrap_or((0.0, (Pose::IDENTITY, Fitness::worst(), 0)));
    let (pose, fitness, more) =
        iterate(&src, radius, target, pose, options.max_iterations, options);
    Ok(Registration {
        transform: pose,
        fitness,
        start_yaw_rad: yaw,
        iterations: first + more,
    })
}

impl Fitness {
    fn worst() -> Fitness {
        Fitness {
            inlier_ratio: 0.0,
            inlier_mse_m2: 0.0,
            score_m2: f32::INFINITY,
        }
    }
}

/// A state anchored on an object, carried by that object's transform: the position
/// moves, the orientation (a rotation relative to the placed object, in scene axes)
/// is conjugated.
pub fn carry_state(t: &Pose, state: &Pose) -> Pose {
    Pose {
        position: t.transform_point(state.position),
        orientation: (t.orientation * state.orientation * t.orientation.conjugate()).normalize(),
    }
}

/// One training sample of the library.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpSample {
    /// Scene index within its split.
    pub scene: usize,
    /// Points of the activated and the associated object (empty when absent).
    pub objects: [Vec<[f32; 3]>; 2],
    /// S1, S2, S3 as stored (scene frame).
    pub states: [[f32; POSE_LEN]; STATES],
}

/// Training samples per pair type, a deterministic draw of at most `per_pair` each.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpLibrary {
    pub split: Split,
    pub per_pair: usize,
    samples: BTreeMap<u8, Vec<IcpSample>>,
}

/// SplitMix64: a fixed, seedable rank for the draw.
fn rank(seed: u64, scene: usize) -> u64 {
    let mut z = seed
        .wrapping_add(0x9e37_79b9_7f4a_7c15)
        .wrapping_add((scene as u64).wrapping_mul(0xbf58_476d_1ce4_e5b9));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Splits a scene's `[x, y, z, activated]` points by the activated flag; zero pad
/// points ([`crate::data::resample::Padding::Zeros`]) belong to neither object.
pub fn split_objects(points: &[f32]) -> [Vec<[f32; 3]>; 2] {
    let mut clouds = [Vec::new(), Vec::new()];
    for p in points.chunks_exact(4).filter(|p| !is_pad(p)) {
        clouds[usize::from(p[3] < 0.5)].push([p[0], p[1], p[2]]);
    }
    clouds
}

impl IcpLibrary {
    /// Reads the split's shards one at a time and keeps, per pair type, the
    /// `per_pair` scenes of lowest rank under `seed` (so the draw does not depend on
    /// the shard layout, and only the kept scenes stay in memory).
    pub fn load(dir: &Path, split: Split, per_pair: usize, seed: u64) -> crate::Result<Self> {
        if per_pair == 0 {
            return Err(crate::Error::Invalid(
                "--icp-samples must be at least 1 (training samples per pair type)".into(),
            ));
        }
        let files = split_files(dir, split)?;
        if files.is_empty() {
            return Err(crate::Error::Invalid(format!(
                "{}: no {} shards for the ICP baseline's training samples",
                dir.display(),
                split.name()
            )));
        }
        let mut heaps: BTreeMap<u8, BinaryHeap<(u64, usize)>> = BTreeMap::new();
        let mut kept: BTreeMap<usize, IcpSample> = BTreeMap::new();
        for (_, path) in files {
            let shard = read_shard(&path, Some(split))?;
            let set = &shard.scenes;
            let n = set.num_points;
            for i in 0..set.len() {
                let scene = shard.info.first_scene + i;
                let pair = shard.extras.pair_types.get(i).copied().unwrap_or(255);
                let heap = heaps.entry(pair).or_default();
                let r = rank(seed, scene);
                if heap.len() >= per_pair && heap.peek().is_some_and(|top| top.0 <= r) {
                    continue;
                }
                heap.push((r, scene));
                if heap.len() > per_pair {
                    if let Some((_, out)) = heap.pop() {
                        kept.remove(&out);
                    }
                }
                let s = &set.states[i * STATES * POSE_LEN..(i + 1) * STATES * POSE_LEN];
                let mut states = [[0f32; POSE_LEN]; STATES];
                for (k, st) in states.iter_mut().enumerate() {
                    st.copy_from_slice(&s[k * POSE_LEN..(k + 1) * POSE_LEN]);
                }
                kept.insert(
                    scene,
                    IcpSample {
                        scene,
                        objects: split_objects(&set.points[i * n * 4..(i + 1) * n * 4]),
                        states,
                    },
                );
            }
        }
        let mut samples: BTreeMap<u8, Vec<IcpSample>> = BTreeMap::new();
        for (pair, heap) in heaps {
            let mut scenes: Vec<usize> = heap.into_iter().map(|(_, s)| s).collect();
            scenes.sort_unstable();
            samples.insert(pair, scenes.iter().filter_map(|s| kept.remove(s)).collect());
        }
        Ok(IcpLibrary {
            split,
            per_pair,
            samples,
        })
    }

    /// The kept samples of a pair type id (empty if none).
    pub fn samples(&self, pair: u8) -> &[IcpSample] {
        self.samples.get(&pair).map_or(&[], |v| v.as_slice())
    }

    /// Kept samples over all pair types.
    pub fn len(&self) -> usize {
        self.samples.values().map(Vec::len).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The best training sample for an input and the states carried over from it.
#[derive(Debug, Clone, PartialEq)]
pub struct IcpEstimate {
    pub pair: PairType,
    /// The moving object (docs/state-labels.md).
    pub moving: ObjectRole,
    /// Scene index of the sample in the library's split.
    pub sample: usize,
    /// Per input object (activated, then associated): sample object -> input object.
    pub transforms: Vec<Pose>,
    pub fitness: Vec<Fitness>,
    /// S1, S2, S3 carried into the input's frame.
    pub states: Vec<Pose>,
    /// Samples registered (those with every object present).
    pub searched: usize,
}

fn sample_pose(v: &[f32; 7], what: &str, state: usize) -> Result<Pose, IcpError> {
    Pose::from_array7(v, what).map_err(|_| IcpError::BadState {
        what: what.to_string(),
        state: state + 1,
        values: *v,
    })
}

/// Registers the input objects (`targets`: activated, then associated for pairs)
/// against every sample of `pair` in the library, keeps the sample of the lowest
/// summed score and carries its states over (see the module docs).
pub fn estimate(
    library: &IcpLibrary,
    pair: PairType,
    targets: &[&IcpTarget],
    options: &IcpOptions,
) -> crate::Result<IcpEstimate> {
    options.validate()?;
    let moving = pair.moving_object().ok_or_else(|| {
        crate::Error::Invalid(format!("{}: no function, nothing to estimate", pair.name()))
    })?;
    let want = if pair.associated.is_some() { 2 } else { 1 };
    if targets.len() != want {
        return Err(crate::Error::Invalid(format!(
            "{}: {} input objects, the pair type has {want}",
            pair.name(),
            targets.len()
        )));
    }
    let samples = library.samples(pair.id());
    let mut best: Option<(f32, &IcpSample, Vec<Registration>)> = None;
    let mut searched = 0;
    for sample in samples {
        if sample.objects[..want].iter().any(Vec::is_empty) {
            continue;
        }
        searched += 1;
        let mut regs = Vec::with_capacity(want);
        for (k, target) in targets.iter().enumerate() {
            regs.push(register(
                &sample.objects[k],
                target,
                options,
                &format!("training scene {} object {k}", sample.scene),
            )?);
        }
        let score: f32 = regs.iter().map(|r| r.fitness.score_m2).sum();
        if best.as_ref().is_none_or(|b| score < b.0) {
            best = Some((score, sample, regs));
        }
    }
    let Some((_, sample, regs)) = best else {
        return Err(IcpError::NoSamples { pair: pair.name() }.into());
    };
    let what = format!("training scene {}", sample.scene);
    let raw: Vec<Pose> = (0..STATES)
        .map(|k| sample_pose(&sample.states[k], &what, k))
        .collect::<Result<_, _>>()?;
    let m = usize::from(moving == ObjectRole::Associated);
    let states = if pair.function == Function::Grasp {
        raw.iter().map(|s| regs[0].transform * *s).collect()
    } else {
        let other = &regs[1 - m].transform;
        vec![
            carry_state(&regs[m].transform, &raw[0]),
            carry_state(other, &raw[1]),
            carry_state(other, &raw[2]),
        ]
    };
    Ok(IcpEstimate {
        pair,
        moving,
        sample: sample.scene,
        transforms: regs.iter().map(|r| r.transform).collect(),
        fitness: regs.iter().map(|r| r.fitness).collect(),
        states,
        searched,
    })
}
