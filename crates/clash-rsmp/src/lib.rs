//! RSMP, the reactive small-model planner of CLASH (paper Sec. "Reactive Small-Model
//! Planner"), in candle.
//!
//! - [`text`]: the frozen pretrained language encoder (all-MiniLM-L6-v2 by default) and its
//!   pruned f16 export for checkpoints;
//! - [`visual`]: the built-in world's view CNN (`F_V`) and its free labels;
//! - [`layers`], [`model`]: the network — back-door and front-door adjustment (Eq. 1–2),
//!   panorama encoder, local and global cross-modal branches, fusion (Eq. 7–8). At
//!   inference the instruction's part ([`model::InstructionMemory`]: the text branch and
//!   each cross-attention layer's keys and values) is computed once per episode, where
//!   DUET projects the keys and values again at every step; the outputs are the same;
//! - [`sample`]: one decision step built from the topological map, and batching;
//! - [`cache`]: decision samples on disk (features in f16, keyed by the view CNN's hash), so
//!   pretraining reads its corpus instead of rendering it;
//! - [`checkpoint`]: save / load a whole planner (every weight it needs) in one folder;
//! - [`dict`]: building the confounder dictionaries (K-means with 24 clusters);
//! - [`init`]: seeded initial weights for training from scratch (BERT's, as DUET and CLASH).

pub mod bert;
pub mod cache;
pub mod checkpoint;
pub mod dict;
pub mod dropout;
pub mod init;
pub mod layers;
pub mod model;
pub mod sample;
pub mod text;
pub mod visual;

pub use checkpoint::{Planner, PlannerFiles};
pub use model::{
    Batch, CandidateLogits, CausalConfig, Dictionaries, InstructionMemory, Rsmp, RsmpConfig,
    RsmpOutput, VisualBackdoorAt,
};
pub use sample::{DecisionSample, PlanSlot, TextStates};

use thiserror::Error;

#[derive(Debug, Error)]
pub enum RsmpError {
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        path: std::path::PathBuf,
        reason: String,
    },
    #[error("observation: {0}")]
    Observation(String),
    #[error("text: {0}")]
    Text(String),
    #[error("config: {0}")]
    Config(String),
}
