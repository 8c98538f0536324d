//! Catalogue, scenes, views, importers and readers: one test binary, one adapter.

#[path = "../common/mod.rs"]
mod common;

mod catalogue;
mod commands_views;
mod fuzz_readers;
mod import;
mod io_real_files;
mod objects;
mod scenes;
mod upside_down;
mod views;
