//! Writing generated datasets and finding the built-in default one.

use crate::progress::bar;
use anyhow::{Context, Result};
use clash_data::{split_paths, write_gt, write_split, SplitFile, Vocab};
use clash_world::episodes::{generate_dataset, DatasetConfig};
use std::path::{Path, PathBuf};

/// Version of the built-in dataset; bump when generation changes so caches regenerate (v3:
/// test episodes carry `"goals": []` and `"reference_path": []`, as habitat-lab's reader
/// needs).
pub const BUILTIN_VERSION: &str = "v3";

/// Where the built-in default dataset is cached: `$CLASH_DATA_DIR`, else
/// `$XDG_CACHE_HOME/clash/builtin-<version>-seed0`, else `~/.cache/clash/…`.
pub fn builtin_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("CLASH_DATA_DIR") {
        return PathBuf::from(d);
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from(".cache"));
    base.join("clash")
        .join(format!("builtin-{BUILTIN_VERSION}-seed0"))
}

/// The built-in dataset, generated on first use.
pub fn ensure_builtin() -> Result<PathBuf> {
    let dir = builtin_dir();
    if dir.join("dataset.json").is_file() {
        return Ok(dir);
    }
    tracing::info!(
        "generating the built-in dataset into {} (once)",
        dir.display()
    );
    let parent = dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = parent.join(format!(
        ".tmp-{}-{}",
        dir.file_name().and_then(|n| n.to_str()).unwrap_or("data"),
        std::process::id()
    ));
    write_dataset(&tmp, &DatasetConfig::default())?;
    match std::fs::rename(&tmp, &dir) {
        Ok(()) => {}
        // Another process finished first: use its copy.
        Err(_) if dir.join("dataset.json").is_file() => {
            let _ = std::fs::remove_dir_all(&tmp);
        }
        Err(e) => {
            return Err(e).with_context(|| format!("moving {} to {}", tmp.display(), dir.display()))
        }
    }
    Ok(dir)
}

/// Generate a dataset and write it in the R2R-CE layout plus `scenes/` and `dataset.json`.
pub fn write_dataset(out: &Path, cfg: &DatasetConfig) -> Result<()> {
    let jobs = cfg.splits.len() * 100;
    let pb = bar(jobs, "generating");
    let data = generate_dataset(cfg, &|done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    });
    pb.finish_and_clear();
    let scenes_dir = out.join("scenes");
    std::fs::create_dir_all(&scenes_dir)
        .with_context(|| format!("creating {}", scenes_dir.display()))?;
    for s in &data.scenes {
        clash_world::save_scene(s, &scenes_dir.join(format!("{}.json", s.name)))?;
    }
    // One vocabulary over every split, as R2R-CE ships one.
    let vocab = Vocab::build(data.splits.iter().flat_map(|(_, s)| {
        s.episodes
            .iter()
            .map(|e| e.instruction.instruction_text.as_str())
    }));
    let mut counts = serde_json::Map::new();
    for (name, split) in &data.splits {
        let mut episodes = split.episodes.clone();
        for e in &mut episodes {
            e.instruction.instruction_tokens = vocab.encode(&e.instruction.instruction_text);
        }
        let (ep_path, gt_path) = split_paths(out, name);
        write_split(
            &ep_path,
            &SplitFile {
                episodes,
                instruction_vocab: vocab.clone(),
            },
        )?;
        let gt = split
            .gt
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect();
        write_gt(&gt_path, &gt)?;
        counts.insert(name.clone(), serde_json::json!(split.episodes.len()));
    }
    let manifest = serde_json::json!({
        "generator": "clash built-in world",
        "version": BUILTIN_VERSION,
        "seed": cfg.seed,
        "scenes": data.scenes.len(),
        "episodes": counts,
        "config": cfg,
    });
    std::fs::write(
        out.join("dataset.json"),
        serde_json::to_string_pretty(&manifest)?,
    )
    .with_context(|| format!("writing {}", out.join("dataset.json").display()))?;
    Ok(())
}
