//! Fusion of the two network heads (paper Sec. III-C): a logic module, not trained.
//!
//! # Function decision
//! Every finite point is counted under its predicted class ([`ClassCounts`], reported as
//! the confidence). With two objects in the cloud, the function class (not
//! [`Function::NoFunction`]) with the most points wins (ties go to the lower class id);
//! if it has fewer than [`FusionConfig::min_function_points`] points (default 100) the
//! decision is [`Function::NoFunction`]. With a single object (one of the two roles has no
//! points) the decision is always [`Function::Grasp`], as in the paper ("the output
//! function is always grasp"), independent of the labels.
//!
//! # Which object moves, and where each state is anchored
//! Positions are `offset_i + centroid(anchor_i)`; the orientation is the offset's
//! quaternion, normalised. A "function part" is the set of points of that object whose
//! predicted label is the winning class.
//!
//! | function | moving object | S1 anchor                          | S2, S3 anchor                       |
//! |----------|---------------|------------------------------------|-------------------------------------|
//! | pour     | activated     | activated object's pour part       | associated object's pour part       |
//! | pound    | activated     | activated object's pound part (hammer head) | associated object's pound part (e.g. the apple) |
//! | support  | associated    | associated object's support part   | activated object's (plate's) support part |
//! | grasp    | the single object (or the activated one in a pair) | all points of that object, S1 only | - |
//! | none     | -             | -                                  | -                                   |
//!
//! For grasp only one state is produced (the paper's grasp output repeats the same state).
//! An empty anchor set is an [`InferError::EmptyFunctionPart`], never a panic.
//!
//! # Added classes
//! A network trained on a [`Vocabulary`] with classes after the built-in five (e.g.
//! `contain` with `like = "support"`, Sec. IV-E) is fused with [`fuse_with`]: every
//! class but "no function" competes in the decision, and the winner follows its
//! built-in rule's row of the table (for contain: the case, associated, moves; S1 on
//! the case's contain points, S2 and S3 on the drawer's), anchored on the points of
//! the class itself. The outcome's `function` is the rule and `class` names the added
//! class, so planning works unchanged and outputs keep the class's own name.
//!
//! # Invalid points
//! Points with a non-finite coordinate or activated flag are ignored (they are counted in
//! [`FusionOutcome::ignored_points`]); if no point is left the output is rejected.

use std::collections::BTreeMap;

use glam::{DVec3, Vec3};
use serde::{Deserialize, Serialize};

use super::{Function, InferError, InferResult, NetworkOutput, Pose, NUM_CLASSES};
use crate::data::states::along_width;
use crate::vocab::Vocabulary;

pub use crate::vocab::ObjectRole;

/// A class a vocabulary adds after the built-in ones, as decided by the fusion: its
/// class id and name (its rule is the outcome's `function`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct VocabClass {
    pub id: u8,
    pub name: String,
}

/// Fusion parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusionConfig {
    /// Fewer points than this in the winning function class means "no function"
    /// (the paper's 100 for 2400-point clouds).
    pub min_function_points: usize,
    /// Where a grasp state's position is anchored.
    #[serde(default)]
    pub grasp_anchor: GraspAnchor,
    /// Where the support rule puts the moving object down.
    #[serde(default)]
    pub place_fit: PlaceFit,
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            min_function_points: 100,
            grasp_anchor: GraspAnchor::default(),
            place_fit: PlaceFit::default(),
        }
    }
}

/// Where the support rule (place, and added classes that follow it, such as
/// contain) puts the moving object down: the states after S1.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaceFit {
    /// As the offsets regress them (the paper's rule).
    #[default]
    Network,
    /// The network's plan set upright and in height from the clouds: every state
    /// after S1 keeps only its turn about the vertical from S1 (the labels of the
    /// rule turn the object no other way), then moves along +z by the one amount
    /// that puts the lowest point of the moving object's cloud, carried rigidly
    /// from S1 to the last state, [`CONTACT_CLEARANCE_M`] above
    /// the surface: the mean height of the activated object's points of the decided
    /// class in their densest horizontal slab of ±[`CONTACT_SLAB_M`] (the plate's
    /// well, the drawer's floor; walls and rims spread over many slabs). A regressed
    /// height a centimetre low pushes a case into a drawer's floor; one a few
    /// centimetres high drops it.
    Contact,
    /// [`PlaceFit::Contact`], and first the states after S1 turned about the
    /// vertical through the last one so that the carried object's long axis in plan
    /// lies along the long axis of those surface points, the smaller way; only where
    /// both are elongated ([`ALIGN_MIN_ELONGATION`]): a case into a drawer, not a cup
    /// onto a round plate.
    Aligned,
}

option_names!("place fit", PlaceFit {
    Network = "network",
    Contact = "contact",
    Aligned = "aligned",
});

/// Half the height of the horizontal slab [`PlaceFit::Contact`] finds the surface
/// in, metres: above the sensor's scatter of a few millimetres about a floor, below a
/// drawer's or a plate's step.
pub const CONTACT_SLAB_M: f32 = 0.005;
/// The gap [`PlaceFit::Contact`] leaves under the moving object's lowest seen point,
/// metres: a view from above misses the rounded bottom edge of a case by up to about
/// a centimetre, and a drop that short is harmless where a push into the floor is not.
pub const CONTACT_CLEARANCE_M: f32 = 0.01;
/// [`PlaceFit::Aligned`] turns only where both point sets are at least this many
/// times longer than wide in plan (the square root of their horizontal covariance's
/// eigenvalue ratio): a partial view of a round plate stays under it, a case and an
/// open drawer's interior lie above.
pub const ALIGN_MIN_ELONGATION: f32 = 1.5;

/// Where a grasp state's position comes from (its orientation is always the offset's).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspAnchor {
    /// The paper's rule, as the offsets are trained: the offset plus the centroid of
    /// all the object's points.
    #[default]
    Object,
    /// The centroid of the object's points labelled grasp (a cup's handle, a bottle's
    /// body), without the offset's position: the segmentation locates a small
    /// handle better than the regression does. With fewer than
    /// [`MIN_GRASP_PART_POINTS`] such points, [`GraspAnchor::Object`].
    Part,
    /// The centroid of the densest cluster of those points: the ball of
    /// [`PEAK_RADIUS_M`] about the labelled point with the most labelled neighbours.
    /// Labels strewn around a small part (a drawer's finger pocket) pull the
    /// [`GraspAnchor::Part`] centroid off it; the peak stays on the part. With fewer
    /// than [`MIN_GRASP_PART_POINTS`] points in the ball, [`GraspAnchor::Part`].
    Peak,
}

option_names!("grasp anchor", GraspAnchor {
    Object = "object",
    Part = "part",
    Peak = "peak",
});

/// Fewest grasp-labelled points [`GraspAnchor::Part`] anchors on: a few stray labels
/// are no part.
pub const MIN_GRASP_PART_POINTS: usize = 10;

/// Radius of [`GraspAnchor::Peak`]'s ball, metres: about a handle's or a finger
/// pocket's height, so the ball stays on one part.
pub const PEAK_RADIUS_M: f32 = 0.02;

/// The centroid of the points within [`PEAK_RADIUS_M`] of the point of `part` with
/// the most such neighbours (the first of equals, so the result is deterministic),
/// and their count.
pub fn peak_centroid(part: &[Vec3]) -> Option<(Vec3, usize)> {
    let r2 = PEAK_RADIUS_M * PEAK_RADIUS_M;
    let near = |c: Vec3| part.iter().filter(move |p| p.distance_squared(c) <= r2);
    let mut best: Option<(usize, Vec3)> = None;
    for &c in part {
        let n = near(c).count();
        if best.is_none_or(|(m, _)| n > m) {
            best = Some((n, c));
        }
    }
    let (n, c) = best?;
    Some((mean(near(c)), n))
}

/// Number of (finite) points predicted for each class: the fusion's confidence.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ClassCounts {
    pub no_function: usize,
    pub grasp: usize,
    pub pour: usize,
    pub pound: usize,
    pub support: usize,
    /// Classes a vocabulary adds, by name (e.g. `"contain": 1200`); in the JSON
    /// beside the built-in five.
    #[serde(flatten, default)]
    pub added: BTreeMap<String, usize>,
}

impl ClassCounts {
    /// Count for one class.
    pub fn get(&self, f: Function) -> usize {
        match f {
            Function::NoFunction => self.no_function,
            Function::Grasp => self.grasp,
            Function::Pour => self.pour,
            Function::Pound => self.pound,
            Function::Support => self.support,
        }
    }

    /// Counts per class id (`counts[id]`) named by `vocabulary`: ids 0..=4 are the
    /// built-in five, later ones go into `added` under their names.
    pub fn from_counts(counts: &[usize], vocabulary: &Vocabulary) -> Self {
        let at = |i: usize| counts.get(i).copied().unwrap_or(0);
        ClassCounts {
            no_function: at(0),
            grasp: at(1),
            pour: at(2),
            pound: at(3),
            support: at(4),
            added: (NUM_CLASSES..counts.len())
                .map(|i| (vocabulary.name(i), counts[i]))
                .collect(),
        }
    }

    /// Count for class `id` of `vocabulary` (0 for an id it does not name).
    pub fn of_class(&self, id: u8, vocabulary: &Vocabulary) -> usize {
        match Function::from_class_id(id) {
            Some(f) => self.get(f),
            None => self
                .added
                .get(&vocabulary.name(usize::from(id)))
                .copied()
                .unwrap_or(0),
        }
    }

    /// Points in any function class (everything but "no function").
    pub fn function_points(&self) -> usize {
        self.grasp + self.pour + self.pound + self.support + self.added.values().sum::<usize>()
    }
}

/// What the fusion decided for one network output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusionOutcome {
    /// The decided function, or for an added class the built-in function whose rules
    /// it follows (see `class`).
    pub function: Function,
    /// The decided class when a vocabulary adds it (e.g. `contain`); `None` for the
    /// built-in ones.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub class: Option<VocabClass>,
    /// Per-class point counts over all finite points (both objects).
    pub counts: ClassCounts,
    /// The object the robot manipulates; `None` for no function.
    pub moving_object: Option<ObjectRole>,
    /// Object states S1, S2, ... in the camera frame (one for grasp, none for no function).
    /// Each is the pose of the moving object's function part.
    pub states: Vec<Pose>,
    /// Points skipped because a coordinate or the activated flag was not finite.
    pub ignored_points: usize,
}

impl FusionOutcome {
    /// The decided class's name: the added class's, else the built-in function's.
    pub fn class_name(&self) -> &str {
        self.class
            .as_ref()
            .map_or(self.function.name(), |c| c.name.as_str())
    }
}

/// A validated point: camera-frame position, role and class id.
struct LabelledPoint {
    position: Vec3,
    role: ObjectRole,
    class: u8,
}

fn validate(output: &NetworkOutput, classes: usize) -> InferResult<(Vec<LabelledPoint>, usize)> {
    if output.points.is_empty() {
        return Err(InferError::EmptyCloud);
    }
    if output.points.len() != output.labels.len() {
        return Err(InferError::LabelCountMismatch {
            points: output.points.len(),
            labels: output.labels.len(),
        });
    }
    let mut points = Vec::with_capacity(output.points.len());
    let mut ignored = 0;
    for (index, (p, &id)) in output.points.iter().zip(&output.labels).enumerate() {
        if usize::from(id) >= classes {
            return Err(InferError::InvalidClassId { index, id });
        }
        if !p.iter().all(|v| v.is_finite()) {
            ignored += 1;
            continue;
        }
        let role = if p[3] >= 0.5 {
            ObjectRole::Activated
        } else {
            ObjectRole::Associated
        };
        points.push(LabelledPoint {
            position: Vec3::new(p[0], p[1], p[2]),
            role,
            class: id,
        });
    }
    if points.is_empty() {
        return Err(InferError::NoFinitePoints {
            count: output.points.len(),
        });
    }
    Ok((points, ignored))
}

/// Centroid (f64 accumulation) of the points of `role` whose class is `class`
/// (`None`: any class). `None` if the set is empty.
fn centroid(points: &[LabelledPoint], role: ObjectRole, class: Option<u8>) -> Option<Vec3> {
    let mut sum = DVec3::ZERO;
    let mut n = 0usize;
    for p in points {
        if p.role == role && class.is_none_or(|c| c == p.class) {
            sum += p.position.as_dvec3();
            n += 1;
        }
    }
    (n > 0).then(|| (sum / n as f64).as_vec3())
}

/// `offsets[index]` re-anchored at the centroid of `role`'s points of `class`.
fn recover_state(
    output: &NetworkOutput,
    points: &[LabelledPoint],
    index: usize,
    decided: (Function, Option<&VocabClass>),
    role: ObjectRole,
    class: Option<u8>,
) -> InferResult<Pose> {
    let c = centroid(points, role, class).ok_or_else(|| match decided {
        (_, Some(added)) => InferError::EmptyClassPart {
            class: added.name.clone(),
            object: role,
            state: index + 1,
        },
        (function, None) => InferError::EmptyFunctionPart {
            function,
            object: role,
            state: index + 1,
        },
    })?;
    let offset = Pose::from_array7(
        &output.offsets[index],
        &format!("offset pose {}", index + 1),
    )?;
    Pose::new(
        offset.position + c,
        offset.orientation,
        &format!("state {}", index + 1),
    )
}

/// Fuses one network output of the built-in five classes (see the module docs for
/// the rules); [`fuse_with`] for a network with added classes.
pub fn fuse(output: &NetworkOutput, config: &FusionConfig) -> InferResult<FusionOutcome> {
    fuse_with(output, config, &Vocabulary::default())
}

/// Fuses one network output whose labels are class ids of `vocabulary`: an added
/// class is decided like any other and follows its built-in rule (module docs).
pub fn fuse_with(
    output: &NetworkOutput,
    config: &FusionConfig,
    vocabulary: &Vocabulary,
) -> InferResult<FusionOutcome> {
    let classes = vocabulary.classes();
    let (points, ignored_points) = validate(output, classes)?;
    let mut raw = vec![0usize; classes];
    let mut n_activated = 0usize;
    for p in &points {
        raw[usize::from(p.class)] += 1;
        if p.role == ObjectRole::Activated {
            n_activated += 1;
        }
    }
    let counts = ClassCounts::from_counts(&raw, vocabulary);
    let single_object = match (n_activated, points.len() - n_activated) {
        (_, 0) => Some(ObjectRole::Activated),
        (0, _) => Some(ObjectRole::Associated),
        _ => None,
    };

    // The decided class id (0: no function).
    let decided: usize = match single_object {
        Some(_) => usize::from(Function::Grasp.class_id()),
        None => {
            // Highest count among function classes; `max_by_key` keeps the last maximum,
            // so iterate in reverse to let the lower class id win ties.
            let best = (1..classes).rev().max_by_key(|&c| raw[c]).unwrap_or(0);
            if raw[best] < config.min_function_points {
                0
            } else {
                best
            }
        }
    };
    // Every class of a validated vocabulary has a rule; a hand-made one without is
    // decided as no function rather than guessed.
    let function = vocabulary.rule(decided).unwrap_or(Function::NoFunction);
    let class = (decided >= NUM_CLASSES && function != Function::NoFunction).then(|| VocabClass {
        id: decided as u8,
        name: vocabulary.name(decided),
    });
    let label = decided as u8;

    let (moving, other) = match function {
        Function::NoFunction => {
            return Ok(FusionOutcome {
                function,
                class: None,
                counts,
                moving_object: None,
                states: Vec::new(),
                ignored_points,
            })
        }
        Function::Grasp => {
            let role = single_object.unwrap_or(ObjectRole::Activated);
            let state = grasp_state(
                output,
                &points,
                role,
                (function, class.as_ref()),
                config.grasp_anchor,
            )?;
            return Ok(FusionOutcome {
                function,
                class,
                counts,
                moving_object: Some(role),
                states: vec![state],
                ignored_points,
            });
        }
        Function::Pour | Function::Pound => (ObjectRole::Activated, ObjectRole::Associated),
        Function::Support => (ObjectRole::Associated, ObjectRole::Activated),
    };
    let mut states = (0..output.offsets.len())
        .map(|i| {
            let anchor = if i == 0 { moving } else { other };
            recover_state(
                output,
                &points,
                i,
                (function, class.as_ref()),
                anchor,
                Some(label),
            )
        })
        .collect::<InferResult<Vec<_>>>()?;
    if function == Function::Support && config.place_fit != PlaceFit::Network {
        let align = config.place_fit == PlaceFit::Aligned;
        settle_on_contact(&points, label, (moving, other), align, &mut states);
    }
    Ok(FusionOutcome {
        function,
        class,
        counts,
        moving_object: Some(moving),
        states,
        ignored_points,
    })
}

/// The mean of the values in the densest window of width `2 * half` (the first of
/// equals, lowest first), `None` for none.
fn densest_slab(mut values: Vec<f32>, half: f32) -> Option<f32> {
    values.sort_by(f32::total_cmp);
    let (mut best, mut lo) = (None::<(usize, usize)>, 0);
    for hi in 0..values.len() {
        while values[hi] - values[lo] > 2.0 * half {
            lo += 1;
        }
        if best.is_none_or(|(a, b)| hi - lo > b - a) {
            best = Some((lo, hi));
        }
    }
    let (a, b) = best?;
    Some(values[a..=b].iter().map(|&v| f64::from(v)).sum::<f64>() as f32 / (b - a + 1) as f32)
}

/// The long axis in plan of `points`: its angle from +x in (-90, 90] degrees, as
/// radians, and the elongation (the square root of the horizontal covariance's
/// eigenvalue ratio, at least 1). `None` for fewer than three points or no spread.
pub fn plan_axis(points: impl Iterator<Item = Vec3> + Clone) -> Option<(f32, f32)> {
    let n = points.clone().count();
    if n < 3 {
        return None;
    }
    let m = points.clone().fold(DVec3::ZERO, |s, p| s + p.as_dvec3()) / n as f64;
    let (mut sxx, mut sxy, mut syy) = (0f64, 0f64, 0f64);
    for p in points {
        let (dx, dy) = (f64::from(p.x) - m.x, f64::from(p.y) - m.y);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    let (half_trace, det) = (0.5 * (sxx + syy), sxx * syy - sxy * sxy);
    let root = (half_trace * half_trace - det).max(0.0).sqrt();
    let (major, minor) = (half_trace + root, half_trace - root);
    if major <= 0.0 {
        return None;
    }
    let elongation = if minor > 0.0 {
        (major / minor).sqrt()
    } else {
        f64::INFINITY
    };
    Some((
        (0.5 * (2.0 * sxy).atan2(sxx - syy)) as f32,
        elongation as f32,
    ))
}

/// The turn about +z in `q` (its twist about the vertical).
fn yaw_part(q: glam::Quat) -> glam::Quat {
    let twist = glam::Quat::from_xyzw(0.0, 0.0, q.z, q.w);
    // A half turn about a horizontal axis has no twist; keep the object as it was.
    if twist.length_squared() > 1e-12 {
        twist.normalize()
    } else {
        glam::Quat::IDENTITY
    }
}

/// [`PlaceFit::Contact`] (and with `align`, [`PlaceFit::Aligned`]'s turn first) on
/// the support rule's states: `moving`'s points are carried rigidly from S1 to the
/// last state and set down on `other`'s points of class `label`. With fewer than two
/// states or an empty point set the states stay as they are.
fn settle_on_contact(
    points: &[LabelledPoint],
    label: u8,
    (moving, other): (ObjectRole, ObjectRole),
    align: bool,
    states: &mut [Pose],
) {
    if states.len() < 2 || !points.iter().any(|p| p.role == moving) {
        return;
    }
    let first = states[0];
    let surface = || {
        points
            .iter()
            .filter(move |p| p.role == other && p.class == label)
            .map(|p| p.position)
    };
    let Some(floor) = densest_slab(surface().map(|p| p.z).collect(), CONTACT_SLAB_M) else {
        return;
    };
    let carried = |states: &[Pose]| {
        let carry = states[states.len() - 1] * first.inverse();
        points
            .iter()
            .filter(move |p| p.role == moving)
            .map(move |p| carry.transform_point(p.position))
    };
    // The labels of the support rule only turn the object about the vertical, so a
    // regressed tilt of a few degrees is noise, and it lowers one end of a case.
    for s in &mut states[1..] {
        s.orientation =
            (yaw_part(s.orientation * first.orientation.inverse()) * first.orientation).normalize();
    }
    if align {
        let long = |axis: Option<(f32, f32)>| axis.filter(|&(_, e)| e >= ALIGN_MIN_ELONGATION);
        if let (Some((to, _)), Some((from, _))) =
            (long(plan_axis(surface())), long(plan_axis(carried(states))))
        {
            let turn = along_width(to - from);
            let pivot = states[states.len() - 1].position;
            for s in &mut states[1..] {
                s.position = pivot + turn * (s.position - pivot);
                s.orientation = (turn * s.orientation).normalize();
            }
        }
    }
    let lowest = carried(states).map(|p| p.z).fold(f32::INFINITY, f32::min);
    let lift = floor + CONTACT_CLEARANCE_M - lowest;
    for s in &mut states[1..] {
        s.position.z += lift;
    }
}

/// A grasp state of `role`'s points by `anchor`: the offset re-anchored on all of
/// them, or the centroid of those labelled grasp.
fn grasp_state(
    output: &NetworkOutput,
    points: &[LabelledPoint],
    role: ObjectRole,
    decided: (Function, Option<&VocabClass>),
    anchor: GraspAnchor,
) -> InferResult<Pose> {
    let object = recover_state(output, points, 0, decided, role, None)?;
    if anchor == GraspAnchor::Object {
        return Ok(object);
    }
    let grasp = Function::Grasp.class_id();
    let part: Vec<Vec3> = points
        .iter()
        .filter(|p| p.role == role && p.class == grasp)
        .map(|p| p.position)
        .collect();
    if part.len() < MIN_GRASP_PART_POINTS {
        return Ok(object);
    }
    let peak = (anchor == GraspAnchor::Peak)
        .then(|| peak_centroid(&part))
        .flatten()
        .filter(|&(_, n)| n >= MIN_GRASP_PART_POINTS);
    let c = peak.map_or_else(|| mean(part.iter()), |(c, _)| c);
    Pose::new(c, object.orientation, "state 1")
}

/// Mean of non-empty `points`, summed in f64 in their order.
fn mean<'a>(points: impl Iterator<Item = &'a Vec3>) -> Vec3 {
    let (sum, n) = points.fold((DVec3::ZERO, 0usize), |(s, n), p| (s + p.as_dvec3(), n + 1));
    (sum / n as f64).as_vec3()
}

/// Grasp pose from the second network pass, run on the moving object alone, by the
/// default [`FusionConfig`]: first offset + centroid of all finite points, in the
/// camera frame. This is the pose of `hand_palm_link` to grasp the object with.
pub fn grasp_pose(single_object_output: &NetworkOutput) -> InferResult<Pose> {
    grasp_pose_with(
        single_object_output,
        &FusionConfig::default(),
        &Vocabulary::default(),
    )
}

/// [`grasp_pose`] by `config`'s grasp anchor, for a network whose labels are class
/// ids of `vocabulary`.
pub fn grasp_pose_with(
    single_object_output: &NetworkOutput,
    config: &FusionConfig,
    vocabulary: &Vocabulary,
) -> InferResult<Pose> {
    let (mut points, _) = validate(single_object_output, vocabulary.classes())?;
    // The pass has one object, whatever its flag: count every point as it.
    for p in &mut points {
        p.role = ObjectRole::Activated;
    }
    let pose = grasp_state(
        single_object_output,
        &points,
        ObjectRole::Activated,
        (Function::Grasp, None),
        config.grasp_anchor,
    )?;
    Pose::new(pose.position, pose.orientation, "grasp pose")
}
