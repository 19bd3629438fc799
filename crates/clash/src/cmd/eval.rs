//! `clash eval`: one agent on one split, measured; `clash merge`: shards joined.

use crate::job::{evaluate, EvalJob};
use anyhow::{Context, Result};
use clash_agent::{AgentKind, AgentSpec, WaypointKind};
use clash_control::ControllerKind;
use clash_core::Counter;
use clash_eval::report::sweep_table;
use clash_eval::runner::parse_shard_arg;
use clash_eval::InstructionSource;
use clash_eval::{markdown_table, merge_runs};
use std::path::PathBuf;

#[derive(clap::Args, Clone)]
pub struct Args {
    /// Dataset directory in the R2R-CE layout; the built-in default dataset when left out.
    #[arg(long)]
    pub(crate) data: Option<PathBuf>,
    /// Split to run (train, val_seen, val_unseen, test).
    #[arg(long)]
    pub(crate) split: String,
    /// The agent; the hierarchical ones (oracle-hier, rsmp, clash) run waypoints → map →
    /// high-level policy → controller.
    #[arg(long, value_enum)]
    pub(crate) agent: AgentKind,
    /// Waypoint predictor of hierarchical agents.
    #[arg(long, value_enum, default_value_t = WaypointKind::Lidar)]
    pub(crate) waypoints: WaypointKind,
    /// Low-level controller of hierarchical agents.
    #[arg(long, value_enum, default_value_t = ControllerKind::Map)]
    pub(crate) controller: ControllerKind,
    /// Checkpoint folder of `--controller ddppo` (default: the shipped models/ddppo-tiny).
    #[arg(long)]
    pub(crate) controller_checkpoint: Option<PathBuf>,
    /// Checkpoint folder of the learned waypoint predictor (default: the shipped models/cwp-tiny).
    #[arg(long)]
    pub(crate) waypoint_checkpoint: Option<PathBuf>,
    /// RSMP planner checkpoint folder of `--agent rsmp` and `--agent clash` (default: the
    /// shipped models/rsmp-tiny).
    #[arg(long)]
    pub(crate) checkpoint: Option<PathBuf>,
    /// Only the first N episodes of the split, in file order.
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) limit: Option<usize>,
    /// Run slice i of n (0 ≤ i < n) of the (limited) episode list; `auto`: the shard of this
    /// Slurm array task (SLURM_ARRAY_TASK_ID of the array's range; docs/cluster.md).
    #[arg(long)]
    pub(crate) shard: Option<String>,
    /// Run directory; rerunning into it resumes.
    #[arg(long)]
    pub(crate) out: PathBuf,
    #[arg(long, default_value_t = 3.0, value_parser = crate::cmd::numeric::positive)]
    pub(crate) success_distance: f64,
    /// Low-level action limit per episode (VLN-CE: 500).
    #[arg(long, default_value_t = clash_eval::VLNCE_MAX_STEPS, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) max_steps: usize,
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Turn off sliding along obstacles (R2R-CE slides; ETPNav ran Tryout with sliding off).
    #[arg(long)]
    pub(crate) no_sliding: bool,
    /// Where the planner's depth comes from: the depth camera, or the LiDAR scan extruded
    /// into walls between floor and ceiling (a robot without a depth camera, as `clash
    /// robot` runs).
    #[arg(long, value_enum, default_value_t = crate::job::DepthSource::Camera)]
    pub(crate) depth: crate::job::DepthSource,
    /// What the agent is told: the episode's instruction, or an ablation that shows how much
    /// of the score comes without it (`shuffled`: another route's instruction of the same
    /// scene; `empty`: none). Recorded in run.json and in the table's agent name.
    #[arg(long, value_enum, default_value_t = InstructionSource::Given)]
    pub(crate) instructions: InstructionSource,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    pub(crate) threads: Option<usize>,
    #[command(flatten)]
    pub(crate) rlmr: super::rlmr_args::RlmrArgs,
}

pub fn run(a: Args) -> Result<()> {
    set_threads(a.threads)?;
    let outcome = evaluate(&a.job()?, true)?;
    if a.agent == AgentKind::Clash {
        if let Some(r) = outcome.summary.rlmr_call_rate {
            let t = &outcome.summary.agent_totals;
            println!(
                "large model asked at {:.1} % of decision steps; fallbacks to RSMP: {} ({}); per-step trace in {}",
                100.0 * r,
                t.get(Counter::Fallbacks),
                t.fallbacks()
                    .map(|(kind, v)| format!("{kind} {v}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                a.out.join("trace.jsonl").display()
            );
        }
    }
    println!("{}", markdown_table(&[&outcome.summary]));
    println!("{}", sweep_table(&outcome.summary));
    println!(
        "ran {} episodes in {:.1} s ({} already done); results in {}",
        outcome.ran,
        outcome.wall_time_s,
        outcome.already_done,
        a.out.display()
    );
    outcome.check_failures(&a.out)
}

/// Size the global thread pool once per process (`None`: all cores).
pub(crate) fn set_threads(threads: Option<usize>) -> Result<()> {
    if let Some(t) = threads {
        // candle's matmuls read this at every call (see main); still one thread here.
        std::env::set_var("RAYON_NUM_THREADS", t.max(1).to_string());
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build_global()
            .context("setting up threads")?;
    }
    Ok(())
}

impl Args {
    /// The run these arguments describe.
    pub(crate) fn job(&self) -> Result<EvalJob> {
        let mut agent = AgentSpec::new(self.agent);
        agent.waypoints = self.waypoints;
        agent.controller = self.controller;
        agent.waypoint_checkpoint = self.waypoint_checkpoint.clone();
        agent.checkpoint = self.checkpoint.clone();
        agent.controller_checkpoint = self.controller_checkpoint.clone();
        agent.success_distance_m = self.success_distance;
        let mut reasoner_options = clash_eval::RunOptions::default();
        if self.agent == AgentKind::Clash {
            agent.rlmr = self.rlmr.spec(&agent.planner_dir())?;
            self.rlmr.reasoner.options(&mut reasoner_options);
        }
        Ok(EvalJob {
            data: self.data.clone(),
            split: self.split.clone(),
            agent,
            reasoner_options,
            record_calls: self.rlmr.reasoner.rlmr_record,
            trace_pvp: self.rlmr.reasoner.trace_pvp,
            limit: self.limit,
            only_episodes: None,
            shard: self
                .shard
                .as_deref()
                .map(|s| parse_shard_arg(s, &|k| std::env::var(k).ok()))
                .transpose()?,
            out: self.out.clone(),
            max_steps: self.max_steps,
            seed: self.seed,
            sliding: !self.no_sliding,
            depth: self.depth,
            instructions: self.instructions,
        })
    }
}

#[derive(clap::Args)]
pub struct MergeArgs {
    /// Output run directory.
    #[arg(long)]
    out: PathBuf,
    /// Run directories to join.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
}

pub fn merge(a: MergeArgs) -> Result<()> {
    // A shard is complete when it holds every episode its manifest asks for: read the
    // dataset it names to know which.
    let expected = |m: &clash_eval::RunManifest| {
        let ds = clash_data::Dataset::new(&m.data);
        crate::job::planned_episodes(&ds, &m.split, m.limit, m.shard)
            .map(|eps| eps.iter().map(|e| e.episode_id).collect())
            .map_err(|e| {
                clash_eval::EvalError::Merge(format!(
                    "cannot list the episodes of shard {} ({e:#}); the dataset {} must be where the run read it",
                    m.shard.map_or("whole".into(), |(i, n)| format!("{i}/{n}")),
                    m.data
                ))
            })
    };
    let s = merge_runs(&a.runs, &a.out, &expected)?;
    println!("{}", markdown_table(&[&s]));
    Ok(())
}
