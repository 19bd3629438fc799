//! A run folder read for the report: its typed records, and what the pages derive from them.

use anyhow::{bail, Context, Result};
use clash_agent::ucm::TraceStep;
use clash_eval::runner::{EpisodeRecord, TrajectoryPoint};
use clash_eval::{MeasureId, RunManifest, Summary};
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// An episode of episodes.jsonl ([`EpisodeRecord`], read by the runner's own reader) as the
/// report shows it: the measures it tabulates (NaN where the record has none).
#[derive(Debug, Clone)]
pub struct EpisodeLine {
    pub episode_id: u64,
    pub scene_id: String,
    pub sr: f64,
    pub spl: f64,
    pub ne: f64,
    pub osr: f64,
    pub ndtw: f64,
    pub tl: f64,
    pub steps: f64,
    pub collisions: f64,
    pub trajectory: Vec<TrajectoryPoint>,
}

impl From<EpisodeRecord> for EpisodeLine {
    fn from(r: EpisodeRecord) -> Self {
        let m = |id| r.measure(id).unwrap_or(f64::NAN);
        Self {
            episode_id: r.episode_id,
            sr: m(MeasureId::Sr),
            spl: m(MeasureId::Spl),
            ne: m(MeasureId::Ne),
            osr: m(MeasureId::Osr),
            ndtw: m(MeasureId::Ndtw),
            tl: m(MeasureId::Tl),
            steps: m(MeasureId::Steps),
            collisions: m(MeasureId::Collisions),
            scene_id: r.scene_id,
            trajectory: r.trajectory,
        }
    }
}

/// The trajectory index of each decision (the first point at or after the previous
/// decision's within 1 cm of its recorded pose), `None` where the trace has no pose.
pub fn decision_indices(e: &EpisodeLine, steps: &[TraceStep]) -> Vec<Option<usize>> {
    let n = e.trajectory.len();
    let mut from = 0;
    steps
        .iter()
        .map(|d| {
            let p = d.pose?;
            let k = (from..n).find(|&k| {
                let q = e.trajectory[k].position;
                (q[0] - p[0]).hypot(q[2] - p[1]) < 0.01
            })?;
            from = k;
            Some(k)
        })
        .collect()
}

/// The low-level actions between trajectory points `from` and `to`, read off the
/// trajectory: a turn changes the heading (left = counter-clockwise), FORWARD the position
/// (a FORWARD that moved nothing was blocked), STOP is flagged.
pub fn actions_between(t: &[TrajectoryPoint], from: usize, to: usize) -> Vec<&'static str> {
    let to = to.min(t.len().saturating_sub(1));
    (from..to)
        .map(|k| {
            let (a, b) = (&t[k], &t[k + 1]);
            let turn = clash_core::wrap_angle_rad(b.heading - a.heading);
            let moved = (b.position[0] - a.position[0]).hypot(b.position[2] - a.position[2]);
            if b.stop {
                "STOP"
            } else if turn > 1e-6 {
                "LEFT"
            } else if turn < -1e-6 {
                "RIGHT"
            } else if moved > 1e-6 {
                "FORWARD"
            } else {
                "FORWARD (blocked)"
            }
        })
        .collect()
}

/// Everything the site is made from.
pub struct RunData {
    /// The run directory (the decisions' visual prompts are read from under it).
    pub dir: PathBuf,
    /// run.json; `None` for a run folder written before it was kept.
    pub run: Option<RunManifest>,
    pub summary: Summary,
    pub episodes: Vec<EpisodeLine>,
    /// Decision steps per episode, when the run has a trace.
    pub trace: Option<BTreeMap<u64, Vec<TraceStep>>>,
    /// What the run does not have, in words (shown on the pages).
    pub lacks: Vec<String>,
}

impl RunData {
    /// The dataset folder run.json names (for maps and instructions).
    pub fn data_dir(&self) -> Option<PathBuf> {
        self.run.as_ref().map(|r| PathBuf::from(&r.data))
    }

    /// τ of a conformal run.
    pub fn conformal_tau(&self) -> Option<f64> {
        self.run.as_ref()?.options.conformal_tau()
    }
}

/// The row of the episode table.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRow {
    pub id: u64,
    pub sr: f64,
    pub spl: f64,
    pub ne: f64,
    pub ndtw: f64,
    pub steps: f64,
    pub collisions: f64,
    /// Decisions where the large model was asked; `None` without a trace.
    pub llm_calls: Option<usize>,
    pub decisions: Option<usize>,
}

/// A JSON file of the project's own, as its record type; an error names the file and what
/// it was expected to hold.
pub(crate) fn read_json<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not {what}", path.display()))
}

/// Read a run directory. summary.json and episodes.jsonl are required; run.json and
/// trace.jsonl are optional (their absence is listed in `lacks`).
pub fn load_run(dir: &Path) -> Result<RunData> {
    if !dir.is_dir() {
        bail!("{} is not a run directory", dir.display());
    }
    let mut lacks = Vec::new();
    let path = dir.join("episodes.jsonl");
    if !path.is_file() {
        bail!("{} not found: not a finished run", path.display());
    }
    let run = match dir.join("run.json") {
        p if p.is_file() => Some(read_json(&p, "a run manifest (run.json)")?),
        _ => {
            lacks.push("run.json (agent and options unknown)".to_string());
            None
        }
    };
    let summary = read_json(&dir.join("summary.json"), "a run summary (summary.json)")?;
    let read = clash_eval::read_run_records(&path)?;
    if !read.duplicates.is_empty() {
        bail!(
            "{} has {} episodes more than once (ids {}): resume the run with its command first (it keeps one line of each and rewrites summary.json)",
            path.display(),
            read.duplicates.len(),
            clash_eval::runner::id_list(&read.duplicates)
        );
    }
    let mut episodes: Vec<EpisodeLine> = read.records.into_iter().map(EpisodeLine::from).collect();
    episodes.sort_by_key(|e| e.episode_id);
    let path = dir.join("trace.jsonl");
    let trace = if path.is_file() {
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let mut by: BTreeMap<u64, Vec<TraceStep>> = BTreeMap::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let s: TraceStep = serde_json::from_str(line).with_context(|| {
                format!("{} line {}: not a decision record", path.display(), i + 1)
            })?;
            by.entry(s.episode_id).or_default().push(s);
        }
        for steps in by.values_mut() {
            steps.sort_by_key(|s| s.step);
        }
        Some(by)
    } else {
        lacks.push(format!(
            "trace.jsonl: the {} agent records no decision trace (only `--agent clash` does), so there are no per-decision probabilities",
            run.as_ref().map_or("run's", |r: &RunManifest| r.agent.as_str())
        ));
        None
    };
    Ok(RunData {
        dir: dir.to_path_buf(),
        run,
        summary,
        episodes,
        trace,
        lacks,
    })
}

/// The episode table's rows (episode order).
pub fn episode_rows(data: &RunData) -> Vec<EpisodeRow> {
    data.episodes
        .iter()
        .map(|e| {
            let steps = data.trace.as_ref().map(|t| t.get(&e.episode_id));
            EpisodeRow {
                id: e.episode_id,
                sr: e.sr,
                spl: e.spl,
                ne: e.ne,
                ndtw: e.ndtw,
                steps: e.steps,
                collisions: e.collisions,
                llm_calls: steps.map(|s| s.map_or(0, |s| s.iter().filter(|d| d.asked).count())),
                decisions: steps.map(|s| s.map_or(0, |s| s.len())),
            }
        })
        .collect()
}
