//! The one error type of renderloc. Every fallible public function returns [`Result`].
//!
//! Variants carry the context a user needs to fix the input (file, line, value); the C ABI maps
//! each variant to a stable status code (see `ffi`).

use std::path::Path;

/// Errors of every renderloc operation.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A text or binary file is malformed; `line` is 1-based (0 when not line-oriented).
    #[error("{path}:{line}: {msg}")]
    Parse { path: String, line: usize, msg: String },
    /// An argument is out of its domain (NaN, zero size, wrong length, unknown name…).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// The input is geometrically degenerate for the requested estimate (collinear, too few…).
    #[error("degenerate input: {0}")]
    Degenerate(String),
    /// A numerical method did not converge or produced a non-finite value.
    #[error("numerical failure: {0}")]
    Numerical(String),
    /// A feature or model contract that is not supported (unknown lens model, ONNX contract…).
    #[error("unsupported: {0}")]
    Unsupported(String),
    /// A learned model could not be loaded or run.
    #[error("model: {0}")]
    Model(String),
    /// Embree reported an error.
    #[error("embree: {0}")]
    Embree(String),
    /// An image could not be decoded, encoded or has an unusable size or format.
    #[error("image: {0}")]
    Image(String),
    /// The prior pose lies outside the map.
    #[error("prior outside map: {0}")]
    PriorOutsideMap(String),
    /// A configured resource limit (image size, triangles, texture bytes…) would be exceeded.
    #[error("resource limit exceeded: {0}")]
    ResourceLimit(String),
}

/// Result alias used throughout the crate.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error with the path it happened on.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().display().to_string(), source }
    }
    /// A parse error at `path:line`.
    pub fn parse(path: impl AsRef<Path>, line: usize, msg: impl Into<String>) -> Self {
        Error::Parse { path: path.as_ref().display().to_string(), line, msg: msg.into() }
    }
    /// An invalid-argument error.
    pub fn invalid(msg: impl Into<String>) -> Self {
        Error::InvalidArgument(msg.into())
    }
}

/// Fails with `InvalidArgument` naming `what` unless every value is finite.
pub fn ensure_finite(what: &str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(Error::invalid(format!("{what}: value #{i} is not finite ({})", values[i]))),
    }
}
