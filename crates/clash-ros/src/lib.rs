//! The agent as a ROS 1 node and the built-in world as a ROS 1 robot.
//!
//! The paper deploys CLASH on a wheeled robot (Sec. "Real-world Experiments"): a panoramic
//! camera without depth, a base-mounted LiDAR, the training-free LiDAR waypoints and ROS
//! `move_base` as the SLAM-based point-goal controller. This crate is that bridge, on
//! roslibrust's native ROS 1 backend (TCPROS and the master's XML-RPC; no rosbridge):
//!
//! - [`robot`]: `clash robot`, the same hierarchical agent as `clash eval` (LiDAR waypoints →
//!   topological map → RSMP, with UCM + a large reasoner for `--agent clash`) reading a
//!   `LaserScan`, the pose from odometry or TF and an equirectangular `Image`, and walking by
//!   sending each chosen waypoint to `move_base` through its actionlib topics;
//! - [`sim`]: `clash robot-sim`, an environment (the built-in world) behind those topics,
//!   with a `move_base` action server that executes goals with a clash controller, and the
//!   episode's goal kept to the scorer;
//! - [`convert`]: frames (REP 103/105 against Habitat's), scans (REP 117's inf/NaN), images,
//!   the equirectangular panorama cut into the planner's 12 views;
//! - [`node`]: the master, topic names, errors.
//!
//! Message types are generated at build time from the `.msg` files vendored in `msgs/`
//! (Debian's ros-*-msgs, unchanged, each with its COPYRIGHT), so the crate builds without
//! ROS. The robot has no depth camera: the planner's depth input is made from the LiDAR scan
//! ([`clash_core::lidar_depth`]).

pub mod convert;
pub mod node;
pub mod robot;
pub mod sim;

/// ROS 1 message types generated from `msgs/`.
pub mod msgs {
    #![allow(
        clippy::all,
        clippy::pedantic,
        non_snake_case,
        non_camel_case_types,
        unused,
        missing_docs
    )]
    include!(concat!(env!("OUT_DIR"), "/ros_msgs.rs"));
}

pub use node::{resolve_master, Announcement, EpisodeDone, Frames, RosError, Topics};
