//! `--keep-rollouts`: a round's rollouts are written as they are collected, and a resumed
//! run reads them back (the fresh samples with their features rounded to f16, each with its
//! episode's instruction and the round's weight) instead of rolling them out again; another
//! round or teacher probability is rolled out, and a run from step 0 empties the folder.

use clash_rsmp::cache::rounded;
use clash_rsmp::checkpoint::PlannerFiles;
use clash_rsmp::Planner;
use clash_train::rsmp::kept_rollouts::{collect, prepare, RoundRollout};
use clash_train::rsmp::{training_sensors, RsmpTrainConfig};
use clash_train::Silent;
use clash_world::episodes::{generate_dataset, DatasetConfig};
use clash_world::SceneLibrary;
use std::path::Path;
use std::sync::Arc;

#[test]
fn kept_rollouts_are_read_back_instead_of_rolled_out_again() {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny");
    let planner = Arc::new(Planner::load(&shipped).expect("shipped planner"));
    let data = generate_dataset(&DatasetConfig::augment(9, 1, 2), &|_, _| {});
    let episodes = data.splits[0].1.episodes.clone();
    let lib = Arc::new(SceneLibrary::from_scenes(data.scenes, Default::default()));
    let out = tempfile::tempdir().expect("tmp");
    // The key names the run's view CNN.
    std::fs::copy(
        shipped.join(PlannerFiles::CNN),
        out.path().join(PlannerFiles::CNN),
    )
    .expect("cnn");
    let cfg = RsmpTrainConfig {
        max_decisions: 4,
        ..RsmpTrainConfig::DEFAULT
    };
    let sensors = training_sensors(&cfg);
    let dir = prepare(out.path(), true, &Silent).expect("rollouts folder");
    let r = RoundRollout {
        round: 1,
        index: 1,
        teacher_prob: 0.75,
        weight: 1.0,
        episodes: &episodes,
    };
    let run = |r: &RoundRollout| {
        collect(
            &planner,
            &lib,
            sensors,
            &cfg,
            r,
            out.path(),
            Some(&dir),
            &Silent,
        )
        .expect("collect")
    };
    let (fresh, read) = run(&r);
    assert!(!read && !fresh.is_empty(), "the first call rolls out");
    assert_eq!(std::fs::read_dir(&dir).expect("dir").count(), 1);
    let (again, read) = run(&r);
    assert!(read, "the second call reads the kept rollout");
    let want: Vec<_> = fresh.iter().map(rounded).collect();
    assert_eq!(again, want, "the fresh samples, features rounded to f16");

    // Teacher-forced rollouts of the same round weigh 0.25: another file, rolled out.
    let teacher = RoundRollout {
        index: 0,
        teacher_prob: 1.0,
        weight: 0.25,
        ..r
    };
    let (forced, read) = run(&teacher);
    assert!(!read && forced.iter().all(|s| s.weight == 0.25));
    assert_eq!(std::fs::read_dir(&dir).expect("dir").count(), 2);

    // A cut file is an error naming it, not a shorter buffer.
    let file = dir.join("round-001-1.samples");
    let bytes = std::fs::read(&file).expect("kept file");
    std::fs::write(&file, &bytes[..bytes.len() - 9]).expect("cut");
    let err = collect(
        &planner,
        &lib,
        sensors,
        &cfg,
        &r,
        out.path(),
        Some(&dir),
        &Silent,
    )
    .expect_err("a cut file");
    assert!(err.to_string().contains("round-001-1.samples"), "{err}");

    // A run from step 0 starts with an empty folder.
    let dir = prepare(out.path(), true, &Silent).expect("rollouts folder");
    assert_eq!(std::fs::read_dir(&dir).expect("dir").count(), 0);
}
