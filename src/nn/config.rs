//! Sizes of the two-branch PointNet++ (every one a config value), with the
//! presets of `shared/reference/pointnet2-ops.md` and validation.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// A set-abstraction layer with sampling and ball grouping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SaConfig {
    pub npoint: usize,
    /// Ball radius in metres.
    pub radius: f32,
    pub nsample: usize,
    pub mlp: Vec<usize>,
}

/// The last set-abstraction layer: one group of all points.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GlobalSaConfig {
    pub mlp: Vec<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Points per cloud (input `[B, num_points, 4]`: x, y, z, activated flag).
    pub num_points: usize,
    pub sa1: SaConfig,
    pub sa2: SaConfig,
    pub sa3: GlobalSaConfig,
    /// Feature propagation SA3 -> SA2 points, SA2 -> SA1 points, SA1 -> input points.
    pub fp3: Vec<usize>,
    pub fp2: Vec<usize>,
    pub fp1: Vec<usize>,
    /// Width of the function head's hidden 1x1 convolution.
    pub head_hidden: usize,
    /// Dropout rate after the head's hidden layer (training only).
    pub dropout: f32,
    /// Hidden fully connected widths of the pose head (the paper: 256, 128).
    pub pose_hidden: Vec<usize>,
    /// Function classes (no function, grasp, pour, pound, support).
    pub classes: usize,
    /// Poses predicted per sample, 7 values each (x, y, z, qx, qy, qz, qw).
    pub states: usize,
    /// Subtract each sample's point centroid from its coordinates before the network
    /// (beyond the paper, which feeds raw coordinates). The pose outputs are offsets
    /// from anchor-part centroids, so they need no correction afterwards.
    #[serde(default)]
    pub center_input: bool,
    /// The yaw of the network's input frame (beyond the paper); see [`InputYaw`].
    #[serde(default)]
    pub input_yaw: InputYaw,
    /// Network units per metre (beyond the paper): every input coordinate, after
    /// centring and yaw, is multiplied by it before the first layer, and the ball
    /// radii with it (they stay in metres here). 1 (metres, the paper) by default,
    /// then left out of the stored config. In metres a cup handle's local
    /// coordinates are a few hundredths against the activated flag's 1, so its
    /// geometry barely reaches the first layers; 10 (decimetres) brings them to
    /// tenths. Pose outputs stay in metres.
    #[serde(default = "unit_scale", skip_serializing_if = "is_unit_scale")]
    pub input_scale: f32,
    /// A second point feature beside the activated flag (beyond the paper): each
    /// point's horizontal distance from the centroid of its own object's points (the
    /// points with the same flag), in network units. It does not change with the
    /// object's yaw, and a part that sticks out sideways (a cup's handle) lies farther
    /// out than the body it hangs on, at any yaw; from coordinates alone the network
    /// must learn that circle for every orientation. Off (the paper) by default, then
    /// left out of the stored config.
    #[serde(default, skip_serializing_if = "is_false")]
    pub radial_feature: bool,
}

fn is_false(value: &bool) -> bool {
    !*value
}

fn unit_scale() -> f32 {
    1.0
}

fn is_unit_scale(scale: &f32) -> bool {
    *scale == 1.0
}

/// The largest [`ModelConfig::input_scale`]: beyond it a 2 m scene reaches the
/// first layer as thousands.
pub const MAX_INPUT_SCALE: f32 = 1000.0;

/// How the network's input is turned about the vertical axis before the first layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputYaw {
    /// The scene's own axes, as given (the paper).
    #[default]
    Scene,
    /// Each sample is turned so that the principal horizontal axis of its activated
    /// points (flag 1) lies along +x, pointing to the side with the longer tail (the
    /// sign of the third moment). Parts defined sideways (a hammer's head against its
    /// handle) then reach the network in one orientation, whatever the object's yaw.
    /// Pose outputs are turned back, and pose targets turned in, by the same angle
    /// (positions as vectors, quaternions conjugated), so the network's outputs stay in
    /// the scene frame. Exact for offset pose targets; objects without a dominant
    /// horizontal axis (round ones) get an arbitrary but deterministic yaw.
    PrincipalAxis,
}

/// Values per predicted pose.
pub const POSE_VALUES: usize = 7;

impl ModelConfig {
    /// `paper` (Sec. III-B), `lite` (the paper's public code) or `tiny` (tests).
    pub fn preset(name: &str) -> Result<ModelConfig> {
        let sa = |npoint, radius, nsample, mlp: &[usize]| SaConfig {
            npoint,
            radius,
            nsample,
            mlp: mlp.to_vec(),
        };
        // The paper's network; the others differ in sizes only.
        let paper = ModelConfig {
            num_points: 2400,
            sa1: sa(512, 0.02, 32, &[32, 32, 64]),
            sa2: sa(256, 0.05, 64, &[64, 64, 128]),
            sa3: GlobalSaConfig {
                mlp: vec![128, 256, 512],
            },
            fp3: vec![128, 128],
            fp2: vec![128, 64],
            fp1: vec![64, 64, 64],
            head_hidden: 128,
            dropout: 0.5,
            pose_hidden: vec![256, 128],
            classes: 5,
            states: 3,
            center_input: false,
            input_yaw: InputYaw::Scene,
            input_scale: 1.0,
            radial_feature: false,
        };
        let config = match name {
            "paper" => paper,
            "lite" => ModelConfig {
                sa1: sa(256, 0.02, 64, &[16, 16, 32]),
                sa2: sa(128, 0.05, 64, &[32, 32, 64]),
                sa3: GlobalSaConfig {
                    mlp: vec![64, 128, 256],
                },
                fp3: vec![64, 64],
                fp2: vec![64, 32],
                fp1: vec![32, 32, 32],
                pose_hidden: vec![128, 64],
                ..paper
            },
            "tiny" => ModelConfig {
                num_points: 64,
                sa1: sa(16, 0.4, 8, &[8, 8, 16]),
                sa2: sa(8, 0.8, 8, &[16, 16, 16]),
                sa3: GlobalSaConfig { mlp: vec![16, 32] },
                fp3: vec![16, 16],
                fp2: vec![16, 16],
                fp1: vec![16, 16],
                head_hidden: 16,
                pose_hidden: vec![16, 16],
                ..paper
            },
            other => {
                return Err(Error::Invalid(format!(
                    "unknown model preset '{other}' (known: paper, lite, tiny)"
                )))
            }
        };
        config.validate()?;
        Ok(config)
    }

    /// Parses and validates TOML; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<ModelConfig> {
        let config: ModelConfig = toml::from_str(text)
            .map_err(|e| Error::Invalid(format!("{origin}: invalid model config: {e}")))?;
        config
            .validate()
            .map_err(|e| Error::Invalid(format!("{origin}: {e}")))?;
        Ok(config)
    }

    pub fn from_file(path: &Path) -> Result<ModelConfig> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    pub fn to_toml_string(&self) -> Result<String> {
        toml::to_string(self).map_err(|e| Error::Invalid(format!("model config to TOML: {e}")))
    }

    /// The ball radius of `sa` in network units ([`Self::input_scale`]).
    pub fn network_radius(&self, sa: &SaConfig) -> f32 {
        sa.radius * self.input_scale
    }

    /// Features per input point beside its coordinates: the activated flag, then
    /// the radial distance where [`Self::radial_feature`] is on.
    pub fn point_features(&self) -> usize {
        1 + usize::from(self.radial_feature)
    }

    /// Pose values per sample (`states * 7`).
    pub fn pose_outputs(&self) -> usize {
        self.states * POSE_VALUES
    }

    /// Output width of SA1 / SA2 / SA3 and of FP3 / FP2 / FP1 (valid configs only).
    pub fn widths(&self) -> Widths {
        let last = |v: &[usize]| *v.last().expect("validated: non-empty MLP");
        Widths {
            sa1: last(&self.sa1.mlp),
            sa2: last(&self.sa2.mlp),
            sa3: last(&self.sa3.mlp),
            fp3: last(&self.fp3),
            fp2: last(&self.fp2),
            fp1: last(&self.fp1),
        }
    }

    /// Checks every size; the message names the offending key.
    pub fn validate(&self) -> Result<()> {
        let bad =
            |key: &str, why: String| Err(Error::Invalid(format!("model config: {key} {why}")));
        if self.num_points == 0 {
            return bad("num_points", "must be at least 1".into());
        }
        if !(self.input_scale.is_finite()
            && self.input_scale > 0.0
            && self.input_scale <= MAX_INPUT_SCALE)
        {
            return bad(
                "input_scale",
                format!(
                    "= {} must be a finite number in (0, {MAX_INPUT_SCALE}] (network units per metre; 1 keeps metres)",
                    self.input_scale
                ),
            );
        }
        use crate::limits::{self, check};
        let key = |k: &str| format!("model config: {k}");
        check(
            &key("num_points"),
            self.num_points,
            limits::POINTS_PER_SCENE,
        )?;
        for (key, sa, points) in [
            ("sa1", &self.sa1, self.num_points),
            ("sa2", &self.sa2, self.sa1.npoint),
        ] {
            if sa.npoint == 0 || sa.npoint > points {
                return bad(
                    &format!("{key}.npoint"),
                    format!(
                        "= {} must be in 1..={points} (the points it samples from)",
                        sa.npoint
                    ),
                );
            }
            if !(sa.radius.is_finite() && sa.radius > 0.0) {
                return bad(
                    &format!("{key}.radius"),
                    format!("= {} must be a finite positive number", sa.radius),
                );
            }
            if sa.nsample == 0 {
                return bad(&format!("{key}.nsample"), "must be at least 1".into());
            }
            // A ball cannot hold more distinct points than there are; larger values
            // only pad, and make the ball query loop for nothing.
            if sa.nsample > points {
                return bad(
                    &format!("{key}.nsample"),
                    format!(
                        "= {} is more than the {points} points it groups ({})",
                        sa.nsample,
                        if key == "sa1" {
                            "num_points"
                        } else {
                            "sa1.npoint"
                        }
                    ),
                );
            }
            check(
                &format!("model config: {key}.nsample"),
                sa.nsample,
                limits::NSAMPLE,
            )?;
            // Both factors are bounded (npoint by num_points), so this cannot overflow.
            check(
                &format!("model config: {key}.npoint * {key}.nsample"),
                sa.npoint * sa.nsample,
                limits::GROUP_ENTRIES,
            )?;
        }
        for (key, mlp) in [
            ("sa1.mlp", &self.sa1.mlp),
            ("sa2.mlp", &self.sa2.mlp),
            ("sa3.mlp", &self.sa3.mlp),
            ("fp3", &self.fp3),
            ("fp2", &self.fp2),
            ("fp1", &self.fp1),
        ] {
            if mlp.is_empty() {
                return bad(key, "must list at least one layer width".into());
            }
            if let Some(i) = mlp.iter().position(|&w| w == 0) {
                return bad(&format!("{key}[{i}]"), "is 0; widths must be >= 1".into());
            }
            for (i, &w) in mlp.iter().enumerate() {
                check(&key_of(key, i), w, limits::WIDTH)?;
            }
        }
        if let Some(i) = self.pose_hidden.iter().position(|&w| w == 0) {
            return bad(
                &format!("pose_hidden[{i}]"),
                "is 0; widths must be >= 1".into(),
            );
        }
        for (i, &w) in self.pose_hidden.iter().enumerate() {
            check(&key_of("pose_hidden", i), w, limits::WIDTH)?;
        }
        if self.head_hidden == 0 {
            return bad("head_hidden", "must be at least 1".into());
        }
        check(&key("head_hidden"), self.head_hidden, limits::WIDTH)?;
        if !(0.0..1.0).contains(&self.dropout) {
            return bad("dropout", format!("= {} must be in [0, 1)", self.dropout));
        }
        if self.classes < 2 {
            return bad("classes", format!("= {} must be at least 2", self.classes));
        }
        check(&key("classes"), self.classes, limits::CLASSES)?;
        if self.states == 0 {
            return bad("states", "must be at least 1".into());
        }
        check(&key("states"), self.states, limits::STATES)?;
        Ok(())
    }
}

/// One kernel of the network whose loop iterations per invocation grow with the
/// model's shapes (see [`crate::gpu::loops`]), at a config's shapes.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopCount {
    /// The stage of the network (`sa1`, `fp2`, ...).
    pub stage: &'static str,
    pub kernel: &'static str,
    /// The config values that set the count.
    pub shape: String,
    pub iterations: usize,
}

impl ModelConfig {
    /// The per-cloud loop trip counts of the kernels a training step and an
    /// inference run at these shapes, with the ball-query and 3-NN variants
    /// the launch picks under the loop `budget`. The dW kernels, whose counts
    /// grow with the micro-batch, are checked when they are recorded.
    pub fn loop_counts(&self, budget: usize) -> Vec<LoopCount> {
        use crate::gpu::AdapterClass;
        use crate::ops::ball_query::{self, BallQueryVariant};
        use crate::ops::{interpolate, inverse_index, mlp, pool, pooled_linear};
        let w = self.widths();
        let mut out = Vec::new();
        let mut push = |stage, kernel, shape: String, iterations| {
            out.push(LoopCount {
                stage,
                kernel,
                shape,
                iterations,
            })
        };
        for (stage, sa, n, n_key, cin0) in [
            ("sa1", &self.sa1, self.num_points, "num_points", 4),
            ("sa2", &self.sa2, self.sa1.npoint, "sa1.npoint", 3 + w.sa1),
        ] {
            let (s, k) = (sa.npoint, sa.nsample);
            let keys = format!("{stage}.npoint = {s}, {stage}.nsample = {k} over {n_key} = {n}");
            let bq = ball_query::variant_within(BallQueryVariant::Blocked, n, k, Some(budget));
            let shape = format!("{keys} ({bq:?} kernel)");
            push(stage, "ball_query", shape, ball_query::iterations(bq, n, k));
            let e = s * k;
            let shape = format!("{keys} (E = {e} group entries over M = {n} points)");
            let build = inverse_index::serial_build_iterations(e, n);
            push(stage, "inverse_index.build_serial", shape.clone(), build);
            let gather = inverse_index::gather_sum_iterations(e);
            push(stage, "gather_sum", shape, gather);
            // The last shared-MLP layer and its max-pool over each group.
            let cout = sa.mlp.last().copied().unwrap_or(0);
            let cin = sa.mlp.iter().rev().nth(1).copied().unwrap_or(cin0);
            let layer = format!("{keys}, last layer {cin} -> {cout}");
            if pooled_linear::sparse_shape(k) {
                if cin <= 2048 {
                    let fused = mlp::max_pool_iterations(k, cin);
                    push(stage, "mlp_max_pool", layer.clone(), fused);
                }
                let dx = pooled_linear::dx_iterations(k, cin, cout);
                push(stage, "pooled_linear_dx", layer, dx);
            } else {
                let v = pool::default_variant(k);
                push(stage, "max_pool", layer, pool::iterations(v, k));
            }
        }
        // SA3 pools all of SA2's points in one group.
        let s2 = self.sa2.npoint;
        let shape = format!("sa2.npoint = {s2} points in one group");
        let v = pool::default_variant(s2);
        push("sa3", "max_pool", shape, pool::iterations(v, s2));
        for (stage, fine, coarse, keys) in [
            ("fp3", s2, 1, "sa2.npoint -> 1 point"),
            ("fp2", self.sa1.npoint, s2, "sa1.npoint -> sa2.npoint"),
            (
                "fp1",
                self.num_points,
                self.sa1.npoint,
                "num_points -> sa1.npoint",
            ),
        ] {
            let shape = format!("{keys} = {fine} -> {coarse} points");
            let preferred = interpolate::default_three_nn_variant(AdapterClass::Software, coarse);
            let v = interpolate::three_nn_variant_within(preferred, coarse, Some(budget));
            let nn = interpolate::three_nn_iterations(v, coarse);
            push(stage, "three_nn", format!("{shape} ({v:?} kernel)"), nn);
            let build = inverse_index::serial_build_iterations(3 * fine, coarse);
            push(stage, "inverse_index.build_serial", shape.clone(), build);
            let gather = inverse_index::gather_sum_iterations(3 * fine);
            push(stage, "gather_sum", shape, gather);
        }
        out
    }

    /// Refuses, before any data loads, a model whose shapes take a kernel past
    /// the loop `budget` of a software adapter ([`Error::LoopBudget`] naming the
    /// stage, the config values, the kernel and the budget).
    pub fn check_loop_budget(&self, budget: usize, adapter: &str) -> Result<()> {
        for c in self.loop_counts(budget) {
            let shape = || format!("model config {}: {}", c.stage, c.shape);
            crate::gpu::loops::check(c.kernel, shape, c.iterations, budget, adapter)?;
        }
        Ok(())
    }

    /// [`ModelConfig::check_loop_budget`] against `gpu`'s budget (none on hardware).
    pub fn check_adapter(&self, gpu: &crate::gpu::Gpu) -> Result<()> {
        match gpu.loop_budget() {
            Some(budget) => self.check_loop_budget(budget, &gpu.info.name),
            None => Ok(()),
        }
    }
}

/// "model config: fp3[1]": the key of layer `i` of list `list` in errors.
fn key_of(list: &str, i: usize) -> String {
    format!("model config: {list}[{i}]")
}

/// Output widths of the network's stages.
#[derive(Debug, Clone, Copy)]
pub struct Widths {
    pub sa1: usize,
    pub sa2: usize,
    pub sa3: usize,
    pub fp3: usize,
    pub fp2: usize,
    pub fp1: usize,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gpu::loops::SOFTWARE_LOOP_BUDGET as BUDGET;

    fn refusal(config: &ModelConfig) -> Option<String> {
        config
            .check_loop_budget(BUDGET, "lavapipe")
            .err()
            .map(|e| e.to_string())
    }

    #[test]
    fn presets_fit_the_software_loop_budget() {
        for name in ["paper", "lite", "tiny"] {
            let config = ModelConfig::preset(name).unwrap();
            assert_eq!(refusal(&config), None, "{name}");
            let counts = config.loop_counts(BUDGET);
            let kernels: Vec<_> = counts.iter().map(|c| c.kernel).collect();
            for k in [
                "ball_query",
                "inverse_index.build_serial",
                "three_nn",
                "max_pool",
            ] {
                assert!(kernels.contains(&k), "{name}: {kernels:?}");
            }
        }
    }

    /// SA1's serial inverse index runs 2 E + M iterations for E = npoint x
    /// nsample entries over M = num_points: at 512 x 56 over 2400 points it fits
    /// (59744), at 512 x 57 it does not, and 512 x 64 (sa2's nsample) is refused
    /// before any data loads.
    #[test]
    fn a_model_past_the_budget_is_refused_naming_the_stage_kernel_and_budget() {
        let mut config = ModelConfig::preset("paper").unwrap();
        config.sa1.nsample = 56;
        assert_eq!(refusal(&config), None);
        for k in [57, 64] {
            config.sa1.nsample = k;
            let e = refusal(&config).unwrap_or_else(|| panic!("sa1.nsample = {k} passed"));
            for want in [
                "inverse_index.build_serial",
                "model config sa1",
                &format!("sa1.nsample = {k}"),
                "budget of 60000",
                "lavapipe",
            ] {
                assert!(e.contains(want), "{want}: {e}");
            }
        }
    }
}
