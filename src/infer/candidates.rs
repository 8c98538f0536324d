//! Candidate network inputs of a scene: with k objects, every ordered pair
//! (i activated, j associated), i != j, as the paper's combinations, then every single
//! object for grasp.
//!
//! [`pair_input`] builds the network input exactly like the training scenes: the
//! activated object's points (flag 1.0) followed by the associated object's points
//! (flag 0.0), resampled to the model's point count with
//! [`resample_indices`] (a seeded uniform subset in original order, or padding).
//! Zero-padded points are `(0, 0, 0, 0.0)`.
//!
//! Frame: the points stay in the frame of the [`SceneObjects`] (the camera frame
//! as loaded). To feed the network gravity-aligned points, transform the scene first:
//! `scene.transformed(&camera_pose_in_base, BASE_FRAME)` with
//! [`super::trajectory::camera_pose_in_base`].

use super::input::SceneObjects;
use super::Pose;
use crate::data::resample::{resample_indices, Padding};
use crate::{Error, Result};

/// One network evaluation: the activated object and, for a pair, the associated one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Candidate {
    pub activated: usize,
    /// `None`: the object alone (grasp pass).
    pub associated: Option<usize>,
}

/// All ordered pairs `(i, j)`, `i != j` (row-major: i, then j), then every single
/// object `0..k`. `k * (k - 1) + k` candidates.
pub fn candidates(num_objects: usize) -> Vec<Candidate> {
    let mut out = Vec::with_capacity(num_objects * num_objects);
    for i in 0..num_objects {
        for j in (0..num_objects).filter(|&j| j != i) {
            out.push(Candidate {
                activated: i,
                associated: Some(j),
            });
        }
    }
    out.extend((0..num_objects).map(|i| Candidate {
        activated: i,
        associated: None,
    }));
    out
}

/// The network input `[x, y, z, activated flag]` for one candidate (see module docs).
/// Deterministic for `(objects, activated, associated, num_points, padding, seed)`.
pub fn pair_input(
    objects: &SceneObjects,
    activated: usize,
    associated: Option<usize>,
    num_points: usize,
    padding: Padding,
    seed: u64,
) -> Result<Vec<[f32; 4]>> {
    let k = objects.objects.len();
    let get = |i: usize, role: &str| {
        objects.objects.get(i).ok_or_else(|| {
            Error::Invalid(format!(
                "{role} object index {i} is out of range for {k} objects"
            ))
        })
    };
    let first = get(activated, "activated")?;
    let second = match associated {
        Some(j) if j == activated => {
            return Err(Error::Invalid(format!(
                "object {j} ('{}') cannot be both activated and associated",
                first.name
            )))
        }
        Some(j) => Some(get(j, "associated")?),
        None => None,
    };
    let mut all: Vec<[f32; 4]> = first
        .points
        .iter()
        .map(|p| [p[0], p[1], p[2], 1.0])
        .collect();
    if let Some(o) = second {
        all.extend(o.points.iter().map(|p| [p[0], p[1], p[2], 0.0]));
    }
    if all.is_empty() {
        return Err(Error::Invalid(format!(
            "candidate ({activated}, {associated:?}): the objects have no points"
        )));
    }
    let indices = resample_indices(all.len(), num_points, padding, seed)?;
    Ok(indices
        .into_iter()
        .map(|i| i.map_or([0.0; 4], |i| all[i]))
        .collect())
}

/// Applies a rigid transform to points: `pose` is the pose of the points' frame in the
/// target frame (e.g. [`super::trajectory::camera_pose_in_base`]).
pub fn transform_points(points: &[[f32; 3]], pose: &Pose) -> Vec<[f32; 3]> {
    points
        .iter()
        .map(|&p| pose.transform_point(glam::Vec3::from_array(p)).to_array())
        .collect()
}

impl SceneObjects {
    /// The scene with every object's points mapped by `pose` (the pose of the current
    /// frame in `frame`), labelled as being in `frame`.
    pub fn transformed(&self, pose: &Pose, frame: &'static str) -> SceneObjects {
        SceneObjects {
            objects: self
                .objects
                .iter()
                .map(|o| super::input::ObjectCloud {
                    name: o.name.clone(),
                    points: transform_points(&o.points, pose),
                })
                .collect(),
            frame,
        }
    }
}
