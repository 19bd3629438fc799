//! `clash robot-sim`: an environment (the built-in world) behind the topics of a ROS robot.
//!
//! It publishes what the paper's robot has — a `LaserScan`, odometry and TF
//! (`map → odom → base_link`, `odom` = `map`: the simulator does not drift), the
//! equirectangular panorama as an `Image`, the instruction — and serves `move_base`'s action
//! topics (`goal`, `cancel` in; `status`, `result` out), executing each goal with a clash
//! controller (the map controller by default: occupancy grid from LiDAR + A*, the stand-in for
//! SLAM + `move_base`). Every low-level action goes through the episode runner's
//! [`Recorder`], so the step limit, the trace and the measures are exactly `clash eval`'s.
//! The goal is known only here: when the agent reports the end of an episode on
//! `episode_done`, the sim calls STOP, measures the trace and publishes the record on
//! `sim_result` for the scorer; the agent's side never sees the goal.

use crate::convert::{from_ros_point, header, now_s, to_image, to_laser_scan, to_ros_pose};
use crate::msgs::{
    actionlib_msgs, geometry_msgs, move_base_msgs, nav_msgs, sensor_msgs, std_msgs, tf2_msgs,
};
use crate::node::{
    advertise, connect, master_state, publish_json, Announcement, EpisodeDone, Frames, MasterState,
    RosError, Topics,
};
use clash_control::ControllerKind;
use clash_core::{Action, Environment, Episode, GroundTruthPath};
use clash_eval::{record_from_trace, EpisodeRecord, Recorder};
use rand::SeedableRng;
use roslibrust::ros1::{NodeHandle, Publisher};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

/// Faults the sim can inject, for testing the agent side (named as what they are).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimFaults {
    /// Abort every n-th goal without moving (`move_base` failing to plan).
    pub abort_every: Option<usize>,
    /// Publish no scan for this long after each episode starts (a LiDAR dropout).
    pub scan_dropout_s: f64,
}

/// Settings of the sim.
#[derive(Debug, Clone)]
pub struct SimConfig {
    pub master: String,
    pub node_name: String,
    pub topics: Topics,
    pub frames: Frames,
    /// Width of the equirectangular panorama (height = width / 2).
    pub panorama_width: usize,
    /// The controller that executes `move_base` goals.
    pub controller: ControllerKind,
    pub max_steps: usize,
    pub success_distance: f64,
    /// The split's name, announced with each episode.
    pub split: String,
    /// Re-publish the sensors this often while nothing moves (late subscribers, lost frames).
    pub republish_s: f64,
    /// Give up on an episode when the agent says nothing for this long.
    pub episode_timeout_s: f64,
    pub faults: SimFaults,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            master: crate::node::resolve_master(None),
            node_name: "clash_robot_sim".into(),
            topics: Topics::default(),
            frames: Frames::default(),
            panorama_width: 1024,
            controller: ControllerKind::Map,
            max_steps: 500,
            success_distance: 3.0,
            split: String::new(),
            republish_s: 1.0,
            episode_timeout_s: 900.0,
            faults: SimFaults::default(),
        }
    }
}

/// What a serve did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SimReport {
    pub records: Vec<EpisodeRecord>,
    pub goals: usize,
    pub goals_aborted: usize,
    pub goals_cancelled: usize,
    /// Episodes the agent never reported the end of (scored as they stood).
    pub episodes_timed_out: usize,
    pub reconnects: usize,
}

struct SimLink {
    _nh: NodeHandle,
    scan: Publisher<sensor_msgs::LaserScan>,
    odom: Publisher<nav_msgs::Odometry>,
    tf: Publisher<tf2_msgs::TFMessage>,
    panorama: Publisher<sensor_msgs::Image>,
    instruction: Publisher<std_msgs::String>,
    episode: Publisher<std_msgs::String>,
    result: Publisher<std_msgs::String>,
    mb_status: Publisher<actionlib_msgs::GoalStatusArray>,
    mb_result: Publisher<move_base_msgs::MoveBaseActionResult>,
    events: mpsc::Receiver<Event>,
}

enum Event {
    Goal(Box<move_base_msgs::MoveBaseActionGoal>),
    Cancel(String),
    Done(String),
}

async fn build_link(cfg: &SimConfig) -> Result<SimLink, RosError> {
    let nh = connect(&cfg.master, &cfg.node_name, Duration::from_secs(10)).await?;
    let t = &cfg.topics;
    let (tx, events) = mpsc::channel();
    let goal_topic = t.move_base("goal");
    let mut goals = nh
        .subscribe::<move_base_msgs::MoveBaseActionGoal>(&goal_topic, 16)
        .await
        .map_err(|e| RosError::topic("subscribing", &goal_topic, e))?;
    let tx1 = tx.clone();
    tokio::spawn(async move {
        while let Some(m) = goals.next().await {
            match m {
                Ok(g) => {
                    if tx1.send(Event::Goal(Box::new(g))).is_err() {
                        break;
                    }
                }
                Err(e) => tracing::warn!("move_base goal that does not decode: {e}"),
            }
        }
    });
    let cancel_topic = t.move_base("cancel");
    let mut cancels = nh
        .subscribe::<actionlib_msgs::GoalID>(&cancel_topic, 16)
        .await
        .map_err(|e| RosError::topic("subscribing", &cancel_topic, e))?;
    let tx2 = tx.clone();
    tokio::spawn(async move {
        while let Some(Ok(c)) = cancels.next().await {
            if tx2.send(Event::Cancel(c.id)).is_err() {
                break;
            }
        }
    });
    let mut done = nh
        .subscribe::<std_msgs::String>(&t.episode_done, 16)
        .await
        .map_err(|e| RosError::topic("subscribing", &t.episode_done, e))?;
    tokio::spawn(async move {
        while let Some(Ok(d)) = done.next().await {
            if tx.send(Event::Done(d.data)).is_err() {
                break;
            }
        }
    });
    Ok(SimLink {
        scan: advertise!(nh, sensor_msgs::LaserScan, t.scan, false),
        odom: advertise!(nh, nav_msgs::Odometry, t.odom, false),
        tf: advertise!(nh, tf2_msgs::TFMessage, t.tf, false),
        panorama: advertise!(nh, sensor_msgs::Image, t.panorama, false),
        instruction: advertise!(nh, std_msgs::String, t.instruction, true),
        episode: advertise!(nh, std_msgs::String, t.episode, true),
        result: advertise!(nh, std_msgs::String, t.sim_result, true),
        mb_status: advertise!(
            nh,
            actionlib_msgs::GoalStatusArray,
            t.move_base("status"),
            false
        ),
        mb_result: advertise!(
            nh,
            move_base_msgs::MoveBaseActionResult,
            t.move_base("result"),
            false
        ),
        events,
        _nh: nh,
    })
}

/// Serve `episodes` one after another over ROS on `env` until each is reported done (or
/// times out), and return their records. `interrupt` ends the serve early (Ctrl-C).
pub fn serve(
    cfg: &SimConfig,
    env: &mut dyn Environment,
    episodes: &[Episode],
    gt: Option<&BTreeMap<String, GroundTruthPath>>,
    interrupt: Arc<AtomicBool>,
    progress: &dyn Fn(usize, usize),
) -> Result<SimReport, RosError> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(RosError::Runtime)?;
    let link = rt.block_on(build_link(cfg))?;
    let controller = cfg.controller.build().ok_or_else(|| RosError::BadMessage {
        topic: "--controller".into(),
        reason: format!(
            "{} is a learned controller; the sim executes goals with a rule-based one",
            cfg.controller
        ),
    })?;
    let mut srv = Server {
        cfg,
        rt,
        link,
        controller,
        report: SimReport::default(),
    };
    for (index, ep) in episodes.iter().enumerate() {
        progress(index, episodes.len());
        let position = (index, episodes.len());
        let outcome = srv.episode(&mut *env, ep, position, gt, &interrupt)?;
        if matches!(outcome, EndOfEpisode::Interrupted) {
            break;
        }
    }
    progress(srv.report.records.len(), episodes.len());
    let end = Announcement {
        episode_id: 0,
        trajectory_id: 0,
        scene_id: String::new(),
        split: cfg.split.clone(),
        instruction: String::new(),
        index: episodes.len(),
        total: episodes.len(),
        end: true,
        stamp: now_s(),
    };
    srv.rt
        .block_on(publish_json(&srv.link.episode, &cfg.topics.episode, &end))?;
    // Latched messages are re-sent to late subscribers only while the node lives.
    std::thread::sleep(Duration::from_millis(500));
    Ok(srv.report)
}

/// The sim's side of the topics while it serves: its runtime and node, the controller that
/// executes goals, and what it counted.
struct Server<'a> {
    cfg: &'a SimConfig,
    rt: tokio::runtime::Runtime,
    link: SimLink,
    controller: Box<dyn clash_control::Controller>,
    report: SimReport,
}

type SimRecorder<'e> = Recorder<&'e mut dyn Environment>;

impl Server<'_> {
    /// Announce `ep` (at `(index, total)`), execute the agent's goals until it reports the
    /// episode done (or it times out, or `interrupt`), then score it and publish the score.
    fn episode(
        &mut self,
        env: &mut dyn Environment,
        ep: &Episode,
        (index, total): (usize, usize),
        gt: Option<&BTreeMap<String, GroundTruthPath>>,
        interrupt: &AtomicBool,
    ) -> Result<EndOfEpisode, RosError> {
        let cfg = self.cfg;
        let t0 = Instant::now();
        let mut rec = Recorder::start(env, ep, cfg.max_steps)?;
        self.controller.reset();
        let announce = Announcement {
            episode_id: ep.episode_id,
            trajectory_id: ep.trajectory_id,
            scene_id: ep.scene_id.clone(),
            split: cfg.split.clone(),
            instruction: ep.instruction.instruction_text.clone(),
            index,
            total,
            end: false,
            stamp: 0.0,
        };
        let mut state = EpisodeState {
            announce,
            started: Instant::now(),
            last_sensors: None,
            goals: 0,
            last_goal: None,
            rendered: None,
        };
        self.rt
            .block_on(announce_episode(&self.link, cfg, &mut state.announce))?;
        self.publish_sensors(&mut rec, &mut state)?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(ep.episode_id);
        let mut last_watch = Instant::now();
        let outcome = loop {
            if interrupt.load(Ordering::Relaxed) {
                break EndOfEpisode::Interrupted;
            }
            if t0.elapsed().as_secs_f64() > cfg.episode_timeout_s {
                self.report.episodes_timed_out += 1;
                break EndOfEpisode::TimedOut;
            }
            if let Some(end) = self.next_event(&mut rec, &mut state, &mut rng, ep)? {
                break end;
            }
            let stale = state
                .last_sensors
                .is_none_or(|t: Instant| t.elapsed().as_secs_f64() >= cfg.republish_s);
            if stale {
                self.publish_sensors(&mut rec, &mut state)?;
            }
            if last_watch.elapsed() >= Duration::from_secs(1) {
                last_watch = Instant::now();
                self.watch_master(&mut state)?;
            }
        };
        if let EndOfEpisode::Done(true) = outcome {
            if !rec.is_over() {
                rec.step(Action::Stop)?;
            }
        }
        let trace = rec.finish();
        let g = gt.and_then(|m| m.get(&ep.episode_id.to_string()));
        let mut stats = clash_core::Counters::default();
        stats.set(clash_core::Counter::SimGoals, state.goals as f64);
        let record = record_from_trace(
            ep,
            g,
            cfg.success_distance,
            &trace,
            t0.elapsed().as_secs_f64(),
            stats,
        );
        self.rt.block_on(publish_json(
            &self.link.result,
            &cfg.topics.sim_result,
            &record,
        ))?;
        self.report.records.push(record);
        Ok(outcome)
    }

    /// Handle the next message (waiting up to 100 ms): a goal is executed and answered, a
    /// cancel counted, the agent's `episode_done` for `ep` ends the episode.
    fn next_event(
        &mut self,
        rec: &mut SimRecorder,
        state: &mut EpisodeState,
        rng: &mut rand_chacha::ChaCha8Rng,
        ep: &Episode,
    ) -> Result<Option<EndOfEpisode>, RosError> {
        let cfg = self.cfg;
        match self.link.events.recv_timeout(Duration::from_millis(100)) {
            Ok(Event::Goal(g)) => self.goal(rec, state, rng, &g)?,
            Ok(Event::Cancel(id)) => {
                tracing::debug!("cancel of goal {id}");
                // Goals execute to the end before the next message is read, so a cancel
                // always comes after its goal's result; count it.
                self.report.goals_cancelled += 1;
            }
            Ok(Event::Done(text)) => match serde_json::from_str::<EpisodeDone>(&text) {
                Ok(d) if d.episode_id == ep.episode_id => {
                    return Ok(Some(EndOfEpisode::Done(d.stopped)))
                }
                Ok(d) => tracing::warn!(
                    "episode_done for episode {} while serving {}",
                    d.episode_id,
                    ep.episode_id
                ),
                Err(e) => tracing::warn!(
                    "{}: not an episode report ({e}): {text}",
                    cfg.topics.episode_done
                ),
            },
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                // The node's subscriptions ended: the master went away; rebuilt by the watch.
                std::thread::sleep(Duration::from_millis(200));
            }
        }
        Ok(None)
    }

    /// Execute a `move_base` goal with the controller (or abort it: the episode is over, or
    /// an injected fault), publish its result, then the sensors after it.
    fn goal(
        &mut self,
        rec: &mut SimRecorder,
        state: &mut EpisodeState,
        rng: &mut rand_chacha::ChaCha8Rng,
        g: &move_base_msgs::MoveBaseActionGoal,
    ) -> Result<(), RosError> {
        let cfg = self.cfg;
        self.report.goals += 1;
        state.goals += 1;
        let id = g.goal_id.id.clone();
        let abort = cfg
            .faults
            .abort_every
            .is_some_and(|n| n > 0 && state.goals.is_multiple_of(n));
        let aborted = |text: &str| (actionlib_msgs::GoalStatus::ABORTED, text.to_string());
        let (status, text) = if rec.is_over() {
            aborted("episode over: the step limit is reached")
        } else if abort {
            aborted("injected fault: aborted without moving")
        } else {
            let mut target = from_ros_point(&g.goal.target_pose.pose.position);
            target.y = rec.pose().position.y;
            let out = self.controller.go_to(rec, target, rng)?;
            if out.episode_over {
                aborted("episode over: the step limit is reached")
            } else if out.reached {
                (
                    actionlib_msgs::GoalStatus::SUCCEEDED,
                    "goal reached".to_string(),
                )
            } else {
                aborted(&format!(
                    "{} could not reach the goal",
                    self.controller.name()
                ))
            }
        };
        if status == actionlib_msgs::GoalStatus::ABORTED {
            self.report.goals_aborted += 1;
        }
        let goal_status = actionlib_msgs::GoalStatus {
            goal_id: g.goal_id.clone(),
            status,
            text,
        };
        let msg = move_base_msgs::MoveBaseActionResult {
            header: header(&cfg.frames.map, now_s()),
            status: goal_status.clone(),
            result: Default::default(),
        };
        self.rt
            .block_on(self.link.mb_result.publish(&msg))
            .map_err(|e| RosError::topic("publishing", &cfg.topics.move_base("result"), e))?;
        state.last_goal = Some(goal_status);
        // The result first, then the sensors, stamped after it: an agent that takes only
        // readings stamped at or after the result sees the new pose.
        self.publish_sensors(rec, state)?;
        tracing::debug!("goal {id}: status {status}");
        Ok(())
    }

    /// Ask the master whether the sim is still registered; after a restart of the master,
    /// register again and announce the episode again.
    fn watch_master(&mut self, state: &mut EpisodeState) -> Result<(), RosError> {
        let cfg = self.cfg;
        let probe = cfg.topics.move_base("goal");
        match self
            .rt
            .block_on(master_state(&cfg.master, &cfg.node_name, &probe))
        {
            MasterState::Registered => {}
            MasterState::Down => {
                tracing::warn!("ROS master at {} does not answer; waiting", cfg.master)
            }
            MasterState::Restarted => {
                tracing::warn!(
                    "ROS master at {} was restarted; registering again",
                    cfg.master
                );
                self.link = self.rt.block_on(reconnect(cfg))?;
                self.report.reconnects += 1;
                self.rt
                    .block_on(announce_episode(&self.link, cfg, &mut state.announce))?;
                state.last_sensors = None;
            }
        }
        Ok(())
    }

    fn publish_sensors(
        &self,
        env: &mut dyn Environment,
        state: &mut EpisodeState,
    ) -> Result<(), RosError> {
        publish_sensors(&self.rt, &self.link, self.cfg, env, state)
    }
}

enum EndOfEpisode {
    Done(bool),
    TimedOut,
    Interrupted,
}

struct EpisodeState {
    announce: Announcement,
    started: Instant,
    last_sensors: Option<Instant>,
    goals: usize,
    last_goal: Option<actionlib_msgs::GoalStatus>,
    /// The last rendered scan and panorama and the pose they were rendered at: the periodic
    /// re-publication while the agent stands still re-stamps them instead of rendering again.
    rendered: Option<(
        clash_core::Pose,
        Option<clash_core::LidarScan>,
        clash_core::RgbImage,
    )>,
}

/// Register again after a master restart, with back-off while it is still down.
async fn reconnect(cfg: &SimConfig) -> Result<SimLink, RosError> {
    let mut wait = Duration::from_millis(250);
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match build_link(cfg).await {
            Ok(l) => return Ok(l),
            Err(e) if Instant::now() < deadline => {
                tracing::warn!("{e}; retrying in {:.1} s", wait.as_secs_f64());
                tokio::time::sleep(wait).await;
                wait = (wait * 2).min(Duration::from_secs(5));
            }
            Err(e) => return Err(e),
        }
    }
}

async fn announce_episode(
    link: &SimLink,
    cfg: &SimConfig,
    a: &mut Announcement,
) -> Result<(), RosError> {
    // Readings stamped before this belong to the previous episode (or pose).
    a.stamp = now_s();
    link.instruction
        .publish(&std_msgs::String {
            data: a.instruction.clone(),
        })
        .await
        .map_err(|e| RosError::topic("publishing", &cfg.topics.instruction, e))?;
    publish_json(&link.episode, &cfg.topics.episode, a).await
}

/// Render and publish the scan (unless in an injected dropout), the panorama, odometry, TF
/// and the last goal's status.
fn publish_sensors(
    rt: &tokio::runtime::Runtime,
    link: &SimLink,
    cfg: &SimConfig,
    env: &mut dyn Environment,
    state: &mut EpisodeState,
) -> Result<(), RosError> {
    let t = now_s();
    let pose = env.pose();
    let f = &cfg.frames;
    let ros_pose = to_ros_pose(&pose);
    let odom = nav_msgs::Odometry {
        header: header(&f.odom, t),
        child_frame_id: f.base.clone(),
        pose: geometry_msgs::PoseWithCovariance {
            pose: ros_pose.clone(),
            covariance: [0.0; 36],
        },
        twist: Default::default(),
    };
    let tf = |parent: &str, child: &str, p: &geometry_msgs::Pose| geometry_msgs::TransformStamped {
        header: header(parent, t),
        child_frame_id: child.to_string(),
        transform: geometry_msgs::Transform {
            translation: geometry_msgs::Vector3 {
                x: p.position.x,
                y: p.position.y,
                z: p.position.z,
            },
            rotation: p.orientation.clone(),
        },
    };
    let identity = geometry_msgs::Pose {
        position: Default::default(),
        orientation: geometry_msgs::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    };
    let tfm = tf2_msgs::TFMessage {
        transforms: vec![
            tf(&f.map, &f.odom, &identity),
            tf(&f.odom, &f.base, &ros_pose),
        ],
    };
    if state.rendered.as_ref().map(|r| r.0) != Some(pose) {
        let lidar = env.observe_parts(false, true)?.lidar;
        let w = cfg.panorama_width.max(2);
        let pano = env.equirect_rgb(w, w / 2)?;
        state.rendered = Some((pose, lidar, pano));
    }
    let Some((_, lidar, pano)) = state.rendered.as_ref() else {
        return Ok(());
    };
    let dropout = state.started.elapsed().as_secs_f64() < cfg.faults.scan_dropout_s;
    let scan = if dropout {
        None
    } else {
        lidar.as_ref().map(|s| to_laser_scan(s, &f.base, t))
    };
    let img = to_image(pano, &f.base, t);
    let status = actionlib_msgs::GoalStatusArray {
        header: header(&f.map, t),
        status_list: state.last_goal.iter().cloned().collect(),
    };
    let topics = &cfg.topics;
    rt.block_on(async {
        link.odom
            .publish(&odom)
            .await
            .map_err(|e| RosError::topic("publishing", &topics.odom, e))?;
        link.tf
            .publish(&tfm)
            .await
            .map_err(|e| RosError::topic("publishing", &topics.tf, e))?;
        link.panorama
            .publish(&img)
            .await
            .map_err(|e| RosError::topic("publishing", &topics.panorama, e))?;
        if let Some(s) = &scan {
            link.scan
                .publish(s)
                .await
                .map_err(|e| RosError::topic("publishing", &topics.scan, e))?;
        }
        link.mb_status
            .publish(&status)
            .await
            .map_err(|e| RosError::topic("publishing", &topics.move_base("status"), e))
    })?;
    state.last_sensors = Some(Instant::now());
    Ok(())
}
