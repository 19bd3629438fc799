//! Controllers in hand-built rooms of the built-in world.

use clash_control::{map::MapController, straight::SlideStraight, tryout::Tryout, Controller};
use clash_core::{
    Action, ActionConfig, CoreError, Environment, Episode, Observation, Pose, SensorConfig,
    StepOutcome, Vec3,
};
use clash_world::nav::NavConfig;
use clash_world::scene::*;
use clash_world::{SceneLibrary, WorldEnv};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// A 6 m × 6 m room (x, z ∈ [0, 6]) with optional floor obstacles.
fn room(obstacles: &[Rect]) -> Scene {
    Scene::box_room("room", 6.0, 6.0, obstacles)
}

/// Records the actions taken. It offers no geodesic oracle, as a robot would not: the
/// controllers must walk on their sensors alone.
struct Rec {
    env: WorldEnv,
    actions: Vec<Action>,
}

impl Environment for Rec {
    fn reset(&mut self, e: &Episode) -> Result<(), CoreError> {
        self.env.reset(e)
    }
    fn step(&mut self, a: Action) -> Result<StepOutcome, CoreError> {
        self.actions.push(a);
        self.env.step(a)
    }
    fn pose(&self) -> Pose {
        self.env.pose()
    }
    fn observe(&mut self) -> Result<Observation, CoreError> {
        self.env.observe()
    }
    fn observe_parts(&mut self, p: bool, l: bool) -> Result<Observation, CoreError> {
        self.env.observe_parts(p, l)
    }
    fn action_config(&self) -> ActionConfig {
        self.env.action_config()
    }
}

fn env(obstacles: &[Rect], sliding: bool, x: f64, z: f64, heading_deg: f64) -> Rec {
    let lib = Arc::new(SceneLibrary::from_scenes(
        vec![room(obstacles)],
        NavConfig {
            allow_sliding: sliding,
            ..Default::default()
        },
    ));
    let mut env = WorldEnv::new(lib, SensorConfig::default(), ActionConfig::default());
    env.place(
        "room",
        Pose::new(Vec3::new(x, 0.0, z), heading_deg.to_radians()),
    )
    .expect("start");
    Rec {
        env,
        actions: Vec::new(),
    }
}

fn dist(a: Vec3, b: Vec3) -> f64 {
    ((a.x - b.x).powi(2) + (a.z - b.z).powi(2)).sqrt()
}

#[test]
fn slide_turns_then_walks_straight() {
    // Target 2 m to the left (−x) of an agent facing −z: 6 left turns, 8 forward steps.
    let mut e = env(&[], true, 3.0, 3.0, 0.0);
    let out = SlideStraight
        .go_to(
            &mut e,
            Vec3::new(1.0, 0.0, 3.0),
            &mut ChaCha8Rng::seed_from_u64(0),
        )
        .expect("go");
    assert!(out.reached);
    let mut want = vec![Action::TurnLeft; 6];
    want.extend(vec![Action::MoveForward; 8]);
    assert_eq!(e.actions, want);
    assert!(dist(e.pose().position, Vec3::new(1.0, 0.0, 3.0)) < 1e-6);
}

#[test]
fn tryout_side_steps_a_blocking_wall_with_etpnav_turn_pairs() {
    // Sliding off. A long obstacle across the way 0.5 m ahead (z ∈ [2.0, 2.3], x ∈ [1, 5]);
    // the target lies beyond it. The agent walks until blocked, turns 90° (six 15° turns) to
    // one side, tries one step there (free), turns back (270° = six turns the other way).
    let wall = Rect::new([1.0, 2.0], [5.0, 2.3]);
    for seed in 0..4 {
        let mut e = env(&[wall], false, 3.0, 2.8, 0.0);
        let target = Vec3::new(3.0, 0.0, 0.8);
        Tryout
            .go_to(&mut e, target, &mut ChaCha8Rng::seed_from_u64(seed))
            .expect("go");
        let a = &e.actions;
        // Forward until the first blocked step (the agent starts facing the target).
        let first_block = a
            .iter()
            .position(|x| *x != Action::MoveForward)
            .expect("a turn");
        assert!(first_block >= 1, "{a:?}");
        let side = a[first_block];
        assert!(matches!(side, Action::TurnLeft | Action::TurnRight));
        assert!(
            a[first_block..first_block + 6].iter().all(|x| *x == side),
            "90° start is six turns: {a:?}"
        );
        // Head 0: one step in the side direction (free), then the tail (270° mirrored: six
        // turns the other way) back to the target heading.
        assert_eq!(a[first_block + 6], Action::MoveForward);
        let back = if side == Action::TurnLeft {
            Action::TurnRight
        } else {
            Action::TurnLeft
        };
        assert!(
            a[first_block + 7..first_block + 13]
                .iter()
                .all(|x| *x == back),
            "tail turn back: {a:?}"
        );
        assert!(a[first_block + 13..]
            .iter()
            .all(|x| *x == Action::MoveForward));
    }
}

#[test]
fn map_controller_goes_around_an_obstacle() {
    let block = Rect::new([2.0, 2.0], [4.0, 2.6]);
    let mut e = env(&[block], true, 3.0, 4.0, 0.0);
    let target = Vec3::new(3.0, 0.0, 1.0);
    let mut c = MapController::default();
    let out = c
        .go_to(&mut e, target, &mut ChaCha8Rng::seed_from_u64(0))
        .expect("go");
    assert!(out.reached, "{out:?} at {:?}", e.pose().position);
    assert!(dist(e.pose().position, target) <= 0.25);
    // Grazing contacts at the corners (15° heading steps) are allowed, running into it is not.
    assert!(out.collisions <= 5, "{out:?}");
    // Straight control would run into the block instead.
    let mut e2 = env(&[block], true, 3.0, 4.0, 0.0);
    let o2 = SlideStraight
        .go_to(&mut e2, target, &mut ChaCha8Rng::seed_from_u64(0))
        .expect("go");
    assert!(!o2.reached && o2.collisions > 0);
}

#[test]
fn map_controller_counts_bad_rays_and_gives_up_on_unreachable_targets() {
    // A target inside a closed box: no path; the controller stops within its budget.
    let cage = [
        Rect::new([0.0, 0.0], [6.0, 0.3]),
        Rect::new([0.0, 0.0], [0.3, 6.0]),
    ];
    let mut e = env(&cage, true, 3.0, 3.0, 0.0);
    let mut c = MapController::default();
    let out = c
        .go_to(
            &mut e,
            Vec3::new(0.1, 0.0, 0.1),
            &mut ChaCha8Rng::seed_from_u64(0),
        )
        .expect("go");
    assert!(!out.reached);
    assert!(out.steps <= c.config.max_steps);
}
