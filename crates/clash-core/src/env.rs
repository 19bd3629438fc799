//! The seam between agents and worlds, and the privileged queries some worlds can answer.

use crate::{
    Action, ActionConfig, CoreError, DepthImage, Episode, Observation, Pose, RgbImage, Vec3,
};

/// What one low-level action did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub pose: Pose,
    /// The move was blocked (in part): the agent ended further than 1e-5 m from where the
    /// unobstructed move would have put it (habitat-sim's rule).
    pub collided: bool,
}

/// An environment the agent acts in: the built-in world, a Habitat bridge or a robot bridge.
/// Everything above this trait works the same with any of them.
///
/// Sensors and actions only: what only a simulator knows (geodesic distances, shortest paths,
/// the navigable area) sits behind [`GeodesicOracle`], offered through [`Environment::oracle`]
/// by environments that have one (habitat-lab keeps its `ShortestPathFollower` and the
/// `DistanceToGoal` measure on the simulator, not on the agent's sensors, for the same reason).
///
/// Environments do not end episodes themselves: the episode runner counts actions and stops
/// on STOP or at the step limit, so the rule is the same for every backend.
pub trait Environment {
    /// Start `episode`: place the agent at its start pose.
    fn reset(&mut self, episode: &Episode) -> Result<(), CoreError>;
    /// Execute one low-level action. STOP does not move the agent.
    fn step(&mut self, action: Action) -> Result<StepOutcome, CoreError>;
    /// The agent's current pose.
    fn pose(&self) -> Pose;
    /// Render the sensors at the current pose.
    fn observe(&mut self) -> Result<Observation, CoreError>;
    /// Render only the parts asked for (an empty panorama or no LiDAR otherwise). Backends
    /// where sensors cost time override it; the default renders everything.
    fn observe_parts(&mut self, panorama: bool, lidar: bool) -> Result<Observation, CoreError> {
        let mut o = self.observe()?;
        if !panorama {
            o.panorama.views.clear();
        }
        if !lidar {
            o.lidar = None;
        }
        Ok(o)
    }
    /// The front depth view (the camera looking along the agent's heading) at
    /// `size_px × size_px`, for policies that read one view per low-level step (the learned
    /// point-goal controller). Backends where rendering costs time override it to render
    /// only that view at that size; the default renders the panorama and box-averages
    /// view 0's depth image down (or repeats pixels up) to `size_px`.
    fn front_depth(&mut self, size_px: usize) -> Result<DepthImage, CoreError> {
        let o = self.observe_parts(true, false)?;
        let depth = o
            .panorama
            .views
            .first()
            .and_then(|v| v.depth.as_ref())
            .ok_or_else(|| CoreError::Sensor {
                sensor: "front depth".into(),
                reason: "the panorama has no depth image in view 0".into(),
            })?;
        Ok(resample_depth(depth, size_px))
    }
    /// An equirectangular RGB panorama `width × height` at the camera (centre column = the
    /// agent's heading, left half = its left, rows +90° to −90° elevation), as a panoramic
    /// camera (the paper's robot carries an Insta360) exports it. The default says this
    /// environment has no such camera; the built-in world renders one.
    fn equirect_rgb(&mut self, width: usize, height: usize) -> Result<RgbImage, CoreError> {
        let _ = (width, height);
        Err(CoreError::Sensor {
            sensor: "equirectangular camera".into(),
            reason: "this environment has none".into(),
        })
    }
    /// Sizes of the low-level actions.
    fn action_config(&self) -> ActionConfig;
    /// The privileged queries of a simulator, when this environment has them (a robot has
    /// none). Teachers, oracle agents, the simulated reasoner and the measures use it; an
    /// agent that acts from its sensors alone never needs it.
    fn oracle(&mut self) -> Option<&mut dyn GeodesicOracle> {
        None
    }
}

/// A borrowed environment is one: wrappers that own theirs (the episode recorder) also take
/// one borrowed for an episode.
impl<T: Environment + ?Sized> Environment for &mut T {
    fn reset(&mut self, episode: &Episode) -> Result<(), CoreError> {
        (**self).reset(episode)
    }
    fn step(&mut self, action: Action) -> Result<StepOutcome, CoreError> {
        (**self).step(action)
    }
    fn pose(&self) -> Pose {
        (**self).pose()
    }
    fn observe(&mut self) -> Result<Observation, CoreError> {
        (**self).observe()
    }
    fn observe_parts(&mut self, panorama: bool, lidar: bool) -> Result<Observation, CoreError> {
        (**self).observe_parts(panorama, lidar)
    }
    fn front_depth(&mut self, size_px: usize) -> Result<DepthImage, CoreError> {
        (**self).front_depth(size_px)
    }
    fn equirect_rgb(&mut self, width: usize, height: usize) -> Result<RgbImage, CoreError> {
        (**self).equirect_rgb(width, height)
    }
    fn action_config(&self) -> ActionConfig {
        (**self).action_config()
    }
    fn oracle(&mut self) -> Option<&mut dyn GeodesicOracle> {
        (**self).oracle()
    }
}

/// Privileged knowledge of a simulated world: geodesics over its navigation mesh.
pub trait GeodesicOracle {
    /// Shortest navigable distance (metres) between two points; `f64::INFINITY` when no path
    /// exists.
    fn geodesic_distance(&mut self, from: Vec3, to: Vec3) -> Result<f64, CoreError>;
    /// Corner points of a shortest navigable path from `from` to `to` (both included); empty
    /// when no path exists.
    fn shortest_path(&mut self, from: Vec3, to: Vec3) -> Result<Vec<Vec3>, CoreError>;
    /// Whether the agent's base can stand at `point`.
    fn is_navigable(&self, point: Vec3) -> bool;
}

/// The oracle of `env`, or [`CoreError::NeedsOracle`] naming `what` needs it.
pub fn require_oracle<'a>(
    env: &'a mut dyn Environment,
    what: &str,
) -> Result<&'a mut dyn GeodesicOracle, CoreError> {
    need_oracle(env.oracle(), what)
}

/// `oracle` (as an environment offered it), or [`CoreError::NeedsOracle`] naming `what`
/// needs it.
pub fn need_oracle<'a>(
    oracle: Option<&'a mut dyn GeodesicOracle>,
    what: &str,
) -> Result<&'a mut dyn GeodesicOracle, CoreError> {
    oracle.ok_or_else(|| CoreError::NeedsOracle {
        what: what.to_string(),
    })
}

/// `depth` resampled to `size × size`: each output pixel is the mean of the source pixels
/// whose centres fall in it (box filter), or the nearest source pixel when upsampling.
pub fn resample_depth(depth: &DepthImage, size: usize) -> DepthImage {
    let mut out = DepthImage::new(size, size);
    if depth.width == 0 || depth.height == 0 || size == 0 {
        return out;
    }
    for y in 0..size {
        let y0 = y * depth.height / size;
        let y1 = ((y + 1) * depth.height / size).max(y0 + 1);
        for x in 0..size {
            let x0 = x * depth.width / size;
            let x1 = ((x + 1) * depth.width / size).max(x0 + 1);
            let mut sum = 0.0f64;
            for sy in y0..y1 {
                for sx in x0..x1 {
                    sum += depth.at(sx, sy) as f64;
                }
            }
            out.data_m[y * size + x] = (sum / ((y1 - y0) * (x1 - x0)) as f64) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_averages_blocks_and_repeats_when_upsampling() {
        let mut d = DepthImage::new(4, 4);
        for (i, v) in d.data_m.iter_mut().enumerate() {
            *v = i as f32;
        }
        let r = resample_depth(&d, 2);
        // Top-left block: 0, 1, 4, 5.
        assert_eq!(r.data_m, vec![2.5, 4.5, 10.5, 12.5]);
        let up = resample_depth(&d, 8);
        assert_eq!(up.at(0, 0), 0.0);
        assert_eq!(up.at(1, 1), 0.0);
        assert_eq!(up.at(7, 7), 15.0);
    }
}
