//! `clash bench train`'s "before" of the thread setting: the same benchmark in a child
//! process with candle's elementwise pool on.

use super::bench_train::Medians;
use anyhow::{Context, Result};
use serde::Deserialize;
use std::collections::BTreeMap;

/// What the pool-on child run (`pool_baseline`) printed that this one reads.
#[derive(Deserialize)]
pub(super) struct ChildReport {
    pub(super) median_ms: BTreeMap<String, Medians>,
}

/// The same benchmark in a child process with candle's elementwise pool on (as many workers
/// as cores, candle's default; clash sets one): the "before" of the thread setting, which
/// cannot be changed inside a process (candle sizes the pool once). `None` on a one-core
/// machine, where there is no pool to turn off.
pub(super) fn pool_baseline(
    planner: &std::path::Path,
    data: &std::path::Path,
    episodes: usize,
    steps: usize,
) -> Result<Option<(usize, ChildReport)>> {
    let cores = candle_core::utils::get_num_threads();
    if cores < 2 {
        return Ok(None);
    }
    let exe = std::env::current_exe().context("locating the clash binary")?;
    let out = std::process::Command::new(&exe)
        .args([
            "bench",
            "train",
            "--json",
            "--no-pool-baseline",
            "--no-python",
        ])
        .args([
            "--episodes",
            &episodes.to_string(),
            "--steps",
            &steps.to_string(),
        ])
        .arg("--planner")
        .arg(planner)
        .arg("--data")
        .arg(data)
        .env("CANDLE_NUM_THREADS", cores.to_string())
        .stderr(std::process::Stdio::inherit())
        .output()
        .with_context(|| format!("running {} bench train", exe.display()))?;
    if !out.status.success() {
        anyhow::bail!("the pool-on baseline run failed ({})", out.status);
    }
    let v: ChildReport = serde_json::from_slice(&out.stdout)
        .context("the pool-on baseline run printed no report")?;
    Ok(Some((cores, v)))
}
