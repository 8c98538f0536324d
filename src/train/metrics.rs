//! Validation metrics: per-class point accuracy, function classification under
//! the paper's decision rule, and state-position errors in centimetres.
//!
//! Positions of offset-trained models are recovered the way inference does it
//! (`infer::fusion`): offset + centroid of the anchoring part, where the part is the
//! points the network *predicted* as the scene's function class on the anchoring
//! object. If the network predicted no such point the ground-truth part is used and
//! the scene is counted in `anchor_fallbacks`, so the table never hides a failure.

use serde::{Deserialize, Serialize};

use crate::data::scene::anchor;
use crate::data::Function;
use crate::nn::LossWeights;
use crate::vocab::{Vocabulary, NUM_CLASSES};

pub const STATES: usize = 3;
pub const POSE: usize = 7;

/// Centroid of the anchoring part of each state (`data::scene::anchor`, the table
/// `infer::fusion` uses): for grasp all points of the single (activated) object;
/// otherwise the anchoring object's points labelled `function`. `None` where that
/// set is empty, and for no function.
pub fn state_anchors(points: &[f32], labels: &[u8], function: Function) -> [Option<[f32; 3]>; 3] {
    state_anchors_of(points, labels, function, function.class_id())
}

/// [`state_anchors`] for class id `class`, which follows the rules of `rule`
/// (a vocabulary class beyond the built-in ones anchors on its own label).
pub fn state_anchors_of(
    points: &[f32],
    labels: &[u8],
    rule: Function,
    class: u8,
) -> [Option<[f32; 3]>; 3] {
    let points: &[[f32; 4]] = bytemuck::cast_slice(points);
    std::array::from_fn(|state| {
        anchor(rule, state).and_then(|(role, part)| {
            crate::data::scene::anchor_centroid_of(points, labels, role, part.map(|_| class))
        })
    })
}

/// The paper's decision rule: the function class (not "no function") with the most
/// points wins, ties to the lower class id; fewer than `min_points` means none.
pub fn decide_function(labels: &[u8], min_points: usize) -> Function {
    Function::from_class_id(decide_class(labels, NUM_CLASSES, min_points))
        .unwrap_or(Function::NoFunction)
}

/// [`decide_function`] over `classes` class ids: the decided class id (0: none).
pub fn decide_class(labels: &[u8], classes: usize, min_points: usize) -> u8 {
    let mut counts = vec![0usize; classes.max(2)];
    for &l in labels {
        if let Some(c) = counts.get_mut(l as usize) {
            *c += 1;
        }
    }
    let (best, &n) = counts[1..]
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))
        .unwrap_or((0, &0));
    if n < min_points {
        0
    } else {
        (best + 1) as u8
    }
}

/// Running sums over validation scenes; `finish` turns them into a report.
/// Per-class sums are indexed by class id of the vocabulary.
#[derive(Clone, Debug)]
pub struct MetricsAccumulator {
    vocabulary: Vocabulary,
    scenes: usize,
    loss_ce: f64,
    loss_mse: f64,
    point_correct: Vec<u64>,
    point_total: Vec<u64>,
    function_correct: Vec<u64>,
    function_total: Vec<u64>,
    /// Sum of |error| over coordinates (m) and number of coordinates, per function.
    position_abs: Vec<f64>,
    position_count: Vec<u64>,
    /// The same over scenes whose function was decided right and whose every state
    /// anchor was found among the predicted points.
    clean_abs: Vec<f64>,
    clean_count: Vec<u64>,
    anchor_fallbacks: usize,
    /// Function scenes (not "no function") whose decided function was wrong.
    misclassified: usize,
    decided_right: Vec<bool>,
    scene_class_points: Vec<(u32, u32)>,
}

impl Default for MetricsAccumulator {
    /// The paper's five classes.
    fn default() -> Self {
        MetricsAccumulator::new(&Vocabulary::default())
    }
}

/// One scene as the metrics see it.
pub struct SceneEval<'a> {
    /// [N, 4]
    pub points: &'a [f32],
    /// `[N]`
    pub labels: &'a [u8],
    /// The scene's function class id in the vocabulary.
    pub function: u8,
    /// [3, 7] ground-truth original states.
    pub states: &'a [f32],
    /// [3, 7] training target (offsets or original states).
    pub target: &'a [f32],
    /// [N, classes] logits.
    pub logits: &'a [f32],
    /// [3, 7] pose head output.
    pub poses: &'a [f32],
    /// The pose head predicts offsets (true) or original poses (false).
    pub offsets: bool,
}

impl MetricsAccumulator {
    pub fn new(vocabulary: &Vocabulary) -> Self {
        let k = vocabulary.classes();
        MetricsAccumulator {
            vocabulary: vocabulary.clone(),
            scenes: 0,
            loss_ce: 0.0,
            loss_mse: 0.0,
            point_correct: vec![0; k],
            point_total: vec![0; k],
            function_correct: vec![0; k],
            function_total: vec![0; k],
            position_abs: vec![0.0; k],
            position_count: vec![0; k],
            clean_abs: vec![0.0; k],
            clean_count: vec![0; k],
            anchor_fallbacks: 0,
            misclassified: 0,
            decided_right: Vec::new(),
            scene_class_points: Vec::new(),
        }
    }

    /// Adds one scene; the losses use the training loss's `weights` (class
    /// weights included, so "best by validation loss" ranks what is trained).
    /// Labels and the function must be class ids of the vocabulary (the loaders
    /// check them); logits have one column per class.
    pub fn add(&mut self, scene: &SceneEval, weights: &LossWeights, min_points: usize) {
        let classes = self.vocabulary.classes();
        let n = scene.labels.len();
        let mut predicted = Vec::with_capacity(n);
        let mut ce = 0f64;
        let mut class_points = (0u32, 0u32);
        // A row of its own only with a function point share.
        let class_weights: std::borrow::Cow<[f32]> = if weights.share > 0.0 {
            let labels: Vec<u32> = scene.labels.iter().map(|&l| u32::from(l)).collect();
            weights.table(&labels, 1, classes).into()
        } else {
            weights.class.as_slice().into()
        };
        for (row, &label) in scene.logits.chunks_exact(classes).zip(scene.labels) {
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let sum: f64 = row.iter().map(|&v| f64::from(v - max).exp()).sum();
            let w = class_weights.get(label as usize).copied().unwrap_or(1.0);
            ce += f64::from(w) * (sum.ln() - f64::from(row[label as usize] - max));
            let arg = row
                .iter()
                .enumerate()
                .fold(0, |best, (i, &v)| if v > row[best] { i } else { best });
            predicted.push(arg as u8);
            self.point_total[label as usize] += 1;
            if arg == label as usize {
                self.point_correct[label as usize] += 1;
            }
            if label == scene.function {
                class_points.1 += 1;
                class_points.0 += u32::from(arg == label as usize);
            }
        }
        self.scene_class_points.push(class_points);
        let mse: f64 = scene
            .poses
            .iter()
            .zip(scene.target)
            .map(|(p, t)| f64::from(p - t).powi(2))
            .sum::<f64>()
            / scene.target.len().max(1) as f64;
        self.loss_ce += f64::from(weights.ce) * ce / n.max(1) as f64;
        self.loss_mse += f64::from(weights.mse) * mse;

        let truth = scene.function as usize;
        self.function_total[truth] += 1;
        // As inference decides (`infer::fusion`): a single object is always grasp,
        // whatever its labels; a pair by the most function points.
        let single = scene.points.chunks_exact(4).all(|p| p[3] >= 0.5);
        let decided = match (single, self.vocabulary.class_of(Function::Grasp)) {
            (true, Some(grasp)) => grasp,
            _ => decide_class(&predicted, classes, min_points),
        };
        let decided_right = decided == scene.function;
        self.decided_right.push(decided_right);
        if decided_right {
            self.function_correct[truth] += 1;
        }

        let rule = self.vocabulary.rule(truth).unwrap_or(Function::NoFunction);
        if rule != Function::NoFunction {
            self.misclassified += usize::from(!decided_right);
            let mut fell_back = false;
            let anchors = if scene.offsets {
                let predicted_anchors =
                    state_anchors_of(scene.points, &predicted, rule, scene.function);
                let truth_anchors =
                    state_anchors_of(scene.points, scene.labels, rule, scene.function);
                let mut out = [[0f32; 3]; 3];
                for s in 0..STATES {
                    out[s] = match (predicted_anchors[s], truth_anchors[s]) {
                        (Some(a), _) => a,
                        (None, Some(a)) => {
                            fell_back = true;
                            a
                        }
                        (None, None) => [0.0; 3],
                    };
                }
                self.anchor_fallbacks += usize::from(fell_back);
                out
            } else {
                [[0f32; 3]; 3]
            };
            let clean = decided_right && !fell_back;
            for (s, anchor) in anchors.iter().enumerate() {
                for (k, a) in anchor.iter().enumerate() {
                    let predicted = scene.poses[s * POSE + k] + a;
                    let truth_value = scene.states[s * POSE + k];
                    let err = f64::from((predicted - truth_value).abs());
                    self.position_abs[truth] += err;
                    self.position_count[truth] += 1;
                    if clean {
                        self.clean_abs[truth] += err;
                        self.clean_count[truth] += 1;
                    }
                }
            }
        }
        self.scenes += 1;
    }

    pub fn finish(&self) -> Metrics {
        let ratio = |a: u64, b: u64| {
            if b == 0 {
                None
            } else {
                Some(a as f64 / b as f64)
            }
        };
        let k = self.vocabulary.classes();
        let scenes = self.scenes.max(1) as f64;
        let all_correct: u64 = self.point_correct.iter().sum();
        let all_points: u64 = self.point_total.iter().sum();
        let fn_correct: u64 = self.function_correct.iter().sum();
        let fn_total: u64 = self.function_total.iter().sum();
        let pos_abs: f64 = self.position_abs.iter().sum();
        let pos_n: u64 = self.position_count.iter().sum();
        let mae = |abs: &[f64], count: &[u64]| -> Vec<Option<f64>> {
            (0..k)
                .map(|c| (count[c] > 0).then(|| 100.0 * abs[c] / count[c] as f64))
                .collect()
        };
        Metrics {
            classes: self.vocabulary.functions.clone(),
            scenes: self.scenes,
            loss: (self.loss_ce + self.loss_mse) / scenes,
            loss_ce: self.loss_ce / scenes,
            loss_mse: self.loss_mse / scenes,
            point_accuracy: ratio(all_correct, all_points),
            point_accuracy_per_class: (0..k)
                .map(|c| ratio(self.point_correct[c], self.point_total[c]))
                .collect(),
            function_accuracy: ratio(fn_correct, fn_total),
            function_accuracy_per_class: (0..k)
                .map(|c| ratio(self.function_correct[c], self.function_total[c]))
                .collect(),
            function_scenes_per_class: self.function_total.clone(),
            position_mae_cm: (pos_n > 0).then(|| 100.0 * pos_abs / pos_n as f64),
            position_mae_cm_per_class: mae(&self.position_abs, &self.position_count),
            position_mae_cm_clean_per_class: mae(&self.clean_abs, &self.clean_count),
            anchor_fallbacks: self.anchor_fallbacks,
            misclassified_scenes: self.misclassified,
            decided_right: self.decided_right.clone(),
            scene_class_points: self.scene_class_points.clone(),
        }
    }
}

/// Validation results; per-class lists are indexed by function class id, whose
/// names are `classes` (the vocabulary's functions).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Function class names in class-id order (logs from before it was recorded:
    /// the default five).
    #[serde(default = "default_classes")]
    pub classes: Vec<String>,
    pub scenes: usize,
    /// Mean weighted loss per scene (same weights as training, no dropout).
    pub loss: f64,
    pub loss_ce: f64,
    pub loss_mse: f64,
    pub point_accuracy: Option<f64>,
    pub point_accuracy_per_class: Vec<Option<f64>>,
    pub function_accuracy: Option<f64>,
    pub function_accuracy_per_class: Vec<Option<f64>>,
    pub function_scenes_per_class: Vec<u64>,
    pub position_mae_cm: Option<f64>,
    /// Over every function scene, the ground-truth anchor standing in where the
    /// predicted one is empty.
    pub position_mae_cm_per_class: Vec<Option<f64>>,
    /// Over the scenes whose function was decided right and whose state anchors were
    /// all found among the predicted points (the figure comparable to the paper's).
    #[serde(default)]
    pub position_mae_cm_clean_per_class: Vec<Option<f64>>,
    /// Scenes whose predicted anchor part was empty (ground truth used instead).
    pub anchor_fallbacks: usize,
    /// Function scenes whose decided function was wrong.
    #[serde(default)]
    pub misclassified_scenes: usize,
    /// Per scene, in the order evaluated: whether its function was decided right
    /// (for breakdowns such as `mechknow eval`'s per pair type; not logged).
    #[serde(skip)]
    pub decided_right: Vec<bool>,
    /// Per scene, in the same order: of its points labelled with the scene's class,
    /// how many were predicted as it, and how many there are. Function accuracy
    /// alone hides a grasp pass that finds no graspable point, because a single
    /// object is always decided grasp.
    #[serde(skip)]
    pub scene_class_points: Vec<(u32, u32)>,
}

fn default_classes() -> Vec<String> {
    Vocabulary::default().functions
}

impl Metrics {
    /// Class id of `name`, if the metrics have that class.
    pub fn class_id(&self, name: &str) -> Option<usize> {
        self.classes.iter().position(|c| c == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene_points() -> (Vec<f32>, Vec<u8>) {
        // Activated object: 2 pour points at x=1 and 1 other; associated: 2 pour at x=-1.
        let points = vec![
            1.0, 0.0, 0.0, 1.0, //
            1.0, 2.0, 0.0, 1.0, //
            5.0, 5.0, 5.0, 1.0, //
            -1.0, 0.0, 0.0, 0.0, //
            -1.0, 0.0, 4.0, 0.0,
        ];
        (points, vec![2, 2, 0, 2, 2])
    }

    #[test]
    fn anchors_follow_the_fusion_table() {
        let (points, labels) = scene_points();
        let pour = state_anchors(&points, &labels, Function::Pour);
        assert_eq!(pour[0], Some([1.0, 1.0, 0.0]));
        assert_eq!(pour[1], Some([-1.0, 0.0, 2.0]));
        assert_eq!(pour[2], pour[1]);
        let support = state_anchors(&points, &labels, Function::Support);
        assert_eq!(support, [None; 3], "no support labels");
        let grasp = state_anchors(&points, &labels, Function::Grasp);
        assert_eq!(grasp[0], Some([7.0 / 3.0, 7.0 / 3.0, 5.0 / 3.0]));
        assert_eq!(
            state_anchors(&points, &labels, Function::NoFunction),
            [None; 3]
        );
    }

    #[test]
    fn decision_rule() {
        let mut labels = vec![0u8; 2400];
        assert_eq!(decide_function(&labels, 100), Function::NoFunction);
        labels[..99].fill(3);
        assert_eq!(decide_function(&labels, 100), Function::NoFunction);
        labels[..150].fill(3);
        labels[150..300].fill(2);
        assert_eq!(
            decide_function(&labels, 100),
            Function::Pour,
            "tie -> lower id"
        );
        labels[300..301].fill(3);
        assert_eq!(decide_function(&labels, 100), Function::Pound);
    }

    /// Adds a grasp scene with zero states and poses (min 100 function points).
    fn add_grasp_scene(
        acc: &mut MetricsAccumulator,
        points: &[f32],
        labels: &[u8],
        logits: &[f32],
    ) {
        let zeros = [0f32; 21];
        let scene = SceneEval {
            points,
            labels,
            function: Function::Grasp.class_id(),
            states: &zeros,
            target: &zeros,
            logits,
            poses: &zeros,
            offsets: true,
        };
        acc.add(&scene, &LossWeights::default(), 100);
    }

    #[test]
    fn a_single_object_is_grasp_as_inference_decides_and_a_pair_needs_points() {
        // Three grasp-labelled points, far below min_points: a single object is still
        // decided grasp (inference's rule); the same labels on a pair are no function.
        let single: Vec<f32> = (0..4).flat_map(|i| [i as f32, 0.0, 0.0, 1.0]).collect();
        let mut pair = single.clone();
        pair[15] = 0.0;
        let labels = [1u8, 1, 1, 0];
        let mut logits = vec![0f32; labels.len() * 5];
        for (i, &l) in labels.iter().enumerate() {
            logits[i * 5 + l as usize] = 30.0;
        }
        let mut acc = MetricsAccumulator::default();
        for points in [&single, &pair] {
            add_grasp_scene(&mut acc, points, &labels, &logits);
        }
        assert_eq!(acc.finish().decided_right, vec![true, false]);
    }

    #[test]
    fn a_grasp_pass_that_finds_no_graspable_point_is_decided_right_with_zero_recall() {
        // A single object whose three graspable points are all predicted no function:
        // its function is still grasp, and only the class-point recall shows the miss.
        let points: Vec<f32> = (0..4).flat_map(|i| [i as f32, 0.0, 0.0, 1.0]).collect();
        let labels = [1u8, 1, 1, 0];
        let mut acc = MetricsAccumulator::default();
        for found in [false, true] {
            let mut logits = vec![0f32; labels.len() * 5];
            for (i, &l) in labels.iter().enumerate() {
                logits[i * 5 + if found { l as usize } else { 0 }] = 30.0;
            }
            add_grasp_scene(&mut acc, &points, &labels, &logits);
        }
        let m = acc.finish();
        assert_eq!(m.decided_right, vec![true, true]);
        assert_eq!(m.scene_class_points, vec![(0, 3), (3, 3)]);
    }

    #[test]
    fn perfect_prediction_scores_perfectly() {
        let (points, labels) = scene_points();
        let mut logits = vec![0f32; labels.len() * 5];
        for (i, &l) in labels.iter().enumerate() {
            logits[i * 5 + l as usize] = 30.0;
        }
        let anchors = state_anchors(&points, &labels, Function::Pour);
        let states: Vec<f32> = (0..21).map(|i| i as f32 * 0.1).collect();
        let mut offsets = states.clone();
        for s in 0..3 {
            for k in 0..3 {
                offsets[s * 7 + k] -= anchors[s].unwrap()[k];
            }
        }
        // One pour scene of these points and labels with the given prediction.
        let add = |acc: &mut MetricsAccumulator, logits: &[f32], poses: &[f32], min_points| {
            let scene = SceneEval {
                points: &points,
                labels: &labels,
                function: Function::Pour.class_id(),
                states: &states,
                target: &offsets,
                logits,
                poses,
                offsets: true,
            };
            acc.add(&scene, &LossWeights::default(), min_points);
        };
        let mut acc = MetricsAccumulator::default();
        add(&mut acc, &logits, &offsets, 2);
        let m = acc.finish();
        assert_eq!(m.point_accuracy, Some(1.0));
        assert_eq!(m.function_accuracy_per_class[2], Some(1.0));
        assert!(m.position_mae_cm.unwrap() < 1e-4, "{:?}", m.position_mae_cm);
        assert!(m.loss_mse == 0.0 && m.loss_ce < 1e-10);
        assert_eq!(m.anchor_fallbacks, 0);

        // A pose 1 cm off in x of every state gives MAE 1/3 cm.
        let mut shifted = offsets.clone();
        for s in 0..3 {
            shifted[s * 7] += 0.01;
        }
        let mut acc = MetricsAccumulator::default();
        add(&mut acc, &logits, &shifted, 1000);
        let m = acc.finish();
        assert!((m.position_mae_cm.unwrap() - 1.0 / 3.0).abs() < 1e-3);
        assert_eq!(m.function_accuracy, Some(0.0), "5 points < 1000 -> none");
        assert_eq!(m.misclassified_scenes, 1);
        assert_eq!(
            m.position_mae_cm_clean_per_class[2], None,
            "a misclassified scene is not in the clean MAE"
        );

        // Decided right, and right again with "none" predicted everywhere: the second
        // scene falls back to the ground-truth anchors and stays out of the clean MAE.
        let none_logits: Vec<f32> = (0..labels.len() * 5)
            .map(|i| if i % 5 == 0 { 30.0 } else { 0.0 })
            .collect();
        let mut acc = MetricsAccumulator::default();
        for (logits, poses) in [(&logits, &shifted), (&none_logits, &offsets)] {
            add(&mut acc, logits, poses, 2);
        }
        let m = acc.finish();
        assert_eq!((m.misclassified_scenes, m.anchor_fallbacks), (1, 1));
        let clean = m.position_mae_cm_clean_per_class[2].unwrap();
        assert!((clean - 1.0 / 3.0).abs() < 1e-3, "{clean}");
        let all = m.position_mae_cm_per_class[2].unwrap();
        assert!((all - 1.0 / 6.0).abs() < 1e-3, "{all}");
    }
}
