//! The largest sizes mechknow accepts, in one place.
//!
//! Every size that reaches an allocation (host or GPU) is checked against these when
//! a config or command line is parsed, so a typo such as `--points 100000000000`
//! is an error naming the key instead of an aborted allocation. Each limit is far
//! above the paper's values (in brackets) and below what a machine with a few GiB
//! can hold.

use crate::{Error, Result};

/// Surface points sampled per mesh: `samples_per_instance`, `views --points` (100,000).
pub const SURFACE_POINTS: usize = 10_000_000;
/// Partial views per instance: `views.views`, `views --views` (10).
pub const VIEWS: usize = 1_000;
/// Side of a camera image in pixels: `views.intrinsics.width` / `height` (640 x 480).
pub const IMAGE_SIDE: u32 = 4_096;
/// Points per scene and network input: `points_per_scene`, `model.num_points`,
/// `bench --points` (2,400). `sa1.npoint` is at most `num_points`, `sa2.npoint` at
/// most `sa1.npoint`.
pub const POINTS_PER_SCENE: usize = 100_000;
/// Scenes per shard file: `shard_size` (1,000).
pub const SHARD_SIZE: usize = 100_000;
/// Points in one shard, `shard_size * points_per_scene` (2.4 million; 16 bytes each).
pub const SHARD_POINTS: usize = 1 << 28;
/// Scenes per pair type and split: `scenes_per_pair.*` (500).
pub const SCENES_PER_PAIR: usize = 100_000;
/// Catalogue instances per category: `catalogue.*` (33).
pub const CATALOGUE_INSTANCES: usize = 10_000;
/// Clouds per training or benchmark batch: `batch`, `bench --batch` (32).
pub const BATCH: usize = 1_024;
/// Neighbours per ball: `model.sa1.nsample`, `model.sa2.nsample` (32, 64); also at
/// most the points grouped (`num_points`, `sa1.npoint`).
pub const NSAMPLE: usize = 1_024;
/// Group entries per cloud, `npoint * nsample` of a set abstraction (16,384).
pub const GROUP_ENTRIES: usize = 1 << 22;
/// Channels of one layer: MLP widths, `head_hidden`, `pose_hidden` (512).
pub const WIDTH: usize = 8_192;
/// Function classes: `model.classes` (5; labels are bytes).
pub const CLASSES: usize = 256;
/// Predicted states: `model.states` (3).
pub const STATES: usize = 64;

/// `Err` naming `key`, its value and the limit when `value > max`.
pub fn check(key: &str, value: usize, max: usize) -> Result<()> {
    if value > max {
        return Err(over(key, value as u128, max as u128));
    }
    Ok(())
}

/// The error for `key = value` above `max`.
pub fn over(key: &str, value: u128, max: u128) -> Error {
    Error::Invalid(format!(
        "{key} = {value} is over the limit of {max} (limits: docs/data.md)"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_accepts_the_limit_and_names_key_value_and_limit_above_it() {
        assert!(check("batch", BATCH, BATCH).is_ok());
        let e = check("batch", BATCH + 1, BATCH).unwrap_err().to_string();
        assert!(
            e.contains("batch = 1025") && e.contains("limit of 1024"),
            "{e}"
        );
    }
}
