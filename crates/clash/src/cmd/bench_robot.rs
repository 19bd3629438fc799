//! `clash bench robot`: the on-robot decision latency, scan in → goal out, over a real ROS
//! master: `clash robot-sim` serves built-in val_unseen episodes from a thread of this
//! process and `clash robot`'s loop answers them; each decision is timed from the arrival of
//! the scan it used to the publication of its `move_base` goal, split into waiting for the
//! other readings, converting them (image decode, the 12 views, depth from the scan) and
//! planning (waypoints, map, RSMP, publishing). The planner's own time is the baseline the
//! bridge's overhead is a ratio of.

use anyhow::{Context, Result};
use clash_core::{ActionConfig, SensorConfig};
use clash_data::Dataset;
use clash_ros::robot::{DecisionLatency, RobotConfig};
use clash_ros::sim::SimConfig;
use clash_world::{SceneLibrary, WorldEnv};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    v[k.min(v.len() - 1)]
}

pub fn run(master: Option<String>, episodes: usize, json: bool) -> Result<()> {
    let master = clash_ros::resolve_master(master.as_deref());
    let data_dir = crate::dataset::ensure_builtin()?;
    let ds = Dataset::new(&data_dir);
    let eps = crate::job::planned_episodes(&ds, "val_unseen", Some(episodes), None)?;
    let library = Arc::new(SceneLibrary::new(
        data_dir.join("scenes"),
        Default::default(),
    ));
    let sim_cfg = SimConfig {
        master: master.clone(),
        node_name: "clash_bench_sim".into(),
        split: "val_unseen".into(),
        ..Default::default()
    };
    let interrupt = Arc::new(AtomicBool::new(false));
    let stop_sim = interrupt.clone();
    let sim = std::thread::spawn(move || {
        let mut env = WorldEnv::new(library, SensorConfig::default(), ActionConfig::default());
        clash_ros::sim::serve(&sim_cfg, &mut env, &eps, None, stop_sim, &|_, _| {})
    });
    let out = tempfile_dir()?;
    let cfg = RobotConfig {
        master: master.clone(),
        node_name: "clash_bench_robot".into(),
        limit: Some(episodes),
        out: out.clone(),
        ..Default::default()
    };
    let spec = clash_agent::AgentSpec::new(clash_agent::AgentKind::Rsmp);
    let make = |c: Box<dyn clash_control::Controller>| clash_agent::make_planner_agent(&spec, c);
    let report = clash_ros::robot::run(
        cfg,
        "rsmp",
        &make,
        Arc::new(AtomicBool::new(false)),
        &|_, _, _| {},
    );
    interrupt.store(true, std::sync::atomic::Ordering::Relaxed);
    let sim_result = sim.join();
    let _ = std::fs::remove_dir_all(&out);
    let report = report.with_context(|| format!("the robot loop against {master}"))?;
    match sim_result {
        Ok(Ok(_)) => {}
        Ok(Err(e)) => return Err(e).context("the robot-sim thread"),
        Err(_) => anyhow::bail!("the robot-sim thread panicked"),
    }
    let l: &[DecisionLatency] = &report.latencies;
    let col = |f: fn(&DecisionLatency) -> f64| l.iter().map(f).collect::<Vec<f64>>();
    let mut rows = [
        ("scan in → goal out", col(|d| d.total_ms)),
        ("  waiting for the panorama and pose", col(|d| d.wait_ms)),
        (
            "  conversion (decode, 12 views, depth from scan)",
            col(|d| d.convert_ms),
        ),
        (
            "  planner (waypoints, map, RSMP) + publish",
            col(|d| d.plan_ms),
        ),
    ];
    let stats: Vec<(&str, f64, f64)> = rows
        .iter_mut()
        .map(|(w, v)| (*w, percentile(v, 0.5), percentile(v, 0.99)))
        .collect();
    let overhead = stats[0].1 / stats[3].1.max(1e-9);
    if json {
        let v: Vec<serde_json::Value> = stats
            .iter()
            .map(|(w, m, p)| serde_json::json!({"what": w.trim(), "median_ms": m, "p99_ms": p}))
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "master": master,
                "episodes": report.episodes,
                "decisions": l.len(),
                "rows": v,
                "total_over_planner": overhead,
            }))?
        );
        return Ok(());
    }
    println!(
        "{} decisions in {} episodes over the ROS master at {master}\n",
        l.len(),
        report.episodes
    );
    println!("| stage | median ms | p99 ms |\n|---|---:|---:|");
    for (w, m, p) in &stats {
        println!("| {w} | {m:.1} | {p:.1} |");
    }
    println!("\nscan in → goal out is {overhead:.2}× the planner's own time (median)");
    Ok(())
}

fn tempfile_dir() -> Result<std::path::PathBuf> {
    let d = std::env::temp_dir().join(format!("clash-bench-robot-{}", std::process::id()));
    std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    Ok(d)
}
