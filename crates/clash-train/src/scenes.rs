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
