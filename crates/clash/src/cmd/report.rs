//! `clash report RUN [--out DIR]`: a run (or a `clash study` folder) as a static site one
//! opens from `file://`; the site is `clash_report`'s, this parses the arguments and prints.

use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The run directory (`clash eval --out`): run.json, summary.json, episodes.jsonl and,
    /// for the clash agent, trace.jsonl. Or a `clash study` folder (study.json): its table,
    /// SR and LLM call rate against τ, and a report of each row's run.
    run: PathBuf,
    /// Where to write the site (default: RUN/report).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The dataset the run used (default: run.json's `data`), for maps and instructions.
    #[arg(long)]
    data: Option<PathBuf>,
    /// With --gif: the episode to animate.
    #[arg(long, requires = "gif")]
    episode: Option<u64>,
    /// Write an animated GIF of --episode (for slides): the top-down map with the
    /// ground-truth path and the goal, the trajectory growing one frame per decision (per
    /// 4 actions for runs without a trace). Writes only the GIF, not the site.
    #[arg(long, requires = "episode")]
    gif: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<()> {
    let out = a.out.clone().unwrap_or_else(|| a.run.join("report"));
    if a.run.join("study.json").is_file() && !a.run.join("summary.json").is_file() {
        let study = clash_report::read_study(&a.run)?;
        let _writer = clash_eval::RunDir::lock(&out)?;
        let rows = clash_report::write_study_site(&study, &out, a.data.as_deref())?;
        println!(
            "wrote {} ({rows} rows): open {}",
            out.display(),
            out.join("index.html").display()
        );
        return Ok(());
    }
    let data = clash_report::load_run(&a.run)?;
    let data_dir = a.data.clone().or_else(|| data.data_dir());
    if let (Some(id), Some(gif)) = (a.episode, &a.gif) {
        let n = clash_report::write_gif(&data, data_dir.as_deref(), id, gif)?;
        println!("wrote {} ({n} frames)", gif.display());
        return Ok(());
    }
    for l in &data.lacks {
        eprintln!("report: the run lacks {l}");
    }
    let _writer = clash_eval::RunDir::lock(&out)?;
    let site = clash_report::write_site(&data, data_dir.as_deref(), &out)?;
    for n in &site.notes {
        eprintln!("report: {n}");
    }
    println!(
        "wrote {} ({} episodes, {} files, {:.1} MB): open {}",
        out.display(),
        data.episodes.len(),
        site.files,
        site.bytes as f64 / 1e6,
        out.join("index.html").display()
    );
    Ok(())
}
