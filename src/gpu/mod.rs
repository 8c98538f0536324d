//! Headless GPU runtime: adapter selection, typed tensors, a pipeline cache,
//! command recording and optional timestamp timing.

pub mod ceiling;
mod context;
pub mod loops;
pub mod reflect;
pub mod shaders;
mod stream;
mod tensor;

pub use context::{AdapterChoice, AdapterClass, Gpu, GpuInfo, Kernel};
pub use shaders::Shader;
pub use stream::{grid_1d, Binding, Stream, Timing};
pub use tensor::{DType, Tensor};
