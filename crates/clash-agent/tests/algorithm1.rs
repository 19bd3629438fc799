//! Algorithm 1 (UCM) at the library level: the shipped RSMP in a generated house, a scripted
//! reasoner that answers from a list, and every decision step checked against the paper's
//! rule recomputed here from RSMP's logged probabilities — a set of one acts without a call,
//! a larger set (or an empty one: every candidate) is asked about, the answer is fused with
//! α = min(|C|/10, 0.9), and a failed call is a counted fallback to RSMP's choice.
//!
//! The environment offers no geodesic oracle, as a robot would not: the CLASH agent with a
//! non-privileged reasoner must run without one.

use clash_agent::hierarchical::HierarchicalAgent;
use clash_agent::rsmp::{RsmpMode, RsmpPolicy};
use clash_agent::ucm::{TraceStep, UcmPolicy};
use clash_agent::{load_planner, make_predictor, Agent, WaypointKind};
use clash_core::{Counter, Counters, Environment, Slot};
use clash_rlmr::client::RequestFailure;
use clash_rlmr::parse::Answer;
use clash_rlmr::{Fallback, Query, Reasoner, Reply};
use clash_ucm::Strategy;
use common::setup;
use std::sync::{Arc, Mutex};

mod common;

/// Answers from a script, cycling: `Some((k, c))` picks the k-th member of the set other
/// than `stop` (modulo their number; `stop` when it is alone) with confidence c; `None`
/// times out. Records every set it was asked about.
struct Scripted {
    script: Vec<Option<(usize, f64)>>,
    asked: Mutex<Vec<Vec<Slot>>>,
}

impl Reasoner for Scripted {
    fn name(&self) -> String {
        "scripted".into()
    }
    fn reason(&self, q: &Query) -> Reply {
        let mut asked = self.asked.lock().expect("lock");
        let turn = self.script[asked.len() % self.script.len()];
        asked.push(q.candidates.clone());
        assert!(
            q.oracle_distances_m.is_none(),
            "a non-privileged reasoner got distances"
        );
        let outcome = match turn {
            Some((k, c)) => {
                let decision = pick(&q.candidates, k).clone();
                Ok(Answer {
                    raw: String::new(),
                    decision,
                    confidence: c,
                    reason: "scripted".into(),
                })
            }
            None => Err(Fallback::Request(RequestFailure::Timeout)),
        };
        Reply {
            outcome,
            text: None,
            prompt_hash: format!("scripted-{}", asked.len()),
            cached: false,
            truncated: false,
        }
    }
}

/// The scripted choice among `set`: the k-th member that is not `stop`.
fn pick(set: &[Slot], k: usize) -> &Slot {
    let moves: Vec<&Slot> = set.iter().filter(|c| !c.is_stop()).collect();
    if moves.is_empty() {
        &set[0]
    } else {
        moves[k % moves.len()]
    }
}

struct Run {
    trace: Vec<TraceStep>,
    asked: Vec<Vec<Slot>>,
    stats: Counters,
}

/// Three episodes (start poses) with the CLASH policy at `tau`.
fn run(tau: f64, script: Vec<Option<(usize, f64)>>) -> Run {
    let planner = load_planner(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/rsmp-tiny"),
    )
    .expect("shipped planner");
    let reasoner = Arc::new(Scripted {
        script,
        asked: Mutex::new(Vec::new()),
    });
    let trace = Arc::new(Mutex::new(Vec::new()));
    let policy = UcmPolicy::builder(RsmpPolicy::new(planner, RsmpMode::Greedy), reasoner.clone())
        .strategy(Strategy::Conformal { tau })
        .trace(Some(trace.clone()))
        .build()
        .expect("a valid policy");
    let mut agent = HierarchicalAgent::new(
        "clash-test",
        make_predictor(WaypointKind::Lidar, None).expect("lidar"),
        Box::new(policy),
        Box::new(clash_control::map::MapController::default()),
    );
    let mut stats = Counters::default();
    for seed in 0..3 {
        let (mut env, episode) = setup(seed);
        env.reset(&episode).expect("reset");
        agent
            .run_episode(&mut env, &episode, 1)
            .expect("CLASH runs without an oracle");
        stats.add(&agent.stats());
    }
    let trace = std::mem::take(&mut *trace.lock().expect("lock"));
    let asked = std::mem::take(&mut *reasoner.asked.lock().expect("lock"));
    Run {
        trace,
        asked,
        stats,
    }
}

fn argmax(p: &[f64]) -> usize {
    let mut best = 0;
    for (i, &v) in p.iter().enumerate() {
        if v > p[best] {
            best = i;
        }
    }
    best
}

/// Check every step of `r` against Algorithm 1 at `tau`; returns (asked, not asked, failed).
fn check(r: &Run, tau: f64, script: &[Option<(usize, f64)>]) -> (usize, usize, usize) {
    let (mut asked_steps, mut acted, mut failed) = (0, 0, 0);
    let mut calls = r.asked.iter();
    for s in &r.trace {
        let p = &s.rsmp_probs;
        // C = {y : 1 − p(y) ≤ τ}, computed here.
        let c: Vec<usize> = (0..p.len()).filter(|&i| 1.0 - p[i] <= tau).collect();
        let best = argmax(p);
        if c.len() == 1 {
            assert!(!s.asked, "step {}: |C| = 1 must act without a call", s.step);
            assert_eq!(s.choice, s.candidates[best]);
            assert_eq!(s.alpha, 0.0);
            acted += 1;
            continue;
        }
        assert!(s.asked, "step {}: |C| = {} must ask", s.step, c.len());
        // An empty set asks about every candidate.
        let set: Vec<usize> = if c.is_empty() {
            (0..p.len()).collect()
        } else {
            c
        };
        let ids: Vec<Slot> = set.iter().map(|&i| s.candidates[i].clone()).collect();
        assert_eq!(
            calls.next(),
            Some(&ids),
            "step {}: the set asked about",
            s.step
        );
        let turn = script[asked_steps % script.len()];
        asked_steps += 1;
        match turn {
            Some((k, conf)) => {
                let chosen = pick(&ids, k);
                let pick = set[ids.iter().position(|x| x == chosen).expect("member")];
                let alpha = (set.len() as f64 / 10.0).min(0.9);
                assert!((s.alpha - alpha).abs() < 1e-12, "step {}: α", s.step);
                let fused: Vec<f64> = (0..p.len())
                    .map(|i| (1.0 - alpha) * p[i] + alpha * if i == pick { conf } else { 0.0 })
                    .collect();
                for (a, b) in fused.iter().zip(&s.fused_probs) {
                    assert!(
                        (a - b).abs() < 1e-12,
                        "step {}: fused {fused:?} vs {:?}",
                        s.step,
                        s.fused_probs
                    );
                }
                assert_eq!(s.choice, s.candidates[argmax(&fused)], "step {}", s.step);
            }
            None => {
                assert!(
                    s.fallback.is_some(),
                    "step {}: a failed call is a fallback",
                    s.step
                );
                assert_eq!(
                    s.choice, s.candidates[best],
                    "step {}: falls back to RSMP",
                    s.step
                );
                failed += 1;
            }
        }
    }
    assert!(calls.next().is_none(), "no call outside the asked steps");
    assert!(r.stats.has(Counter::RlmrCalls) && r.stats.has(Counter::Fallbacks));
    assert_eq!(r.stats.get(Counter::RlmrCalls), asked_steps as f64);
    let timeouts = r.stats.fallbacks().find(|(k, _)| *k == "timeout");
    assert_eq!(timeouts.map_or(0.0, |(_, v)| v), failed as f64);
    assert_eq!(r.stats.get(Counter::Fallbacks), failed as f64);
    (asked_steps, acted, failed)
}

#[test]
fn algorithm_1_asks_only_when_the_set_is_not_a_singleton_and_fuses_with_alpha() {
    // A confident answer, a low-confidence one (RSMP keeps its say), and a timeout.
    let script = vec![Some((0, 0.95)), Some((1, 0.3)), None];
    // τ = 1: every candidate is in the set, so every step asks.
    let all = run(1.0, script.clone());
    assert!(
        all.trace.len() >= 3,
        "too few decision steps: {}",
        all.trace.len()
    );
    let (asked, acted, failed) = check(&all, 1.0, &script);
    assert_eq!(acted, 0);
    assert!(asked >= 3 && failed >= 1);
    // τ between the first step's two best scores: a singleton there, so no call at step 0.
    let mut p = all.trace[0].rsmp_probs.clone();
    p.sort_by(|a, b| b.total_cmp(a));
    assert!(p[0] > p[1], "first step has a tie");
    let tau = ((1.0 - p[0]) + (1.0 - p[1])) / 2.0;
    let some = run(tau, script.clone());
    assert!(
        !some.trace[0].asked,
        "the first step of the first episode has |C| = 1"
    );
    let (_, acted, _) = check(&some, tau, &script);
    assert!(acted >= 1);
}
