//! Reaching the ROS master, the topic names both sides share, and the errors.

use crate::msgs::std_msgs;
use roslibrust::ros1::{MasterClient, NodeHandle, Publisher};
use serde::{Deserialize, Serialize};
use std::time::Duration;
use thiserror::Error;

/// Where the master is: the flag, else `$ROS_MASTER_URI`, else `http://localhost:11311`.
pub fn resolve_master(flag: Option<&str>) -> String {
    flag.map(str::to_string)
        .or_else(|| {
            std::env::var("ROS_MASTER_URI")
                .ok()
                .filter(|s| !s.is_empty())
        })
        .unwrap_or_else(|| "http://localhost:11311".into())
}

/// Errors of the ROS bridge; each names the master, topic or file it is about.
#[derive(Debug, Error)]
pub enum RosError {
    #[error("cannot reach the ROS master at {master} (is roscore running? set --ros-master or ROS_MASTER_URI): {source}")]
    Master {
        master: String,
        #[source]
        source: roslibrust::ros1::NodeError,
    },
    #[error("ROS master at {master}: {what}")]
    MasterGone { master: String, what: String },
    #[error("{what} on {topic}: {source}")]
    Topic {
        what: String,
        topic: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("no {what} on {topic} for {waited_s:.1} s; gave up")]
    Timeout {
        what: String,
        topic: String,
        waited_s: f64,
    },
    #[error("{topic}: {reason}")]
    BadMessage { topic: String, reason: String },
    #[error("interrupted (Ctrl-C)")]
    Interrupted,
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Agent(#[from] clash_core::AgentError),
    #[error("episode {episode_id} ended the run (what it recorded is written): {source}")]
    Episode {
        episode_id: u64,
        #[source]
        source: clash_core::AgentError,
    },
    #[error("{path}: {source}")]
    Json {
        path: std::path::PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error(transparent)]
    Env(#[from] clash_core::CoreError),
    #[error(transparent)]
    Eval(#[from] clash_eval::EvalError),
    #[error("cannot start the async runtime: {0}")]
    Runtime(#[source] std::io::Error),
}

impl RosError {
    /// A lock shared between the node's tasks was poisoned by a panic in one of them.
    pub(crate) fn poisoned(what: impl Into<String>) -> Self {
        RosError::BadMessage {
            topic: what.into(),
            reason: "lock poisoned by a panic in another task".into(),
        }
    }

    pub(crate) fn topic(
        what: impl Into<String>,
        topic: &str,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        RosError::Topic {
            what: what.into(),
            topic: topic.to_string(),
            source: source.into(),
        }
    }
}

/// Advertise `$topic` with type `$t` on node `$nh` (queue 4), or return the error naming it.
macro_rules! advertise {
    ($nh:expr, $t:ty, $topic:expr, $latch:expr) => {
        $nh.advertise::<$t>(&$topic, 4, $latch)
            .await
            .map_err(|e| RosError::topic("advertising", &$topic, e))?
    };
}
pub(crate) use advertise;

/// Register a node named `name` with the master at `master`, or say clearly that it cannot
/// be reached (within `timeout`).
pub async fn connect(master: &str, name: &str, timeout: Duration) -> Result<NodeHandle, RosError> {
    match tokio::time::timeout(timeout, NodeHandle::new(master, name)).await {
        Ok(Ok(nh)) => Ok(nh),
        Ok(Err(source)) => Err(RosError::Master {
            master: master.to_string(),
            source,
        }),
        Err(_) => Err(RosError::MasterGone {
            master: master.to_string(),
            what: format!("no answer within {:.0} s", timeout.as_secs_f64()),
        }),
    }
}

/// What the master says of a node now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MasterState {
    /// The master answers and still lists the node on `topic`.
    Registered,
    /// The master answers but does not know the node: it was restarted.
    Restarted,
    /// The master does not answer.
    Down,
}

/// Ask the master whether node `name` still publishes or subscribes `topic` (a restarted
/// master forgets every node; ROS 1 nodes must then register again).
pub async fn master_state(master: &str, name: &str, topic: &str) -> MasterState {
    let probe = async {
        let client = MasterClient::new(master, "http://localhost:0", "/clash_watchdog").await?;
        client.get_system_state().await
    };
    match tokio::time::timeout(Duration::from_secs(3), probe).await {
        Ok(Ok(state)) => {
            let name = if name.starts_with('/') {
                name.to_string()
            } else {
                format!("/{name}")
            };
            if state.is_publishing(topic, &name) || state.is_subscribed(topic, &name) {
                MasterState::Registered
            } else {
                MasterState::Restarted
            }
        }
        _ => MasterState::Down,
    }
}

/// Topic names. The defaults are the usual ones (`/scan`, `/odom`, `/tf`, `move_base`);
/// `/clash/*` are this project's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Topics {
    pub scan: String,
    pub odom: String,
    pub tf: String,
    /// The equirectangular panorama, `sensor_msgs/Image`.
    pub panorama: String,
    /// The instruction, `std_msgs/String` (latched by the sim; an operator on a robot).
    pub instruction: String,
    /// The robot-sim's episode announcements (JSON in `std_msgs/String`, no goal).
    pub episode: String,
    /// The agent's end-of-episode report (JSON in `std_msgs/String`).
    pub episode_done: String,
    /// The robot-sim's scores of an ended episode (JSON `EpisodeRecord`), for the scorer.
    pub sim_result: String,
    /// The agent's state in words, for the operator.
    pub status: String,
    pub map_markers: String,
    pub waypoint_markers: String,
    /// The panoramic visual prompt the large model is shown (`sensor_msgs/Image`).
    pub visual_prompt: String,
    /// The `move_base` action namespace (`<ns>/goal`, `/status`, `/result`, `/cancel`).
    pub move_base: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            scan: "/scan".into(),
            odom: "/odom".into(),
            tf: "/tf".into(),
            panorama: "/camera/panorama".into(),
            instruction: "/clash/instruction".into(),
            episode: "/clash/episode".into(),
            episode_done: "/clash/episode_done".into(),
            sim_result: "/clash/sim/result".into(),
            status: "/clash/status".into(),
            map_markers: "/clash/map".into(),
            waypoint_markers: "/clash/waypoints".into(),
            visual_prompt: "/clash/visual_prompt".into(),
            move_base: "/move_base".into(),
        }
    }
}

impl Topics {
    pub fn move_base(&self, leaf: &str) -> String {
        format!("{}/{leaf}", self.move_base.trim_end_matches('/'))
    }
}

/// Frame names (REP 105).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Frames {
    pub map: String,
    pub odom: String,
    pub base: String,
}

impl Default for Frames {
    fn default() -> Self {
        Self {
            map: "map".into(),
            odom: "odom".into(),
            base: "base_link".into(),
        }
    }
}

/// A robot-sim episode announcement: what a robot would be told, never the goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Announcement {
    pub episode_id: u64,
    pub trajectory_id: u64,
    pub scene_id: String,
    pub split: String,
    pub instruction: String,
    /// 0-based position in the served list, and its length.
    pub index: usize,
    pub total: usize,
    /// True on the message sent after the last episode.
    #[serde(default)]
    pub end: bool,
    /// When it was sent (seconds since the Unix epoch): sensor readings stamped before it
    /// belong to the previous episode.
    #[serde(default)]
    pub stamp: f64,
}

/// The agent's end-of-episode report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeDone {
    pub episode_id: u64,
    /// Whether the agent called STOP (false when it gave up on an error or was interrupted).
    pub stopped: bool,
}

/// Publish a JSON value as a `std_msgs/String`.
pub(crate) async fn publish_json<T: Serialize>(
    p: &Publisher<std_msgs::String>,
    topic: &str,
    value: &T,
) -> Result<(), RosError> {
    let data = serde_json::to_string(value).map_err(|e| RosError::topic("encoding", topic, e))?;
    p.publish(&std_msgs::String { data })
        .await
        .map_err(|e| RosError::topic("publishing", topic, e))
}
