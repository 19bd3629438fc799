//! The episode runner: parallel over episodes, one JSON line per finished episode, resumable
//! after a crash, shardable, mergeable.
//!
//! Determinism: each episode gets its own seed from (run seed, episode id) and its own
//! environment state, and the summary is computed from records sorted by id, so results do
//! not depend on the number of threads or the order episodes finish in.

use crate::error::EvalError;
use crate::measures::{registry, MeasureInput};
use crate::recorder::Recorder;
use crate::report::Summary;
use clash_core::{Agent, AgentError};
use clash_core::{CoreError, Environment, Episode, GroundTruthPath};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, Write};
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
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub agent_stats: BTreeMap<String, f64>,
}

/// VLN-CE's limit of low-level actions per episode (`clash eval --max-steps`' default); an
/// episode that reaches it without STOP fails.
pub const VLNCE_MAX_STEPS: usize = 500;

/// What was asked for; stored as `run.json` so a resumed run can check it is the same run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    pub split: String,
    pub agent: String,
    pub data: String,
    pub limit: Option<usize>,
    pub shard: Option<(usize, usize)>,
    pub success_distance: f64,
    pub max_steps: usize,
    pub seed: u64,
    /// Extra agent options that change results (parts, checkpoints, the reasoner, the
    /// strategy), compared on resume.
    #[serde(default)]
    pub options: BTreeMap<String, String>,
}

impl RunManifest {
    /// The agent with its parts, as tables show it: `oracle-hier[lidar,map]`.
    pub fn agent_label(&self) -> String {
        // A planner other than the shipped one shows its folder name: `rsmp:rsmp-nocausal`.
        let agent = match self.options.get("planner") {
            Some(p) if p != "rsmp-tiny" => format!("{}:{p}", self.agent),
            _ => self.agent.clone(),
        };
        let label = match (
            self.options.get("waypoints"),
            self.options.get("controller"),
        ) {
            (Some(w), Some(c)) => format!("{agent}[{w},{c}]"),
            _ => agent,
        };
        // An instruction ablation says so in every row.
        match self.options.get("instructions") {
            Some(how) => format!("{label} (instructions {how})"),
            None => label,
        }
    }
}

/// The settings two manifests differ in, in words: `success_distance: 3 in the run directory,
/// 2.5 now`, `rlmr_temperature: not set in the run directory, 0.7 now`.
pub fn manifest_differences(stored: &RunManifest, now: &RunManifest) -> Vec<String> {
    differences(stored, now, ("in the run directory", "now"))
}

/// As [`manifest_differences`], with the words that say where each value comes from.
fn differences(stored: &RunManifest, now: &RunManifest, (at_a, at_b): (&str, &str)) -> Vec<String> {
    fn opt<T: std::fmt::Debug>(v: &Option<T>) -> String {
        match v {
            Some(x) => format!("{x:?}"),
            None => "not set".into(),
        }
    }
    let mut out = Vec::new();
    let mut field = |name: &str, a: String, b: String| {
        if a != b {
            out.push(format!("{name}: {a} {at_a}, {b} {at_b}"));
        }
    };
    field("split", stored.split.clone(), now.split.clone());
    field("agent", stored.agent.clone(), now.agent.clone());
    field("data", stored.data.clone(), now.data.clone());
    field("limit", opt(&stored.limit), opt(&now.limit));
    field(
        "shard",
        stored
            .shard
            .map_or("none".into(), |(i, n)| format!("{i}/{n}")),
        now.shard.map_or("none".into(), |(i, n)| format!("{i}/{n}")),
    );
    field(
        "success_distance",
        stored.success_distance.to_string(),
        now.success_distance.to_string(),
    );
    field(
        "max_steps",
        stored.max_steps.to_string(),
        now.max_steps.to_string(),
    );
    field("seed", stored.seed.to_string(), now.seed.to_string());
    let keys: BTreeSet<&String> = stored.options.keys().chain(now.options.keys()).collect();
    for k in keys {
        let show = |m: &BTreeMap<String, String>| m.get(k).cloned().unwrap_or("not set".into());
        field(k, show(&stored.options), show(&now.options));
    }
    out
}

/// Inputs of an evaluation.
pub struct EvalSpec<'a> {
    pub manifest: RunManifest,
    pub out_dir: PathBuf,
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

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> EvalError + '_ {
    move |source| EvalError::Io {
        path: path.into(),
        source,
    }
}

/// Read the records of a run. A last line cut by a crash is dropped and the file truncated to
/// the last complete line, so appending continues cleanly.
pub fn read_records(path: &Path, repair: bool) -> Result<Vec<EpisodeRecord>, EvalError> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let bytes = std::fs::read(path).map_err(io(path))?;
    let complete = bytes
        .iter()
        .rposition(|b| *b == b'\n')
        .map(|i| i + 1)
        .unwrap_or(0);
    if complete < bytes.len() && repair {
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(io(path))?;
        f.set_len(complete as u64).map_err(io(path))?;
    }
    let mut out = Vec::new();
    for (k, line) in bytes[..complete].lines().enumerate() {
        let line = line.map_err(io(path))?;
        if line.trim().is_empty() {
            continue;
        }
        let rec: EpisodeRecord = serde_json::from_str(&line).map_err(|e| EvalError::BadRecord {
            path: path.into(),
            line: k + 1,
            reason: e.to_string(),
        })?;
        out.push(rec);
    }
    Ok(out)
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
    agent_stats: BTreeMap<String, f64>,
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

/// Run (or resume) an evaluation into `spec.out_dir`: `run.json`, `episodes.jsonl`,
/// `summary.json`, `predictions.json`, `timing.json`.
pub fn run_eval(
    spec: &EvalSpec,
    make_env: &(dyn Fn() -> Result<Box<dyn Environment>, CoreError> + Sync),
    make_agent: &(dyn Fn() -> Result<Box<dyn Agent>, AgentError> + Sync),
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<EvalOutcome, EvalError> {
    let t0 = Instant::now();
    let dir = &spec.out_dir;
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let manifest_path = dir.join("run.json");
    if manifest_path.exists() {
        let text = std::fs::read_to_string(&manifest_path).map_err(io(&manifest_path))?;
        let old: RunManifest = serde_json::from_str(&text).map_err(|e| EvalError::BadRecord {
            path: manifest_path.clone(),
            line: 1,
            reason: e.to_string(),
        })?;
        if old != spec.manifest {
            return Err(EvalError::ManifestMismatch {
                dir: dir.clone(),
                what: manifest_differences(&old, &spec.manifest).join("; "),
            });
        }
    } else {
        let text = serde_json::to_string_pretty(&spec.manifest).unwrap_or_default();
        std::fs::write(&manifest_path, text).map_err(io(&manifest_path))?;
    }
    let jsonl = dir.join("episodes.jsonl");
    let done: BTreeSet<u64> = read_records(&jsonl, true)?
        .iter()
        .map(|r| r.episode_id)
        .collect();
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
    let writer = Mutex::new(file);
    let finished = std::sync::atomic::AtomicUsize::new(done.len());
    let total = spec.episodes.len();
    progress(done.len(), total);
    let failed = Mutex::new(Vec::new());
    let write_err: Mutex<Option<EvalError>> = Mutex::new(None);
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
                Ok(rec) => {
                    let mut line = serde_json::to_string(&rec).unwrap_or_default();
                    line.push('\n');
                    if let Ok(mut f) = writer.lock() {
                        // The hook's output first, then one write + flush per episode: a crash
                        // loses at most the line being written.
                        let hook_err = spec.before_record.and_then(|h| h(ep.episode_id).err());
                        if let Some(e) = hook_err {
                            if let Ok(mut fl) = failed.lock() {
                                fl.push((ep.episode_id, e));
                            }
                        } else if let Err(e) = f.write_all(line.as_bytes()).and_then(|_| f.flush())
                        {
                            if let Ok(mut w) = write_err.lock() {
                                w.get_or_insert(EvalError::Io {
                                    path: jsonl.clone(),
                                    source: e,
                                });
                            }
                        }
                    }
                }
                Err(e) => {
                    if let Ok(mut f) = failed.lock() {
                        f.push((ep.episode_id, e));
                    }
                }
            }
            progress(
                finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                total,
            );
        },
    );
    if let Some(e) = write_err.into_inner().ok().flatten() {
        return Err(e);
    }
    let mut failed = failed.into_inner().unwrap_or_default();
    failed.sort();
    let records = read_records(&jsonl, false)?;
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

/// Write `summary.json`, `predictions.json` and `timing.json` from the records.
pub fn write_outputs(
    dir: &Path,
    manifest: &RunManifest,
    records: &[EpisodeRecord],
    planned: usize,
    failed: usize,
) -> Result<Summary, EvalError> {
    let summary = Summary::from_records(
        &manifest.split,
        &manifest.agent_label(),
        manifest.success_distance,
        records,
    )
    .with_plan(planned, failed);
    let p = dir.join("summary.json");
    std::fs::write(
        &p,
        serde_json::to_string_pretty(&summary).unwrap_or_default(),
    )
    .map_err(io(&p))?;
    let mut preds: BTreeMap<u64, &Vec<TrajectoryPoint>> = BTreeMap::new();
    for r in records {
        preds.insert(r.episode_id, &r.trajectory);
    }
    let preds: BTreeMap<String, &Vec<TrajectoryPoint>> =
        preds.into_iter().map(|(k, v)| (k.to_string(), v)).collect();
    let p = dir.join("predictions.json");
    std::fs::write(&p, serde_json::to_string(&preds).unwrap_or_default()).map_err(io(&p))?;
    let steps: f64 = records
        .iter()
        .filter_map(|r| r.measures.get("steps").copied().flatten())
        .sum();
    let time: f64 = records.iter().map(|r| r.wall_time_s).sum();
    let n = records.len().max(1) as f64;
    let timing = serde_json::json!({
        "episodes": records.len(),
        "mean_episode_s": time / n,
        "mean_step_ms": if steps > 0.0 { 1000.0 * time / steps } else { 0.0 },
    });
    let p = dir.join("timing.json");
    std::fs::write(
        &p,
        serde_json::to_string_pretty(&timing).unwrap_or_default(),
    )
    .map_err(io(&p))?;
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
        let mp = dir.join("run.json");
        let text = std::fs::read_to_string(&mp).map_err(io(&mp))?;
        let m: RunManifest = serde_json::from_str(&text).map_err(|e| EvalError::BadRecord {
            path: mp.clone(),
            line: 1,
            reason: e.to_string(),
        })?;
        if let Some(prev) = &manifest {
            let mut a = prev.clone();
            let mut b = m.clone();
            a.shard = None;
            b.shard = None;
            let first = format!("in {}", inputs[0].display());
            let this = format!("in {}", dir.display());
            let diff = differences(&a, &b, (&first, &this));
            if !diff.is_empty() {
                return Err(EvalError::Merge(format!(
                    "{} was run with other settings than {}: {}",
                    dir.display(),
                    inputs[0].display(),
                    diff.join("; ")
                )));
            }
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
        let jsonl = dir.join("episodes.jsonl");
        let bytes = std::fs::read(&jsonl).map_err(io(&jsonl))?;
        if bytes.last().is_some_and(|b| *b != b'\n') {
            return Err(EvalError::Merge(format!(
                "{} ends in a line cut by a crash: resume shard {i}/{n} with its command first",
                jsonl.display()
            )));
        }
        let want: BTreeSet<u64> = expected_ids(&m)?.into_iter().collect();
        planned += want.len();
        let records = read_records(&jsonl, false)?;
        let have: BTreeSet<u64> = records.iter().map(|r| r.episode_id).collect();
        let lacking: Vec<u64> = want.difference(&have).copied().collect();
        if !lacking.is_empty() {
            return Err(EvalError::Merge(format!(
                "shard {i}/{n} ({}) has {} of its {} episodes; missing {}: resume it with its command first",
                dir.display(),
                have.intersection(&want).count(),
                want.len(),
                id_list(&lacking)
            )));
        }
        let extra: Vec<u64> = have.difference(&want).copied().collect();
        if !extra.is_empty() {
            return Err(EvalError::Merge(format!(
                "shard {i}/{n} ({}) has episodes that are not in it: {}",
                dir.display(),
                id_list(&extra)
            )));
        }
        for r in records {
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
    std::fs::create_dir_all(out).map_err(io(out))?;
    let mp = out.join("run.json");
    std::fs::write(
        &mp,
        serde_json::to_string_pretty(&manifest).unwrap_or_default(),
    )
    .map_err(io(&mp))?;
    let records: Vec<EpisodeRecord> = by_id.into_values().collect();
    let jp = out.join("episodes.jsonl");
    let mut text = String::new();
    for r in &records {
        text.push_str(&serde_json::to_string(r).unwrap_or_default());
        text.push('\n');
    }
    std::fs::write(&jp, text).map_err(io(&jp))?;
    write_outputs(out, &manifest, &records, planned, 0)
}

/// `3, 5, 8, … (12 in all)`.
fn id_list(ids: &[u64]) -> String {
    let head: Vec<String> = ids.iter().take(8).map(u64::to_string).collect();
    if ids.len() > 8 {
        format!("{}, … ({} in all)", head.join(", "), ids.len())
    } else {
        head.join(", ")
    }
}
