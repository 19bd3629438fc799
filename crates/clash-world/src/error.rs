use std::path::PathBuf;
use thiserror::Error;

/// Errors of the built-in world.
#[derive(Debug, Error)]
pub enum WorldError {
    #[error("scene file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("scene file {path}: {reason}")]
    BadScene { path: PathBuf, reason: String },
    #[error("scene `{scene_id}` is not in the library at {dir} (scene ids of the built-in world look like clash/<name>/<name>.json)")]
    UnknownScene { scene_id: String, dir: PathBuf },
    #[error("image {path}: {reason}")]
    Image { path: PathBuf, reason: String },
}

impl From<WorldError> for clash_core::CoreError {
    fn from(e: WorldError) -> Self {
        clash_core::CoreError::Backend(e.to_string())
    }
}
