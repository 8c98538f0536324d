//! mechknow: mechanical knowledge from 3D point clouds.
//!
//! The PointNet++ operators run as WGSL compute shaders on wgpu (`gpu`, `ops`);
//! every kernel has a plain-Rust CPU twin in the same file for testing.

#![deny(rustdoc::broken_intra_doc_links, rustdoc::private_intra_doc_links)]

/// `name()` and `FromStr` for an option enum of unit variants from one table of
/// their command-line names, so the two cannot disagree; the error names the kind
/// of option and every name it takes.
macro_rules! option_names {
    ($what:literal, $ty:ident { $($variant:ident = $name:literal),+ $(,)? }) => {
        impl $ty {
            /// The name the command line and the JSON use.
            pub fn name(self) -> &'static str {
                match self {
                    $($ty::$variant => $name,)+
                }
            }
        }

        impl std::str::FromStr for $ty {
            type Err = String;
            fn from_str(s: &str) -> std::result::Result<Self, String> {
                match s {
                    $($name => Ok($ty::$variant),)+
                    _ => Err(format!(
                        "unknown {} '{s}' (expected {})",
                        $what,
                        crate::or_list(&[$($name),+])
                    )),
                }
            }
        }
    };
}

/// `a`, `a or b`, `a, b or c`.
fn or_list(names: &[&str]) -> String {
    match names.split_last() {
        Some((last, [])) => (*last).to_string(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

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
