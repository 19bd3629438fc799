//! The learned point-goal controller of clash: a DD-PPO policy (paper Sec. "RGB-D-based
//! point-goal navigation network"; Wijmans et al. 2019, habitat-lab's `ppo`/`ddppo`
//! baselines) that walks the agent to a waypoint with the low-level actions.
//!
//! - [`model`]: the policy network (depth CNN + point-goal and previous-action embeddings →
//!   GRU → actor over {STOP, FORWARD, LEFT, RIGHT} and critic), candle-style: a serde config,
//!   `new(vb)`, `forward`.
//! - [`ppo`]: the PPO math (GAE, advantage normalisation, the clipped surrogate, the clipped
//!   value loss, gradient-norm clipping), tested against hand-computed examples.
//! - [`checkpoint`]: the checkpoint folder (`config.json`, `model.safetensors`).
//! - [`controller`]: [`controller::DdppoController`], a `clash_control::Controller`.
//!
//! Training lives in `clash-train` (`clash_train::ddppo`), because it samples episodes in the
//! built-in world.
//!
//! Deviations from habitat-lab's `PointNavResNetPolicy`, all for a 2-core CPU: the visual
//! encoder is a three-layer CNN on one 32×32 depth view instead of a ResNet-50 on 256×256
//! RGB-D; the recurrent core is a one-layer GRU of 128 units instead of a two-layer LSTM of
//! 512; the STOP logit starts at −2 so that early, untrained episodes are not cut short by a
//! uniform policy's 25 % chance of stopping at each step.

pub mod checkpoint;
pub mod controller;
pub mod model;
pub mod ppo;

pub use checkpoint::DdppoPolicy;
pub use controller::DdppoController;
pub use model::{DdppoConfig, DdppoNet, PolicyInput};

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum DdppoError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: PathBuf, reason: String },
    #[error("config: {0}")]
    Config(String),
    #[error("observation: {0}")]
    Observation(String),
}
