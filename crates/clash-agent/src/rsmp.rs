//! RSMP as the hierarchical agent's high-level policy, with the teacher used for imitation
//! learning (DAgger) and for calibration records.
//!
//! Teacher (ETPNav's expert, [`ss_trainer_CLASH.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/ss_trainer_CLASH.py)): stop when the agent is within
//! `teacher_stop_m` (1.5 m, its own setting, well inside the 3 m success distance) of the
//! goal (geodesic), else the ghost geodesically closest to the goal; when no ghost has a
//! finite distance the step has no label and is left out (ETPNav's −100). It reads the
//! environment's geodesic oracle, so DAgger and calibration need a simulator; greedy RSMP
//! does not.

use crate::hierarchical::{Decision, DecisionInput, HighLevelPolicy, MapFeatures};
use crate::AgentError;
use clash_core::{need_oracle, Episode, GeodesicOracle, Observation, Slot};
use clash_rsmp::sample::{build_sample, heading_weights, mean_views, mix_views, PlanSlot};
use clash_rsmp::{DecisionSample, InstructionMemory, Planner, TextStates};
use clash_waypoints::Waypoint;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};

/// The teacher's stop radius (ETPNav/CLASH: `curr_dis_to_goal < 1.5`).
pub const TEACHER_STOP_M: f64 = 1.5;

/// How the policy acts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RsmpMode {
    /// argmax of RSMP's probabilities (evaluation).
    Greedy,
    /// Follow the teacher with probability `teacher_prob`, else an action *sampled* from
    /// RSMP's distribution with the episode's seeded generator (CLASH's DAgger with
    /// `sample_ratio`). `teacher_prob = 1` is teacher forcing and skips the network.
    Dagger { teacher_prob: f64 },
    /// Record RSMP's probabilities with the teacher's action as the label at each state.
    /// `teacher_forced: false` acts as the agent does at test time (argmax), so the states are
    /// exchangeable with evaluation; `true` follows the teacher (the old, optimistic records).
    /// `mc_samples` dropout passes per state also vote (the records' `mc_votes`, for the
    /// MC-dropout trigger's operating points); 0 runs none.
    Calibrate {
        teacher_forced: bool,
        mc_samples: usize,
    },
}

/// Teacher and rollout behaviours that issue 11's fixes replaced, kept only to measure what
/// each fix did (`clash train rsmp --revert`, docs/rsmp.md "What each fix did"); all off
/// unless asked for.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RevertedTeacher {
    /// Label STOP where no ghost has a finite distance to the goal (the old `unwrap_or(0)`,
    /// fix 6) instead of leaving the step out.
    pub stop_without_label: bool,
    /// DAgger's non-teacher steps take RSMP's argmax instead of a sample (fix 8).
    pub argmax_rollouts: bool,
}

/// One decision step of a calibration run (JSONL row).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationRecord {
    pub episode_id: u64,
    pub step: usize,
    /// STOP, then the ghosts.
    pub candidates: Vec<Slot>,
    pub probs: Vec<f64>,
    /// Index into `candidates` of the teacher's action.
    pub true_index: usize,
    /// Per candidate, the geodesic distance to the goal (m) the teacher ranked it by: the
    /// agent's own for `stop`, the ghost's for a ghost; `null` where unreachable. It shows how
    /// much worse a pick that is not the teacher's is (the label is the single nearest
    /// ghost, or stop within the teacher's radius). Empty in records written before it.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub goal_distances_m: Vec<Option<f64>>,
    /// Per candidate, how many of the MC-dropout passes chose it (empty when none ran).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub mc_votes: Vec<usize>,
}

/// What a run collects for training or calibration.
#[derive(Default)]
pub struct Collected {
    pub samples: Vec<DecisionSample>,
    pub records: Vec<CalibrationRecord>,
}

/// One step scored by RSMP.
pub struct Scored {
    pub sample: DecisionSample,
    /// Over all slots of `sample.slot_ids` (visited nodes 0).
    pub probs: Vec<f32>,
    /// Slot indices of stop and the ghosts.
    pub selectable: Vec<usize>,
    /// What each of `selectable` is, in the same order.
    pub choices: Vec<Slot>,
}

pub struct RsmpPolicy {
    pub planner: Arc<Planner>,
    pub mode: RsmpMode,
    /// The teacher stops within this geodesic distance of the goal.
    pub teacher_stop_m: f64,
    /// Where samples (with teacher labels) and calibration records go, if anywhere.
    pub sink: Option<Arc<Mutex<Collected>>>,
    pub keep_samples: bool,
    /// Old teacher behaviours, for measuring the fixes (off by default).
    pub reverted: RevertedTeacher,
    text: Option<Arc<TextStates>>,
    /// The network's instruction branch for `text`, computed at the episode's first step.
    memory: Option<InstructionMemory>,
    views: Vec<f32>,
    episode_id: u64,
    rng: ChaCha8Rng,
    label: String,
    /// EnvDrop's probability (0: off) and this episode's channel mask (scaled by 1/(1 − p)).
    env_drop: f32,
    env_mask: Vec<f32>,
}

impl RsmpPolicy {
    /// The slot to act on: under DAgger one draw decides between the teacher and the
    /// network (its argmax, or a sample from it); teacher-forced calibration follows the
    /// label; otherwise the network's argmax.
    fn choose_slot(
        &mut self,
        teacher: Option<u32>,
        need_net: bool,
        probs: &[f32],
        selectable: &[usize],
    ) -> usize {
        match (self.mode, teacher) {
            (RsmpMode::Dagger { teacher_prob }, _) => {
                // One draw decides who acts, whatever the label, so the generator's sequence
                // (and the rollout) depends on the seed alone.
                let follow = self.rng.gen::<f64>() < teacher_prob;
                match teacher {
                    Some(t) if follow => t as usize,
                    _ if need_net && self.reverted.argmax_rollouts => argmax(probs),
                    _ if need_net => sample_slot(probs, selectable, &mut self.rng),
                    // Teacher forcing without a label: nothing to follow, stop.
                    _ => 0,
                }
            }
            (
                RsmpMode::Calibrate {
                    teacher_forced: true,
                    ..
                },
                Some(t),
            ) => t as usize,
            _ => argmax(probs),
        }
    }

    /// Into the sink, for a state the teacher labelled `t`: the calibration record (with
    /// the MC-dropout votes UCM's trigger would count here) and, when kept, the labelled
    /// training sample.
    fn record(
        &mut self,
        input: &DecisionInput,
        scored: &mut Scored,
        t: u32,
        slot_m: &[Option<f64>],
    ) -> Result<(), AgentError> {
        let Scored {
            sample,
            probs,
            selectable,
            choices,
        } = scored;
        let Some(sink) = self.sink.clone() else {
            return Ok(());
        };
        let mut mc_votes = Vec::new();
        if let RsmpMode::Calibrate { mc_samples, .. } = self.mode {
            if mc_samples > 0 {
                mc_votes = self.mc_votes(input, selectable.len(), mc_samples)?;
            }
        }
        let mut s = sink
            .lock()
            .map_err(|_| AgentError::poisoned("the rsmp sample sink"))?;
        if matches!(self.mode, RsmpMode::Calibrate { .. }) {
            let true_index = selectable
                .iter()
                .position(|&i| i == t as usize)
                .unwrap_or(0);
            s.records.push(CalibrationRecord {
                episode_id: self.episode_id,
                step: input.step,
                candidates: choices.to_vec(),
                probs: selectable.iter().map(|&i| probs[i] as f64).collect(),
                true_index,
                goal_distances_m: selectable
                    .iter()
                    .map(|&i| slot_m.get(i).copied().flatten())
                    .collect(),
                mc_votes,
            });
        }
        if self.keep_samples {
            sample.label = Some(t);
            s.samples.push(sample.clone());
        }
        Ok(())
    }
}

impl RsmpPolicy {
    /// A policy in `mode` whose teacher (if it has one) stops at [`TEACHER_STOP_M`].
    pub fn new(planner: Arc<Planner>, mode: RsmpMode) -> Self {
        let label = planner
            .dir
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "rsmp".into());
        Self {
            planner,
            mode,
            teacher_stop_m: TEACHER_STOP_M,
            sink: None,
            keep_samples: false,
            reverted: RevertedTeacher::default(),
            text: None,
            memory: None,
            views: Vec::new(),
            episode_id: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
            label,
            env_drop: 0.0,
            env_mask: Vec::new(),
        }
    }

    /// With EnvDrop (Tan et al. 2019, used by CLASH's trainer): each episode draws one
    /// dropout mask over the view feature's channels, from a generator seeded by the episode
    /// id, and every view of every panorama of the episode (so the map's copies too) is
    /// multiplied by it, as if the episode ran in a house whose features lack those
    /// channels. `p` in [0, 1); 0 is off. For training rollouts only.
    pub fn with_env_drop(mut self, p: f32) -> Result<Self, AgentError> {
        if !(0.0..1.0).contains(&p) {
            return Err(AgentError::input(
                "rsmp",
                format!("EnvDrop probability {p} must lie in [0, 1)"),
            ));
        }
        self.env_drop = p;
        Ok(self)
    }

    /// RSMP's sample and slot probabilities for this step (zeros when `run_net` is false);
    /// `dropout` keeps dropout on (MC-dropout uncertainty).
    /// How many of `samples` dropout passes chose each of the `k` selectable candidates (the
    /// votes of UCM's MC-dropout trigger).
    pub fn mc_votes(
        &mut self,
        input: &DecisionInput,
        k: usize,
        samples: usize,
    ) -> Result<Vec<usize>, AgentError> {
        let mut votes = vec![0usize; k];
        for _ in 0..samples {
            let Scored {
                probs, selectable, ..
            } = self.score(input, true, true)?;
            let q: Vec<f32> = selectable.iter().map(|&i| probs[i]).collect();
            if let Some(v) = votes.get_mut(argmax(&q)) {
                *v += 1;
            }
        }
        Ok(votes)
    }

    pub fn score(
        &mut self,
        input: &DecisionInput,
        run_net: bool,
        dropout: bool,
    ) -> Result<Scored, AgentError> {
        let text = match &self.text {
            Some(t) => t.clone(),
            None => {
                let t = self
                    .planner
                    .encode_text(&input.episode.instruction.instruction_text)
                    .map_err(|e| AgentError::component("rsmp instruction", e))?;
                self.text = Some(t.clone());
                t
            }
        };
        let cfg = &self.planner.config.rsmp;
        let sample = build_sample(
            text,
            self.views.clone(),
            (cfg.views, cfg.view_dim),
            input.map,
            input.current,
            &input.pose,
            input.waypoints,
        )
        .map_err(|e| AgentError::component("rsmp", e))?;
        let probs = if run_net {
            let memory = match self.memory.take() {
                Some(m) => m,
                None => self
                    .planner
                    .instruction_memory(&sample.text, false)
                    .map_err(|e| AgentError::component("rsmp instruction", e))?,
            };
            let p = self
                .planner
                .probabilities_in(&sample, &memory, dropout)
                .map_err(|e| AgentError::component("rsmp forward", e))?;
            self.memory = Some(memory);
            p
        } else {
            vec![0.0; sample.slot_ids.len()]
        };
        // Selectable slots: stop and ghosts (visited nodes are masked to probability 0).
        let (selectable, choices) = sample
            .slot_ids
            .iter()
            .enumerate()
            .filter_map(|(i, s)| match s {
                PlanSlot::Stop => Some((i, Slot::Stop)),
                PlanSlot::Ghost(g) if input.map.ghosts.contains_key(g) => {
                    Some((i, Slot::Ghost(g.clone())))
                }
                _ => None,
            })
            .unzip();
        Ok(Scored {
            sample,
            probs,
            selectable,
            choices,
        })
    }

    /// The teacher stops within `m` of the goal.
    pub fn with_teacher_stop(mut self, m: f64) -> Self {
        self.teacher_stop_m = m;
        self
    }

    /// With the old teacher behaviours in `reverted` (for measuring the fixes).
    pub fn with_reverted(mut self, reverted: RevertedTeacher) -> Self {
        self.reverted = reverted;
        self
    }

    /// The teacher's slot (`None`: no ghost has a finite distance to the goal and the agent
    /// is not within the stop radius, so the step cannot be labelled) and the agent's
    /// geodesic distance to the goal.
    pub fn teacher(
        &self,
        env: &mut dyn GeodesicOracle,
        input: &DecisionInput,
        sample: &DecisionSample,
    ) -> Result<(Option<u32>, f64), AgentError> {
        let view = self.teacher_view(env, input, sample, false)?;
        Ok((view.label, view.here_m))
    }

    /// The teacher's label and, with `all_distances`, the geodesic distance to the goal of
    /// every slot (what the calibration records keep); without it the search stops at the
    /// stop radius, as the label needs no more.
    fn teacher_view(
        &self,
        env: &mut dyn GeodesicOracle,
        input: &DecisionInput,
        sample: &DecisionSample,
        all_distances: bool,
    ) -> Result<TeacherView, AgentError> {
        let goal = input
            .episode
            .goal_position()
            .ok_or_else(|| AgentError::NeedsGoal {
                agent: "rsmp teacher".into(),
                episode_id: input.episode.episode_id,
            })?;
        let here = env.geodesic_distance(input.pose.position, goal)?;
        let mut slot_m = vec![None; sample.slot_ids.len()];
        if let Some(s) = slot_m.first_mut() {
            *s = here.is_finite().then_some(here);
        }
        if here < self.teacher_stop_m && !all_distances {
            return Ok(TeacherView {
                label: Some(0),
                here_m: here,
                slot_m,
            });
        }
        let mut best: Option<(u32, f64)> = None;
        for (slot, id) in sample.slot_ids.iter().enumerate().skip(1) {
            let Some(g) = id.ghost().and_then(|id| input.map.ghosts.get(id)) else {
                continue;
            };
            let d = env.geodesic_distance(g.position, goal)?;
            if d.is_finite() {
                slot_m[slot] = Some(d);
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((slot as u32, d));
                }
            }
        }
        let label = if here < self.teacher_stop_m {
            Some(0)
        } else {
            best.map(|b| b.0)
        };
        Ok(TeacherView {
            label,
            here_m: here,
            slot_m,
        })
    }
}

/// What the teacher sees at a decision step.
struct TeacherView {
    /// Its slot (`None`: unlabelled, see [`RsmpPolicy::teacher`]).
    label: Option<u32>,
    /// The agent's geodesic distance to the goal.
    here_m: f64,
    /// Per slot of the sample, the geodesic distance to the goal: the agent's for stop, the
    /// ghost's for a ghost; `None` where it is unreachable or was not computed.
    slot_m: Vec<Option<f64>>,
}

/// An index drawn from `p` restricted to `allowed` (the selectable slots), by inverse CDF on
/// one uniform draw of `rng`; the argmax when the mass is not positive.
pub(crate) fn sample_slot(p: &[f32], allowed: &[usize], rng: &mut ChaCha8Rng) -> usize {
    let mass: f64 = allowed.iter().map(|&i| p[i].max(0.0) as f64).sum();
    if mass.is_nan() || mass <= 0.0 || mass.is_infinite() {
        return argmax(p);
    }
    let mut u = rng.gen::<f64>() * mass;
    for &i in allowed {
        u -= p[i].max(0.0) as f64;
        if u <= 0.0 {
            return i;
        }
    }
    allowed.last().copied().unwrap_or(0)
}

pub(crate) fn argmax(p: &[f32]) -> usize {
    p.iter()
        .enumerate()
        .fold(
            (0, f32::NEG_INFINITY),
            |m, (i, &v)| if v > m.1 { (i, v) } else { m },
        )
        .0
}

impl HighLevelPolicy for RsmpPolicy {
    fn name(&self) -> String {
        format!("rsmp[{}]", self.label)
    }

    fn reset(&mut self, episode: &Episode) {
        self.episode_id = episode.episode_id;
        self.rng = ChaCha8Rng::seed_from_u64(episode.episode_id ^ 0x5253_4d50);
        self.env_mask = if self.env_drop > 0.0 {
            let mut r = ChaCha8Rng::seed_from_u64(episode.episode_id ^ 0x454e_5644);
            let keep = 1.0 / (1.0 - self.env_drop);
            (0..self.planner.config.rsmp.view_dim)
                .map(|_| {
                    if r.gen::<f32>() < self.env_drop {
                        0.0
                    } else {
                        keep
                    }
                })
                .collect()
        } else {
            Vec::new()
        };
        self.text = None;
        self.memory = None;
        // Encoding errors surface at the first decision (reset cannot fail).
        if let Ok(t) = self
            .planner
            .encode_text(&episode.instruction.instruction_text)
        {
            self.text = Some(t);
        }
    }

    fn needs_panorama(&self) -> bool {
        true
    }

    fn map_features(
        &mut self,
        observation: &Observation,
        waypoints: &[Waypoint],
    ) -> Result<MapFeatures, AgentError> {
        let pano = &observation.panorama;
        if pano.views.is_empty() {
            return Err(AgentError::input("rsmp", "it needs the RGB-D panorama"));
        }
        let cfg = &self.planner.config.rsmp;
        self.views = self
            .planner
            .view_features(pano)
            .map_err(|e| AgentError::component("rsmp view features", e))?;
        if !self.env_mask.is_empty() {
            for (x, m) in self.views.iter_mut().zip(self.env_mask.iter().cycle()) {
                *x *= m;
            }
        }
        if self.views.len() != cfg.views * cfg.view_dim {
            return Err(AgentError::input(
                "rsmp",
                format!(
                    "panorama gave {} view features, the model reads {} views",
                    self.views.len() / cfg.view_dim.max(1),
                    cfg.views
                ),
            ));
        }
        Ok(MapFeatures {
            node: mean_views(&self.views, cfg.views, cfg.view_dim),
            candidates: waypoints
                .iter()
                .map(|w| {
                    mix_views(
                        &self.views,
                        &heading_weights(w.heading_rad, cfg.views),
                        cfg.view_dim,
                    )
                })
                .collect(),
        })
    }

    fn decide(
        &mut self,
        input: &DecisionInput,
        oracle: Option<&mut dyn GeodesicOracle>,
    ) -> Result<Decision, AgentError> {
        let need_net =
            !matches!(self.mode, RsmpMode::Dagger { teacher_prob } if teacher_prob >= 1.0);
        let mut scored = self.score(input, need_net, false)?;
        let mut slot_m = Vec::new();
        let (teacher, here_m) = match self.mode {
            RsmpMode::Greedy => (None, None),
            _ => {
                let env = need_oracle(oracle, "the RSMP teacher (DAgger and calibration)")?;
                let calibrating = matches!(self.mode, RsmpMode::Calibrate { .. });
                let view = self.teacher_view(env, input, &scored.sample, calibrating)?;
                let t = match view.label {
                    None if self.reverted.stop_without_label => Some(0),
                    t => t,
                };
                slot_m = view.slot_m;
                (t, Some(view.here_m))
            }
        };
        let slot = self.choose_slot(teacher, need_net, &scored.probs, &scored.selectable);
        if let Some(t) = teacher {
            self.record(input, &mut scored, t, &slot_m)?;
        }
        let Scored {
            sample,
            probs,
            selectable,
            choices,
        } = scored;
        // Visited nodes are masked and the teacher labels only STOP or a ghost.
        let choice = selectable
            .iter()
            .position(|&i| i == slot)
            .map(|k| choices[k].clone())
            .ok_or_else(|| {
                AgentError::input(
                    "rsmp",
                    format!(
                        "slot {slot} ({}) was chosen but is neither STOP nor a ghost",
                        sample.slot_ids.get(slot).map_or("?", PlanSlot::as_str)
                    ),
                )
            })?;
        Ok(Decision {
            choice,
            // ETPNav keeps the stop probability as the node's stop score; pure behaviour
            // cloning has no network output and ranks nodes by the teacher's distance.
            stop_score: match (need_net, here_m) {
                (false, Some(h)) => -h,
                _ => probs.first().copied().unwrap_or(0.0) as f64,
            },
            probs: selectable
                .iter()
                .zip(choices)
                .map(|(&i, c)| (c, probs[i] as f64))
                .collect(),
        })
    }
}
