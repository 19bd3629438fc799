use anyhow::{Context, Result};
use clash_core::{Action, ActionConfig, Environment, Pose, SensorConfig, Vec3};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::{SceneLibrary, WorldEnv};
use std::sync::Arc;
use std::time::Instant;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Steps/s, panoramas/s (default and small resolution), LiDAR scans/s, distance fields/s,
    /// on one thread.
    World {
        /// Seconds per measurement.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
    /// LiDAR waypoint predictor latency per scan (median, p99) at the default settings, with
    /// its K-means alone and scikit-learn's KMeans on the same points when Python has it.
    Waypoints {
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        /// Scans to time (from random poses in generated houses).
        #[arg(long, default_value_t = 300)]
        scans: usize,
        /// Skip the scikit-learn comparison.
        #[arg(long)]
        no_python: bool,
    },
    /// RSMP forward latency per decision step (median, p99) for the `tiny` and `base`
    /// configs on CPU, with random weights at typical sizes; plus the shipped planner's
    /// whole decision (view CNN + network) and its instruction encoding.
    Rsmp {
        /// Forward passes to time per row.
        #[arg(long, default_value_t = 100)]
        iters: usize,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
}

fn rate(seconds: f64, mut f: impl FnMut() -> Result<()>) -> Result<(f64, usize)> {
    // Warm up once, then count calls for `seconds`.
    f()?;
    let t = Instant::now();
    let mut n = 0;
    while t.elapsed().as_secs_f64() < seconds {
        f()?;
        n += 1;
    }
    Ok((n as f64 / t.elapsed().as_secs_f64(), n))
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::World { seconds } => world(seconds),
        Command::Waypoints {
            json,
            scans,
            no_python,
        } => waypoints(json, scans, no_python),
        Command::Rsmp { iters, json } => super::bench_rsmp::run(iters, json),
    }
}

fn world(seconds: f64) -> Result<()> {
    let scene = generate_house("bench-000", 7, &HouseConfig::default());
    let name = scene.name.clone();
    let lib = Arc::new(SceneLibrary::from_scenes(vec![scene], Default::default()));
    let world = lib.get(&name)?;
    let c = world.scene.rooms[0].rect.center();
    let (i, j) =
        clash_world::geodesic::nearest_free_cell(&world.nav, glam::DVec2::new(c[0], c[1]), 5.0)
            .context("no navigable point")?;
    let p = world.nav.grid.centre(i, j);
    let start = Pose::new(Vec3::new(p.x, 0.0, p.y), 0.0);
    let mut rows: Vec<(String, f64, usize)> = Vec::new();

    let mut env = WorldEnv::new(
        lib.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    env.place(&name, start)?;
    let mut k = 0u64;
    let (r, n) = rate(seconds, || {
        k = k
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let a = match (k >> 33) % 4 {
            0 | 1 => Action::MoveForward,
            2 => Action::TurnLeft,
            _ => Action::TurnRight,
        };
        env.step(a)?;
        Ok(())
    })?;
    rows.push(("steps/s (move + turn, sliding)".into(), r, n));

    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("thread pool")?;
    for (label, rgb, depth) in [
        ("default: RGB 224², depth 256²", 224, 256),
        ("small: RGB 64², depth 64²", 64, 64),
    ] {
        let sensors = SensorConfig {
            rgb_size_px: rgb,
            depth_size_px: depth,
            ..Default::default()
        };
        let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
        env.place(&name, start)?;
        let (r, n) = one.install(|| {
            rate(seconds, || {
                env.render_panorama()?;
                Ok(())
            })
        })?;
        rows.push((format!("panoramas/s, 12 views, {label}"), r, n));
        let (r, n) = rate(seconds, || {
            env.render_panorama()?;
            Ok(())
        })?;
        rows.push((
            format!(
                "panoramas/s, 12 views, {label}, views in parallel on {} threads",
                rayon::current_num_threads()
            ),
            r,
            n,
        ));
    }
    let env2 = {
        let mut e = WorldEnv::new(
            lib.clone(),
            SensorConfig::default(),
            ActionConfig::default(),
        );
        e.place(&name, start)?;
        e
    };
    let (r, n) = rate(seconds, || {
        env2.render_lidar()?;
        Ok(())
    })?;
    rows.push(("LiDAR scans/s (360 rays)".into(), r, n));
    let far = world
        .scene
        .rooms
        .last()
        .map(|r| r.rect.center())
        .unwrap_or(c);
    let (r, n) = rate(seconds, || {
        clash_world::geodesic::DistanceField::compute(&world.nav, glam::DVec2::new(far[0], far[1]))
            .context("no field")?;
        Ok(())
    })?;
    rows.push((
        format!(
            "distance fields/s ({}×{} grid)",
            world.nav.grid.nx, world.nav.grid.nz
        ),
        r,
        n,
    ));

    println!("| measurement (one thread unless said) | rate | samples |\n|---|---:|---:|");
    for (label, r, n) in rows {
        println!("| {label} | {r:.1} | {n} |");
    }
    Ok(())
}

pub(crate) fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((q * sorted.len() as f64) as usize).min(sorted.len().saturating_sub(1))]
}

fn waypoints(json: bool, scans: usize, no_python: bool) -> Result<()> {
    use clash_waypoints::lidar::{kmeans, LidarConfig, LidarWaypointPredictor};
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
        if !out.points.is_empty() {
            let t = Instant::now();
            let _ = kmeans(
                &out.points,
                cfg.clusters,
                cfg.max_iterations,
                cfg.tolerance_m,
                cfg.seed,
            );
            km.push(t.elapsed().as_secs_f64() * 1000.0);
            if sets.len() < 100 {
                sets.push(out.points.iter().map(|p| [p.0, p.1]).collect());
                km_same.push(*km.last().unwrap_or(&0.0));
            }
        }
    }
    full.sort_by(f64::total_cmp);
    km.sort_by(f64::total_cmp);
    km_same.sort_by(f64::total_cmp);
    let sklearn = if no_python {
        None
    } else {
        sklearn_kmeans(&sets, cfg.clusters, cfg.max_iterations)
    };
    let report = serde_json::json!({
        "scans": full.len(),
        "lidar_median_ms": percentile(&full, 0.5),
        "lidar_p99_ms": percentile(&full, 0.99),
        "kmeans_median_ms": percentile(&km, 0.5),
        "kmeans_p99_ms": percentile(&km, 0.99),
        "sklearn_kmeans_median_ms": sklearn.as_ref().and_then(|s| s.get("sklearn_kmeans_median_ms").cloned()),
        "sklearn_kmeans_p99_ms": sklearn.as_ref().and_then(|s| s.get("sklearn_kmeans_p99_ms").cloned()),
        "sklearn_version": sklearn.as_ref().and_then(|s| s.get("sklearn_version").cloned()),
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
        "| its K-means alone | {:.3} | {:.3} |",
        percentile(&km, 0.5),
        percentile(&km, 0.99)
    );
    match (report["sklearn_kmeans_median_ms"].as_f64(), report["sklearn_kmeans_p99_ms"].as_f64()) {
        (Some(m), Some(p)) => {
            println!("| scikit-learn {} KMeans on the same points ({} sets) | {m:.3} | {p:.3} |", report["sklearn_version"].as_str().unwrap_or("?"), sets.len());
            let ours = percentile(&km_same, 0.5);
            println!("| clash K-means on those same sets | {ours:.3} | {:.3} |", percentile(&km_same, 0.99));
            println!("\nK-means speed-up over scikit-learn on the same sets (median): {:.1}×", m / ours.max(1e-9));
        }
        _ => println!("| scikit-learn KMeans | not run (python3 with scikit-learn not found, or --no-python) | |"),
    }
    Ok(())
}

/// Run `benches/kmeans_sklearn.py` on the point sets; `None` when Python or sklearn is missing.
fn sklearn_kmeans(sets: &[Vec<[f64; 2]>], k: usize, max_iter: usize) -> Option<serde_json::Value> {
    let script = [
        std::path::PathBuf::from("benches/kmeans_sklearn.py"),
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../benches/kmeans_sklearn.py"),
    ]
    .into_iter()
    .find(|p| p.is_file())?;
    let dir = std::env::temp_dir().join(format!("clash-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).ok()?;
    let input = dir.join("points.json");
    std::fs::write(
        &input,
        serde_json::json!({"k": k, "max_iter": max_iter, "point_sets": sets}).to_string(),
    )
    .ok()?;
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(&input)
        .output();
    let _ = std::fs::remove_dir_all(&dir);
    let out = out.ok()?;
    if !out.status.success() {
        tracing::warn!(
            "scikit-learn comparison skipped: {}",
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}
