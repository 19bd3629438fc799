//! Training samples of the learned waypoint predictor (CWP) on the built-in world: random
//! navigable poses with their depth features and target waypoints (`clash_cwp::targets`,
//! which read the simulator's navigable area), and the coverage of a predictor's waypoints.

use crate::{Progress, TrainError};
use clash_core::{ActionConfig, Environment, Observation, SensorConfig};
use clash_cwp::targets::{target_heatmap, target_waypoints, Coverage, CoverageAcc};
use clash_cwp::train::Sample;
use clash_cwp::{CwpConfig, LearnedWaypointPredictor};
use clash_waypoints::lidar::LidarWaypointPredictor;
use clash_waypoints::Waypoint;
use clash_world::{SceneLibrary, WorldEnv};
use rand::SeedableRng;
use rayon::prelude::*;
use std::sync::Arc;

/// One pose with its panorama depth features and target waypoints.
pub struct Posed {
    /// `None` when the pose has no target.
    pub sample: Option<Sample>,
    pub obs: Observation,
    pub targets: Vec<Waypoint>,
}

#[allow(clippy::too_many_arguments)]
/// `n` random navigable poses in `scenes`, rendered (depth only, `depth_px`²) with targets
/// within 3 m.
pub fn make_samples(
    lib: &Arc<SceneLibrary>,
    scenes: &[String],
    n: usize,
    seed: u64,
    cfg: &CwpConfig,
    depth_px: usize,
    what: &str,
    progress: &dyn Progress,
) -> Result<Vec<Posed>, TrainError> {
    let lidar = LidarWaypointPredictor::new(Default::default())?;
    progress.begin(what, n);
    let out: Vec<Result<Posed, TrainError>> = (0..n)
        .into_par_iter()
        .map(|k| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
                seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            );
            let name = &scenes[k % scenes.len()];
            let world = lib.get(name)?;
            let sensors = SensorConfig {
                rgb: false,
                depth_size_px: depth_px,
                ..Default::default()
            };
            let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
            let pose = world.random_free_pose(&mut rng, 0.05);
            env.place(name, pose)?;
            let obs = env.observe_parts(true, false)?;
            let targets = target_waypoints(&mut env, &lidar, 3.0)?;
            let features = clash_cwp::features::depth_features(
                &obs.panorama,
                cfg.views,
                cfg.depth_grid,
                cfg.depth_max_m,
            )?;
            let sample = target_heatmap(&targets).map(|target| Sample { features, target });
            progress.advance(1);
            Ok(Posed {
                sample,
                obs,
                targets,
            })
        })
        .collect();
    progress.end();
    out.into_iter().collect()
}

/// Coverage of the learned predictor's waypoints and of a blind baseline (five waypoints
/// 1.5 m away every 72°, whatever the agent sees) on `val`, matched within 0.5 m.
pub fn coverage(
    learned: &LearnedWaypointPredictor,
    val: &[Posed],
) -> Result<(Coverage, Coverage), TrainError> {
    let mut acc_l = CoverageAcc::default();
    let mut acc_r = CoverageAcc::default();
    for p in val {
        let pred = learned.predict_waypoints(&p.obs)?;
        acc_l.add(&pred, &p.targets, 0.5);
        let ring: Vec<Waypoint> = (0..5)
            .map(|k| {
                Waypoint::from_polar(
                    &p.obs.pose,
                    1.5,
                    k as f64 * std::f64::consts::TAU / 5.0,
                    0.2,
                )
            })
            .collect();
        acc_r.add(&ring, &p.targets, 0.5);
    }
    Ok((acc_l.finish(), acc_r.finish()))
}
