//! `clash robot`: the hierarchical agent of `clash eval` as a ROS 1 node.
//!
//! Per episode: the instruction (from the robot-sim's announcement, `/clash/instruction`, or
//! `--instruction`) → at each decision the latest scan, pose and panorama newer than the last
//! goal → LiDAR waypoints → topological map → RSMP (UCM + RLMR for `clash`) → the chosen
//! waypoint as a `move_base` goal on `<move_base>/goal`, waiting for its `result` → … → STOP,
//! reported on `episode_done`. [`RobotEnvironment`] is the `Environment` (sensors only: it
//! takes no low-level action but STOP, and has no oracle); [`MoveBaseController`] is the
//! `Controller`. An aborted, rejected or timed-out goal leaves that ghost consumed (the map
//! drops a ghost when the agent sets out for it), so the agent decides again from where the
//! robot stands. Every fault is logged and counted in the episode's `agent_stats`.
//!
//! The planner's depth comes from the scan ([`clash_core::lidar_depth`]): the robot has no
//! depth camera.

use crate::convert::{self, from_image, from_laser_scan, header, now_s, yaw_of, ViewCut};
use crate::msgs::{
    actionlib_msgs, geometry_msgs, move_base_msgs, nav_msgs, sensor_msgs, std_msgs, tf2_msgs,
    visualization_msgs,
};
use crate::node::{
    advertise, connect, master_state, publish_json, Announcement, EpisodeDone, Frames, MasterState,
    RosError, Topics,
};
use clash_agent::hierarchical::{Decision, DecisionInput, DecisionObserver};
use clash_control::{ControlOutcome, Controller};
use clash_core::{
    Action, ActionConfig, Agent, CoreError, Counters, Environment, Episode, Instruction,
    Observation, Pose, Slot, StepOutcome, Vec3,
};
use clash_eval::{EpisodeRecord, RunManifest, TrajectoryPoint};
use roslibrust::ros1::{NodeHandle, Publisher};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// Lock `m`, taking its data over from a holder that panicked. What these locks guard (the
/// latest readings, counters, the trajectory, the pending goal) is whole after every
/// statement that changes it, so a panic elsewhere leaves nothing half-written; that panic
/// is reported by its own thread. Skipping the update instead would drop readings and
/// counts without a word.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Where the robot's pose comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum PoseSource {
    /// `map → odom → base_link` (or `map → base_link`) from `/tf`.
    Tf,
    /// `nav_msgs/Odometry` on the odometry topic (its frame taken as the map).
    Odom,
}

/// Settings of the robot node.
#[derive(Debug, Clone)]
pub struct RobotConfig {
    pub master: String,
    pub node_name: String,
    pub topics: Topics,
    pub frames: Frames,
    pub pose_source: PoseSource,
    /// How the panorama becomes the planner's views (sizes, depth from the scan).
    pub cut: ViewCut,
    /// Rays of the full-circle scan the waypoint predictor reads.
    pub scan_rays: usize,
    /// Hold this long for a scan, image or pose newer than the last goal, then give up.
    pub sensor_timeout_s: f64,
    /// A TF or odometry pose older than this is stale (waited for, counted).
    pub pose_stale_s: f64,
    /// Cancel a goal that has no result after this long, and decide again.
    pub goal_timeout_s: f64,
    /// Wait this long after an episode for the robot-sim's score (none on a real robot).
    pub score_wait_s: f64,
    /// Wait this long for the next episode's announcement or instruction.
    pub episode_wait_s: f64,
    /// Run one episode with this instruction instead of waiting for one.
    pub instruction: Option<String>,
    pub limit: Option<usize>,
    pub out: PathBuf,
    pub seed: u64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            master: crate::node::resolve_master(None),
            node_name: "clash_robot".into(),
            topics: Topics::default(),
            frames: Frames::default(),
            pose_source: PoseSource::Tf,
            cut: ViewCut::default(),
            scan_rays: 360,
            sensor_timeout_s: 10.0,
            pose_stale_s: 2.0,
            goal_timeout_s: 120.0,
            score_wait_s: 10.0,
            episode_wait_s: 120.0,
            instruction: None,
            limit: None,
            out: PathBuf::from("runs/robot"),
            seed: 0,
        }
    }
}

/// Counters of faults and work, per episode (written into the record's `agent_stats`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotCounters {
    pub goals_sent: usize,
    pub goals_succeeded: usize,
    pub goals_aborted: usize,
    pub goals_rejected: usize,
    pub goals_timed_out: usize,
    pub sensor_waits: usize,
    pub stale_pose_waits: usize,
    pub scan_invalid_rays: usize,
    /// Scans dropped on receipt as malformed (`robot_scan_invalid`): the last valid one stays.
    pub scan_invalid: usize,
    /// Panorama images dropped on receipt as malformed (`robot_image_invalid`).
    pub image_invalid: usize,
    pub scan_unseen_rays: usize,
    pub master_reconnects: usize,
}

/// Episode-level robot counters beside [`RobotCounters`] (`robot_episode_errors`: the agent
/// returned an error; `robot_interrupted`: Ctrl-C ended the episode).
const EPISODE_ERRORS: &str = "episode_errors";
const INTERRUPTED: &str = "interrupted";

impl RobotCounters {
    /// The counters as the record's `agent_stats`, each named `robot_<field>`.
    fn into_stats(self) -> Counters {
        // Destructured, so a new counter cannot be left out.
        let RobotCounters {
            goals_sent,
            goals_succeeded,
            goals_aborted,
            goals_rejected,
            goals_timed_out,
            sensor_waits,
            stale_pose_waits,
            scan_invalid_rays,
            scan_invalid,
            image_invalid,
            scan_unseen_rays,
            master_reconnects,
        } = self;
        let fields = [
            ("goals_sent", goals_sent),
            ("goals_succeeded", goals_succeeded),
            ("goals_aborted", goals_aborted),
            ("goals_rejected", goals_rejected),
            ("goals_timed_out", goals_timed_out),
            ("sensor_waits", sensor_waits),
            ("stale_pose_waits", stale_pose_waits),
            ("scan_invalid_rays", scan_invalid_rays),
            ("scan_invalid", scan_invalid),
            ("image_invalid", image_invalid),
            ("scan_unseen_rays", scan_unseen_rays),
            ("master_reconnects", master_reconnects),
        ];
        let mut stats = Counters::default();
        for (k, v) in fields {
            stats.set_robot(k, v as f64);
        }
        stats
    }
}

#[derive(Default)]
struct Latest {
    // Each with its receipt instant and header stamp (seconds; 0 when the sender left it out).
    scan: Option<(Instant, f64, sensor_msgs::LaserScan)>,
    image: Option<(Instant, f64, sensor_msgs::Image)>,
    odom: Option<(Instant, f64, geometry_msgs::Pose)>,
    /// The latest transform of each (parent, child) frame pair seen on `/tf`.
    tf: BTreeMap<(String, String), (Instant, f64, geometry_msgs::Transform)>,
    announcements: VecDeque<Announcement>,
    instructions: VecDeque<String>,
    sim_results: BTreeMap<u64, String>,
    goal_results: BTreeMap<String, (u8, String, f64)>,
}

struct Link {
    _nh: NodeHandle,
    goal: Publisher<move_base_msgs::MoveBaseActionGoal>,
    cancel: Publisher<actionlib_msgs::GoalID>,
    done: Publisher<std_msgs::String>,
    status: Publisher<std_msgs::String>,
    map_markers: Publisher<visualization_msgs::MarkerArray>,
    waypoint_markers: Publisher<visualization_msgs::MarkerArray>,
    visual_prompt: Publisher<sensor_msgs::Image>,
}

/// Which readings show the robot where it stands now: those stamped at or after `stamp`
/// (the last goal's result, or the episode's start), or, when either stamp is missing (0),
/// received after `rx`.
#[derive(Debug, Clone, Copy)]
struct Fresh {
    rx: Instant,
    stamp: f64,
}

impl Fresh {
    fn now(stamp: f64) -> Self {
        Self {
            rx: Instant::now(),
            stamp,
        }
    }
    fn admits(&self, rx: Instant, stamp: f64) -> bool {
        if self.stamp > 0.0 && stamp > 0.0 {
            stamp >= self.stamp
        } else {
            rx >= self.rx
        }
    }
}

/// What the environment, the controller and the observer share: the node, the latest
/// messages, the counters.
pub struct Bridge {
    rt: tokio::runtime::Runtime,
    cfg: RobotConfig,
    latest: Arc<Mutex<Latest>>,
    link: Mutex<Link>,
    counters: Arc<Mutex<RobotCounters>>,
    interrupt: Arc<AtomicBool>,
    /// Which readings are newer than the robot's last move.
    fresh_after: Mutex<Fresh>,
    /// Poses the robot was seen at during the episode (its own trajectory).
    trajectory: Mutex<Vec<Pose>>,
    goal_seq: Mutex<usize>,
    /// The observation of the decision in progress: (scan in, readings complete, converted).
    pending: Mutex<Option<(Instant, Instant, Instant)>>,
    latencies: Mutex<Vec<DecisionLatency>>,
    /// The panorama's sampling table, for the size of the last image.
    cutter: Mutex<Option<Arc<convert::EquirectCutter>>>,
}

macro_rules! sub {
    ($nh:expr, $t:ty, $topic:expr, $latest:expr, |$l:ident, $m:ident| $body:block) => {{
        let topic: String = $topic.clone();
        let mut s = $nh
            .subscribe::<$t>(&topic, 4)
            .await
            .map_err(|e| RosError::topic("subscribing", &topic, e))?;
        let latest = $latest.clone();
        tokio::spawn(async move {
            while let Some(m) = s.next().await {
                match m {
                    Ok($m) => {
                        let mut $l = lock(&latest);
                        $body
                    }
                    Err(e) => tracing::warn!("{topic}: a message that does not decode: {e}"),
                }
            }
        });
    }};
}

/// A warning that repeats at most every ten seconds, with the count it held back.
#[derive(Default)]
struct RateLimitedWarn {
    last: Option<Instant>,
    held_back: usize,
}

impl RateLimitedWarn {
    const PERIOD: Duration = Duration::from_secs(10);

    fn warn(&mut self, topic: &str, what: &str, reason: &str) {
        if self.last.is_some_and(|t| t.elapsed() < Self::PERIOD) {
            self.held_back += 1;
            return;
        }
        let more = match self.held_back {
            0 => String::new(),
            k => format!(" ({k} more since the last warning)"),
        };
        tracing::warn!(
            "{topic}: dropped a malformed {what}{more}: {reason}; keeping the last valid one"
        );
        self.last = Some(Instant::now());
        self.held_back = 0;
    }
}

async fn build_link(
    cfg: &RobotConfig,
    latest: &Arc<Mutex<Latest>>,
    counters: &Arc<Mutex<RobotCounters>>,
) -> Result<Link, RosError> {
    let nh = connect(&cfg.master, &cfg.node_name, Duration::from_secs(10)).await?;
    subscribe_sensors(&nh, &cfg.topics, latest, counters).await?;
    subscribe_episodes(&nh, &cfg.topics, latest).await?;
    advertise_all(nh, &cfg.topics).await
}

/// The LiDAR scan, the panorama, odometry and TF, each kept as its latest reading. A
/// malformed reading is dropped on receipt and counted: a driver's glitch must not end the
/// mission, and the last valid reading (or the next) serves instead.
async fn subscribe_sensors(
    nh: &NodeHandle,
    t: &Topics,
    latest: &Arc<Mutex<Latest>>,
    counters: &Arc<Mutex<RobotCounters>>,
) -> Result<(), RosError> {
    let (scan_counters, scan_topic) = (counters.clone(), t.scan.clone());
    let mut scan_warn = RateLimitedWarn::default();
    sub!(nh, sensor_msgs::LaserScan, t.scan, latest, |l, m| {
        match convert::check_laser_scan(&m) {
            Ok(()) => l.scan = Some((Instant::now(), convert::seconds(&m.header.stamp), m)),
            Err(reason) => {
                {
                    let mut c = lock(&scan_counters);
                    c.scan_invalid += 1;
                }
                scan_warn.warn(&scan_topic, "LaserScan", &reason);
            }
        }
    });
    let (image_counters, image_topic) = (counters.clone(), t.panorama.clone());
    let mut image_warn = RateLimitedWarn::default();
    sub!(nh, sensor_msgs::Image, t.panorama, latest, |l, m| {
        match convert::check_image(&m) {
            Ok(_) => l.image = Some((Instant::now(), convert::seconds(&m.header.stamp), m)),
            Err(reason) => {
                {
                    let mut c = lock(&image_counters);
                    c.image_invalid += 1;
                }
                image_warn.warn(&image_topic, "Image", &reason);
            }
        }
    });
    sub!(nh, nav_msgs::Odometry, t.odom, latest, |l, m| {
        l.odom = Some((
            Instant::now(),
            convert::seconds(&m.header.stamp),
            m.pose.pose,
        ));
    });
    sub!(nh, tf2_msgs::TFMessage, t.tf, latest, |l, m| {
        for tr in m.transforms {
            let key = (
                tr.header.frame_id.trim_start_matches('/').to_string(),
                tr.child_frame_id.trim_start_matches('/').to_string(),
            );
            l.tf.insert(
                key,
                (
                    Instant::now(),
                    convert::seconds(&tr.header.stamp),
                    tr.transform,
                ),
            );
        }
    });
    Ok(())
}

/// The id a simulator's score message is filed under (the rest is read as an
/// [`EpisodeRecord`] when the episode ends).
#[derive(Deserialize)]
struct ScoreOf {
    episode_id: u64,
}

/// Episode announcements, instructions, the simulator's scores and move_base's results,
/// queued for the episode loop.
async fn subscribe_episodes(
    nh: &NodeHandle,
    t: &Topics,
    latest: &Arc<Mutex<Latest>>,
) -> Result<(), RosError> {
    sub!(nh, std_msgs::String, t.episode, latest, |l, m| {
        match serde_json::from_str::<Announcement>(&m.data) {
            Ok(a) => {
                if !l
                    .announcements
                    .iter()
                    .any(|b| b.episode_id == a.episode_id && b.end == a.end && b.index == a.index)
                {
                    l.announcements.push_back(a);
                }
            }
            Err(e) => tracing::warn!("episode announcement that is not JSON of an episode: {e}"),
        }
    });
    sub!(nh, std_msgs::String, t.instruction, latest, |l, m| {
        l.instructions.push_back(m.data);
    });
    let score_topic = t.sim_result.clone();
    sub!(nh, std_msgs::String, t.sim_result, latest, |l, m| {
        match serde_json::from_str::<ScoreOf>(&m.data) {
            Ok(s) => {
                l.sim_results.insert(s.episode_id, m.data);
            }
            Err(e) => tracing::warn!("{score_topic}: a score without an episode_id, dropped: {e}"),
        }
    });
    sub!(
        nh,
        move_base_msgs::MoveBaseActionResult,
        t.move_base("result"),
        latest,
        |l, m| {
            l.goal_results.insert(
                m.status.goal_id.id.clone(),
                (
                    m.status.status,
                    m.status.text,
                    convert::seconds(&m.header.stamp),
                ),
            );
        }
    );
    Ok(())
}

/// The goal, cancel, status and operator topics.
async fn advertise_all(nh: NodeHandle, t: &Topics) -> Result<Link, RosError> {
    Ok(Link {
        goal: advertise!(
            nh,
            move_base_msgs::MoveBaseActionGoal,
            t.move_base("goal"),
            false
        ),
        cancel: advertise!(nh, actionlib_msgs::GoalID, t.move_base("cancel"), false),
        done: advertise!(nh, std_msgs::String, t.episode_done, false),
        status: advertise!(nh, std_msgs::String, t.status, true),
        map_markers: advertise!(nh, visualization_msgs::MarkerArray, t.map_markers, true),
        waypoint_markers: advertise!(
            nh,
            visualization_msgs::MarkerArray,
            t.waypoint_markers,
            true
        ),
        visual_prompt: advertise!(nh, sensor_msgs::Image, t.visual_prompt, true),
        _nh: nh,
    })
}

impl Bridge {
    /// Connect to the master, subscribe and advertise. Errors name the master when it cannot
    /// be reached.
    pub fn connect(cfg: RobotConfig, interrupt: Arc<AtomicBool>) -> Result<Arc<Bridge>, RosError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(RosError::Runtime)?;
        let latest = Arc::new(Mutex::new(Latest::default()));
        let counters = Arc::new(Mutex::new(RobotCounters::default()));
        let link = rt.block_on(build_link(&cfg, &latest, &counters))?;
        let flag = interrupt.clone();
        rt.spawn(async move {
            if tokio::signal::ctrl_c().await.is_ok() {
                flag.store(true, Ordering::Relaxed);
            }
        });
        Ok(Arc::new(Bridge {
            rt,
            cfg,
            latest,
            link: Mutex::new(link),
            counters,
            interrupt,
            fresh_after: Mutex::new(Fresh::now(0.0)),
            trajectory: Mutex::new(Vec::new()),
            goal_seq: Mutex::new(0),
            pending: Mutex::new(None),
            latencies: Mutex::new(Vec::new()),
            cutter: Mutex::new(None),
        }))
    }

    /// Publish `msg` on the link's publisher `pick` chooses (of the current link: a master
    /// restart replaces it).
    fn publish<T: roslibrust::RosMessageType>(
        &self,
        topic: &str,
        pick: impl FnOnce(&Link) -> &Publisher<T>,
        msg: &T,
    ) -> Result<(), RosError> {
        let l = self.link.lock().map_err(|_| RosError::poisoned(topic))?;
        self.rt
            .block_on(pick(&l).publish(msg))
            .map_err(|e| RosError::topic("publishing", topic, e))
    }

    fn set_fresh(&self, stamp: f64) {
        {
            let mut f = lock(&self.fresh_after);
            *f = Fresh::now(stamp);
        }
    }

    fn fresh(&self) -> Fresh {
        *lock(&self.fresh_after)
    }

    fn count(&self, f: impl FnOnce(&mut RobotCounters)) {
        {
            let mut c = lock(&self.counters);
            f(&mut c);
        }
    }

    fn interrupted(&self) -> Result<(), RosError> {
        if self.interrupt.load(Ordering::Relaxed) {
            Err(RosError::Interrupted)
        } else {
            Ok(())
        }
    }

    /// If the master restarted (it no longer lists this node), register again, with
    /// back-off while it is down; `Err` after `sensor_timeout_s` without a master.
    fn check_master(&self) -> Result<(), RosError> {
        let probe = self.cfg.topics.move_base("goal");
        let mut wait = Duration::from_millis(250);
        let t0 = Instant::now();
        loop {
            match self
                .rt
                .block_on(master_state(&self.cfg.master, &self.cfg.node_name, &probe))
            {
                MasterState::Registered => return Ok(()),
                MasterState::Restarted => {
                    tracing::warn!(
                        "ROS master at {} was restarted; registering again",
                        self.cfg.master
                    );
                    let link =
                        self.rt
                            .block_on(build_link(&self.cfg, &self.latest, &self.counters))?;
                    {
                        let mut l = lock(&self.link);
                        *l = link;
                    }
                    self.count(|c| c.master_reconnects += 1);
                    return Ok(());
                }
                MasterState::Down => {
                    self.interrupted()?;
                    if t0.elapsed().as_secs_f64() > self.cfg.sensor_timeout_s.max(30.0) {
                        return Err(RosError::MasterGone {
                            master: self.cfg.master.clone(),
                            what: format!("no answer for {:.0} s", t0.elapsed().as_secs_f64()),
                        });
                    }
                    tracing::warn!(
                        "ROS master at {} does not answer; retrying in {:.1} s",
                        self.cfg.master,
                        wait.as_secs_f64()
                    );
                    std::thread::sleep(wait);
                    wait = (wait * 2).min(Duration::from_secs(4));
                }
            }
        }
    }

    /// Publish the operator's status line.
    pub fn status(&self, text: &str) {
        let msg = std_msgs::String {
            data: text.to_string(),
        };
        {
            let l = lock(&self.link);
            if let Err(e) = self.rt.block_on(l.status.publish(&msg)) {
                tracing::warn!("{}: {e}", self.cfg.topics.status);
            }
        }
        tracing::info!("{text}");
    }

    /// The robot's pose now, from TF or odometry; `None` when there is none or it is stale.
    fn pose_now(&self) -> Option<Pose> {
        let fresh = self.fresh();
        let l = lock(&self.latest);
        let stale = Duration::from_secs_f64(self.cfg.pose_stale_s);
        let f = &self.cfg.frames;
        // A pose must be recent, and (the part that moves) no older than the last result.
        let ok = |t: &Instant, stamp: f64, moving: bool| {
            t.elapsed() <= stale && (!moving || fresh.admits(*t, stamp))
        };
        let ros = match self.cfg.pose_source {
            PoseSource::Odom => {
                let (t, stamp, p) = l.odom.as_ref()?;
                ok(t, *stamp, true).then(|| p.clone())?
            }
            PoseSource::Tf => {
                let get = |a: &str, b: &str, moving: bool| {
                    l.tf.get(&(a.to_string(), b.to_string()))
                        .filter(|(t, stamp, _)| ok(t, *stamp, moving))
                        .map(|(_, _, tr)| tr.clone())
                };
                match get(&f.map, &f.base, true) {
                    Some(tr) => transform_pose(&identity(), &tr),
                    None => {
                        let mo = get(&f.map, &f.odom, false)?;
                        let ob = get(&f.odom, &f.base, true)?;
                        transform_pose(&transform_pose(&identity(), &mo), &ob)
                    }
                }
            }
        };
        convert::from_ros_pose(&ros)
    }

    /// Wait for a pose (holding while it is stale) up to the sensor timeout.
    fn wait_pose(&self) -> Result<Pose, RosError> {
        let t0 = Instant::now();
        let mut counted = false;
        loop {
            if let Some(p) = self.pose_now() {
                return Ok(p);
            }
            self.interrupted()?;
            if !counted {
                self.count(|c| c.stale_pose_waits += 1);
                counted = true;
            }
            if t0.elapsed().as_secs_f64() > self.cfg.sensor_timeout_s {
                let topic = match self.cfg.pose_source {
                    PoseSource::Tf => format!(
                        "{} ({} → {})",
                        self.cfg.topics.tf, self.cfg.frames.map, self.cfg.frames.base
                    ),
                    PoseSource::Odom => self.cfg.topics.odom.clone(),
                };
                return Err(RosError::Timeout {
                    what: "current pose".into(),
                    topic,
                    waited_s: t0.elapsed().as_secs_f64(),
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Wait for a scan and (if `image`) a panorama received after the robot last moved.
    #[allow(clippy::type_complexity)]
    fn wait_readings(
        &self,
        image: bool,
    ) -> Result<(Instant, sensor_msgs::LaserScan, Option<sensor_msgs::Image>), RosError> {
        let t0 = Instant::now();
        let since = self.fresh();
        let mut counted = false;
        let mut checked_master = Instant::now();
        loop {
            {
                let l = lock(&self.latest);
                let scan = l
                    .scan
                    .as_ref()
                    .filter(|(t, stamp, _)| since.admits(*t, *stamp))
                    .map(|(t, _, s)| (*t, s.clone()));
                let img = l
                    .image
                    .as_ref()
                    .filter(|(t, stamp, _)| since.admits(*t, *stamp))
                    .map(|(_, _, s)| s.clone());
                if let Some((rx, s)) = scan {
                    if !image || img.is_some() {
                        return Ok((rx.max(t0), s, img));
                    }
                }
            }
            self.interrupted()?;
            if !counted && t0.elapsed() > Duration::from_millis(500) {
                self.count(|c| c.sensor_waits += 1);
                counted = true;
                tracing::warn!(
                    "holding: no fresh scan{} yet",
                    if image { " or panorama" } else { "" }
                );
                self.status("holding: waiting for fresh sensor readings");
            }
            if checked_master.elapsed() > Duration::from_secs(2) {
                checked_master = Instant::now();
                self.check_master()?;
            }
            if t0.elapsed().as_secs_f64() > self.cfg.sensor_timeout_s {
                let l = lock(&self.latest);
                let has_scan = l
                    .scan
                    .as_ref()
                    .is_some_and(|(t, stamp, _)| since.admits(*t, *stamp));
                let (what, topic) = if !has_scan {
                    ("LaserScan", self.cfg.topics.scan.clone())
                } else {
                    ("panorama image", self.cfg.topics.panorama.clone())
                };
                return Err(RosError::Timeout {
                    what: format!("{what} newer than the robot's last move"),
                    topic,
                    waited_s: t0.elapsed().as_secs_f64(),
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn record_pose(&self, p: Pose) {
        {
            let mut t = lock(&self.trajectory);
            if t.last().is_none_or(|q| {
                (q.position - p.position).length() > 1e-6
                    || (q.heading_rad - p.heading_rad).abs() > 1e-9
            }) {
                t.push(p);
            }
        }
    }

    /// Send a `move_base` goal at `target` (facing along the way there) and wait for its
    /// result; cancel it after the goal timeout.
    fn send_goal(&self, target: Vec3) -> Result<ControlOutcome, RosError> {
        let from = self.wait_pose()?;
        let msg = self.goal_message(target, from);
        let topic = self.cfg.topics.move_base("goal");
        self.publish(&topic, |l| &l.goal, &msg)?;
        self.count(|c| c.goals_sent += 1);
        self.record_latency(Instant::now());
        self.await_result(&msg)
    }

    /// The goal at `target`, facing from `from` towards it, under a fresh id.
    fn goal_message(&self, target: Vec3, from: Pose) -> move_base_msgs::MoveBaseActionGoal {
        let d = target - from.position;
        let heading = if d.x.abs() + d.z.abs() > 1e-9 {
            clash_core::geometry::heading_from_direction(d)
        } else {
            from.heading_rad
        };
        let id = {
            let mut s = lock(&self.goal_seq);
            *s += 1;
            format!(
                "{}-{}-{}",
                self.cfg.node_name.trim_start_matches('/'),
                std::process::id(),
                *s
            )
        };
        let t = now_s();
        move_base_msgs::MoveBaseActionGoal {
            header: header(&self.cfg.frames.map, t),
            goal_id: actionlib_msgs::GoalID {
                stamp: convert::ros_time(t),
                id,
            },
            goal: move_base_msgs::MoveBaseGoal {
                target_pose: geometry_msgs::PoseStamped {
                    header: header(&self.cfg.frames.map, t),
                    pose: convert::to_ros_pose(&Pose::new(target, heading)),
                },
            },
        }
    }

    /// The first goal after an observation is that decision's answer (the others walk a path
    /// over visited nodes): its latency, from the scan to the goal `sent`.
    fn record_latency(&self, sent: Instant) {
        if let Some((scan_in, ready, converted)) = lock(&self.pending).take() {
            let ms = |a: Instant, b: Instant| b.saturating_duration_since(a).as_secs_f64() * 1e3;
            {
                let mut l = lock(&self.latencies);
                l.push(DecisionLatency {
                    total_ms: ms(scan_in, sent),
                    wait_ms: ms(scan_in, ready),
                    convert_ms: ms(ready, converted),
                    plan_ms: ms(converted, sent),
                });
            }
        }
    }

    /// Wait for `msg`'s result; cancel it when interrupted or after the goal timeout, and
    /// send it again when the master came back in between.
    fn await_result(
        &self,
        msg: &move_base_msgs::MoveBaseActionGoal,
    ) -> Result<ControlOutcome, RosError> {
        let id = &msg.goal_id.id;
        let topic = self.cfg.topics.move_base("goal");
        let t0 = Instant::now();
        let mut checked_master = Instant::now();
        loop {
            let res = lock(&self.latest).goal_results.remove(id);
            if let Some((status, text, stamp)) = res {
                // Readings from before the result may still be in flight (another topic,
                // another connection): only those stamped at or after it show where the
                // robot stands now.
                self.set_fresh(stamp);
                if let Ok(p) = self.wait_pose() {
                    self.record_pose(p);
                }
                return Ok(self.outcome(id, status, &text));
            }
            let cancel = |why: &str| -> Result<(), RosError> {
                tracing::warn!("cancelling goal {id}: {why}");
                let topic = self.cfg.topics.move_base("cancel");
                self.publish(&topic, |l| &l.cancel, &msg.goal_id)
            };
            if self.interrupt.load(Ordering::Relaxed) {
                cancel("interrupted")?;
                return Err(RosError::Interrupted);
            }
            if t0.elapsed().as_secs_f64() > self.cfg.goal_timeout_s {
                cancel("no result within the goal timeout")?;
                self.count(|c| c.goals_timed_out += 1);
                return Ok(ControlOutcome::default());
            }
            if checked_master.elapsed() > Duration::from_secs(2) {
                checked_master = Instant::now();
                let before = lock(&self.counters).master_reconnects;
                self.check_master()?;
                let after = lock(&self.counters).master_reconnects;
                if after > before {
                    // The goal went to a master that no longer exists: send it again.
                    self.publish(&topic, |l| &l.goal, msg)?;
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// What a goal's final status means for the controller, counted.
    fn outcome(&self, id: &str, status: u8, text: &str) -> ControlOutcome {
        let mut out = ControlOutcome::default();
        match status {
            actionlib_msgs::GoalStatus::SUCCEEDED => {
                self.count(|c| c.goals_succeeded += 1);
                out.reached = true;
            }
            actionlib_msgs::GoalStatus::REJECTED => {
                self.count(|c| c.goals_rejected += 1);
                tracing::warn!("goal {id} rejected: {text}");
            }
            _ => {
                self.count(|c| c.goals_aborted += 1);
                tracing::warn!("goal {id} ended with status {status}: {text}");
                // The robot-sim says so when its step limit ends the episode.
                if text.starts_with("episode over") {
                    out.episode_over = true;
                }
            }
        }
        out
    }
}

fn identity() -> geometry_msgs::Pose {
    geometry_msgs::Pose {
        position: Default::default(),
        orientation: geometry_msgs::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    }
}

/// `parent ∘ tr` in the plane (yaw only; a ground robot).
fn transform_pose(
    parent: &geometry_msgs::Pose,
    tr: &geometry_msgs::Transform,
) -> geometry_msgs::Pose {
    let yaw_p = yaw_of(&parent.orientation);
    let (s, c) = yaw_p.sin_cos();
    let t = &tr.translation;
    let yaw = yaw_p + yaw_of(&tr.rotation);
    geometry_msgs::Pose {
        position: geometry_msgs::Point {
            x: parent.position.x + c * t.x - s * t.y,
            y: parent.position.y + s * t.x + c * t.y,
            z: parent.position.z + t.z,
        },
        orientation: convert::yaw_quaternion(yaw),
    }
}

/// The robot as an `Environment`: sensors from the topics, STOP as the only low-level action.
pub struct RobotEnvironment {
    bridge: Arc<Bridge>,
}

impl RobotEnvironment {
    pub fn new(bridge: Arc<Bridge>) -> Self {
        Self { bridge }
    }
}

fn backend(e: RosError) -> CoreError {
    CoreError::Backend(Box::new(e))
}

impl Environment for RobotEnvironment {
    fn reset(&mut self, _episode: &Episode) -> Result<(), CoreError> {
        // A robot starts where it stands.
        let p = self.bridge.wait_pose().map_err(backend)?;
        {
            let mut t = lock(&self.bridge.trajectory);
            t.clear();
        }
        self.bridge.record_pose(p);
        Ok(())
    }
    fn step(&mut self, action: Action) -> Result<StepOutcome, CoreError> {
        match action {
            Action::Stop => Ok(StepOutcome {
                pose: self.pose(),
                collided: false,
            }),
            other => Err(CoreError::Sensor {
                sensor: "robot base".into(),
                reason: format!(
                    "the ROS bridge moves by move_base goals, not low-level actions ({other:?})"
                ),
            }),
        }
    }
    fn pose(&self) -> Pose {
        match self.bridge.wait_pose() {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!("{e}; using the last recorded pose");
                lock(&self.bridge.trajectory)
                    .last()
                    .copied()
                    .unwrap_or_else(|| Pose::new(Vec3::ZERO, 0.0))
            }
        }
    }
    fn observe(&mut self) -> Result<Observation, CoreError> {
        self.observe_parts(true, true)
    }
    fn observe_parts(&mut self, panorama: bool, _lidar: bool) -> Result<Observation, CoreError> {
        let b = &self.bridge;
        // The scan is always read: the planner's depth comes from it.
        let (scan_in, scan_msg, img) = b.wait_readings(panorama).map_err(backend)?;
        let pose = b.wait_pose().map_err(backend)?;
        let ready = Instant::now();
        b.record_pose(pose);
        let (scan, rep) =
            from_laser_scan(&scan_msg, b.cfg.scan_rays).map_err(|reason| CoreError::Sensor {
                sensor: format!("LaserScan on {}", b.cfg.topics.scan),
                reason,
            })?;
        if rep.invalid > 0 || rep.unseen > 0 {
            b.count(|c| {
                c.scan_invalid_rays += rep.invalid;
                c.scan_unseen_rays += rep.unseen;
            });
        }
        let pano = match img {
            Some(m) => {
                let eq = from_image(&m).map_err(|reason| CoreError::Sensor {
                    sensor: format!("Image on {}", b.cfg.topics.panorama),
                    reason,
                })?;
                let cutter = {
                    let mut c = b.cutter.lock().map_err(|_| CoreError::Sensor {
                        sensor: "panorama".into(),
                        reason: "the view cutter's lock was poisoned".into(),
                    })?;
                    match c.as_ref() {
                        Some(k) if k.width == eq.width && k.height == eq.height => k.clone(),
                        _ => {
                            let k = Arc::new(convert::EquirectCutter::new(
                                eq.width, eq.height, b.cfg.cut,
                            ));
                            *c = Some(k.clone());
                            k
                        }
                    }
                };
                cutter.cut(&eq, Some(&scan), pose.heading_rad)
            }
            None => clash_core::Panorama { views: Vec::new() },
        };
        {
            let mut p = lock(&b.pending);
            *p = Some((scan_in, ready, Instant::now()));
        }
        Ok(Observation {
            pose,
            panorama: pano,
            lidar: Some(scan),
        })
    }
    fn action_config(&self) -> ActionConfig {
        ActionConfig::default()
    }
}

/// `move_base` as the point-goal controller.
pub struct MoveBaseController {
    bridge: Arc<Bridge>,
}

impl MoveBaseController {
    pub fn new(bridge: Arc<Bridge>) -> Self {
        Self { bridge }
    }
}

impl Controller for MoveBaseController {
    fn name(&self) -> &str {
        "move_base"
    }
    fn go_to(
        &mut self,
        _env: &mut dyn Environment,
        target: Vec3,
        _rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<ControlOutcome, CoreError> {
        self.bridge.send_goal(target).map_err(backend)
    }
}

/// One decision as recorded in `decisions.jsonl`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DecisionRecord {
    pub episode_id: u64,
    pub step: usize,
    pub position: [f64; 3],
    pub heading: f64,
    pub waypoints: Vec<[f64; 3]>,
    #[serde(with = "choice_format")]
    pub choice: Slot,
    pub stop_score: f64,
    pub probs: Vec<(Slot, f64)>,
}

/// `decisions.jsonl` spells the choice as it did before slots were typed (`"Stop"`,
/// `{"Ghost": "g4"}`), so scripts that read it keep working; `probs` spells slots as ids.
mod choice_format {
    use clash_core::{GhostId, Slot};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    #[derive(Serialize, Deserialize)]
    enum Choice {
        Stop,
        Ghost(GhostId),
    }

    pub fn serialize<S: Serializer>(slot: &Slot, s: S) -> Result<S::Ok, S::Error> {
        match slot {
            Slot::Stop => Choice::Stop,
            Slot::Ghost(g) => Choice::Ghost(g.clone()),
        }
        .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Slot, D::Error> {
        Ok(match Choice::deserialize(d)? {
            Choice::Stop => Slot::Stop,
            Choice::Ghost(g) => Slot::Ghost(g),
        })
    }
}

/// Publishes the map, the candidates and the visual prompt, and keeps the decisions.
struct Operator {
    bridge: Arc<Bridge>,
    episode_id: u64,
    decisions: Arc<Mutex<Vec<DecisionRecord>>>,
}

impl DecisionObserver for Operator {
    fn decided(&mut self, input: &DecisionInput, decision: &Decision) {
        let rec = DecisionRecord {
            episode_id: self.episode_id,
            step: input.step,
            position: input.pose.position.to_array(),
            heading: input.pose.heading_rad,
            waypoints: input
                .waypoints
                .iter()
                .map(|w| w.position.to_array())
                .collect(),
            choice: decision.choice.clone(),
            stop_score: decision.stop_score,
            probs: decision.probs.clone(),
        };
        {
            let mut d = lock(&self.decisions);
            d.push(rec);
        }
        let b = &self.bridge;
        let (map, wps) = markers(input, &b.cfg.frames.map);
        let prompt = visual_prompt(input);
        {
            let l = lock(&b.link);
            let r = b.rt.block_on(async {
                l.map_markers
                    .publish(&map)
                    .await
                    .map_err(|e| e.to_string())?;
                l.waypoint_markers
                    .publish(&wps)
                    .await
                    .map_err(|e| e.to_string())?;
                if let Some(img) = &prompt {
                    l.visual_prompt
                        .publish(img)
                        .await
                        .map_err(|e| e.to_string())?;
                }
                Ok::<(), String>(())
            });
            if let Err(e) = r {
                tracing::warn!("publishing the operator's topics: {e}");
            }
        }
        if decision.choice == Slot::Stop {
            // No goal answers this decision; the walk to the best stop node that follows is
            // not a decision.
            {
                let mut p = lock(&b.pending);
                *p = None;
            }
        }
        let what = match &decision.choice {
            Slot::Stop => "STOP".to_string(),
            Slot::Ghost(g) => format!("ghost {g}"),
        };
        b.status(&format!(
            "episode {} decision {}: {what}",
            self.episode_id, input.step
        ));
    }
}

fn marker(
    frame: &str,
    ns: &str,
    id: i32,
    kind: u8,
    p: Vec3,
    scale: f64,
    rgba: [f32; 4],
) -> visualization_msgs::Marker {
    visualization_msgs::Marker {
        header: header(frame, now_s()),
        ns: ns.into(),
        id,
        r#type: kind as i32,
        action: visualization_msgs::Marker::ADD as i32,
        pose: geometry_msgs::Pose {
            position: convert::to_ros_point(p),
            orientation: geometry_msgs::Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
        },
        scale: geometry_msgs::Vector3 {
            x: scale,
            y: scale,
            z: scale,
        },
        color: std_msgs::ColorRGBA {
            r: rgba[0],
            g: rgba[1],
            b: rgba[2],
            a: rgba[3],
        },
        ..Default::default()
    }
}

/// The topological map (visited nodes blue, ghosts grey, edges as lines) and this step's
/// waypoints (red).
fn markers(
    input: &DecisionInput,
    frame: &str,
) -> (
    visualization_msgs::MarkerArray,
    visualization_msgs::MarkerArray,
) {
    use visualization_msgs::Marker as M;
    let mut map = vec![M {
        action: M::DELETEALL as i32,
        ..Default::default()
    }];
    let mut id = 0;
    for n in input.map.nodes.values() {
        id += 1;
        map.push(marker(
            frame,
            "visited",
            id,
            M::SPHERE,
            n.position,
            0.3,
            [0.1, 0.3, 1.0, 1.0],
        ));
    }
    for g in input.map.ghosts.values() {
        id += 1;
        map.push(marker(
            frame,
            "ghost",
            id,
            M::SPHERE,
            g.position,
            0.25,
            [0.6, 0.6, 0.6, 0.8],
        ));
    }
    let mut lines = marker(
        frame,
        "edges",
        0,
        M::LINE_LIST,
        Vec3::ZERO,
        0.05,
        [0.1, 0.3, 1.0, 1.0],
    );
    lines.pose.position = Default::default();
    for (a, nbrs) in &input.map.edges {
        for b in nbrs.keys() {
            if let (Some(na), Some(nb)) = (input.map.nodes.get(a), input.map.nodes.get(b)) {
                if a < b {
                    lines.points.push(convert::to_ros_point(na.position));
                    lines.points.push(convert::to_ros_point(nb.position));
                }
            }
        }
    }
    map.push(lines);
    let mut wps = vec![M {
        action: M::DELETEALL as i32,
        ..Default::default()
    }];
    for (i, w) in input.waypoints.iter().enumerate() {
        wps.push(marker(
            frame,
            "waypoints",
            i as i32 + 1,
            M::SPHERE,
            w.position,
            0.2,
            [1.0, 0.1, 0.1, 1.0],
        ));
    }
    (
        visualization_msgs::MarkerArray { markers: map },
        visualization_msgs::MarkerArray { markers: wps },
    )
}

/// The panoramic visual prompt of this step (stitched from the views, the candidates
/// marked), as the large model is shown it.
fn visual_prompt(input: &DecisionInput) -> Option<sensor_msgs::Image> {
    let pano = &input.observation.panorama;
    let cfg = clash_rlmr::pvp::PvpConfig::default();
    let eq = clash_rlmr::pvp::stitch(pano, 90.0, cfg.width_px).ok()?;
    let marks: Vec<_> = input
        .waypoints
        .iter()
        .enumerate()
        .map(|(i, w)| clash_rlmr::pvp::Marker {
            id: i.to_string(),
            heading_rad: w.heading_rad,
            distance_m: w.distance_m,
        })
        .collect();
    let img = clash_rlmr::pvp::draw_pvp(&eq, &marks, &cfg);
    Some(convert::to_image(&img, "base_link", now_s()))
}

/// One decision's latency, from the scan it used arriving to its goal going out.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct DecisionLatency {
    /// Scan received (or, if it was already there, the robot starting to wait) → goal published.
    pub total_ms: f64,
    /// Of which: waiting for the rest of the readings (the panorama, a fresh pose).
    pub wait_ms: f64,
    /// Of which: decoding the scan and image, cutting the views, depth from the scan.
    pub convert_ms: f64,
    /// Of which: waypoints, map, planner, and publishing the goal.
    pub plan_ms: f64,
}

/// What a robot run did.
#[derive(Debug, Clone, Default)]
pub struct RobotReport {
    /// Every decision's latency, in order.
    pub latencies: Vec<DecisionLatency>,
    pub episodes: usize,
    /// Episodes scored by the robot-sim (the rest have the trajectory and decisions only).
    pub scored: usize,
    pub interrupted: bool,
    pub summary: Option<clash_eval::Summary>,
}

/// Builds the agent around the bridge's controller (the robot's `move_base`).
pub type MakeAgent<'a> =
    &'a dyn Fn(
        Box<dyn Controller>,
    ) -> Result<clash_agent::hierarchical::HierarchicalAgent, clash_core::AgentError>;

/// Run episodes on the robot with the agent `make_agent` builds around the bridge's
/// environment and controller; write `episodes.jsonl`, `decisions.jsonl`, `summary.json`
/// (and `run.json`) into `cfg.out` as `clash eval` does.
pub fn run(
    cfg: RobotConfig,
    agent_label: &str,
    make_agent: MakeAgent,
    interrupt: Arc<AtomicBool>,
    progress: &dyn Fn(usize, Option<usize>, &str),
) -> Result<RobotReport, RosError> {
    // One writer per run folder: a second robot (or eval) on it is refused at once.
    let _writer = clash_eval::RunDir::lock(&cfg.out)?;
    let out = cfg.out.clone();
    let bridge = Bridge::connect(cfg, interrupt)?;
    let cfg = &bridge.cfg;
    let mut files = RunFiles::create(&out)?;
    let mut records: Vec<EpisodeRecord> = Vec::new();
    let mut report = RobotReport::default();
    let mut split = "robot".to_string();
    let mut served_ids: Vec<u64> = Vec::new();
    let mut one_shot = cfg.instruction.clone();
    loop {
        if cfg.limit.is_some_and(|n| report.episodes >= n) {
            break;
        }
        // The next episode: the flag's instruction, a robot-sim announcement, or an instruction.
        let episode = if let Some(text) = one_shot.take() {
            Some((robot_episode(report.episodes as u64, "robot", &text), None))
        } else if cfg.instruction.is_some() {
            None
        } else {
            bridge.status("waiting for an episode");
            wait_episode(&bridge, &served_ids)?
        };
        let Some((episode, announce)) = episode else {
            break;
        };
        if let Some(a) = announce.as_ref().filter(|a| !a.split.is_empty()) {
            split = a.split.clone();
        }
        // Readings of the episode: those the sim sent after announcing it (the robot-sim
        // puts the agent at the start pose first), or any that arrive from now on.
        bridge.set_fresh(announce.as_ref().map_or(0.0, |a| a.stamp));
        served_ids.push(episode.episode_id);
        progress(
            report.episodes,
            cfg.limit.or(announce.as_ref().map(|a| a.total)),
            &format!("episode {}", episode.episode_id),
        );
        let ran = run_episode(&bridge, &episode, announce.is_some(), make_agent)?;
        files.append(&ran.record, &ran.decisions)?;
        records.push(ran.record);
        report.episodes += 1;
        report.scored += usize::from(ran.scored);
        if ran.interrupted {
            report.interrupted = true;
            break;
        }
        if let Some(source) = ran.ends_run {
            write_summary(&out, cfg, &split, agent_label, &records)?;
            return Err(RosError::Episode {
                episode_id: episode.episode_id,
                source,
            });
        }
    }
    bridge.status("done");
    report.latencies = lock(&bridge.latencies).clone();
    report.summary = Some(write_summary(&out, cfg, &split, agent_label, &records)?);
    Ok(report)
}

/// A run folder's record files, written as each episode ends.
struct RunFiles {
    jsonl: std::path::PathBuf,
    file: std::fs::File,
    dpath: std::path::PathBuf,
    dfile: std::fs::File,
}

impl RunFiles {
    /// `episodes.jsonl` and `decisions.jsonl` in `out`, emptied (a robot run does not
    /// resume: the robot is not where the cut run left it).
    fn create(out: &std::path::Path) -> Result<Self, RosError> {
        let io = |path: &std::path::Path| {
            let path = path.to_path_buf();
            move |source| RosError::Io { path, source }
        };
        let jsonl = out.join("episodes.jsonl");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(true)
            .write(true)
            .open(&jsonl)
            .map_err(io(&jsonl))?;
        let dpath = out.join("decisions.jsonl");
        let dfile = std::fs::File::create(&dpath).map_err(io(&dpath))?;
        Ok(Self {
            jsonl,
            file,
            dpath,
            dfile,
        })
    }

    /// An episode's record line and its decisions' lines, flushed.
    fn append(
        &mut self,
        rec: &EpisodeRecord,
        decisions: &[DecisionRecord],
    ) -> Result<(), RosError> {
        let mut line = to_json(rec, &self.jsonl)?;
        line.push('\n');
        self.file
            .write_all(line.as_bytes())
            .and_then(|_| self.file.flush())
            .map_err(|source| RosError::Io {
                path: self.jsonl.clone(),
                source,
            })?;
        let mut text = String::new();
        for r in decisions {
            text.push_str(&to_json(r, &self.dpath)?);
            text.push('\n');
        }
        self.dfile
            .write_all(text.as_bytes())
            .and_then(|_| self.dfile.flush())
            .map_err(|source| RosError::Io {
                path: self.dpath.clone(),
                source,
            })
    }
}

/// One episode on the robot, as recorded.
struct Ran {
    record: EpisodeRecord,
    decisions: Vec<DecisionRecord>,
    /// The robot-sim scored it.
    scored: bool,
    interrupted: bool,
    /// The fault that ended the episode and must end the run (no sensor, no master): the
    /// robot cannot go on safely. An episode cut at its step limit is only recorded.
    ends_run: Option<clash_core::AgentError>,
}

/// Run `episode` with a fresh agent, tell the sim it is done, and record it: the sim's
/// score when `scored_by_sim` and it answers, else the trajectory as it stood.
fn run_episode(
    bridge: &Arc<Bridge>,
    episode: &Episode,
    scored_by_sim: bool,
    make_agent: MakeAgent,
) -> Result<Ran, RosError> {
    let cfg = &bridge.cfg;
    *lock(&bridge.counters) = RobotCounters::default();
    let decisions = Arc::new(Mutex::new(Vec::new()));
    let controller = Box::new(MoveBaseController::new(bridge.clone()));
    let mut agent = make_agent(controller)?.with_observer(Box::new(Operator {
        bridge: bridge.clone(),
        episode_id: episode.episode_id,
        decisions: decisions.clone(),
    }));
    let mut env = RobotEnvironment::new(bridge.clone());
    let t0 = Instant::now();
    let result = env
        .reset(episode)
        .map_err(clash_core::AgentError::from)
        .and_then(|_| agent.run_episode(&mut env, episode, episode.episode_id ^ cfg.seed));
    let interrupted = bridge.interrupt.load(Ordering::Relaxed);
    let stopped = result.is_ok();
    let done = EpisodeDone {
        episode_id: episode.episode_id,
        stopped,
    };
    {
        let l = lock(&bridge.link);
        bridge
            .rt
            .block_on(publish_json(&l.done, &cfg.topics.episode_done, &done))?;
    }
    let scored = if scored_by_sim {
        wait_score(bridge, episode.episode_id)
    } else {
        None
    };
    let mut stats = agent.stats();
    stats.extend(lock(&bridge.counters).clone().into_stats());
    let ends_run = match result {
        Err(e @ clash_core::AgentError::Env(CoreError::EpisodeOver)) => {
            stats.set_robot(EPISODE_ERRORS, 1.0);
            tracing::warn!("episode {} recorded as it stood: {e}", episode.episode_id);
            None
        }
        Err(e) => {
            stats.set_robot(EPISODE_ERRORS, 1.0);
            Some(e)
        }
        Ok(_) => None,
    };
    if interrupted {
        stats.set_robot(INTERRUPTED, 1.0);
    }
    let trajectory = lock(&bridge.trajectory).clone();
    let is_scored = scored.is_some();
    let record = match scored {
        Some(mut r) => {
            stats.extend(std::mem::take(&mut r.agent_stats));
            r.agent_stats = stats;
            r.wall_time_s = t0.elapsed().as_secs_f64();
            r
        }
        None => unscored_record(
            episode,
            &trajectory,
            stopped,
            stats,
            t0.elapsed().as_secs_f64(),
        ),
    };
    let decisions = std::mem::take(&mut *lock(&decisions));
    Ok(Ran {
        record,
        decisions,
        scored: is_scored,
        interrupted,
        ends_run,
    })
}

/// `v` as one JSON line of `path`; an error names the file.
fn to_json(v: &impl Serialize, path: &std::path::Path) -> Result<String, RosError> {
    serde_json::to_string(v).map_err(|source| RosError::Json {
        path: path.to_path_buf(),
        source,
    })
}

fn write_summary(
    out: &std::path::Path,
    cfg: &RobotConfig,
    split: &str,
    agent: &str,
    records: &[EpisodeRecord],
) -> Result<clash_eval::Summary, RosError> {
    let manifest = RunManifest {
        split: split.to_string(),
        agent: agent.to_string(),
        data: format!("ros:{}", cfg.master),
        limit: cfg.limit,
        shard: None,
        success_distance: 3.0,
        max_steps: ActionConfig::default().max_steps,
        seed: cfg.seed,
        options: clash_eval::RunOptions {
            controller: Some("move_base".to_string()),
            waypoints: Some("lidar".to_string()),
            ..Default::default()
        },
    };
    let p = out.join("run.json");
    let text = serde_json::to_string_pretty(&manifest).map_err(|source| RosError::Json {
        path: p.clone(),
        source,
    })?;
    std::fs::write(&p, text).map_err(|source| RosError::Io { path: p, source })?;
    Ok(clash_eval::write_outputs(
        out,
        &manifest,
        records,
        records.len(),
        0,
    )?)
}

/// An episode of a real robot: it starts where the robot stands, with no goal.
fn robot_episode(id: u64, scene: &str, text: &str) -> Episode {
    Episode {
        episode_id: id,
        trajectory_id: id,
        scene_id: scene.to_string(),
        start_position: [0.0; 3],
        start_rotation: [0.0, 0.0, 0.0, 1.0],
        info: None,
        goals: Vec::new(),
        instruction: Instruction {
            instruction_text: text.to_string(),
            instruction_tokens: Vec::new(),
        },
        reference_path: None,
        obj_id: None,
        object_category: None,
        object_position: None,
    }
}

/// The next robot-sim announcement (or operator instruction) not served yet; `None` after
/// the sim's end message or when nothing comes within the wait.
fn wait_episode(
    b: &Bridge,
    served: &[u64],
) -> Result<Option<(Episode, Option<Announcement>)>, RosError> {
    let t0 = Instant::now();
    let mut checked = Instant::now();
    loop {
        b.interrupted()?;
        {
            let mut l = lock(&b.latest);
            while let Some(a) = l.announcements.pop_front() {
                if a.end {
                    return Ok(None);
                }
                if !served.contains(&a.episode_id) {
                    l.instructions.clear();
                    let ep = robot_episode(a.episode_id, &a.scene_id, &a.instruction);
                    let ep = Episode {
                        trajectory_id: a.trajectory_id,
                        ..ep
                    };
                    return Ok(Some((ep, Some(a))));
                }
            }
            // An operator's instruction without a sim: only when no sim announces episodes.
            if t0.elapsed() > Duration::from_secs(2) {
                if let Some(text) = l.instructions.pop_front() {
                    let id = served.len() as u64;
                    return Ok(Some((robot_episode(id, "robot", &text), None)));
                }
            }
        }
        if checked.elapsed() > Duration::from_secs(2) {
            checked = Instant::now();
            b.check_master()?;
        }
        if t0.elapsed().as_secs_f64() > b.cfg.episode_wait_s {
            return Err(RosError::Timeout {
                what: "episode announcement or instruction".into(),
                topic: format!("{} / {}", b.cfg.topics.episode, b.cfg.topics.instruction),
                waited_s: t0.elapsed().as_secs_f64(),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_score(b: &Bridge, id: u64) -> Option<EpisodeRecord> {
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < b.cfg.score_wait_s {
        let text = lock(&b.latest).sim_results.remove(&id);
        if let Some(text) = text {
            match serde_json::from_str::<EpisodeRecord>(&text) {
                Ok(r) => return Some(r),
                Err(e) => {
                    tracing::warn!(
                        "{}: the score of episode {id} does not parse: {e}",
                        b.cfg.topics.sim_result
                    );
                    return None;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::warn!(
        "no score for episode {id} on {} within {:.0} s: trajectory and decisions only",
        b.cfg.topics.sim_result,
        b.cfg.score_wait_s
    );
    None
}

/// A record without ground truth: the trajectory the robot saw, its length; no distances.
fn unscored_record(
    ep: &Episode,
    traj: &[Pose],
    stopped: bool,
    stats: Counters,
    wall: f64,
) -> EpisodeRecord {
    let n = traj.len();
    // `0.0 +`: an empty float sum is −0.0, which tables print as "-0.00".
    let tl: f64 = 0.0
        + traj
            .windows(2)
            .map(|w| (w[1].position - w[0].position).length())
            .sum::<f64>();
    let mut measures: BTreeMap<String, Option<f64>> = clash_eval::registry()
        .iter()
        .map(|m| (m.name().to_string(), None))
        .collect();
    measures.insert("tl".into(), Some(tl));
    EpisodeRecord {
        episode_id: ep.episode_id,
        trajectory_id: ep.trajectory_id,
        scene_id: ep.scene_id.clone(),
        measures,
        d0: None,
        stopped,
        trajectory: traj
            .iter()
            .enumerate()
            .map(|(k, p)| TrajectoryPoint {
                position: p.position.to_array(),
                heading: p.heading_rad,
                stop: k + 1 == n,
            })
            .collect(),
        wall_time_s: wall,
        agent_stats: stats,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decisions_jsonl_spells_the_choice_as_before_slots_were_typed() {
        let g4 = Slot::Ghost(clash_core::GhostId::nth(4));
        let rec = |choice: Slot| DecisionRecord {
            episode_id: 7,
            step: 1,
            position: [0.0; 3],
            heading: 0.0,
            waypoints: Vec::new(),
            choice,
            stop_score: 0.2,
            probs: vec![(Slot::Stop, 0.2), (g4.clone(), 0.8)],
        };
        let line = serde_json::to_string(&rec(g4.clone())).expect("json");
        assert!(
            line.contains(r#""choice":{"Ghost":"g4"}"#)
                && line.contains(r#""probs":[["stop",0.2],["g4",0.8]]"#),
            "{line}"
        );
        let stop = serde_json::to_string(&rec(Slot::Stop)).expect("json");
        assert!(stop.contains(r#""choice":"Stop""#), "{stop}");
        let back: DecisionRecord = serde_json::from_str(&line).expect("read");
        assert_eq!(back.choice, g4);
        assert_eq!(back.probs, rec(Slot::Stop).probs);
    }
}
