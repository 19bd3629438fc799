//! The policy as a [`Controller`]: given a waypoint, it acts until it calls STOP or its step
//! budget runs out, reading the front depth view and the point goal from the agent's own
//! odometry (`Environment::pose`) at every low-level step, as habitat's
//! PointGoal-with-GPS+compass sensor gives it.

use crate::checkpoint::DdppoPolicy;
use crate::model::{PolicyInput, ACTIONS, NO_ACTION};
use crate::DdppoError;
use candle_core::{Device, Tensor, D};
use clash_control::{ControlOutcome, Controller};
use clash_core::geometry::{heading_from_direction, wrap_angle_rad};
use clash_core::{Action, CoreError, DepthImage, Environment, Pose, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// How an action is chosen from the policy's distribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionChoice {
    /// Draw from the distribution (habitat evaluates DD-PPO this way); seeded by the episode.
    Sample,
    /// The most probable action.
    Greedy,
}

/// The point-goal observation of `pose` towards `goal`: (distance, cos φ, sin φ), φ the goal's
/// bearing counter-clockwise from the heading.
pub fn point_goal(pose: &Pose, goal: Vec3) -> [f32; 3] {
    let d = goal - pose.position;
    let rho = (d.x * d.x + d.z * d.z).sqrt();
    if rho < 1e-9 {
        return [0.0, 1.0, 0.0];
    }
    let phi = wrap_angle_rad(heading_from_direction(d) - pose.heading_rad);
    [rho as f32, phi.cos() as f32, phi.sin() as f32]
}

/// Depth normalised to [0, 1] by `max_m`, appended to `out`; a NaN or negative depth is an
/// error naming the pixel (a real sensor's invalid reading must not steer the policy).
pub fn push_normalised_depth(
    depth: &DepthImage,
    max_m: f64,
    out: &mut Vec<f32>,
) -> Result<(), DdppoError> {
    let m = max_m as f32;
    for (i, &v) in depth.data_m.iter().enumerate() {
        if v.is_nan() || v < 0.0 {
            return Err(DdppoError::Observation(format!(
                "front depth pixel ({}, {}) is {v}",
                i % depth.width.max(1),
                i / depth.width.max(1)
            )));
        }
        out.push((v / m).min(1.0));
    }
    Ok(())
}

/// The learned point-goal controller.
pub struct DdppoController {
    policy: Arc<DdppoPolicy>,
    /// Most low-level actions one `go_to` takes.
    pub max_steps: usize,
    /// Within this horizontal distance of the target counts as reached.
    pub success_radius_m: f64,
    pub choice: ActionChoice,
}

impl DdppoController {
    /// Budget of 60 actions (a 3 m waypoint straight ahead takes 12, a turn-around 12 more) and
    /// the 0.25 m radius the policy was trained with; sampling.
    pub fn new(policy: Arc<DdppoPolicy>) -> Self {
        Self {
            policy,
            max_steps: 60,
            success_radius_m: 0.25,
            choice: ActionChoice::Sample,
        }
    }
    pub fn with_choice(mut self, choice: ActionChoice) -> Self {
        self.choice = choice;
        self
    }
    pub fn with_max_steps(mut self, n: usize) -> Self {
        self.max_steps = n;
        self
    }
    pub fn policy(&self) -> &DdppoPolicy {
        &self.policy
    }

    /// One forward pass: the action index and the new GRU state.
    pub fn decide(
        &self,
        depth: &DepthImage,
        goal: [f32; 3],
        prev: usize,
        hidden: &Tensor,
        rng: &mut ChaCha8Rng,
    ) -> Result<(usize, Tensor), DdppoError> {
        let cfg = &self.policy.net.config;
        let mut d = Vec::with_capacity(cfg.depth_px * cfg.depth_px);
        push_normalised_depth(depth, cfg.depth_max_m, &mut d)?;
        let input = PolicyInput::from_host(d, goal.to_vec(), &[prev], cfg.depth_px, &Device::Cpu)?;
        let mask = Tensor::ones((1, 1), candle_core::DType::F32, &Device::Cpu)?;
        let out = self.policy.net.forward(&input, hidden, &mask)?;
        let probs = candle_nn::ops::softmax(&out.logits, D::Minus1)?
            .squeeze(0)?
            .to_vec1::<f32>()?;
        if probs.iter().any(|p| !p.is_finite()) {
            return Err(DdppoError::Observation(format!(
                "the policy of {} gave non-finite action probabilities",
                self.policy.dir.display()
            )));
        }
        let a = match self.choice {
            ActionChoice::Greedy => argmax(&probs),
            ActionChoice::Sample => sample(&probs, rng.gen::<f32>()),
        };
        Ok((a, out.hidden))
    }
}

pub fn argmax(p: &[f32]) -> usize {
    p.iter()
        .enumerate()
        .fold(
            (0, f32::NEG_INFINITY),
            |b, (i, &v)| if v > b.1 { (i, v) } else { b },
        )
        .0
}

/// Inverse-CDF draw from `p` with a uniform `u` in [0, 1).
pub fn sample(p: &[f32], u: f32) -> usize {
    let mut acc = 0.0;
    for (i, &v) in p.iter().enumerate() {
        acc += v;
        if u < acc {
            return i;
        }
    }
    p.len().saturating_sub(1)
}

fn backend(e: DdppoError) -> CoreError {
    CoreError::Backend(Box::new(e))
}

impl Controller for DdppoController {
    fn name(&self) -> &str {
        "ddppo"
    }
    fn go_to(
        &mut self,
        env: &mut dyn Environment,
        target: Vec3,
        rng: &mut ChaCha8Rng,
    ) -> Result<ControlOutcome, CoreError> {
        let mut out = ControlOutcome::default();
        let px = self.policy.net.config.depth_px;
        let mut hidden = self
            .policy
            .net
            .zero_hidden(1, &Device::Cpu)
            .map_err(|e| backend(e.into()))?;
        let mut prev = NO_ACTION;
        for _ in 0..self.max_steps {
            let depth = env.front_depth(px)?;
            let goal = point_goal(&env.pose(), target);
            let (a, h) = self
                .decide(&depth, goal, prev, &hidden, rng)
                .map_err(backend)?;
            hidden = h;
            debug_assert!(a < ACTIONS);
            let action = Action::from_id(a as u8).unwrap_or(Action::Stop);
            if action == Action::Stop {
                break;
            }
            if !clash_control::act(env, action, &mut out)? {
                return Ok(out);
            }
            prev = a;
        }
        out.reached =
            clash_control::horizontal_distance(env.pose().position, target) < self.success_radius_m;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_point_goal_is_relative_to_the_heading() {
        // Heading 0 looks along −z; a goal 2 m along −x is 90° to the left (counter-clockwise).
        let pose = Pose::new(Vec3::new(1.0, 0.0, 1.0), 0.0);
        let g = point_goal(&pose, Vec3::new(-1.0, 0.0, 1.0));
        assert!((g[0] - 2.0).abs() < 1e-6);
        assert!(g[1].abs() < 1e-6 && (g[2] - 1.0).abs() < 1e-6, "{g:?}");
        let ahead = point_goal(&pose, Vec3::new(1.0, 0.0, -2.0));
        assert!((ahead[1] - 1.0).abs() < 1e-6 && ahead[2].abs() < 1e-6);
    }

    #[test]
    fn sampling_follows_the_cumulative_distribution() {
        let p = [0.1, 0.2, 0.3, 0.4];
        assert_eq!(sample(&p, 0.05), 0);
        assert_eq!(sample(&p, 0.25), 1);
        assert_eq!(sample(&p, 0.55), 2);
        assert_eq!(sample(&p, 0.99), 3);
        assert_eq!(argmax(&p), 3);
    }

    #[test]
    fn nan_depth_is_an_error_naming_the_pixel() {
        let mut d = DepthImage::new(4, 4);
        d.data_m[6] = f32::NAN;
        let e = push_normalised_depth(&d, 10.0, &mut Vec::new()).expect_err("NaN must be refused");
        assert!(e.to_string().contains("(2, 1)"), "{e}");
    }
}
