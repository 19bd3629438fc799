use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum EvalError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: could not write the record as JSON: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: line {line}: {reason}")]
    BadRecord {
        path: PathBuf,
        line: usize,
        reason: String,
    },
    #[error("run directory {dir} was started with other arguments ({what}); use another --out or delete it")]
    ManifestMismatch { dir: PathBuf, what: String },
    #[error("episode {episode_id}: {source}")]
    Episode {
        episode_id: u64,
        source: clash_core::AgentError,
    },
    #[error("bad --shard `{0}`: expected i/n with 0 ≤ i < n")]
    BadShard(String),
    #[error("run folder {dir} is being written by another process ({holder}); wait for it to finish, or stop it, or use another --out")]
    Locked { dir: PathBuf, holder: String },
    #[error(
        "{what}: episode {episode_id} is in the records twice; a summary counts each episode once"
    )]
    Duplicate { what: String, episode_id: u64 },
    #[error("--shard auto: {0}")]
    Slurm(String),
    #[error("merge: {0}")]
    Merge(String),
    #[error("--instructions shuffled cannot give each of the {planned} planned episodes another route's instruction: too many follow trajectory {trajectory} of {scene} (raise --limit)")]
    OneRoute {
        planned: usize,
        trajectory: u64,
        scene: String,
    },
}

/// `value` as JSON (pretty when asked) for the file `path`; a value that cannot be written
/// (a map with non-string keys, a failing `Serialize`) is an error naming the file, never
/// an empty line.
pub(crate) fn to_json<T: serde::Serialize + ?Sized>(
    path: &std::path::Path,
    value: &T,
    pretty: bool,
) -> Result<String, EvalError> {
    let r = if pretty {
        serde_json::to_string_pretty(value)
    } else {
        serde_json::to_string(value)
    };
    r.map_err(|source| EvalError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// `EvalError::Io` for `path`, for `map_err`.
pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> EvalError + '_ {
    move |source| EvalError::Io {
        path: path.into(),
        source,
    }
}
