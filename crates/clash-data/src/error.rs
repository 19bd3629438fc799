use std::path::PathBuf;
use thiserror::Error;

/// Everything that can be wrong with an episode file.
#[derive(Debug, Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Not gzip, truncated gzip, or not JSON.
    #[error("{path}: cannot decode ({reason})")]
    Decode { path: PathBuf, reason: String },
    /// A field is missing, has the wrong type, or an invalid value.
    #[error("{path}: {location}: field `{field}`: {reason}")]
    Field {
        path: PathBuf,
        location: String,
        field: String,
        reason: String,
    },
}
