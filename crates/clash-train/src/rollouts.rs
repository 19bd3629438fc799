//! The hierarchical agent with RSMP (LiDAR waypoints, map controller: the eval defaults)
//! rolled out on the built-in world in parallel, for DAgger samples, calibration records and
//! the periodic validation during training.

use crate::{Progress, TrainError};
use clash_agent::hierarchical::HierarchicalAgent;
use clash_agent::rsmp::{Collected, RsmpMode, RsmpPolicy};
use clash_agent::{Agent, WaypointKind};
use clash_control::ControllerKind;
use clash_core::{ActionConfig, Environment, Episode, GeodesicOracle, SensorConfig};
use clash_rsmp::Planner;
use clash_world::{SceneLibrary, WorldEnv};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

#[allow(clippy::too_many_arguments)]
/// Roll out RSMP in `mode` on `episodes` in parallel; returns what the policy collected:
/// labelled decision steps in DAgger mode, calibration records in calibration mode.
pub fn rollouts(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    episodes: &[Episode],
    mode: RsmpMode,
    success_distance: f64,
    what: &str,
    progress: &dyn Progress,
) -> Result<Collected, TrainError> {
    let sink = Arc::new(Mutex::new(Collected::default()));
    progress.begin(what, episodes.len());
    let result = episodes
        .par_iter()
        .try_for_each(|ep| -> Result<(), TrainError> {
            let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
            let mut agent = make_rsmp_agent(planner, mode, success_distance, Some(sink.clone()))?;
            env.reset(ep)?;
            agent
                .run_episode(&mut env, ep, ep.episode_id)
                .map_err(|source| TrainError::Episode {
                    episode_id: ep.episode_id,
                    source,
                })?;
            progress.advance(1);
            Ok(())
        });
    progress.end();
    result?;
    let mut c = sink.lock().map_err(|_| TrainError::Poisoned {
        what: "the sample sink",
    })?;
    Ok(std::mem::take(&mut *c))
}

/// Run `agent` on `ep` in a fresh environment (no step limit: the agent's decision budget
/// ends it); returns the environment where the agent stopped.
fn run_one(
    mut agent: HierarchicalAgent,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    ep: &Episode,
) -> Result<WorldEnv, TrainError> {
    let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
    env.reset(ep)?;
    agent
        .run_episode(&mut env, ep, ep.episode_id)
        .map_err(|source| TrainError::Episode {
            episode_id: ep.episode_id,
            source,
        })?;
    Ok(env)
}

/// The hierarchical RSMP agent of training and calibration, its policy writing to `sink`.
pub fn make_rsmp_agent(
    planner: &Arc<Planner>,
    mode: RsmpMode,
    success_distance: f64,
    sink: Option<Arc<Mutex<Collected>>>,
) -> Result<HierarchicalAgent, TrainError> {
    let mut policy = RsmpPolicy::new(planner.clone(), mode, success_distance);
    // Training keeps whole decision steps; calibration only its small records.
    policy.keep_samples = sink.is_some() && matches!(mode, RsmpMode::Dagger { .. });
    policy.sink = sink;
    Ok(HierarchicalAgent::new(
        "rsmp-train",
        clash_agent::make_predictor(WaypointKind::Lidar, None)?,
        Box::new(policy),
        ControllerKind::Map.build(),
    ))
}

/// Share of the first `n` of `val` whose greedy run ends within the success distance
/// (geodesic): a progress signal; `clash eval --agent rsmp` gives the real measures.
pub fn val_success(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    val: &[Episode],
    n: usize,
    success_distance: f64,
) -> Result<f64, TrainError> {
    let eps = &val[..n.min(val.len())];
    let ok: Vec<bool> = eps
        .par_iter()
        .map(|ep| -> Result<bool, TrainError> {
            let agent = make_rsmp_agent(planner, RsmpMode::Greedy, success_distance, None)?;
            let mut env = run_one(agent, lib, sensors, ep)?;
            let goal = ep
                .goal_position()
                .ok_or(TrainError::NoGoal(ep.episode_id))?;
            let d = env.geodesic_distance(env.pose().position, goal)?;
            Ok(d <= success_distance)
        })
        .collect::<Result<_, _>>()?;
    Ok(ok.iter().filter(|&&b| b).count() as f64 / eps.len().max(1) as f64)
}
