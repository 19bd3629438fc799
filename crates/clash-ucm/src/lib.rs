//! UCM, the uncertainty-aware collaboration mechanism (paper Sec. UCM, Eq. 9–13, Algorithm 1).
//!
//! - [`calibrate`]: split conformal calibration. Scores `s_i = 1 − p_RSMP(y_i | x_i)` on the
//!   calibration steps; `τ` is the `⌈(n+1)(1−ε)⌉`-th smallest score (the finite-sample
//!   corrected `(1−ε)` quantile), which guarantees `P(y ∈ C(x)) ≥ 1 − ε` for an exchangeable
//!   new step (Vovk et al.; Angelopoulos & Bates 2021). The paper writes the plain
//!   `Quantile_{1−ε}`; the correction only matters for small `n`.
//! - [`prediction_set`]: `C(x) = {y : 1 − p(y) ≤ τ}`.
//! - [`alpha`], [`fuse`]: `α = min(|C| / L_max, 0.9)`, `p = (1 − α)·p_RSMP + α·p_RLMR` with
//!   `p_RLMR` the reasoner's confidence on its choice and 0 elsewhere; the action is the argmax.
//! - [`singleton_ceiling`]: how many singletons a predictor allows at a coverage at all (a
//!   diagnostic, not in the paper): the most confident steps' misses must fit in `ε`.
//! - [`operating`]: a trigger's threshold for a target call rate on calibration states
//!   (`clash study ucm --call-rates`).
//! - [`strategy`]: the strategies of the paper's collaboration table ([`Strategy`]) and the
//!   set-selection rule of each ([`conformal_set`], [`entropy_set`], [`mc_dropout_set`]).

pub mod operating;
pub mod strategy;

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use strategy::{
    conformal_set, entropy_set, mc_dropout_set, mc_dropout_set_tied, random_ask, ConformalChoice,
    Strategy, StrategyKind, UnknownStrategy, ENTROPY_MASS,
};

#[derive(Debug, Error, PartialEq)]
pub enum UcmError {
    #[error("no calibration scores")]
    Empty,
    #[error("epsilon {0} is outside (0, 1)")]
    Epsilon(f64),
    #[error("calibration score {0} at index {1} is not a number in [0, 1]")]
    Score(f64, usize),
}

/// The paper's normalisation of the set size.
pub const L_MAX: f64 = 10.0;
/// The cap on α.
pub const ALPHA_MAX: f64 = 0.9;

/// Result of [`calibrate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub epsilon: f64,
    pub n: usize,
    /// The threshold on the nonconformity score.
    pub tau: f64,
    /// Rank `⌈(n+1)(1−ε)⌉` used (1-based); above `n` means τ = 1 (every candidate is in).
    pub rank: usize,
}

/// Split conformal threshold from nonconformity scores `s_i = 1 − p(y_i)`.
pub fn calibrate(scores: &[f64], epsilon: f64) -> Result<Calibration, UcmError> {
    if !(epsilon > 0.0 && epsilon < 1.0) {
        return Err(UcmError::Epsilon(epsilon));
    }
    if scores.is_empty() {
        return Err(UcmError::Empty);
    }
    for (i, &s) in scores.iter().enumerate() {
        if !(0.0..=1.0).contains(&s) {
            return Err(UcmError::Score(s, i));
        }
    }
    let n = scores.len();
    let mut sorted = scores.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = ((n as f64 + 1.0) * (1.0 - epsilon)).ceil() as usize;
    let tau = if rank > n {
        1.0
    } else {
        sorted[rank.max(1) - 1]
    };
    Ok(Calibration {
        epsilon,
        n,
        tau,
        rank,
    })
}

/// Indices of the candidates in the prediction set `{y : 1 − p(y) ≤ τ}`, in candidate order.
pub fn prediction_set(probs: &[f64], tau: f64) -> Vec<usize> {
    probs
        .iter()
        .enumerate()
        .filter(|(_, &p)| 1.0 - p <= tau)
        .map(|(i, _)| i)
        .collect()
}

/// RSMP's uncertainty weight `α = min(|C| / L_max, 0.9)`.
pub fn alpha(set_size: usize) -> f64 {
    (set_size as f64 / L_MAX).min(ALPHA_MAX)
}

/// `p_UCM = (1 − α)·p_RSMP + α·p_RLMR`, with `p_RLMR = confidence` at `choice` and 0 elsewhere.
pub fn fuse(p_rsmp: &[f64], choice: usize, confidence: f64, alpha: f64) -> Vec<f64> {
    p_rsmp
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            let r = if i == choice { confidence } else { 0.0 };
            (1.0 - alpha) * p + alpha * r
        })
        .collect()
}

/// Index of the largest value (the first one on ties).
pub fn argmax(p: &[f64]) -> usize {
    p.iter()
        .enumerate()
        .fold(
            (0, f64::NEG_INFINITY),
            |m, (i, &v)| if v > m.1 { (i, v) } else { m },
        )
        .0
}

/// Empirical coverage and mean set size of `τ` on held-out steps: `(probs, true_index)`.
pub fn evaluate<'a>(
    steps: impl IntoIterator<Item = (&'a [f64], usize)>,
    tau: f64,
) -> (f64, f64, usize) {
    let (mut covered, mut size, mut n) = (0usize, 0usize, 0usize);
    for (probs, t) in steps {
        let set = prediction_set(probs, tau);
        covered += usize::from(set.contains(&t));
        size += set.len();
        n += 1;
    }
    let d = n.max(1) as f64;
    (covered as f64 / d, size as f64 / d, n)
}

/// The largest share of `steps` a threshold on the top probability can make singletons (the
/// argmax alone) while the steps as a whole stay covered at `1 − ε`, every other step getting
/// a set that covers. An upper bound on the singleton share of any set rule that trusts the
/// predictor's most confident steps first; it depends on the predictor, not on τ: to make a
/// share `s` singletons, the most confident `s` must miss on at most `ε` of all steps.
/// Steps with equal top probability are taken together, as a threshold cannot split them.
pub fn singleton_ceiling<'a>(
    steps: impl IntoIterator<Item = (&'a [f64], usize)>,
    epsilon: f64,
) -> f64 {
    let mut tops: Vec<(f64, bool)> = steps
        .into_iter()
        .filter(|(p, _)| !p.is_empty())
        .map(|(p, t)| {
            let best = argmax(p);
            (p[best], best == t)
        })
        .collect();
    if tops.is_empty() {
        return 0.0;
    }
    tops.sort_by(|a, b| b.0.total_cmp(&a.0));
    let budget = epsilon * tops.len() as f64;
    let (mut misses, mut taken, mut i) = (0usize, 0usize, 0usize);
    while i < tops.len() {
        let mut j = i;
        let mut group_misses = 0;
        while j < tops.len() && tops[j].0 == tops[i].0 {
            group_misses += usize::from(!tops[j].1);
            j += 1;
        }
        if (misses + group_misses) as f64 > budget + 1e-9 {
            break;
        }
        misses += group_misses;
        taken = j;
        i = j;
    }
    taken as f64 / tops.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn quantile_uses_the_finite_sample_rank() {
        // n = 9, ε = 0.2: rank ⌈10 · 0.8⌉ = 8 → the 8th smallest.
        let s: Vec<f64> = (1..=9).map(|k| k as f64 / 10.0).collect();
        let c = calibrate(&s, 0.2).expect("cal");
        assert_eq!(c.rank, 8);
        assert!((c.tau - 0.8).abs() < 1e-12);
        // ε small for n: rank n + 1 → τ = 1, everything is in the set.
        let c = calibrate(&s, 0.05).expect("cal");
        assert_eq!(c.rank, 10);
        assert_eq!(c.tau, 1.0);
        assert_eq!(calibrate(&[], 0.1), Err(UcmError::Empty));
        assert_eq!(calibrate(&s, 1.5), Err(UcmError::Epsilon(1.5)));
        assert!(matches!(
            calibrate(&[0.2, f64::NAN], 0.1),
            Err(UcmError::Score(_, 1))
        ));
    }

    #[test]
    fn singleton_ceiling_takes_the_most_confident_steps_until_their_misses_spend_epsilon() {
        // Ten steps, top probabilities 0.95 … 0.50; the argmax misses at 0.85 and 0.70.
        // ε = 0.1 allows one miss in ten: the five steps down to 0.75 (one miss), not the
        // sixth (0.70, the second miss).
        let tops = [0.95, 0.9, 0.85, 0.8, 0.75, 0.7, 0.65, 0.6, 0.55, 0.5];
        let steps: Vec<(Vec<f64>, usize)> = tops
            .iter()
            .map(|&p| {
                let miss = p == 0.85 || p == 0.7;
                (vec![p, 1.0 - p], if miss { 1 } else { 0 })
            })
            .collect();
        let view = || steps.iter().map(|(p, t)| (p.as_slice(), *t));
        assert!((singleton_ceiling(view(), 0.1) - 0.5).abs() < 1e-12);
        // ε = 0.2 allows both misses: every step.
        assert!((singleton_ceiling(view(), 0.2) - 1.0).abs() < 1e-12);
        // ε = 0.05 allows none: the two steps above the first miss.
        assert!((singleton_ceiling(view(), 0.05) - 0.2).abs() < 1e-12);
        // A threshold cannot split equal top probabilities: two tied steps, one a miss, at
        // the top, with no miss allowed, give nothing.
        let tied = [
            (vec![0.9, 0.1], 0),
            (vec![0.9, 0.1], 1),
            (vec![0.6, 0.4], 0),
        ];
        let tied_view = tied.iter().map(|(p, t)| (p.as_slice(), *t));
        assert_eq!(singleton_ceiling(tied_view, 0.1), 0.0);
        assert_eq!(singleton_ceiling(std::iter::empty(), 0.1), 0.0);
    }

    #[test]
    fn coverage_on_synthetic_scores_matches_one_minus_epsilon() {
        // Exchangeable synthetic steps: 6 candidates, Dirichlet-like probabilities, the true
        // label drawn from them (a calibrated model). Over 200 repetitions the held-out
        // coverage averages ≥ 1 − ε and stays within sampling error of it.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let draw = |rng: &mut rand_chacha::ChaCha8Rng| {
            let w: Vec<f64> = (0..6).map(|_| -rng.gen::<f64>().ln()).collect();
            let sum: f64 = w.iter().sum();
            let p: Vec<f64> = w.iter().map(|x| x / sum).collect();
            let mut u = rng.gen::<f64>();
            let mut y = 5;
            for (i, &pi) in p.iter().enumerate() {
                u -= pi;
                if u <= 0.0 {
                    y = i;
                    break;
                }
            }
            (p, y)
        };
        for eps in [0.05, 0.1, 0.2, 0.3] {
            let mut cov_sum = 0.0;
            let reps = 200;
            for _ in 0..reps {
                let cal: Vec<(Vec<f64>, usize)> = (0..500).map(|_| draw(&mut rng)).collect();
                let test: Vec<(Vec<f64>, usize)> = (0..500).map(|_| draw(&mut rng)).collect();
                let scores: Vec<f64> = cal.iter().map(|(p, y)| 1.0 - p[*y]).collect();
                let c = calibrate(&scores, eps).expect("cal");
                let (cov, _, _) = evaluate(test.iter().map(|(p, y)| (p.as_slice(), *y)), c.tau);
                cov_sum += cov;
            }
            let mean = cov_sum / reps as f64;
            // Standard error of the mean of 200 × 500 Bernoulli(≈1−ε) draws is < 0.002; the
            // finite-sample correction adds at most 1/(n+1) ≈ 0.002 above 1 − ε.
            assert!(
                mean >= 1.0 - eps - 0.004 && mean <= 1.0 - eps + 0.01,
                "ε {eps}: {mean}"
            );
        }
    }

    #[test]
    fn the_papers_g10_g8_example() {
        // RSMP: p(g10) = 0.56, p(g8) = 0.43, the rest 0.01 over stop. With τ = 0.6 both are in
        // the set (1 − 0.56 = 0.44, 1 − 0.43 = 0.57 ≤ 0.6; 1 − 0.01 > 0.6).
        let ids = ["stop", "g8", "g10"];
        let p = [0.01, 0.43, 0.56];
        let set = prediction_set(&p, 0.6);
        assert_eq!(
            set.iter().map(|&i| ids[i]).collect::<Vec<_>>(),
            ["g8", "g10"]
        );
        let a = alpha(set.len());
        assert!((a - 0.2).abs() < 1e-12);
        // RLMR says g8: it overrides RSMP only when 0.8·0.43 + 0.2·c > 0.8·0.56, c > 0.52.
        let fused = fuse(&p, 1, 0.9, a);
        assert!((fused[1] - (0.8 * 0.43 + 0.2 * 0.9)).abs() < 1e-12);
        assert!((fused[2] - 0.8 * 0.56).abs() < 1e-12);
        assert_eq!(ids[argmax(&fused)], "g8");
        let fused = fuse(&p, 1, 0.5, a);
        assert_eq!(ids[argmax(&fused)], "g10");
        // A confident RSMP: a singleton set, α = 0.1.
        assert_eq!(prediction_set(&[0.02, 0.95, 0.03], 0.3), vec![1]);
        assert!((alpha(1) - 0.1).abs() < 1e-12);
        // Large sets cap at 0.9.
        assert_eq!(alpha(12), 0.9);
    }
}
