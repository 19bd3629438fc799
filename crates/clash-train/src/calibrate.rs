//! UCM's calibration (paper Sec. UCM, Eq. 9–10): RSMP runs on calibration episodes; each
//! decision step's candidate probabilities and the index of the teacher's (true) action
//! there form one record. τ is the split conformal quantile of the scores `1 − p(true)`,
//! checked for coverage on held-out steps.
//!
//! Split conformal prediction promises coverage only when calibration and test steps are
//! exchangeable, so by default ([`States::Own`]) the agent acts as at test time (RSMP's
//! argmax) and the teacher only labels, on episodes of train scenes the planner never saw
//! (held out by `clash train rsmp`, listed in its provenance); held-out coverage is measured
//! the same way on val_unseen. [`States::Teacher`] follows the teacher instead (the states
//! of a perfect agent, the older and optimistic records).

use crate::rollouts::rollouts;
use crate::{Progress, TrainError};
use clash_agent::rsmp::{CalibrationRecord, RsmpMode};
use clash_core::{Episode, SensorConfig};
use clash_world::SceneLibrary;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The calibration episodes: a seeded random `fraction` of the split, in file order.
pub fn calibration_episodes(episodes: &[Episode], fraction: f64, seed: u64) -> Vec<Episode> {
    let mut idx: Vec<usize> = (0..episodes.len()).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0xCA11_B4A7);
    rand::seq::SliceRandom::shuffle(idx.as_mut_slice(), &mut rng);
    let n = ((episodes.len() as f64) * fraction.clamp(0.0, 1.0)).round() as usize;
    let mut pick: Vec<usize> = idx.into_iter().take(n).collect();
    pick.sort();
    pick.into_iter().map(|i| episodes[i].clone()).collect()
}

/// Whose actions produce the calibration states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum States {
    /// The agent's own (greedy RSMP), as at test time; the teacher labels.
    Own,
    /// The teacher's (teacher-forced; optimistic).
    Teacher,
}

impl States {
    pub fn as_str(self) -> &'static str {
        match self {
            States::Own => "own",
            States::Teacher => "teacher",
        }
    }
}

/// Run RSMP on `episodes` with the `states` policy acting and the teacher (stopping within
/// `teacher_stop_m`) labelling; returns the records, ordered by episode and step. With
/// `mc_samples > 0` each record also holds that many MC-dropout passes' votes.
pub fn collect_records(
    planner: &Arc<clash_rsmp::Planner>,
    lib: &Arc<SceneLibrary>,
    episodes: &[Episode],
    teacher_stop_m: f64,
    states: States,
    mc_samples: usize,
    progress: &dyn Progress,
) -> Result<Vec<CalibrationRecord>, TrainError> {
    let mut records = rollouts(
        planner,
        lib,
        SensorConfig::default(),
        episodes,
        RsmpMode::Calibrate {
            teacher_forced: states == States::Teacher,
            mc_samples,
        },
        teacher_stop_m,
        clash_agent::hierarchical::HierarchicalConfig::default().max_decisions,
        "calibration",
        progress,
    )?
    .records;
    records.sort_by_key(|r| (r.episode_id, r.step));
    Ok(records)
}

/// Share of records whose RSMP argmax is the teacher's action.
pub fn top1_rate(records: &[CalibrationRecord]) -> f64 {
    let top1 = records
        .iter()
        .filter(|r| !r.probs.is_empty() && clash_ucm::argmax(&r.probs) == r.true_index)
        .count();
    top1 as f64 / records.len().max(1) as f64
}

/// How much farther from the goal (geodesic, metres) than the teacher's choice a choice may
/// lead and still count as near it: the teacher takes the closest of ~18 candidates, often
/// by centimetres, and the top-1 rate counts such near ties as misses.
pub const NEAR_TEACHER_M: f64 = 1.0;

/// Share of records whose RSMP argmax leads at most `margin_m` farther from the goal than the
/// teacher's action (the teacher's own action included). A candidate with no finite distance
/// is never near; a record without distances (older files) counts only the teacher's action.
pub fn near_top1_rate(records: &[CalibrationRecord], margin_m: f64) -> f64 {
    let near = records
        .iter()
        .filter(|r| {
            if r.probs.is_empty() {
                return false;
            }
            let best = clash_ucm::argmax(&r.probs);
            if best == r.true_index {
                return true;
            }
            let d = |i: usize| r.goal_distances_m.get(i).copied().flatten();
            matches!((d(best), d(r.true_index)), (Some(b), Some(t)) if b <= t + margin_m)
        })
        .count();
    near as f64 / records.len().max(1) as f64
}

/// The nonconformity scores `1 − p(true)` of the records, sorted.
pub fn scores(records: &[CalibrationRecord]) -> Vec<f64> {
    let mut scores: Vec<f64> = records
        .iter()
        .map(|r| 1.0 - r.probs.get(r.true_index).copied().unwrap_or(0.0))
        .map(|s| s.clamp(0.0, 1.0))
        .collect();
    scores.sort_by(f64::total_cmp);
    scores
}

/// τ for `epsilon` and how it does on held-out records.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Threshold {
    pub calibration: clash_ucm::Calibration,
    pub heldout_steps: usize,
    /// Share of held-out steps whose teacher action is in the set.
    pub heldout_coverage: f64,
    pub mean_set_size: f64,
    /// Share of held-out steps with a set of one (UCM acts without asking).
    pub singleton_rate: f64,
    /// The most the planner allows there: [`clash_ucm::singleton_ceiling`] on the held-out
    /// steps at `epsilon`.
    pub singleton_ceiling: f64,
    /// Share of held-out steps whose RSMP argmax is the teacher's action.
    pub heldout_top1_rate: f64,
    /// Share of held-out steps whose RSMP argmax leads at most [`NEAR_TEACHER_M`] farther from
    /// the goal than the teacher's ([`near_top1_rate`]).
    pub heldout_top1_within_1m_rate: f64,
}

/// Split conformal τ from `scores` at `epsilon`, checked on `held`.
pub fn threshold(
    scores: &[f64],
    epsilon: f64,
    held: &[CalibrationRecord],
) -> Result<Threshold, TrainError> {
    let cal = clash_ucm::calibrate(scores, epsilon)?;
    let (coverage, mean_size, n_held) = clash_ucm::evaluate(
        held.iter().map(|r| (r.probs.as_slice(), r.true_index)),
        cal.tau,
    );
    let singleton = held
        .iter()
        .filter(|r| clash_ucm::prediction_set(&r.probs, cal.tau).len() == 1)
        .count() as f64
        / held.len().max(1) as f64;
    Ok(Threshold {
        calibration: cal,
        heldout_steps: n_held,
        heldout_coverage: coverage,
        mean_set_size: mean_size,
        singleton_rate: singleton,
        singleton_ceiling: clash_ucm::singleton_ceiling(
            held.iter().map(|r| (r.probs.as_slice(), r.true_index)),
            epsilon,
        ),
        heldout_top1_rate: top1_rate(held),
        heldout_top1_within_1m_rate: near_top1_rate(held, NEAR_TEACHER_M),
    })
}

/// `clash calibrate --json FILE` (a checkpoint's `calibration.json`): τ at ε, how it was
/// calibrated and how it covers held-out states, and the calibration scores `--epsilon`
/// recomputes τ from. Fields are in the alphabetical order the file has always had.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFile {
    pub calibration_episodes: usize,
    pub calibration_fraction: f64,
    /// The checkpoint's held-out train scenes the calibration episodes come from.
    pub calibration_scenes: Vec<String>,
    pub calibration_split: String,
    pub checkpoint: String,
    pub epsilon: f64,
    pub heldout_coverage: f64,
    pub heldout_split: String,
    pub heldout_steps: usize,
    pub heldout_top1_rate: f64,
    /// [`Threshold::heldout_top1_within_1m_rate`]; absent (0) in files before it.
    #[serde(default)]
    pub heldout_top1_within_1m_rate: f64,
    pub mean_set_size: f64,
    pub n_calibration: usize,
    pub rank: usize,
    pub rsmp_top1_rate: f64,
    /// Nonconformity scores 1 − p(true) of the calibration steps.
    pub scores: Vec<f64>,
    pub singleton_ceiling: f64,
    pub singleton_rate: f64,
    /// Whose states were calibrated on ([`States`]).
    pub states: String,
    pub tau: f64,
    pub teacher_stop_distance: f64,
}

impl CalibrationFile {
    /// Only the calibration scores of a calibration file: all that `--epsilon` needs, and
    /// present in the files of every version (earlier ones lack some of the other fields).
    pub fn read_scores(path: &std::path::Path) -> Result<Vec<f64>, TrainError> {
        #[derive(Deserialize)]
        struct Scores {
            scores: Vec<f64>,
        }
        let text = std::fs::read_to_string(path).map_err(TrainError::io(path))?;
        let s: Scores = serde_json::from_str(&text).map_err(|source| TrainError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(s.scores)
    }

    /// Write it (pretty, one trailing newline), its folder created.
    pub fn write(&self, path: &std::path::Path) -> Result<(), TrainError> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(TrainError::io(parent))?;
        }
        let text = serde_json::to_string_pretty(self).map_err(|source| TrainError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        std::fs::write(path, text + "\n").map_err(TrainError::io(path))
    }
}

/// Which of a split's episodes calibrate a checkpoint ([`calibration_set`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationPick {
    /// Only the scenes the checkpoint was not trained on (its provenance's
    /// `calibration_scenes`); `false`: every scene (optimistic).
    pub heldout: bool,
    /// The seeded share of those episodes ([`calibration_episodes`]).
    pub fraction: f64,
    pub seed: u64,
    /// At most this many.
    pub limit: Option<usize>,
}

/// The calibration episodes of split `split_name` for the checkpoint `planner` in `dir`, as
/// `pick` says, and the held-out scene names used (empty when every scene is).
pub fn calibration_set(
    episodes: Vec<Episode>,
    split_name: &str,
    planner: &clash_rsmp::Planner,
    dir: &std::path::Path,
    pick: &CalibrationPick,
) -> Result<(Vec<Episode>, Vec<String>), TrainError> {
    let held_out: Vec<String> = if pick.heldout {
        let names = planner.config.provenance.calibration_scenes.clone();
        if names.is_empty() {
            return Err(TrainError::Setting(format!(
                "checkpoint {} lists no held-out calibration scenes (provenance.calibration_scenes); retrain it with `clash train rsmp --calibration-scenes N`, or pass --scenes all to calibrate on scenes it was trained on (optimistic)",
                dir.display()
            )));
        }
        names
    } else {
        Vec::new()
    };
    let pool = if held_out.is_empty() {
        episodes
    } else {
        let (_, calib) = crate::scenes::split_by_scenes(episodes, &held_out);
        if calib.is_empty() {
            return Err(TrainError::Setting(format!(
                "split {split_name} has no episodes in the checkpoint's {} held-out scenes",
                held_out.len()
            )));
        }
        calib
    };
    let mut episodes = calibration_episodes(&pool, pick.fraction, pick.seed);
    if let Some(n) = pick.limit {
        episodes.truncate(n);
    }
    Ok((episodes, held_out))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `--epsilon` reads the scores of a calibration file of this version and of earlier
    /// ones, which lack fields added since (`singleton_ceiling`, `heldout_top1_rate`, …);
    /// a file without scores is an error naming it.
    #[test]
    fn scores_read_from_files_of_every_version() {
        let dir = tempfile::tempdir().expect("tmp");
        let full = CalibrationFile {
            calibration_episodes: 3,
            calibration_fraction: 0.5,
            calibration_scenes: vec!["s".into()],
            calibration_split: "train".into(),
            checkpoint: "m".into(),
            epsilon: 0.1,
            heldout_coverage: 0.9,
            heldout_split: "val_unseen".into(),
            heldout_steps: 10,
            heldout_top1_rate: 0.5,
            heldout_top1_within_1m_rate: 0.6,
            mean_set_size: 2.0,
            n_calibration: 2,
            rank: 1,
            rsmp_top1_rate: 0.5,
            scores: vec![0.25, 0.5],
            singleton_ceiling: 0.3,
            singleton_rate: 0.2,
            states: "own".into(),
            tau: 0.5,
            teacher_stop_distance: 1.5,
        };
        let path = dir.path().join("sub/calibration.json");
        full.write(&path).expect("write");
        assert_eq!(
            CalibrationFile::read_scores(&path).expect("read"),
            vec![0.25, 0.5]
        );
        let old = dir.path().join("old.json");
        std::fs::write(&old, r#"{"epsilon": 0.1, "tau": 0.9, "scores": [0.1]}"#).expect("w");
        assert_eq!(CalibrationFile::read_scores(&old).expect("read"), vec![0.1]);
        std::fs::write(&old, r#"{"tau": 0.9}"#).expect("w");
        let e = CalibrationFile::read_scores(&old).expect_err("no scores");
        assert!(e.to_string().contains("old.json"), "{e}");
    }
}
