//! `clash study ucm --call-rates`: every trigger at equal cost. Each trigger's threshold is
//! chosen on *calibration* states, RSMP's own states on the checkpoint's held-out train
//! scenes (as `clash calibrate` collects them, with MC-dropout votes), so that it asks at
//! the target share of them; the evaluated episodes are never read for it.

use super::study::UcmArgs;
use super::study_plan::Planned;
use crate::dataset::ensure_builtin;
use crate::progress::Bars;
use anyhow::{bail, Context, Result};
use clash_agent::rsmp::CalibrationRecord;
use clash_agent::AgentKind;
use clash_data::Dataset;
use clash_ucm::operating::{self, OperatingPoint, State};
use clash_ucm::Strategy;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The triggers of the equal-cost rows (`--triggers`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Trigger {
    /// Conformal prediction (the paper's UCM): τ.
    Conformal,
    /// The normalised entropy of RSMP's distribution: its threshold.
    Entropy,
    /// MC-dropout agreement: its threshold (and a tie-break on RSMP's top probability).
    McDropout,
    /// Ask at random with a fixed probability: the baseline that ignores uncertainty.
    RandomAsk,
}

impl Trigger {
    pub fn as_str(self) -> &'static str {
        match self {
            Trigger::Conformal => "conformal",
            Trigger::Entropy => "entropy",
            Trigger::McDropout => "mc-dropout",
            Trigger::RandomAsk => "random-ask",
        }
    }
}

/// What the calibration states were collected with (`OUT/calibration-states.json`): a rerun
/// with the same settings reads them again instead of collecting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct StatesManifest {
    data: String,
    split: String,
    checkpoint: String,
    fraction: f64,
    seed: u64,
    limit: Option<usize>,
    mc_samples: usize,
    episodes: Vec<u64>,
}

/// The calibration states: `--calibration-states FILE` (records of `clash calibrate
/// --mc-samples N`), else collected once into `OUT/calibration-states.jsonl`.
pub(crate) fn calibration_states(
    a: &UcmArgs,
    checkpoint: &Path,
) -> Result<(Vec<CalibrationRecord>, PathBuf)> {
    if let Some(file) = &a.calibration_states {
        return Ok((read_states(file)?, file.clone()));
    }
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    if a.calibration_split == a.split {
        bail!(
            "--calibration-split {} is the evaluated split: the thresholds would be chosen on the evaluated episodes; calibrate on another split (the default, train, holds the checkpoint's held-out scenes)",
            a.split
        );
    }
    let ds = Dataset::new(&data);
    let planner = clash_agent::load_planner(checkpoint)?;
    let pick = clash_train::calibrate::CalibrationPick {
        heldout: true,
        fraction: a.calibration_fraction,
        seed: a.seed,
        limit: a.calibration_limit,
    };
    let (episodes, _) = clash_train::calibrate::calibration_set(
        ds.split(&a.calibration_split)?.episodes,
        &a.calibration_split,
        &planner,
        checkpoint,
        &pick,
    )?;
    let manifest = StatesManifest {
        data: data.display().to_string(),
        split: a.calibration_split.clone(),
        checkpoint: std::fs::canonicalize(checkpoint)
            .unwrap_or_else(|_| checkpoint.to_path_buf())
            .display()
            .to_string(),
        fraction: a.calibration_fraction,
        seed: a.seed,
        limit: a.calibration_limit,
        mc_samples: a.mc_samples,
        episodes: episodes.iter().map(|e| e.episode_id).collect(),
    };
    let path = a.out.join("calibration-states.jsonl");
    let meta = a.out.join("calibration-states.json");
    let stored: Option<StatesManifest> = std::fs::read_to_string(&meta)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    if stored.as_ref() == Some(&manifest) && path.is_file() {
        return Ok((read_states(&path)?, path));
    }
    eprintln!(
        "collecting calibration states: RSMP on {} episodes of {} (the checkpoint's held-out scenes), {} MC-dropout passes each",
        episodes.len(),
        a.calibration_split,
        a.mc_samples
    );
    let lib = Arc::new(clash_world::SceneLibrary::new(
        data.join("scenes"),
        Default::default(),
    ));
    let records = clash_train::calibrate::collect_records(
        &planner,
        &lib,
        &episodes,
        clash_agent::rsmp::TEACHER_STOP_M,
        clash_train::calibrate::States::Own,
        a.mc_samples,
        &Bars::default(),
    )?;
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(&path).with_context(|| format!("writing {}", path.display()))?,
    );
    for r in &records {
        writeln!(f, "{}", serde_json::to_string(r)?)?;
    }
    f.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    std::fs::write(&meta, serde_json::to_string_pretty(&manifest)?)
        .with_context(|| format!("writing {}", meta.display()))?;
    Ok((records, path))
}

fn read_states(path: &Path) -> Result<Vec<CalibrationRecord>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        out.push(
            serde_json::from_str(line)
                .with_context(|| format!("{}: line {}", path.display(), i + 1))?,
        );
    }
    if out.is_empty() {
        bail!("{} holds no calibration states", path.display());
    }
    Ok(out)
}

/// The operating point of `trigger` at `target` on `records`.
pub(crate) fn operating_point(
    trigger: Trigger,
    records: &[CalibrationRecord],
    target: f64,
) -> Result<OperatingPoint> {
    let states: Vec<State> = records
        .iter()
        .map(|r| State {
            probs: &r.probs,
            mc_votes: &r.mc_votes,
        })
        .collect();
    Ok(match trigger {
        Trigger::Conformal => operating::conformal_for_rate(&states, target),
        Trigger::Entropy => {
            operating::entropy_for_rate(&states, clash_ucm::ENTROPY_MASS, target)
        }
        Trigger::McDropout => operating::mc_dropout_for_rate(&states, target).ok_or_else(|| {
            anyhow::anyhow!(
                "the calibration states carry no MC-dropout votes: give --mc-samples ≥ 1 (or states from `clash calibrate --mc-samples N`)"
            )
        })?,
        Trigger::RandomAsk => {
            // Not a function of the state: its rate on the calibration steps is the draw's.
            // The policy draws by (episode, decision number from 1); the records are in
            // episode and step order.
            let strategy = Strategy::RandomAsk { rate: target };
            let mut asked = 0;
            let mut decision = 0u64;
            for (i, r) in records.iter().enumerate() {
                let same = i > 0 && records[i - 1].episode_id == r.episode_id;
                decision = if same { decision + 1 } else { 1 };
                asked += usize::from(clash_ucm::random_ask(target, r.episode_id, decision));
            }
            OperatingPoint {
                strategy,
                target,
                calibration_call_rate: asked as f64 / records.len().max(1) as f64,
                states: records.len(),
            }
        }
    })
}

/// One row per trigger and target call rate.
pub(crate) fn plan_rates(a: &UcmArgs, records: &[CalibrationRecord]) -> Result<Vec<Planned>> {
    let mut out = Vec::new();
    for &target in &a.call_rates {
        for &trigger in &a.triggers {
            let op = operating_point(trigger, records, target)?;
            let what = match &op.strategy {
                Strategy::Conformal { tau } => format!("τ = {tau:.4}"),
                Strategy::Entropy { threshold, .. } => format!("entropy > {threshold:.4}"),
                Strategy::McDropout {
                    agreement,
                    tie_top_p,
                    ..
                } => match tie_top_p {
                    Some(b) => format!("agreement < {agreement:.3}, or = and top p < {b:.3}"),
                    None => format!("agreement < {agreement:.3}"),
                },
                Strategy::RandomAsk { rate } => format!("p = {rate}"),
                s => s.label(),
            };
            out.push(Planned {
                method: format!(
                    "{} at {:.0} % calls ({what})",
                    trigger.as_str(),
                    100.0 * target
                ),
                slug: format!("rate{target}-{}", trigger.as_str()),
                agent: AgentKind::Clash,
                tau: match op.strategy {
                    Strategy::Conformal { tau } => Some(tau),
                    _ => None,
                },
                strategy: op.strategy,
                epsilon: None,
                trigger: Some(trigger.as_str().to_string()),
                target_call_rate: Some(target),
                calibration_call_rate: Some(op.calibration_call_rate),
            });
        }
    }
    Ok(out)
}
