//! mechknow: mechanical knowledge from 3D point clouds.
//!
//! The PointNet++ operators run as WGSL compute shaders on wgpu (`gpu`, `ops`);
//! every kernel has a plain-Rust CPU twin in the same file for testing.

#![deny(rustdoc::broken_intra_doc_links, rustdoc::private_intra_doc_links)]

pub mod commands;
pub mod data;
pub mod error;
// The kernel layers document every public item (CI lints with -D warnings).
#[warn(missing_docs)]
pub mod gpu;
pub mod infer;
pub mod io;
pub mod limits;
pub mod nn;
#[warn(missing_docs)]
pub mod ops;
pub mod raster;
pub mod render;
pub mod sim;
pub mod train;
pub mod vocab;

pub use error::{Error, Result};
