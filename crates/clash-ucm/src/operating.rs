//! Operating points: each trigger's threshold chosen on *calibration* states (never the
//! evaluated episodes) so that it asks the large model at a target share of them, so that
//! triggers can be compared at equal cost (`clash study ucm --call-rates`).
//!
//! Each chooser counts the states its rule asks at for every distinct threshold (the counts
//! change only where the threshold crosses a state's score) and takes the threshold whose
//! count is nearest the target, placed midway between two scores so that no state sits on the
//! boundary. [`call_rate`] applies the strategy's own rule ([`conformal_set`],
//! [`entropy_set`], [`mc_dropout_set_tied`]) to check what was chosen.

use crate::strategy::{
    conformal_set, entropy_set, mc_dropout_set_tied, mc_votes, normalised_entropy, ConformalChoice,
};
use crate::{argmax, Strategy};

/// One calibration state: RSMP's probabilities over the selectable candidates and, for the
/// MC-dropout trigger, how many dropout passes chose each (empty when none ran).
#[derive(Debug, Clone, Copy)]
pub struct State<'a> {
    pub probs: &'a [f64],
    pub mc_votes: &'a [usize],
}

/// A trigger's strategy for a target call rate and the rate it has on the states it was
/// chosen on.
#[derive(Debug, Clone, PartialEq)]
pub struct OperatingPoint {
    pub strategy: Strategy,
    pub target: f64,
    /// The share of the calibration states the strategy asks at.
    pub calibration_call_rate: f64,
    pub states: usize,
}

/// Whether `strategy` asks at `s`; `None` for strategies that do not look at the state
/// (random-ask, RLMR-direct, the arbiter, RSMP alone).
pub fn asks(strategy: &Strategy, s: &State) -> Option<bool> {
    Some(match strategy {
        Strategy::Conformal { tau } => conformal_set(s.probs, *tau) != ConformalChoice::Act,
        Strategy::Entropy { threshold, mass } => entropy_set(s.probs, *threshold, *mass).is_some(),
        Strategy::McDropout {
            agreement,
            tie_top_p,
            ..
        } => mc_dropout_set_tied(s.probs, s.mc_votes, *agreement, *tie_top_p).is_some(),
        _ => return None,
    })
}

/// The share of `states` at which `strategy` asks (`None` as for [`asks`]).
pub fn call_rate(strategy: &Strategy, states: &[State]) -> Option<f64> {
    let mut n = 0usize;
    for s in states {
        n += usize::from(asks(strategy, s)?);
    }
    Some(n as f64 / states.len().max(1) as f64)
}

fn point(strategy: Strategy, target: f64, states: &[State]) -> OperatingPoint {
    OperatingPoint {
        calibration_call_rate: call_rate(&strategy, states).unwrap_or(target),
        strategy,
        target,
        states: states.len(),
    }
}

/// Largest and second-largest probability.
fn top_two(p: &[f64]) -> (f64, f64) {
    let mut a = f64::NEG_INFINITY;
    let mut b = f64::NEG_INFINITY;
    for &x in p {
        if x > a {
            b = a;
            a = x;
        } else if x > b {
            b = x;
        }
    }
    (a.max(0.0), b.max(0.0))
}

/// Number of values of a sorted slice below `t`.
fn below(sorted: &[f64], t: f64) -> usize {
    sorted.partition_point(|&v| v < t)
}

/// CP: τ ≥ 0.5, where the set is `{y : p(y) ≥ 1 − τ}`; with t = 1 − τ a state asks when its
/// second probability reaches t (two members) or its first does not (an empty set, which asks
/// about every candidate). The lowest rate CP can reach is the share of states whose top
/// probability is below 0.5 (their sets are empty or hold several at every τ).
pub fn conformal_for_rate(states: &[State], target: f64) -> OperatingPoint {
    let n = states.len();
    let mut first: Vec<f64> = Vec::with_capacity(n);
    let mut second: Vec<f64> = Vec::with_capacity(n);
    for s in states {
        let (a, b) = top_two(s.probs);
        first.push(a);
        second.push(if s.probs.len() > 1 {
            b
        } else {
            f64::NEG_INFINITY
        });
    }
    first.sort_by(f64::total_cmp);
    second.sort_by(f64::total_cmp);
    // Candidate t: midpoints of consecutive distinct scores in [0, 0.5], and the ends.
    let mut cuts: Vec<f64> = first
        .iter()
        .chain(&second)
        .copied()
        .filter(|v| (0.0..=0.5).contains(v))
        .collect();
    cuts.extend([0.0, 0.5]);
    cuts.sort_by(f64::total_cmp);
    cuts.dedup();
    let mut candidates: Vec<f64> = cuts.windows(2).map(|w| 0.5 * (w[0] + w[1])).collect();
    candidates.push(0.5);
    let want = target * n as f64;
    let count = |t: f64| (n - below(&second, t)) + below(&first, t);
    let best_t = candidates
        .iter()
        .copied()
        .min_by(|x, y| {
            let dx = (count(*x) as f64 - want).abs();
            let dy = (count(*y) as f64 - want).abs();
            // Equal counts: the larger τ (smaller t), as small ε gives.
            dx.total_cmp(&dy).then(x.total_cmp(y))
        })
        .unwrap_or(0.5);
    point(Strategy::Conformal { tau: 1.0 - best_t }, target, states)
}

/// Entropy: the threshold on the normalised entropy that leaves the target share of states
/// above it. A state whose top probability reaches `mass` never asks (its set is one
/// candidate), so the highest reachable rate is the share of the others.
pub fn entropy_for_rate(states: &[State], mass: f64, target: f64) -> OperatingPoint {
    let mut scores: Vec<f64> = states
        .iter()
        .filter(|s| entropy_set(s.probs, -1.0, mass).is_some())
        .map(|s| normalised_entropy(s.probs))
        .collect();
    scores.sort_by(|a, b| b.total_cmp(a));
    let m = ((target * states.len() as f64).round() as usize).min(scores.len());
    let threshold = match m {
        0 => scores.first().map_or(1.0, |&top| top.max(0.0)),
        m if m == scores.len() => scores[m - 1] - 1e-9,
        m => 0.5 * (scores[m - 1] + scores[m]),
    };
    point(Strategy::Entropy { threshold, mass }, target, states)
}

/// MC dropout: states ordered by their agreement with RSMP's argmax, then by RSMP's top
/// probability (the tie-break of [`Strategy::McDropout`]'s `tie_top_p`); the first target
/// share asks. States where every pass agrees never ask. `None` when the states carry no
/// votes (`clash calibrate --mc-samples`).
pub fn mc_dropout_for_rate(states: &[State], target: f64) -> Option<OperatingPoint> {
    let samples = states
        .iter()
        .map(|s| s.mc_votes.iter().sum::<usize>())
        .max()?;
    if samples == 0 {
        return None;
    }
    let mut keyed: Vec<(f64, f64)> = states
        .iter()
        .filter(|s| mc_dropout_set_tied(s.probs, s.mc_votes, 1.0 + 1e-9, None).is_some())
        .map(|s| {
            let (agree, _) = mc_votes(s.probs, s.mc_votes);
            (agree, s.probs.get(argmax(s.probs)).copied().unwrap_or(0.0))
        })
        .collect();
    keyed.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let m = ((target * states.len() as f64).round() as usize).min(keyed.len());
    let (agreement, tie_top_p) = if m == 0 {
        (0.0, None)
    } else {
        let (level, top) = keyed[m - 1];
        match keyed.get(m) {
            Some(&(next_level, next_top)) if next_level == level => {
                (level, Some(0.5 * (top + next_top)))
            }
            // The whole level asks: just above it, no tie-break.
            _ => (level + 0.5 / samples as f64, None),
        }
    };
    Some(point(
        Strategy::McDropout {
            samples,
            agreement,
            tie_top_p,
        },
        target,
        states,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Random distributions over 2–9 candidates, peaked to varying degrees, with 8 votes.
    fn states(n: usize, seed: u64) -> Vec<(Vec<f64>, Vec<usize>)> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let k = rng.gen_range(2..10);
                let sharp = rng.gen_range(0.5..6.0);
                let w: Vec<f64> = (0..k).map(|_| rng.gen::<f64>().powf(sharp)).collect();
                let sum: f64 = w.iter().sum();
                let p: Vec<f64> = w.iter().map(|x| x / sum).collect();
                let mut votes = vec![0usize; k];
                for _ in 0..8 {
                    // A pass picks a candidate with probability p (dropout noise).
                    let u: f64 = rng.gen();
                    let mut acc = 0.0;
                    let mut pick = k - 1;
                    for (i, &q) in p.iter().enumerate() {
                        acc += q;
                        if u < acc {
                            pick = i;
                            break;
                        }
                    }
                    votes[pick] += 1;
                }
                (p, votes)
            })
            .collect()
    }

    fn view(s: &[(Vec<f64>, Vec<usize>)]) -> Vec<State<'_>> {
        s.iter()
            .map(|(p, v)| State {
                probs: p,
                mc_votes: v,
            })
            .collect()
    }

    /// The rate nearest `target` that any threshold of a 2 001-point grid gives, by the
    /// strategy's own rule: what a chooser must do at least as well as.
    fn best_on_grid(st: &[State], target: f64, make: impl Fn(f64) -> Strategy) -> f64 {
        (0..=2000)
            .map(|i| call_rate(&make(i as f64 / 2000.0), st).expect("a state rule"))
            .min_by(|a, b| (a - target).abs().total_cmp(&(b - target).abs()))
            .expect("grid")
    }

    #[test]
    fn each_trigger_reaches_its_target_within_one_state_where_it_can() {
        let raw = states(2000, 7);
        let st = view(&raw);
        let one = 1.0 / st.len() as f64 + 1e-12;
        for target in [0.1, 0.25, 0.5, 0.75] {
            let cp = conformal_for_rate(&st, target);
            // The rule applied by itself gives the rate reported.
            assert_eq!(call_rate(&cp.strategy, &st), Some(cp.calibration_call_rate));
            let grid = best_on_grid(&st, target, |x| Strategy::Conformal { tau: 0.5 + 0.5 * x });
            assert!(
                (cp.calibration_call_rate - target).abs() <= (grid - target).abs() + one,
                "CP at {target}: {} (a grid τ gives {grid})",
                cp.calibration_call_rate
            );
            let e = entropy_for_rate(&st, 0.9, target);
            let grid = best_on_grid(&st, target, |x| Strategy::Entropy {
                threshold: x,
                mass: 0.9,
            });
            assert!(
                (e.calibration_call_rate - target).abs() <= (grid - target).abs() + one,
                "entropy at {target}: {} (a grid threshold gives {grid})",
                e.calibration_call_rate
            );
            // With the tie-break every rate up to the share of states with any disagreement.
            let mc = mc_dropout_for_rate(&st, target).expect("votes");
            assert!(
                (mc.calibration_call_rate - target).abs() <= one,
                "MC dropout at {target}: {} ({:?})",
                mc.calibration_call_rate,
                mc.strategy
            );
        }
        // Entropy reaches a rate its ceiling allows within one state; CP cannot go below the
        // share of states whose sets stay empty or plural at every τ (41 % of these).
        let e = entropy_for_rate(&st, 0.9, 0.25);
        assert!((e.calibration_call_rate - 0.25).abs() <= one, "{e:?}");
        let floor = conformal_for_rate(&st, 0.0).calibration_call_rate;
        assert!(floor > 0.3, "{floor}");
    }

    #[test]
    fn random_ask_asks_at_its_rate() {
        for rate in [0.1, 0.25, 0.5, 0.75] {
            let n = 40_000u64;
            let asked = (0..n)
                .filter(|i| crate::random_ask(rate, i / 40, i % 40))
                .count() as f64;
            // 4 standard errors of a binomial share.
            let se = (rate * (1.0 - rate) / n as f64).sqrt();
            assert!(
                (asked / n as f64 - rate).abs() < 4.0 * se,
                "{rate}: {asked}"
            );
        }
        assert!(!crate::random_ask(0.0, 1, 1) && crate::random_ask(1.0, 1, 1));
    }

    #[test]
    fn states_without_votes_have_no_mc_operating_point() {
        let p = [0.5, 0.5];
        assert!(mc_dropout_for_rate(
            &[State {
                probs: &p,
                mc_votes: &[]
            }],
            0.5
        )
        .is_none());
    }
}
