//! `clash eval-pointnav`: the point-goal controllers on the same point goals of a split.

use crate::dataset::ensure_builtin;
use crate::progress::Bars;
use anyhow::{Context, Result};
use clash_control::ControllerKind;
use clash_data::Dataset;
use clash_train::pointnav::{point_goals, run_controller, summarize, PointNavSummary};
use clash_world::pointgoal::{PointGoal, PointGoalSampling};
use clash_world::SceneLibrary;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory (its split's scenes are used); the built-in default when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Split whose scenes the goals are drawn on (val_unseen: scenes no controller trained on).
    #[arg(long)]
    split: String,
    /// Number of point goals.
    #[arg(long, default_value_t = 200, value_parser = crate::cmd::numeric::at_least_one)]
    limit: usize,
    /// The controller `--json` reports (the table shows every controller).
    #[arg(long, value_enum, default_value_t = ControllerKind::Ddppo)]
    controller: ControllerKind,
    /// Checkpoint folder of the ddppo controller (default: the shipped models/ddppo-tiny).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Controllers to run on the goals, comma-separated (default: all four for the table,
    /// `--controller` alone with `--json`).
    #[arg(long, value_enum, value_delimiter = ',')]
    controllers: Option<Vec<ControllerKind>>,
    /// Ending within this geodesic distance of the goal is a success, metres (the forward
    /// step: the radius the rule-based controllers aim for and the policy was trained with).
    #[arg(long, default_value_t = 0.25, value_parser = crate::cmd::numeric::positive)]
    success_radius: f64,
    #[arg(long, default_value_t = 0.5, value_parser = crate::cmd::numeric::positive)]
    min_distance: f64,
    #[arg(long, default_value_t = 3.0, value_parser = crate::cmd::numeric::positive)]
    max_distance: f64,
    /// Turn off sliding along obstacles.
    #[arg(long)]
    no_sliding: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object for `--controller` instead of the table.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    if a.min_distance > a.max_distance {
        anyhow::bail!(
            "--min-distance {} is above --max-distance {}",
            a.min_distance,
            a.max_distance
        );
    }
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let split = Dataset::new(&data)
        .split(&a.split)
        .with_context(|| format!("reading split `{}` of {}", a.split, data.display()))?;
    let mut scenes: Vec<String> = split.episodes.iter().map(|e| e.scene_id.clone()).collect();
    scenes.sort();
    scenes.dedup();
    let nav = clash_world::nav::NavConfig {
        allow_sliding: !a.no_sliding,
        ..Default::default()
    };
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), nav));
    let cfg = PointGoalSampling {
        min_distance_m: a.min_distance,
        max_distance_m: a.max_distance,
        ..Default::default()
    };
    let goals = point_goals(&lib, &scenes, a.limit, &cfg, a.seed)?;
    let mut kinds = match (&a.controllers, a.json) {
        (Some(k), _) => k.clone(),
        (None, true) => vec![a.controller],
        (None, false) => vec![
            ControllerKind::Tryout,
            ControllerKind::Slide,
            ControllerKind::Map,
            ControllerKind::Ddppo,
        ],
    };
    if !kinds.contains(&a.controller) {
        kinds.push(a.controller);
    }
    let bars = Bars::default();
    let mut rows: Vec<PointNavSummary> = Vec::new();
    for &k in &kinds {
        let ckpt = if k.is_learned() {
            a.checkpoint.as_deref()
        } else {
            None
        };
        let r = run_controller(&lib, &goals, k, ckpt, a.success_radius, a.seed, &bars)?;
        rows.push(summarize(k.as_str(), &goals, &r));
    }
    if a.json {
        return print_json(&a, &rows);
    }
    print_table(&a, &goals, scenes.len(), &rows);
    Ok(())
}

/// `--json`: the `--controller`'s row with the run's settings, and every row under `all`.
#[derive(serde::Serialize)]
struct JsonReport<'a> {
    #[serde(flatten)]
    row: &'a PointNavSummary,
    split: &'a str,
    success_radius_m: f64,
    sliding: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    checkpoint: Option<String>,
    all: &'a [PointNavSummary],
}

fn print_json(a: &Args, rows: &[PointNavSummary]) -> Result<()> {
    let Some(row) = rows.iter().find(|r| r.controller == a.controller.as_str()) else {
        anyhow::bail!("no results for {}", a.controller);
    };
    let checkpoint = a.controller.is_learned().then(|| {
        a.checkpoint
            .clone()
            .unwrap_or_else(clash_agent::default_ddppo_checkpoint)
            .display()
            .to_string()
    });
    let report = JsonReport {
        row,
        split: &a.split,
        success_radius_m: a.success_radius,
        sliding: !a.no_sliding,
        checkpoint,
        all: rows,
    };
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

fn print_table(a: &Args, goals: &[PointGoal], scenes: usize, rows: &[PointNavSummary]) {
    let detours = goals.iter().filter(|g| g.is_detour()).count();
    println!(
        "{} point goals {}–{} m on the {} scenes of {} ({} around obstacles); success within {} m; sliding {}\n",
        goals.len(),
        a.min_distance,
        a.max_distance,
        scenes,
        a.split,
        detours,
        a.success_radius,
        if a.no_sliding { "off" } else { "on" }
    );
    println!("| controller | success | SPL | collisions / goal | actions / goal | end distance (m) | success around obstacles |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    for r in rows {
        println!(
            "| {} | {:.3} | {:.3} | {:.2} | {:.1} | {:.3} | {:.3} |",
            r.controller,
            r.success,
            r.spl,
            r.collisions,
            r.steps,
            r.distance_to_goal_m,
            r.detour_success
        );
    }
}
