//! One error type for the library: every failure names what was wrong.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// No adapter could be opened; `tried` lists every adapter or backend considered.
    #[error("no usable GPU adapter: {reason}\n  tried: {tried}\n  hint: install a Vulkan driver (Debian: `apt-get install mesa-vulkan-drivers`), or set WGPU_BACKEND=gl to use Mesa's OpenGL, or pick one with --adapter / MECHKNOW_ADAPTER")]
    NoAdapter { reason: String, tried: String },
    /// The adapter exists but a limit or feature is too small for our kernels.
    #[error("adapter '{adapter}' is unsuitable: limit {limit} is {have}, mechknow needs {need}")]
    LimitTooSmall {
        adapter: String,
        limit: &'static str,
        have: u64,
        need: u64,
    },
    #[error("tensor '{name}' needs {bytes} bytes but adapter '{adapter}' allows at most {limit} bytes per storage binding")]
    BufferTooLarge {
        name: String,
        bytes: u64,
        limit: u64,
        adapter: String,
    },
    /// Wrong shapes or parameters handed to an operator.
    #[error("{op}: {message}")]
    Shape { op: &'static str, message: String },
    /// A validation or device error reported by wgpu.
    #[error("GPU error: {0}")]
    Device(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Ply(#[from] crate::io::ply::PlyError),
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Builds an `Error::Shape` for operator `op`.
pub(crate) fn shape_error(op: &'static str, message: impl Into<String>) -> Error {
    Error::Shape {
        op,
        message: message.into(),
    }
}
