//! How the hierarchical loop ends (ETPNav): at the last decision step, and when no ghost is
//! left, the policy still scores the current node and the agent stops without moving; the
//! final stop goes to the best-scored node.

use clash_agent::hierarchical::{Decision, DecisionInput, HierarchicalAgent, HighLevelPolicy};
use clash_agent::{Agent, AgentError, WaypointKind};
use clash_core::{Environment, GeodesicOracle, Slot};
use common::setup;
use std::sync::{Arc, Mutex};

mod common;

#[derive(Default)]
struct Calls {
    decide: Vec<usize>,
    final_score: Vec<(usize, String)>,
}

/// Walks to the first ghost; the stop score is the step, so later nodes score higher.
struct FirstGhost(Arc<Mutex<Calls>>);

impl HighLevelPolicy for FirstGhost {
    fn name(&self) -> String {
        "first-ghost".into()
    }
    fn decide(
        &mut self,
        input: &DecisionInput,
        _oracle: Option<&mut dyn GeodesicOracle>,
    ) -> Result<Decision, AgentError> {
        self.0.lock().expect("calls").decide.push(input.step);
        let choice = match input.map.ghosts.keys().next() {
            Some(g) => Slot::Ghost(g.clone()),
            None => Slot::Stop,
        };
        Ok(Decision {
            choice,
            stop_score: input.step as f64,
            probs: Vec::new(),
        })
    }
    fn final_stop_score(
        &mut self,
        input: &DecisionInput,
        _oracle: Option<&mut dyn GeodesicOracle>,
    ) -> Result<f64, AgentError> {
        self.0
            .lock()
            .expect("calls")
            .final_score
            .push((input.step, input.current.to_string()));
        Ok(100.0)
    }
}

#[test]
fn the_last_step_scores_the_current_node_and_stops_there() {
    let (mut env, ep) = setup(5);
    let calls = Arc::new(Mutex::new(Calls::default()));
    let mut agent = HierarchicalAgent::new(
        "ending",
        clash_agent::make_predictor(WaypointKind::Lidar, None).expect("predictor"),
        Box::new(FirstGhost(calls.clone())),
        Box::new(clash_control::map::MapController::default()),
    );
    agent.config.max_decisions = 4;
    env.reset(&ep).expect("reset");
    agent.run_episode(&mut env, &ep, 5).expect("run");
    let c = calls.lock().expect("calls");
    let map = agent.last_map.as_ref().expect("map");
    // Steps 0–2 decide and move; step 3 (the last) only scores the node it stands on.
    assert_eq!(c.decide, vec![0, 1, 2]);
    assert_eq!(c.final_score.len(), 1, "{:?}", c.final_score);
    let (step, node) = &c.final_score[0];
    assert_eq!(*step, 3);
    assert_eq!(map.nodes[node].stop_score, Some(100.0));
    assert_eq!(agent.stats.decisions, 3);
    assert_eq!(agent.stats.forced_stops, 1);
    // The best-scored node is the last one: the agent stopped there, not back at the start.
    assert_eq!(
        map.best_stop_node().map(|n| n.id.clone()),
        Some(node.clone())
    );
    let here = map.localize(env.0.pose().position).map(str::to_string);
    assert_eq!(here.as_deref(), Some(node.as_str()));
}
