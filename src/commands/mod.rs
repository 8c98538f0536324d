//! The work behind the CLI subcommands, as library calls (tested directly).

pub mod bench;
pub mod sample;
pub mod synthetic;
pub mod views;
