//! The network end to end and its training: one test binary, one adapter.

#[path = "../common/mod.rs"]
mod common;

mod nn_model;
mod train;
mod train_init;
