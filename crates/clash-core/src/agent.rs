//! The agent interface the episode runner drives, as habitat-lab's [`habitat/core/agent.py`](https://github.com/facebookresearch/habitat-lab/blob/3345a03dad75e656170621423421eb0b5d7813df/habitat-lab/habitat/core/agent.py).
//!
//! An agent is handed the environment wrapped by the episode runner, which ends the episode
//! at STOP or at the step limit: a `step` after that returns [`CoreError::EpisodeOver`], which
//! agents treat as the normal end of their loop ([`act`]).

use crate::{Action, CoreError, Counters, Environment, Episode};
use std::path::PathBuf;
use thiserror::Error;

/// Any error a component (a network, a waypoint predictor, a reasoner) reports, kept as the
/// source of the agent's error.
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Why an agent could not finish an episode (or could not be built).
#[derive(Debug, Error)]
pub enum AgentError {
    #[error(transparent)]
    Env(#[from] CoreError),
    #[error("agent `{agent}` needs the goal of episode {episode_id}, and the split has none (test splits hide goals)")]
    NeedsGoal { agent: String, episode_id: u64 },
    /// A part of the agent failed: `component` names it (`rsmp forward`, `waypoint predictor
    /// lidar`, …).
    #[error("{component}: {source}")]
    Component {
        component: String,
        #[source]
        source: BoxError,
    },
    /// A part of the agent got input it cannot use (no panorama, wrong number of views, …).
    #[error("{component}: {reason}")]
    Input { component: String, reason: String },
    /// A model could not be loaded; `hint` says how to get one.
    #[error("{what} {path}: {source} ({hint})")]
    Load {
        what: String,
        path: PathBuf,
        hint: String,
        #[source]
        source: BoxError,
    },
    /// A lock shared between worker threads was poisoned by a panic in another thread.
    #[error("{what} was poisoned by a panic in another worker")]
    Poisoned { what: String },
}

impl AgentError {
    /// A component failure with its source.
    pub fn component(component: impl Into<String>, source: impl Into<BoxError>) -> Self {
        AgentError::Component {
            component: component.into(),
            source: source.into(),
        }
    }
    /// A component that got input it cannot use.
    pub fn input(component: impl Into<String>, reason: impl Into<String>) -> Self {
        AgentError::Input {
            component: component.into(),
            reason: reason.into(),
        }
    }
    /// A poisoned lock.
    pub fn poisoned(what: impl Into<String>) -> Self {
        AgentError::Poisoned { what: what.into() }
    }
}

/// An agent that navigates one episode at a time.
pub trait Agent: Send {
    /// The name used in tables and run files.
    fn name(&self) -> String;
    /// Counters of the last episode (summed over a run in its summary): decision steps,
    /// large-model calls, fallbacks, …
    fn stats(&self) -> Counters {
        Counters::default()
    }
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
pub fn act(env: &mut dyn Environment, action: Action) -> Result<bool, AgentError> {
    match env.step(action) {
        Ok(_) => Ok(action != Action::Stop),
        Err(e) if is_episode_over(&e) => Ok(false),
        Err(e) => Err(e.into()),
    }
}

/// Whether an environment error is the runner's normal end of episode.
pub fn is_episode_over(e: &CoreError) -> bool {
    matches!(e, CoreError::EpisodeOver)
}
