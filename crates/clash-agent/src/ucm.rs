//! CLASH's high-level policy: RSMP proposes, the uncertainty-aware collaboration mechanism
//! decides when to ask RLMR and how to fuse its answer (paper Algorithm 1), with the other
//! collaboration strategies of the paper's comparison table. The set-selection rules and the
//! fusion are the pure functions of `clash-ucm`; this is the glue that asks and records.

use crate::hierarchical::{Decision, DecisionInput, HighLevelPolicy, MapFeatures};
use crate::rsmp::{RsmpMode, RsmpPolicy, Scored};
use crate::AgentError;
use clash_core::{
    need_oracle, Counter, Counters, Episode, GeodesicOracle, GhostId, Observation, Slot,
};
use clash_rlmr::prompt::{CandidateInfo, HistoryStep, PromptInput};
use clash_rlmr::pvp::{draw_pvp, stitch, Marker, PvpConfig};
use clash_rlmr::record::{CallContext, CallKind, CallRecorder};
use clash_rlmr::{Fallback, Query, Reasoner, Reply};
use clash_ucm::ConformalChoice;
use clash_waypoints::Waypoint;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

pub use clash_ucm::Strategy;

/// Counters of one episode (also summed over a run).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct UcmStats {
    pub decisions: usize,
    pub rlmr_calls: usize,
    pub empty_sets: usize,
    /// Usable answers (over all requests: `rlmr_answers + Σ fallbacks = rlmr_requests`), and
    /// decision steps where the final choice differs from RSMP's argmax.
    pub rlmr_answers: usize,
    pub rlmr_overrides: usize,
    /// Requests sent (the arbiter strategy sends a second one when the two disagree).
    pub rlmr_requests: usize,
    /// Answers cut at the client's bound (`max_tokens × MAX_BYTES_PER_TOKEN`).
    pub rlmr_truncated: usize,
    /// Fallbacks to RSMP's choice by reason (`timeout`, `http_5xx`, `out_of_set`, …).
    pub fallbacks: BTreeMap<String, usize>,
}

/// One decision step of the trace (JSONL).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceStep {
    pub episode_id: u64,
    pub step: usize,
    pub candidates: Vec<Slot>,
    pub rsmp_probs: Vec<f64>,
    pub set: Vec<Slot>,
    pub asked: bool,
    pub prompt_hash: Option<String>,
    pub rlmr_decision: Option<Slot>,
    pub rlmr_confidence: Option<f64>,
    pub rlmr_text: Option<String>,
    /// `--strategy arbiter`: the second call's choice between RSMP's and RLMR's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub arbiter_decision: Option<Slot>,
    pub fallback: Option<String>,
    pub alpha: f64,
    pub fused_probs: Vec<f64>,
    pub choice: Slot,
    /// The agent's pose at the decision, (x, z, heading in radians); `None` in traces
    /// written before it was recorded (`clash report` draws it).
    #[serde(default)]
    pub pose: Option<[f64; 3]>,
    /// World (x, z) of each candidate (a ghost, or the current node for STOP), in the order
    /// of `candidates`; empty in older traces.
    #[serde(default)]
    pub candidate_positions: Vec<Option<[f64; 2]>>,
    /// The topological map at the decision (`clash report` draws it); `None` in older traces.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<MapSnapshot>,
    /// The decision's panoramic visual prompt, a PNG relative to the run directory
    /// (`pvp/EPISODE/STEP.png`), written with `clash eval --trace-pvp`: when the large model
    /// was asked, the image it was sent (the set's visible candidates marked); otherwise the
    /// same drawing with every visible candidate marked. `None` when not recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pvp: Option<String>,
}

/// The folder of a run where `--trace-pvp` writes the decisions' visual prompts.
pub const TRACE_PVP_DIR: &str = "pvp";

/// A topological map as `clash report` draws it: positions in world (x, z) and the edges.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapSnapshot {
    /// Visited nodes.
    pub nodes: Vec<(String, [f64; 2])>,
    pub ghosts: Vec<(GhostId, [f64; 2])>,
    /// Edges between visited nodes (each once).
    pub edges: Vec<(String, String)>,
    /// Each ghost to the visited nodes it was seen from.
    pub ghost_edges: Vec<(GhostId, String)>,
}

impl MapSnapshot {
    pub fn of(map: &clash_map::TopoMap) -> Self {
        let xz = |p: clash_core::Vec3| [p.x, p.z];
        Self {
            nodes: map
                .nodes
                .iter()
                .map(|(id, n)| (id.clone(), xz(n.position)))
                .collect(),
            ghosts: map
                .ghosts
                .iter()
                .map(|(id, g)| (id.clone(), xz(g.position)))
                .collect(),
            edges: map
                .edges
                .iter()
                .flat_map(|(a, to)| {
                    to.keys()
                        .filter(move |b| a < *b)
                        .map(move |b| (a.clone(), b.clone()))
                })
                .collect(),
            ghost_edges: map
                .ghosts
                .iter()
                .flat_map(|(id, g)| g.fronts.iter().map(move |f| (id.clone(), f.clone())))
                .collect(),
        }
    }
}

/// CLASH's high-level policy; build it with [`UcmPolicy::builder`].
pub struct UcmPolicy {
    rsmp: RsmpPolicy,
    reasoner: Arc<dyn Reasoner>,
    strategy: Strategy,
    pvp: PvpConfig,
    hfov_deg: f64,
    stats: UcmStats,
    trace: Option<Arc<Mutex<Vec<TraceStep>>>>,
    /// Every call to the large model with its prompt, image and answer (`--rlmr-record`).
    recorder: Option<Arc<CallRecorder>>,
    /// The run directory under which each decision's visual prompt is written
    /// (`--trace-pvp`).
    trace_pvp: Option<PathBuf>,
    /// The evaluation's success distance (labels `stop` as right in recorded calls).
    success_distance_m: f64,
    history: Vec<HistoryStep>,
    episode_id: u64,
}

/// Builds a [`UcmPolicy`]: conformal with τ = 0.5, the default panoramic prompt, a 90° view
/// field, no trace, no recorder and a 3 m success distance unless set; [`Self::build`]
/// checks them.
#[must_use = "a builder does nothing until build()"]
pub struct UcmPolicyBuilder {
    policy: UcmPolicy,
}

impl UcmPolicyBuilder {
    pub fn strategy(mut self, strategy: Strategy) -> Self {
        self.policy.strategy = strategy;
        self
    }
    /// Where each decision step's [`TraceStep`] goes.
    pub fn trace(mut self, trace: Option<Arc<Mutex<Vec<TraceStep>>>>) -> Self {
        self.policy.trace = trace;
        self
    }
    /// Records every call with its prompt, image and answer.
    pub fn recorder(mut self, recorder: Option<Arc<CallRecorder>>) -> Self {
        self.policy.recorder = recorder;
        self
    }
    /// Write each decision's panoramic visual prompt to `RUN/pvp/EPISODE/STEP.png` and name it
    /// in the trace step (`None`: not written). Costs a stitch, a drawing and a PNG encoding
    /// per decision.
    pub fn trace_pvp(mut self, run_dir: Option<PathBuf>) -> Self {
        self.policy.trace_pvp = run_dir;
        self
    }
    pub fn success_distance_m(mut self, d: f64) -> Self {
        self.policy.success_distance_m = d;
        self
    }
    pub fn pvp(mut self, pvp: PvpConfig) -> Self {
        self.policy.pvp = pvp;
        self
    }
    /// Horizontal field of view of each panorama view (for stitching the visual prompt).
    pub fn hfov_deg(mut self, hfov_deg: f64) -> Self {
        self.policy.hfov_deg = hfov_deg;
        self
    }
    /// The policy, or an error naming the setting that means nothing (a strategy parameter
    /// outside its range, a success distance or view field that is not positive).
    pub fn build(self) -> Result<UcmPolicy, AgentError> {
        let p = &self.policy;
        p.strategy
            .check()
            .map_err(|e| AgentError::input("ucm strategy", e))?;
        if !(p.success_distance_m.is_finite() && p.success_distance_m > 0.0) {
            return Err(AgentError::input(
                "ucm",
                format!(
                    "the success distance must be positive, got {} m",
                    p.success_distance_m
                ),
            ));
        }
        if !(p.hfov_deg > 0.0 && p.hfov_deg <= 360.0) {
            return Err(AgentError::input(
                "ucm",
                format!("the view field must lie in (0°, 360°], got {}°", p.hfov_deg),
            ));
        }
        Ok(self.policy)
    }
}

impl UcmPolicy {
    /// A builder around a greedy RSMP policy and a reasoner.
    pub fn builder(rsmp: RsmpPolicy, reasoner: Arc<dyn Reasoner>) -> UcmPolicyBuilder {
        UcmPolicyBuilder {
            policy: Self {
                rsmp,
                reasoner,
                strategy: Strategy::Conformal { tau: 0.5 },
                pvp: PvpConfig::default(),
                hfov_deg: 90.0,
                stats: UcmStats::default(),
                trace: None,
                recorder: None,
                trace_pvp: None,
                success_distance_m: 3.0,
                history: Vec::new(),
                episode_id: 0,
            },
        }
    }

    /// The members of the set to ask about (indices into the selectable list), or `None` to
    /// act on RSMP alone.
    fn choose_set(
        &mut self,
        input: &DecisionInput,
        p: &[f64],
    ) -> Result<Option<Vec<usize>>, AgentError> {
        let k = p.len();
        let all: Vec<usize> = (0..k).collect();
        Ok(match &self.strategy {
            Strategy::RsmpOnly => None,
            Strategy::RlmrDirect | Strategy::Arbiter => Some(all),
            Strategy::Entropy { threshold, mass } => clash_ucm::entropy_set(p, *threshold, *mass),
            Strategy::McDropout {
                samples,
                agreement,
                tie_top_p,
            } => {
                let votes = self.rsmp.mc_votes(input, k, (*samples).max(1))?;
                clash_ucm::mc_dropout_set_tied(p, &votes, *agreement, *tie_top_p)
            }
            Strategy::RandomAsk { rate } => {
                clash_ucm::random_ask(*rate, self.episode_id, self.stats.decisions as u64)
                    .then_some(all)
            }
            Strategy::Conformal { tau } => match clash_ucm::conformal_set(p, *tau) {
                ConformalChoice::AskAllEmpty => {
                    self.stats.empty_sets += 1;
                    Some(all)
                }
                ConformalChoice::Act => None,
                ConformalChoice::Ask(set) => Some(set),
            },
        })
    }
}

impl HighLevelPolicy for UcmPolicy {
    fn name(&self) -> String {
        format!(
            "clash[{} + {}]",
            self.strategy.label(),
            self.reasoner.name()
        )
    }

    fn reset(&mut self, episode: &Episode) {
        self.rsmp.reset(episode);
        self.history.clear();
        self.episode_id = episode.episode_id;
        self.stats = UcmStats::default();
        if let Some(run) = &self.trace_pvp {
            // Images a killed run left for this episode: it runs again from the start. Ones
            // that cannot be removed are overwritten by name as the episode reruns, so this
            // is said, not fatal (`reset` returns nothing to fail with).
            let dir = run.join(TRACE_PVP_DIR).join(episode.episode_id.to_string());
            match std::fs::remove_dir_all(&dir) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    tracing::warn!(
                        "removing {} (a killed run's visual prompts): {e}",
                        dir.display()
                    );
                }
                _ => {}
            }
        }
    }

    fn needs_panorama(&self) -> bool {
        true
    }

    fn stats(&self) -> Counters {
        let s = &self.stats;
        let mut m = Counters::default();
        m.set(Counter::RlmrCalls, s.rlmr_calls as f64);
        m.set(Counter::RlmrRequests, s.rlmr_requests as f64);
        m.set(Counter::RlmrAnswers, s.rlmr_answers as f64);
        m.set(Counter::RlmrTruncated, s.rlmr_truncated as f64);
        m.set(Counter::RlmrOverrides, s.rlmr_overrides as f64);
        m.set(Counter::EmptySets, s.empty_sets as f64);
        let total: usize = s.fallbacks.values().sum();
        m.set(Counter::Fallbacks, total as f64);
        for (k, v) in &s.fallbacks {
            m.set_fallback(k, *v as f64);
        }
        m
    }

    fn map_features(
        &mut self,
        observation: &Observation,
        waypoints: &[Waypoint],
    ) -> Result<MapFeatures, AgentError> {
        self.rsmp.map_features(observation, waypoints)
    }

    /// The agent stops here whatever is chosen: RSMP's stop probability scores the node, and
    /// the large model is not asked (no call is spent on a forced action).
    fn final_stop_score(
        &mut self,
        input: &DecisionInput,
        _oracle: Option<&mut dyn GeodesicOracle>,
    ) -> Result<f64, AgentError> {
        let Scored { probs, .. } = self.rsmp.score(input, true, false)?;
        Ok(probs.first().copied().unwrap_or(0.0) as f64)
    }

    fn decide(
        &mut self,
        input: &DecisionInput,
        mut oracle: Option<&mut dyn GeodesicOracle>,
    ) -> Result<Decision, AgentError> {
        debug_assert_eq!(self.rsmp.mode, RsmpMode::Greedy);
        let Scored {
            probs,
            selectable,
            choices: ids,
            ..
        } = self.rsmp.score(input, true, false)?;
        let p: Vec<f64> = selectable.iter().map(|&i| probs[i] as f64).collect();
        self.stats.decisions += 1;
        let rsmp_best = clash_ucm::argmax(&p);
        let set = self.choose_set(input, &p)?;
        let mut trace = self.trace_step(input, &ids, &p, set.as_deref(), rsmp_best);
        let (chosen, sent_png) = match set.as_ref() {
            Some(set) => {
                let scores = Scores {
                    ids: &ids,
                    p: &p,
                    rsmp_best,
                };
                self.consult(reborrow(&mut oracle), input, set, scores, &mut trace)?
            }
            None => (rsmp_best, None),
        };
        trace.choice = ids[chosen].clone();
        if trace.alpha >= 1.0 {
            // RLMR's (or the arbiter's) choice replaced RSMP's distribution outright.
            trace.fused_probs = (0..ids.len())
                .map(|i| if i == chosen { 1.0 } else { 0.0 })
                .collect();
        }
        // The stop score the map keeps per node (ETPNav walks to the node with the highest
        // one when the episode ends) is the final distribution's, so a stop the large model
        // asked for is honoured there.
        let final_p = trace.fused_probs.clone();
        if let Some(run) = &self.trace_pvp {
            trace.pvp = Some(self.write_trace_pvp(run, input, &ids, sent_png)?);
        }
        if let Some(t) = &self.trace {
            t.lock()
                .map_err(|_| AgentError::poisoned("the UCM trace sink"))?
                .push(trace);
        }
        let choice = ids[chosen].clone();
        self.remember(input, &choice);
        Ok(Decision {
            choice,
            stop_score: final_p[0],
            probs: ids.into_iter().zip(final_p).collect(),
        })
    }
}

/// One question to the large model: the slots it may answer with, RSMP's view of the
/// decision (the prompt's suggestion) and which call of the step it is.
#[derive(Clone, Copy)]
struct Question<'a> {
    set: &'a [Slot],
    scores: Scores<'a>,
    kind: CallKind,
}

/// RSMP's view of a decision: the selectable slots, their probabilities, its argmax.
#[derive(Clone, Copy)]
struct Scores<'a> {
    ids: &'a [Slot],
    p: &'a [f64],
    rsmp_best: usize,
}

impl UcmPolicy {
    /// The decision's trace record before the large model is consulted: RSMP's choice, its
    /// set (its own choice alone when none is asked), the pose, the candidates and the map.
    fn trace_step(
        &self,
        input: &DecisionInput,
        ids: &[Slot],
        p: &[f64],
        set: Option<&[usize]>,
        rsmp_best: usize,
    ) -> TraceStep {
        TraceStep {
            episode_id: self.episode_id,
            step: input.step,
            candidates: ids.to_vec(),
            rsmp_probs: p.to_vec(),
            set: set
                .map(|s| s.iter().map(|&i| ids[i].clone()).collect())
                .unwrap_or_else(|| vec![ids[rsmp_best].clone()]),
            asked: set.is_some(),
            prompt_hash: None,
            rlmr_decision: None,
            rlmr_confidence: None,
            rlmr_text: None,
            arbiter_decision: None,
            fallback: None,
            alpha: 0.0,
            fused_probs: p.to_vec(),
            choice: ids[rsmp_best].clone(),
            pose: Some([
                input.pose.position.x,
                input.pose.position.z,
                input.pose.heading_rad,
            ]),
            candidate_positions: ids
                .iter()
                .map(|slot| {
                    let p = match slot {
                        Slot::Stop => input.map.nodes.get(input.current).map(|n| n.position),
                        Slot::Ghost(g) => input.map.ghosts.get(g).map(|g| g.position),
                    };
                    p.map(|p| [p.x, p.z])
                })
                .collect(),
            map: Some(MapSnapshot::of(input.map)),
            pvp: None,
        }
    }

    /// Ask the large model about `set` and combine its answer with RSMP's as the strategy
    /// says (replace, arbitrate, or fuse with α); the chosen slot and the image sent. A
    /// failed call falls back to RSMP's choice and is counted.
    fn consult(
        &mut self,
        mut oracle: Option<&mut dyn GeodesicOracle>,
        input: &DecisionInput,
        set: &[usize],
        s: Scores,
        trace: &mut TraceStep,
    ) -> Result<(usize, Option<Vec<u8>>), AgentError> {
        let Scores { ids, p, rsmp_best } = s;
        self.stats.rlmr_calls += 1;
        let set_ids: Vec<Slot> = set.iter().map(|&i| ids[i].clone()).collect();
        let question = Question {
            set: &set_ids,
            scores: s,
            kind: CallKind::Decide,
        };
        let (reply, png) = self.ask(reborrow(&mut oracle), input, question)?;
        trace.prompt_hash = Some(reply.prompt_hash.clone());
        trace.rlmr_text = reply.text.clone();
        let ans = match reply.outcome {
            Ok(ans) => ans,
            Err(f) => {
                self.fallback(input, trace, &f);
                return Ok((rsmp_best, png));
            }
        };
        self.stats.rlmr_answers += 1;
        let k = ids
            .iter()
            .position(|x| *x == ans.decision)
            .unwrap_or(rsmp_best);
        trace.rlmr_decision = Some(ans.decision.clone());
        trace.rlmr_confidence = Some(ans.confidence);
        let chosen = match self.strategy {
            Strategy::RlmrDirect => {
                trace.alpha = 1.0;
                k
            }
            Strategy::Arbiter if k != rsmp_best => self.arbitrate(oracle, input, s, k, trace)?,
            Strategy::Arbiter => rsmp_best,
            _ => {
                let a = clash_ucm::alpha(set.len());
                let fused = clash_ucm::fuse(p, k, ans.confidence, a);
                let chosen = clash_ucm::argmax(&fused);
                trace.alpha = a;
                trace.fused_probs = fused;
                chosen
            }
        };
        if chosen != rsmp_best {
            self.stats.rlmr_overrides += 1;
        }
        Ok((chosen, png))
    }

    /// RSMP and RLMR disagree (RLMR chose `k`): a second call decides between the two
    /// choices (the paper's "additional VLM decides"); RSMP's stands if it fails.
    fn arbitrate(
        &mut self,
        oracle: Option<&mut dyn GeodesicOracle>,
        input: &DecisionInput,
        s: Scores,
        k: usize,
        trace: &mut TraceStep,
    ) -> Result<usize, AgentError> {
        let Scores { ids, rsmp_best, .. } = s;
        let pair_ids = [ids[rsmp_best.min(k)].clone(), ids[rsmp_best.max(k)].clone()];
        let question = Question {
            set: &pair_ids,
            scores: s,
            kind: CallKind::Arbiter,
        };
        let (r2, _) = self.ask(oracle, input, question)?;
        match r2.outcome {
            Ok(a2) => {
                self.stats.rlmr_answers += 1;
                let chosen = ids
                    .iter()
                    .position(|x| *x == a2.decision)
                    .unwrap_or(rsmp_best);
                trace.arbiter_decision = Some(a2.decision);
                trace.alpha = 1.0;
                Ok(chosen)
            }
            Err(f) => {
                self.fallback(input, trace, &f);
                Ok(rsmp_best)
            }
        }
    }

    /// The chosen ghost's direction and distance from here, for the prompt's history.
    fn remember(&mut self, input: &DecisionInput, choice: &Slot) {
        if let Some(g) = choice.ghost().and_then(|g| input.map.ghosts.get(g)) {
            let d = g.position - input.pose.position;
            self.history.push(HistoryStep {
                step: input.step,
                chosen: g.id.clone(),
                heading_rad: clash_core::wrap_angle_rad(
                    clash_core::geometry::heading_from_direction(d) - input.pose.heading_rad,
                ),
                distance_m: (d.x * d.x + d.z * d.z).sqrt(),
            });
        }
    }
}

impl UcmPolicy {
    fn fallback(&mut self, input: &DecisionInput, trace: &mut TraceStep, f: &Fallback) {
        tracing::info!(
            "episode {} step {}: RLMR fallback to RSMP ({f})",
            self.episode_id,
            input.step
        );
        *self
            .stats
            .fallbacks
            .entry(f.kind().to_string())
            .or_default() += 1;
        trace.fallback = Some(f.to_string());
    }

    /// Ask the reasoner `q`, recording the call when a recorder is set.
    fn ask(
        &mut self,
        oracle: Option<&mut dyn GeodesicOracle>,
        input: &DecisionInput,
        q: Question,
    ) -> Result<(Reply, Option<Vec<u8>>), AgentError> {
        self.stats.rlmr_requests += 1;
        let (query, png, distances) = self.query(oracle, input, q)?;
        let Question { set, kind, .. } = q;
        let reply = self.reasoner.reason(&query);
        if reply.truncated {
            self.stats.rlmr_truncated += 1;
        }
        if let Some(rec) = &self.recorder {
            let oracle = distances
                .map(|d| set[clash_rlmr::oracle_best(set, &d, self.success_distance_m)].clone());
            rec.record(
                CallContext {
                    episode_id: self.episode_id,
                    step: input.step,
                    kind,
                    reasoner: self.reasoner.name(),
                    privileged: self.reasoner.privileged(),
                    candidates: set.to_vec(),
                    oracle_best: oracle,
                },
                &query.prompt,
                png.as_deref(),
                &reply,
            )
            .map_err(|e| AgentError::component("RLMR call recorder", e))?;
        }
        Ok((reply, png))
    }

    /// The query, the prompt image (also when the reasoner reads none but a recorder is
    /// set) and the set's geodesic distances to the goal (for privileged reasoners and for
    /// labelling recorded calls; never shown to a non-privileged reasoner).
    #[allow(clippy::type_complexity)]
    fn query(
        &self,
        oracle: Option<&mut dyn GeodesicOracle>,
        input: &DecisionInput,
        q: Question,
    ) -> Result<(Query, Option<Vec<u8>>, Option<Vec<f64>>), AgentError> {
        let Question {
            set: set_ids,
            scores: Scores { ids, p, rsmp_best },
            kind,
        } = q;
        let pose = input.pose;
        let visible = visible_ghosts(input);
        let mut candidates = Vec::new();
        for id in set_ids.iter().filter_map(Slot::ghost) {
            let Some(g) = input.map.ghosts.get(id) else {
                continue;
            };
            let d = g.position - pose.position;
            let heading = clash_core::wrap_angle_rad(
                clash_core::geometry::heading_from_direction(d) - pose.heading_rad,
            );
            let dist = (d.x * d.x + d.z * d.z).sqrt();
            let path = input
                .map
                .ghost_front(input.current, id)
                .map(|(_, t)| t)
                .unwrap_or(dist);
            let vis = visible.contains(id.as_str());
            candidates.push(CandidateInfo {
                id: id.clone(),
                heading_rad: heading,
                distance_m: dist,
                path_m: path,
                visible: vis,
            });
        }
        let markers = self.visible_markers(input, set_ids);
        // `--trace-pvp` keeps the image of the decision's question, not the arbiter's.
        let for_trace = self.trace_pvp.is_some() && kind == CallKind::Decide;
        let png = if self.reasoner.wants_image() || self.recorder.is_some() || for_trace {
            Some(self.pvp_png(input, &markers)?)
        } else {
            None
        };
        // Recorded calls are labelled when the environment can tell the right answer; a
        // privileged reasoner cannot answer without it.
        let wants_labels =
            self.recorder.is_some() && input.episode.goal_position().is_some() && oracle.is_some();
        let oracle = if self.reasoner.privileged() || wants_labels {
            let env = need_oracle(oracle, &format!("the reasoner {}", self.reasoner.name()))?;
            let goal = input
                .episode
                .goal_position()
                .ok_or_else(|| AgentError::NeedsGoal {
                    agent: self.reasoner.name(),
                    episode_id: input.episode.episode_id,
                })?;
            let mut d = Vec::new();
            for slot in set_ids {
                let pos = slot
                    .ghost()
                    .and_then(|g| input.map.ghosts.get(g))
                    .map_or(pose.position, |g| g.position);
                d.push(env.geodesic_distance(pos, goal)?);
            }
            Some(d)
        } else {
            None
        };
        let query = Query {
            prompt: PromptInput {
                instruction: input.episode.instruction.instruction_text.clone(),
                history: self.history.clone(),
                candidates,
                stop_allowed: set_ids.contains(&Slot::Stop),
                suggestion: ids[rsmp_best].clone(),
                suggestion_prob: p[rsmp_best],
                style: input.episode.style(),
            },
            png: png.clone().filter(|_| self.reasoner.wants_image()),
            candidates: set_ids.to_vec(),
            oracle_distances_m: oracle.clone().filter(|_| self.reasoner.privileged()),
            seed: ((self.episode_id << 8) ^ input.step as u64)
                ^ match kind {
                    CallKind::Decide => 0,
                    CallKind::Arbiter => 1 << 63,
                },
        };
        Ok((query, png, oracle))
    }
}

impl UcmPolicy {
    /// The panoramic visual prompt of this decision with `markers` drawn, as PNG.
    fn pvp_png(&self, input: &DecisionInput, markers: &[Marker]) -> Result<Vec<u8>, AgentError> {
        let pano = stitch(
            &input.observation.panorama,
            self.hfov_deg,
            self.pvp.width_px,
        )
        .map_err(|e| AgentError::component("panoramic visual prompt", e))?;
        let img = draw_pvp(&pano, markers, &self.pvp);
        clash_rlmr::pvp::encode_png(&img)
            .map_err(|e| AgentError::component("panoramic visual prompt", e))
    }

    /// Every candidate ghost the current panorama sees, as a marker (the drawing of a
    /// decision where the large model was not asked).
    fn visible_markers(&self, input: &DecisionInput, ids: &[Slot]) -> Vec<Marker> {
        let pose = input.pose;
        let visible = visible_ghosts(input);
        ids.iter()
            .filter_map(Slot::ghost)
            .filter(|id| visible.contains(id.as_str()))
            .filter_map(|id| {
                let g = input.map.ghosts.get(id)?;
                let d = g.position - pose.position;
                Some(Marker {
                    id: id.to_string(),
                    heading_rad: clash_core::wrap_angle_rad(
                        clash_core::geometry::heading_from_direction(d) - pose.heading_rad,
                    ),
                    distance_m: (d.x * d.x + d.z * d.z).sqrt(),
                })
            })
            .collect()
    }

    /// `--trace-pvp`: write this decision's visual prompt (the one made for the large model
    /// if it was asked) and return its path relative to the run directory. Written to a
    /// temporary name first, so a killed run leaves no truncated PNG under the final name.
    fn write_trace_pvp(
        &self,
        run: &std::path::Path,
        input: &DecisionInput,
        ids: &[Slot],
        sent: Option<Vec<u8>>,
    ) -> Result<String, AgentError> {
        let png = match sent {
            Some(p) => p,
            None => self.pvp_png(input, &self.visible_markers(input, ids))?,
        };
        let rel = format!("{TRACE_PVP_DIR}/{}/{:04}.png", self.episode_id, input.step);
        let path = run.join(&rel);
        let tmp = path.with_extension("png.tmp");
        let io = |e: std::io::Error| {
            AgentError::component(
                "--trace-pvp",
                std::io::Error::new(e.kind(), format!("{}: {e}", path.display())),
            )
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        std::fs::write(&tmp, &png).map_err(io)?;
        std::fs::rename(&tmp, &path).map_err(io)?;
        Ok(rel)
    }
}

/// The ghosts the current panorama's waypoints were assigned to (what the image shows).
fn visible_ghosts<'a>(input: &DecisionInput<'a>) -> std::collections::BTreeSet<&'a str> {
    input
        .map
        .last_assignment
        .iter()
        .filter_map(|a| match a {
            clash_map::Assigned::Ghost(g) => Some(g.as_str()),
            clash_map::Assigned::Node(_) => None,
        })
        .collect()
}

/// A shorter-lived copy of an optional oracle, to pass it to more than one call.
fn reborrow<'a>(
    oracle: &'a mut Option<&mut dyn GeodesicOracle>,
) -> Option<&'a mut dyn GeodesicOracle> {
    match oracle {
        Some(o) => Some(&mut **o),
        None => None,
    }
}
