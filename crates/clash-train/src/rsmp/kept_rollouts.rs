//! A DAgger run's rollouts kept in its folder (`--keep-rollouts`: `OUT/rollouts/`), so a
//! resumed run reads the finished rounds' decision steps instead of rolling them out again.
//!
//! Without it a resumed run rolls every finished round out again with the resumed weights:
//! for the 16-round recipe, resumed in round 9, that was 50 minutes of rollouts before the
//! first optimiser step, and a buffer other than the one the unbroken run had. Kept, each
//! round's rollouts are written as soon as they are collected ([`clash_rsmp::cache`]: the
//! features in f16, the instructions encoded again on reading), so the resumed buffer is the
//! unbroken run's up to that rounding. The round it was in is rolled out again unless its
//! rollouts were written before the stop.
//!
//! A file's key names the view CNN (its SHA-256) and everything the rollout depends on but
//! the weights: the round, its teacher probability and loss weight, the episodes and the
//! rollout settings. The weights are the run's own, so the folder belongs to the run: a run
//! that starts from step 0 removes what an earlier run left there.

use super::RsmpTrainConfig;
use crate::rollouts::rollouts_each;
use crate::{Progress, TrainError};
use clash_agent::rsmp::RsmpMode;
use clash_core::{Episode, SensorConfig};
use clash_rsmp::cache::{read_key, read_samples, write_samples, CacheKey};
use clash_rsmp::checkpoint::PlannerFiles;
use clash_rsmp::{DecisionSample, Planner};
use clash_world::SceneLibrary;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The folder inside the run's output folder.
pub const DIR: &str = "rollouts";

/// One of a round's rollouts: the round, its place among the round's rollouts, the teacher's
/// probability and the loss weight, over `episodes`.
pub struct RoundRollout<'a> {
    pub round: usize,
    pub index: usize,
    pub teacher_prob: f64,
    pub weight: f64,
    pub episodes: &'a [Episode],
}

/// Where the run in `out` keeps its rollouts, emptied when the run starts from step 0.
pub fn prepare(out: &Path, fresh: bool, progress: &dyn Progress) -> Result<PathBuf, TrainError> {
    let dir = out.join(DIR);
    if fresh && dir.is_dir() {
        std::fs::remove_dir_all(&dir).map_err(TrainError::io(&dir))?;
        progress.report(&format!(
            "removed {}: rollouts of an earlier run, not this one's",
            dir.display()
        ));
    }
    std::fs::create_dir_all(&dir).map_err(TrainError::io(&dir))?;
    Ok(dir)
}

fn key(out: &Path, cfg: &RsmpTrainConfig, r: &RoundRollout) -> Result<CacheKey, TrainError> {
    let ids: Vec<String> = r
        .episodes
        .iter()
        .map(|e| e.episode_id.to_string())
        .collect();
    let recipe = format!(
        "dagger round {} rollout {}: teacher p {:?}, weight {:?}, env drop {:?}, {} decisions, teacher stop {:?} m, reverts {:?}, views {} / {} px, episodes {}",
        r.round,
        r.index,
        r.teacher_prob,
        r.weight,
        cfg.env_drop,
        cfg.max_decisions,
        cfg.teacher_stop(),
        cfg.reverts,
        cfg.render_rgb_px,
        cfg.render_depth_px,
        clash_rsmp::cache::sha256_hex(ids.join(",").as_bytes())
    );
    Ok(CacheKey::new(&out.join(PlannerFiles::CNN), recipe)?)
}

/// The decision steps of `r`: read from `dir` when a finished rollout with its key is there
/// (`true` with them), else rolled out with `planner` and written there first. Every step
/// carries `r.weight`.
#[allow(clippy::too_many_arguments)]
pub fn collect(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    sensors: SensorConfig,
    cfg: &RsmpTrainConfig,
    r: &RoundRollout,
    out: &Path,
    dir: Option<&Path>,
    progress: &dyn Progress,
) -> Result<(Vec<DecisionSample>, bool), TrainError> {
    let what = format!("round {} p={:.2}", r.round, r.teacher_prob);
    let kept = match dir {
        Some(d) => Some((
            d.join(format!("round-{:03}-{}.samples", r.round, r.index)),
            key(out, cfg, r)?,
        )),
        None => None,
    };
    if let Some((file, key)) = &kept {
        if read_key(file)?.as_ref() == Some(key) {
            return Ok((read(planner, r, file, key, &what, progress)?, true));
        }
    }
    let each = rollouts_each(
        planner,
        lib,
        sensors,
        r.episodes,
        RsmpMode::Dagger {
            teacher_prob: r.teacher_prob,
        },
        (
            cfg.teacher_stop(),
            super::revert::Revert::teacher(&cfg.reverts),
        ),
        cfg.env_drop as f32,
        cfg.max_decisions,
        &what,
        progress,
    )?;
    let mut tagged: Vec<(u64, DecisionSample)> = r
        .episodes
        .iter()
        .zip(each)
        .flat_map(|(e, got)| got.samples.into_iter().map(move |s| (e.episode_id, s)))
        .collect();
    for (_, s) in &mut tagged {
        s.weight = r.weight as f32;
    }
    if let Some((file, key)) = &kept {
        write_samples(file, key, &tagged)?;
    }
    Ok((tagged.into_iter().map(|(_, s)| s).collect(), false))
}

/// The kept rollout in `file`, each step with its episode's instruction encoded again.
fn read(
    planner: &Arc<Planner>,
    r: &RoundRollout,
    file: &Path,
    key: &CacheKey,
    what: &str,
    progress: &dyn Progress,
) -> Result<Vec<DecisionSample>, TrainError> {
    let encoded = super::encode_instructions(
        planner,
        r.episodes,
        &format!("{what}: instructions"),
        progress,
    )?;
    let mut text = |id: u64| {
        encoded
            .get(&id)
            .map(|s| vec![s.clone()])
            .ok_or_else(|| clash_rsmp::RsmpError::Checkpoint {
                path: file.to_path_buf(),
                reason: format!(
                    "kept rollout: episode {id} is not one of round {}'s",
                    r.round
                ),
            })
    };
    Ok(read_samples(file, key, &mut text)?)
}
