//! RSMP's teacher and DAgger rollouts: the teacher's stop radius is its own setting, steps it
//! cannot label are left out, and sampled rollouts are reproducible from their seed.

use clash_agent::hierarchical::{DecisionInput, HierarchicalAgent};
use clash_agent::rsmp::{
    CalibrationRecord, Collected, RevertedTeacher, RsmpMode, RsmpPolicy, TEACHER_STOP_M,
};
use clash_agent::{Agent, WaypointKind};
use clash_core::{
    ActionConfig, CoreError, Environment, Episode, GeodesicOracle, GhostId, Goal, Instruction,
    Observation, Panorama, Pose, SensorConfig, Slot, Vec3,
};
use clash_map::{Candidate, MapConfig, TopoMap};
use clash_rsmp::{DecisionSample, PlanSlot, TextStates};
use clash_world::{SceneLibrary, WorldEnv};
use rand::SeedableRng;
use std::sync::{Arc, Mutex};

/// Straight-line distances, or none at all (`reachable: false`).
struct Euclid {
    reachable: bool,
}

impl GeodesicOracle for Euclid {
    fn geodesic_distance(&mut self, a: Vec3, b: Vec3) -> Result<f64, CoreError> {
        Ok(if self.reachable {
            (a - b).length()
        } else {
            f64::INFINITY
        })
    }
    fn shortest_path(&mut self, a: Vec3, b: Vec3) -> Result<Vec<Vec3>, CoreError> {
        Ok(vec![a, b])
    }
    fn is_navigable(&self, _p: Vec3) -> bool {
        true
    }
}

fn planner() -> Arc<clash_rsmp::Planner> {
    clash_agent::load_planner(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny"),
    )
    .expect("shipped planner")
}

fn episode_with_goal(goal: Vec3) -> Episode {
    Episode {
        episode_id: 1,
        trajectory_id: 1,
        scene_id: "none".into(),
        start_position: [0.0; 3],
        start_rotation: [0.0, 0.0, 0.0, 1.0],
        info: None,
        goals: vec![Goal {
            position: goal.to_array(),
            radius: 3.0,
        }],
        instruction: Instruction {
            instruction_text: "go".into(),
            instruction_tokens: Vec::new(),
        },
        reference_path: None,
        obj_id: None,
        object_category: None,
        object_position: None,
    }
}

/// The teacher's label with the agent at the origin, the goal `goal_m` ahead and one ghost
/// 2 m beyond the goal.
fn label(goal_m: f64, stop_m: f64, reachable: bool) -> Option<u32> {
    let policy = RsmpPolicy::new(
        planner(),
        RsmpMode::Calibrate {
            teacher_forced: true,
            mc_samples: 0,
        },
    )
    .with_teacher_stop(stop_m);
    let goal = Vec3::new(0.0, 0.0, -goal_m);
    let mut map = TopoMap::new(MapConfig::default());
    let cur = map.update(
        Vec3::ZERO,
        0,
        vec![],
        &[Candidate {
            position: Vec3::new(0.0, 0.0, -goal_m - 2.0),
            feature: vec![],
        }],
    );
    let ep = episode_with_goal(goal);
    let obs = Observation {
        pose: Pose::new(Vec3::ZERO, 0.0),
        panorama: Panorama { views: Vec::new() },
        lidar: None,
    };
    let input = DecisionInput {
        episode: &ep,
        map: &map,
        current: &cur,
        pose: obs.pose,
        observation: &obs,
        waypoints: &[],
        step: 0,
    };
    let sample = DecisionSample {
        text: Arc::new(TextStates {
            data: vec![],
            len: 0,
            dim: 0,
        }),
        views: vec![],
        cands: vec![],
        nodes: vec![],
        pair_dist: vec![],
        slot_ids: vec![PlanSlot::Stop, PlanSlot::Ghost(GhostId::nth(0))],
        start_pos: [0.0; 7],
        label: None,
        weight: 1.0,
    };
    policy
        .teacher(&mut Euclid { reachable }, &input, &sample)
        .expect("teacher")
        .0
}

#[test]
fn the_teacher_stops_within_its_own_radius_not_the_success_distance() {
    assert_eq!(TEACHER_STOP_M, 1.5);
    // 2 m from the goal: inside the 3 m success distance, yet the teacher walks on.
    assert_eq!(label(2.0, TEACHER_STOP_M, true), Some(1));
    assert_eq!(label(1.0, TEACHER_STOP_M, true), Some(0));
    // The radius is a setting: at 3 m the same state is a stop.
    assert_eq!(label(2.0, 3.0, true), Some(0));
    // No ghost with a finite distance and not within the radius: no label (ETPNav's −100),
    // not a false stop.
    assert_eq!(label(2.0, TEACHER_STOP_M, false), None);
}

/// A generated house with a reachable goal some metres from the start.
fn world_episode(seed: u64) -> (Arc<SceneLibrary>, Episode) {
    let scene =
        clash_world::house::generate_house("dag", 7, &clash_world::house::HouseConfig::default());
    let lib = Arc::new(SceneLibrary::from_scenes(vec![scene], Default::default()));
    let world = lib.get("dag").expect("scene");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut env = WorldEnv::new(
        lib.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    loop {
        let start = world.random_free_pose(&mut rng, 0.3);
        let goal = world.random_free_pose(&mut rng, 0.3).position;
        let mut ep = episode_with_goal(goal);
        ep.episode_id = seed;
        ep.scene_id = clash_world::scene_id("dag");
        ep.start_position = start.position.to_array();
        ep.start_rotation = clash_core::quat_from_heading(start.heading_rad);
        ep.instruction.instruction_text =
            "walk past the table and stop at the door of the bedroom".into();
        env.reset(&ep).expect("reset");
        let d = env
            .geodesic_distance(start.position, goal)
            .expect("geodesic");
        if d.is_finite() && d > 6.0 {
            return (lib, ep);
        }
    }
}

/// One rollout: the collected (slot ids, label) per step and where the agent ended.
type Run = (Vec<(Vec<PlanSlot>, Option<u32>)>, [f64; 3]);

/// One DAgger rollout.
fn dagger_run(
    lib: &Arc<SceneLibrary>,
    ep: &Episode,
    teacher_prob: f64,
    oracle_reachable: bool,
) -> Run {
    run_in(
        lib,
        ep,
        RsmpMode::Dagger { teacher_prob },
        oracle_reachable,
        RevertedTeacher::default(),
    )
}

/// One rollout in `mode` with the old teacher behaviours in `reverted`.
fn run_in(
    lib: &Arc<SceneLibrary>,
    ep: &Episode,
    mode: RsmpMode,
    oracle_reachable: bool,
    reverted: RevertedTeacher,
) -> Run {
    let (collected, end) = rollout(lib, ep, mode, oracle_reachable, reverted);
    (
        collected
            .samples
            .iter()
            .map(|s| (s.slot_ids.clone(), s.label))
            .collect(),
        end,
    )
}

/// One rollout in `mode`: what the policy's sink collected and where the agent ended.
fn rollout(
    lib: &Arc<SceneLibrary>,
    ep: &Episode,
    mode: RsmpMode,
    oracle_reachable: bool,
    reverted: RevertedTeacher,
) -> (Collected, [f64; 3]) {
    let sink = Arc::new(Mutex::new(Collected::default()));
    let mut policy = RsmpPolicy::new(planner(), mode).with_reverted(reverted);
    policy.keep_samples = true;
    policy.sink = Some(sink.clone());
    let mut agent = HierarchicalAgent::new(
        "dagger",
        clash_agent::make_predictor(WaypointKind::Lidar, None).expect("predictor"),
        Box::new(policy),
        Box::new(clash_control::map::MapController::default()),
    );
    let mut env = WorldEnv::new(
        lib.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    env.reset(ep).expect("reset");
    if oracle_reachable {
        agent.run_episode(&mut env, ep, ep.episode_id).expect("run");
    } else {
        let mut blind = Blind(env);
        agent
            .run_episode(&mut blind, ep, ep.episode_id)
            .expect("run");
        env = blind.0;
    }
    let collected = std::mem::take(&mut *sink.lock().expect("sink"));
    (collected, env.pose().position.to_array())
}

#[test]
fn sampled_dagger_rollouts_are_reproducible_from_the_seed() {
    let (lib, ep) = world_episode(3);
    let a = dagger_run(&lib, &ep, 0.5, true);
    let b = dagger_run(&lib, &ep, 0.5, true);
    assert!(!a.0.is_empty());
    assert_eq!(a, b);
    assert!(a.0.iter().all(|(_, l)| l.is_some()));
}

/// The world's sensors with an oracle that knows no path anywhere.
struct Blind(WorldEnv);

impl GeodesicOracle for Blind {
    fn geodesic_distance(&mut self, _a: Vec3, _b: Vec3) -> Result<f64, CoreError> {
        Ok(f64::INFINITY)
    }
    fn shortest_path(&mut self, _a: Vec3, _b: Vec3) -> Result<Vec<Vec3>, CoreError> {
        Ok(Vec::new())
    }
    fn is_navigable(&self, p: Vec3) -> bool {
        self.0.is_navigable(p)
    }
}

impl Environment for Blind {
    fn reset(&mut self, e: &Episode) -> Result<(), CoreError> {
        self.0.reset(e)
    }
    fn step(&mut self, a: clash_core::Action) -> Result<clash_core::StepOutcome, CoreError> {
        self.0.step(a)
    }
    fn pose(&self) -> Pose {
        self.0.pose()
    }
    fn observe(&mut self) -> Result<Observation, CoreError> {
        self.0.observe()
    }
    fn observe_parts(&mut self, p: bool, l: bool) -> Result<Observation, CoreError> {
        self.0.observe_parts(p, l)
    }
    fn action_config(&self) -> ActionConfig {
        self.0.action_config()
    }
    fn oracle(&mut self) -> Option<&mut dyn GeodesicOracle> {
        Some(self)
    }
}

#[test]
fn steps_the_teacher_cannot_label_are_left_out() {
    let (lib, ep) = world_episode(4);
    // Teacher forcing with no finite distance anywhere: nothing to learn from, and the agent
    // stops rather than following a made-up label.
    let (samples, _) = dagger_run(&lib, &ep, 1.0, false);
    assert!(samples.is_empty(), "{samples:?}");
    // With RSMP acting the rollout goes on, still without samples.
    let (samples, _) = dagger_run(&lib, &ep, 0.0, false);
    assert!(samples.is_empty(), "{samples:?}");
}

/// `--revert false-stops` (for measuring fix 6): where no ghost is reachable the old teacher
/// said STOP, so teacher forcing labels a stop and takes it.
#[test]
fn reverted_teacher_labels_a_stop_where_it_cannot_label() {
    let (lib, ep) = world_episode(4);
    let old = RevertedTeacher {
        stop_without_label: true,
        ..Default::default()
    };
    let (samples, end) = run_in(
        &lib,
        &ep,
        RsmpMode::Dagger { teacher_prob: 1.0 },
        false,
        old,
    );
    assert_eq!(samples.len(), 1, "{samples:?}");
    assert_eq!(samples[0].1, Some(0));
    assert_eq!(end, ep.start_position, "it stopped where it started");
}

/// `--revert dagger` (fix 8): the policy's steps take its argmax, so a DAgger rollout that
/// never follows the teacher walks the greedy agent's path (with the fix, sampling, this
/// episode ends 3.4 m from the greedy end with the shipped planner).
#[test]
fn reverted_dagger_rollouts_take_the_argmax() {
    let (lib, ep) = world_episode(3);
    let old = RevertedTeacher {
        argmax_rollouts: true,
        ..Default::default()
    };
    let argmax = run_in(&lib, &ep, RsmpMode::Dagger { teacher_prob: 0.0 }, true, old);
    let greedy = run_in(
        &lib,
        &ep,
        RsmpMode::Greedy,
        true,
        RevertedTeacher::default(),
    );
    assert!(!argmax.0.is_empty());
    assert_eq!(argmax.1, greedy.1);
    let slots = |r: &Run| r.0.iter().map(|(ids, _)| ids.clone()).collect::<Vec<_>>();
    // The greedy run keeps no samples (no teacher): compare the ends and the argmax run's
    // own repeatability instead.
    assert_eq!(
        slots(&argmax),
        slots(&run_in(
            &lib,
            &ep,
            RsmpMode::Dagger { teacher_prob: 0.0 },
            true,
            old
        ))
    );
}

/// The calibration records of one rollout with RSMP acting and the teacher labelling.
fn calibration_records(lib: &Arc<SceneLibrary>, ep: &Episode) -> Vec<CalibrationRecord> {
    let mode = RsmpMode::Calibrate {
        teacher_forced: false,
        mc_samples: 0,
    };
    rollout(lib, ep, mode, true, RevertedTeacher::default())
        .0
        .records
}

/// The records keep, per candidate, the goal distance the teacher ranked it by: the first
/// step's stop entry is the start's geodesic distance (computed here by the world), and every
/// label is the rule applied to the kept distances (stop within the radius, else the nearest
/// ghost).
#[test]
fn calibration_records_keep_the_distances_behind_the_label() {
    let (lib, ep) = world_episode(3);
    let records = calibration_records(&lib, &ep);
    assert!(records.len() >= 2, "{records:?}");
    let mut env = WorldEnv::new(
        lib.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    env.reset(&ep).expect("reset");
    let start = env
        .geodesic_distance(
            Vec3::from_array(ep.start_position),
            Vec3::from_array(ep.goals[0].position),
        )
        .expect("geodesic");
    let first = records[0].goal_distances_m[0].expect("start reachable");
    assert!((first - start).abs() < 1e-6, "{first} vs {start}");
    for r in &records {
        assert_eq!(r.goal_distances_m.len(), r.candidates.len());
        assert_eq!(r.candidates[0], Slot::Stop);
        let here = r.goal_distances_m[0].expect("reachable");
        if here < TEACHER_STOP_M {
            assert_eq!(r.true_index, 0, "{r:?}");
            continue;
        }
        let nearest = r
            .goal_distances_m
            .iter()
            .enumerate()
            .skip(1)
            .filter_map(|(i, d)| d.map(|d| (i, d)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("a reachable ghost");
        assert_eq!(r.true_index, nearest.0, "{r:?}");
    }
    // The field is optional in the JSONL, so records written before it still load.
    let old = r#"{"episode_id":1,"step":0,"candidates":["stop"],"probs":[1.0],"true_index":0}"#;
    let parsed: CalibrationRecord = serde_json::from_str(old).expect("old record");
    assert!(parsed.goal_distances_m.is_empty());
}
