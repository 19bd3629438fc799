//! The hierarchical agent with RSMP (LiDAR waypoints, map controller: the eval defaults)
//! rolled out on the built-in world in parallel, for DAgger samples, calibration records and
//! the periodic validation during training.

use crate::{Progress, TrainError};
use clash_agent::hierarchical::HierarchicalAgent;
use clash_agent::rsmp::{Collected, RevertedTeacher, RsmpMode, RsmpPolicy, TEACHER_STOP_M};
use clash_agent::{Agent, WaypointKind};
use clash_core::{ActionConfig, Environment, Episode, GeodesicOracle, SensorConfig};
use clash_eval::MeasureId;
use clash_rsmp::Planner;
use clash_world::{SceneLibrary, WorldEnv};
use rayon::prelude::*;
use std::sync::{Arc, Mutex};

#[allow(clippy::too_many_arguments)]
/// Roll out RSMP in `mode` on `episodes` in parallel, each for at most `max_decisions`
/// decision steps (the eval's 15; at the last the agent stops whatever the policy says);
/// returns what the policy collected: labelled decision steps in DAgger mode, calibration
/// records in calibration mode.
pub fn rollouts(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    episodes: &[Episode],
    mode: RsmpMode,
    teacher_stop_m: f64,
    max_decisions: usize,
    what: &str,
    progress: &dyn Progress,
) -> Result<Collected, TrainError> {
    rollouts_reverted(
        planner,
        lib,
        sensors,
        episodes,
        mode,
        (teacher_stop_m, RevertedTeacher::default()),
        0.0,
        max_decisions,
        what,
        progress,
    )
}

#[allow(clippy::too_many_arguments)]
/// [`rollouts`] with old teacher behaviours (`teacher`: the stop radius and what is
/// reverted), for measuring issue 11's fixes (`RsmpTrainConfig::reverts`), and with EnvDrop
/// at probability `env_drop` ([`RsmpPolicy::with_env_drop`]; 0: off).
pub fn rollouts_reverted(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    episodes: &[Episode],
    mode: RsmpMode,
    teacher: (f64, RevertedTeacher),
    env_drop: f32,
    max_decisions: usize,
    what: &str,
    progress: &dyn Progress,
) -> Result<Collected, TrainError> {
    let each = rollouts_each(
        planner,
        lib,
        sensors,
        episodes,
        mode,
        teacher,
        env_drop,
        max_decisions,
        what,
        progress,
    )?;
    let mut all = Collected::default();
    for c in each {
        all.samples.extend(c.samples);
        all.records.extend(c.records);
    }
    Ok(all)
}

#[allow(clippy::too_many_arguments)]
/// [`rollouts_reverted`], what each episode collected kept apart, in episode order.
pub fn rollouts_each(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    episodes: &[Episode],
    mode: RsmpMode,
    teacher: (f64, RevertedTeacher),
    env_drop: f32,
    max_decisions: usize,
    what: &str,
    progress: &dyn Progress,
) -> Result<Vec<Collected>, TrainError> {
    progress.begin(what, episodes.len());
    // A sink per episode, joined in episode order: one shared sink filled in the order the
    // parallel episodes happened to finish, and the buffer (which the trainer samples by
    // index) differed from run to run.
    let result: Result<Vec<Collected>, TrainError> = episodes
        .par_iter()
        .map(|ep| -> Result<Collected, TrainError> {
            let sink = Arc::new(Mutex::new(Collected::default()));
            let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
            let mut agent = make_rsmp_agent(planner, mode, teacher, env_drop, Some(sink.clone()))?;
            agent.config.max_decisions = max_decisions;
            env.reset(ep)?;
            agent
                .run_episode(&mut env, ep, ep.episode_id)
                .map_err(|source| TrainError::Episode {
                    episode_id: ep.episode_id,
                    source,
                })?;
            progress.advance(1);
            let mut c = sink.lock().map_err(|_| TrainError::Poisoned {
                what: "the sample sink",
            })?;
            Ok(std::mem::take(&mut *c))
        })
        .collect();
    progress.end();
    result
}

/// The hierarchical RSMP agent of training and calibration, its policy writing to `sink`
/// and its teacher stopping within `teacher.0` of the goal, with the old behaviours in
/// `teacher.1` (none but when measuring the fixes) and EnvDrop at `env_drop` (0: off).
pub fn make_rsmp_agent(
    planner: &Arc<Planner>,
    mode: RsmpMode,
    teacher: (f64, RevertedTeacher),
    env_drop: f32,
    sink: Option<Arc<Mutex<Collected>>>,
) -> Result<HierarchicalAgent, TrainError> {
    let mut policy = RsmpPolicy::new(planner.clone(), mode)
        .with_teacher_stop(teacher.0)
        .with_reverted(teacher.1)
        .with_env_drop(env_drop)?;
    // Training keeps whole decision steps; calibration only its small records.
    policy.keep_samples = sink.is_some() && matches!(mode, RsmpMode::Dagger { .. });
    policy.sink = sink;
    Ok(HierarchicalAgent::new(
        "rsmp-train",
        clash_agent::make_predictor(WaypointKind::Lidar, None)?,
        Box::new(policy),
        Box::new(clash_control::map::MapController::default()),
    ))
}

/// The learning curve's point: greedy runs on the first `n` of `val`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValScore {
    pub episodes: usize,
    /// Share that called STOP within the success distance (geodesic), as `clash eval`'s SR.
    pub sr: f64,
    /// Share that stood within the success distance at some visited map node (an oracle
    /// stop measured at the nodes, not along the whole trajectory as VLN-CE's OSR).
    pub osr_nodes: f64,
    /// Mean geodesic distance to the goal at the end (`clash eval`'s NE).
    pub ne: f64,
}

/// Greedy RSMP on the first `n` of `val`, each episode run by the eval's own runner with
/// `clash eval`'s defaults (the 500-action limit, seed 0, `success_distance`), so SR and NE
/// are what `clash eval --agent rsmp --limit n` reports for the same checkpoint. (Before,
/// episodes ran without the action limit and with another controller seed: the 8-round
/// checkpoint's curve said 64.5 where the eval gives 63.5, its episode 167 ending 2.3 m
/// from the goal after 500 actions without a stop, which the eval counts as a failure.)
pub fn val_success(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    val: &[Episode],
    n: usize,
    success_distance: f64,
) -> Result<ValScore, TrainError> {
    let manifest = clash_eval::RunManifest {
        split: "val".into(),
        agent: "rsmp".into(),
        data: String::new(),
        limit: Some(n),
        shard: None,
        success_distance,
        max_steps: clash_eval::VLNCE_MAX_STEPS,
        seed: 0,
        options: Default::default(),
    };
    let eps = &val[..n.min(val.len())];
    let ends: Vec<(bool, f64, bool)> = eps
        .par_iter()
        .map(|ep| -> Result<(bool, f64, bool), TrainError> {
            let teacher = (TEACHER_STOP_M, RevertedTeacher::default());
            let mut agent = make_rsmp_agent(planner, RsmpMode::Greedy, teacher, 0.0, None)?;
            let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
            let rec = clash_eval::runner::run_episode(&mut env, &mut agent, ep, None, &manifest)
                .map_err(|source| TrainError::Episode {
                    episode_id: ep.episode_id,
                    source,
                })?;
            let (Some(sr), Some(ne)) = (rec.measure(MeasureId::Sr), rec.measure(MeasureId::Ne))
            else {
                return Err(TrainError::NoGoal(ep.episode_id));
            };
            let goal = ep
                .goal_position()
                .ok_or(TrainError::NoGoal(ep.episode_id))?;
            let mut passed = false;
            if let Some(map) = &agent.last_map {
                for node in map.nodes.values() {
                    passed |= env.geodesic_distance(node.position, goal)? <= success_distance;
                }
            }
            Ok((sr > 0.5, ne, passed))
        })
        .collect::<Result<_, _>>()?;
    let n = ends.len().max(1) as f64;
    Ok(ValScore {
        episodes: ends.len(),
        sr: ends.iter().filter(|e| e.0).count() as f64 / n,
        osr_nodes: ends.iter().filter(|e| e.2).count() as f64 / n,
        ne: ends.iter().map(|e| e.1).sum::<f64>() / n,
    })
}
