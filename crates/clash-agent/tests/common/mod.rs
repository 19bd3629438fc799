//! A generated house as an environment without a geodesic oracle, as a robot would be.

use clash_core::{
    Action, ActionConfig, CoreError, Environment, Episode, Instruction, Observation, Pose,
    SensorConfig, StepOutcome,
};
use clash_world::{SceneLibrary, WorldEnv};
use rand::SeedableRng;
use std::sync::Arc;

/// The built-in world without its oracle: sensors and actions only.
pub struct NoOracle(pub WorldEnv);

impl Environment for NoOracle {
    fn reset(&mut self, e: &Episode) -> Result<(), CoreError> {
        self.0.reset(e)
    }
    fn step(&mut self, a: Action) -> Result<StepOutcome, CoreError> {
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
}

pub fn setup(seed: u64) -> (NoOracle, Episode) {
    let scene =
        clash_world::house::generate_house("alg1", 11, &clash_world::house::HouseConfig::default());
    let lib = Arc::new(SceneLibrary::from_scenes(vec![scene], Default::default()));
    let world = lib.get("alg1").expect("scene");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let pose = world.random_free_pose(&mut rng, 0.3);
    let episode = Episode {
        episode_id: seed,
        trajectory_id: seed,
        scene_id: clash_world::scene_id("alg1"),
        start_position: pose.position.to_array(),
        start_rotation: clash_core::quat_from_heading(pose.heading_rad),
        info: None,
        goals: Vec::new(),
        instruction: Instruction {
            instruction_text: "walk through the hallway and stop next to the bed".into(),
            instruction_tokens: Vec::new(),
        },
        reference_path: None,
        obj_id: None,
        object_category: None,
        object_position: None,
    };
    let env = WorldEnv::new(lib, SensorConfig::default(), ActionConfig::default());
    (NoOracle(env), episode)
}
