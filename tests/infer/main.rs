//! Inference, fusion, ICP and rendering: one test binary, one adapter.

#[path = "../common/mod.rs"]
mod common;

mod fusion;
mod icp;
mod input;
mod render;
mod run;
