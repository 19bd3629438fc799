//! Point-goal evaluation of the controllers (`clash eval-pointnav`): point goals drawn
//! deterministically on a split's scenes ([`clash_world::pointgoal`]), every controller run
//! from the same start to the same goal, scored as habitat's PointNav scores: success (the
//! controller ended within the success radius of the goal, geodesically), SPL (success ×
//! shortest path / max(path, shortest path)), collisions and actions.

use crate::{Progress, TrainError};
use clash_agent::make_controller;
use clash_control::ControllerKind;
use clash_core::{
    Action, ActionConfig, CoreError, DepthImage, Environment, Episode, GeodesicOracle, Observation,
    Pose, SensorConfig, StepOutcome,
};
use clash_world::pointgoal::{sample_point_goal, PointGoal, PointGoalSampling};
use clash_world::{SceneLibrary, WorldEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

/// `n` point goals on `scenes` (scene ids), goal `k` on scene `k mod |scenes|` with a random
/// stream seeded by (`seed`, `k`): the same goals for any `--limit` prefix.
pub fn point_goals(
    lib: &SceneLibrary,
    scenes: &[String],
    n: usize,
    cfg: &PointGoalSampling,
    seed: u64,
) -> Result<Vec<PointGoal>, TrainError> {
    if scenes.is_empty() {
        return Err(TrainError::Setting(
            "no scenes to draw point goals on".into(),
        ));
    }
    (0..n)
        .into_par_iter()
        .map(|k| {
            let id = &scenes[k % scenes.len()];
            let world = lib.get(id)?;
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(k as u64));
            sample_point_goal(&world, id, cfg, &mut rng).ok_or_else(|| {
                TrainError::Setting(format!(
                    "scene {id}: no point goal {}–{} m from a navigable start",
                    cfg.min_distance_m, cfg.max_distance_m
                ))
            })
        })
        .collect()
}

/// One controller on one goal.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct GoalResult {
    pub success: bool,
    pub spl: f64,
    pub distance_to_goal_m: f64,
    pub path_m: f64,
    pub steps: usize,
    pub collisions: usize,
}

/// One controller over all goals.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PointNavSummary {
    pub controller: String,
    pub goals: usize,
    pub success: f64,
    pub spl: f64,
    /// Mean collisions per goal.
    pub collisions: f64,
    /// Mean actions per goal.
    pub steps: f64,
    pub distance_to_goal_m: f64,
    /// Success on the goals whose geodesic is > 5 % longer than the straight line.
    pub detour_goals: usize,
    pub detour_success: f64,
}

/// An environment that measures what passes through it (path length).
struct Meter<'a> {
    env: &'a mut WorldEnv,
    path_m: f64,
}

impl Environment for Meter<'_> {
    fn reset(&mut self, _e: &Episode) -> Result<(), CoreError> {
        Err(CoreError::ResetByAgent)
    }
    fn step(&mut self, a: Action) -> Result<StepOutcome, CoreError> {
        let before = self.env.pose().position;
        let o = self.env.step(a)?;
        self.path_m += (o.pose.position - before).length();
        Ok(o)
    }
    fn pose(&self) -> Pose {
        self.env.pose()
    }
    fn observe(&mut self) -> Result<Observation, CoreError> {
        self.env.observe()
    }
    fn observe_parts(&mut self, panorama: bool, lidar: bool) -> Result<Observation, CoreError> {
        self.env.observe_parts(panorama, lidar)
    }
    fn front_depth(&mut self, size_px: usize) -> Result<DepthImage, CoreError> {
        self.env.front_depth(size_px)
    }
    fn action_config(&self) -> ActionConfig {
        self.env.action_config()
    }
    fn oracle(&mut self) -> Option<&mut dyn GeodesicOracle> {
        Some(self.env)
    }
}

/// Run `kind` on every goal (in parallel). `success_radius_m` applies to every controller.
pub fn run_controller(
    lib: &Arc<SceneLibrary>,
    goals: &[PointGoal],
    kind: ControllerKind,
    checkpoint: Option<&Path>,
    success_radius_m: f64,
    seed: u64,
    progress: &dyn Progress,
) -> Result<Vec<GoalResult>, TrainError> {
    // Load once up front so a bad checkpoint fails before any goal runs.
    make_controller(kind, checkpoint)?;
    let sensors = SensorConfig {
        rgb: false,
        ..SensorConfig::default()
    };
    progress.begin(&format!("{kind} goals"), goals.len());
    let out = goals
        .par_iter()
        .enumerate()
        .map(|(k, g)| {
            let mut controller = make_controller(kind, checkpoint)?;
            let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
            env.place(&g.scene_id, g.start)?;
            let mut meter = Meter {
                env: &mut env,
                path_m: 0.0,
            };
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (k as u64).wrapping_mul(0x9E37));
            controller.reset();
            let o = controller.go_to(&mut meter, g.goal, &mut rng)?;
            let path_m = meter.path_m;
            let end = env.pose().position;
            let d = env.geodesic_distance(end, g.goal)?;
            let success = d < success_radius_m;
            progress.advance(1);
            Ok(GoalResult {
                success,
                spl: if success {
                    g.geodesic_m / path_m.max(g.geodesic_m).max(1e-9)
                } else {
                    0.0
                },
                distance_to_goal_m: d,
                path_m,
                steps: o.steps,
                collisions: o.collisions,
            })
        })
        .collect::<Result<Vec<_>, TrainError>>();
    progress.end();
    out
}

/// The summary of one controller's results on `goals`.
pub fn summarize(controller: &str, goals: &[PointGoal], r: &[GoalResult]) -> PointNavSummary {
    let n = r.len().max(1) as f64;
    let mean = |f: &dyn Fn(&GoalResult) -> f64| r.iter().map(f).sum::<f64>() / n;
    let detour: Vec<&GoalResult> = goals
        .iter()
        .zip(r)
        .filter(|(g, _)| g.is_detour())
        .map(|(_, x)| x)
        .collect();
    PointNavSummary {
        controller: controller.to_string(),
        goals: r.len(),
        success: mean(&|x| x.success as u8 as f64),
        spl: mean(&|x| x.spl),
        collisions: mean(&|x| x.collisions as f64),
        steps: mean(&|x| x.steps as f64),
        // Mean over the ends with a finite geodesic (an end off the free grid has none).
        distance_to_goal_m: {
            let f: Vec<f64> = r
                .iter()
                .map(|x| x.distance_to_goal_m)
                .filter(|d| d.is_finite())
                .collect();
            f.iter().sum::<f64>() / f.len().max(1) as f64
        },
        detour_goals: detour.len(),
        detour_success: if detour.is_empty() {
            0.0
        } else {
            detour.iter().filter(|x| x.success).count() as f64 / detour.len() as f64
        },
    }
}
