//! Training targets: the navigable, well-separated waypoints around the agent, and the soft
//! heatmap a model should put on them.
//!
//! CWP reads its targets off the Matterport nav graph (the graph nodes an agent can walk to in
//! a straight line within 3 m). The built-in world has no nav graph, so the targets are the
//! LiDAR clustering predictor's waypoints on the simulator's exact scan, kept when they are
//! within 3 m, navigable, and reachable in a straight line (every point of the segment
//! navigable): the same
//! "open, separated, reachable" points, from ground truth.

use crate::CwpError;
use clash_core::{require_oracle, Environment, Vec3};
use clash_waypoints::heatmap::{ANGLES, DISTANCES};
use clash_waypoints::lidar::LidarWaypointPredictor;
use clash_waypoints::Waypoint;

/// Target waypoints at the environment's current pose.
pub fn target_waypoints(
    env: &mut dyn Environment,
    lidar: &LidarWaypointPredictor,
    max_distance_m: f64,
) -> Result<Vec<Waypoint>, CwpError> {
    let obs = env.observe_parts(false, true)?;
    let scan = obs.lidar.ok_or_else(|| {
        CwpError::Observation("the environment has no LiDAR to derive targets from".into())
    })?;
    let pred = lidar.predict(&scan, &obs.pose)?;
    // Which points are navigable is the simulator's privileged knowledge.
    let oracle = require_oracle(env, "the learned waypoint predictor's training targets")?;
    let mut out = Vec::new();
    for w in pred.waypoints {
        if w.distance_m > max_distance_m || !oracle.is_navigable(w.position) {
            continue;
        }
        // Reachable in a straight line: every point of the segment, 5 cm apart, navigable.
        let from = obs.pose.position;
        let n = (horizontal(w.position - from) / 0.05).ceil().max(1.0) as usize;
        if (0..=n).all(|k| oracle.is_navigable(from + (w.position - from) * (k as f64 / n as f64)))
        {
            out.push(w);
        }
    }
    Ok(out)
}

fn horizontal(v: Vec3) -> f64 {
    (v.x * v.x + v.z * v.z).sqrt()
}

/// Heatmap cell of a waypoint: (angle index clockwise at 3°, distance index at 0.25 m).
pub fn cell_of(w: &Waypoint) -> (usize, usize) {
    let deg = (-w.heading_rad.to_degrees()).rem_euclid(360.0);
    let a = ((deg / 3.0).round() as usize) % ANGLES;
    let d = ((w.distance_m / 0.25).round() as i64 - 1).clamp(0, DISTANCES as i64 - 1) as usize;
    (a, d)
}

/// A normalised mixture of Gaussians (σ = 2 angle bins, circular; 1 distance bin) on the
/// targets' cells, row-major [angles][distances]. `None` without targets.
pub fn target_heatmap(targets: &[Waypoint]) -> Option<Vec<f32>> {
    if targets.is_empty() {
        return None;
    }
    let mut m = vec![0.0f64; ANGLES * DISTANCES];
    for t in targets {
        let (ca, cd) = cell_of(t);
        for a in 0..ANGLES {
            let da = (a as i64 - ca as i64).rem_euclid(ANGLES as i64);
            let da = da.min(ANGLES as i64 - da) as f64;
            if da > 8.0 {
                continue;
            }
            for d in 0..DISTANCES {
                let dd = d as f64 - cd as f64;
                m[a * DISTANCES + d] += (-0.5 * ((da / 2.0).powi(2) + dd * dd)).exp();
            }
        }
    }
    let s: f64 = m.iter().sum();
    Some(m.into_iter().map(|v| (v / s) as f32).collect())
}

/// How well predictions cover targets: a target is covered when a prediction lies within
/// `radius_m`; a prediction is correct when it lies within `radius_m` of a target.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Coverage {
    pub samples: usize,
    pub recall: f64,
    pub precision: f64,
    pub mean_predicted: f64,
    pub mean_targets: f64,
    /// Mean distance from each target to the nearest prediction (metres; targets with none
    /// predicted count 3 m).
    pub mean_target_error_m: f64,
}

/// Accumulates [`Coverage`] over samples.
#[derive(Debug, Clone, Default)]
pub struct CoverageAcc {
    n: usize,
    targets: usize,
    covered: usize,
    predicted: usize,
    correct: usize,
    err: f64,
}

impl CoverageAcc {
    pub fn add(&mut self, predicted: &[Waypoint], targets: &[Waypoint], radius_m: f64) {
        self.n += 1;
        self.targets += targets.len();
        self.predicted += predicted.len();
        let d = |a: &Waypoint, b: &Waypoint| horizontal(a.position - b.position);
        for t in targets {
            let best = predicted
                .iter()
                .map(|p| d(p, t))
                .fold(f64::INFINITY, f64::min);
            if best <= radius_m {
                self.covered += 1;
            }
            self.err += best.min(3.0);
        }
        for p in predicted {
            if targets.iter().any(|t| d(p, t) <= radius_m) {
                self.correct += 1;
            }
        }
    }
    pub fn finish(&self) -> Coverage {
        let n = self.n.max(1) as f64;
        Coverage {
            samples: self.n,
            recall: self.covered as f64 / self.targets.max(1) as f64,
            precision: self.correct as f64 / self.predicted.max(1) as f64,
            mean_predicted: self.predicted as f64 / n,
            mean_targets: self.targets as f64 / n,
            mean_target_error_m: self.err / self.targets.max(1) as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clash_core::Pose;

    #[test]
    fn cells_and_heatmap_peak_where_the_target_is() {
        let pose = Pose::new(Vec3::ZERO, 0.0);
        // 2 m to the right: 90° clockwise = angle bin 30, distance bin 7.
        let w = Waypoint::from_polar(&pose, 2.0, -std::f64::consts::FRAC_PI_2, 1.0);
        assert_eq!(cell_of(&w), (30, 7));
        let m = target_heatmap(&[w]).expect("heatmap");
        let s: f32 = m.iter().sum();
        assert!((s - 1.0).abs() < 1e-5);
        let arg = m
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(k, _)| k)
            .unwrap_or(0);
        assert_eq!(arg, 30 * DISTANCES + 7);
        assert!(target_heatmap(&[]).is_none());
    }

    #[test]
    fn coverage_counts_hits_within_the_radius() {
        let pose = Pose::new(Vec3::ZERO, 0.0);
        let t = [
            Waypoint::from_polar(&pose, 2.0, 0.0, 1.0),
            Waypoint::from_polar(&pose, 2.0, 3.0, 1.0),
        ];
        let p = [
            Waypoint::from_polar(&pose, 2.2, 0.0, 1.0),
            Waypoint::from_polar(&pose, 1.0, 1.5, 1.0),
        ];
        let mut acc = CoverageAcc::default();
        acc.add(&p, &t, 0.5);
        let c = acc.finish();
        assert_eq!((c.recall, c.precision), (0.5, 0.5));
    }
}
