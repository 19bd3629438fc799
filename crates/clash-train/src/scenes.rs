//! The scenes of a dataset by split (`train-*`, `val_unseen-*`, …).

use crate::TrainError;
use std::path::Path;

/// Names of the scenes in `DATA/scenes/` that start with `prefix`, sorted.
pub fn scene_names(data: &Path, prefix: &str) -> Result<Vec<String>, TrainError> {
    let dir = data.join("scenes");
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .map_err(TrainError::io(&dir))?
        .flatten()
        .filter_map(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.strip_suffix(".json"))
                .map(str::to_string)
        })
        .filter(|n| n.starts_with(prefix))
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(TrainError::NoScenes {
            prefix: prefix.to_string(),
            dir,
        });
    }
    Ok(names)
}

/// The train scenes held out of RSMP's training for UCM's calibration: `n` of the sorted
/// scene ids of `episodes`, evenly spaced (so a calibration split never shares a scene with
/// the episodes the planner was trained on, and the conformal scores are exchangeable with
/// unseen test scenes). `n = 0` holds out nothing.
pub fn held_out_scenes(episodes: &[clash_core::Episode], n: usize) -> Vec<String> {
    let mut ids: Vec<String> = episodes.iter().map(|e| e.scene_id.clone()).collect();
    ids.sort();
    ids.dedup();
    if n == 0 || ids.is_empty() {
        return Vec::new();
    }
    let n = n.min(ids.len());
    (0..n).map(|k| ids[k * ids.len() / n].clone()).collect()
}

/// `episodes` split by `scenes`: (those in other scenes, those in `scenes`), order kept.
pub fn split_by_scenes(
    episodes: Vec<clash_core::Episode>,
    scenes: &[String],
) -> (Vec<clash_core::Episode>, Vec<clash_core::Episode>) {
    episodes
        .into_iter()
        .partition(|e| !scenes.contains(&e.scene_id))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_out_scenes_are_disjoint_from_the_rest_and_deterministic() {
        let eps: Vec<clash_core::Episode> = (0..60)
            .map(|i| clash_core::Episode {
                episode_id: i,
                trajectory_id: i,
                scene_id: format!("s{:02}", i % 12),
                start_position: [0.0; 3],
                start_rotation: [0.0, 0.0, 0.0, 1.0],
                info: None,
                goals: Vec::new(),
                instruction: clash_core::Instruction {
                    instruction_text: String::new(),
                    instruction_tokens: Vec::new(),
                },
                reference_path: None,
                obj_id: None,
                object_category: None,
                object_position: None,
            })
            .collect();
        let held = held_out_scenes(&eps, 3);
        assert_eq!(held, vec!["s00", "s04", "s08"]);
        assert_eq!(held_out_scenes(&eps, 3), held);
        let (rest, calib) = split_by_scenes(eps, &held);
        assert_eq!((rest.len(), calib.len()), (45, 15));
        assert!(rest.iter().all(|e| !held.contains(&e.scene_id)));
        assert!(calib.iter().all(|e| held.contains(&e.scene_id)));
        assert!(held_out_scenes(&rest, 0).is_empty());
    }
}
