//! Task success in simulation and the contain chain: one test binary, one adapter.

#[path = "../common/mod.rs"]
mod common;

mod chain_contain;
mod contain;
mod success;
