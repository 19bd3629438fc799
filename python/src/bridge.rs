//! `Agent`: a `clash eval --agent` agent driven one low-level action per `act(observation)`,
//! as habitat-lab's `Agent.act` and a Python policy loop call it.
//!
//! clash's agents drive their environment (`Agent::run_episode` calls `env.step` until the
//! episode ends); habitat's are driven. The agent's episode loop therefore runs on a thread of
//! its own against a [`ChannelEnv`]: its `step(a)` hands `a` to `act`, which returns it to
//! Python, and waits for the next observation, which the next `act` sends. `reset` ends the
//! loop (the agent's next `step` gets `EpisodeOver`, as from `clash eval`'s recorder) and
//! takes the agent back for the next episode. The agent sees the same observations in the
//! same order as under `clash eval`, so it chooses the same actions.

use crate::convert::observation_from_dict;
use crate::errors;
use clap::ValueEnum;
use clash_agent::{make_agent, AgentKind, AgentSpec, WaypointKind};
use clash_control::ControllerKind;
use clash_core::{
    Action, ActionConfig, CoreError, Environment, Episode, Instruction, Observation, Pose,
    SensorConfig, StepOutcome,
};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Mutex;
use std::thread::JoinHandle;

/// Sent to the agent's thread.
enum ToAgent {
    /// The observation after the last action, and whether that action collided.
    Observed(Box<Observation>, bool),
    /// The episode is over (reset, or the agent object is dropped).
    End,
}

/// Sent back by it.
enum FromAgent {
    Act(Action),
    /// The episode loop returned; the agent comes back for the next episode.
    Done(Result<(), String>, Box<dyn clash_core::Agent>),
}

/// The environment the agent's thread sees.
struct ChannelEnv {
    from_python: Receiver<ToAgent>,
    to_python: Sender<FromAgent>,
    current: Observation,
    actions: ActionConfig,
}

impl Environment for ChannelEnv {
    fn reset(&mut self, _episode: &Episode) -> Result<(), CoreError> {
        Err(CoreError::ResetByAgent)
    }
    fn step(&mut self, action: Action) -> Result<StepOutcome, CoreError> {
        if self.to_python.send(FromAgent::Act(action)).is_err() {
            return Err(CoreError::EpisodeOver);
        }
        match self.from_python.recv() {
            Ok(ToAgent::Observed(o, collided)) => {
                self.current = *o;
                Ok(StepOutcome {
                    pose: self.current.pose,
                    collided,
                })
            }
            Ok(ToAgent::End) | Err(_) => Err(CoreError::EpisodeOver),
        }
    }
    fn pose(&self) -> Pose {
        self.current.pose
    }
    fn observe(&mut self) -> Result<Observation, CoreError> {
        Ok(self.current.clone())
    }
    fn observe_parts(&mut self, panorama: bool, lidar: bool) -> Result<Observation, CoreError> {
        let c = &self.current;
        Ok(Observation {
            pose: c.pose,
            panorama: if panorama {
                c.panorama.clone()
            } else {
                clash_core::observation::Panorama { views: Vec::new() }
            },
            lidar: if lidar { c.lidar.clone() } else { None },
        })
    }
    fn action_config(&self) -> ActionConfig {
        self.actions
    }
}

/// An episode whose loop runs on the agent's thread.
struct Running {
    to_agent: Sender<ToAgent>,
    from_agent: Receiver<FromAgent>,
    thread: JoinHandle<()>,
}

struct Inner {
    idle: Option<Box<dyn clash_core::Agent>>,
    running: Option<Running>,
    episodes_started: u64,
}

#[pyclass(module = "clash._clash")]
pub struct Agent {
    inner: Mutex<Inner>,
    name: String,
    sensors: SensorConfig,
    actions: ActionConfig,
    seed: u64,
}

/// `clash eval`'s reasoner and strategy flags, parsed by the command line's own definitions so
/// that Python and the command line accept the same settings with the same checks.
#[derive(clap::Parser)]
#[command(name = "rlmr_options", no_binary_name = true)]
struct ReasonerOptions {
    #[command(flatten)]
    rlmr: clash::rlmr_args::RlmrArgs,
}

/// The reasoner at `url` with `options` (flags of `clash eval --agent clash`, such as
/// `["--tau", "0.99"]` or `["--rlmr-model", "qwen2-vl", "--rlmr-timeout", "60"]`).
fn reasoner_spec(
    url: &str,
    options: Vec<String>,
    spec: &AgentSpec,
) -> PyResult<clash_agent::RlmrSpec> {
    if !url.starts_with("http://") && !url.starts_with("https://") {
        return Err(errors::value(format!(
            "rlmr must be the http(s) base URL of an OpenAI-compatible server, got `{url}` (the simulated reasoner reads the world's geodesics, which an agent given habitat's observations does not have)"
        )));
    }
    if options
        .iter()
        .any(|o| o == "--rlmr" || o.starts_with("--rlmr="))
    {
        return Err(errors::value(
            "give the reasoner's URL as rlmr=, not in rlmr_options",
        ));
    }
    let args = ["--rlmr".to_string(), url.to_string()]
        .into_iter()
        .chain(options);
    let parsed = <ReasonerOptions as clap::Parser>::try_parse_from(args)
        .map_err(|e| errors::value(format!("rlmr_options: {}", e.render().to_string().trim())))?;
    parsed.rlmr.spec(&spec.planner_dir()).map_err(errors::clash)
}

fn parse<T: ValueEnum>(what: &str, s: &str) -> PyResult<T> {
    T::from_str(s, true).map_err(|_| {
        let names: Vec<String> = T::value_variants()
            .iter()
            .filter_map(|v| v.to_possible_value().map(|p| p.get_name().to_string()))
            .collect();
        errors::value(format!("{what} `{s}` is not one of {}", names.join(", ")))
    })
}

/// The instruction and the episode id an observation carries (`instruction` as habitat's
/// `InstructionSensor` gives it: a dict with `text` and `tokens`, or a string).
fn episode_from(d: &Bound<'_, PyDict>, fallback_id: u64, pose: Pose) -> PyResult<Episode> {
    let ins = d.get_item("instruction")?.ok_or_else(|| {
        errors::value("observation has no `instruction` (habitat's InstructionSensor, or VlnEnv's)")
    })?;
    let (text, tokens): (String, Vec<u32>) = if let Ok(s) = ins.extract::<String>() {
        (s, Vec::new())
    } else {
        let text = ins
            .get_item("text")
            .and_then(|t| t.extract::<String>())
            .map_err(|_| {
                errors::value("observation `instruction` has no text (`instruction['text']`)")
            })?;
        let tokens = ins
            .get_item("tokens")
            .ok()
            .and_then(|t| t.extract::<Vec<i64>>().ok())
            .unwrap_or_default()
            .into_iter()
            .filter_map(|t| u32::try_from(t).ok())
            .collect();
        (text, tokens)
    };
    let episode_id = match d.get_item("episode_id")? {
        Some(v) => v.extract::<u64>().map_err(|_| {
            errors::value("observation `episode_id` must be a non-negative integer")
        })?,
        None => fallback_id,
    };
    Ok(Episode {
        episode_id,
        trajectory_id: 0,
        scene_id: String::new(),
        start_position: pose.position.to_array(),
        start_rotation: clash_core::quat_from_heading(pose.heading_rad),
        info: None,
        goals: Vec::new(),
        instruction: Instruction {
            instruction_text: text,
            instruction_tokens: tokens,
        },
        reference_path: None,
        obj_id: None,
        object_category: None,
        object_position: None,
    })
}

impl Inner {
    /// End the running episode and take the agent back.
    fn finish(&mut self) -> PyResult<()> {
        let Some(run) = self.running.take() else {
            return Ok(());
        };
        // The agent is blocked in `step` waiting for an observation: `End` lets it return.
        let _ = run.to_agent.send(ToAgent::End);
        let mut outcome = Err("the agent's thread ended without its agent".to_string());
        while let Ok(m) = run.from_agent.recv() {
            if let FromAgent::Done(r, agent) = m {
                self.idle = Some(agent);
                outcome = r;
                break;
            }
        }
        if run.thread.join().is_err() {
            return Err(errors::ClashError::new_err("the agent's thread panicked"));
        }
        match (outcome, self.idle.is_some()) {
            (_, false) => Err(errors::ClashError::new_err(
                "the agent was lost with its thread",
            )),
            _ => Ok(()),
        }
    }

    /// Wait for the agent's next action.
    fn next_action(&mut self) -> PyResult<Action> {
        let Some(run) = &self.running else {
            return Err(errors::ClashError::new_err("no episode running"));
        };
        match run.from_agent.recv() {
            Ok(FromAgent::Act(a)) => Ok(a),
            Ok(FromAgent::Done(r, agent)) => {
                self.idle = Some(agent);
                if let Some(run) = self.running.take() {
                    let _ = run.thread.join();
                }
                // The loop returned without an action pending: the episode is over for it.
                r.map(|()| Action::Stop)
                    .map_err(errors::ClashError::new_err)
            }
            Err(_) => Err(errors::ClashError::new_err(
                "the agent's thread ended unexpectedly",
            )),
        }
    }
}

#[pymethods]
impl Agent {
    /// `agent`: `random`, `handcrafted`, `rsmp` or `clash` (the agents of `clash eval --agent`
    /// that act from their sensors); `checkpoint`: the RSMP folder (default: the shipped
    /// `models/rsmp-tiny`, found through `CLASH_MODELS_DIR` or beside the executable).
    /// `clash` asks the large reasoner at `rlmr` (an OpenAI-compatible base URL) where UCM
    /// says so; `rlmr_options` are `clash eval`'s reasoner and strategy flags
    /// (`["--strategy", "entropy"]`, `["--tau", "0.99", "--rlmr-model", "qwen2-vl"]`).
    #[new]
    #[pyo3(signature = (agent="rsmp", checkpoint=None, waypoints="lidar", controller="map", seed=0, rgb_px=224, depth_px=256, success_distance=3.0, rlmr=None, rlmr_options=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        agent: &str,
        checkpoint: Option<PathBuf>,
        waypoints: &str,
        controller: &str,
        seed: u64,
        rgb_px: usize,
        depth_px: usize,
        success_distance: f64,
        rlmr: Option<String>,
        rlmr_options: Option<Vec<String>>,
    ) -> PyResult<Self> {
        let kind: AgentKind = parse("agent", agent)?;
        if matches!(kind, AgentKind::Oracle | AgentKind::OracleHier) {
            return Err(errors::value(format!(
                "agent `{agent}` is not available from Python: it reads the simulator's geodesics, which an agent given habitat's observations does not have"
            )));
        }
        let mut spec = AgentSpec::new(kind);
        spec.waypoints = parse::<WaypointKind>("waypoints", waypoints)?;
        spec.controller = parse::<ControllerKind>("controller", controller)?;
        spec.checkpoint = checkpoint;
        spec.success_distance_m = success_distance;
        match (kind, rlmr) {
            (AgentKind::Clash, Some(url)) => {
                spec.rlmr = reasoner_spec(&url, rlmr_options.unwrap_or_default(), &spec)?;
            }
            (AgentKind::Clash, None) => {
                return Err(errors::value(
                    "Agent(\"clash\") needs rlmr=\"http://host:port/v1\", the base URL of an OpenAI-compatible server with a vision-language model",
                ))
            }
            (_, Some(_)) => {
                return Err(errors::value(format!(
                    "rlmr is a setting of agent `clash`, not of `{agent}`"
                )))
            }
            (_, None) if rlmr_options.is_some() => {
                return Err(errors::value(format!(
                    "rlmr_options are settings of agent `clash`, not of `{agent}`"
                )))
            }
            (_, None) => {}
        }
        let built = py.detach(|| make_agent(&spec)).map_err(errors::clash)?;
        let name = built.name();
        let sensors = SensorConfig {
            rgb_size_px: rgb_px,
            depth_size_px: depth_px,
            ..SensorConfig::default()
        };
        Ok(Self {
            inner: Mutex::new(Inner {
                idle: Some(built),
                running: None,
                episodes_started: 0,
            }),
            name,
            sensors,
            actions: ActionConfig::default(),
            seed,
        })
    }

    /// The agent's name as `clash eval` tables print it.
    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }

    /// End the current episode (if any); the next `act` starts a new one.
    fn reset(&self, py: Python<'_>) -> PyResult<()> {
        let mut g = self
            .inner
            .lock()
            .map_err(|_| errors::ClashError::new_err("agent lock poisoned"))?;
        let inner: &mut Inner = &mut g;
        py.detach(|| inner.finish())
    }

    /// The next action id for `observation` (a dict with `rgb`, `depth`, `lidar`,
    /// `position`, `heading`, `instruction`, optionally `episode_id` and `collided`).
    fn act(&self, py: Python<'_>, observation: &Bound<'_, PyDict>) -> PyResult<u8> {
        let obs = observation_from_dict(observation, &self.sensors)?;
        let collided = match observation.get_item("collided")? {
            Some(c) => c
                .extract::<bool>()
                .map_err(|_| errors::value("observation `collided` must be a bool"))?,
            None => false,
        };
        let mut g = self
            .inner
            .lock()
            .map_err(|_| errors::ClashError::new_err("agent lock poisoned"))?;
        if let Some(run) = &g.running {
            if run
                .to_agent
                .send(ToAgent::Observed(Box::new(obs), collided))
                .is_err()
            {
                g.running = None;
                return Err(errors::ClashError::new_err(
                    "the agent's thread ended unexpectedly",
                ));
            }
        } else {
            let episode = episode_from(observation, g.episodes_started, obs.pose)?;
            g.episodes_started += 1;
            let agent = g.idle.take().ok_or_else(|| {
                errors::ClashError::new_err("the agent was lost by an earlier error")
            })?;
            g.running = Some(self.spawn(agent, episode, obs));
        }
        let inner: &mut Inner = &mut g;
        let a = py.detach(|| inner.next_action())?;
        Ok(a.id())
    }
}

impl Agent {
    fn spawn(
        &self,
        mut agent: Box<dyn clash_core::Agent>,
        episode: Episode,
        first: Observation,
    ) -> Running {
        let (to_agent, from_python) = channel();
        let (to_python, from_agent) = channel();
        let seed = clash_eval::runner::seed_for(self.seed, episode.episode_id);
        let actions = self.actions;
        let thread = std::thread::spawn(move || {
            let mut env = ChannelEnv {
                from_python,
                to_python: to_python.clone(),
                current: first,
                actions,
            };
            let r = agent
                .run_episode(&mut env, &episode, seed)
                .map_err(|e| e.to_string());
            let _ = to_python.send(FromAgent::Done(r, agent));
        });
        Running {
            to_agent,
            from_agent,
            thread,
        }
    }
}

impl Drop for Agent {
    fn drop(&mut self) {
        if let Ok(mut g) = self.inner.lock() {
            // Errors here have nowhere to go: the episode is abandoned with the object.
            let _ = g.finish();
        }
    }
}
