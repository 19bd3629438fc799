//! `clash robot` (the agent as a ROS 1 node) and `clash robot-sim` (the built-in world as a
//! ROS 1 robot). Both live in `clash-ros`; this parses arguments and prints.

use crate::dataset::ensure_builtin;
use anyhow::{bail, Context, Result};
use clash_agent::{AgentKind, AgentSpec};
use clash_control::ControllerKind;
use clash_core::{ActionConfig, SensorConfig};
use clash_data::Dataset;
use clash_eval::markdown_table;
use clash_ros::robot::{PoseSource, RobotConfig};
use clash_ros::sim::{SimConfig, SimFaults};
use clash_world::{SceneLibrary, WorldEnv};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// The agents `clash robot` runs: those that act from the robot's sensors alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotAgent {
    /// LiDAR waypoints → map → RSMP.
    Rsmp,
    /// RSMP + UCM + the large reasoner at `--rlmr URL`.
    Clash,
}

#[derive(clap::Args, Clone)]
pub struct RobotArgs {
    /// Run directory: episodes.jsonl, decisions.jsonl, summary.json, run.json.
    #[arg(long)]
    out: PathBuf,
    /// Stop after N episodes.
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    limit: Option<usize>,
    #[arg(long, value_enum, default_value_t = RobotAgent::Rsmp)]
    agent: RobotAgent,
    /// RSMP planner checkpoint folder (default: the shipped models/rsmp-tiny).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// ROS master (default: $ROS_MASTER_URI, else http://localhost:11311).
    #[arg(long)]
    ros_master: Option<String>,
    /// Run one episode with this instruction instead of waiting for one on the topics.
    #[arg(long)]
    instruction: Option<String>,
    /// Where the pose comes from.
    #[arg(long, value_enum, default_value_t = PoseSource::Tf)]
    pose_source: PoseSource,
    #[arg(long, default_value = "/scan")]
    scan_topic: String,
    #[arg(long, default_value = "/camera/panorama")]
    panorama_topic: String,
    #[arg(long, default_value = "/odom")]
    odom_topic: String,
    /// The move_base action namespace.
    #[arg(long, default_value = "/move_base")]
    move_base: String,
    #[arg(long, default_value = "map")]
    map_frame: String,
    #[arg(long, default_value = "odom")]
    odom_frame: String,
    #[arg(long, default_value = "base_link")]
    base_frame: String,
    /// Camera height above the floor (the depth-from-LiDAR extrusion; the paper's robot: 1.5 m).
    #[arg(long, default_value_t = 1.25, value_parser = crate::cmd::numeric::positive)]
    camera_height: f64,
    /// Ceiling height above the floor (the depth-from-LiDAR extrusion).
    #[arg(long, default_value_t = 2.6, value_parser = crate::cmd::numeric::positive)]
    ceiling_height: f64,
    /// Hold this long for fresh sensor readings, then give up (seconds).
    #[arg(long, default_value_t = 10.0, value_parser = crate::cmd::numeric::seconds)]
    sensor_timeout_s: f64,
    /// Cancel a move_base goal without a result after this long, and decide again (seconds).
    #[arg(long, default_value_t = 120.0, value_parser = crate::cmd::numeric::seconds)]
    goal_timeout_s: f64,
    /// Wait this long for a robot-sim's score of each episode (seconds).
    #[arg(long, default_value_t = 10.0, value_parser = crate::cmd::numeric::seconds)]
    score_wait_s: f64,
    /// Wait this long for the next episode (seconds).
    #[arg(long, default_value_t = 120.0, value_parser = crate::cmd::numeric::seconds)]
    episode_wait_s: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    rlmr: super::rlmr_args::RlmrArgs,
}

pub fn robot(a: RobotArgs) -> Result<()> {
    let kind = match a.agent {
        RobotAgent::Rsmp => AgentKind::Rsmp,
        RobotAgent::Clash => AgentKind::Clash,
    };
    let mut spec = AgentSpec::new(kind);
    spec.checkpoint = a.checkpoint.clone();
    if kind == AgentKind::Clash {
        if a.rlmr.reasoner.rlmr == "simulated" {
            bail!("--agent clash on a robot needs --rlmr URL (an OpenAI-compatible server): the simulated reasoner reads the simulator's geodesics, which a robot does not have");
        }
        spec.rlmr = a.rlmr.spec(&spec.planner_dir())?;
    }
    // Load the planner before connecting, so a missing checkpoint is said first.
    clash_agent::make_planner_agent(&spec, Box::new(clash_control::tryout::Tryout))?;
    let mut cfg = RobotConfig {
        master: clash_ros::resolve_master(a.ros_master.as_deref()),
        pose_source: a.pose_source,
        sensor_timeout_s: a.sensor_timeout_s,
        goal_timeout_s: a.goal_timeout_s,
        score_wait_s: a.score_wait_s,
        episode_wait_s: a.episode_wait_s,
        instruction: a.instruction.clone(),
        limit: a.limit,
        out: a.out.clone(),
        seed: a.seed,
        ..Default::default()
    };
    cfg.topics.scan = a.scan_topic.clone();
    cfg.topics.panorama = a.panorama_topic.clone();
    cfg.topics.odom = a.odom_topic.clone();
    cfg.topics.move_base = a.move_base.clone();
    cfg.frames.map = a.map_frame.clone();
    cfg.frames.odom = a.odom_frame.clone();
    cfg.frames.base = a.base_frame.clone();
    cfg.cut.depth.camera_height_m = a.camera_height;
    cfg.cut.depth.ceiling_height_m = a.ceiling_height;
    // The summary adds the parts: `rsmp[lidar,move_base]`.
    let label = match a.agent {
        RobotAgent::Rsmp => "rsmp",
        RobotAgent::Clash => "clash",
    };
    let interrupt = Arc::new(AtomicBool::new(false));
    let make = |c: Box<dyn clash_control::Controller>| clash_agent::make_planner_agent(&spec, c);
    let report =
        clash_ros::robot::run(
            cfg,
            label,
            &make,
            interrupt,
            &|done, total, what| match total {
                Some(t) => eprintln!("[{}/{t}] {what}", done + 1),
                None => eprintln!("[{}] {what}", done + 1),
            },
        )?;
    if let Some(s) = &report.summary {
        println!("{}", markdown_table(&[s]));
    }
    println!(
        "ran {} episodes over ROS ({} scored by a robot-sim){}; results in {}",
        report.episodes,
        report.scored,
        if report.interrupted {
            ", interrupted"
        } else {
            ""
        },
        a.out.display()
    );
    if report.interrupted {
        std::process::exit(130);
    }
    Ok(())
}

#[derive(clap::Args, Clone)]
pub struct SimArgs {
    /// Dataset directory in the R2R-CE layout; the built-in default dataset when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    #[arg(long)]
    split: String,
    /// Serve only the first N episodes of the split, in file order.
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    limit: Option<usize>,
    /// ROS master (default: $ROS_MASTER_URI, else http://localhost:11311).
    #[arg(long)]
    ros_master: Option<String>,
    /// The controller that executes move_base goals (the map controller: the stand-in for
    /// SLAM + move_base).
    #[arg(long, value_enum, default_value_t = ControllerKind::Map)]
    controller: ControllerKind,
    /// Width of the published equirectangular panorama (height = width / 2).
    #[arg(long, default_value_t = 1024, value_parser = crate::cmd::numeric::at_least_one)]
    panorama_width: usize,
    #[arg(long, default_value_t = 500, value_parser = crate::cmd::numeric::at_least_one)]
    max_steps: usize,
    #[arg(long, default_value_t = 3.0, value_parser = crate::cmd::numeric::positive)]
    success_distance: f64,
    #[arg(long)]
    no_sliding: bool,
    /// Give up on an episode the agent says nothing of for this long (seconds).
    #[arg(long, default_value_t = 900.0, value_parser = crate::cmd::numeric::seconds)]
    episode_timeout_s: f64,
    /// Injected fault, for testing an agent: abort every N-th move_base goal.
    #[arg(long, value_parser = crate::cmd::numeric::at_least_one)]
    fault_abort_every: Option<usize>,
    /// Injected fault, for testing an agent: no scan for this long after each episode starts.
    #[arg(long, default_value_t = 0.0, value_parser = crate::cmd::numeric::non_negative)]
    fault_scan_dropout_s: f64,
}

pub fn robot_sim(a: SimArgs) -> Result<()> {
    let data_dir = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let ds = Dataset::new(&data_dir);
    let episodes = crate::job::planned_episodes(&ds, &a.split, a.limit, None)?;
    if let Some(e) = episodes.iter().find(|e| !e.scene_id.starts_with("clash/")) {
        bail!(
            "split {} refers to scenes like `{}`, which the built-in world cannot load",
            a.split,
            e.scene_id
        );
    }
    let gt = ds.gt(&a.split)?;
    let nav = clash_world::nav::NavConfig {
        allow_sliding: !a.no_sliding,
        ..Default::default()
    };
    let library = Arc::new(SceneLibrary::new(data_dir.join("scenes"), nav));
    let actions = ActionConfig {
        max_steps: a.max_steps,
        ..Default::default()
    };
    let mut env = WorldEnv::new(library, SensorConfig::default(), actions);
    let cfg = SimConfig {
        master: clash_ros::resolve_master(a.ros_master.as_deref()),
        panorama_width: a.panorama_width,
        controller: a.controller,
        max_steps: a.max_steps,
        success_distance: a.success_distance,
        split: a.split.clone(),
        episode_timeout_s: a.episode_timeout_s,
        faults: SimFaults {
            abort_every: a.fault_abort_every,
            scan_dropout_s: a.fault_scan_dropout_s,
        },
        ..Default::default()
    };
    let interrupt = Arc::new(AtomicBool::new(false));
    let report = clash_ros::sim::serve(
        &cfg,
        &mut env,
        &episodes,
        gt.as_ref(),
        interrupt,
        &|i, n| {
            if i < n {
                eprintln!("[{}/{n}] serving episode {}", i + 1, episodes[i].episode_id)
            }
        },
    )
    .with_context(|| format!("robot-sim on split {}", a.split))?;
    let summary = clash_eval::Summary::from_records(
        &a.split,
        &format!("ros-agent[move_base={}]", a.controller),
        a.success_distance,
        &report.records,
    );
    println!("{}", markdown_table(&[&summary]));
    println!(
        "served {} episodes: {} goals ({} aborted, {} cancelled), {} episodes timed out, {} master reconnects",
        report.records.len(),
        report.goals,
        report.goals_aborted,
        report.goals_cancelled,
        report.episodes_timed_out,
        report.reconnects
    );
    Ok(())
}
