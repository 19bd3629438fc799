//! Training renders its panoramas at a lower resolution than evaluation (the view CNN reads
//! small area averages): the planner's view features must stay close to the ones the eval's
//! full-size renders give.

use clash_core::{ActionConfig, Environment, Episode, Instruction, SensorConfig};
use clash_world::{SceneLibrary, WorldEnv};
use rand::SeedableRng;
use std::sync::Arc;

#[test]
fn low_resolution_training_renders_give_the_eval_features() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let visual = clash_rsmp::checkpoint::read_config(&dir)
        .expect("shipped planner config")
        .visual;
    let cnn = clash_rsmp::checkpoint::load_module(&dir.join(clash_rsmp::PlannerFiles::CNN), |vb| {
        clash_rsmp::visual::ViewCnn::new(visual, vb)
    })
    .expect("shipped view CNN");
    let scene =
        clash_world::house::generate_house("res", 5, &clash_world::house::HouseConfig::default());
    let lib = Arc::new(SceneLibrary::from_scenes(vec![scene], Default::default()));
    let world = lib.get("res").expect("scene");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let train = clash_train::rsmp::training_sensors(&clash_train::rsmp::RsmpTrainConfig::default());
    assert!(train.rgb_size_px < SensorConfig::default().rgb_size_px);
    let (mut num, mut den, mut worst) = (0f64, 0f64, 0f64);
    for k in 0..6 {
        let pose = world.random_free_pose(&mut rng, 0.3);
        let ep = Episode {
            episode_id: k,
            trajectory_id: k,
            scene_id: clash_world::scene_id("res"),
            start_position: pose.position.to_array(),
            start_rotation: clash_core::quat_from_heading(pose.heading_rad),
            info: None,
            goals: Vec::new(),
            instruction: Instruction {
                instruction_text: String::new(),
                instruction_tokens: Vec::new(),
            },
            reference_path: None,
            obj_id: None,
            object_category: None,
            object_position: None,
        };
        let feats = |sensors: SensorConfig| {
            let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
            env.reset(&ep).expect("reset");
            let obs = env.observe_parts(true, false).expect("observe");
            cnn.panorama_features(&obs.panorama).expect("features")
        };
        let (full, low) = (feats(SensorConfig::default()), feats(train));
        let d: f64 = full
            .iter()
            .zip(&low)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum();
        let n: f64 = full.iter().map(|a| (*a as f64).powi(2)).sum();
        worst = worst.max((d / n).sqrt());
        num += d;
        den += n;
    }
    let rel = (num / den).sqrt();
    eprintln!("relative feature difference: {rel:.4} (worst panorama {worst:.4})");
    assert!(rel < 0.05 && worst < 0.08, "{rel} / {worst}");
}
