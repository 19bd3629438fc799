//! `clash bench ddppo`: the learned point-goal controller's cost per low-level step on one
//! thread: the front depth view it reads, the policy's forward pass, and a whole step; with
//! the same depth view cut from a rendered panorama (what `Environment::front_depth` does for
//! a backend that renders only panoramas) as the baseline of the render-only-what-it-reads
//! choice.

use super::bench::time_ms;
use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor};
use clash_core::{Action, ActionConfig, Environment, SensorConfig, Vec3};
use clash_ddppo::controller::{point_goal, push_normalised_depth};
use clash_ddppo::model::{PolicyInput, NO_ACTION};
use clash_world::WorldEnv;
use std::path::PathBuf;

pub fn run(iters: usize, checkpoint: Option<PathBuf>, json: bool) -> Result<()> {
    let dir = checkpoint.unwrap_or_else(clash_agent::default_ddppo_checkpoint);
    let policy = clash_agent::load_ddppo(&dir)?;
    let cfg = policy.net.config;
    let super::bench_world::BenchScene {
        lib, name, start, ..
    } = super::bench_world::bench_scene()?;
    let p = start.position;
    let goal = Vec3::new(p.x + 1.0, 0.0, p.z + 1.0);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("thread pool")?;
    let sensors = SensorConfig {
        rgb: false,
        ..SensorConfig::default()
    };
    let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
    env.place(&name, start)?;
    let dev = Device::Cpu;
    let hidden = policy.net.zero_hidden(1, &dev)?;
    let mask = Tensor::ones((1, 1), DType::F32, &dev)?;
    let px = cfg.depth_px;
    let mut rows: Vec<(String, f64, f64)> = Vec::new();
    one.install(|| -> Result<()> {
        let (m, p99) = time_ms(iters, || {
            env.front_depth(px)?;
            Ok(())
        })?;
        rows.push((format!("front depth {px}×{px} (rendered alone)"), m, p99));
        let (m, p99) = time_ms(iters.min(50), || {
            let pano = env.render_panorama()?;
            let d = pano
                .views
                .first()
                .and_then(|v| v.depth.as_ref())
                .context("no depth")?;
            clash_core::env::resample_depth(d, px);
            Ok(())
        })?;
        rows.push((
            format!("baseline: front depth cut from the default panorama (12 × 256², resampled to {px}²)"),
            m,
            p99,
        ));
        let depth = env.front_depth(px)?;
        let (m, p99) = time_ms(iters, || {
            let mut d = Vec::with_capacity(px * px);
            push_normalised_depth(&depth, cfg.depth_max_m, &mut d)?;
            let g = point_goal(&env.pose(), goal);
            let input = PolicyInput::from_host(d, g.to_vec(), &[NO_ACTION], px, &dev)?;
            policy.net.forward(&input, &hidden, &mask)?;
            Ok(())
        })?;
        rows.push(("policy forward (batch 1)".into(), m, p99));
        let mut k = 0u64;
        let (m, p99) = time_ms(iters, || {
            let d = env.front_depth(px)?;
            let mut v = Vec::with_capacity(px * px);
            push_normalised_depth(&d, cfg.depth_max_m, &mut v)?;
            let g = point_goal(&env.pose(), goal);
            let input = PolicyInput::from_host(v, g.to_vec(), &[NO_ACTION], px, &dev)?;
            policy.net.forward(&input, &hidden, &mask)?;
            k += 1;
            env.step(if k.is_multiple_of(3) { Action::TurnLeft } else { Action::MoveForward })?;
            Ok(())
        })?;
        rows.push(("whole step: render + forward + action".into(), m, p99));
        Ok(())
    })?;
    let ratio = rows[1].1 / rows[0].1.max(1e-9);
    if json {
        let v: Vec<serde_json::Value> = rows
            .iter()
            .map(|(w, m, p)| serde_json::json!({"what": w, "median_ms": m, "p99_ms": p}))
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "checkpoint": dir.display().to_string(),
                "rows": v,
                "panorama_over_front_depth": ratio,
            }))?
        );
        return Ok(());
    }
    println!("checkpoint {} (one thread)\n", dir.display());
    println!("| measurement | median ms | p99 ms |\n|---|---:|---:|");
    for (w, m, p) in &rows {
        println!("| {w} | {m:.3} | {p:.3} |");
    }
    println!(
        "\nrendering only the front view is {ratio:.0}× faster than cutting it from a panorama"
    );
    Ok(())
}
