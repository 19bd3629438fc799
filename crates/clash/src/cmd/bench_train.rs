//! `clash bench train`: the planner's optimiser step (batch 16, two half-batches on the two
//! cores, AdamW) with the one-pass training kernels against candle's composed ops and
//! candle-nn's AdamW, on the shipped planner and a buffer of the teacher's decision steps,
//! in one process ([`clash_train::rsmp::bench`]).

use super::bench_train_pool::pool_baseline;
use crate::progress::Bars;
use anyhow::{Context, Result};
use clash_train::rsmp::bench::TrainBench;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// `--json`'s object: the library's measurements, what was trained, and the medians.
#[derive(Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    bench: &'a TrainBench,
    /// `planner` or `base`.
    size: &'static str,
    network: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pool_baseline: Option<PoolBaseline>,
    rows: Vec<Row>,
    /// Each part's median with both implementations.
    median_ms: BTreeMap<String, Medians>,
}

/// A part's medians (ms): candle's composed ops, the one-pass kernels, and the speed-up.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub(super) struct Medians {
    composed: f64,
    fused: f64,
    #[serde(default)]
    speedup: f64,
}

#[derive(Serialize)]
struct PoolBaseline {
    candle_num_threads: usize,
    step_ms_composed: f64,
    step_ms_fused: f64,
    speedup_over_composed: f64,
}

#[derive(Serialize)]
struct Row {
    what: &'static str,
    median_ms: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    torch_median_ms: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ratio: Option<f64>,
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    super::bench::percentile(&s, 0.5)
}

/// Which network `clash bench train` trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Size {
    /// The planner folder's own network.
    Planner,
    /// DUET's sizes, random weights ([`clash_train::rsmp::bench::base_sized_copy`]).
    Base,
}

/// `clash bench train`'s arguments.
pub struct TrainArgs {
    pub planner: Option<PathBuf>,
    pub size: Size,
    pub data: Option<PathBuf>,
    pub episodes: usize,
    pub steps: usize,
    pub json: bool,
    pub no_pool_baseline: bool,
    pub no_python: bool,
}

pub fn run(a: TrainArgs) -> Result<()> {
    let TrainArgs {
        planner,
        size,
        data,
        episodes,
        steps,
        json,
        no_pool_baseline,
        no_python,
    } = a;
    let planner = planner.unwrap_or_else(clash_agent::default_rsmp_checkpoint);
    // Lives until the end of the run: the pool baseline's child reads it too.
    let base_dir = tempfile::tempdir().context("temporary folder for the base-sized planner")?;
    // What the table names as the network.
    let network = match size {
        Size::Planner => planner.display().to_string(),
        Size::Base => format!(
            "base sizes, random weights, on {}'s features",
            planner.display()
        ),
    };
    let planner = match size {
        Size::Planner => planner,
        Size::Base => {
            clash_train::rsmp::bench::base_sized_copy(&planner, base_dir.path())?;
            base_dir.path().to_path_buf()
        }
    };
    let data = match data {
        Some(d) => d,
        None => crate::dataset::ensure_builtin()?,
    };
    // Bars draw on standard error; with --json standard output holds the object alone.
    let bars = Bars::default();
    let torch_dir = tempfile::tempdir().context("temporary folder for the PyTorch comparison")?;
    let runner = |dir: &std::path::Path| {
        super::bench::run_script("train_torch.py", dir, "PyTorch training-step")
    };
    let torch = clash_train::rsmp::bench_torch::TorchRun {
        dir: torch_dir.path(),
        run_script: &runner,
    };
    let b = clash_train::rsmp::bench::bench_training_steps(
        &planner,
        &data,
        episodes,
        16,
        3,
        steps,
        (!no_python).then_some(&torch),
        &bars,
    )?;
    let rows = [
        ("step", &b.composed.step_ms, &b.fused.step_ms),
        (
            "forward_backward",
            &b.composed.forward_backward_ms,
            &b.fused.forward_backward_ms,
        ),
        ("optimiser", &b.composed.optimiser_ms, &b.fused.optimiser_ms),
    ];
    let medians: Vec<(&str, f64, f64)> = rows
        .iter()
        .map(|(id, c, f)| (*id, median(c), median(f)))
        .collect();
    let pool = if no_pool_baseline || b.candle_num_threads != "1" {
        None
    } else {
        pool_baseline(&planner, &data, episodes, steps)?
    };
    // (cores, its composed and one-pass medians of the whole step)
    let pool_steps = pool
        .as_ref()
        .and_then(|(n, v)| Some((*n, v.median_ms.get("step")?)))
        .map(|(n, m)| (n, m.composed, m.fused));
    let size = match size {
        Size::Planner => "planner",
        Size::Base => "base",
    };
    if json {
        return print_json(&b, size, network, pool_steps, &medians);
    }
    print_table(&b, &network, pool_steps, &medians);
    Ok(())
}

/// A part's id with its composed and one-pass medians (ms).
type PartMedians = (&'static str, f64, f64);

/// The pool-on child's cores and its composed and one-pass medians of the whole step.
type PoolSteps = Option<(usize, f64, f64)>;

fn print_json(
    b: &TrainBench,
    size: &'static str,
    network: String,
    pool_steps: PoolSteps,
    medians: &[PartMedians],
) -> Result<()> {
    let now = medians[0].2;
    let mut rows: Vec<Row> = medians
        .iter()
        .map(|(id, _, f)| Row {
            what: id,
            median_ms: *f,
            torch_median_ms: None,
            ratio: None,
        })
        .collect();
    if let Some(t) = &b.torch {
        rows.push(Row {
            what: "step_same_batch_no_dropout",
            median_ms: t.median_ms,
            torch_median_ms: Some(t.torch_median_ms),
            ratio: Some(t.ratio),
        });
    }
    let report = Report {
        bench: b,
        size,
        network,
        pool_baseline: pool_steps.map(|(n, c, f)| PoolBaseline {
            candle_num_threads: n,
            step_ms_composed: c,
            step_ms_fused: f,
            speedup_over_composed: c / now,
        }),
        rows,
        median_ms: medians
            .iter()
            .map(|(id, c, f)| {
                let m = Medians {
                    composed: *c,
                    fused: *f,
                    speedup: c / f,
                };
                (id.to_string(), m)
            })
            .collect(),
    };
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

fn print_table(b: &TrainBench, network: &str, pool_steps: PoolSteps, medians: &[PartMedians]) {
    let now = medians[0].2;
    println!(
        "RSMP optimiser step, batch {} (two halves on the two cores), {} timed steps after {} warm-up, buffer of {} teacher decision steps from {} train episodes; planner {}; CANDLE_NUM_THREADS={}",
        b.batch, b.steps, b.warmup_steps, b.buffer, b.episodes, network, b.candle_num_threads
    );
    println!("| part (median ms) | composed ops + candle-nn AdamW | one-pass kernels + AdamW | speed-up |\n|---|---:|---:|---:|");
    let names = [
        "whole step",
        "forward + backward, per half-batch",
        "gradient mean + update",
    ];
    for ((_, c, f), name) in medians.iter().zip(names) {
        println!("| {name} | {c:.1} | {f:.1} | {:.2}× |", c / f);
    }
    if let Some((n, c, f)) = pool_steps {
        println!(
            "| with candle's elementwise pool on ({n} workers, another process): whole step | {c:.1} | {f:.1} | {:.2}× |",
            c / f
        );
        println!(
            "before (composed ops, pool on) → now (one-pass kernels, pool off): {c:.1} → {now:.1} ms a step, {:.2}×",
            c / now
        );
    }
    if let Some(t) = &b.torch {
        println!(
            "\n| same batch every step, dropout off (median ms) | clash | PyTorch {} ({} threads) | ratio |\n|---|---:|---:|---:|\n| whole step (both halves, AdamW) | {:.1} | {:.1} | {:.2} |",
            t.torch_version, t.torch_threads, t.median_ms, t.torch_median_ms, t.ratio
        );
        println!(
            "first step's losses: clash {:?}, PyTorch {:?} (relative {:.1e})",
            t.first_losses, t.torch_first_losses, t.first_step_loss_rel_diff
        );
    }
    println!(
        "first step's losses agree to {:.1e} (relative); the losses after {} steps: composed {:.4}, one-pass {:.4} (fused head)",
        b.first_step_loss_rel_diff,
        b.warmup_steps + b.steps,
        b.composed.losses.last().map_or(f32::NAN, |l| l[0]),
        b.fused.losses.last().map_or(f32::NAN, |l| l[0]),
    );
}
