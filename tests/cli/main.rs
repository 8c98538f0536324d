//! The binaries, the import direction and the limits: one test binary, one adapter.

#[path = "../common/mod.rs"]
mod common;

mod bench;
mod layering;
mod limits;
mod sample;
mod train;
