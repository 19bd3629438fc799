//! `--frontdoor-redraw-every`: the front-door dictionaries are one member of each K-means
//! cluster of trajectory-level rows, drawn again on schedule by the trainer, and the
//! checkpoint's dictionaries are the draw in force when it was written.

use clash_agent::rsmp::{RevertedTeacher, RsmpMode};
use clash_rsmp::checkpoint::{load_dictionaries, PlannerFiles};
use clash_rsmp::{DecisionSample, Dictionaries};
use clash_train::rollouts::rollouts_each;
use clash_train::rsmp::bench::trainable_planner;
use clash_train::rsmp::frontdoor::{draw_index, trajectory_rows, FrontDoorPools, POOL_FILE};
use clash_train::rsmp::step::Optimiser;
use clash_train::rsmp::{train_round, training_sensors, RoundRun, RsmpTrainConfig, TrainState};
use clash_train::Silent;
use clash_world::episodes::{generate_dataset, DatasetConfig};
use clash_world::SceneLibrary;
use rand::SeedableRng;
use std::path::Path;
use std::sync::Arc;

fn rows(t: &candle_core::Tensor) -> Vec<Vec<f32>> {
    t.to_vec2::<f32>().expect("a [K, dim] dictionary")
}

fn same_front_doors(a: &Dictionaries, b: &Dictionaries) -> bool {
    [
        (&a.text_frontdoor, &b.text_frontdoor),
        (&a.view_frontdoor, &b.view_frontdoor),
        (&a.node_frontdoor, &b.node_frontdoor),
    ]
    .iter()
    .all(|(x, y)| rows(x) == rows(y))
}

#[test]
fn front_door_members_are_drawn_from_their_clusters_and_again_on_schedule() {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let (planner, varmap) = trainable_planner(&shipped).expect("shipped planner");
    let planner = Arc::new(planner);
    // Two paths, three instructions each: six trajectories.
    let data = generate_dataset(&DatasetConfig::augment(11, 1, 2), &|_, _| {});
    let episodes = data.splits[0].1.episodes.clone();
    let lib = Arc::new(SceneLibrary::from_scenes(data.scenes, Default::default()));
    let mut cfg = RsmpTrainConfig {
        batch: 4,
        rounds: 1,
        steps_per_round: 5,
        warmup_steps: 1,
        frontdoor_redraw_every: 2,
        checkpoint_every: 1000,
        max_decisions: 4,
        ..RsmpTrainConfig::DEFAULT
    };
    let buffer: Vec<DecisionSample> = rollouts_each(
        &planner,
        &lib,
        training_sensors(&cfg),
        &episodes,
        RsmpMode::Dagger { teacher_prob: 1.0 },
        (cfg.teacher_stop_distance, RevertedTeacher::default()),
        0.0,
        cfg.max_decisions,
        "rollouts",
        &Silent,
    )
    .expect("teacher rollouts")
    .into_iter()
    .flat_map(|r| r.samples)
    .collect();
    let rc = &planner.config.rsmp;
    let pools =
        FrontDoorPools::from_samples(&buffer, rc.text_dim, rc.view_dim, 2, 3).expect("pools");
    let [text_rows, _, _] = trajectory_rows(&buffer, rc.view_dim);
    assert_eq!(text_rows.len(), 6 * rc.text_dim, "one row per instruction");

    // A draw is one pool row per cluster, the same for the same index in any process.
    let base = &planner.dicts;
    let d0 = pools.dictionaries(base, 0, 7).expect("draw 0");
    for (j, r) in rows(&d0.text_frontdoor).iter().enumerate() {
        let member = pools
            .text
            .rows
            .chunks(rc.text_dim)
            .zip(&pools.text.labels)
            .any(|(row, &l)| row == r.as_slice() && l == j);
        assert!(member, "draw 0's row {j} is not a member of cluster {j}");
    }
    assert!(same_front_doors(
        &d0,
        &pools.dictionaries(base, 0, 7).expect("again")
    ));
    assert_eq!(rows(&d0.text_backdoor), rows(&base.text_backdoor));
    assert!(
        (1..6).any(|i| !same_front_doors(&d0, &pools.dictionaries(base, i, 7).expect("draw"))),
        "five more draws all equal the first"
    );
    assert_eq!((draw_index(2999, 3000), draw_index(3000, 3000)), (0, 1));

    // The pools survive a round trip through their file; a cut file is an error naming it.
    let out = tempfile::tempdir().expect("tmp");
    let pool_file = out.path().join(POOL_FILE);
    pools.save(&pool_file).expect("save");
    assert_eq!(FrontDoorPools::load(&pool_file).expect("load"), pools);
    let bytes = std::fs::read(&pool_file).expect("read");
    let cut = out.path().join("cut.safetensors");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let e = FrontDoorPools::load(&cut)
        .expect_err("a cut pool file")
        .to_string();
    assert!(e.contains("cut.safetensors"), "{e}");

    // The trainer: five steps with a draw every two are draws 0, 1 and 2, and the folder's
    // dictionaries are draw 2 afterwards.
    cfg.seed = 7;
    let mut opt = Optimiser::fused(
        varmap.all_vars(),
        candle_nn::ParamsAdamW {
            lr: 1e-4,
            ..Default::default()
        },
    )
    .expect("optimiser");
    let planner_cfg = planner.config.clone();
    let run = RoundRun {
        planner: &planner,
        varmap: &varmap,
        planner_cfg: &planner_cfg,
        lib: &lib,
        val: &[],
        select: &[],
        probe: None,
        frontdoor: Some(&pools),
        out: out.path(),
        t0: std::time::Instant::now(),
    };
    let mut state = TrainState::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let (_, last) = train_round(
        &run, &cfg, 0, &buffer, &mut opt, &mut rng, &mut state, &Silent,
    )
    .expect("a round");
    let want = pools.dictionaries(base, 2, 7).expect("draw 2");
    let last = last.expect("the trainer drew");
    assert!(same_front_doors(&last, &want));
    let written =
        load_dictionaries(&out.path().join(PlannerFiles::DICTS), rc).expect("written dictionaries");
    assert!(same_front_doors(&written, &want));
    assert!(
        !same_front_doors(&written, base),
        "the centres are still in force"
    );
}
