//! `VlnEnv` and `VectorVlnEnv`: episodes of a dataset in the built-in world, one low-level
//! action per `step`, scored at the episode's end by `clash eval`'s recorder and measures
//! (`clash_eval::Recorder`, `record_from_trace`), so `info` holds the numbers `clash eval`
//! writes for the same trajectory.

use crate::convert::{observation_dict, pack, record_dict, Packed};
use crate::errors;
// `Environment`: the recorder's methods are the trait's.
use clash_core::{Action, ActionConfig, Environment, Episode, Observation, SensorConfig};
use clash_data::{Dataset, GtFile};
use clash_eval::runner::{record_from_trace, EpisodeRecord};
use clash_eval::Recorder;
use clash_world::{nav::NavConfig, SceneLibrary, WorldEnv};
use numpy::PyArray1;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use rayon::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

/// The episodes of one split and the scenes they are in.
pub struct Source {
    pub episodes: Vec<Episode>,
    pub gt: Option<GtFile>,
    pub library: Arc<SceneLibrary>,
}

/// Settings shared by the environments of one `VlnEnv` / `VectorVlnEnv`.
#[derive(Clone, Copy)]
pub struct Settings {
    pub sensors: SensorConfig,
    pub actions: ActionConfig,
    pub success_distance: f64,
}

impl Source {
    /// The split `split` of `data` (the built-in default dataset when `None`), its first
    /// `limit` episodes; checked as `clash eval` checks it.
    pub fn load(
        data: Option<PathBuf>,
        split: &str,
        limit: Option<usize>,
        sliding: bool,
    ) -> anyhow::Result<Self> {
        let dir = match data {
            Some(d) => d,
            None => clash::dataset::ensure_builtin()?,
        };
        let ds = Dataset::new(&dir);
        let episodes = clash::job::planned_episodes(&ds, split, limit, None)?;
        if let Some(e) = episodes.iter().find(|e| !e.scene_id.starts_with("clash/")) {
            anyhow::bail!(
                "episode {} of {split} in {} is in scene `{}`, which is not a scene of the built-in world (Matterport scenes need habitat-sim)",
                e.episode_id,
                dir.display(),
                e.scene_id
            );
        }
        if episodes.is_empty() {
            anyhow::bail!("split {split} of {} has no episodes", dir.display());
        }
        let gt = ds.gt(split)?;
        if let Some(g) = &gt {
            clash_data::check_gt_matches(&clash_data::split_paths(&dir, split).1, &episodes, g)?;
        }
        let nav = NavConfig {
            allow_sliding: sliding,
            ..Default::default()
        };
        let library = Arc::new(SceneLibrary::new(dir.join("scenes"), nav));
        Ok(Self {
            episodes,
            gt,
            library,
        })
    }
}

/// One episode in progress.
struct Running {
    rec: Recorder<WorldEnv>,
    index: usize,
    started: Instant,
}

enum Phase {
    /// No episode yet (`reset` first).
    Idle,
    Running(Box<Running>),
    /// The episode ended at STOP or the step limit (`reset` for the next).
    Ended,
}

/// What one `step` did.
pub struct Stepped {
    pub observation: Observation,
    /// The move was blocked (in part); agents' controllers react to it.
    pub collided: bool,
    /// Metres of geodesic distance to the goal gained by the step.
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
    /// The episode's record when this step ended it.
    pub record: Option<EpisodeRecord>,
}

/// One environment: walks `order` (indices into the source's episodes), round and round.
pub struct EnvCore {
    source: Arc<Source>,
    settings: Settings,
    order: Vec<usize>,
    next: usize,
    phase: Phase,
}

impl EnvCore {
    pub fn new(source: Arc<Source>, settings: Settings, order: Vec<usize>) -> Self {
        Self {
            source,
            settings,
            order,
            next: 0,
            phase: Phase::Idle,
        }
    }

    /// `n` environments over one source: environment `i` walks episodes `i, i + n, …`.
    pub fn interleaved(source: &Arc<Source>, settings: Settings, n: usize) -> Vec<Self> {
        let total = source.episodes.len();
        (0..n)
            .map(|i| Self::new(source.clone(), settings, (i..total).step_by(n).collect()))
            .collect()
    }

    pub fn episode(&self) -> Option<&Episode> {
        match &self.phase {
            Phase::Running(r) => self.source.episodes.get(r.index),
            _ => None,
        }
    }

    /// Start the episode at `index` of the split, or this environment's next one.
    pub fn reset(&mut self, index: Option<usize>) -> anyhow::Result<Observation> {
        let n = self.source.episodes.len();
        let index = match index {
            Some(i) if i >= n => {
                anyhow::bail!("episode index {i} is out of range: the split has {n} episodes")
            }
            Some(i) => i,
            None => {
                let i = self.order[self.next % self.order.len()];
                self.next += 1;
                i
            }
        };
        self.phase = Phase::Idle;
        let env = WorldEnv::new(
            self.source.library.clone(),
            self.settings.sensors,
            self.settings.actions,
        );
        let episode = &self.source.episodes[index];
        let mut rec = Recorder::start(env, episode, self.settings.actions.max_steps)?;
        let observation = rec.observe()?;
        self.phase = Phase::Running(Box::new(Running {
            rec,
            index,
            started: Instant::now(),
        }));
        Ok(observation)
    }

    /// One low-level action. An error if no episode is running.
    pub fn step(&mut self, action: Action) -> Result<Stepped, StepError> {
        let Phase::Running(run) = &mut self.phase else {
            return Err(match self.phase {
                Phase::Ended => StepError::Over,
                _ => StepError::NotStarted,
            });
        };
        let before = run.rec.trace.distances.last().copied();
        let collided = run
            .rec
            .step(action)
            .map_err(|e| StepError::Env(e.into()))?
            .collided;
        let after = run.rec.trace.distances.last().copied();
        let reward = match (before, after) {
            (Some(b), Some(a)) if a.is_finite() && b.is_finite() => b - a,
            _ => 0.0,
        };
        let observation = run.rec.observe().map_err(|e| StepError::Env(e.into()))?;
        if !run.rec.is_over() {
            return Ok(Stepped {
                observation,
                collided,
                reward,
                terminated: false,
                truncated: false,
                record: None,
            });
        }
        let Phase::Running(run) = std::mem::replace(&mut self.phase, Phase::Ended) else {
            return Err(StepError::NotStarted);
        };
        let episode = &self.source.episodes[run.index];
        let wall = run.started.elapsed().as_secs_f64();
        let trace = run.rec.finish();
        let gt = self
            .source
            .gt
            .as_ref()
            .and_then(|g| g.get(&episode.episode_id.to_string()));
        let record = record_from_trace(
            episode,
            gt,
            self.settings.success_distance,
            &trace,
            wall,
            Default::default(),
        );
        Ok(Stepped {
            observation,
            collided,
            reward,
            terminated: trace.stopped,
            truncated: !trace.stopped,
            record: Some(record),
        })
    }
}

/// Why a step failed.
pub enum StepError {
    NotStarted,
    Over,
    Env(anyhow::Error),
}

impl From<StepError> for PyErr {
    fn from(e: StepError) -> PyErr {
        match e {
            StepError::NotStarted => errors::ClashError::new_err("step before reset: call reset() to start an episode"),
            StepError::Over => errors::EpisodeOverError::new_err(
                "step after the episode ended (at STOP or the step limit): call reset() for the next episode",
            ),
            StepError::Env(e) => errors::clash(e),
        }
    }
}

/// The sensors and actions asked for from Python.
#[allow(clippy::too_many_arguments)]
fn settings(
    num_views: usize,
    rgb_px: usize,
    depth_px: usize,
    hfov_deg: f64,
    lidar: bool,
    max_steps: usize,
    success_distance: f64,
) -> PyResult<Settings> {
    if num_views == 0 || (rgb_px == 0 && depth_px == 0 && !lidar) {
        return Err(errors::value(
            "the environment renders nothing: num_views must be ≥ 1 and one of rgb_px, depth_px, lidar set",
        ));
    }
    if !(hfov_deg > 0.0 && hfov_deg < 180.0) {
        return Err(errors::value(format!(
            "hfov_deg {hfov_deg} is not in (0, 180)"
        )));
    }
    if max_steps == 0 || !(success_distance.is_finite() && success_distance > 0.0) {
        return Err(errors::value(format!(
            "max_steps ({max_steps}) must be ≥ 1 and success_distance ({success_distance}) a positive number of metres"
        )));
    }
    let mut sensors = SensorConfig {
        num_views,
        rgb_size_px: rgb_px,
        depth_size_px: depth_px,
        hfov_deg,
        rgb: rgb_px > 0,
        depth: depth_px > 0,
        ..SensorConfig::default()
    };
    sensors.lidar.enabled = lidar;
    Ok(Settings {
        sensors,
        actions: ActionConfig {
            max_steps,
            ..ActionConfig::default()
        },
        success_distance,
    })
}

fn load_source(
    data: Option<PathBuf>,
    split: &str,
    limit: Option<usize>,
    sliding: bool,
) -> PyResult<Arc<Source>> {
    Source::load(data, split, limit, sliding)
        .map(Arc::new)
        .map_err(errors::dataset)
}

/// The built-in world as a gymnasium-style environment (see `clash.VlnEnv`, which wraps it).
#[pyclass(module = "clash._clash")]
pub struct VlnEnv {
    core: EnvCore,
    pose: bool,
}

#[pymethods]
impl VlnEnv {
    #[new]
    #[pyo3(signature = (data=None, split="val_unseen", limit=None, num_views=12, rgb_px=224, depth_px=256, hfov_deg=90.0, lidar=true, pose=false, max_steps=500, success_distance=3.0, sliding=true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        data: Option<PathBuf>,
        split: &str,
        limit: Option<usize>,
        num_views: usize,
        rgb_px: usize,
        depth_px: usize,
        hfov_deg: f64,
        lidar: bool,
        pose: bool,
        max_steps: usize,
        success_distance: f64,
        sliding: bool,
    ) -> PyResult<Self> {
        let s = settings(
            num_views,
            rgb_px,
            depth_px,
            hfov_deg,
            lidar,
            max_steps,
            success_distance,
        )?;
        let split = split.to_string();
        let source = py.detach(|| load_source(data, &split, limit, sliding))?;
        let order = (0..source.episodes.len()).collect();
        Ok(Self {
            core: EnvCore::new(source, s, order),
            pose,
        })
    }

    /// Number of episodes in the split (after `limit`).
    #[getter]
    fn num_episodes(&self) -> usize {
        self.core.source.episodes.len()
    }

    /// Episode ids of the split, in file order.
    #[getter]
    fn episode_ids(&self) -> Vec<u64> {
        self.core
            .source
            .episodes
            .iter()
            .map(|e| e.episode_id)
            .collect()
    }

    /// Start the next episode (or the one at `index`); the observation dict.
    #[pyo3(signature = (index=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        index: Option<usize>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let core = &mut self.core;
        let obs = py
            .detach(|| core.reset(index).map(|o| pack(&[&o])))
            .map_err(errors::clash)?;
        let episode = self.core.episode().cloned();
        let d = observation_dict(py, obs, episode.as_ref(), self.pose)?;
        d.set_item("collided", false)?;
        Ok(d)
    }

    /// One action (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT):
    /// `(observation, reward, terminated, truncated, info)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: i64,
    ) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
        let action = errors::action(action)?;
        let episode = self.core.episode().cloned();
        let core = &mut self.core;
        let (out, packed) = py.detach(|| {
            core.step(action).map(|s| {
                let p = pack(&[&s.observation]);
                (s, p)
            })
        })?;
        stepped_tuple(py, out, packed, episode.as_ref(), self.pose)
    }
}

fn stepped_tuple<'py>(
    py: Python<'py>,
    out: Stepped,
    packed: Packed,
    episode: Option<&Episode>,
    pose: bool,
) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
    let obs = observation_dict(py, packed, episode, pose)?;
    obs.set_item("collided", out.collided)?;
    let info = match &out.record {
        Some(r) => record_dict(py, r)?,
        None => PyDict::new(py),
    };
    (obs, out.reward, out.terminated, out.truncated, info).into_pyobject(py)
}

/// `n` environments stepped together on rayon's threads, the GIL released (see
/// `clash.VectorVlnEnv`). Environment `i` walks episodes `i, i + n, i + 2n, …`; one that ends
/// is reset to its next episode in the same `step` (its `info` holds the finished episode's
/// record, its observation is the new episode's first).
#[pyclass(module = "clash._clash")]
pub struct VectorVlnEnv {
    envs: Vec<EnvCore>,
    pose: bool,
}

#[pymethods]
impl VectorVlnEnv {
    #[new]
    #[pyo3(signature = (num_envs, data=None, split="val_unseen", limit=None, num_views=12, rgb_px=224, depth_px=256, hfov_deg=90.0, lidar=true, pose=false, max_steps=500, success_distance=3.0, sliding=true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        data: Option<PathBuf>,
        split: &str,
        limit: Option<usize>,
        num_views: usize,
        rgb_px: usize,
        depth_px: usize,
        hfov_deg: f64,
        lidar: bool,
        pose: bool,
        max_steps: usize,
        success_distance: f64,
        sliding: bool,
    ) -> PyResult<Self> {
        let s = settings(
            num_views,
            rgb_px,
            depth_px,
            hfov_deg,
            lidar,
            max_steps,
            success_distance,
        )?;
        let split = split.to_string();
        let source = py.detach(|| load_source(data, &split, limit, sliding))?;
        let n = source.episodes.len();
        if num_envs == 0 || num_envs > n {
            return Err(errors::value(format!(
                "num_envs {num_envs} must be between 1 and the split's {n} episodes"
            )));
        }
        Ok(Self {
            envs: EnvCore::interleaved(&source, s, num_envs),
            pose,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Reset every environment to its next episode: the stacked observation dict.
    fn reset<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let envs = &mut self.envs;
        let obs = py
            .detach(|| {
                envs.par_iter_mut()
                    .map(|e| e.reset(None))
                    .collect::<anyhow::Result<Vec<_>>>()
                    .map(|o| pack(&o.iter().collect::<Vec<_>>()))
            })
            .map_err(errors::clash)?;
        let episodes: Vec<Option<Episode>> =
            self.envs.iter().map(|e| e.episode().cloned()).collect();
        let n = episodes.len();
        let d = crate::convert::stacked_dict(py, obs, &episodes, self.pose)?;
        d.set_item("collided", PyArray1::from_vec(py, vec![false; n]))?;
        Ok(d)
    }

    /// One action per environment (a sequence or 1-D integer array of length `num_envs`):
    /// `(observations, rewards, terminated, truncated, infos)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: Vec<i64>,
    ) -> PyResult<Bound<'py, pyo3::types::PyTuple>> {
        if actions.len() != self.envs.len() {
            return Err(errors::value(format!(
                "{} actions for {} environments: pass one action id per environment",
                actions.len(),
                self.envs.len()
            )));
        }
        let actions = actions
            .into_iter()
            .map(errors::action)
            .collect::<PyResult<Vec<_>>>()?;
        let envs = &mut self.envs;
        let (steps, packed) = py.detach(|| -> Result<_, StepError> {
            let results = envs
                .par_iter_mut()
                .zip(actions)
                .map(|(e, a)| {
                    let mut s = e.step(a)?;
                    if s.record.is_some() {
                        // Its next episode's first observation; nothing collided there.
                        s.observation = e.reset(None).map_err(StepError::Env)?;
                        s.collided = false;
                    }
                    Ok(s)
                })
                .collect::<Result<Vec<Stepped>, StepError>>()?;
            let obs: Vec<&Observation> = results.iter().map(|s| &s.observation).collect();
            let packed = pack(&obs);
            Ok((results, packed))
        })?;
        let (mut rewards, mut term, mut trunc, mut collided) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let infos = PyList::empty(py);
        for s in &steps {
            rewards.push(s.reward);
            term.push(s.terminated);
            trunc.push(s.truncated);
            collided.push(s.collided);
            infos.append(match &s.record {
                Some(r) => record_dict(py, r)?,
                None => PyDict::new(py),
            })?;
        }
        let episodes: Vec<Option<Episode>> =
            self.envs.iter().map(|e| e.episode().cloned()).collect();
        let obs = crate::convert::stacked_dict(py, packed, &episodes, self.pose)?;
        obs.set_item("collided", PyArray1::from_vec(py, collided))?;
        let rewards = PyArray1::from_vec(py, rewards);
        let term = PyArray1::from_vec(py, term);
        let trunc = PyArray1::from_vec(py, trunc);
        (obs, rewards, term, trunc, infos).into_pyobject(py)
    }
}

/// Steps per second of the Rust environment alone, the same stepping `VlnEnv.step` does
/// (the same actions, resets at each episode's end), with no Python in the loop: the
/// baseline of `python -m clash.bench`.
#[pyfunction]
#[pyo3(signature = (actions, data=None, split="val_unseen", limit=None, num_views=12, rgb_px=224, depth_px=256, lidar=true, num_envs=1))]
#[allow(clippy::too_many_arguments)]
pub fn rust_steps_per_second(
    py: Python<'_>,
    actions: Vec<i64>,
    data: Option<PathBuf>,
    split: &str,
    limit: Option<usize>,
    num_views: usize,
    rgb_px: usize,
    depth_px: usize,
    lidar: bool,
    num_envs: usize,
) -> PyResult<f64> {
    let s = settings(num_views, rgb_px, depth_px, 90.0, lidar, 500, 3.0)?;
    let actions = actions
        .into_iter()
        .map(errors::action)
        .collect::<PyResult<Vec<_>>>()?;
    let split = split.to_string();
    let source = py.detach(|| load_source(data, &split, limit, true))?;
    let n = source.episodes.len();
    let num_envs = num_envs.clamp(1, n);
    let mut envs = EnvCore::interleaved(&source, s, num_envs);
    py.detach(|| -> anyhow::Result<f64> {
        for e in envs.iter_mut() {
            e.reset(None)?;
        }
        let t0 = Instant::now();
        for &a in &actions {
            envs.par_iter_mut()
                .map(|e| -> anyhow::Result<()> {
                    let s = e.step(a).map_err(|e| match e {
                        StepError::Env(e) => e,
                        _ => anyhow::anyhow!("the environment was not running"),
                    })?;
                    if s.record.is_some() {
                        e.reset(None)?;
                    }
                    Ok(())
                })
                .collect::<anyhow::Result<()>>()?;
        }
        Ok((actions.len() * num_envs) as f64 / t0.elapsed().as_secs_f64())
    })
    .map_err(errors::clash)
}

/// Where the built-in default dataset is (generated on first use by `VlnEnv()`).
#[pyfunction]
pub fn builtin_dir() -> PathBuf {
    clash::dataset::builtin_dir()
}
