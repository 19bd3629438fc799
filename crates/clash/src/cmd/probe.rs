//! `clash probe`: does a planner read the instruction? Its agreement with the teacher on the
//! teacher's states of a split's first episodes, with each episode's own instruction and with
//! another route's of the same house ([`clash_train::rsmp::probe`] documents it; `clash
//! train rsmp --probe-episodes` prints the same after every round).

use crate::dataset::ensure_builtin;
use crate::progress::Bars;
use anyhow::{Context, Result};
use clash_data::Dataset;
use clash_train::rsmp::probe::InstructionProbe;
use clash_world::SceneLibrary;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory; the built-in default when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Split whose first episodes are walked by the teacher.
    #[arg(long, default_value = "val_unseen")]
    split: String,
    /// Episodes (their first N; at least two routes, so each can take another's instruction).
    #[arg(long, default_value_t = 200, value_parser = crate::cmd::numeric::at_least_one)]
    episodes: usize,
    /// RSMP checkpoint (default: the shipped models/rsmp-tiny).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// The teacher stops within this geodesic distance of the goal (its labels; as in
    /// training).
    #[arg(long, default_value_t = clash_agent::rsmp::TEACHER_STOP_M, value_parser = crate::cmd::numeric::positive)]
    teacher_stop_distance: f64,
    /// Also write the scores as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<()> {
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let episodes = Dataset::new(&data).split(&a.split)?.episodes;
    let dir = a
        .checkpoint
        .clone()
        .unwrap_or_else(clash_agent::default_rsmp_checkpoint);
    let planner = clash_agent::load_planner(&dir)?;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));
    let t0 = std::time::Instant::now();
    let probe = InstructionProbe::collect(
        &planner,
        &lib,
        &episodes,
        a.episodes,
        a.teacher_stop_distance,
        &Bars::default(),
    )?;
    let s = probe.score(&planner)?;
    println!(
        "| planner | split | episodes | states | top-1 own | top-1 shuffled | gap | NLL own | NLL shuffled |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|");
    println!(
        "| {} | {} | {} | {} | {:.1} | {:.1} | {:+.1} ± {:.1} | {:.3} | {:.3} |",
        dir.display(),
        a.split,
        probe.episodes,
        s.states,
        100.0 * s.top1_given,
        100.0 * s.top1_shuffled,
        100.0 * (s.top1_given - s.top1_shuffled),
        100.0 * s.top1_gap_se,
        s.nll_given,
        s.nll_shuffled
    );
    println!(
        "\nfirst decisions only (one visited node, {} states): top-1 {:.1} own, {:.1} shuffled",
        s.first_states,
        100.0 * s.first_top1_given,
        100.0 * s.first_top1_shuffled
    );
    println!(
        "\ntop-1: share of the teacher's states where the planner's first choice is the teacher's; shuffled: another route's instruction of the same house; gap ± its standard error, paired by state ({:.0} s)",
        t0.elapsed().as_secs_f64()
    );
    if let Some(path) = &a.json {
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).with_context(|| parent.display().to_string())?;
        }
        let mut v = serde_json::to_value(s)?;
        v["checkpoint"] = dir.display().to_string().into();
        v["split"] = a.split.clone().into();
        v["episodes"] = probe.episodes.into();
        std::fs::write(path, serde_json::to_string_pretty(&v)?)
            .with_context(|| path.display().to_string())?;
    }
    Ok(())
}
