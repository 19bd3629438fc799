//! Generated episodes look like R2R's.

use clash_world::episodes::{generate_dataset, DatasetConfig, SplitSpec};

fn small() -> DatasetConfig {
    let split = |name: &str, set: &str, n: usize, hide: bool| SplitSpec {
        name: name.into(),
        scene_set: set.into(),
        paths_per_scene: n,
        hide_goals: hide,
    };
    DatasetConfig {
        scene_sets: vec![
            ("train".into(), 3),
            ("val_unseen".into(), 2),
            ("test".into(), 1),
        ],
        splits: vec![
            split("train", "train", 4, false),
            split("val_seen", "train", 1, false),
            split("val_unseen", "val_unseen", 4, false),
            split("test", "test", 3, true),
        ],
        ..Default::default()
    }
}

#[test]
fn paths_have_r2r_shape() {
    let cfg = small();
    let data = generate_dataset(&cfg, &|_, _| {});
    let scenes: std::collections::BTreeMap<&str, &clash_world::scene::Scene> =
        data.scenes.iter().map(|s| (s.name.as_str(), s)).collect();
    for (name, split) in &data.splits {
        assert!(!split.episodes.is_empty(), "{name} is empty");
        for e in &split.episodes {
            let gt = &split.gt[&e.episode_id];
            assert_eq!(*gt.actions.last().expect("actions"), 0, "gt ends with STOP");
            assert_eq!(gt.locations.len(), gt.forward_steps + 1);
            assert!(e.instruction.instruction_text.len() > 20);
            if name == "test" {
                assert!(
                    e.goals.is_empty() && e.reference_path.is_none() && e.info.is_none(),
                    "test hides goals"
                );
                continue;
            }
            let d0 = e.info.as_ref().expect("info").geodesic_distance;
            assert!((5.0..=20.0).contains(&d0), "geodesic {d0}");
            let rp = e.reference_path.as_ref().expect("reference path");
            assert!((4..=7).contains(&rp.len()), "{} reference nodes", rp.len());
            let scene = scenes[clash_world::scene_name(&e.scene_id).expect("built-in id")];
            let room = |p: [f64; 3]| scene.room_at([p[0], p[2]]).map(|r| r.id);
            assert_ne!(
                room(e.start_position),
                room(e.goals[0].position),
                "start and goal in one room"
            );
            assert_eq!(e.goals[0].radius, 3.0);
        }
        // Three instructions per path, with different wording.
        let by_traj = split.episodes.chunks(3);
        for chunk in by_traj {
            assert_eq!(chunk.len(), 3);
            assert!(chunk
                .iter()
                .all(|e| e.trajectory_id == chunk[0].trajectory_id));
            assert!(
                chunk[0].instruction.instruction_text != chunk[1].instruction.instruction_text
                    || chunk[1].instruction.instruction_text
                        != chunk[2].instruction.instruction_text
            );
        }
    }
    // val_seen reuses train scenes, val_unseen and test do not.
    let scenes_of = |n: &str| {
        data.splits
            .iter()
            .find(|(s, _)| s == n)
            .map(|(_, s)| {
                s.episodes
                    .iter()
                    .map(|e| e.scene_id.clone())
                    .collect::<std::collections::BTreeSet<_>>()
            })
            .unwrap_or_default()
    };
    assert!(scenes_of("val_seen").is_subset(&scenes_of("train")));
    assert!(scenes_of("val_unseen").is_disjoint(&scenes_of("train")));
    assert!(scenes_of("test").is_disjoint(&scenes_of("train")));
}

#[test]
fn same_seed_same_episodes() {
    let a = generate_dataset(&small(), &|_, _| {});
    let b = generate_dataset(&small(), &|_, _| {});
    for ((na, sa), (nb, sb)) in a.splits.iter().zip(&b.splits) {
        assert_eq!(na, nb);
        assert_eq!(sa.episodes, sb.episodes);
        assert_eq!(sa.gt, sb.gt);
    }
}
