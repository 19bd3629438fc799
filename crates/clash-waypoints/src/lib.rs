//! Candidate waypoints around the agent (paper Sec. "Waypoint Predictor").
//!
//! - [`lidar`]: the training-free LiDAR clustering predictor (paper Algorithm 2);
//! - [`heatmap`]: decoding a 120-angle × 12-distance heatmap with NMS, as the learned
//!   predictor of CWP/ETPNav does.
//!
//! Headings follow clash-core: counter-clockwise positive, relative to the agent's heading.

pub mod heatmap;
pub mod lidar;

use clash_core::{Pose, Vec3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// One candidate waypoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Waypoint {
    /// Distance from the agent (metres).
    pub distance_m: f64,
    /// Direction relative to the agent's heading, counter-clockwise positive, in (−π, π].
    pub heading_rad: f64,
    /// Position in the world frame.
    pub position: Vec3,
    /// Score of the predictor (heatmap probability, or cluster size share for LiDAR).
    pub score: f64,
}

impl Waypoint {
    /// Build from a robot-frame polar position.
    pub fn from_polar(pose: &Pose, distance_m: f64, heading_rad: f64, score: f64) -> Self {
        let h = clash_core::wrap_angle_rad(heading_rad);
        let dir = clash_core::geometry::forward_from_heading(pose.heading_rad + h);
        Self {
            distance_m,
            heading_rad: h,
            position: pose.position + dir * distance_m,
            score,
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum WaypointError {
    #[error("LiDAR scan is empty")]
    EmptyScan,
    #[error("LiDAR scan has no usable ray: all {rays} ranges are NaN or negative")]
    NoValidRays { rays: usize },
    #[error("LiDAR scan: angle increment {0} is not a positive finite angle")]
    BadIncrement(f64),
    #[error("heatmap has {got} values, expected {angles} × {distances} = {expected}")]
    HeatmapShape {
        got: usize,
        angles: usize,
        distances: usize,
        expected: usize,
    },
    #[error("heatmap value {index} is {value} (not finite)")]
    HeatmapValue { index: usize, value: f32 },
    #[error("waypoint config: {0}")]
    Config(String),
}

/// Anything that proposes waypoints from an observation.
pub trait WaypointPredictor: Send {
    fn name(&self) -> &str;
    /// Whether `predict` reads the panorama (the agent renders only what is needed).
    fn needs_panorama(&self) -> bool {
        false
    }
    /// Whether `predict` reads the LiDAR scan.
    fn needs_lidar(&self) -> bool {
        false
    }
    /// Candidates around the agent. `obs` carries the sensors the predictor needs.
    fn predict(&mut self, obs: &clash_core::Observation) -> Result<Vec<Waypoint>, PredictError>;
}

/// Errors of a predictor, with the reason text (learned predictors add their own).
#[derive(Debug, Error)]
pub enum PredictError {
    #[error(transparent)]
    Waypoint(#[from] WaypointError),
    #[error("observation lacks {0}")]
    Missing(&'static str),
    #[error("{0}")]
    Model(String),
}
