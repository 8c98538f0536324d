//! Safetensors shards of labelled scenes (owner: scenes work, issue 3).
//!
//! Tensors per shard: `points` [S, N, 4] f32 (x, y, z, activated), `labels` [S, N] u8
//! (function class ids), `states` [S, 3, 7] f32, `offsets` [S, 3, 7] f32, `function`
//! [S] u8, plus per-scene object ids and instance names; metadata holds the schema
//! version and the generation config.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Dataset splits (by instance).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

/// All scenes of one split, in memory, flat row-major arrays.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneSet {
    /// Points per scene (N).
    pub num_points: usize,
    /// [S, N, 4]
    pub points: Vec<f32>,
    /// [S, N]
    pub labels: Vec<u8>,
    /// [S, 3, 7] original state poses.
    pub states: Vec<f32>,
    /// [S, 3, 7] state poses with positions relative to their anchor part centroid.
    pub offsets: Vec<f32>,
    /// [S] scene function class id.
    pub function: Vec<u8>,
    /// [S] "first+second" instance names (second empty for single objects).
    pub instances: Vec<String>,
}

impl SceneSet {
    pub fn len(&self) -> usize {
        self.function.len()
    }
    pub fn is_empty(&self) -> bool {
        self.function.is_empty()
    }
}

/// Loads and validates every shard of `split` under `dir` (shapes, dtypes, ranges);
/// an error names the bad shard.
pub fn load_split(dir: &Path, split: Split) -> Result<SceneSet> {
    Err(Error::Invalid(format!(
        "{}: loading the {} split is not built yet",
        dir.display(),
        split.name()
    )))
}
