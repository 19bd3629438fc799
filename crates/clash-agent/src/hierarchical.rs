//! The hierarchical agent of ETPNav and CLASH: at each decision step, waypoints → topological
//! map update → a high-level policy picks a ghost node or STOP → a controller walks there
//! (back over visited nodes to the ghost's front, then to the ghost). The episode ends when
//! the policy says STOP, when no ghost is left, or at the `max_decisions`-th step; at the last
//! two the policy still scores the current node ([`HighLevelPolicy::final_stop_score`]) and
//! the agent stops without moving (ETPNav forces STOP at `max_traj_len` and scores the node
//! first). The agent then walks to the visited node with the highest stop score and calls
//! STOP. After a move the map links the new node to the ghost's front that was walked through
//! ([`TopoMap::walked_through`]).
//!
//! Policies see what a robot has (the observation, the map, the pose); privileged policies
//! (the oracle, RSMP's teacher, a simulated reasoner) also get the environment's
//! [`GeodesicOracle`] when it has one, and fail with
//! [`clash_core::CoreError::NeedsOracle`] otherwise.

use crate::{act, AgentError};
use clash_control::Controller;
use clash_core::{
    need_oracle, Action, Environment, Episode, GeodesicOracle, GhostId, Observation, Pose, Slot,
};
use clash_map::{Candidate, MapConfig, TopoMap};
use clash_waypoints::{Waypoint, WaypointPredictor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// What a policy sees at a decision step.
pub struct DecisionInput<'a> {
    pub episode: &'a Episode,
    pub map: &'a TopoMap,
    /// Id of the visited node the agent stands at.
    pub current: &'a str,
    pub pose: Pose,
    pub observation: &'a Observation,
    /// This step's waypoints, in the order of `map.last_assignment`.
    pub waypoints: &'a [Waypoint],
    pub step: usize,
}

/// What a policy stores in the map for the current observation: the visited node's feature
/// and one feature per waypoint (ghosts average the features of the candidates merged in).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MapFeatures {
    pub node: Vec<f32>,
    pub candidates: Vec<Vec<f32>>,
}

/// A policy's answer: the choice, the stop score stored on the current node, and the
/// distribution over the slots (STOP and ghosts) it chose from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub choice: Slot,
    pub stop_score: f64,
    pub probs: Vec<(Slot, f64)>,
}

/// Chooses among {stop} ∪ ghosts: the oracle, RSMP and UCM implement it.
pub trait HighLevelPolicy: Send {
    fn name(&self) -> String;
    fn reset(&mut self, _episode: &Episode) {}
    fn needs_panorama(&self) -> bool {
        false
    }
    /// Counters of the episode so far (for the run's summary), e.g. large-model calls.
    fn stats(&self) -> clash_core::Counters {
        clash_core::Counters::default()
    }
    /// Features to store in the map before it is updated with this observation.
    fn map_features(
        &mut self,
        _observation: &Observation,
        _waypoints: &[Waypoint],
    ) -> Result<MapFeatures, AgentError> {
        Ok(MapFeatures::default())
    }
    /// Choose at this decision step. `oracle` is the environment's privileged geodesics,
    /// when it has them; a policy that acts from its inputs alone ignores it.
    fn decide(
        &mut self,
        input: &DecisionInput,
        oracle: Option<&mut dyn GeodesicOracle>,
    ) -> Result<Decision, AgentError>;
    /// The current node's stop score at a step where the agent stops whatever the policy
    /// says (the last decision step, or no ghost left). Default: [`Self::decide`]'s; a policy
    /// that would spend something on the choice (a large-model call) overrides it.
    fn final_stop_score(
        &mut self,
        input: &DecisionInput,
        oracle: Option<&mut dyn GeodesicOracle>,
    ) -> Result<f64, AgentError> {
        Ok(self.decide(input, oracle)?.stop_score)
    }
}

/// Picks the ghost geodesically closest to the goal; stops when within the success distance.
/// Privileged (reads the goal): it measures the low level alone.
#[derive(Debug, Clone)]
pub struct OracleHighLevel {
    pub success_distance_m: f64,
}

impl Default for OracleHighLevel {
    fn default() -> Self {
        Self {
            success_distance_m: 3.0,
        }
    }
}

impl HighLevelPolicy for OracleHighLevel {
    fn name(&self) -> String {
        "oracle".into()
    }
    fn decide(
        &mut self,
        input: &DecisionInput,
        oracle: Option<&mut dyn GeodesicOracle>,
    ) -> Result<Decision, AgentError> {
        let env = need_oracle(oracle, "the oracle high-level policy (oracle-hier)")?;
        let goal = input
            .episode
            .goal_position()
            .ok_or_else(|| AgentError::NeedsGoal {
                agent: "oracle-hier".into(),
                episode_id: input.episode.episode_id,
            })?;
        let here = env.geodesic_distance(input.pose.position, goal)?;
        let mut probs = vec![(
            Slot::Stop,
            if here <= self.success_distance_m {
                1.0
            } else {
                0.0
            },
        )];
        let mut best: Option<(&GhostId, f64)> = None;
        for g in input.map.ghosts.values() {
            let d = env.geodesic_distance(g.position, goal)?;
            probs.push((Slot::Ghost(g.id.clone()), 0.0));
            if d.is_finite() && best.is_none_or(|(_, bd)| d < bd) {
                best = Some((&g.id, d));
            }
        }
        let choice = match best {
            Some((id, _)) if here > self.success_distance_m => Slot::Ghost(id.clone()),
            _ => Slot::Stop,
        };
        if choice != Slot::Stop {
            for p in &mut probs {
                if p.0 == choice {
                    p.1 = 1.0;
                }
            }
        }
        // Closer to the goal = better place to stop.
        Ok(Decision {
            choice,
            stop_score: -here,
            probs,
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HierarchicalConfig {
    /// Decision steps per episode (ETPNav: max_traj_len 15).
    pub max_decisions: usize,
    pub map: MapConfig,
}

impl Default for HierarchicalConfig {
    fn default() -> Self {
        Self {
            max_decisions: 15,
            map: MapConfig::default(),
        }
    }
}

/// Counters of one episode, for logs and tables.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HierarchicalStats {
    pub decisions: usize,
    /// Steps where the agent stopped because it had to (last step, no ghost left).
    pub forced_stops: usize,
    pub waypoints_predicted: usize,
    pub controller_calls: usize,
    pub controller_failures: usize,
}

/// Sees every decision as it is made (a robot bridge publishes the map and the candidates
/// for the operator and records the decisions; nothing it does changes the episode).
pub trait DecisionObserver: Send {
    fn decided(&mut self, input: &DecisionInput, decision: &Decision);
}

/// The hierarchical agent.
pub struct HierarchicalAgent {
    pub label: String,
    pub predictor: Box<dyn WaypointPredictor>,
    pub policy: Box<dyn HighLevelPolicy>,
    pub controller: Box<dyn Controller>,
    pub config: HierarchicalConfig,
    pub last_map: Option<TopoMap>,
    pub stats: HierarchicalStats,
    pub observer: Option<Box<dyn DecisionObserver>>,
}

impl HierarchicalAgent {
    pub fn new(
        label: impl Into<String>,
        predictor: Box<dyn WaypointPredictor>,
        policy: Box<dyn HighLevelPolicy>,
        controller: Box<dyn Controller>,
    ) -> Self {
        Self {
            label: label.into(),
            predictor,
            policy,
            controller,
            config: HierarchicalConfig::default(),
            last_map: None,
            stats: HierarchicalStats::default(),
            observer: None,
        }
    }

    /// The same agent with `observer` told of every decision.
    pub fn with_observer(mut self, observer: Box<dyn DecisionObserver>) -> Self {
        self.observer = Some(observer);
        self
    }

    /// Walk along visited nodes `path` (the first is where we are). `Ok(false)` if the episode ended.
    fn walk(
        &mut self,
        env: &mut dyn Environment,
        map: &TopoMap,
        path: &[String],
        rng: &mut ChaCha8Rng,
    ) -> Result<bool, AgentError> {
        for id in path.iter().skip(1) {
            let Some(node) = map.nodes.get(id) else {
                continue;
            };
            if !self.go(env, node.position, rng)? {
                return Ok(false);
            }
        }
        Ok(true)
    }

    fn go(
        &mut self,
        env: &mut dyn Environment,
        target: clash_core::Vec3,
        rng: &mut ChaCha8Rng,
    ) -> Result<bool, AgentError> {
        let out = self.controller.go_to(env, target, rng)?;
        self.stats.controller_calls += 1;
        if !out.reached {
            self.stats.controller_failures += 1;
        }
        Ok(!out.episode_over)
    }
}

impl crate::Agent for HierarchicalAgent {
    fn name(&self) -> String {
        self.label.clone()
    }

    fn stats(&self) -> clash_core::Counters {
        use clash_core::Counter;
        let mut s = self.policy.stats();
        s.set(Counter::Decisions, self.stats.decisions as f64);
        s.set(Counter::ForcedStops, self.stats.forced_stops as f64);
        s.set(
            Counter::ControllerFailures,
            self.stats.controller_failures as f64,
        );
        s
    }

    fn run_episode(
        &mut self,
        env: &mut dyn Environment,
        episode: &Episode,
        seed: u64,
    ) -> Result<(), AgentError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut map = TopoMap::new(self.config.map);
        self.controller.reset();
        self.policy.reset(episode);
        self.stats = HierarchicalStats::default();
        let want_pano = self.predictor.needs_panorama() || self.policy.needs_panorama();
        let want_lidar = self.predictor.needs_lidar();
        for step in 0..self.config.max_decisions {
            let obs = env.observe_parts(want_pano, want_lidar)?;
            let waypoints = self.predictor.predict(&obs).map_err(|e| {
                AgentError::component(format!("waypoint predictor {}", self.predictor.name()), e)
            })?;
            self.stats.waypoints_predicted += waypoints.len();
            let mut features = self.policy.map_features(&obs, &waypoints)?;
            let cands: Vec<Candidate> = waypoints
                .iter()
                .enumerate()
                .map(|(i, w)| Candidate {
                    position: w.position,
                    feature: features
                        .candidates
                        .get_mut(i)
                        .map(std::mem::take)
                        .unwrap_or_default(),
                })
                .collect();
            let cur = map.update(obs.pose.position, step, features.node, &cands);
            let input = DecisionInput {
                episode,
                map: &map,
                current: &cur,
                pose: obs.pose,
                observation: &obs,
                waypoints: &waypoints,
                step,
            };
            if map.ghosts.is_empty() || step + 1 == self.config.max_decisions {
                let score = self.policy.final_stop_score(&input, env.oracle())?;
                self.stats.forced_stops += 1;
                map.set_stop_score(&cur, score);
                break;
            }
            let decision = self.policy.decide(&input, env.oracle())?;
            self.stats.decisions += 1;
            if let Some(o) = self.observer.as_mut() {
                o.decided(&input, &decision);
            }
            map.set_stop_score(&cur, decision.stop_score);
            let ghost = match decision.choice {
                Slot::Stop => break,
                Slot::Ghost(g) => g,
            };
            let Some((front, _)) = map.ghost_front(&cur, &ghost) else {
                // A ghost with no reachable front cannot be walked to: drop it.
                map.consume_ghost(&ghost);
                continue;
            };
            let path = map.path(&cur, &front).unwrap_or_default();
            map.walked_through(&front);
            if !self.walk(env, &map, &path, &mut rng)? {
                self.last_map = Some(map);
                return Ok(());
            }
            let Some(g) = map.consume_ghost(&ghost) else {
                continue;
            };
            if !self.go(env, g.position, &mut rng)? {
                self.last_map = Some(map);
                return Ok(());
            }
        }
        // Go to the best place to stop, then stop.
        let here = env.pose().position;
        let from = map
            .localize(here)
            .map(str::to_string)
            .or_else(|| map.current.clone());
        if let (Some(from), Some(best)) = (from, map.best_stop_node().map(|n| n.id.clone())) {
            if from != best {
                let path = map.path(&from, &best).unwrap_or_default();
                if !self.walk(env, &map, &path, &mut rng)? {
                    self.last_map = Some(map);
                    return Ok(());
                }
            }
        }
        act(env, Action::Stop)?;
        self.last_map = Some(map);
        Ok(())
    }
}
