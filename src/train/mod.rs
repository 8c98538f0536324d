//! Training: configuration, the loop behind `gpu-train`, checkpoints,
//! validation metrics and `mechknow eval`.

pub mod checkpoint;
pub mod config;
pub mod eval;
pub mod init;
pub mod metrics;
pub mod plot;
pub mod run;
pub mod state;

pub use checkpoint::Checkpoint;
pub use config::{Freeze, PoseTarget, Replay, TrainConfig};
pub use run::{train, TrainOptions, TrainSummary};
