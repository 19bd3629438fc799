//! Core types shared by every part of clash.
//!
//! Conventions follow Habitat (and therefore R2R-CE) exactly, so that real episode files fit
//! without conversion:
//! - y is up; positions are `[x, y, z]` in metres;
//! - at heading 0 the agent looks along −z; heading grows counter-clockwise seen from above
//!   (a TURN_LEFT adds the turn angle);
//! - rotations are quaternions `[x, y, z, w]` about the y axis, as R2R-CE stores them.
//!
//! Nothing here knows which environment (built-in world, Habitat bridge, robot) is behind the
//! [`Environment`] trait, nor which agent drives it through [`Agent`] (as habitat-lab keeps
//! `Agent` in [`habitat/core/agent.py`](https://github.com/facebookresearch/habitat-lab/blob/3345a03dad75e656170621423421eb0b5d7813df/habitat-lab/habitat/core/agent.py), beside `Env`). Privileged simulator queries sit behind
//! [`GeodesicOracle`], apart from sensors and actions.

pub mod action;
pub mod agent;
pub mod counters;
pub mod env;
pub mod episode;
pub mod error;
pub mod follower;
pub mod geometry;
pub mod lidar_depth;
pub mod observation;
pub mod slot;

pub use action::{Action, ActionConfig};
pub use agent::{act, is_episode_over, Agent, AgentError, BoxError};
pub use counters::{Counter, Counters};
pub use env::{need_oracle, require_oracle, Environment, GeodesicOracle, StepOutcome};
pub use episode::{Episode, EpisodeInfo, Goal, GroundTruthPath, Instruction, TaskStyle};
pub use error::CoreError;
pub use follower::GeodesicFollower;
pub use geometry::{heading_from_quat, quat_from_heading, wrap_angle_rad, Pose};
pub use observation::{
    DepthImage, LidarConfig, LidarScan, Observation, Panorama, RgbImage, SensorConfig,
};
pub use slot::{GhostId, Slot, SlotIdError};

/// Re-exported so that users of the core types use the same vector type.
pub use glam::DVec3 as Vec3;
