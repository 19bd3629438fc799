//! A shortest-path follower with the low-level actions, over any [`Environment`].
//!
//! It plays the role of habitat-lab's `ShortestPathFollower`: aim at the next corner of the
//! geodesic path, turn while the heading error exceeds half a turn step, else move forward.
//! The oracle agent and the ground-truth path generator both use it. It reads the
//! environment's [`GeodesicOracle`] (privileged), so it fails with
//! [`CoreError::NeedsOracle`] on an environment without one.

use crate::env::require_oracle;
use crate::geometry::{heading_from_direction, wrap_angle_rad};
use crate::{Action, CoreError, Environment, Vec3};

/// Follows geodesic paths with MOVE_FORWARD / TURN_LEFT / TURN_RIGHT.
#[derive(Debug, Clone, Copy)]
pub struct GeodesicFollower {
    /// Stop when the geodesic distance to the target is at most this. Defaults to one forward
    /// step, so that the follower ends within a step of its target.
    pub goal_radius_m: f64,
}

impl Default for GeodesicFollower {
    fn default() -> Self {
        Self {
            goal_radius_m: 0.25,
        }
    }
}

impl GeodesicFollower {
    /// The next action towards `target`, or `None` when no path exists. Returns STOP when the
    /// target is within `goal_radius_m`.
    pub fn next_action(
        &self,
        env: &mut dyn Environment,
        target: Vec3,
    ) -> Result<Option<Action>, CoreError> {
        let pose = env.pose();
        let half_turn = env.action_config().turn_angle_rad() / 2.0;
        let path = require_oracle(env, "the shortest-path follower")?
            .shortest_path(pose.position, target)?;
        if path.is_empty() {
            return Ok(None);
        }
        let length: f64 = path
            .windows(2)
            .map(|w| horizontal(w[1] - w[0]).length())
            .sum();
        if length <= self.goal_radius_m {
            return Ok(Some(Action::Stop));
        }
        // Aim at the first corner that is not (almost) where we stand.
        let aim = path
            .iter()
            .skip(1)
            .find(|p| horizontal(**p - pose.position).length() > 0.05)
            .copied()
            .unwrap_or(target);
        let desired = heading_from_direction(horizontal(aim - pose.position));
        let error = wrap_angle_rad(desired - pose.heading_rad);
        // A small tolerance keeps an exact half-turn error from flipping between turns.
        Ok(Some(if error > half_turn + 1e-9 {
            Action::TurnLeft
        } else if error < -half_turn - 1e-9 {
            Action::TurnRight
        } else {
            Action::MoveForward
        }))
    }
}

fn horizontal(v: Vec3) -> Vec3 {
    Vec3::new(v.x, 0.0, v.z)
}
