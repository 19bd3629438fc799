//! Baseline agents: VLN-CE's random and handcrafted agents, and an oracle that follows the
//! geodesic path (it uses the goal, so it measures the world and the metrics, not a policy).

use crate::{act, Agent, AgentError};
use clash_core::{Action, Environment, Episode, GeodesicFollower};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Samples each action from the oracle action distribution of R2R-CE's training set, as
/// VLN-CE's `RandomAgent`: STOP 0.02, FORWARD 0.68, LEFT 0.15, RIGHT 0.15.
#[derive(Debug, Clone)]
pub struct RandomAgent {
    pub probs: [f64; 4],
}

impl Default for RandomAgent {
    fn default() -> Self {
        Self {
            probs: [0.02, 0.68, 0.15, 0.15],
        }
    }
}

impl Agent for RandomAgent {
    fn name(&self) -> String {
        "random".into()
    }
    fn run_episode(
        &mut self,
        env: &mut dyn Environment,
        _episode: &Episode,
        seed: u64,
    ) -> Result<(), AgentError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let actions = [
            Action::Stop,
            Action::MoveForward,
            Action::TurnLeft,
            Action::TurnRight,
        ];
        loop {
            let u: f64 = rng.gen();
            let mut acc = 0.0;
            let mut a = Action::TurnRight;
            for (k, p) in self.probs.iter().enumerate() {
                acc += p;
                if u < acc {
                    a = actions[k];
                    break;
                }
            }
            if !act(env, a)? {
                return Ok(());
            }
        }
    }
}

/// VLN-CE's `HandcraftedAgent`: a random number of right turns (0–24), then 37 forward steps
/// (R2R-CE's mean oracle path of 9.27 m), then STOP.
#[derive(Debug, Clone, Default)]
pub struct HandcraftedAgent;

impl Agent for HandcraftedAgent {
    fn name(&self) -> String {
        "handcrafted".into()
    }
    fn run_episode(
        &mut self,
        env: &mut dyn Environment,
        _episode: &Episode,
        seed: u64,
    ) -> Result<(), AgentError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let turns = rng.gen_range(0..=24);
        let plan = std::iter::repeat_n(Action::TurnRight, turns)
            .chain(std::iter::repeat_n(Action::MoveForward, 37))
            .chain([Action::Stop]);
        for a in plan {
            if !act(env, a)? {
                return Ok(());
            }
        }
        Ok(())
    }
}

/// Follows the geodesic shortest path to the goal with the low-level actions and stops within
/// `follower.goal_radius_m` of it. Privileged: it reads the goal.
#[derive(Debug, Clone, Default)]
pub struct OracleAgent {
    pub follower: GeodesicFollower,
}

impl Agent for OracleAgent {
    fn name(&self) -> String {
        "oracle".into()
    }
    fn run_episode(
        &mut self,
        env: &mut dyn Environment,
        episode: &Episode,
        _seed: u64,
    ) -> Result<(), AgentError> {
        let goal = episode
            .goal_position()
            .ok_or_else(|| AgentError::NeedsGoal {
                agent: self.name(),
                episode_id: episode.episode_id,
            })?;
        loop {
            // No path: nothing better to do than stop where we are.
            let a = self
                .follower
                .next_action(env, goal)?
                .unwrap_or(Action::Stop);
            if !act(env, a)? {
                return Ok(());
            }
        }
    }
}
