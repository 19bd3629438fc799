//! Pretraining reads its teacher paths from the sample cache: the cached samples are the
//! freshly rolled-out ones (features rounded to f16), once with each instruction of a path,
//! and a second pass renders nothing.

use clash_agent::rsmp::{RevertedTeacher, RsmpMode};
use clash_rsmp::cache::rounded;
use clash_rsmp::Planner;
use clash_train::rollouts::rollouts_each;
use clash_train::rsmp::pretrain::{
    cache_files, cache_key, fill_cache, paths_of, sap_samples, SapSource,
};
use clash_train::rsmp::{training_sensors, RsmpTrainConfig};
use clash_train::Silent;
use clash_world::episodes::{generate_dataset, DatasetConfig};
use clash_world::SceneLibrary;
use std::path::Path;
use std::sync::Arc;

#[test]
fn cached_samples_equal_fresh_rollouts_and_are_not_rolled_out_twice() {
    let planner = Arc::new(
        Planner::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny"))
            .expect("shipped planner"),
    );
    let data = generate_dataset(&DatasetConfig::augment(5, 1, 2), &|_, _| {});
    let episodes = data.splits[0].1.episodes.clone();
    assert_eq!(episodes.len(), 6, "two paths, three instructions each");
    let lib = Arc::new(SceneLibrary::from_scenes(data.scenes, Default::default()));
    let dir = tempfile::tempdir().expect("tmp");
    // The key hashes the episode file's bytes; any stable file stands for it here.
    let file = dir.path().join("augment.json.gz");
    std::fs::write(&file, format!("{episodes:?}")).expect("episodes file");
    let cfg = RsmpTrainConfig {
        max_decisions: 4,
        ..RsmpTrainConfig::DEFAULT
    };
    let source = SapSource {
        name: "augment",
        episodes: &episodes,
        lib: &lib,
        episodes_file: &file,
    };
    let cache = dir.path().join("cache");
    let got = sap_samples(&planner, &source, &cfg, &cache, &Silent).expect("samples");
    let key = cache_key(&planner, &source, &cfg).expect("key");
    assert!(cache_files(&cache, "augment", &key, 2)
        .iter()
        .all(|f| f.is_file()));

    // Fresh: each path's first instruction rolled out teacher-forced, as the cache did.
    let paths = paths_of(&episodes);
    assert_eq!(paths.len(), 2);
    let firsts: Vec<_> = paths.iter().map(|p| p[0].clone()).collect();
    let fresh = rollouts_each(
        &planner,
        &lib,
        training_sensors(&cfg),
        &firsts,
        RsmpMode::Dagger { teacher_prob: 1.0 },
        (cfg.teacher_stop_distance, RevertedTeacher::default()),
        0.0,
        cfg.max_decisions,
        "fresh",
        &Silent,
    )
    .expect("fresh rollouts");
    let mut want = Vec::new();
    for (k, c) in fresh.iter().enumerate() {
        assert!(!c.samples.is_empty(), "path {k} gave no decision");
        for s in &c.samples {
            for e in &paths[k] {
                let text = planner
                    .encode_text(&e.instruction.instruction_text)
                    .expect("text");
                want.push((e.episode_id, s, text));
            }
        }
    }
    assert_eq!(got.len(), want.len());
    // The cache repeats a sample once per instruction, the path's samples in order.
    let mut got_sorted: Vec<_> = got.iter().collect();
    let mut want_sorted: Vec<_> = want
        .iter()
        .map(|(_, s, t)| clash_rsmp::DecisionSample {
            text: t.clone(),
            ..rounded(s)
        })
        .collect();
    let order = |s: &&clash_rsmp::DecisionSample| format!("{:?}", s.views);
    got_sorted.sort_by_key(order);
    want_sorted.sort_by_key(|s| format!("{:?}", s.views));
    for (g, w) in got_sorted.iter().zip(&want_sorted) {
        assert_eq!(g.views, w.views);
        assert_eq!(g.nodes, w.nodes);
        assert_eq!(g.cands, w.cands);
        assert_eq!(g.label, w.label);
    }
    let texts = |v: &[&clash_rsmp::DecisionSample]| {
        let mut t: Vec<String> = v.iter().map(|s| format!("{:?}", s.text.data)).collect();
        t.sort();
        t
    };
    assert_eq!(
        texts(&got_sorted),
        texts(&want_sorted.iter().collect::<Vec<_>>())
    );

    // Filled already: nothing is rolled out again.
    assert_eq!(
        fill_cache(&planner, &source, &cfg, &cache, &Silent)
            .expect("refill")
            .rolled,
        0
    );
}
