//! Agents: the baselines and the hierarchical loop of ETPNav and CLASH (waypoints → map →
//! high-level policy → controller), with RSMP and UCM as high-level policies.
//!
//! The [`Agent`] trait and [`AgentError`] live in `clash-core` (as habitat-lab keeps `Agent` in
//! `habitat/core`), so the evaluation runner needs none of this crate's models; they are
//! re-exported here. [`AgentSpec`] and [`make_agent`] build an agent from typed choices.

pub mod baselines;
pub mod hierarchical;
pub mod rsmp;
pub mod spec;
pub mod ucm;

pub use baselines::{HandcraftedAgent, OracleAgent, RandomAgent};
pub use clash_core::{act, is_episode_over, Agent, AgentError};
pub use spec::{
    default_cwp_checkpoint, default_ddppo_checkpoint, default_rsmp_checkpoint, load_ddppo,
    load_planner, make_agent, make_controller, make_planner_agent, make_predictor,
    missing_shipped_model_hint, shipped_model_candidates, shipped_model_dir, AgentKind, AgentSpec,
    RlmrSpec, WaypointKind,
};
