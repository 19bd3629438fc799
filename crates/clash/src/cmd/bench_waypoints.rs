//! `clash bench waypoints`: the LiDAR predictor per scan, against scikit-learn's K-means on
//! the same points when `python3` has it.

use super::bench::percentile;
use super::bench_sklearn::{sklearn_kmeans, BaselineReport};
use anyhow::Result;
use clash_core::{ActionConfig, Pose, SensorConfig, Vec3};
use clash_waypoints::lidar::{
    kmeans_grid, kmeans_soa, LidarConfig, LidarPrediction, LidarWaypointPredictor, StageTimes,
};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::{SceneLibrary, WorldEnv};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

/// Point sets handed to the Python baselines (the first scans').
const BASELINE_SETS: usize = 100;

/// Per-scan times (ms, sorted once measured) and what the baselines get.
#[derive(Default)]
struct Timings {
    /// The whole predictor.
    full: Vec<f64>,
    /// Its K-means alone, on every scan and on the baselines' sets.
    km: Vec<f64>,
    km_same: Vec<f64>,
    /// The metre K-means it replaced, on the same sets.
    km_metre: Vec<f64>,
    stages: Vec<StageTimes>,
    sets: Vec<Vec<[f64; 2]>>,
}

/// `--json`'s object (fields in the alphabetical order it has always had).
#[derive(Serialize)]
struct Report {
    kmeans_median_ms: f64,
    kmeans_metre_median_ms: f64,
    kmeans_metre_p99_ms: f64,
    kmeans_p99_ms: f64,
    kmeans_same_sets_median_ms: f64,
    lidar_median_ms: f64,
    lidar_p99_ms: f64,
    opencv_kmeans_median_ms: Option<f64>,
    opencv_kmeans_p99_ms: Option<f64>,
    opencv_version: Option<String>,
    scans: usize,
    sklearn_kmeans_median_ms: Option<f64>,
    sklearn_kmeans_p99_ms: Option<f64>,
    sklearn_sets: usize,
    sklearn_version: Option<String>,
    stages_median: BTreeMap<String, f64>,
}

pub(crate) fn waypoints(json: bool, scans: usize, no_python: bool) -> Result<()> {
    let cfg = LidarConfig::default();
    let t = measure(&cfg, scans)?;
    let base = if no_python {
        BaselineReport::default()
    } else {
        sklearn_kmeans(&t.sets, cfg.clusters, cfg.max_iterations)?
    };
    let stage_rows = stage_rows(&t.stages);
    let report = Report {
        kmeans_median_ms: percentile(&t.km, 0.5),
        kmeans_metre_median_ms: percentile(&t.km_metre, 0.5),
        kmeans_metre_p99_ms: percentile(&t.km_metre, 0.99),
        kmeans_p99_ms: percentile(&t.km, 0.99),
        kmeans_same_sets_median_ms: percentile(&t.km_same, 0.5),
        lidar_median_ms: percentile(&t.full, 0.5),
        lidar_p99_ms: percentile(&t.full, 0.99),
        opencv_kmeans_median_ms: base.opencv_kmeans_median_ms,
        opencv_kmeans_p99_ms: base.opencv_kmeans_p99_ms,
        opencv_version: base.opencv_version.clone(),
        scans: t.full.len(),
        sklearn_kmeans_median_ms: base.sklearn_kmeans_median_ms,
        sklearn_kmeans_p99_ms: base.sklearn_kmeans_p99_ms,
        sklearn_sets: t.sets.len(),
        sklearn_version: base.sklearn_version.clone(),
        stages_median: stage_rows
            .iter()
            .map(|(k, _, v)| (k.to_string(), *v))
            .collect(),
    };
    if json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    print_tables(&cfg, &t, &stage_rows, &base);
    Ok(())
}

/// Time the predictor and its K-means on `scans` LiDAR scans from random navigable poses in
/// five generated houses (a fixed generator, so every run sees the same scans).
fn measure(cfg: &LidarConfig, scans: usize) -> Result<Timings> {
    let pred = LidarWaypointPredictor::new(*cfg)?;
    let houses: Vec<_> = (0..5)
        .map(|s| generate_house(&format!("bench-{s}"), 100 + s, &HouseConfig::default()))
        .collect();
    let names: Vec<String> = houses.iter().map(|h| h.name.clone()).collect();
    let lib = Arc::new(SceneLibrary::from_scenes(houses, Default::default()));
    let mut t = Timings::default();
    let mut k: u64 = 1;
    let mut rnd = || {
        k = k
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (k >> 11) as f64 / (1u64 << 53) as f64
    };
    while t.full.len() < scans {
        let name = &names[t.full.len() % names.len()];
        let world = lib.get(name)?;
        let fp = world.scene.footprint;
        let p = glam::DVec2::new(
            fp.min[0] + rnd() * fp.width(),
            fp.min[1] + rnd() * fp.depth(),
        );
        if !world.nav.is_navigable(p) {
            continue;
        }
        let pose = Pose::new(Vec3::new(p.x, 0.0, p.y), rnd() * std::f64::consts::TAU);
        let mut env = WorldEnv::new(
            lib.clone(),
            SensorConfig::default(),
            ActionConfig::default(),
        );
        env.place(name, pose)?;
        let scan = env.render_lidar()?;
        let start = Instant::now();
        let out = pred.predict(&scan, &pose)?;
        t.full.push(start.elapsed().as_secs_f64() * 1000.0);
        t.stages.push(pred.predict_profiled(&scan, &pose)?.1);
        if !out.points.is_empty() {
            time_kmeans(cfg, &out, &mut t);
        }
    }
    for v in [&mut t.full, &mut t.km, &mut t.km_same, &mut t.km_metre] {
        v.sort_by(f64::total_cmp);
    }
    Ok(t)
}

/// Both K-means on the points the predictor clustered.
fn time_kmeans(cfg: &LidarConfig, out: &LidarPrediction, t: &mut Timings) {
    let half = cfg.grid_cells as f64 * cfg.resolution_m / 2.0;
    let xs: Vec<f64> = out.points.iter().map(|p| p.0).collect();
    let ys: Vec<f64> = out.points.iter().map(|p| p.1).collect();
    // The cells' indices back from their centres (exact: centres of cells).
    let index = |x: f64| ((x + half) / cfg.resolution_m - 0.5).round() as u32;
    let cols: Vec<u32> = xs.iter().map(|&x| index(x)).collect();
    let rows: Vec<u32> = ys.iter().map(|&y| index(y)).collect();
    let start = Instant::now();
    std::hint::black_box(kmeans_grid(
        &cols,
        &rows,
        cfg.resolution_m,
        half,
        cfg.clusters,
        cfg.max_iterations,
        cfg.tolerance_m,
        cfg.seed,
    ));
    let grid_ms = start.elapsed().as_secs_f64() * 1000.0;
    t.km.push(grid_ms);
    let start = Instant::now();
    std::hint::black_box(kmeans_soa(
        &xs,
        &ys,
        cfg.clusters,
        cfg.max_iterations,
        cfg.tolerance_m,
        cfg.seed,
    ));
    t.km_metre.push(start.elapsed().as_secs_f64() * 1000.0);
    if t.sets.len() < BASELINE_SETS {
        t.sets.push(out.points.iter().map(|p| [p.0, p.1]).collect());
        t.km_same.push(grid_ms);
    }
}

/// Each stage's median over the scans: (JSON key, what it is, value).
fn stage_rows(stages: &[StageTimes]) -> [(&'static str, &'static str, f64); 7] {
    let stage = |f: fn(&StageTimes) -> f64| {
        let mut v: Vec<f64> = stages.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        percentile(&v, 0.5)
    };
    [
        (
            "rays_ms",
            "ray casting into the cost map",
            stage(|s| s.rays_ms),
        ),
        (
            "distance_ms",
            "distance transform",
            stage(|s| s.distance_ms),
        ),
        (
            "flood_ms",
            "navigability, flood fill, point list",
            stage(|s| s.flood_ms),
        ),
        ("kmeans_ms", "K-means", stage(|s| s.kmeans_ms)),
        (
            "select_ms",
            "snap, score, filter centres",
            stage(|s| s.select_ms),
        ),
        (
            "points",
            "points clustered (count)",
            stage(|s| s.points as f64),
        ),
        (
            "kmeans_iterations",
            "Lloyd iterations (count)",
            stage(|s| s.kmeans_iterations as f64),
        ),
    ]
}

fn print_tables(
    cfg: &LidarConfig,
    t: &Timings,
    stage_rows: &[(&str, &str, f64)],
    base: &BaselineReport,
) {
    let row = |what: &str, v: &[f64]| {
        println!(
            "| {what} | {:.3} | {:.3} |",
            percentile(v, 0.5),
            percentile(v, 0.99)
        )
    };
    println!("| measurement (one thread, {} scans, K = {}, 120×120 at 0.05 m) | median ms | p99 ms |\n|---|---:|---:|", t.full.len(), cfg.clusters);
    row(
        "LiDAR predictor, whole (cost map, EDT, flood fill, K-means, filter)",
        &t.full,
    );
    row("its K-means alone (`kmeans_grid`)", &t.km);
    row(
        "the same K-means in metres (`kmeans_soa`, the previous one)",
        &t.km_metre,
    );
    println!("\n| stage (median over scans) | value |\n|---|---:|");
    for (_, what, v) in stage_rows {
        println!("| {what} | {v:.3} |");
    }
    println!();
    let ours = percentile(&t.km_same, 0.5);
    let mut ratios = Vec::new();
    let libs = [
        (
            "scikit-learn",
            base.sklearn_kmeans_median_ms,
            base.sklearn_kmeans_p99_ms,
            &base.sklearn_version,
        ),
        (
            "OpenCV",
            base.opencv_kmeans_median_ms,
            base.opencv_kmeans_p99_ms,
            &base.opencv_version,
        ),
    ];
    for (lib, median, p99, version) in libs {
        match (median, p99) {
            (Some(m), Some(p)) => {
                println!(
                    "| {lib} {} K-means on the same points ({} sets, one thread) | {m:.3} | {p:.3} |",
                    version.as_deref().unwrap_or("?"),
                    t.sets.len()
                );
                ratios.push((lib, m / ours.max(1e-9)));
            }
            _ => println!(
                "| {lib} K-means | not run (python3 with it not found, or --no-python) | |"
            ),
        }
    }
    if !ratios.is_empty() {
        println!(
            "| clash K-means on those same sets | {ours:.3} | {:.3} |",
            percentile(&t.km_same, 0.99)
        );
        for (lib, r) in ratios {
            println!("\nK-means speed-up over {lib} on the same sets (median): {r:.1}×");
        }
    }
}
