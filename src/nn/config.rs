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
        let config = match name {
            "paper" => ModelConfig {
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
            },
            "lite" => ModelConfig {
                num_points: 2400,
                sa1: sa(256, 0.02, 64, &[16, 16, 32]),
                sa2: sa(128, 0.05, 64, &[32, 32, 64]),
                sa3: GlobalSaConfig {
                    mlp: vec![64, 128, 256],
                },
                fp3: vec![64, 64],
                fp2: vec![64, 32],
                fp1: vec![32, 32, 32],
                head_hidden: 128,
                dropout: 0.5,
                pose_hidden: vec![128, 64],
                classes: 5,
                states: 3,
                center_input: false,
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
                dropout: 0.5,
                pose_hidden: vec![16, 16],
                classes: 5,
                states: 3,
                center_input: false,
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
