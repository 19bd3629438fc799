//! One evaluation run on the built-in world, described by typed settings: `clash eval` builds
//! it from its arguments, `clash study` from each row of its table. It wires the dataset, the
//! world, the agent and the runner of `clash-eval` together and records every setting that
//! changes results in `run.json`, so a resume cannot mix them.

use crate::dataset::ensure_builtin;
use crate::progress::bar;
use anyhow::{bail, Context, Result};
use clash_agent::ucm::TraceStep;
use clash_agent::{make_agent, AgentSpec, WaypointKind};
use clash_core::{ActionConfig, CoreError, Environment, SensorConfig};
use clash_data::Dataset;
use clash_eval::runner::{id_list, shard};
use clash_eval::{run_eval, EvalSpec, InstructionSource, RunDir, RunManifest};
use clash_world::{SceneLibrary, WorldEnv};
use std::io::Write;
use std::path::Path;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// Everything one run needs.
pub struct EvalJob {
    /// Dataset directory in the R2R-CE layout; the built-in default when `None`.
    pub data: Option<PathBuf>,
    pub split: String,
    pub agent: AgentSpec,
    /// The reasoner's settings that change results (`--agent clash`), for `run.json`.
    pub reasoner_options: clash_eval::RunOptions,
    /// Record every large-model call for `clash export sft`.
    pub record_calls: bool,
    /// Write each decision's panoramic visual prompt under `out/pvp/` (`--trace-pvp`).
    pub trace_pvp: bool,
    /// Only the first N episodes of the split, in file order.
    pub limit: Option<usize>,
    /// Only these episodes of the split (`clash study ucm`'s calibration episodes, for
    /// `--rlmr-p auto`), before `limit`; recorded in run.json.
    pub only_episodes: Option<std::collections::BTreeSet<u64>>,
    /// Slice `i` of `n` of the (limited) episode list.
    pub shard: Option<(usize, usize)>,
    pub out: PathBuf,
    pub max_steps: usize,
    pub seed: u64,
    pub sliding: bool,
    pub depth: DepthSource,
    /// What the agent is told (`--instructions`: the given instruction, or an ablation).
    pub instructions: InstructionSource,
}

/// Where the planner's depth input comes from (`--depth`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthSource {
    /// The panorama's depth camera.
    Camera,
    /// The LiDAR scan extruded between floor and ceiling (`clash_core::lidar_depth`).
    Lidar,
}

/// What one evaluation did.
pub struct Evaluated {
    pub summary: clash_eval::Summary,
    pub ran: usize,
    pub already_done: usize,
    pub wall_time_s: f64,
    /// Episodes that failed, with their errors (not written; a rerun retries them).
    pub failed: Vec<(u64, String)>,
}

impl Evaluated {
    /// An error naming the failed episodes, if any (after the others are written).
    pub fn check_failures(&self, out: &std::path::Path) -> Result<()> {
        if self.failed.is_empty() {
            return Ok(());
        }
        for (id, e) in self.failed.iter().take(10) {
            eprintln!("episode {id} failed: {e}");
        }
        bail!(
            "{} episodes of {} failed (not written; rerun the same command to retry them)",
            self.failed.len(),
            out.display()
        );
    }
}

impl EvalJob {
    /// The settings `run.json` keeps beyond the manifest's own fields.
    fn options(&self) -> clash_eval::RunOptions {
        let a = &self.agent;
        let clash = a.kind == clash_agent::AgentKind::Clash;
        // The reasoner's settings (`ReasonerArgs::options`) are the clash agent's only.
        let mut o = if clash {
            self.reasoner_options.clone()
        } else {
            clash_eval::RunOptions::default()
        };
        if a.kind.is_hierarchical() {
            o.waypoints = Some(a.waypoints.to_string());
            o.controller = Some(a.controller.to_string());
            if a.controller.is_learned() {
                let ckpt = a
                    .controller_checkpoint
                    .clone()
                    .unwrap_or_else(clash_agent::default_ddppo_checkpoint);
                o.controller_checkpoint = Some(canonical(&ckpt));
            }
            if a.waypoints == WaypointKind::Learned {
                let ckpt = a
                    .waypoint_checkpoint
                    .clone()
                    .unwrap_or_else(clash_agent::default_cwp_checkpoint);
                o.waypoint_checkpoint = Some(canonical(&ckpt));
            }
        }
        if a.kind.uses_planner() {
            let ckpt = a.planner_dir();
            o.checkpoint = Some(canonical(&ckpt));
            let name = ckpt
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            o.planner = Some(name);
        }
        if !self.sliding {
            o.sliding = Some("off".to_string());
        }
        if self.depth == DepthSource::Lidar {
            o.depth = Some("lidar".to_string());
        }
        if let Some(ids) = &self.only_episodes {
            let list: Vec<String> = ids.iter().map(u64::to_string).collect();
            o.episodes = Some(list.join(","));
        }
        if self.instructions != InstructionSource::Given {
            o.instructions = Some(self.instructions.to_string());
        }
        if clash {
            o.strategy = Some(a.rlmr.strategy.label());
            o.strategy_spec = Some(a.rlmr.strategy.clone());
        }
        o
    }
}

/// Take episode `episode_id`'s steps out of the collected trace and append them, in step
/// order, to `path` (the other episodes' steps stay: their episodes are still running).
pub fn append_trace(
    path: &Path,
    trace: &Arc<Mutex<Vec<TraceStep>>>,
    episode_id: u64,
) -> Result<()> {
    let mut steps: Vec<TraceStep> = {
        let mut all = trace
            .lock()
            .map_err(|_| anyhow::anyhow!("trace sink poisoned"))?;
        let (mine, rest) = std::mem::take(&mut *all)
            .into_iter()
            .partition(|s| s.episode_id == episode_id);
        *all = rest;
        mine
    };
    steps.sort_by_key(|s| s.step);
    let mut f = std::io::BufWriter::new(
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("writing {}", path.display()))?,
    );
    for s in &steps {
        writeln!(f, "{}", serde_json::to_string(s)?)?;
    }
    f.flush()?;
    Ok(())
}

/// A checkpoint folder as `run.json` keeps it: the absolute path with links and `..` resolved,
/// so the default folder passed explicitly (or by another relative path) is the same setting.
fn canonical(p: &std::path::Path) -> String {
    std::fs::canonicalize(p)
        .unwrap_or_else(|_| p.to_path_buf())
        .display()
        .to_string()
}

/// The episodes a run asks for: the split, its first `limit`, then shard `i/n`.
pub fn planned_episodes(
    ds: &Dataset,
    split: &str,
    limit: Option<usize>,
    shard_of: Option<(usize, usize)>,
) -> Result<Vec<clash_core::Episode>> {
    Ok(planned_with_instructions(ds, split, limit, shard_of, InstructionSource::Given)?.0)
}

/// [`planned_episodes`] with their instructions replaced as `source` says; the ablation acts
/// on the limited list before sharding, so every shard of a run agrees on who reads what.
pub fn planned_with_instructions(
    ds: &Dataset,
    split: &str,
    limit: Option<usize>,
    shard_of: Option<(usize, usize)>,
    source: InstructionSource,
) -> Result<(Vec<clash_core::Episode>, clash_eval::Ablation)> {
    let mut episodes = ds.split(split)?.episodes;
    if let Some(n) = limit {
        episodes.truncate(n);
    }
    let ablation = clash_eval::ablate_instructions(&mut episodes, source)?;
    let episodes = match shard_of {
        Some((i, n)) => shard(&episodes, i, n).to_vec(),
        None => episodes,
    };
    Ok((episodes, ablation))
}

/// Run (or resume) one evaluation into `job.out`; failed episodes are listed in the result
/// (the others are written). With `progress`, a bar on stderr.
pub fn evaluate(job: &EvalJob, progress: bool) -> Result<Evaluated> {
    let mut agent_spec = job.agent.clone();
    let is_clash = agent_spec.kind == clash_agent::AgentKind::Clash;
    let trace = Arc::new(Mutex::new(Vec::new()));
    // One writer per run folder, from here until the summary is written.
    let run = RunDir::lock(&job.out)?;
    let resume = resume(job, &run, is_clash)?;
    if is_clash {
        clash_sinks(job, &mut agent_spec, &trace)?;
    }
    make_agent(&agent_spec)?;
    let data_dir = match &job.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let ds = Dataset::new(&data_dir);
    let episodes = episodes_of(job, &ds)?;
    let gt = ds.gt(&job.split)?;
    let gt_path = clash_data::split_paths(&data_dir, &job.split).1;
    match &gt {
        Some(g) => clash_data::check_gt_matches(&gt_path, &episodes, g)?,
        None => eprintln!(
            "note: no {} — nDTW and SDTW are left out (null in summary.json, `missing` counts them)",
            gt_path.display()
        ),
    }
    let manifest = RunManifest {
        split: job.split.clone(),
        agent: agent_spec.kind.to_string(),
        data: data_dir.display().to_string(),
        limit: job.limit,
        shard: job.shard,
        success_distance: agent_spec.success_distance_m,
        max_steps: job.max_steps,
        seed: job.seed,
        options: job.options(),
    };
    // The clash agent's trace lines go out with their episode, before its record.
    let trace_path = job.out.join("trace.jsonl");
    let flush_trace = |episode_id: u64| -> Result<(), String> {
        append_trace(&trace_path, &trace, episode_id).map_err(|e| format!("{e:#}"))
    };
    let spec = EvalSpec {
        manifest,
        run: &run,
        done: &resume.done,
        episodes: &episodes,
        gt: gt.as_ref(),
        before_record: if is_clash { Some(&flush_trace) } else { None },
    };
    let pb = if progress {
        bar(episodes.len(), "episodes")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let make_env = env_factory(job, &data_dir, agent_spec.needs_rgb());
    let outcome = run_eval(&spec, &make_env, &|| make_agent(&agent_spec), &|done, _| {
        pb.set_position(done as u64)
    })?;
    pb.finish_and_clear();
    Ok(Evaluated {
        already_done: episodes.len() - outcome.ran - outcome.failed.len(),
        summary: outcome.summary,
        ran: outcome.ran,
        wall_time_s: outcome.wall_time_s,
        failed: outcome.failed,
    })
}

/// The run folder's finished episodes (a cut last line dropped, a repeated one collapsed
/// and said); for the clash agent its side files are trimmed to match.
fn resume(job: &EvalJob, run: &RunDir, is_clash: bool) -> Result<clash_eval::run_dir::Resume> {
    let resume = run.resume()?;
    if !resume.collapsed.is_empty() {
        eprintln!(
            "note: {} had {} episodes written more than once (ids {}); kept the first line of each",
            run.episodes_path().display(),
            resume.collapsed.len(),
            id_list(&resume.collapsed)
        );
    }
    if is_clash {
        // Lines of episodes that are not in episodes.jsonl (in flight at a kill, or failed)
        // go: their episodes run again and write them anew.
        for name in ["trace.jsonl", clash_rlmr::record::CallRecorder::CALLS_FILE] {
            let dropped = run.retain_episode_lines(name, &resume.done)?;
            if dropped > 0 {
                tracing::info!(
                    "{}: dropped {dropped} lines of episodes that were not finished (they run again)",
                    job.out.join(name).display()
                );
            }
        }
    }
    Ok(resume)
}

/// Where the clash agent's decisions go: the trace, the visual prompts (`--trace-pvp`),
/// the recorded calls (`--rlmr-record`).
fn clash_sinks(
    job: &EvalJob,
    agent_spec: &mut AgentSpec,
    trace: &Arc<Mutex<Vec<TraceStep>>>,
) -> Result<()> {
    agent_spec.rlmr.trace = Some(trace.clone());
    if job.trace_pvp {
        agent_spec.rlmr.trace_pvp = Some(job.out.clone());
    }
    if job.record_calls {
        std::fs::create_dir_all(&job.out)
            .with_context(|| format!("creating {}", job.out.display()))?;
        agent_spec.rlmr.recorder = Some(Arc::new(clash_rlmr::record::CallRecorder::new(
            &job.out,
            agent_spec.rlmr.templates.clone(),
        )?));
    }
    Ok(())
}

/// The job's episodes (limit, shard, instruction ablation, `--episodes`), refused with the
/// reason when the built-in world cannot load their scenes or they have no goals.
fn episodes_of(job: &EvalJob, ds: &Dataset) -> Result<Vec<clash_core::Episode>> {
    let (mut episodes, ablation) =
        planned_with_instructions(ds, &job.split, job.limit, job.shard, job.instructions)?;
    if let Some(ids) = &job.only_episodes {
        episodes.retain(|e| ids.contains(&e.episode_id));
        if episodes.len() != ids.len() {
            bail!(
                "{} of the {} episodes asked for are not in split {} (within --limit)",
                ids.len() - episodes.len(),
                ids.len(),
                job.split
            );
        }
    }
    if ablation.other_scene > 0 {
        eprintln!(
            "note: {} of {} episodes read another scene's instruction (their scene has too few routes among the planned episodes)",
            ablation.other_scene, ablation.changed
        );
    }
    if let Some(e) = episodes.first() {
        if !e.scene_id.starts_with("clash/") {
            bail!(
                "split {} refers to scenes like `{}`, which the built-in world cannot load: run it through a Habitat bridge with the Matterport scenes",
                job.split,
                e.scene_id
            );
        }
    }
    if let Some(e) = episodes.iter().find(|e| e.goals.is_empty()) {
        bail!(
            "split {} has no goals (episode {} and the others: a test split hides them), so no episode can be scored; evaluate a split with goals",
            job.split,
            e.episode_id
        );
    }
    Ok(episodes)
}

/// A fresh built-in environment per episode: the job's sliding and step limit, RGB only
/// when a part reads it, and depth from the scan with `--depth lidar`.
fn env_factory(
    job: &EvalJob,
    data_dir: &Path,
    rgb: bool,
) -> impl Fn() -> Result<Box<dyn Environment>, CoreError> + Sync {
    let nav = clash_world::nav::NavConfig {
        allow_sliding: job.sliding,
        ..Default::default()
    };
    let library = Arc::new(SceneLibrary::new(data_dir.join("scenes"), nav));
    let actions = ActionConfig {
        max_steps: job.max_steps,
        ..Default::default()
    };
    // Sensors render only when asked (observe_parts); RGB is off unless a part reads it.
    let sensors = SensorConfig {
        rgb,
        ..SensorConfig::default()
    };
    let depth = job.depth;
    move || {
        let env = WorldEnv::new(library.clone(), sensors, actions);
        Ok(match depth {
            DepthSource::Camera => Box::new(env) as Box<dyn Environment>,
            DepthSource::Lidar => Box::new(clash_core::lidar_depth::DepthFromLidar {
                inner: env,
                config: clash_core::lidar_depth::ScanDepthConfig {
                    camera_height_m: sensors.camera_height_m,
                    hfov_deg: sensors.hfov_deg,
                    depth_min_m: sensors.depth_min_m,
                    depth_max_m: sensors.depth_max_m,
                    ..Default::default()
                },
            }),
        })
    }
}
