//! EnvDrop in the training rollouts: one mask over the view features' channels per episode,
//! the same at every view and every step of it, another in another episode.

use clash_agent::rsmp::{RevertedTeacher, RsmpMode};
use clash_rsmp::Planner;
use clash_train::rollouts::rollouts_each;
use clash_train::rsmp::{training_sensors, RsmpTrainConfig};
use clash_train::Silent;
use clash_world::episodes::{generate_dataset, DatasetConfig};
use clash_world::SceneLibrary;
use std::path::Path;
use std::sync::Arc;

#[test]
fn env_drop_masks_the_same_channels_throughout_an_episode() {
    let planner = Arc::new(
        Planner::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny"))
            .expect("shipped planner"),
    );
    let data = generate_dataset(&DatasetConfig::augment(9, 1, 2), &|_, _| {});
    // One instruction of each of the two paths.
    let episodes: Vec<_> = data.splits[0]
        .1
        .episodes
        .iter()
        .step_by(3)
        .cloned()
        .collect();
    let lib = Arc::new(SceneLibrary::from_scenes(data.scenes, Default::default()));
    let cfg = RsmpTrainConfig::DEFAULT;
    let run = |p: f32| {
        rollouts_each(
            &planner,
            &lib,
            training_sensors(&cfg),
            &episodes,
            RsmpMode::Dagger { teacher_prob: 1.0 },
            (cfg.teacher_stop_distance, RevertedTeacher::default()),
            p,
            4,
            "rollouts",
            &Silent,
        )
        .expect("rollouts")
    };
    let (plain, dropped) = (run(0.0), run(0.3));
    let dim = planner.config.rsmp.view_dim;
    let keep = 1.0 / 0.7;
    let mut masks = Vec::new();
    for (a, b) in plain.iter().zip(&dropped) {
        // Teacher-forced: the same states, only the features differ.
        assert_eq!(a.samples.len(), b.samples.len());
        let mut mask: Option<Vec<bool>> = None;
        for (x, y) in a.samples.iter().zip(&b.samples) {
            assert_eq!(x.label, y.label);
            for (k, (u, v)) in x.views.iter().zip(&y.views).enumerate() {
                let kept = *v != 0.0 || *u == 0.0;
                if kept {
                    assert!((v - u * keep).abs() <= 1e-5 * u.abs().max(1.0), "{u} → {v}");
                }
                let m = mask.get_or_insert_with(|| vec![true; dim]);
                if !kept {
                    m[k % dim] = false;
                }
            }
        }
        let m = mask.expect("a decision");
        // Every view at every step: a channel dropped once is zero everywhere.
        for y in &b.samples {
            for (k, v) in y.views.iter().enumerate() {
                if !m[k % dim] {
                    assert_eq!(*v, 0.0, "channel {} kept at one view", k % dim);
                }
            }
        }
        // Of the channels that are not zero everywhere without EnvDrop (the CNN's ReLU
        // leaves some dead), about 30 % are dropped.
        let live: Vec<usize> = (0..dim)
            .filter(|&c| {
                a.samples
                    .iter()
                    .any(|x| x.views.iter().skip(c).step_by(dim).any(|&u| u != 0.0))
            })
            .collect();
        let dropped_share =
            live.iter().filter(|&&c| !m[c]).count() as f64 / live.len().max(1) as f64;
        assert!(
            live.len() > dim / 4 && (0.1..0.55).contains(&dropped_share),
            "{dropped_share} of {} live channels",
            live.len()
        );
        masks.push(m);
    }
    assert_ne!(masks[0], masks[1], "two episodes drew the same mask");
    // Each episode's mask comes from its id: the same run twice, the same features.
    assert_eq!(run(0.3)[0].samples[0].views, dropped[0].samples[0].views);
}
