use std::path::PathBuf;
use thiserror::Error;

/// Why training or data collection stopped.
#[derive(Debug, Error)]
pub enum TrainError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Rsmp(#[from] clash_rsmp::RsmpError),
    #[error(transparent)]
    Cwp(#[from] clash_cwp::CwpError),
    #[error(transparent)]
    Waypoints(#[from] clash_waypoints::WaypointError),
    #[error(transparent)]
    Env(#[from] clash_core::CoreError),
    #[error(transparent)]
    World(#[from] clash_world::WorldError),
    #[error(transparent)]
    Data(#[from] clash_data::DataError),
    #[error(transparent)]
    Ucm(#[from] clash_ucm::UcmError),
    #[error(transparent)]
    Eval(#[from] clash_eval::EvalError),
    #[error("episode {episode_id}: {source}")]
    Episode {
        episode_id: u64,
        #[source]
        source: clash_core::AgentError,
    },
    #[error(transparent)]
    Agent(#[from] clash_core::AgentError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("no `{prefix}*` scenes in {dir}")]
    NoScenes { prefix: String, dir: PathBuf },
    #[error("render at {scene} has no RGB-D view")]
    NoRgbd { scene: String },
    #[error("no decision steps were collected to build the dictionaries from")]
    NothingCollected,
    #[error("episode {0} has no goal")]
    NoGoal(u64),
    #[error("{what} was poisoned by a panic in another worker")]
    Poisoned { what: &'static str },
    #[error("bad setting: {0}")]
    Setting(String),
    #[error("the PyTorch baseline: {0}")]
    Baseline(String),
}

impl TrainError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> TrainError {
        let path = path.into();
        move |source| TrainError::Io { path, source }
    }
}
