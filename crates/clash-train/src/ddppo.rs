//! Training the learned point-goal controller with PPO on the built-in world (DD-PPO's
//! recipe, Wijmans et al. 2019, as habitat-lab's `ppo`/`ddppo` trainers run it, on one
//! process): `N` environments stepped in parallel (rayon), rollouts of `T` steps, GAE
//! (γ 0.99, λ 0.95), the clipped surrogate (ε 0.2), the clipped value loss, an entropy bonus,
//! a few epochs of minibatches over environments (whole sequences, for the GRU), Adam,
//! gradient-norm clipping, linear learning-rate decay.
//!
//! Reward as habitat's PointNav (`PointNavDatasetV1` tasks, `RLEnv.get_reward`): the decrease
//! of the geodesic distance to the goal, a slack penalty per step, and a success bonus when
//! STOP is called within the success radius. Episodes: point goals 0.5–3 m away on the train
//! scenes ([`clash_world::pointgoal`]), ending at STOP or after `max_episode_steps` actions.
//!
//! Deviation: habitat's DD-PPO runs one worker per GPU with its own environments and
//! all-reduces gradients (with preemption of stragglers); on one CPU that decentralised
//! part is a single learner, which is what DD-PPO reduces to with one worker.
//! Resume restarts Adam's moments (they are not saved); the weights, the update count and the
//! random streams (seeded by update) continue.

use crate::{Progress, TrainError};
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use clash_core::{Action, ActionConfig, Environment, SensorConfig};
use clash_ddppo::controller::{point_goal, push_normalised_depth, sample};
use clash_ddppo::model::{DdppoConfig, DdppoNet, PolicyInput, ACTIONS, NO_ACTION};
use clash_ddppo::ppo;
use clash_world::pointgoal::{GoalSite, PointGoal, PointGoalSampling};
use clash_world::{scene_id, SceneLibrary, WorldEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// The PPO settings. Defaults: habitat-lab's `ddppo_pointnav.yaml` where it applies
/// (clip 0.2, 2 epochs, 2 minibatches, value 0.5, entropy 0.01, eps 1e-5,
/// γ 0.99, τ 0.95, reward 2.5 / −0.01), with 32 environments × 32-step rollouts (habitat:
/// 64 steps; the GRU's backward pass through time is per step, so shorter sequences over
/// more environments train faster on a CPU for the same 1024 frames an update) and
/// `max_grad_norm` 0.5 (habitat 0.2, with its larger batches) and learning rate 1e-3
/// (habitat 2.5e-4: with it the small policy first learns to STOP at once — a random walk
/// earns −0.01 a step, stopping 0 — and after 40 updates still succeeds in 2 % of episodes;
/// with 1e-3, 75 % after 60 updates), decayed linearly to 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdppoTrainConfig {
    pub envs: usize,
    pub rollout_steps: usize,
    pub updates: usize,
    pub ppo_epochs: usize,
    pub minibatches: usize,
    pub lr: f64,
    pub adam_eps: f64,
    pub linear_lr_decay: bool,
    pub clip: f64,
    pub value_coef: f64,
    pub entropy_coef: f64,
    pub max_grad_norm: f64,
    pub gamma: f64,
    pub gae_lambda: f64,
    pub success_reward: f64,
    pub slack_reward: f64,
    /// Added on every action that collided (habitat's PointNav has none; with sliding on, a
    /// policy without it learns to scrape along walls, which a robot must not).
    pub collision_reward: f64,
    /// STOP within this geodesic distance of the goal is a success (the controller's
    /// `reached` radius: the forward step).
    pub success_radius_m: f64,
    pub max_episode_steps: usize,
    pub goals: PointGoalSampling,
    /// Episodes drawn around one goal before a new goal (and scene) is drawn: the goal's
    /// distance field is the costly part of an episode's set-up.
    pub episodes_per_goal: usize,
    /// Slide along obstacles (R2R-CE's setting; the shipped model trains with it on).
    pub sliding: bool,
    /// Write a checkpoint every this many updates (and at the end).
    pub checkpoint_every: usize,
    pub seed: u64,
}

impl Default for DdppoTrainConfig {
    fn default() -> Self {
        Self {
            envs: 32,
            rollout_steps: 32,
            updates: 1200,
            ppo_epochs: 2,
            minibatches: 2,
            lr: 1e-3,
            adam_eps: 1e-5,
            linear_lr_decay: true,
            clip: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.01,
            max_grad_norm: 0.5,
            gamma: 0.99,
            gae_lambda: 0.95,
            success_reward: 2.5,
            slack_reward: -0.01,
            collision_reward: -0.1,
            success_radius_m: 0.25,
            max_episode_steps: 60,
            goals: PointGoalSampling::default(),
            episodes_per_goal: 4,
            sliding: true,
            checkpoint_every: 50,
            seed: 0,
        }
    }
}

impl DdppoTrainConfig {
    pub fn validate(&self) -> Result<(), TrainError> {
        let bad = |m: String| Err(TrainError::Setting(m));
        if self.envs == 0 || self.rollout_steps == 0 || self.ppo_epochs == 0 {
            return bad("envs, rollout_steps and ppo_epochs must be positive".into());
        }
        if self.minibatches == 0 || self.minibatches > self.envs {
            return bad(format!(
                "minibatches {} must be between 1 and envs {}",
                self.minibatches, self.envs
            ));
        }
        if self.max_episode_steps == 0 {
            return bad("max_episode_steps must be positive".into());
        }
        let g = &self.goals;
        if !(g.min_distance_m > 0.0 && g.min_distance_m <= g.max_distance_m) {
            return bad(format!(
                "goal distances {}–{} m must be positive and ordered",
                g.min_distance_m, g.max_distance_m
            ));
        }
        Ok(())
    }
}

/// One line of the learning curve (`train_log.jsonl`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct UpdateLog {
    pub update: usize,
    pub frames: u64,
    /// Over the last 200 finished episodes.
    pub success: f64,
    pub spl: f64,
    pub episode_reward: f64,
    pub collisions_per_episode: f64,
    pub episodes: u64,
    pub value_loss: f64,
    pub policy_loss: f64,
    pub entropy: f64,
    pub grad_norm: f64,
    pub lr: f64,
    pub frames_per_s: f64,
    /// Seconds of this update spent stepping/rendering the environments, in the policy's
    /// forward passes during the rollout, and in the PPO update.
    pub env_s: f64,
    pub act_s: f64,
    pub learn_s: f64,
}

/// `train_state.json`: where a run stands, for resume.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainState {
    pub updates_done: usize,
    pub frames: u64,
    pub episodes: u64,
    pub config: DdppoTrainConfig,
    pub model: DdppoConfig,
    pub seconds: f64,
}

/// Where a training run's checkpoint came from, as the user started it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSource {
    /// The command line that reproduces it.
    pub command: String,
    /// The dataset folder whose train scenes it trained on.
    pub data: String,
}

/// The checkpoint's `provenance`: its [`RunSource`] and how far training got. Fields in
/// alphabetical order, as the earlier untyped record was written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub command: String,
    pub data: String,
    pub frames: u64,
    /// A remark on the checkpoint (the shipped model's says it predates seeded weights).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// The training settings (absent in checkpoints written before they were recorded here;
    /// the run folder's [`STATE_FILE`] has them too).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_config: Option<DdppoTrainConfig>,
    pub train_scenes: usize,
    /// Training wall time, whole seconds.
    pub train_seconds: f64,
    pub updates: usize,
}

pub const STATE_FILE: &str = "train_state.json";
pub const LOG_FILE: &str = "train_log.jsonl";

#[derive(Debug, Clone, Copy, Default)]
struct Finished {
    success: bool,
    spl: f64,
    reward: f64,
    collisions: usize,
}

/// One training environment: the world, its point goal and the running episode.
struct PgEnv {
    env: WorldEnv,
    scenes: Arc<Vec<String>>,
    site: Option<GoalSite>,
    site_episodes: usize,
    goal: PointGoal,
    prev_dist: f64,
    steps: usize,
    path_m: f64,
    reward: f64,
    collisions: usize,
    prev_action: usize,
    rng: ChaCha8Rng,
}

impl PgEnv {
    fn new(
        lib: Arc<SceneLibrary>,
        scenes: Arc<Vec<String>>,
        cfg: &DdppoTrainConfig,
        rng: ChaCha8Rng,
    ) -> Result<Self, TrainError> {
        let sensors = SensorConfig {
            rgb: false,
            ..SensorConfig::default()
        };
        let env = WorldEnv::new(lib, sensors, ActionConfig::default());
        let mut e = Self {
            env,
            scenes,
            site: None,
            site_episodes: 0,
            goal: PointGoal {
                scene_id: String::new(),
                start: clash_core::Pose::new(clash_core::Vec3::ZERO, 0.0),
                goal: clash_core::Vec3::ZERO,
                geodesic_m: 0.0,
                euclidean_m: 0.0,
            },
            prev_dist: 0.0,
            steps: 0,
            path_m: 0.0,
            reward: 0.0,
            collisions: 0,
            prev_action: NO_ACTION,
            rng,
        };
        e.new_episode(cfg)?;
        Ok(e)
    }

    fn new_episode(&mut self, cfg: &DdppoTrainConfig) -> Result<(), TrainError> {
        for _ in 0..16 {
            if self.site.is_none() || self.site_episodes >= cfg.episodes_per_goal.max(1) {
                let name = &self.scenes[self.rng.gen_range(0..self.scenes.len())];
                self.env.use_scene(&scene_id(name))?;
                let world = self.env.world()?.clone();
                self.site = GoalSite::draw(&world, &cfg.goals, &mut self.rng);
                self.site_episodes = 0;
            }
            let Some(site) = &self.site else { continue };
            let world = self.env.world()?.clone();
            let id = scene_id(&world.scene.name);
            self.site_episodes += 1;
            if let Some(g) = site.start(&world, &id, &cfg.goals, &mut self.rng) {
                self.env.place(&id, g.start)?;
                self.prev_dist = g.geodesic_m;
                self.goal = g;
                self.steps = 0;
                self.path_m = 0.0;
                self.reward = 0.0;
                self.collisions = 0;
                self.prev_action = NO_ACTION;
                return Ok(());
            }
            // A goal without a valid start nearby (a closet): draw another.
            self.site = None;
        }
        Err(TrainError::Setting(
            "no point goal could be drawn in 16 tries: the goal distances do not fit the houses"
                .into(),
        ))
    }

    fn distance_to_goal(&self) -> Result<f64, TrainError> {
        let world = self.env.world()?;
        Ok(self.site.as_ref().map_or(f64::INFINITY, |s| {
            s.distance(world, self.env.pose().position)
        }))
    }

    /// Normalised depth and point goal of the current pose.
    fn observe(
        &mut self,
        model: &DdppoConfig,
        depth: &mut Vec<f32>,
    ) -> Result<[f32; 3], TrainError> {
        let d = self.env.front_depth(model.depth_px)?;
        push_normalised_depth(&d, model.depth_max_m, depth).map_err(|e| {
            TrainError::Setting(format!("front depth in {}: {e}", self.goal.scene_id))
        })?;
        Ok(point_goal(&self.env.pose(), self.goal.goal))
    }

    /// Take action `a`; returns (reward, done, the finished episode if done).
    fn step(
        &mut self,
        a: usize,
        cfg: &DdppoTrainConfig,
    ) -> Result<(f32, bool, Option<Finished>), TrainError> {
        let action = Action::from_id(a as u8).unwrap_or(Action::Stop);
        let mut r = cfg.slack_reward;
        let mut done = false;
        let mut success = false;
        if action == Action::Stop {
            done = true;
            success = self.prev_dist < cfg.success_radius_m;
            if success {
                r += cfg.success_reward;
            }
        } else {
            let before = self.env.pose().position;
            let o = self.env.step(action)?;
            self.steps += 1;
            self.path_m += (o.pose.position - before).length();
            if o.collided {
                self.collisions += 1;
                r += cfg.collision_reward;
            }
            let d = self.distance_to_goal()?;
            // An unreachable reading (a pose snapped beside the free grid) gives no shaping.
            if d.is_finite() && self.prev_dist.is_finite() {
                r += self.prev_dist - d;
            }
            self.prev_dist = d;
            if self.steps >= cfg.max_episode_steps {
                done = true;
            }
        }
        self.reward += r;
        self.prev_action = a;
        let finished = done.then(|| Finished {
            success,
            spl: if success {
                self.goal.geodesic_m / self.path_m.max(self.goal.geodesic_m).max(1e-9)
            } else {
                0.0
            },
            reward: self.reward,
            collisions: self.collisions,
        });
        Ok((r as f32, done, finished))
    }
}

/// The rollout buffer of one update, time-major (`t·N + i`).
struct Rollout {
    depth: Vec<f32>,
    goal: Vec<f32>,
    prev: Vec<usize>,
    actions: Vec<usize>,
    logp: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    /// 0 where an episode starts at this step (the GRU state is cleared).
    masks: Vec<f32>,
}

/// What one environment step gives: (reward, done, the finished episode if done).
type StepResult = Result<(f32, bool, Option<Finished>), TrainError>;
/// One environment's observation: normalised depth and point goal.
type ObsResult = Result<(Vec<f32>, [f32; 3]), TrainError>;

/// Train a policy into `out` (resuming from `out/train_state.json` when `resume`). Progress
/// goes to `progress` (one status line per update, a report line per checkpoint).
#[allow(clippy::too_many_arguments)]
pub fn train(
    lib_dir: &Path,
    train_scenes: Vec<String>,
    model: DdppoConfig,
    cfg: &DdppoTrainConfig,
    out: &Path,
    resume: bool,
    source: RunSource,
    progress: &dyn Progress,
) -> Result<TrainState, TrainError> {
    cfg.validate()?;
    model.validate().map_err(TrainError::Setting)?;
    if train_scenes.is_empty() {
        return Err(TrainError::Setting("no train scenes".into()));
    }
    let scenes = train_scenes.len();
    let dev = Device::Cpu;
    let mut varmap = VarMap::new();
    let net = DdppoNet::new(model, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let mut state = start_state(out, resume, model, cfg, &net, &mut varmap, progress)?;
    std::fs::create_dir_all(out).map_err(TrainError::io(out))?;
    let vars = varmap.all_vars();
    let mut opt = AdamW::new(
        vars.clone(),
        ParamsAdamW {
            lr: cfg.lr,
            eps: cfg.adam_eps,
            weight_decay: 0.0,
            ..Default::default()
        },
    )?;
    let mut w = Workers::new(lib_dir, train_scenes, model, cfg, &net, state.updates_done)?;
    let log_path = out.join(LOG_FILE);
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(TrainError::io(&log_path))?;
    progress.begin("ddppo updates", cfg.updates);
    progress.advance(state.updates_done.min(cfg.updates));
    let t_start = Instant::now();
    let seconds_before = state.seconds;
    while state.updates_done < cfg.updates {
        let t_update = Instant::now();
        let frac = state.updates_done as f64 / cfg.updates as f64;
        let lr = if cfg.linear_lr_decay {
            cfg.lr * (1.0 - frac)
        } else {
            cfg.lr
        };
        opt.set_learning_rate(lr);
        let h0 = w.hidden.clone();
        let (ro, times) = w.rollout(&net, cfg, &mut state)?;
        state.frames += (cfg.rollout_steps * cfg.envs) as u64;
        let tl = Instant::now();
        let (adv, ret) = w.advantages(&net, &ro, cfg)?;
        let batch = Learn {
            ro: &ro,
            adv: &adv,
            ret: &ret,
            h0: &h0,
        };
        let means = ppo_epochs(&net, &mut opt, &vars, batch, cfg, &mut w.act_rng)?;
        state.updates_done += 1;
        state.seconds = seconds_before + t_start.elapsed().as_secs_f64();
        let entry = w.update_log(
            &state,
            means,
            lr,
            t_update,
            times,
            tl.elapsed().as_secs_f64(),
        );
        use std::io::Write;
        let line = serde_json::to_string(&entry).map_err(|source| TrainError::Json {
            path: log_path.clone(),
            source,
        })?;
        writeln!(log, "{line}").map_err(TrainError::io(&log_path))?;
        progress.status(&format!(
            "success {:.2} spl {:.2} reward {:.2} entropy {:.2} · {:.0} frames/s",
            entry.success, entry.spl, entry.episode_reward, entry.entropy, entry.frames_per_s
        ));
        progress.advance(1);
        if state
            .updates_done
            .is_multiple_of(cfg.checkpoint_every.max(1))
            || state.updates_done == cfg.updates
        {
            save_all(out, &model, &varmap, &state, &source, scenes)?;
            progress.report(&format!(
                "update {} · {} frames · success {:.3} spl {:.3} · env {:.2}s act {:.2}s learn {:.2}s",
                state.updates_done, state.frames, entry.success, entry.spl, entry.env_s, entry.act_s, entry.learn_s
            ));
        }
    }
    progress.end();
    save_all(out, &model, &varmap, &state, &source, scenes)?;
    Ok(state)
}

/// The state a run starts from: `out`'s, its weights loaded, when `resume` finds one (of the
/// same model), else a fresh one with the network initialised from the seed.
fn start_state(
    out: &Path,
    resume: bool,
    model: DdppoConfig,
    cfg: &DdppoTrainConfig,
    net: &DdppoNet,
    varmap: &mut VarMap,
    progress: &dyn Progress,
) -> Result<TrainState, TrainError> {
    let state_path = out.join(STATE_FILE);
    let mut state = TrainState {
        updates_done: 0,
        frames: 0,
        episodes: 0,
        config: *cfg,
        model,
        seconds: 0.0,
    };
    if !(resume && state_path.is_file()) {
        net.initialise(varmap, cfg.seed)?;
        return Ok(state);
    }
    let text = std::fs::read_to_string(&state_path).map_err(TrainError::io(&state_path))?;
    let s: TrainState = serde_json::from_str(&text).map_err(|source| TrainError::Json {
        path: state_path.clone(),
        source,
    })?;
    if s.model != model {
        return Err(TrainError::Setting(format!(
            "{} was trained with another model config; train into a new folder",
            out.display()
        )));
    }
    let weights = out.join(clash_ddppo::checkpoint::MODEL_FILE);
    varmap
        .load(&weights)
        .map_err(|e| TrainError::Setting(format!("resume from {}: {e}", weights.display())))?;
    state.updates_done = s.updates_done;
    state.frames = s.frames;
    state.episodes = s.episodes;
    state.seconds = s.seconds;
    progress.report(&format!(
        "resuming {} at update {} ({} frames)",
        out.display(),
        s.updates_done,
        s.frames
    ));
    Ok(state)
}

/// The environments being rolled out and what carries over between updates: their
/// observations, the GRU state and its masks, the recent episodes the log averages, and the
/// generator of actions and minibatch orders.
struct Workers {
    envs: Vec<PgEnv>,
    model: DdppoConfig,
    hidden: Tensor,
    masks_now: Vec<f32>,
    obs_depth: Vec<f32>,
    obs_goal: Vec<f32>,
    recent: VecDeque<Finished>,
    act_rng: ChaCha8Rng,
}

/// Seconds of a rollout spent stepping the environments and choosing actions.
#[derive(Clone, Copy)]
struct RolloutTimes {
    env_s: f64,
    act_s: f64,
}

impl Workers {
    /// `cfg.envs` environments on `train_scenes`, seeded from the run's seed and the updates
    /// done (a resumed run draws new episodes), with their first observations.
    fn new(
        lib_dir: &Path,
        train_scenes: Vec<String>,
        model: DdppoConfig,
        cfg: &DdppoTrainConfig,
        net: &DdppoNet,
        updates_done: usize,
    ) -> Result<Self, TrainError> {
        let nav = clash_world::nav::NavConfig {
            allow_sliding: cfg.sliding,
            ..Default::default()
        };
        let lib = Arc::new(SceneLibrary::new(lib_dir, nav));
        let scenes = Arc::new(train_scenes);
        let seed = cfg.seed ^ (updates_done as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let envs: Vec<PgEnv> = (0..cfg.envs)
            .map(|i| {
                PgEnv::new(
                    lib.clone(),
                    scenes.clone(),
                    cfg,
                    ChaCha8Rng::seed_from_u64(seed.wrapping_add(i as u64 * 7919)),
                )
            })
            .collect::<Result<_, _>>()?;
        let n = cfg.envs;
        let pp = model.depth_px * model.depth_px;
        let mut w = Self {
            envs,
            model,
            hidden: net.zero_hidden(n, &Device::Cpu)?,
            masks_now: vec![0f32; n],
            obs_depth: vec![0f32; n * pp],
            obs_goal: vec![0f32; n * 3],
            recent: VecDeque::new(),
            act_rng: ChaCha8Rng::seed_from_u64(seed ^ 0xACDC),
        };
        observe_all(&mut w.envs, &model, &mut w.obs_depth, &mut w.obs_goal)?;
        Ok(w)
    }

    /// The policy's input at the current observations.
    fn input(&self) -> Result<(PolicyInput, Tensor), TrainError> {
        let dev = Device::Cpu;
        let prev: Vec<usize> = self.envs.iter().map(|e| e.prev_action).collect();
        let input = PolicyInput::from_host(
            self.obs_depth.clone(),
            self.obs_goal.clone(),
            &prev,
            self.model.depth_px,
            &dev,
        )?;
        let mask = Tensor::from_vec(self.masks_now.clone(), (self.envs.len(), 1), &dev)?;
        Ok((input, mask))
    }

    /// `cfg.rollout_steps` steps of every environment with actions sampled from the policy;
    /// finished episodes are counted in `state` and kept for the log.
    fn rollout(
        &mut self,
        net: &DdppoNet,
        cfg: &DdppoTrainConfig,
        state: &mut TrainState,
    ) -> Result<(Rollout, RolloutTimes), TrainError> {
        let (n, t_len) = (cfg.envs, cfg.rollout_steps);
        let pp = self.model.depth_px * self.model.depth_px;
        let mut times = RolloutTimes {
            env_s: 0.0,
            act_s: 0.0,
        };
        let mut ro = Rollout {
            depth: Vec::with_capacity(t_len * n * pp),
            goal: Vec::with_capacity(t_len * n * 3),
            prev: Vec::with_capacity(t_len * n),
            actions: Vec::with_capacity(t_len * n),
            logp: Vec::with_capacity(t_len * n),
            values: Vec::with_capacity(t_len * n),
            rewards: Vec::with_capacity(t_len * n),
            dones: Vec::with_capacity(t_len * n),
            masks: Vec::with_capacity(t_len * n),
        };
        for _t in 0..t_len {
            let ta = Instant::now();
            let prev: Vec<usize> = self.envs.iter().map(|e| e.prev_action).collect();
            let (input, mask) = self.input()?;
            let o = net.forward(&input, &self.hidden, &mask)?;
            self.hidden = o.hidden.detach();
            let logp = clash_ddppo::model::log_softmax(&o.logits)?.to_vec2::<f32>()?;
            let values = o.values.to_vec1::<f32>()?;
            let actions: Vec<usize> = logp
                .iter()
                .map(|lp| {
                    let p: Vec<f32> = lp.iter().map(|x| x.exp()).collect();
                    sample(&p, self.act_rng.gen::<f32>())
                })
                .collect();
            times.act_s += ta.elapsed().as_secs_f64();
            ro.depth.extend_from_slice(&self.obs_depth);
            ro.goal.extend_from_slice(&self.obs_goal);
            ro.prev.extend_from_slice(&prev);
            ro.masks.extend_from_slice(&self.masks_now);
            for i in 0..n {
                ro.actions.push(actions[i]);
                ro.logp.push(logp[i][actions[i]]);
                ro.values.push(values[i]);
            }
            let te = Instant::now();
            self.step_all(&actions, cfg, state, &mut ro)?;
            times.env_s += te.elapsed().as_secs_f64();
        }
        Ok((ro, times))
    }

    /// Step every environment with its action (a finished episode is replaced by a new one
    /// at once), then observe them all.
    fn step_all(
        &mut self,
        actions: &[usize],
        cfg: &DdppoTrainConfig,
        state: &mut TrainState,
        ro: &mut Rollout,
    ) -> Result<(), TrainError> {
        let results: Vec<StepResult> = self
            .envs
            .par_iter_mut()
            .zip(actions.par_iter())
            .map(|(e, &a)| {
                let r = e.step(a, cfg)?;
                if r.1 {
                    e.new_episode(cfg)?;
                }
                Ok(r)
            })
            .collect();
        for (i, r) in results.into_iter().enumerate() {
            let (reward, done, fin) = r?;
            ro.rewards.push(reward);
            ro.dones.push(done);
            self.masks_now[i] = if done { 0.0 } else { 1.0 };
            if let Some(f) = fin {
                state.episodes += 1;
                self.recent.push_back(f);
                if self.recent.len() > 200 {
                    self.recent.pop_front();
                }
            }
        }
        observe_all(
            &mut self.envs,
            &self.model,
            &mut self.obs_depth,
            &mut self.obs_goal,
        )
    }

    /// GAE advantages (normalised) and returns of the rollout, bootstrapped from the values
    /// of the states after it.
    fn advantages(
        &self,
        net: &DdppoNet,
        ro: &Rollout,
        cfg: &DdppoTrainConfig,
    ) -> Result<(Vec<f32>, Vec<f32>), TrainError> {
        let (n, t_len) = (cfg.envs, cfg.rollout_steps);
        let (input, mask) = self.input()?;
        let last = net
            .forward(&input, &self.hidden, &mask)?
            .values
            .to_vec1::<f32>()?;
        let mut adv = vec![0f32; t_len * n];
        let mut ret = vec![0f32; t_len * n];
        for i in 0..n {
            let col = |v: &[f32]| (0..t_len).map(|t| v[t * n + i]).collect::<Vec<f32>>();
            let dones: Vec<bool> = (0..t_len).map(|t| ro.dones[t * n + i]).collect();
            let (a, r) = ppo::gae(
                &col(&ro.rewards),
                &col(&ro.values),
                &dones,
                last[i],
                cfg.gamma as f32,
                cfg.gae_lambda as f32,
            );
            for t in 0..t_len {
                adv[t * n + i] = a[t];
                ret[t * n + i] = r[t];
            }
        }
        Ok((ppo::normalize_advantages(&adv), ret))
    }

    /// The update's line of `train_log.jsonl`: the recent episodes' success, SPL, reward and
    /// collisions, the losses' means and the time spent.
    fn update_log(
        &self,
        state: &TrainState,
        m: LossMeans,
        lr: f64,
        t_update: Instant,
        times: RolloutTimes,
        learn_s: f64,
    ) -> UpdateLog {
        let recent = &self.recent;
        let k = recent.len().max(1) as f64;
        let frames = (self.envs.len() * state.config.rollout_steps) as f64;
        UpdateLog {
            update: state.updates_done,
            frames: state.frames,
            success: recent.iter().filter(|f| f.success).count() as f64 / k,
            spl: recent.iter().map(|f| f.spl).sum::<f64>() / k,
            episode_reward: recent.iter().map(|f| f.reward).sum::<f64>() / k,
            collisions_per_episode: recent.iter().map(|f| f.collisions as f64).sum::<f64>() / k,
            episodes: state.episodes,
            value_loss: m.value_loss,
            policy_loss: m.policy_loss,
            entropy: m.entropy,
            grad_norm: m.grad_norm,
            lr,
            frames_per_s: frames / t_update.elapsed().as_secs_f64(),
            env_s: times.env_s,
            act_s: times.act_s,
            learn_s,
        }
    }
}

/// What an update learns from: the rollout, its advantages and returns, and the GRU state
/// it started from.
#[derive(Clone, Copy)]
struct Learn<'a> {
    ro: &'a Rollout,
    adv: &'a [f32],
    ret: &'a [f32],
    h0: &'a Tensor,
}

/// The means over an update's minibatches.
#[derive(Clone, Copy)]
struct LossMeans {
    value_loss: f64,
    policy_loss: f64,
    entropy: f64,
    grad_norm: f64,
}

/// PPO epochs over minibatches of whole environment sequences (the GRU runs over each).
fn ppo_epochs(
    net: &DdppoNet,
    opt: &mut AdamW,
    vars: &[candle_core::Var],
    l: Learn,
    cfg: &DdppoTrainConfig,
    rng: &mut ChaCha8Rng,
) -> Result<LossMeans, TrainError> {
    let mut sums = [0f64; 4];
    let mut count = 0f64;
    let mut order: Vec<usize> = (0..cfg.envs).collect();
    for _ in 0..cfg.ppo_epochs {
        shuffle(&mut order, rng);
        for chunk in order.chunks(cfg.envs.div_ceil(cfg.minibatches)) {
            let (vl, pl, ent, gn) = ppo_minibatch(net, opt, vars, l, cfg, chunk)?;
            sums[0] += vl;
            sums[1] += pl;
            sums[2] += ent;
            sums[3] += gn;
            count += 1.0;
        }
    }
    Ok(LossMeans {
        value_loss: sums[0] / count,
        policy_loss: sums[1] / count,
        entropy: sums[2] / count,
        grad_norm: sums[3] / count,
    })
}

/// One optimiser step on the environments in `chunk`: (value loss, policy loss, entropy,
/// gradient norm before clipping).
fn ppo_minibatch(
    net: &DdppoNet,
    opt: &mut AdamW,
    vars: &[candle_core::Var],
    l: Learn,
    cfg: &DdppoTrainConfig,
    chunk: &[usize],
) -> Result<(f64, f64, f64, f64), TrainError> {
    let dev = Device::Cpu;
    let (n, t_len) = (cfg.envs, cfg.rollout_steps);
    let ro = l.ro;
    let px = net.config.depth_px;
    let pp = px * px;
    let b = chunk.len();
    let pick_f = |v: &[f32], w: usize| {
        let mut o = Vec::with_capacity(t_len * b * w);
        for t in 0..t_len {
            for &i in chunk {
                let k = (t * n + i) * w;
                o.extend_from_slice(&v[k..k + w]);
            }
        }
        o
    };
    let pick_u = |v: &[usize]| -> Vec<usize> {
        (0..t_len)
            .flat_map(|t| chunk.iter().map(move |&i| t * n + i))
            .map(|k| v[k])
            .collect()
    };
    let acts = pick_u(&ro.actions);
    let input = PolicyInput::from_host(
        pick_f(&ro.depth, pp),
        pick_f(&ro.goal, 3),
        &pick_u(&ro.prev),
        px,
        &dev,
    )?;
    let masks = Tensor::from_vec(pick_f(&ro.masks, 1), (t_len, b), &dev)?;
    let idx = Tensor::from_vec(
        chunk.iter().map(|&i| i as u32).collect::<Vec<u32>>(),
        b,
        &dev,
    )?;
    let h0b = l.h0.index_select(&idx, 0)?;
    let o = net.forward_sequence(&input, &h0b, &masks)?;
    let mut onehot = vec![0f32; t_len * b * ACTIONS];
    for (k, &a) in acts.iter().enumerate() {
        onehot[k * ACTIONS + a] = 1.0;
    }
    let onehot = Tensor::from_vec(onehot, (t_len * b, ACTIONS), &dev)?;
    let (logp, entropy) = ppo::action_log_probs_and_entropy(&o.logits, &onehot)?;
    let old_logp = Tensor::from_vec(pick_f(&ro.logp, 1), t_len * b, &dev)?;
    let advt = Tensor::from_vec(pick_f(l.adv, 1), t_len * b, &dev)?;
    let old_v = Tensor::from_vec(pick_f(&ro.values, 1), t_len * b, &dev)?;
    let rett = Tensor::from_vec(pick_f(l.ret, 1), t_len * b, &dev)?;
    let pl = ppo::clipped_surrogate(&logp, &old_logp, &advt, cfg.clip)?;
    let vl = ppo::clipped_value_loss(&o.values, &old_v, &rett, cfg.clip)?;
    let ent = entropy.mean_all()?;
    let loss = ((&pl + (&vl * cfg.value_coef)?)? - (&ent * cfg.entropy_coef)?)?;
    let mut grads = loss.backward()?;
    let gn = ppo::clip_grad_norm(&mut grads, vars, cfg.max_grad_norm)?;
    opt.step(&grads)?;
    Ok((
        vl.to_scalar::<f32>()? as f64,
        pl.to_scalar::<f32>()? as f64,
        ent.to_scalar::<f32>()? as f64,
        gn,
    ))
}

fn save_all(
    out: &Path,
    model: &DdppoConfig,
    varmap: &VarMap,
    state: &TrainState,
    source: &RunSource,
    train_scenes: usize,
) -> Result<(), TrainError> {
    let prov = Provenance {
        command: source.command.clone(),
        data: source.data.clone(),
        frames: state.frames,
        note: None,
        train_config: Some(state.config),
        train_scenes,
        train_seconds: state.seconds.round(),
        updates: state.updates_done,
    };
    clash_ddppo::checkpoint::save(out, model, varmap, &prov)
        .map_err(|e| TrainError::Setting(e.to_string()))?;
    let path = out.join(STATE_FILE);
    let text = serde_json::to_string_pretty(state).map_err(|source| TrainError::Json {
        path: path.clone(),
        source,
    })?;
    std::fs::write(&path, text + "\n").map_err(TrainError::io(&path))?;
    Ok(())
}

fn observe_all(
    envs: &mut [PgEnv],
    model: &DdppoConfig,
    depth: &mut [f32],
    goal: &mut [f32],
) -> Result<(), TrainError> {
    let pp = model.depth_px * model.depth_px;
    let obs: Vec<ObsResult> = envs
        .par_iter_mut()
        .map(|e| {
            let mut d = Vec::with_capacity(pp);
            let g = e.observe(model, &mut d)?;
            Ok((d, g))
        })
        .collect();
    for (i, o) in obs.into_iter().enumerate() {
        let (d, g) = o?;
        depth[i * pp..(i + 1) * pp].copy_from_slice(&d);
        goal[i * 3..(i + 1) * 3].copy_from_slice(&g);
    }
    Ok(())
}

fn shuffle(v: &mut [usize], rng: &mut ChaCha8Rng) {
    for i in (1..v.len()).rev() {
        let j = rng.gen_range(0..=i);
        v.swap(i, j);
    }
}
