//! `clash bench train`: the planner's optimiser step (batch 16, two half-batches on the two
//! cores, AdamW) with the one-pass training kernels against candle's composed ops and
//! candle-nn's AdamW, on the shipped planner and a buffer of the teacher's decision steps,
//! in one process ([`clash_train::rsmp::bench`]).

use crate::progress::Bars;
use anyhow::Result;
use std::path::PathBuf;

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    super::bench::percentile(&s, 0.5)
}

pub fn run(
    planner: Option<PathBuf>,
    data: Option<PathBuf>,
    episodes: usize,
    steps: usize,
    json: bool,
) -> Result<()> {
    let planner = planner.unwrap_or_else(clash_agent::default_rsmp_checkpoint);
    let data = match data {
        Some(d) => d,
        None => crate::dataset::ensure_builtin()?,
    };
    // Bars draw on standard error; with --json standard output holds the object alone.
    let bars = Bars::default();
    let b = clash_train::rsmp::bench::bench_training_steps(
        &planner, &data, episodes, 16, 3, steps, &bars,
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
    if json {
        let mut v = serde_json::to_value(&b)?;
        v["median_ms"] = serde_json::json!(medians
            .iter()
            .map(|(id, c, f)| (
                id.to_string(),
                serde_json::json!({"composed": c, "fused": f, "speedup": c / f})
            ))
            .collect::<serde_json::Map<_, _>>());
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!(
        "RSMP optimiser step, batch {} (two halves on the two cores), {} timed steps after {} warm-up, buffer of {} teacher decision steps from {} train episodes; planner {}; CANDLE_NUM_THREADS={}",
        b.batch, b.steps, b.warmup_steps, b.buffer, b.episodes, b.planner, b.candle_num_threads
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
    println!(
        "first step's losses agree to {:.1e} (relative); the losses after {} steps: composed {:.4}, one-pass {:.4} (fused head)",
        b.first_step_loss_rel_diff,
        b.warmup_steps + b.steps,
        b.composed.losses.last().map_or(f32::NAN, |l| l[0]),
        b.fused.losses.last().map_or(f32::NAN, |l| l[0]),
    );
    Ok(())
}
