//! Training and data collection for clash, as library functions with serde config structs
//! (the way `clash-cwp/src/train.rs` trains the waypoint predictor); the `clash` binary only
//! parses arguments, shows progress and prints.
//!
//! - [`rsmp`]: the small planner on the built-in world (paper Sec. RSMP; training as in
//!   CLASH's [`ss_trainer_CLASH.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/ss_trainer_CLASH.py): imitation learning with DAgger, sample ratio 0.75): the
//!   pruned text encoder, the view CNN trained on the world's free labels
//!   ([`rsmp::labels`]), the confounder dictionaries, and the DAgger rounds;
//! - [`rollouts`]: the hierarchical agent with RSMP rolled out in parallel (DAgger samples,
//!   calibration records, the periodic validation);
//! - [`calibrate`]: UCM's calibration records (paper Sec. UCM: 50 % of train) and τ with its
//!   held-out coverage;
//! - [`ddppo`]: the learned point-goal controller, PPO on point goals of the train scenes;
//! - [`pointnav`]: every point-goal controller scored on the same point goals;
//! - [`waypoints`]: the learned waypoint predictor's training samples and its coverage.
//!
//! Everything here needs the simulator's privileged geodesics (the teacher, the waypoint
//! targets), so it runs on the built-in world. Long work reports through [`Progress`].

pub mod calibrate;
pub mod ddppo;
pub mod error;
pub mod pointnav;
pub mod progress;
pub mod rollouts;
pub mod rsmp;
pub mod scenes;
pub mod waypoints;

pub use error::TrainError;
pub use progress::{Progress, Silent};
