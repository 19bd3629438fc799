//! A short PPO run on one fixed house raises the policy's point-goal success (on goals drawn
//! separately from the training ones), and resuming continues the update count.

use clash_control::ControllerKind;
use clash_train::ddppo::{train, DdppoTrainConfig, RunSource, TrainState, STATE_FILE};
use clash_train::pointnav::{point_goals, run_controller, summarize};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::pointgoal::PointGoalSampling;
use clash_world::{save_scene, SceneLibrary};
use std::sync::Arc;

#[test]
fn a_short_training_run_raises_point_goal_success_on_a_fixed_scene() {
    let tmp = tempfile::tempdir().expect("tmp");
    let scenes = tmp.path().join("scenes");
    std::fs::create_dir_all(&scenes).expect("ok");
    let scene = generate_house("train-000", 11, &HouseConfig::default());
    save_scene(&scene, &scenes.join("train-000.json")).expect("ok");
    let goals_cfg = PointGoalSampling {
        min_distance_m: 0.5,
        max_distance_m: 1.5,
        ..Default::default()
    };
    let cfg = DdppoTrainConfig {
        envs: 16,
        rollout_steps: 32,
        updates: 0,
        goals: goals_cfg,
        checkpoint_every: 1000,
        // Constant: a decay to 0 over so few updates would leave little learning.
        linear_lr_decay: false,
        seed: 3,
        ..Default::default()
    };
    let model = clash_ddppo::DdppoConfig::tiny();
    let names = vec!["train-000".to_string()];
    let untrained = tmp.path().join("untrained");
    let s = clash_train::Silent;
    train(
        &scenes,
        names.clone(),
        model,
        &cfg,
        &untrained,
        false,
        RunSource {
            command: "a test".into(),
            data: "generated".into(),
        },
        &s,
    )
    .expect("untrained checkpoint");
    let trained = tmp.path().join("trained");
    let half = DdppoTrainConfig { updates: 30, ..cfg };
    train(
        &scenes,
        names.clone(),
        model,
        &half,
        &trained,
        false,
        RunSource {
            command: "a test".into(),
            data: "generated".into(),
        },
        &s,
    )
    .expect("train");
    // Resume to 60 updates: the count goes on from the saved state.
    let full = DdppoTrainConfig { updates: 60, ..cfg };
    let state = train(
        &scenes,
        names.clone(),
        model,
        &full,
        &trained,
        true,
        RunSource {
            command: "a test".into(),
            data: "generated".into(),
        },
        &s,
    )
    .expect("resume");
    assert_eq!(state.updates_done, 60);
    assert_eq!(state.frames, 60 * 16 * 32);
    let saved: TrainState =
        serde_json::from_str(&std::fs::read_to_string(trained.join(STATE_FILE)).expect("ok"))
            .expect("ok");
    assert_eq!(saved.updates_done, 60);
    let log = std::fs::read_to_string(trained.join("train_log.jsonl")).expect("ok");
    assert_eq!(log.lines().count(), 60);

    let lib = Arc::new(SceneLibrary::new(&scenes, Default::default()));
    let goals = point_goals(&lib, &names, 100, &goals_cfg, 99).expect("goals");
    let score = |dir: &std::path::Path| {
        let r = run_controller(&lib, &goals, ControllerKind::Ddppo, Some(dir), 0.25, 0, &s)
            .expect("run");
        summarize("ddppo", &goals, &r).success
    };
    let before = score(&untrained);
    let after = score(&trained);
    assert!(
        after >= before + 0.15,
        "success before {before:.3}, after 60 updates {after:.3}; training log:\n{}",
        log.lines().last().unwrap_or_default()
    );
}
