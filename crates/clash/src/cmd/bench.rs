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
        #[arg(long, default_value_t = 2.0, value_parser = crate::cmd::numeric::positive)]
        seconds: f64,
    },
    /// LiDAR waypoint predictor latency per scan (median, p99) at the default settings, with
    /// its K-means alone and scikit-learn's KMeans on the same points when Python has it.
    Waypoints {
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        /// Scans to time (from random poses in generated houses).
        #[arg(long, default_value_t = 300, value_parser = crate::cmd::numeric::at_least_one)]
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
        #[arg(long, default_value_t = 100, value_parser = crate::cmd::numeric::at_least_one)]
        iters: usize,
        /// Print the rows as JSON instead of the table.
        #[arg(long)]
        json: bool,
        /// Skip the PyTorch comparison (benches/duet_torch.py).
        #[arg(long)]
        no_python: bool,
    },
    /// The on-robot decision latency over a real ROS master (start `roscore` first): scan in →
    /// move_base goal out (median, p99), split into waiting, conversion and planning, on
    /// built-in val_unseen episodes served by an in-process robot-sim.
    Robot {
        /// ROS master (default: $ROS_MASTER_URI, else http://localhost:11311).
        #[arg(long)]
        ros_master: Option<String>,
        /// Episodes to run.
        #[arg(long, default_value_t = 10, value_parser = crate::cmd::numeric::at_least_one)]
        episodes: usize,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
    },
    /// The planner's optimiser step (batch 16, two half-batches on the two cores, AdamW) with
    /// the one-pass training kernels against candle's composed ops and candle-nn's AdamW, on
    /// the shipped planner and the teacher's decision steps, in one run.
    Train {
        /// Planner folder (default: the shipped models/rsmp-tiny).
        #[arg(long)]
        planner: Option<std::path::PathBuf>,
        /// The network to train: the planner's own (`planner`), or DUET's sizes (`base`:
        /// hidden 768, 12 heads, 2 panorama and 4 cross-modal layers) with random weights on
        /// the planner's features and dictionaries.
        #[arg(long, value_enum, default_value_t = crate::cmd::bench_train::Size::Planner)]
        size: crate::cmd::bench_train::Size,
        /// Dataset directory; the built-in default when left out.
        #[arg(long)]
        data: Option<std::path::PathBuf>,
        /// Train episodes the teacher rolls out for the buffer.
        #[arg(long, default_value_t = 60, value_parser = crate::cmd::numeric::at_least_one)]
        episodes: usize,
        /// Optimiser steps to time per implementation (after 3 untimed).
        #[arg(long, default_value_t = 40, value_parser = crate::cmd::numeric::at_least_one)]
        steps: usize,
        /// Print one JSON object instead of the table.
        #[arg(long)]
        json: bool,
        /// Skip the second run in a child process with candle's elementwise thread pool on
        /// (the thread setting's baseline).
        #[arg(long)]
        no_pool_baseline: bool,
        /// Skip the PyTorch comparison (benches/train_torch.py).
        #[arg(long)]
        no_python: bool,
    },
    /// The learned point-goal controller (DD-PPO) per low-level step: its front depth view,
    /// its forward pass, a whole step; the panorama-cut depth view as the baseline.
    Ddppo {
        /// Steps to time per row.
        #[arg(long, default_value_t = 300, value_parser = crate::cmd::numeric::at_least_one)]
        iters: usize,
        /// Checkpoint folder (default: the shipped models/ddppo-tiny).
        #[arg(long)]
        checkpoint: Option<std::path::PathBuf>,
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
        } => super::bench_waypoints::waypoints(json, scans, no_python),
        Command::Rsmp {
            iters,
            json,
            no_python,
        } => super::bench_rsmp::run(iters, json, no_python),
        Command::Robot {
            ros_master,
            episodes,
            json,
        } => super::bench_robot::run(ros_master, episodes, json),
        Command::Ddppo {
            iters,
            checkpoint,
            json,
        } => super::bench_ddppo::run(iters, checkpoint, json),
        Command::Train {
            planner,
            size,
            data,
            episodes,
            steps,
            json,
            no_pool_baseline,
            no_python,
        } => super::bench_train::run(super::bench_train::TrainArgs {
            planner,
            size,
            data,
            episodes,
            steps,
            json,
            no_pool_baseline,
            no_python,
        }),
    }
}

/// The benchmarks' house (seed 7) and a navigable start in its first room.
pub(crate) struct BenchScene {
    pub lib: Arc<SceneLibrary>,
    pub name: String,
    pub world: Arc<clash_world::World>,
    pub start: Pose,
}

pub(crate) fn bench_scene() -> Result<BenchScene> {
    let scene = generate_house("bench-000", 7, &HouseConfig::default());
    let name = scene.name.clone();
    let lib = Arc::new(SceneLibrary::from_scenes(vec![scene], Default::default()));
    let world = lib.get(&name)?;
    let c = world.scene.rooms[0].rect.center();
    let (i, j) =
        clash_world::geodesic::nearest_free_cell(&world.nav, glam::DVec2::new(c[0], c[1]), 5.0)
            .context("no navigable point")?;
    let p = world.nav.grid.centre(i, j);
    Ok(BenchScene {
        lib,
        name,
        world,
        start: Pose::new(Vec3::new(p.x, 0.0, p.y), 0.0),
    })
}

fn world(seconds: f64) -> Result<()> {
    let BenchScene {
        lib,
        name,
        world,
        start,
    } = bench_scene()?;
    let c = world.scene.rooms[0].rect.center();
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

/// A script shipped in `benches/`, from the working directory or the source tree.
pub(crate) fn find_script(name: &str) -> Option<std::path::PathBuf> {
    [
        std::path::PathBuf::from("benches").join(name),
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../benches")
            .join(name),
    ]
    .into_iter()
    .find(|p| p.is_file())
}

/// Run `python3 benches/<name> <arg>` and return its stdout; `None` (with the reason on
/// stderr, naming `what`) when the script, python3 or a package it needs is missing, or it
/// fails. A comparison column is optional; the bench's own rows are not.
pub(crate) fn run_script(name: &str, arg: &std::path::Path, what: &str) -> Option<Vec<u8>> {
    let Some(script) = find_script(name) else {
        tracing::warn!("{what} comparison skipped: benches/{name} not found");
        return None;
    };
    match std::process::Command::new("python3")
        .arg(&script)
        .arg(arg)
        .output()
    {
        Ok(o) if o.status.success() => Some(o.stdout),
        Ok(o) => {
            tracing::warn!(
                "{what} comparison skipped: {} failed: {}",
                script.display(),
                String::from_utf8_lossy(&o.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            );
            None
        }
        Err(e) => {
            tracing::warn!("{what} comparison skipped: python3 not runnable ({e})");
            None
        }
    }
}

/// The largest of `diffs`, NaN if any is NaN (`f32::max` would drop it and hide a broken
/// baseline).
pub(crate) fn worst(diffs: impl Iterator<Item = f32>) -> f32 {
    diffs.fold(0f32, |m, d| {
        if d.is_nan() || m.is_nan() {
            f32::NAN
        } else {
            m.max(d)
        }
    })
}
