//! Building agents from typed choices (`--agent`, `--waypoints`, `--controller`, the
//! reasoner and the strategy), and finding the shipped models.

use crate::hierarchical::{HierarchicalAgent, HighLevelPolicy, OracleHighLevel};
use crate::{rsmp, ucm, Agent, AgentError, HandcraftedAgent, OracleAgent, RandomAgent};
use clash_control::ControllerKind;
use clash_ucm::Strategy;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

/// The agents `clash eval --agent` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum AgentKind {
    /// VLN-CE's RandomAgent action distribution.
    Random,
    /// VLN-CE's HandcraftedAgent.
    Handcrafted,
    /// Follows the geodesic path to the goal (privileged).
    Oracle,
    /// The hierarchical agent with a privileged high-level policy (the ghost geodesically
    /// closest to the goal).
    OracleHier,
    /// The hierarchical agent with the small planner.
    Rsmp,
    /// RSMP + the large reasoner + the uncertainty-aware collaboration mechanism.
    Clash,
}

impl AgentKind {
    /// The command-line name (also the `agent` of run files).
    pub fn as_str(self) -> &'static str {
        match self {
            AgentKind::Random => "random",
            AgentKind::Handcrafted => "handcrafted",
            AgentKind::Oracle => "oracle",
            AgentKind::OracleHier => "oracle-hier",
            AgentKind::Rsmp => "rsmp",
            AgentKind::Clash => "clash",
        }
    }
    /// Whether the agent uses the hierarchical parts (and so the part flags matter).
    pub fn is_hierarchical(self) -> bool {
        matches!(
            self,
            AgentKind::OracleHier | AgentKind::Rsmp | AgentKind::Clash
        )
    }
    /// Whether the agent runs the RSMP planner (and so a planner checkpoint matters).
    pub fn uses_planner(self) -> bool {
        matches!(self, AgentKind::Rsmp | AgentKind::Clash)
    }
}

impl std::fmt::Display for AgentKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The waypoint predictors (`--waypoints`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum WaypointKind {
    /// Training-free LiDAR K-means (paper Algorithm 2).
    Lidar,
    /// The learned heatmap predictor (CWP).
    Learned,
}

impl WaypointKind {
    pub fn as_str(self) -> &'static str {
        match self {
            WaypointKind::Lidar => "lidar",
            WaypointKind::Learned => "learned",
        }
    }
}

impl std::fmt::Display for WaypointKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How `clash` reaches its large reasoner and when it asks.
#[derive(Debug, Clone)]
pub struct RlmrSpec {
    /// `simulated` (the built-in world's privileged stand-in), or the base URL of an
    /// OpenAI-compatible server (`http://host:8000/v1`).
    pub endpoint: String,
    pub client: clash_rlmr::client::ClientConfig,
    /// Probability that the simulated reasoner picks the geodesically best candidate.
    pub p_correct: f64,
    pub confidence: f64,
    /// The simulated reasoner's margin-dependent accuracy (mean `p_correct`), if any.
    pub margin: Option<clash_rlmr::MarginModel>,
    pub strategy: Strategy,
    /// Where per-step traces go (JSONL lines are appended by the caller).
    pub trace: Option<Arc<Mutex<Vec<ucm::TraceStep>>>>,
    /// Prompt templates (the shipped ones unless `--rlmr-prompts DIR`).
    pub templates: clash_rlmr::prompt::Templates,
    /// Records every call with its prompt, image and answer (`--rlmr-record`).
    pub recorder: Option<Arc<clash_rlmr::record::CallRecorder>>,
    /// The run directory under which each decision's visual prompt is written
    /// (`--trace-pvp`; see [`ucm::UcmPolicyBuilder::trace_pvp`]).
    pub trace_pvp: Option<std::path::PathBuf>,
}

impl Default for RlmrSpec {
    fn default() -> Self {
        Self {
            endpoint: "simulated".into(),
            client: Default::default(),
            p_correct: 0.8,
            confidence: 0.8,
            margin: None,
            strategy: Strategy::Conformal { tau: 0.5 },
            trace: None,
            templates: Default::default(),
            recorder: None,
            trace_pvp: None,
        }
    }
}

impl RlmrSpec {
    /// The reasoner this spec names.
    pub fn reasoner(&self, success_distance_m: f64) -> Arc<dyn clash_rlmr::Reasoner> {
        if self.endpoint == "simulated" {
            Arc::new(clash_rlmr::SimulatedReasoner {
                p_correct: self.p_correct,
                confidence: self.confidence,
                success_distance_m,
                margin: self.margin,
            })
        } else {
            let mut c = self.client.clone();
            c.base_url = self.endpoint.clone();
            Arc::new(clash_rlmr::VlmReasoner {
                client: clash_rlmr::client::ChatClient::new(c),
                templates: self.templates.clone(),
            })
        }
    }
}

/// Which agent and which parts: `--agent`, `--waypoints`, `--controller`.
#[derive(Debug, Clone)]
pub struct AgentSpec {
    pub kind: AgentKind,
    pub waypoints: WaypointKind,
    pub controller: ControllerKind,
    /// Checkpoint folder of the learned waypoint predictor (default: [`default_cwp_checkpoint`]).
    pub waypoint_checkpoint: Option<PathBuf>,
    /// RSMP planner checkpoint (`rsmp`, `clash`); the shipped one when `None`.
    pub checkpoint: Option<PathBuf>,
    /// Checkpoint of a learned controller (`ddppo`); the shipped one when `None`.
    pub controller_checkpoint: Option<PathBuf>,
    /// The large reasoner and the collaboration strategy of `clash`.
    pub rlmr: RlmrSpec,
    /// The evaluation's success distance: the oracle high-level policy stops within it.
    pub success_distance_m: f64,
}

impl AgentSpec {
    /// `kind` with LiDAR waypoints, the map controller, the shipped models and 3 m.
    pub fn new(kind: AgentKind) -> Self {
        Self {
            kind,
            waypoints: WaypointKind::Lidar,
            controller: ControllerKind::Map,
            waypoint_checkpoint: None,
            checkpoint: None,
            controller_checkpoint: None,
            rlmr: RlmrSpec::default(),
            success_distance_m: 3.0,
        }
    }
    /// Whether any part reads RGB: the RSMP planner's view CNN does (the learned waypoint
    /// predictor reads depth only).
    pub fn needs_rgb(&self) -> bool {
        self.kind.uses_planner()
    }
    /// The planner checkpoint folder (the shipped one unless set).
    pub fn planner_dir(&self) -> PathBuf {
        self.checkpoint
            .clone()
            .unwrap_or_else(default_rsmp_checkpoint)
    }
}

/// The source tree's `models/` as it was when this crate was built: `cargo install --path
/// crates/clash` copies only the executable, so an installed `clash` finds the shipped models
/// in the checkout it was built from (`clash models install` copies them to
/// [`user_models_dir`] so that the checkout can go).
pub const SOURCE_MODELS_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models");

/// `$XDG_DATA_HOME/clash/models`, else `~/.local/share/clash/models`: where `clash models
/// install` puts the shipped models for an installed `clash`.
pub fn user_models_dir() -> Option<PathBuf> {
    std::env::var_os("XDG_DATA_HOME")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
        .map(|d| d.join("clash/models"))
}

/// Where a shipped model folder is looked for, in order: `$CLASH_MODELS_DIR/<name>` alone when
/// that variable is set; else `models/<name>` beside the executable and in each of its
/// ancestors up to four levels (a binary in `target/release/` finds the source tree's
/// `models/`), `share/clash/models/<name>` under the executable's parent (an installed
/// layout: `~/.cargo/bin/clash` → `~/.cargo/share/clash/models`), [`user_models_dir`],
/// the source tree it was built from ([`SOURCE_MODELS_DIR`]), and `./models/<name>`.
pub fn shipped_model_candidates(name: &str) -> Vec<PathBuf> {
    if let Some(d) = std::env::var_os("CLASH_MODELS_DIR") {
        return vec![PathBuf::from(d).join(name)];
    }
    let mut out = Vec::new();
    if let Some(exe_dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.canonicalize().ok())
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        for dir in exe_dir.ancestors().take(5) {
            out.push(dir.join("models").join(name));
        }
        if let Some(prefix) = exe_dir.parent() {
            out.push(prefix.join("share/clash/models").join(name));
        }
    }
    out.extend(user_models_dir().map(|d| d.join(name)));
    let source = Path::new(SOURCE_MODELS_DIR);
    out.push(
        source
            .canonicalize()
            .unwrap_or_else(|_| source.to_path_buf())
            .join(name),
    );
    out.push(PathBuf::from("models").join(name));
    out.dedup();
    out
}

/// The model folders `clash` ships (in the source tree's `models/`).
pub const SHIPPED_MODELS: [&str; 5] = [
    "cwp-tiny",
    "ddppo-tiny",
    "ddppo-tiny-no-sliding",
    "rsmp-tiny",
    "rsmp-tiny-reverie",
];

/// A shipped model folder: the first of [`shipped_model_candidates`] that exists, else the
/// first candidate (loading it then fails with [`missing_shipped_model_hint`]).
pub fn shipped_model_dir(name: &str) -> PathBuf {
    let candidates = shipped_model_candidates(name);
    candidates
        .iter()
        .find(|d| d.is_dir())
        .or(candidates.first())
        .cloned()
        .unwrap_or_else(|| PathBuf::from("models").join(name))
}

/// When `dir` does not exist and is the default folder of a shipped model, the places looked
/// in and how to point at the models; else `None`.
pub fn missing_shipped_model_hint(dir: &Path) -> Option<String> {
    if dir.is_dir() {
        return None;
    }
    let name = dir.file_name()?.to_str()?;
    let candidates = shipped_model_candidates(name);
    if !candidates.iter().any(|c| c == dir) {
        return None;
    }
    Some(format!(
        "the shipped model `{name}` was not found; looked in {}. Set CLASH_MODELS_DIR to the folder that holds `{name}/` (the source tree's models/), run `clash models install` from a clash built in the source tree, or put models/ beside the executable",
        candidates
            .iter()
            .map(|c| c.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    ))
}

/// The shipped learned waypoint predictor (`cwp-tiny`, see [`shipped_model_dir`]).
pub fn default_cwp_checkpoint() -> PathBuf {
    shipped_model_dir("cwp-tiny")
}

/// The shipped RSMP planner (`rsmp-tiny`, see [`shipped_model_dir`]).
pub fn default_rsmp_checkpoint() -> PathBuf {
    shipped_model_dir("rsmp-tiny")
}

/// The shipped point-goal policy (`ddppo-tiny`, see [`shipped_model_dir`]).
pub fn default_ddppo_checkpoint() -> PathBuf {
    shipped_model_dir("ddppo-tiny")
}

/// Models loaded once per process, by canonical folder: `Arc`s shared by every agent
/// (evaluation builds one agent per worker).
type ModelCache<T> = OnceLock<Mutex<HashMap<PathBuf, Arc<T>>>>;

/// The model of `dir` from `cache`, loading it with `load` the first time; `what` names the
/// cache in the error a poisoned lock gives.
fn load_cached<T>(
    cache: &'static ModelCache<T>,
    what: &'static str,
    dir: &Path,
    load: impl FnOnce() -> Result<T, AgentError>,
) -> Result<Arc<T>, AgentError> {
    let key = dir.canonicalize().unwrap_or_else(|_| dir.to_path_buf());
    let mut map = cache
        .get_or_init(|| Mutex::new(HashMap::new()))
        .lock()
        .map_err(|_| AgentError::poisoned(what))?;
    if let Some(m) = map.get(&key) {
        return Ok(m.clone());
    }
    let m = Arc::new(load()?);
    map.insert(key, m.clone());
    Ok(m)
}

/// Point-goal policies loaded once per process and shared by every controller.
pub fn load_ddppo(dir: &Path) -> Result<Arc<clash_ddppo::DdppoPolicy>, AgentError> {
    static CACHE: ModelCache<clash_ddppo::DdppoPolicy> = OnceLock::new();
    load_cached(&CACHE, "the point-goal policy cache", dir, || {
        clash_ddppo::DdppoPolicy::load(dir).map_err(|e| AgentError::Load {
            what: "point-goal policy (DD-PPO) checkpoint".into(),
            path: dir.to_path_buf(),
            hint: missing_shipped_model_hint(dir).unwrap_or_else(|| {
                "train one with `clash train ddppo`, or pass --controller-checkpoint".into()
            }),
            source: Box::new(e),
        })
    })
}

/// A controller of `kind`: the rule-based ones built, the learned one loaded from
/// `checkpoint` (the shipped `ddppo-tiny` when `None`).
pub fn make_controller(
    kind: ControllerKind,
    checkpoint: Option<&Path>,
) -> Result<Box<dyn clash_control::Controller>, AgentError> {
    if let Some(c) = kind.build() {
        return Ok(c);
    }
    let dir = checkpoint
        .map(Path::to_path_buf)
        .unwrap_or_else(default_ddppo_checkpoint);
    Ok(Box::new(clash_ddppo::DdppoController::new(load_ddppo(
        &dir,
    )?)))
}

/// Planners loaded once per process and shared by every agent (evaluation builds one agent
/// per worker).
pub fn load_planner(dir: &Path) -> Result<Arc<clash_rsmp::Planner>, AgentError> {
    static CACHE: ModelCache<clash_rsmp::Planner> = OnceLock::new();
    load_cached(&CACHE, "the planner cache", dir, || {
        clash_rsmp::Planner::load(dir).map_err(|e| AgentError::Load {
            what: "RSMP checkpoint".into(),
            path: dir.to_path_buf(),
            hint: missing_shipped_model_hint(dir).unwrap_or_else(|| {
                "train one with `clash train rsmp`, or pass --checkpoint".into()
            }),
            source: Box::new(e),
        })
    })
}

/// Make a waypoint predictor.
pub fn make_predictor(
    kind: WaypointKind,
    checkpoint: Option<&Path>,
) -> Result<Box<dyn clash_waypoints::WaypointPredictor>, AgentError> {
    match kind {
        WaypointKind::Lidar => Ok(Box::new(
            clash_waypoints::lidar::LidarWaypointPredictor::new(Default::default())
                .map_err(|e| AgentError::component("LiDAR waypoint predictor", e))?,
        )),
        WaypointKind::Learned => {
            let dir = checkpoint
                .map(Path::to_path_buf)
                .unwrap_or_else(default_cwp_checkpoint);
            let p =
                clash_cwp::LearnedWaypointPredictor::load(&dir).map_err(|e| AgentError::Load {
                    what: "learned waypoint predictor".into(),
                    path: dir.clone(),
                    hint: missing_shipped_model_hint(&dir).unwrap_or_else(|| {
                        "train one with `clash train waypoints`, or pass --waypoint-checkpoint"
                            .into()
                    }),
                    source: Box::new(e),
                })?;
            Ok(Box::new(p))
        }
    }
}

/// `rsmp` for the shipped planner, `rsmp:<folder name>` for another.
fn policy_label(dir: &Path) -> String {
    let shipped = default_rsmp_checkpoint();
    let same = dir
        .canonicalize()
        .ok()
        .zip(shipped.canonicalize().ok())
        .is_some_and(|(a, b)| a == b);
    if same {
        "rsmp".into()
    } else {
        format!(
            "rsmp:{}",
            dir.file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        )
    }
}

/// The RSMP policy (greedy) of `spec.checkpoint` or the shipped planner, and its folder.
fn greedy_rsmp(spec: &AgentSpec) -> Result<(rsmp::RsmpPolicy, PathBuf), AgentError> {
    let dir = spec.planner_dir();
    let planner = load_planner(&dir)?;
    Ok((rsmp::RsmpPolicy::new(planner, rsmp::RsmpMode::Greedy), dir))
}

/// A hierarchical agent with `spec`'s waypoints and controller around `policy`, labelled
/// `name[waypoints,controller]`.
fn hierarchical_agent(
    spec: &AgentSpec,
    name: String,
    policy: Box<dyn HighLevelPolicy>,
) -> Result<Box<dyn Agent>, AgentError> {
    let label = format!("{name}[{},{}]", spec.waypoints, spec.controller);
    Ok(Box::new(HierarchicalAgent::new(
        label,
        make_predictor(spec.waypoints, spec.waypoint_checkpoint.as_deref())?,
        policy,
        make_controller(spec.controller, spec.controller_checkpoint.as_deref())?,
    )))
}

/// The high-level policy of a planner agent (`rsmp`, `clash`) and its name in tables.
fn planner_policy(spec: &AgentSpec) -> Result<(Box<dyn HighLevelPolicy>, String), AgentError> {
    match spec.kind {
        AgentKind::Rsmp => {
            let (policy, dir) = greedy_rsmp(spec)?;
            Ok((Box::new(policy), policy_label(&dir)))
        }
        AgentKind::Clash => {
            let (rsmp, _) = greedy_rsmp(spec)?;
            let reasoner = spec.rlmr.reasoner(spec.success_distance_m);
            let name = format!(
                "clash[{} + {}]",
                spec.rlmr.strategy.label(),
                reasoner.name()
            );
            let policy = ucm::UcmPolicy::builder(rsmp, reasoner)
                .strategy(spec.rlmr.strategy.clone())
                .trace(spec.rlmr.trace.clone())
                .recorder(spec.rlmr.recorder.clone())
                .trace_pvp(spec.rlmr.trace_pvp.clone())
                .success_distance_m(spec.success_distance_m)
                .build()?;
            Ok((Box::new(policy), name))
        }
        other => Err(AgentError::input(
            "agent",
            format!(
                "`{}` is not a planner agent (rsmp or clash)",
                other.as_str()
            ),
        )),
    }
}

/// The hierarchical agent of `spec` (`rsmp` or `clash`) around a controller the caller built
/// (a robot bridge's `move_base` client), for environments that walk by point goals.
pub fn make_planner_agent(
    spec: &AgentSpec,
    controller: Box<dyn clash_control::Controller>,
) -> Result<HierarchicalAgent, AgentError> {
    let (policy, name) = planner_policy(spec)?;
    Ok(HierarchicalAgent::new(
        format!("{name}[{},{}]", spec.waypoints, controller.name()),
        make_predictor(spec.waypoints, spec.waypoint_checkpoint.as_deref())?,
        policy,
        controller,
    ))
}

/// Make the agent `spec` describes (models are loaded once per process).
pub fn make_agent(spec: &AgentSpec) -> Result<Box<dyn Agent>, AgentError> {
    Ok(match spec.kind {
        AgentKind::Random => Box::new(RandomAgent::default()),
        AgentKind::Handcrafted => Box::new(HandcraftedAgent),
        AgentKind::Oracle => Box::new(OracleAgent::default()),
        AgentKind::OracleHier => hierarchical_agent(
            spec,
            "oracle-hier".into(),
            Box::new(OracleHighLevel {
                success_distance_m: spec.success_distance_m,
            }),
        )?,
        AgentKind::Rsmp | AgentKind::Clash => {
            let (policy, name) = planner_policy(spec)?;
            hierarchical_agent(spec, name, policy)?
        }
    })
}
