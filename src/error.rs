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
    /// A kernel's loops would run past what one invocation may run on this adapter
    /// (see [`crate::gpu::loops`]).
    #[error("{kernel}: {shape} needs {iterations} loop iterations per invocation, over the budget of {budget} on adapter '{adapter}' (software adapters end every loop of an invocation after 65535 iterations, silently); use fewer points or a smaller nsample there, or a hardware GPU (docs/operators.md, \"Loop budget\")")]
    LoopBudget {
        kernel: &'static str,
        shape: String,
        iterations: usize,
        budget: usize,
        adapter: String,
    },
    /// Wrong shapes or parameters handed to an operator.
    #[error("{op}: {message}")]
    Shape { op: &'static str, message: String },
    /// A validation or device error reported by wgpu.
    /// A dispatch whose buffers or parameters do not fit what its WGSL entry point
    /// declares (gpu::reflect).
    #[error("{op}: {message} (entry point {entry}, whose bindings are: {slots})")]
    Binding {
        op: &'static str,
        entry: String,
        message: String,
        slots: String,
    },
    #[error("GPU error: {0}")]
    Device(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Ply(#[from] PlyError),
    /// A checkpoint that cannot be read or does not fit: `origin` names the file
    /// (or what was being written).
    #[error("{origin}: {message}")]
    Checkpoint { origin: String, message: String },
    /// A training or data config (a TOML file, or `--set` overrides) that does not
    /// parse or holds an invalid value.
    #[error("{origin}: {message}")]
    Config { origin: String, message: String },
    /// A dataset directory, manifest or shard that is malformed or does not match
    /// what reads it.
    #[error("{origin}: {message}")]
    Dataset { origin: String, message: String },
    /// Any other invalid input, named in the message.
    #[error("{0}")]
    Invalid(String),
}

impl Error {
    /// An [`Error::Checkpoint`] about `origin`.
    pub fn checkpoint(origin: impl std::fmt::Display, message: impl Into<String>) -> Error {
        Error::Checkpoint {
            origin: origin.to_string(),
            message: message.into(),
        }
    }

    /// An [`Error::Config`] about `origin`.
    pub fn config(origin: impl std::fmt::Display, message: impl Into<String>) -> Error {
        Error::Config {
            origin: origin.to_string(),
            message: message.into(),
        }
    }

    /// An [`Error::Dataset`] about `origin`.
    pub fn dataset(origin: impl std::fmt::Display, message: impl Into<String>) -> Error {
        Error::Dataset {
            origin: origin.to_string(),
            message: message.into(),
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Builds an `Error::Shape` for operator `op`.
pub(crate) fn shape_error(op: &'static str, message: impl Into<String>) -> Error {
    Error::Shape {
        op,
        message: message.into(),
    }
}

/// Errors of the PLY reader and writer ([`crate::io::ply`]).
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    #[error("not a PLY file: the first line must be 'ply'")]
    BadMagic,
    #[error("unsupported PLY format '{0}': only ascii, binary_little_endian and binary_big_endian are supported")]
    UnsupportedFormat(String),
    #[error("bad PLY header line {line}: {msg}")]
    BadHeader { line: usize, msg: String },
    #[error("unknown PLY property type '{ty}' on header line {line}")]
    UnknownPropertyType { line: usize, ty: String },
    #[error("PLY file has no 'vertex' element")]
    MissingVertex,
    #[error(
        "truncated PLY body: data ends at element '{element}' row {row}, property '{property}'"
    )]
    Truncated {
        element: String,
        row: u64,
        property: String,
    },
    #[error("bad ascii PLY value on line {line}, token {token}: {msg}")]
    BadAscii {
        line: usize,
        token: usize,
        msg: String,
    },
    #[error(
        "negative list length {value} in element '{element}' row {row}, property '{property}'"
    )]
    BadListLength {
        element: String,
        row: u64,
        property: String,
        value: f64,
    },
    #[error("count mismatch: {0}")]
    CountMismatch(String),
    #[error("I/O error on {}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// I/O error from the writer given to [`write_ply`](crate::io::ply::write_ply) (no path known).
    #[error("I/O error while writing PLY: {0}")]
    Write(#[from] std::io::Error),
    /// A parse error from [`read_ply_file`](crate::io::ply::read_ply_file), with the file it came from.
    #[error("{}: {source}", .path.display())]
    File {
        path: PathBuf,
        #[source]
        source: Box<PlyError>,
    },
    #[error("vertex {index} has a non-finite coordinate: {axis} = {value}")]
    NonFiniteCoordinate {
        index: usize,
        axis: char,
        value: f64,
    },
    #[error("missing property '{0}'")]
    MissingProperty(String),
    #[error("duplicate property '{0}'")]
    DuplicateProperty(String),
    #[error("row index {index} out of range for {len} vertices")]
    RowOutOfRange { index: u32, len: usize },
    #[error("invalid {0}")]
    Invalid(String),
}
