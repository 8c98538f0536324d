//! Training data (issue 3): meshes, the procedural catalogue, importers, surface
//! sampling, GPU partial views, labelled object pairs, state labels and shards.
//!
//! The shared vocabulary (categories, parts, functions, meshes, labelled clouds)
//! lives in `mesh`; every other module builds on it.

pub mod catalogue;
pub mod import;
pub mod mesh;
pub mod resample;
pub mod rules;
pub mod shard;
pub mod surface;
pub mod validate;
pub mod views;

pub use mesh::{Category, Function, LabelledCloud, Mesh, Part};
