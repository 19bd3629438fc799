//! The collaboration strategies of the paper's "Collaboration Impact" table, and the pure
//! set-selection rule of each: given RSMP's distribution over the selectable candidates
//! (`stop` first, then the ghosts), which candidates to ask the large reasoner about, or
//! `None` to act on RSMP alone. The policy glue that asks and fuses lives in `clash-agent`.

use crate::{argmax, prediction_set};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// The probability mass the entropy baseline's set covers.
pub const ENTROPY_MASS: f64 = 0.9;

/// When to ask the large model, and on which candidates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Strategy {
    /// RSMP alone (never asks): the table's row 1.
    RsmpOnly,
    /// RLMR decides every step among all candidates; RSMP only on fallbacks (row 2).
    RlmrDirect,
    /// RLMR decides every step among all candidates; when it disagrees with RSMP's argmax a
    /// second call (the paper's "additional VLM") picks between the two choices (row 3).
    Arbiter,
    /// Ask when the normalised entropy of RSMP's distribution exceeds `threshold`; the set is
    /// the candidates holding the top `mass` of probability ([`entropy_set`]).
    Entropy { threshold: f64, mass: f64 },
    /// Ask when fewer than `agreement` of `samples` dropout passes agree with the argmax; the
    /// set is every candidate some pass chose ([`mc_dropout_set`]). With `tie_top_p`, a step
    /// whose agreement equals `agreement` exactly asks too when RSMP's top probability is
    /// below it: the agreement takes only `samples + 1` values, and this tie-break (the
    /// operating points of `clash study ucm --call-rates`) lets a target call rate be met.
    McDropout {
        samples: usize,
        agreement: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        tie_top_p: Option<f64>,
    },
    /// Split conformal prediction (paper UCM, Eq. 11–12): the set `{y : 1 − p(y) ≤ τ}`; ask
    /// when it has more than one member ([`conformal_set`]).
    Conformal { tau: f64 },
    /// The baseline that ignores uncertainty: ask about every candidate at a random `rate`
    /// of steps ([`random_ask`], seeded by episode and step, so reruns agree).
    RandomAsk { rate: f64 },
}

impl Strategy {
    /// Whether the parameters mean something: τ, the random-ask rate and the tie-break in
    /// [0, 1], a top-mass in (0, 1], at least one dropout pass, finite thresholds (an entropy
    /// or agreement threshold past either end is a rule that always or never asks, which the
    /// operating-point choosers use); else what is wrong.
    pub fn check(&self) -> Result<(), String> {
        let unit = |what: &str, x: f64| {
            if (0.0..=1.0).contains(&x) {
                Ok(())
            } else {
                Err(format!("{what} must lie in [0, 1], got {x}"))
            }
        };
        let finite = |what: &str, x: f64| {
            if x.is_finite() {
                Ok(())
            } else {
                Err(format!("{what} must be a number, got {x}"))
            }
        };
        match *self {
            Strategy::RsmpOnly | Strategy::RlmrDirect | Strategy::Arbiter => Ok(()),
            Strategy::Entropy { threshold, mass } => {
                finite("the entropy threshold", threshold)?;
                if mass > 0.0 && mass <= 1.0 {
                    Ok(())
                } else {
                    Err(format!(
                        "the entropy set's mass must lie in (0, 1], got {mass}"
                    ))
                }
            }
            Strategy::McDropout {
                samples,
                agreement,
                tie_top_p,
            } => {
                if samples == 0 {
                    return Err("MC dropout needs at least one pass".into());
                }
                finite("the MC-dropout agreement", agreement)?;
                tie_top_p.map_or(Ok(()), |b| unit("the MC-dropout tie-break", b))
            }
            Strategy::Conformal { tau } => unit("the conformal τ", tau),
            Strategy::RandomAsk { rate } => unit("the random-ask rate", rate),
        }
    }

    /// The row label in tables and run files.
    pub fn label(&self) -> String {
        match self {
            Strategy::RsmpOnly => "rsmp only".into(),
            Strategy::RlmrDirect => "RLMR decides".into(),
            Strategy::Arbiter => "additional VLM arbitrates".into(),
            Strategy::Entropy { threshold, .. } => format!("UCM entropy > {threshold}"),
            Strategy::McDropout {
                samples,
                agreement,
                tie_top_p,
            } => match tie_top_p {
                None => format!("UCM MC dropout ({samples} passes, agreement < {agreement})"),
                Some(b) => format!(
                    "UCM MC dropout ({samples} passes, agreement < {agreement:.3}, or = and top p < {b:.3})"
                ),
            },
            Strategy::Conformal { tau } => format!("UCM conformal τ = {tau:.3}"),
            Strategy::RandomAsk { rate } => format!("random ask ({:.1} % of steps)", 100.0 * rate),
        }
    }

    /// Which kind of strategy this is (its command-line name).
    pub fn kind(&self) -> StrategyKind {
        match self {
            Strategy::RsmpOnly => StrategyKind::RsmpOnly,
            Strategy::RlmrDirect => StrategyKind::Rlmr,
            Strategy::Arbiter => StrategyKind::Arbiter,
            Strategy::Entropy { .. } => StrategyKind::Entropy,
            Strategy::McDropout { .. } => StrategyKind::McDropout,
            Strategy::Conformal { .. } => StrategyKind::Conformal,
            Strategy::RandomAsk { .. } => StrategyKind::RandomAsk,
        }
    }
}

/// The strategies by name, without their parameters (`--strategy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum StrategyKind {
    /// UCM: split conformal prediction sets (the paper's method).
    Conformal,
    /// UCM with the normalised entropy of RSMP's distribution.
    Entropy,
    /// UCM with MC-dropout agreement.
    McDropout,
    /// RLMR decides every step.
    Rlmr,
    /// RLMR decides; an additional call arbitrates disagreements with RSMP.
    Arbiter,
    /// RSMP alone.
    RsmpOnly,
    /// Ask about every candidate at a random share of steps (a baseline).
    RandomAsk,
}

impl StrategyKind {
    pub const ALL: [StrategyKind; 7] = [
        StrategyKind::Conformal,
        StrategyKind::Entropy,
        StrategyKind::McDropout,
        StrategyKind::Rlmr,
        StrategyKind::Arbiter,
        StrategyKind::RsmpOnly,
        StrategyKind::RandomAsk,
    ];
    /// The command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            StrategyKind::Conformal => "conformal",
            StrategyKind::Entropy => "entropy",
            StrategyKind::McDropout => "mc-dropout",
            StrategyKind::Rlmr => "rlmr",
            StrategyKind::Arbiter => "arbiter",
            StrategyKind::RsmpOnly => "rsmp-only",
            StrategyKind::RandomAsk => "random-ask",
        }
    }
}

impl fmt::Display for StrategyKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A strategy name that is not one of [`StrategyKind::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown strategy `{0}` (known: {known})", known = StrategyKind::ALL.map(StrategyKind::as_str).join(", "))]
pub struct UnknownStrategy(pub String);

impl FromStr for StrategyKind {
    type Err = UnknownStrategy;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        StrategyKind::ALL
            .into_iter()
            .find(|k| k.as_str() == s)
            .ok_or_else(|| UnknownStrategy(s.to_string()))
    }
}

/// What the conformal rule says for one step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ConformalChoice {
    /// `|C| = 1`: act on RSMP's argmax.
    Act,
    /// `|C| > 1`: ask about the set (indices, in candidate order).
    Ask(Vec<usize>),
    /// `|C| = 0`: no candidate is plausible enough; ask about all of them.
    AskAllEmpty,
}

/// Algorithm 1's rule: `C = {y : 1 − p(y) ≤ τ}` (Eq. 12); one member acts, several ask,
/// none asks about every candidate.
pub fn conformal_set(p: &[f64], tau: f64) -> ConformalChoice {
    let set = prediction_set(p, tau);
    match set.len() {
        0 => ConformalChoice::AskAllEmpty,
        1 => ConformalChoice::Act,
        _ => ConformalChoice::Ask(set),
    }
}

/// The entropy baseline: when `H(p) / ln k > threshold`, the smallest set of the most probable
/// candidates whose mass reaches `mass` (in candidate order); `None` when RSMP is sure enough
/// or that set has one member.
pub fn entropy_set(p: &[f64], threshold: f64, mass: f64) -> Option<Vec<usize>> {
    let k = p.len();
    if normalised_entropy(p) <= threshold {
        return None;
    }
    let mut idx: Vec<usize> = (0..k).collect();
    idx.sort_by(|a, b| p[*b].total_cmp(&p[*a]));
    let mut acc = 0.0;
    let mut set = Vec::new();
    for i in idx {
        set.push(i);
        acc += p[i];
        if acc >= mass {
            break;
        }
    }
    set.sort();
    (set.len() > 1).then_some(set)
}

/// The entropy of `p` over the log of its size, in [0, 1] (0 for one candidate).
pub(crate) fn normalised_entropy(p: &[f64]) -> f64 {
    let k = p.len();
    let h: f64 = p.iter().filter(|&&x| x > 0.0).map(|&x| -x * x.ln()).sum();
    if k > 1 {
        h / (k as f64).ln()
    } else {
        0.0
    }
}

/// The MC-dropout baseline: `votes[i]` dropout passes chose candidate `i`. When fewer than
/// `agreement` of the passes agree with the argmax of `p`, the set is every candidate some
/// pass chose (and the argmax); `None` otherwise or when that set has one member.
pub fn mc_dropout_set(p: &[f64], votes: &[usize], agreement: f64) -> Option<Vec<usize>> {
    let (agree, set) = mc_votes(p, votes);
    (agree < agreement && set.len() > 1).then_some(set)
}

/// The share of the dropout passes that chose `p`'s argmax, and the candidates some pass
/// chose (with the argmax): what the MC-dropout rule reads.
pub(crate) fn mc_votes(p: &[f64], votes: &[usize]) -> (f64, Vec<usize>) {
    let best = argmax(p);
    let n: usize = votes.iter().sum::<usize>().max(1);
    let agree = votes.get(best).copied().unwrap_or(0) as f64 / n as f64;
    let set: Vec<usize> = (0..p.len())
        .filter(|&i| votes.get(i).copied().unwrap_or(0) > 0 || i == best)
        .collect();
    (agree, set)
}

/// [`mc_dropout_set`] with the tie-break of [`Strategy::McDropout`]'s `tie_top_p`: a step
/// whose agreement is exactly `agreement` asks when `max p < tie_top_p`.
pub fn mc_dropout_set_tied(
    p: &[f64],
    votes: &[usize],
    agreement: f64,
    tie_top_p: Option<f64>,
) -> Option<Vec<usize>> {
    if let Some(set) = mc_dropout_set(p, votes, agreement) {
        return Some(set);
    }
    let b = tie_top_p?;
    let (agree, set) = mc_votes(p, votes);
    let top = p.get(argmax(p)).copied().unwrap_or(0.0);
    ((agree - agreement).abs() < 1e-12 && top < b && set.len() > 1).then_some(set)
}

/// Whether the random-ask baseline asks at step `step` of episode `episode_id`: a uniform
/// draw from a hash of the two (SplitMix64), below `rate`. Independent of threads and of
/// what the agent saw, so every rerun asks at the same steps.
pub fn random_ask(rate: f64, episode_id: u64, step: u64) -> bool {
    let mut z = episode_id
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(step)
        .wrapping_add(0xA5A5_5A5A_C1A5_0001);
    for _ in 0..2 {
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    let u = (z >> 11) as f64 / (1u64 << 53) as f64;
    u < rate
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strategies_with_meaningless_parameters_say_which() {
        assert!(Strategy::Conformal { tau: 0.99 }.check().is_ok());
        let e = Strategy::Conformal { tau: 1.5 }
            .check()
            .expect_err("refused");
        assert!(e.contains("τ") && e.contains("1.5"), "{e}");
        let e = Strategy::RandomAsk { rate: f64::NAN }
            .check()
            .expect_err("refused");
        assert!(e.contains("random-ask"), "{e}");
        let e = Strategy::McDropout {
            samples: 0,
            agreement: 0.75,
            tie_top_p: None,
        }
        .check()
        .expect_err("refused");
        assert!(e.contains("pass"), "{e}");
        let e = Strategy::Entropy {
            threshold: 0.5,
            mass: 0.0,
        }
        .check()
        .expect_err("refused");
        assert!(e.contains("mass"), "{e}");
    }

    #[test]
    fn conformal_rule_of_algorithm_1() {
        // The paper's example: p(g10) = 0.56, p(g8) = 0.43, τ = 0.6 → ask about both.
        assert_eq!(
            conformal_set(&[0.01, 0.43, 0.56], 0.6),
            ConformalChoice::Ask(vec![1, 2])
        );
        assert_eq!(
            conformal_set(&[0.02, 0.95, 0.03], 0.3),
            ConformalChoice::Act
        );
        assert_eq!(
            conformal_set(&[0.3, 0.35, 0.35], 0.5),
            ConformalChoice::AskAllEmpty
        );
    }

    #[test]
    fn entropy_set_takes_the_top_mass() {
        // Uniform over 4: normalised entropy 1 > 0.5; 0.9 of the mass needs all four.
        assert_eq!(entropy_set(&[0.25; 4], 0.5, 0.9), Some(vec![0, 1, 2, 3]));
        // Sure: entropy below the threshold.
        assert_eq!(entropy_set(&[0.97, 0.01, 0.01, 0.01], 0.5, 0.9), None);
        // 0.5 + 0.4 reaches 0.9 with two members, reported in candidate order.
        assert_eq!(entropy_set(&[0.1, 0.4, 0.5], 0.5, 0.9), Some(vec![1, 2]));
    }

    #[test]
    fn mc_dropout_set_asks_on_disagreement() {
        let p = [0.1, 0.6, 0.3];
        // 5 of 8 agree with the argmax (0.625 < 0.75): ask about {1, 2}.
        assert_eq!(mc_dropout_set(&p, &[0, 5, 3], 0.75), Some(vec![1, 2]));
        // 7 of 8 agree: act.
        assert_eq!(mc_dropout_set(&p, &[0, 7, 1], 0.75), None);
    }

    #[test]
    fn names_round_trip() {
        for k in StrategyKind::ALL {
            assert_eq!(k.as_str().parse::<StrategyKind>(), Ok(k));
        }
        assert!("nope".parse::<StrategyKind>().is_err());
        assert_eq!(
            Strategy::Conformal { tau: 0.9655 }.label(),
            "UCM conformal τ = 0.966"
        );
        assert_eq!(Strategy::RlmrDirect.kind(), StrategyKind::Rlmr);
    }
}
