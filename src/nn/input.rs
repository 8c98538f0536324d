//! The network's input on the host: checked points, centred, turned and scaled
//! as the config says, laid out for the kernels; and the turn of poses between the
//! scene frame and the turned input frame.

use super::config::{InputYaw, ModelConfig};
use crate::error::{Error, Result};

/// Host inputs of one (micro-)batch, validated and laid out for the kernels.
pub(crate) struct HostInputs {
    pub batch: usize,
    /// `[B, N, 3]`.
    pub xyz: Vec<f32>,
    /// `[B, F, N]` with `F = ModelConfig::point_features`: the activated flag, then
    /// the radial distance ([`radial_distances`]) where the config asks for it.
    pub features: Vec<f32>,
    /// `[B, 3 + F, N]`: channel-major `[xyz, features]`, FP1's skip features.
    pub l0: Vec<f32>,
    /// `[B]`: the angle (radians, about +z) each sample was turned by
    /// ([`super::config::InputYaw`]; 0 for the scene frame).
    pub yaw: Vec<f32>,
    /// `[B]`: [`single_object`] of each sample.
    pub single: Vec<bool>,
}

/// Checks `points` `[batch, N, 4]` (finite) and splits it for the kernels.
pub(crate) fn prepare_points(
    config: &ModelConfig,
    points: &[f32],
    batch: usize,
) -> Result<HostInputs> {
    let n = config.num_points;
    if batch == 0 {
        return Err(Error::Invalid(
            "points: batch size must be at least 1".into(),
        ));
    }
    if points.len() != batch * n * 4 {
        return Err(Error::Invalid(format!(
            "points: expected [B = {batch}, N = {n}, 4] = {} values, got {}",
            batch * n * 4,
            points.len()
        )));
    }
    if let Some(i) = points.iter().position(|v| !v.is_finite()) {
        return Err(Error::Invalid(format!(
            "points: sample {}, point {}, channel {} is {} (not finite)",
            i / (n * 4),
            (i / 4) % n,
            i % 4,
            points[i]
        )));
    }
    let f = config.point_features();
    let mut xyz = Vec::with_capacity(batch * n * 3);
    let mut features = vec![0f32; batch * f * n];
    let mut l0 = vec![0f32; batch * (3 + f) * n];
    let mut yaw = Vec::with_capacity(batch);
    let mut single = Vec::with_capacity(batch);
    for b in 0..batch {
        let sample = &points[b * n * 4..][..n * 4];
        let centre = if config.center_input {
            input_centroid(sample)
        } else {
            [0.0; 3]
        };
        let angle = match config.input_yaw {
            InputYaw::Scene => 0.0,
            InputYaw::PrincipalAxis => principal_axis_yaw(sample),
        };
        yaw.push(angle);
        single.push(single_object(sample));
        let (sin, cos) = angle.sin_cos();
        let k = config.input_scale;
        let radial = if config.radial_feature {
            radial_distances(sample)
        } else {
            Vec::new()
        };
        for j in 0..n {
            let p = &sample[j * 4..][..4];
            let (x, y) = (p[0] - centre[0], p[1] - centre[1]);
            let mut q = [
                k * (cos * x - sin * y),
                k * (sin * x + cos * y),
                k * (p[2] - centre[2]),
                p[3],
                0.0,
            ];
            if let Some(r) = radial.get(j) {
                q[4] = k * r;
            }
            xyz.extend_from_slice(&q[..3]);
            for c in 0..f {
                features[(b * f + c) * n + j] = q[3 + c];
            }
            for (c, &v) in q[..3 + f].iter().enumerate() {
                l0[(b * (3 + f) + c) * n + j] = v;
            }
        }
    }
    Ok(HostInputs {
        batch,
        xyz,
        features,
        l0,
        yaw,
        single,
    })
}

/// The turn about +z that [`InputYaw::PrincipalAxis`] applies to one sample
/// `[N, 4]`: minus the angle of the principal horizontal axis of its activated
/// points (flag > 0.5), signed towards the positive third moment along it. 0 where
/// fewer than 3 points are activated or their horizontal spread is zero.
pub fn principal_axis_yaw(sample: &[f32]) -> f32 {
    let active = || {
        sample
            .chunks_exact(4)
            .filter(|p| p[3] > 0.5)
            .map(|p| (f64::from(p[0]), f64::from(p[1])))
    };
    let count = active().count();
    if count < 3 {
        return 0.0;
    }
    let (mut mx, mut my) = (0f64, 0f64);
    for (x, y) in active() {
        mx += x;
        my += y;
    }
    let (mx, my) = (mx / count as f64, my / count as f64);
    let (mut sxx, mut syy, mut sxy) = (0f64, 0f64, 0f64);
    for (x, y) in active() {
        let (dx, dy) = (x - mx, y - my);
        sxx += dx * dx;
        syy += dy * dy;
        sxy += dx * dy;
    }
    if sxx + syy <= 0.0 {
        return 0.0;
    }
    let mut phi = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (sin, cos) = phi.sin_cos();
    let third: f64 = active()
        .map(|(x, y)| ((x - mx) * cos + (y - my) * sin).powi(3))
        .sum();
    if third < 0.0 {
        phi += std::f64::consts::PI;
    }
    (-phi) as f32
}

/// Each point's horizontal distance (metres) from the centroid of the points of
/// one sample `[N, 4]` that share its flag (activated or not): its own object's, in a
/// pair. A turn about the vertical axis or a shift leaves it as it is. Pad points
/// ([`is_pad`]) belong to no object and get 0.
pub fn radial_distances(sample: &[f32]) -> Vec<f32> {
    let group = |p: &[f32]| usize::from(p[3] > 0.5);
    let mut sum = [[0f64; 2]; 2];
    let mut count = [0usize; 2];
    for p in sample.chunks_exact(4).filter(|p| !is_pad(p)) {
        let g = group(p);
        sum[g][0] += f64::from(p[0]);
        sum[g][1] += f64::from(p[1]);
        count[g] += 1;
    }
    let centre = |g: usize| {
        let c = count[g].max(1) as f64;
        [sum[g][0] / c, sum[g][1] / c]
    };
    let centres = [centre(0), centre(1)];
    sample
        .chunks_exact(4)
        .map(|p| {
            if is_pad(p) {
                return 0.0;
            }
            let c = centres[group(p)];
            (f64::from(p[0]) - c[0]).hypot(f64::from(p[1]) - c[1]) as f32
        })
        .collect()
}

/// Whether a network input point `[x, y, z, flag]` is a zero pad point (all four
/// values zero; `data::resample::Padding::Zeros`), which belongs to no object.
pub fn is_pad(point: &[f32]) -> bool {
    point.iter().all(|&v| v == 0.0)
}

/// Whether a sample `[N, 4]` shows one object: every real point activated. Such a
/// sample is a grasp pass, whose state orientation is the hand's, absolute in the
/// scene frame; a pair's state orientations are rotations relative to the placed
/// objects (docs/state-labels.md). A turn of the scene acts on the two differently.
pub fn single_object(sample: &[f32]) -> bool {
    sample
        .chunks_exact(4)
        .filter(|p| !is_pad(p))
        .all(|p| p[3] > 0.5)
}

/// Which way [`turn_poses`] turns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Turn {
    /// Targets into the turned input frame (by `yaw`); quaternions end with w >= 0,
    /// as the data stores them.
    In,
    /// Outputs back into the scene frame (by `-yaw`).
    Back,
}

/// Turns poses `[B, states * 7]` about +z by `yaw[b]` as the scene turns them:
/// positions as vectors; the quaternions of a pair (`single[b]` false) conjugated
/// (for a turn about z the vector part turns and w stays), those of a single object
/// multiplied from the left (the hand turns with the scene). Linear for outputs, so an
/// all-zero pose stays zero.
pub(crate) fn turn_poses(poses: &mut [f32], yaw: &[f32], single: &[bool], turn: Turn) {
    if yaw.iter().all(|&a| a == 0.0) {
        return;
    }
    let per = poses.len() / yaw.len().max(1);
    let sign = if turn == Turn::In { 1.0 } else { -1.0 };
    for (b, &a) in yaw.iter().enumerate() {
        let angle = sign * a;
        let (sin, cos) = angle.sin_cos();
        let (half_sin, half_cos) = (0.5 * angle).sin_cos();
        for pose in poses[b * per..(b + 1) * per].chunks_exact_mut(7) {
            let (x, y) = (pose[0], pose[1]);
            pose[0] = cos * x - sin * y;
            pose[1] = sin * x + cos * y;
            let [qx, qy, qz, qw] = [pose[3], pose[4], pose[5], pose[6]];
            if single[b] {
                // (0, 0, sin, cos)(half) * q.
                pose[3] = half_cos * qx - half_sin * qy;
                pose[4] = half_cos * qy + half_sin * qx;
                pose[5] = half_cos * qz + half_sin * qw;
                pose[6] = half_cos * qw - half_sin * qz;
                if turn == Turn::In && pose[6] < 0.0 {
                    pose[3..].iter_mut().for_each(|v| *v = -*v);
                }
            } else {
                pose[3] = cos * qx - sin * qy;
                pose[4] = sin * qx + cos * qy;
            }
        }
    }
}

/// Mean of one sample's `[x, y, z, flag]` coordinates (f64 sums), the centre that
/// `ModelConfig::center_input` subtracts.
pub fn input_centroid(sample: &[f32]) -> [f32; 3] {
    let mut sum = [0f64; 3];
    for p in sample.chunks_exact(4) {
        (0..3).for_each(|d| sum[d] += f64::from(p[d]));
    }
    let n = (sample.len() / 4).max(1) as f64;
    sum.map(|v| (v / n) as f32)
}

/// Samples `range` of prepared inputs.
pub(crate) fn slice_inputs(
    inp: &HostInputs,
    n: usize,
    range: std::ops::Range<usize>,
) -> HostInputs {
    let f = inp.features.len() / (inp.batch * n).max(1);
    HostInputs {
        batch: range.len(),
        xyz: inp.xyz[range.start * n * 3..range.end * n * 3].to_vec(),
        features: inp.features[range.start * f * n..range.end * f * n].to_vec(),
        l0: inp.l0[range.start * (3 + f) * n..range.end * (3 + f) * n].to_vec(),
        yaw: inp.yaw[range.clone()].to_vec(),
        single: inp.single[range.clone()].to_vec(),
    }
}
