//! `clash bench waypoints`: the LiDAR predictor per scan, against scikit-learn's K-means on
//! the same points when `python3` has it.

use super::bench::percentile;
use anyhow::Result;
use clash_core::{ActionConfig, Pose, SensorConfig, Vec3};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::{SceneLibrary, WorldEnv};
use std::sync::Arc;
use std::time::Instant;

pub(crate) fn waypoints(json: bool, scans: usize, no_python: bool) -> Result<()> {
    use clash_waypoints::lidar::{
        kmeans_grid, kmeans_soa, LidarConfig, LidarWaypointPredictor, StageTimes,
    };
    let cfg = LidarConfig::default();
    let pred = LidarWaypointPredictor::new(cfg)?;
    let houses: Vec<_> = (0..5)
        .map(|s| generate_house(&format!("bench-{s}"), 100 + s, &HouseConfig::default()))
        .collect();
    let names: Vec<String> = houses.iter().map(|h| h.name.clone()).collect();
    let lib = Arc::new(SceneLibrary::from_scenes(houses, Default::default()));
    let mut full = Vec::new();
    let mut km = Vec::new();
    let mut km_same = Vec::new();
    let mut km_metre = Vec::new();
    let half = cfg.grid_cells as f64 * cfg.resolution_m / 2.0;
    let mut stages: Vec<StageTimes> = Vec::new();
    let mut sets: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut k: u64 = 1;
    let mut rnd = || {
        k = k
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (k >> 11) as f64 / (1u64 << 53) as f64
    };
    while full.len() < scans {
        let name = &names[full.len() % names.len()];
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
        let t = Instant::now();
        let out = pred.predict(&scan, &pose)?;
        full.push(t.elapsed().as_secs_f64() * 1000.0);
        stages.push(pred.predict_profiled(&scan, &pose)?.1);
        if !out.points.is_empty() {
            let xs: Vec<f64> = out.points.iter().map(|p| p.0).collect();
            let ys: Vec<f64> = out.points.iter().map(|p| p.1).collect();
            // The cells' indices back from their centres (exact: centres of cells).
            let index = |x: f64| ((x + half) / cfg.resolution_m - 0.5).round() as u32;
            let cols: Vec<u32> = xs.iter().map(|&x| index(x)).collect();
            let rows: Vec<u32> = ys.iter().map(|&y| index(y)).collect();
            let t = Instant::now();
            let _ = kmeans_grid(
                &cols,
                &rows,
                cfg.resolution_m,
                half,
                cfg.clusters,
                cfg.max_iterations,
                cfg.tolerance_m,
                cfg.seed,
            );
            km.push(t.elapsed().as_secs_f64() * 1000.0);
            let t = Instant::now();
            let _ = kmeans_soa(
                &xs,
                &ys,
                cfg.clusters,
                cfg.max_iterations,
                cfg.tolerance_m,
                cfg.seed,
            );
            km_metre.push(t.elapsed().as_secs_f64() * 1000.0);
            if sets.len() < 100 {
                sets.push(out.points.iter().map(|p| [p.0, p.1]).collect());
                km_same.push(*km.last().unwrap_or(&0.0));
            }
        }
    }
    full.sort_by(f64::total_cmp);
    km.sort_by(f64::total_cmp);
    km_same.sort_by(f64::total_cmp);
    km_metre.sort_by(f64::total_cmp);
    let sklearn = if no_python {
        None
    } else {
        sklearn_kmeans(&sets, cfg.clusters, cfg.max_iterations)
    };
    let stage = |f: fn(&StageTimes) -> f64| {
        let mut v: Vec<f64> = stages.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        percentile(&v, 0.5)
    };
    let stage_rows: [(&str, &str, f64); 7] = [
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
    ];
    let report = serde_json::json!({
        "stages_median": stage_rows.iter().map(|(k, _, v)| (k.to_string(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
        "scans": full.len(),
        "lidar_median_ms": percentile(&full, 0.5),
        "lidar_p99_ms": percentile(&full, 0.99),
        "kmeans_median_ms": percentile(&km, 0.5),
        "kmeans_p99_ms": percentile(&km, 0.99),
        "kmeans_metre_median_ms": percentile(&km_metre, 0.5),
        "kmeans_metre_p99_ms": percentile(&km_metre, 0.99),
        "sklearn_kmeans_median_ms": sklearn.as_ref().and_then(|s| s.get("sklearn_kmeans_median_ms").cloned()),
        "sklearn_kmeans_p99_ms": sklearn.as_ref().and_then(|s| s.get("sklearn_kmeans_p99_ms").cloned()),
        "sklearn_version": sklearn.as_ref().and_then(|s| s.get("sklearn_version").cloned()),
        "opencv_kmeans_median_ms": sklearn.as_ref().and_then(|s| s.get("opencv_kmeans_median_ms").cloned()),
        "opencv_kmeans_p99_ms": sklearn.as_ref().and_then(|s| s.get("opencv_kmeans_p99_ms").cloned()),
        "opencv_version": sklearn.as_ref().and_then(|s| s.get("opencv_version").cloned()),
        "sklearn_sets": sets.len(),
        "kmeans_same_sets_median_ms": percentile(&km_same, 0.5),
    });
    if json {
        println!("{report}");
        return Ok(());
    }
    println!("| measurement (one thread, {} scans, K = {}, 120×120 at 0.05 m) | median ms | p99 ms |\n|---|---:|---:|", full.len(), cfg.clusters);
    println!(
        "| LiDAR predictor, whole (cost map, EDT, flood fill, K-means, filter) | {:.3} | {:.3} |",
        percentile(&full, 0.5),
        percentile(&full, 0.99)
    );
    println!(
        "| its K-means alone (`kmeans_grid`) | {:.3} | {:.3} |",
        percentile(&km, 0.5),
        percentile(&km, 0.99)
    );
    println!(
        "| the same K-means in metres (`kmeans_soa`, the previous one) | {:.3} | {:.3} |",
        percentile(&km_metre, 0.5),
        percentile(&km_metre, 0.99)
    );
    println!("\n| stage (median over scans) | value |\n|---|---:|");
    for (_, what, v) in &stage_rows {
        println!("| {what} | {v:.3} |");
    }
    println!();
    let ours = percentile(&km_same, 0.5);
    let mut ratios = Vec::new();
    for (lib, key) in [("scikit-learn", "sklearn"), ("OpenCV", "opencv")] {
        match (
            report[format!("{key}_kmeans_median_ms")].as_f64(),
            report[format!("{key}_kmeans_p99_ms")].as_f64(),
        ) {
            (Some(m), Some(p)) => {
                println!(
                    "| {lib} {} K-means on the same points ({} sets, one thread) | {m:.3} | {p:.3} |",
                    report[format!("{key}_version")].as_str().unwrap_or("?"),
                    sets.len()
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
            percentile(&km_same, 0.99)
        );
        for (lib, r) in ratios {
            println!("\nK-means speed-up over {lib} on the same sets (median): {r:.1}×");
        }
    }
    Ok(())
}

/// Run `benches/kmeans_sklearn.py` on the point sets; `None` when Python or sklearn is missing.
fn sklearn_kmeans(sets: &[Vec<[f64; 2]>], k: usize, max_iter: usize) -> Option<serde_json::Value> {
    let dir = tempfile::tempdir().ok()?;
    let input = dir.path().join("points.json");
    std::fs::write(
        &input,
        serde_json::json!({"k": k, "max_iter": max_iter, "point_sets": sets}).to_string(),
    )
    .ok()?;
    let out = super::bench::run_script("kmeans_sklearn.py", &input, "scikit-learn")?;
    serde_json::from_slice(&out).ok()
}
