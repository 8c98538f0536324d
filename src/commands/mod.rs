//! The work behind the CLI subcommands, as library calls (tested directly).

// pub mod bench; (enabled once every op lands)
pub mod sample;
pub mod sample_scene;
