//! Agents: anything that acts in an [`Environment`] until its episode ends.
//!
//! An agent is handed the environment wrapped by the episode runner, which ends the episode
//! at STOP or at the step limit: a `step` after that returns [`CoreError::EpisodeOver`], which
//! agents treat as the normal end of their loop.

pub mod baselines;

use clash_core::{CoreError, Environment, Episode};
use thiserror::Error;

pub use baselines::{HandcraftedAgent, OracleAgent, RandomAgent};

#[derive(Debug, Error)]
pub enum AgentError {
    #[error(transparent)]
    Env(#[from] CoreError),
    #[error("agent `{agent}` needs the goal of episode {episode_id}, and the split has none (test splits hide goals)")]
    NeedsGoal { agent: String, episode_id: u64 },
    #[error("unknown agent `{0}` (known: {known})", known = KNOWN_AGENTS.join(", "))]
    Unknown(String),
}

/// An agent that navigates one episode at a time.
pub trait Agent: Send {
    /// The name used in tables and run files.
    fn name(&self) -> String;
    /// Act until the episode ends. `seed` makes any randomness reproducible per episode.
    fn run_episode(
        &mut self,
        env: &mut dyn Environment,
        episode: &Episode,
        seed: u64,
    ) -> Result<(), AgentError>;
}

/// Take one action. `Ok(false)` when the episode is over afterwards or already was: after
/// STOP, or when the runner's step limit is reached.
pub fn act(env: &mut dyn Environment, action: clash_core::Action) -> Result<bool, AgentError> {
    match env.step(action) {
        Ok(_) => Ok(action != clash_core::Action::Stop),
        Err(e) if is_episode_over(&e) => Ok(false),
        Err(e) => Err(e.into()),
    }
}

/// Whether an environment error is the runner's normal end of episode.
pub fn is_episode_over(e: &CoreError) -> bool {
    matches!(e, CoreError::EpisodeOver)
}

/// The agents `clash eval --agent` knows in this build.
pub const KNOWN_AGENTS: &[&str] = &["random", "handcrafted", "oracle"];

/// Make an agent by name.
pub fn make_agent(name: &str) -> Result<Box<dyn Agent>, AgentError> {
    Ok(match name {
        "random" => Box::new(RandomAgent::default()),
        "handcrafted" => Box::new(HandcraftedAgent),
        "oracle" => Box::new(OracleAgent::default()),
        other => return Err(AgentError::Unknown(other.to_string())),
    })
}
