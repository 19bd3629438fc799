//! The pretraining corpus (`clash gen --augment`) shares no house with any split of the
//! default dataset or of a `--seed` dataset.

use clash_world::episodes::{
    generate_dataset, generate_scenes, scene_seeds, DatasetConfig, AUGMENT,
};
use std::collections::{BTreeMap, BTreeSet};

/// A house as a string, without its name and seed: two houses are the same house when these
/// agree.
fn fingerprint(scene: &clash_world::scene::Scene) -> String {
    let mut s = scene.clone();
    s.name = String::new();
    s.seed = 0;
    serde_json::to_string(&s).expect("scene serialises")
}

/// Seeds of every house of the default dataset with seeds 0–10.
fn dataset_seeds() -> BTreeMap<u64, String> {
    (0..=10u64)
        .flat_map(|seed| {
            let cfg = DatasetConfig {
                seed,
                ..DatasetConfig::default()
            };
            scene_seeds(&cfg)
                .into_iter()
                .map(move |(name, s)| (s, format!("seed {seed} {name}")))
        })
        .collect()
}

#[test]
fn augment_houses_are_drawn_from_a_seed_stream_of_their_own() {
    let used = dataset_seeds();
    for aug_seed in [0u64, 3] {
        let aug = scene_seeds(&DatasetConfig::augment(aug_seed, 800, 1));
        assert_eq!(aug.len(), 800);
        let distinct: BTreeSet<u64> = aug.iter().map(|(_, s)| *s).collect();
        assert_eq!(distinct.len(), 800, "augment houses repeat a seed");
        for (name, s) in &aug {
            assert!(name.starts_with("augment-"), "{name}");
            assert!(
                !used.contains_key(s),
                "augment (seed {aug_seed}) {name} has the house seed of {}",
                used[s]
            );
        }
    }
}

/// Seeds differ; so do the houses themselves: each of the 800 augment houses is unlike every
/// house (all 90) of the default dataset with seeds 0–10.
#[test]
fn augment_houses_differ_from_every_split_house() {
    let aug = DatasetConfig::augment(0, 800, 1);
    let aug_prints: BTreeMap<String, String> = generate_scenes(&aug)
        .iter()
        .map(|s| (fingerprint(s), s.name.clone()))
        .collect();
    assert_eq!(aug_prints.len(), 800, "two augment houses are equal");
    for seed in 0..=10u64 {
        let cfg = DatasetConfig {
            seed,
            ..DatasetConfig::default()
        };
        for house in generate_scenes(&cfg) {
            if let Some(a) = aug_prints.get(&fingerprint(&house)) {
                panic!("seed {seed} {} is the same house as {a}", house.name);
            }
        }
    }
}

#[test]
fn augment_corpus_has_paths_and_instructions_in_its_own_houses() {
    let cfg = DatasetConfig::augment(0, 3, 2);
    let data = generate_dataset(&cfg, &|_, _| {});
    assert_eq!(data.scenes.len(), 3);
    assert_eq!(data.splits.len(), 1);
    let (name, split) = &data.splits[0];
    assert_eq!(name, AUGMENT);
    assert!(
        split.episodes.len() >= 3,
        "{} episodes",
        split.episodes.len()
    );
    let by_path: BTreeMap<u64, usize> = split.episodes.iter().fold(BTreeMap::new(), |mut m, e| {
        *m.entry(e.trajectory_id).or_default() += 1;
        m
    });
    assert!(by_path.values().all(|&n| n == cfg.instructions_per_path));
    for e in &split.episodes {
        assert!(e.scene_id.contains("augment-"), "{}", e.scene_id);
        assert!(!e.goals.is_empty() && e.reference_path.is_some());
        assert!(e.instruction.instruction_text.len() > 20);
        assert!(split.gt.contains_key(&e.episode_id));
    }
}
