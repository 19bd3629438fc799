//! `clash`: the command-line front end. Each subcommand is a thin layer over the libraries.

mod cmd;

use clash::{dataset, job, progress};

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "clash",
    version,
    about = "CLASH: collaborative large-small hierarchy for vision-and-language navigation in continuous environments"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate a dataset of the built-in world in the R2R-CE layout.
    Gen(cmd::gen::Args),
    /// Inspect episode files.
    Data {
        #[command(subcommand)]
        command: cmd::data::Command,
    },
    /// Run an agent on a split and measure it.
    Eval(Box<cmd::eval::Args>),
    /// Join the results of several runs (shards) into one.
    Merge(cmd::eval::MergeArgs),
    /// Write pictures of a scene: panorama, views, depth, LiDAR, top-down map.
    Render(cmd::render::Args),
    /// A run as a static site (index with metrics, sweep plot and a sortable episode table;
    /// one page per episode with the map and a step slider through the decisions).
    Report(cmd::report::Args),
    /// Train models on the built-in world.
    Train {
        #[command(subcommand)]
        command: cmd::train::Command,
    },
    /// How well a learned waypoint predictor covers the target waypoints.
    EvalWaypoints(cmd::train::EvalWaypointArgs),
    /// The point-goal controllers (tryout, slide, map, ddppo) on the same point goals of a
    /// split: success, SPL, collisions, actions.
    EvalPointnav(cmd::eval_pointnav::Args),
    /// Calibration records of RSMP: candidate probabilities and the teacher's action per
    /// decision step, on a calibration split.
    Calibrate(cmd::calibrate::Args),
    /// Does the planner read the instruction? Its agreement with the teacher on the teacher's
    /// states, with each episode's own and with another route's instruction.
    Probe(cmd::probe::Args),
    /// Export recorded data for other tools.
    Export {
        #[command(subcommand)]
        command: cmd::export::Command,
    },
    /// Studies that run several evaluations and print one comparison table.
    Study {
        #[command(subcommand)]
        command: cmd::study::Command,
    },
    /// The agent as a ROS 1 node: scan, pose and panorama in, move_base goals out; records
    /// the run in `clash eval`'s layout.
    Robot(Box<cmd::robot::RobotArgs>),
    /// The built-in world as a ROS 1 robot: a split's episodes served over the topics
    /// `clash robot` reads, with a move_base action server; scores each episode.
    RobotSim(cmd::robot::SimArgs),
    /// The shipped models: where each is found (`list`), a copy for an installed `clash`
    /// (`install`).
    Models {
        #[command(subcommand)]
        command: cmd::models::Command,
    },
    /// Benchmarks that print a table.
    Bench {
        #[command(subcommand)]
        command: cmd::bench::Command,
    },
}

impl Command {
    /// Whether the command makes one decision at a time (an agent on a robot, a latency
    /// benchmark), so candle's ops may split over the cores themselves. Every other command
    /// runs its parallel work (episodes, rollouts, half-batches) one per core, above candle.
    fn one_stream(&self) -> bool {
        use cmd::bench::Command as Bench;
        matches!(
            self,
            Command::Robot(_)
                | Command::Bench {
                    command: Bench::Rsmp { .. } | Bench::Robot { .. }
                }
        )
    }
}

fn main() {
    // Parsing starts no thread, so the variables below are still set before any pool starts.
    let cli = Cli::parse();
    // candle 0.11 sizes each CPU matmul with `num_cpus::get_physical()`, which parses
    // /proc/cpuinfo, unless RAYON_NUM_THREADS is set: ~8 % of a planner step under perf.
    // Setting it once to candle's own count (physical cores) keeps the threads and drops
    // the file reads; rayon's pool takes the same count (`--threads` sets it again before
    // any pool starts).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var(
            "RAYON_NUM_THREADS",
            candle_core::utils::get_num_threads().to_string(),
        );
    }
    // candle 0.11 splits every elementwise op of 64k values or more, and clash's few-row
    // matmuls (`clash_nn::rows_gemm`), over its barrier pool of spinning workers, sized by
    // CANDLE_NUM_THREADS. Where clash runs its parallel work a level above candle's ops, one
    // per core, both workers queued for that one pool: training steps took 15-25 % longer
    // with it (the note of issue 11); there one thread, unless set. A one-stream command
    // keeps the pool: with one thread the `base` instruction memory took 53 ms instead of
    // 35 ms and the decision step 113 ms instead of 64 ms (issue 40).
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() && !cli.command.one_stream() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("CLASH_LOG").unwrap_or_else(|_| {
                tracing_subscriber::EnvFilter::new("info,roslibrust_ros1=warn")
            }),
        )
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let result = match cli.command {
        Command::Gen(a) => cmd::gen::run(a),
        Command::Data { command } => cmd::data::run(command),
        Command::Eval(a) => cmd::eval::run(*a),
        Command::Robot(a) => cmd::robot::robot(*a),
        Command::RobotSim(a) => cmd::robot::robot_sim(a),
        Command::Merge(a) => cmd::eval::merge(a),
        Command::Render(a) => cmd::render::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Bench { command } => cmd::bench::run(command),
        Command::Models { command } => cmd::models::run(command),
        Command::Calibrate(a) => cmd::calibrate::run(a),
        Command::Probe(a) => cmd::probe::run(a),
        Command::Study { command } => cmd::study::run(command),
        Command::Export { command } => cmd::export::run(command),
        Command::Train { command } => cmd::train::run(command),
        Command::EvalWaypoints(a) => cmd::train::eval_waypoints(a),
        Command::EvalPointnav(a) => cmd::eval_pointnav::run(a),
    };
    if let Err(e) = result {
        eprintln!("error: {}", error_text(&e));
        std::process::exit(1);
    }
}

/// The error and its causes joined by `: `, leaving out a cause whose text the message already
/// holds (errors such as `{path}: {source}` print their source themselves; `{:#}` printed the
/// OS error twice).
fn error_text(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}
