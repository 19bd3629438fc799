//! The episode runner: parallel over episodes, one JSON line per finished episode, resumable
//! after a crash, shardable, mergeable.
//!
//! Determinism: each episode gets its own seed from (run seed, episode id) and its own
//! environment state, and the summary is computed from records sorted by id, so results do
//! not depend on the number of threads or the order episodes finish in.

use crate::error::{io, EvalError};
use crate::manifest::differences;
pub use crate::manifest::{manifest_differences, RunManifest, RunOptions};
use crate::measures::{registry, MeasureId, MeasureInput};
use crate::recorder::Recorder;
use crate::report::Summary;
use crate::run_dir::RunDir;
use clash_core::{Agent, AgentError};
use clash_core::{CoreError, Counters, Environment, Episode, GroundTruthPath};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

/// One point of a leaderboard trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPoint {
    pub position: [f64; 3],
    pub heading: f64,
    pub stop: bool,
}

/// One finished episode, as a line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub episode_id: u64,
    pub trajectory_id: u64,
    pub scene_id: String,
    /// Every registered measure by name (`tl`, `ne`, `osr`, `sr`, `spl`, `ndtw`, `sdtw`,
    /// `steps`, `collisions`, …); null when the episode lacks what it needs.
    #[serde(flatten)]
    pub measures: BTreeMap<String, Option<f64>>,
    /// Geodesic start-to-goal distance used for SPL.
    pub d0: Option<f64>,
    pub stopped: bool,
    /// Positions where the agent moved (VLN-CE's leaderboard form); the last has `stop: true`.
    pub trajectory: Vec<TrajectoryPoint>,
    /// Wall time of the episode (not part of the summary: it varies between runs).
    pub wall_time_s: f64,
    /// The agent's counters of the episode (decisions, large-model calls, fallbacks, …).
    #[serde(default, skip_serializing_if = "Counters::is_empty")]
    pub agent_stats: Counters,
}

/// `timing.json`: the run's wall time per episode and per low-level step (not in the
/// summary: it varies between runs and machines).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub episodes: usize,
    pub mean_episode_s: f64,
    pub mean_step_ms: f64,
}

impl EpisodeRecord {
    /// One of the registered measures; `None` when the episode lacks what it needs.
    pub fn measure(&self, id: MeasureId) -> Option<f64> {
        self.measures.get(id.name()).copied().flatten()
    }
}

/// VLN-CE's limit of low-level actions per episode (`clash eval --max-steps`' default); an
/// episode that reaches it without STOP fails.
pub const VLNCE_MAX_STEPS: usize = 500;

/// Inputs of an evaluation.
pub struct EvalSpec<'a> {
    pub manifest: RunManifest,
    /// The run folder, locked by the caller (who may repair its side files first).
    pub run: &'a RunDir,
    /// The episodes already in it: [`RunDir::resume`]'s `done`, which the caller ran (its
    /// repairs are needed before the side files are trimmed to match).
    pub done: &'a BTreeSet<u64>,
    pub episodes: &'a [Episode],
    pub gt: Option<&'a BTreeMap<String, GroundTruthPath>>,
    /// Called with an episode's id after it ran and before its record is written, one call
    /// at a time: what it writes (the clash agent's trace lines) is on disk before the
    /// episode counts as done, so a killed run loses none of it. An error fails the episode
    /// (not written; a rerun retries it).
    pub before_record: Option<&'a (dyn Fn(u64) -> Result<(), String> + Sync)>,
}

/// The slice `i` of `n` near-equal contiguous slices.
pub fn shard<T>(items: &[T], i: usize, n: usize) -> &[T] {
    let len = items.len();
    let lo = len * i / n;
    let hi = len * (i + 1) / n;
    &items[lo..hi]
}

/// Parse `i/n`.
pub fn parse_shard(s: &str) -> Result<(usize, usize), EvalError> {
    let bad = || EvalError::BadShard(s.to_string());
    let (a, b) = s.split_once('/').ok_or_else(bad)?;
    let i: usize = a.trim().parse().map_err(|_| bad())?;
    let n: usize = b.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// Parse `--shard`: `i/n`, or `auto`, the shard of a Slurm array task (read through `var`,
/// `std::env::var` in the binary).
pub fn parse_shard_arg(
    s: &str,
    var: &dyn Fn(&str) -> Option<String>,
) -> Result<(usize, usize), EvalError> {
    if s.trim() == "auto" {
        slurm_array_shard(var)
    } else {
        parse_shard(s)
    }
}

/// The shard of this Slurm array task: index `(SLURM_ARRAY_TASK_ID − MIN) / STEP` of
/// `SLURM_ARRAY_TASK_COUNT` (or `(MAX − MIN) / STEP + 1`). The array must be a range
/// (`--array=0-7`, `1-8`, `0-14:2`; a `%` limit is fine): a list such as `1,4,9` has no
/// shard order and is refused.
pub fn slurm_array_shard(
    var: &dyn Fn(&str) -> Option<String>,
) -> Result<(usize, usize), EvalError> {
    let num = |name: &str| -> Result<Option<usize>, EvalError> {
        match var(name) {
            None => Ok(None),
            Some(v) => v
                .trim()
                .parse()
                .map(Some)
                .map_err(|_| EvalError::Slurm(format!("{name}={v} is not a whole number"))),
        }
    };
    let Some(id) = num("SLURM_ARRAY_TASK_ID")? else {
        return Err(EvalError::Slurm(
            "--shard auto takes the shard from Slurm's SLURM_ARRAY_TASK_ID, which is not set here: run it as a task of an `sbatch --array` job (scripts/slurm/eval-array.sbatch), or give --shard i/n".into(),
        ));
    };
    let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
    let step = num("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1).max(1);
    let max = num("SLURM_ARRAY_TASK_MAX")?;
    let count = num("SLURM_ARRAY_TASK_COUNT")?;
    let span = max.map(|m| m.saturating_sub(min) / step + 1);
    let n = match (count, span) {
        (Some(c), Some(s)) if c != s => {
            return Err(EvalError::Slurm(format!(
                "the array's {c} tasks are not the range {min}-{}:{step}: --shard auto needs --array=A-B (optionally :STEP)",
                max.unwrap_or(min)
            )))
        }
        (Some(c), _) => c,
        (None, Some(s)) => s,
        (None, None) => {
            return Err(EvalError::Slurm(
                "SLURM_ARRAY_TASK_ID is set but neither SLURM_ARRAY_TASK_COUNT nor SLURM_ARRAY_TASK_MAX: cannot tell how many shards".into(),
            ))
        }
    };
    if id < min || (id - min) % step != 0 || (id - min) / step >= n {
        return Err(EvalError::Slurm(format!(
            "SLURM_ARRAY_TASK_ID={id} is not in the array {min}-{}:{step}",
            min + (n - 1) * step
        )));
    }
    Ok(((id - min) / step, n))
}

pub fn seed_for(seed: u64, episode_id: u64) -> u64 {
    let mut h = seed ^ episode_id.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h ^= h >> 30;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^ (h >> 31)
}

/// Run one episode and measure it.
pub fn run_episode(
    env: &mut dyn Environment,
    agent: &mut dyn Agent,
    episode: &Episode,
    gt: Option<&GroundTruthPath>,
    manifest: &RunManifest,
) -> Result<EpisodeRecord, AgentError> {
    let t0 = Instant::now();
    let mut rec = Recorder::start(env, episode, manifest.max_steps)?;
    agent.run_episode(
        &mut rec,
        episode,
        seed_for(manifest.seed, episode.episode_id),
    )?;
    let trace = rec.finish();
    Ok(record_from_trace(
        episode,
        gt,
        manifest.success_distance,
        &trace,
        t0.elapsed().as_secs_f64(),
        agent.stats(),
    ))
}

/// Measure a finished episode's trace into its record: every registered measure, d0 (the
/// episode's geodesic start distance, else the trace's first distance) and the trajectory.
/// The runner uses it, and so does anything that records episodes outside it (the ROS
/// robot-sim, which moves the agent for a remote planner).
pub fn record_from_trace(
    episode: &Episode,
    gt: Option<&GroundTruthPath>,
    success_distance: f64,
    trace: &crate::measures::EpisodeTrace,
    wall_time_s: f64,
    agent_stats: Counters,
) -> EpisodeRecord {
    let d0 = episode
        .info
        .as_ref()
        .map(|i| i.geodesic_distance)
        .or_else(|| trace.distances.first().copied());
    let input = MeasureInput {
        trace,
        gt_locations: gt.map(|g| g.locations.as_slice()),
        d0,
        success_distance,
    };
    let measures = registry()
        .iter()
        .map(|m| (m.name().to_string(), m.compute(&input)))
        .collect();
    let n = trace.positions.len();
    let trajectory = trace
        .positions
        .iter()
        .zip(&trace.headings)
        .enumerate()
        .map(|(k, (p, h))| TrajectoryPoint {
            position: *p,
            heading: *h,
            stop: k + 1 == n,
        })
        .collect();
    EpisodeRecord {
        episode_id: episode.episode_id,
        trajectory_id: episode.trajectory_id,
        scene_id: episode.scene_id.clone(),
        measures,
        d0,
        stopped: trace.stopped,
        trajectory,
        wall_time_s,
        agent_stats,
    }
}

/// Outcome of [`run_eval`].
pub struct EvalOutcome {
    pub summary: Summary,
    /// Episodes run now (the rest were already in the run directory).
    pub ran: usize,
    /// Episodes that failed, with their errors (not written; a rerun retries them).
    pub failed: Vec<(u64, String)>,
    pub wall_time_s: f64,
}

/// Run (or resume) an evaluation into the run folder `spec.run`: `run.json`, `episodes.jsonl`,
/// `summary.json`, `predictions.json`, `timing.json`.
pub fn run_eval(
    spec: &EvalSpec,
    make_env: &(dyn Fn() -> Result<Box<dyn Environment>, CoreError> + Sync),
    make_agent: &(dyn Fn() -> Result<Box<dyn Agent>, AgentError> + Sync),
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<EvalOutcome, EvalError> {
    let t0 = Instant::now();
    let dir = spec.run.path();
    spec.run.check_manifest(&spec.manifest)?;
    let jsonl = spec.run.episodes_path();
    let done = spec.done;
    let todo: Vec<&Episode> = spec
        .episodes
        .iter()
        .filter(|e| !done.contains(&e.episode_id))
        .collect();
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&jsonl)
        .map_err(io(&jsonl))?;
    let sink = Sink {
        jsonl: jsonl.clone(),
        writer: Mutex::new(file),
        failed: Mutex::new(Vec::new()),
        write_err: Mutex::new(None),
        before_record: spec.before_record,
    };
    let finished = std::sync::atomic::AtomicUsize::new(done.len());
    let total = spec.episodes.len();
    progress(done.len(), total);
    todo.par_iter().for_each_init(
        || (make_env(), make_agent()),
        |(env, agent), ep| {
            let result = match (env, agent) {
                (Ok(env), Ok(agent)) => {
                    let gt = spec.gt.and_then(|g| g.get(&ep.episode_id.to_string()));
                    run_episode(env.as_mut(), agent.as_mut(), ep, gt, &spec.manifest)
                        .map_err(|e| e.to_string())
                }
                (Err(e), _) => Err(format!("cannot create environment: {e}")),
                (_, Err(e)) => Err(format!("cannot create agent: {e}")),
            };
            match result {
                Ok(rec) => sink.write(ep.episode_id, &rec),
                Err(e) => lock(&sink.failed).push((ep.episode_id, e)),
            }
            progress(
                finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                total,
            );
        },
    );
    // A worker that panicked poisons the locks; what the others recorded still counts.
    if let Some(e) = sink
        .write_err
        .into_inner()
        .unwrap_or_else(|p| p.into_inner())
    {
        return Err(e);
    }
    let mut failed = sink.failed.into_inner().unwrap_or_else(|p| p.into_inner());
    failed.sort();
    let records = crate::run_dir::read_run_records(&jsonl)?.records;
    let summary = write_outputs(
        dir,
        &spec.manifest,
        &records,
        spec.episodes.len(),
        failed.len(),
    )?;
    Ok(EvalOutcome {
        summary,
        ran: todo.len() - failed.len(),
        failed,
        wall_time_s: t0.elapsed().as_secs_f64(),
    })
}

/// Lock `m`, taking its data over from a worker that panicked: what the others recorded
/// (records written, failures, the first write error) must still count.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Where the workers put finished episodes: their records' lines, the failures, the first
/// error writing them.
struct Sink<'a> {
    jsonl: PathBuf,
    writer: Mutex<std::fs::File>,
    failed: Mutex<Vec<(u64, String)>>,
    write_err: Mutex<Option<EvalError>>,
    before_record: Option<&'a (dyn Fn(u64) -> Result<(), String> + Sync)>,
}

impl Sink<'_> {
    /// The hook's output first, then one write + flush per episode: a crash loses at most
    /// the line being written. A failing hook fails the episode (a rerun retries it).
    fn write(&self, episode_id: u64, rec: &EpisodeRecord) {
        let mut line = match crate::error::to_json(&self.jsonl, rec, false) {
            Ok(l) => l,
            Err(e) => {
                lock(&self.write_err).get_or_insert(e);
                return;
            }
        };
        line.push('\n');
        let mut f = lock(&self.writer);
        if let Some(e) = self.before_record.and_then(|h| h(episode_id).err()) {
            lock(&self.failed).push((episode_id, e));
        } else if let Err(e) = f.write_all(line.as_bytes()).and_then(|_| f.flush()) {
            lock(&self.write_err).get_or_insert(EvalError::Io {
                path: self.jsonl.clone(),
                source: e,
            });
        }
    }
}

/// Write `summary.json`, `predictions.json` and `timing.json` from the records.
pub fn write_outputs(
    dir: &Path,
    manifest: &RunManifest,
    records: &[EpisodeRecord],
    planned: usize,
    failed: usize,
) -> Result<Summary, EvalError> {
    let mut ids = BTreeSet::new();
    if let Some(r) = records.iter().find(|r| !ids.insert(r.episode_id)) {
        return Err(EvalError::Duplicate {
            what: dir.display().to_string(),
            episode_id: r.episode_id,
        });
    }
    let summary = Summary::from_records(
        &manifest.split,
        &manifest.agent_label(),
        manifest.success_distance,
        records,
    )
    .with_plan(planned, failed);
    let p = dir.join("summary.json");
    std::fs::write(&p, crate::error::to_json(&p, &summary, true)?).map_err(io(&p))?;
    let mut preds: BTreeMap<u64, &Vec<TrajectoryPoint>> = BTreeMap::new();
    for r in records {
        preds.insert(r.episode_id, &r.trajectory);
    }
    let preds: BTreeMap<String, &Vec<TrajectoryPoint>> =
        preds.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    let p = dir.join("predictions.json");
    std::fs::write(&p, crate::error::to_json(&p, &preds, false)?).map_err(io(&p))?;
    let steps: f64 = records
        .iter()
        .filter_map(|r| r.measure(MeasureId::Steps))
        .sum();
    let time: f64 = records.iter().map(|r| r.wall_time_s).sum();
    let n = records.len().max(1) as f64;
    let timing = Timing {
        episodes: records.len(),
        mean_episode_s: time / n,
        mean_step_ms: if steps > 0.0 {
            1000.0 * time / steps
        } else {
            0.0
        },
    };
    let p = dir.join("timing.json");
    std::fs::write(&p, crate::error::to_json(&p, &timing, true)?).map_err(io(&p))?;
    Ok(summary)
}

/// Join the shards of one run into `out`. The inputs must be shards `0/n … (n−1)/n` of the same
/// settings, each exactly once and each complete: `expected_ids` gives the episode ids a
/// shard's manifest asks for (the caller reads them from the dataset), and a shard that lacks
/// any of them, has others, or ends in a line cut by a crash is refused with what is missing.
/// `out` may not be one of the inputs.
pub fn merge_runs(
    inputs: &[PathBuf],
    out: &Path,
    expected_ids: &dyn Fn(&RunManifest) -> Result<Vec<u64>, EvalError>,
) -> Result<Summary, EvalError> {
    let canon = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
    if inputs.iter().any(|d| canon(d) == canon(out)) {
        return Err(EvalError::Merge(format!(
            "--out {} is one of the inputs: its run.json and episodes would be overwritten; give a new folder",
            out.display()
        )));
    }
    let mut manifest: Option<RunManifest> = None;
    let mut by_id: BTreeMap<u64, EpisodeRecord> = BTreeMap::new();
    let mut shards: BTreeMap<usize, PathBuf> = BTreeMap::new();
    let mut n_shards: Option<usize> = None;
    let mut planned = 0;
    for dir in inputs {
        let m = crate::run_dir::read_manifest(&dir.join(RunDir::MANIFEST))?;
        if let Some(prev) = &manifest {
            same_settings(prev, &m, (&inputs[0], dir))?;
        }
        let (i, n) = m.shard.unwrap_or((0, 1));
        match n_shards {
            Some(k) if k != n => {
                return Err(EvalError::Merge(format!(
                    "{} is shard {i}/{n}, the others are of {k}",
                    dir.display()
                )))
            }
            _ => n_shards = Some(n),
        }
        if let Some(first) = shards.insert(i, dir.clone()) {
            return Err(EvalError::Merge(format!(
                "shard {i}/{n} given twice ({} and {})",
                first.display(),
                dir.display()
            )));
        }
        let want: BTreeSet<u64> = expected_ids(&m)?.into_iter().collect();
        planned += want.len();
        for r in shard_records(dir, (i, n), &want)? {
            if by_id.contains_key(&r.episode_id) {
                return Err(EvalError::Merge(format!(
                    "episode {} is in two shards",
                    r.episode_id
                )));
            }
            by_id.insert(r.episode_id, r);
        }
        manifest.get_or_insert(m);
    }
    let mut manifest = manifest.ok_or_else(|| EvalError::Merge("no input runs".into()))?;
    let n = n_shards.unwrap_or(1);
    let absent: Vec<String> = (0..n)
        .filter(|i| !shards.contains_key(i))
        .map(|i| format!("{i}/{n}"))
        .collect();
    if !absent.is_empty() {
        return Err(EvalError::Merge(format!(
            "shards {} are missing: a merge needs every shard of {n}",
            absent.join(", ")
        )));
    }
    manifest.shard = None;
    let _writer = RunDir::lock(out)?;
    let mp = out.join("run.json");
    std::fs::write(&mp, crate::error::to_json(&mp, &manifest, true)?).map_err(io(&mp))?;
    let records: Vec<EpisodeRecord> = by_id.into_values().collect();
    let jp = out.join("episodes.jsonl");
    let mut text = String::new();
    for r in &records {
        text.push_str(&crate::error::to_json(&jp, r, false)?);
        text.push('\n');
    }
    std::fs::write(&jp, text).map_err(io(&jp))?;
    write_outputs(out, &manifest, &records, planned, 0)
}

/// Two shards' manifests agree on everything but the shard; else the error names each
/// setting that differs.
fn same_settings(
    first: &RunManifest,
    m: &RunManifest,
    (first_dir, dir): (&Path, &Path),
) -> Result<(), EvalError> {
    let mut a = first.clone();
    let mut b = m.clone();
    a.shard = None;
    b.shard = None;
    let at_first = format!("in {}", first_dir.display());
    let at_this = format!("in {}", dir.display());
    let diff = differences(&a, &b, (&at_first, &at_this));
    if diff.is_empty() {
        return Ok(());
    }
    Err(EvalError::Merge(format!(
        "{} was run with other settings than {}: {}",
        dir.display(),
        first_dir.display(),
        diff.join("; ")
    )))
}

/// Shard `(i, n)`'s records from `dir`: whole (no cut last line), each episode once, exactly
/// the episodes `want`.
fn shard_records(
    dir: &Path,
    (i, n): (usize, usize),
    want: &BTreeSet<u64>,
) -> Result<Vec<EpisodeRecord>, EvalError> {
    let jsonl = dir.join("episodes.jsonl");
    let bytes = std::fs::read(&jsonl).map_err(io(&jsonl))?;
    if bytes.last().is_some_and(|b| *b != b'\n') {
        return Err(EvalError::Merge(format!(
            "{} ends in a line cut by a crash: resume shard {i}/{n} with its command first",
            jsonl.display()
        )));
    }
    let read = crate::run_dir::read_run_records(&jsonl)?;
    if let Some(id) = read.duplicates.first() {
        return Err(EvalError::Merge(format!(
            "shard {i}/{n} ({}) has episode {id} more than once ({} such episodes): resume it with its command first, which keeps one line of each",
            dir.display(),
            read.duplicates.len()
        )));
    }
    let records = read.records;
    let have: BTreeSet<u64> = records.iter().map(|r| r.episode_id).collect();
    let lacking: Vec<u64> = want.difference(&have).copied().collect();
    if !lacking.is_empty() {
        return Err(EvalError::Merge(format!(
            "shard {i}/{n} ({}) has {} of its {} episodes; missing {}: resume it with its command first",
            dir.display(),
            have.intersection(want).count(),
            want.len(),
            id_list(&lacking)
        )));
    }
    let extra: Vec<u64> = have.difference(want).copied().collect();
    if !extra.is_empty() {
        return Err(EvalError::Merge(format!(
            "shard {i}/{n} ({}) has episodes that are not in it: {}",
            dir.display(),
            id_list(&extra)
        )));
    }
    Ok(records)
}

/// `3, 5, 8, … (12 in all)`.
pub fn id_list(ids: &[u64]) -> String {
    let head: Vec<String> = ids.iter().take(8).map(u64::to_string).collect();
    if ids.len() > 8 {
        format!("{}, … ({} in all)", head.join(", "), ids.len())
    } else {
        head.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            vars.iter()
                .find(|(name, _)| *name == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn shard_auto_reads_the_array_task_and_its_range() {
        let task = |id: &str, min: &str, max: &str, count: &str| {
            let vars = [
                ("SLURM_ARRAY_TASK_ID", id),
                ("SLURM_ARRAY_TASK_MIN", min),
                ("SLURM_ARRAY_TASK_MAX", max),
                ("SLURM_ARRAY_TASK_COUNT", count),
            ];
            // A temporary borrowing `vars` would outlive it at the block's end.
            let shard = parse_shard_arg("auto", &env(&vars));
            shard
        };
        assert_eq!(task("0", "0", "3", "4").expect("0-3"), (0, 4));
        assert_eq!(task("3", "0", "3", "4").expect("0-3"), (3, 4));
        assert_eq!(task("5", "1", "8", "8").expect("1-8"), (4, 8));
        let step = [
            ("SLURM_ARRAY_TASK_ID", "4"),
            ("SLURM_ARRAY_TASK_MIN", "0"),
            ("SLURM_ARRAY_TASK_MAX", "6"),
            ("SLURM_ARRAY_TASK_STEP", "2"),
        ];
        assert_eq!(parse_shard_arg("auto", &env(&step)).expect("0-6:2"), (2, 4));
        // A list is no range; an id outside it is refused.
        let list = task("4", "1", "9", "3").expect_err("1,4,9");
        assert!(list.to_string().contains("--array=A-B"), "{list}");
        assert!(task("9", "0", "3", "4").is_err());
        // The explicit form still works beside it.
        assert_eq!(parse_shard_arg("1/3", &env(&[])).expect("1/3"), (1, 3));
    }

    #[test]
    fn shard_auto_outside_slurm_is_an_error_naming_slurm() {
        let e = parse_shard_arg("auto", &env(&[])).expect_err("not under Slurm");
        assert!(e.to_string().contains("SLURM_ARRAY_TASK_ID"), "{e}");
    }
}
