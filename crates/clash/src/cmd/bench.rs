use anyhow::Result;

pub(crate) use clash_train::rsmp::bench_infer::percentile;

/// Median and p99 (ms) of `iters` calls of `f` after a warm-up call (the library's, for the
/// command line's own errors).
pub(crate) fn time_ms(iters: usize, f: impl FnMut() -> Result<()>) -> Result<(f64, f64)> {
    clash_train::rsmp::bench_infer::time_ms(iters, f)
}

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

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::World { seconds } => super::bench_world::world(seconds),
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
