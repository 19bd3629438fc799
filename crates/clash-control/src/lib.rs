//! Point-goal controllers: walk the agent to a waypoint with the low-level actions
//! (paper Sec. "Local Navigation Controller").
//!
//! - [`tryout::Tryout`]: ETPNav's rotate-then-forward with the Tryout heuristic;
//! - [`straight::SlideStraight`]: ETPNav's default with sliding on (rotate, then forward);
//! - [`map::MapController`]: an occupancy grid built online from LiDAR, A* with inflation and
//!   path following, replanning on collision: the stand-in for SLAM + `move_base`;
//! - the learned DD-PPO policy lives in `clash-ddppo` (it needs candle and a checkpoint);
//!   [`ControllerKind::Ddppo`] names it and `clash_agent::make_controller` loads it.
//!
//! A new controller implements [`Controller`] and gets a [`ControllerKind`] variant.

pub mod map;
pub mod straight;
pub mod tryout;

use clash_core::geometry::{heading_from_direction, wrap_angle_rad};
use clash_core::{Action, CoreError, Environment, Vec3};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// What one `go_to` did.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControlOutcome {
    /// Ended within the controller's tolerance of the target.
    pub reached: bool,
    pub steps: usize,
    pub collisions: usize,
    /// The episode ended (the runner's step limit) while walking.
    pub episode_over: bool,
}

/// Walks to a target point.
pub trait Controller: Send {
    fn name(&self) -> &str;
    /// Forget per-episode state (maps).
    fn reset(&mut self) {}
    fn go_to(
        &mut self,
        env: &mut dyn Environment,
        target: Vec3,
        rng: &mut ChaCha8Rng,
    ) -> Result<ControlOutcome, CoreError>;
}

/// Take one action, counting it (and its collision) in `out`. `Ok(false)` when the episode is
/// over. For controllers in other crates too (the learned one).
pub fn act(
    env: &mut dyn Environment,
    a: Action,
    out: &mut ControlOutcome,
) -> Result<bool, CoreError> {
    match env.step(a) {
        Ok(o) => {
            out.steps += 1;
            if o.collided {
                out.collisions += 1;
            }
            Ok(true)
        }
        Err(CoreError::EpisodeOver) => {
            out.episode_over = true;
            Ok(false)
        }
        Err(e) => Err(e),
    }
}

/// One forward step; returns whether the position changed (and whether the episode goes on).
pub(crate) fn forward(
    env: &mut dyn Environment,
    out: &mut ControlOutcome,
) -> Result<(bool, bool), CoreError> {
    let before = env.pose().position;
    let alive = act(env, Action::MoveForward, out)?;
    let moved = (env.pose().position - before).length() > 1e-4;
    Ok((alive, moved))
}

/// Turn by `deg` counter-clockwise, quantised to the turn angle: `round(deg / unit)` turns,
/// left up to 180°, right (the other way round) above, as ETPNav turns.
pub(crate) fn turn_deg(
    env: &mut dyn Environment,
    deg: f64,
    out: &mut ControlOutcome,
) -> Result<bool, CoreError> {
    let unit = env.action_config().turn_angle_deg;
    let d = deg.rem_euclid(360.0);
    let (action, amount) = if d > 180.0 {
        (Action::TurnRight, 360.0 - d)
    } else {
        (Action::TurnLeft, d)
    };
    for _ in 0..(amount / unit).round() as usize {
        if !act(env, action, out)? {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Turn to face `target` (quantised).
pub(crate) fn face(
    env: &mut dyn Environment,
    target: Vec3,
    out: &mut ControlOutcome,
) -> Result<bool, CoreError> {
    let pose = env.pose();
    let d = target - pose.position;
    if (d.x * d.x + d.z * d.z).sqrt() < 1e-9 {
        return Ok(true);
    }
    let err = wrap_angle_rad(heading_from_direction(d) - pose.heading_rad).to_degrees();
    turn_deg(env, err, out)
}

/// Distance between two points on the floor plane (x, z).
pub fn horizontal_distance(a: Vec3, b: Vec3) -> f64 {
    ((a.x - b.x).powi(2) + (a.z - b.z).powi(2)).sqrt()
}

/// The controllers by name (`--controller`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// ETPNav's rotate-then-forward with the Tryout heuristic.
    Tryout,
    /// Rotate, then forward, sliding along obstacles.
    Slide,
    /// Occupancy grid from LiDAR + A* (the stand-in for SLAM + move_base).
    Map,
    /// The learned point-goal policy (DD-PPO) on the front depth view and odometry.
    Ddppo,
}

impl ControllerKind {
    /// The command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            ControllerKind::Tryout => "tryout",
            ControllerKind::Slide => "slide",
            ControllerKind::Map => "map",
            ControllerKind::Ddppo => "ddppo",
        }
    }
    /// Whether the controller is a learned model that needs a checkpoint.
    pub fn is_learned(self) -> bool {
        self == ControllerKind::Ddppo
    }
    /// A fresh rule-based controller of this kind with its default settings; `None` for a
    /// learned one ([`ControllerKind::is_learned`]), which `clash_agent::make_controller`
    /// loads from its checkpoint.
    pub fn build(self) -> Option<Box<dyn Controller>> {
        match self {
            ControllerKind::Tryout => Some(Box::new(tryout::Tryout)),
            ControllerKind::Slide => Some(Box::new(straight::SlideStraight)),
            ControllerKind::Map => Some(Box::new(map::MapController::default())),
            ControllerKind::Ddppo => None,
        }
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
