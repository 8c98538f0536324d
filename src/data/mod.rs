//! Training data: meshes, the procedural catalogue, importers, surface
//! sampling, GPU partial views, labelled object pairs, state labels and shards.
//!
//! The shared vocabulary (categories, parts, functions, meshes, labelled clouds)
//! lives in `mesh`; every other module builds on it.

pub mod catalogue;
pub mod config;
pub mod drawer;
pub mod generate;
pub mod import;
pub mod mesh;
pub mod objects;
pub mod pairs;
pub mod resample;
pub mod rules;
pub mod scan;
pub mod scene;
pub mod shard;
pub mod states;
pub mod surface;
pub mod upside_down;
pub mod validate;
pub mod views;

pub use mesh::{Category, Function, LabelledCloud, Mesh, Part};
