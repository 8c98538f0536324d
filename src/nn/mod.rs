//! The two-branch PointNet++ of the paper (Sec. III-B) on the GPU kernels of
//! `ops`: configuration, named parameters, forward and backward on the GPU
//! (`model`), one training step with Adam (`train_step`) and a CPU reference
//! composed from the ops' CPU twins (`cpu`).

pub mod config;
pub mod cpu;
pub mod elementwise;
pub mod input;
pub mod model;
pub mod params;
pub mod train_step;

pub use config::{GlobalSaConfig, InputYaw, ModelConfig, SaConfig};
pub use model::{
    Batch, GroupCompaction, LossValues, LossWeights, Model, Outputs, COMPACTION_MIN_SAVING,
};
pub use params::{parameter_shapes, parameter_table, NamedTensor, Parameters};
pub use train_step::TrainState;
