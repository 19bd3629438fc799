//! The task layer between an agent and its environment: ends the episode at STOP or at the
//! step limit, and records the trace the measures are computed from.

use crate::measures::EpisodeTrace;
use clash_core::{
    require_oracle, Action, ActionConfig, CoreError, DepthImage, Environment, Episode,
    GeodesicOracle, Observation, Pose, RgbImage, StepOutcome, Vec3,
};

/// Wraps an environment for one episode. `E` is the environment itself (the Python
/// package's `VlnEnv` owns one across episodes) or a `&mut dyn Environment` borrowed for the
/// episode (the runner).
pub struct Recorder<E> {
    inner: E,
    goal: Option<Vec3>,
    max_steps: usize,
    pub trace: EpisodeTrace,
    over: bool,
}

impl<E: Environment> Recorder<E> {
    /// Reset `inner` to `episode` and start recording.
    pub fn start(mut inner: E, episode: &Episode, max_steps: usize) -> Result<Self, CoreError> {
        inner.reset(episode)?;
        let goal = episode.goal_position();
        let mut r = Self {
            inner,
            goal,
            max_steps,
            trace: EpisodeTrace::default(),
            over: false,
        };
        let pose = r.inner.pose();
        r.push(pose)?;
        Ok(r)
    }

    fn push(&mut self, pose: Pose) -> Result<(), CoreError> {
        let p = pose.position.to_array();
        if self.trace.positions.last() == Some(&p) {
            // Turning in place: the heading of the current entry changes.
            if let Some(h) = self.trace.headings.last_mut() {
                *h = pose.heading_rad;
            }
            return Ok(());
        }
        self.trace.positions.push(p);
        self.trace.headings.push(pose.heading_rad);
        if let Some(goal) = self.goal {
            // The distance measures (NE, SR, SPL, OSR) are geodesic: privileged.
            let d = require_oracle(&mut self.inner, "the distance-to-goal measures")?
                .geodesic_distance(pose.position, goal)?;
            self.trace.distances.push(d);
        }
        Ok(())
    }

    pub fn is_over(&self) -> bool {
        self.over
    }

    pub fn finish(self) -> EpisodeTrace {
        self.trace
    }

    /// The trace so far and the environment, for its next episode.
    pub fn into_parts(self) -> (EpisodeTrace, E) {
        (self.trace, self.inner)
    }

    /// The wrapped environment (its privileged queries, for a caller outside the episode).
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.inner
    }
}

impl<E: Environment> Environment for Recorder<E> {
    fn reset(&mut self, _episode: &Episode) -> Result<(), CoreError> {
        Err(CoreError::ResetByAgent)
    }

    fn step(&mut self, action: Action) -> Result<StepOutcome, CoreError> {
        if self.over {
            return Err(CoreError::EpisodeOver);
        }
        let out = self.inner.step(action)?;
        self.trace.steps += 1;
        if out.collided {
            self.trace.collisions += 1;
        }
        self.push(out.pose)?;
        if action == Action::Stop {
            self.trace.stopped = true;
            self.over = true;
        } else if self.trace.steps >= self.max_steps {
            self.over = true;
        }
        Ok(out)
    }

    fn pose(&self) -> Pose {
        self.inner.pose()
    }
    fn observe(&mut self) -> Result<Observation, CoreError> {
        self.inner.observe()
    }
    fn observe_parts(&mut self, panorama: bool, lidar: bool) -> Result<Observation, CoreError> {
        self.inner.observe_parts(panorama, lidar)
    }
    // Delegated, not left to the trait's default: that one renders a whole panorama.
    fn front_depth(&mut self, size_px: usize) -> Result<DepthImage, CoreError> {
        self.inner.front_depth(size_px)
    }
    fn equirect_rgb(&mut self, width: usize, height: usize) -> Result<RgbImage, CoreError> {
        self.inner.equirect_rgb(width, height)
    }
    fn action_config(&self) -> ActionConfig {
        self.inner.action_config()
    }
    fn oracle(&mut self) -> Option<&mut dyn GeodesicOracle> {
        self.inner.oracle()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An environment whose panorama is an error: only its own front view may be used.
    struct FrontOnly;
    impl Environment for FrontOnly {
        fn reset(&mut self, _e: &Episode) -> Result<(), CoreError> {
            Ok(())
        }
        fn step(&mut self, _a: Action) -> Result<StepOutcome, CoreError> {
            Ok(StepOutcome {
                pose: self.pose(),
                collided: false,
            })
        }
        fn pose(&self) -> Pose {
            Pose::new(Vec3::ZERO, 0.0)
        }
        fn observe(&mut self) -> Result<Observation, CoreError> {
            Err(CoreError::Sensor {
                sensor: "panorama".into(),
                reason: "rendered".into(),
            })
        }
        fn front_depth(&mut self, size_px: usize) -> Result<DepthImage, CoreError> {
            let mut d = DepthImage::new(size_px, size_px);
            d.data_m.fill(7.0);
            Ok(d)
        }
        fn action_config(&self) -> ActionConfig {
            ActionConfig::default()
        }
    }

    #[test]
    fn the_front_depth_view_passes_through_without_a_panorama() {
        let episode = Episode {
            episode_id: 1,
            trajectory_id: 1,
            scene_id: "s".into(),
            start_position: [0.0; 3],
            start_rotation: [0.0, 0.0, 0.0, 1.0],
            info: None,
            goals: Vec::new(),
            instruction: clash_core::Instruction {
                instruction_text: String::new(),
                instruction_tokens: Vec::new(),
            },
            reference_path: None,
            obj_id: None,
            object_category: None,
            object_position: None,
        };
        let mut env = FrontOnly;
        let mut r = Recorder::start(&mut env, &episode, 10).expect("start");
        let d = r
            .front_depth(8)
            .expect("the wrapped environment's own front view");
        assert_eq!((d.width, d.at(3, 3)), (8, 7.0));
    }
}
