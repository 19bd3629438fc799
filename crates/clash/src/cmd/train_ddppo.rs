//! `clash train ddppo`: the learned point-goal controller, PPO on the built-in train scenes.

use crate::cmd::numeric::{at_least_one, non_negative, positive, unit};
use crate::dataset::ensure_builtin;
use crate::progress::Bars;
use anyhow::Result;
use clash_ddppo::DdppoConfig;
use clash_train::ddppo::{train, DdppoTrainConfig, RunSource};
use clash_train::scenes::scene_names;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DdppoArgs {
    /// Dataset directory (its train scenes are used); the built-in default when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Checkpoint folder to write (config.json, model.safetensors, train_state.json,
    /// train_log.jsonl).
    #[arg(long, default_value = "models/ddppo-tiny")]
    out: PathBuf,
    /// PPO updates (each: envs × rollout-steps frames).
    #[arg(long, default_value_t = DdppoTrainConfig::default().updates, value_parser = at_least_one)]
    updates: usize,
    /// Environments stepped in parallel.
    #[arg(long, default_value_t = DdppoTrainConfig::default().envs, value_parser = at_least_one)]
    envs: usize,
    /// Steps per rollout.
    #[arg(long, default_value_t = DdppoTrainConfig::default().rollout_steps, value_parser = at_least_one)]
    rollout_steps: usize,
    #[arg(long, default_value_t = DdppoTrainConfig::default().ppo_epochs, value_parser = at_least_one)]
    ppo_epochs: usize,
    #[arg(long, default_value_t = DdppoTrainConfig::default().minibatches, value_parser = at_least_one)]
    minibatches: usize,
    #[arg(long, default_value_t = DdppoTrainConfig::default().lr, value_parser = positive)]
    lr: f64,
    #[arg(long, default_value_t = DdppoTrainConfig::default().entropy_coef, value_parser = non_negative)]
    entropy_coef: f64,
    /// Reward added on every action that collided (0 = habitat's PointNav reward).
    #[arg(long, default_value_t = DdppoTrainConfig::default().collision_reward, allow_hyphen_values = true)]
    collision_reward: f64,
    #[arg(long, default_value_t = DdppoTrainConfig::default().clip, value_parser = unit)]
    clip: f64,
    /// STOP within this geodesic distance of the goal is a success, metres.
    #[arg(long, default_value_t = DdppoTrainConfig::default().success_radius_m, value_parser = positive)]
    success_radius: f64,
    /// Actions before an episode times out.
    #[arg(long, default_value_t = DdppoTrainConfig::default().max_episode_steps, value_parser = at_least_one)]
    max_episode_steps: usize,
    /// Goals at least this far (straight line), metres.
    #[arg(long, default_value_t = 0.5, value_parser = positive)]
    min_goal_distance: f64,
    /// Goals at most this far, metres.
    #[arg(long, default_value_t = 3.0, value_parser = positive)]
    max_goal_distance: f64,
    /// Train with sliding off (blocked moves stop at the contact).
    #[arg(long)]
    no_sliding: bool,
    /// Write a checkpoint every this many updates.
    #[arg(long, default_value_t = DdppoTrainConfig::default().checkpoint_every, value_parser = at_least_one)]
    checkpoint_every: usize,
    /// Continue the run in --out from its train_state.json (weights, update count; Adam's
    /// moments restart).
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

impl DdppoArgs {
    fn config(&self) -> DdppoTrainConfig {
        let mut c = DdppoTrainConfig {
            envs: self.envs,
            rollout_steps: self.rollout_steps,
            updates: self.updates,
            ppo_epochs: self.ppo_epochs,
            minibatches: self.minibatches,
            lr: self.lr,
            entropy_coef: self.entropy_coef,
            collision_reward: self.collision_reward,
            clip: self.clip,
            success_radius_m: self.success_radius,
            max_episode_steps: self.max_episode_steps,
            sliding: !self.no_sliding,
            checkpoint_every: self.checkpoint_every,
            seed: self.seed,
            ..Default::default()
        };
        c.goals.min_distance_m = self.min_goal_distance;
        c.goals.max_distance_m = self.max_goal_distance;
        c
    }
}

pub fn run(a: DdppoArgs) -> Result<()> {
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let scenes = scene_names(&data, "train-")?;
    let cfg = a.config();
    // The command as a user types it (the binary may sit anywhere).
    let command: Vec<String> = std::iter::once("clash".to_string())
        .chain(std::env::args().skip(1))
        .collect();
    let source = RunSource {
        command: command.join(" "),
        data: data.display().to_string(),
    };
    let t0 = std::time::Instant::now();
    let state = train(
        &data.join("scenes"),
        scenes,
        DdppoConfig::tiny(),
        &cfg,
        &a.out,
        a.resume,
        source,
        &Bars::default(),
    )?;
    println!(
        "trained {} updates ({} frames, {} episodes) in {:.0} s this run ({:.0} s in all); checkpoint in {}",
        state.updates_done,
        state.frames,
        state.episodes,
        t0.elapsed().as_secs_f64(),
        state.seconds,
        a.out.display()
    );
    Ok(())
}
