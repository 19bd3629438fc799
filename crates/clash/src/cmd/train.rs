//! `clash train waypoints` and `clash eval-waypoints`: the learned waypoint predictor on the
//! built-in world.

use crate::dataset::ensure_builtin;
use crate::progress::{bar, Bars};
use anyhow::Result;
use clash_cwp::predictor::{save_checkpoint, CheckpointConfig, Training};
use clash_cwp::train::{evaluate_loss, train, Sample, TrainConfig};
use clash_cwp::{CwpConfig, LearnedWaypointPredictor};
use clash_train::scenes::scene_names;
use clash_train::waypoints::{coverage, make_samples, Posed};
use clash_waypoints::heatmap::NmsConfig;
use clash_world::SceneLibrary;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Train the learned waypoint predictor (CWP) on the built-in train scenes.
    Waypoints(WaypointArgs),
    /// Train the small planner (RSMP): text encoder export, view CNN, dictionaries, DAgger.
    Rsmp(Box<super::train_rsmp::RsmpArgs>),
    /// Train the learned point-goal controller (DD-PPO): PPO on point goals of the train scenes.
    Ddppo(super::train_ddppo::DdppoArgs),
}

#[derive(clap::Args)]
pub struct WaypointArgs {
    /// Dataset directory (its scenes are used); the built-in default when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Checkpoint folder to write.
    #[arg(long, default_value = "models/cwp-tiny")]
    out: PathBuf,
    /// Training poses (random navigable poses in the train scenes).
    #[arg(long, default_value_t = 8000)]
    samples: usize,
    /// Validation poses (in the val_unseen scenes).
    #[arg(long, default_value_t = 500)]
    val_samples: usize,
    #[arg(long, default_value_t = 3000)]
    steps: usize,
    #[arg(long, default_value_t = 32, value_parser = crate::cmd::numeric::at_least_one)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3, value_parser = crate::cmd::numeric::positive)]
    lr: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::Waypoints(a) => waypoints(a),
        Command::Rsmp(a) => super::train_rsmp::run(*a),
        Command::Ddppo(a) => super::train_ddppo::run(a),
    }
}

fn waypoints(a: WaypointArgs) -> Result<()> {
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));
    let cfg = CwpConfig::tiny();
    let t0 = std::time::Instant::now();
    let train_scenes = scene_names(&data, "train-")?;
    let val_scenes = scene_names(&data, "val_unseen-")?;
    let bars = Bars::default();
    let train_set: Vec<Sample> = make_samples(
        &lib,
        &train_scenes,
        a.samples,
        a.seed,
        &cfg,
        64,
        "train poses",
        &bars,
    )?
    .into_iter()
    .filter_map(|p| p.sample)
    .collect();
    let val = make_samples(
        &lib,
        &val_scenes,
        a.val_samples,
        a.seed ^ 0xBEEF,
        &cfg,
        256,
        "val poses",
        &bars,
    )?;
    let val_set: Vec<Sample> = val.iter().filter_map(|p| p.sample.clone()).collect();
    println!(
        "{} training samples, {} validation samples ({:.0} s)",
        train_set.len(),
        val_set.len(),
        t0.elapsed().as_secs_f64()
    );
    let tc = TrainConfig {
        steps: a.steps,
        batch: a.batch,
        lr: a.lr,
        seed: a.seed,
        ..Default::default()
    };
    let pb = bar(tc.steps, "training");
    let mut ema = None::<f32>;
    let (varmap, model) = train(cfg, &tc, &train_set, &mut |step, loss| {
        let e = ema.map_or(loss, |e| 0.98 * e + 0.02 * loss);
        ema = Some(e);
        pb.set_position(step as u64 + 1);
        if step % 20 == 0 {
            pb.set_message(format!("loss {e:.3}"));
        }
    })?;
    pb.finish_and_clear();
    let val_loss = evaluate_loss(&model, &val_set)?;
    let nms = NmsConfig::default();
    let ckpt = CheckpointConfig {
        model: cfg,
        nms,
        training: Some(Training {
            command: format!(
                "clash train waypoints --samples {} --steps {} --batch {} --lr {} --seed {}",
                a.samples, a.steps, a.batch, a.lr, a.seed
            ),
            data: data.display().to_string(),
            samples: train_set.len(),
            seconds: t0.elapsed().as_secs_f64(),
            train: tc,
            val_loss,
            val_samples: val_set.len(),
        }),
    };
    save_checkpoint(&a.out, &varmap, &ckpt)?;
    let learned = LearnedWaypointPredictor::load(&a.out)?;
    let report = coverage_table(&learned, &val)?;
    println!(
        "validation loss {val_loss:.4}; checkpoint written to {} ({:.0} s total)\n\n{report}",
        a.out.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}

fn coverage_table(learned: &LearnedWaypointPredictor, val: &[Posed]) -> Result<String> {
    let (l, r) = coverage(learned, val)?;
    let row = |name: &str, c: &clash_cwp::targets::Coverage| {
        format!(
            "| {name} | {} | {:.3} | {:.3} | {:.2} | {:.2} | {:.3} |\n",
            c.samples,
            c.recall,
            c.precision,
            c.mean_predicted,
            c.mean_targets,
            c.mean_target_error_m
        )
    };
    Ok(format!(
        "| predictor (val_unseen poses) | poses | recall@0.5 m | precision@0.5 m | predicted / pose | targets / pose | mean target error (m) |\n|---|---:|---:|---:|---:|---:|---:|\n{}",
        row("learned (CWP tiny, depth)", &l) + &row("blind ring: 5 × 72° at 1.5 m", &r)
    ))
}

#[derive(clap::Args)]
pub struct EvalWaypointArgs {
    #[arg(long)]
    data: Option<PathBuf>,
    /// Checkpoint folder (default: the shipped models/cwp-tiny).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[arg(long, default_value_t = 500)]
    samples: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// How well the learned predictor's waypoints cover the targets on val_unseen poses.
pub fn eval_waypoints(a: EvalWaypointArgs) -> Result<()> {
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let dir = a
        .checkpoint
        .clone()
        .unwrap_or_else(clash_agent::default_cwp_checkpoint);
    let learned = LearnedWaypointPredictor::load(&dir)?;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));
    let val = make_samples(
        &lib,
        &scene_names(&data, "val_unseen-")?,
        a.samples,
        a.seed,
        &learned.model.config,
        256,
        "val poses",
        &Bars::default(),
    )?;
    println!(
        "checkpoint {}\n\n{}",
        dir.display(),
        coverage_table(&learned, &val)?
    );
    Ok(())
}
