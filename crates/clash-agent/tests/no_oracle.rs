//! On an environment without a geodesic oracle (a robot), what needs privileged knowledge
//! fails with an error naming itself, and the agents that act from their sensors run.

use clash_agent::{make_agent, AgentKind, AgentSpec, WaypointKind};
use clash_core::{AgentError, CoreError, Environment};
use common::setup;

mod common;

fn run(kind: AgentKind) -> Result<(), AgentError> {
    let (mut env, episode) = setup(1);
    let mut spec = AgentSpec::new(kind);
    spec.waypoints = WaypointKind::Lidar;
    // The source tree's shipped planner, wherever the target folder is.
    spec.checkpoint =
        Some(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny"));
    // Ask the (simulated, privileged) reasoner at every step.
    spec.rlmr.strategy = clash_ucm::Strategy::RlmrDirect;
    // The agents that read the goal get one; the error must then be about the oracle.
    let mut episode = episode;
    episode.goals.push(clash_core::Goal {
        position: episode.start_position,
        radius: 3.0,
    });
    let mut agent = make_agent(&spec)?;
    env.reset(&episode)?;
    agent.run_episode(&mut env, &episode, 0)
}

fn needs_oracle(r: Result<(), AgentError>) -> String {
    match r {
        Err(AgentError::Env(CoreError::NeedsOracle { what })) => what,
        other => panic!("expected NeedsOracle, got {other:?}"),
    }
}

#[test]
fn privileged_parts_name_themselves_and_sensor_agents_run() {
    assert!(needs_oracle(run(AgentKind::Oracle)).contains("shortest-path follower"));
    assert!(needs_oracle(run(AgentKind::OracleHier)).contains("oracle high-level policy"));
    // The default reasoner of `clash` is the simulated (privileged) one.
    assert!(needs_oracle(run(AgentKind::Clash)).contains("simulated-oracle"));
    run(AgentKind::Rsmp).expect("greedy RSMP needs no oracle");
    run(AgentKind::Random).expect("the random agent needs no oracle");
}

#[test]
fn the_measures_need_the_oracle_too() {
    let (mut env, episode) = setup(2);
    let mut episode = episode;
    episode.goals.push(clash_core::Goal {
        position: episode.start_position,
        radius: 3.0,
    });
    let err = clash_eval_recorder(&mut env, &episode);
    assert!(err.contains("distance-to-goal measures"), "{err}");
}

fn clash_eval_recorder(env: &mut dyn Environment, episode: &clash_core::Episode) -> String {
    match clash_eval::Recorder::start(env, episode, 10) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("the recorder measured distances without an oracle"),
    }
}
