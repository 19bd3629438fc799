//! An episode's counters (decision steps, large-model calls, fallbacks, a robot's faults),
//! summed over a run in its summary.
//!
//! In run files they are one JSON object of named numbers (`agent_stats` in
//! predictions.json, `agent_totals` in summary.json), sorted by name. In code they are named
//! by [`Counter`], or by a family ([`Counters::set_fallback`], [`Counters::set_robot`]) whose
//! members another crate defines: so no caller spells a counter's name.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// A counter every hierarchical agent (and UCM) keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Counter {
    /// High-level decisions taken.
    Decisions,
    /// Decisions where the agent stopped because it had to (last step, no ghost left).
    ForcedStops,
    /// Subgoals the point-goal controller failed to reach.
    ControllerFailures,
    /// Decisions where UCM asked the large model.
    RlmrCalls,
    /// Requests sent to it (the arbiter strategy sends a second one when the two disagree).
    RlmrRequests,
    /// Usable answers (`rlmr_answers + fallbacks = rlmr_requests`).
    RlmrAnswers,
    /// Answers cut at the client's bound.
    RlmrTruncated,
    /// Decisions where the final choice differs from RSMP's argmax.
    RlmrOverrides,
    /// Decisions whose prediction set was empty.
    EmptySets,
    /// Requests that fell back to RSMP's choice (all reasons; each reason under
    /// [`Counters::set_fallback`]).
    Fallbacks,
    /// Point goals the ROS robot simulator (`clash robot-sim`) received for the episode.
    SimGoals,
}

impl Counter {
    /// The name in run files.
    pub fn name(self) -> &'static str {
        match self {
            Counter::Decisions => "decisions",
            Counter::ForcedStops => "forced_stops",
            Counter::ControllerFailures => "controller_failures",
            Counter::RlmrCalls => "rlmr_calls",
            Counter::RlmrRequests => "rlmr_requests",
            Counter::RlmrAnswers => "rlmr_answers",
            Counter::RlmrTruncated => "rlmr_truncated",
            Counter::RlmrOverrides => "rlmr_overrides",
            Counter::EmptySets => "empty_sets",
            Counter::Fallbacks => "fallbacks",
            Counter::SimGoals => "sim_goals",
        }
    }
}

const FALLBACK: &str = "fallback_";
const ROBOT: &str = "robot_";

/// An episode's (or a run's) counters.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Counters(BTreeMap<String, f64>);

impl Counters {
    /// The counter's value; 0 when it was never set (an agent without it).
    pub fn get(&self, c: Counter) -> f64 {
        self.0.get(c.name()).copied().unwrap_or(0.0)
    }
    /// Whether the agent keeps this counter (UCM's large-model counters, for one).
    pub fn has(&self, c: Counter) -> bool {
        self.0.contains_key(c.name())
    }
    pub fn set(&mut self, c: Counter, value: f64) {
        self.0.insert(c.name().to_string(), value);
    }
    /// One kind of UCM fallback, by its kind (`clash_agent::ucm::Fallback::kind`).
    pub fn set_fallback(&mut self, kind: &str, value: f64) {
        self.0.insert(format!("{FALLBACK}{kind}"), value);
    }
    /// The fallbacks by kind.
    pub fn fallbacks(&self) -> impl Iterator<Item = (&str, f64)> {
        self.family(FALLBACK)
    }
    /// One of a robot's counters, by its field name (`clash_ros::robot::RobotCounters`).
    pub fn set_robot(&mut self, field: &str, value: f64) {
        self.0.insert(format!("{ROBOT}{field}"), value);
    }
    /// A robot's counters by field name.
    pub fn robot(&self) -> impl Iterator<Item = (&str, f64)> {
        self.family(ROBOT)
    }
    fn family(&self, prefix: &'static str) -> impl Iterator<Item = (&str, f64)> {
        self.0
            .iter()
            .filter_map(move |(k, v)| Some((k.strip_prefix(prefix)?, *v)))
    }
    /// Every counter of `other` replaces this one's of the same name.
    pub fn extend(&mut self, other: Counters) {
        self.0.extend(other.0);
    }
    /// Adds every counter of `other` to this one's (a run's totals).
    pub fn add(&mut self, other: &Counters) {
        for (k, v) in &other.0 {
            *self.0.entry(k.clone()).or_default() += v;
        }
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_files_keep_their_names_and_families_read_back() {
        let mut a = Counters::default();
        a.set(Counter::Decisions, 3.0);
        a.set(Counter::Fallbacks, 1.0);
        a.set_fallback("timeout", 1.0);
        a.set_robot("goals_sent", 2.0);
        let json = serde_json::to_string(&a).expect("json");
        assert_eq!(
            json,
            r#"{"decisions":3.0,"fallback_timeout":1.0,"fallbacks":1.0,"robot_goals_sent":2.0}"#
        );
        let back: Counters = serde_json::from_str(&json).expect("read");
        assert_eq!(back.fallbacks().collect::<Vec<_>>(), [("timeout", 1.0)]);
        assert_eq!(back.robot().collect::<Vec<_>>(), [("goals_sent", 2.0)]);
        let mut total = back.clone();
        total.add(&back);
        assert_eq!(total.get(Counter::Decisions), 6.0);
        assert_eq!(total.get(Counter::RlmrCalls), 0.0);
        assert!(!total.has(Counter::RlmrCalls));
    }
}
