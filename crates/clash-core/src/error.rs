use thiserror::Error;

/// Errors of the core layer, raised by environments and helpers that work on any of them.
#[derive(Debug, Error)]
pub enum CoreError {
    /// The environment cannot start the episode (for example its start is not navigable).
    #[error("episode {episode_id}: {reason}")]
    BadEpisode { episode_id: u64, reason: String },
    /// A step was requested after the episode had ended (STOP taken or step limit reached).
    #[error("episode is over: no more actions are accepted")]
    EpisodeOver,
    /// No episode was reset yet.
    #[error("environment has no episode: call reset first")]
    NoEpisode,
    /// A sensor reading that cannot be used (NaN, wrong size, ...).
    #[error("sensor {sensor}: {reason}")]
    Sensor { sensor: String, reason: String },
    /// Something asked for privileged simulator knowledge (geodesic distances, shortest
    /// paths) on an environment that has none, such as a robot.
    #[error("{what} needs privileged geodesic queries (a GeodesicOracle), and this environment has none (a robot, or a bridge without the simulator's navigation mesh)")]
    NeedsOracle { what: String },
    /// Anything the backend (world, bridge, robot) reports.
    #[error("environment backend: {0}")]
    Backend(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// Only the episode runner resets environments; an agent tried to.
    #[error("the episode runner resets environments; agents may not")]
    ResetByAgent,
}
