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
    #[error("position [{:.3}, {:.3}, {:.3}] is not navigable in scene {scene}", .position[0], .position[1], .position[2])]
    NotNavigable { scene: String, position: [f64; 3] },
    #[error("target [{:.3}, {:.3}] has no navigable point within 1 m in scene {scene}", .target[0], .target[1])]
    NoNavigableNear { scene: String, target: [f64; 2] },
}

impl From<WorldError> for clash_core::CoreError {
    fn from(e: WorldError) -> Self {
        clash_core::CoreError::Backend(Box::new(e))
    }
}
