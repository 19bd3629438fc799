//! The learned waypoint predictor (CWP, Hong et al. 2022, as ETPNav and CLASH use it), in
//! candle.
//!
//! Per-view depth features (the depth image average-pooled to a `g × g` grid, in units of the
//! 10 m depth range) are projected to the hidden size and given a learned view embedding; a
//! transformer encoder whose attention lets each view see itself and its two neighbours
//! (circularly) mixes them; a per-view classifier gives 10 angles × 12 distances, and the 12
//! views are laid side by side and rolled by 5 bins (CWP's `HEATMAP_OFFSET`) into the
//! 120 × 12 heatmap that [`clash_waypoints::heatmap`] decodes.
//!
//! Training targets come from the built-in world through the `Environment` trait
//! ([`targets`]); [`train`] fits the model with a soft-target cross-entropy over the 1440
//! cells, the same softmax the decoder applies.

pub mod features;
pub mod model;
pub mod predictor;
pub mod targets;
pub mod train;

pub use model::{Cwp, CwpConfig};
pub use predictor::LearnedWaypointPredictor;

use thiserror::Error;

#[derive(Debug, Error)]
pub enum CwpError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        path: std::path::PathBuf,
        reason: String,
    },
    #[error("observation: {0}")]
    Observation(String),
    #[error(transparent)]
    Env(#[from] clash_core::CoreError),
    #[error(transparent)]
    Waypoint(#[from] clash_waypoints::WaypointError),
}
