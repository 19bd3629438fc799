//! RLMR, the reflective large-model reasoner of CLASH (paper Sec. RLMR).
//!
//! - [`pvp`]: the panoramic visual prompt (stitched panorama, candidate markers with ids,
//!   rear mask, front outline, heading arrow; bundled DejaVu font);
//! - [`prompt`]: the structured prompt from template files, with the five-step
//!   chain-of-thought and the JSON answer format;
//! - [`client`]: an OpenAI-compatible chat client with retries, an in-flight bound, streaming
//!   and a content-hash response cache;
//! - [`parse`]: robust reading of the answer;
//! - [`record`]: every call with its prompt, image and answer, for the fine-tuning export;
//! - [`Reasoner`]: the interface the collaboration mechanism calls — [`VlmReasoner`] over
//!   the client, or [`SimulatedReasoner`] for the built-in world (it reads the geodesic
//!   distances the simulator knows, so it is privileged and says so in its name).

pub mod client;
pub mod parse;
pub mod prompt;
pub mod pvp;
pub mod record;

pub use clash_core::Slot;
use client::{ChatClient, ChatRequest, RequestFailure};
use parse::{parse_answer, Answer, ParseFailure};
use prompt::{PromptInput, Templates};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// One question to the reasoner: the prompt, the image, the ids it may answer with.
#[derive(Debug, Clone, PartialEq)]
pub struct Query {
    pub prompt: PromptInput,
    pub png: Option<Vec<u8>>,
    /// Allowed answers (the prediction set, STOP included when it is in the set).
    pub candidates: Vec<Slot>,
    /// Geodesic distance to the goal of each candidate (same order) and of the current
    /// position (for `stop`); filled only for privileged, simulated reasoners.
    pub oracle_distances_m: Option<Vec<f64>>,
    /// Seed for simulated randomness (the step's identity).
    pub seed: u64,
}

/// Why the reasoner's answer was not used (each one is counted as a fallback).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Fallback {
    Request(RequestFailure),
    Parse(ParseFailure),
}

impl std::fmt::Display for Fallback {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fallback::Request(r) => write!(f, "request failed: {r}"),
            Fallback::Parse(p) => write!(f, "answer unusable: {p}"),
        }
    }
}

impl Fallback {
    /// A short counter name: `timeout`, `http_5xx`, `http_4xx`, `transport`, `bad_body`,
    /// `cache_miss`, `no_decision`, `out_of_set`.
    pub fn kind(&self) -> &'static str {
        match self {
            Fallback::Request(RequestFailure::Timeout) => "timeout",
            Fallback::Request(RequestFailure::Http(c)) if *c >= 500 => "http_5xx",
            Fallback::Request(RequestFailure::Http(_)) => "http_4xx",
            Fallback::Request(RequestFailure::Transport(_)) => "transport",
            Fallback::Request(RequestFailure::BadBody(_)) => "bad_body",
            Fallback::Request(RequestFailure::CacheMiss) => "cache_miss",
            Fallback::Parse(ParseFailure::NoDecision) => "no_decision",
            Fallback::Parse(ParseFailure::OutOfSet(_)) => "out_of_set",
        }
    }
}

/// What the reasoner said, with what a trace needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reply {
    pub outcome: Result<Answer, Fallback>,
    /// The model's text whenever it answered (also when the answer was unusable).
    pub text: Option<String>,
    pub prompt_hash: String,
    pub cached: bool,
    /// The answer ran past `max_tokens` and was cut (counted as `rlmr_truncated`).
    #[serde(default)]
    pub truncated: bool,
}

pub trait Reasoner: Send + Sync {
    /// Row label in tables; simulated reasoners say so.
    fn name(&self) -> String;
    /// Whether it needs `Query::oracle_distances_m` (privileged).
    fn privileged(&self) -> bool {
        false
    }
    /// Whether it reads the image (skip drawing it otherwise).
    fn wants_image(&self) -> bool {
        false
    }
    fn reason(&self, q: &Query) -> Reply;
}

/// A vision-language model behind an OpenAI-compatible server.
pub struct VlmReasoner {
    pub client: ChatClient,
    pub templates: Templates,
}

impl Reasoner for VlmReasoner {
    fn name(&self) -> String {
        format!("vlm:{}", self.client.config.model)
    }
    fn wants_image(&self) -> bool {
        self.client.config.images
    }
    fn reason(&self, q: &Query) -> Reply {
        let (system, user) = prompt::render(&self.templates, &q.prompt);
        let req = ChatRequest {
            system,
            user,
            png: q.png.clone(),
        };
        match self.client.chat(&req) {
            Ok(resp) => Reply {
                outcome: parse_answer(&resp.text, &q.candidates).map_err(Fallback::Parse),
                text: Some(resp.text),
                prompt_hash: resp.request_hash,
                cached: resp.cached,
                truncated: resp.truncated,
            },
            Err(e) => Reply {
                outcome: Err(Fallback::Request(e)),
                text: None,
                prompt_hash: ChatClient::hash(&self.client.body(&req)),
                cached: false,
                truncated: false,
            },
        }
    }
}

/// The right answer among `candidates` given each one's geodesic distance to the goal
/// (`stop`: the current position's): `stop` when the agent is within the success distance
/// and `stop` is a candidate, else the candidate closest to the goal. The simulated reasoner
/// answers with it, and `clash export sft` keeps the large model's answers that match it.
pub fn oracle_best(candidates: &[Slot], distances_m: &[f64], success_distance_m: f64) -> usize {
    candidates
        .iter()
        .zip(distances_m)
        .enumerate()
        .map(|(i, (slot, &dist))| (i, oracle_key(slot, dist, success_distance_m)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|x| x.0)
        .unwrap_or(0)
}

/// What the oracle ranks a candidate by: its distance to the goal, STOP's as −1 m within the
/// success distance and as unreachable outside it.
fn oracle_key(slot: &Slot, distance_m: f64, success_distance_m: f64) -> f64 {
    match slot {
        Slot::Stop if distance_m <= success_distance_m => -1.0,
        Slot::Stop => f64::INFINITY,
        Slot::Ghost(_) => distance_m,
    }
}

/// The goal-distance margin of a query: how much farther the oracle's second-best candidate
/// is than its best, by [`oracle_best`]'s keys (a `stop` within the success distance counts
/// as −1 m, outside it as unreachable; unreachable candidates are left out). Infinite when
/// fewer than two candidates are reachable: nothing to confuse.
pub fn oracle_margin(candidates: &[Slot], distances_m: &[f64], success_distance_m: f64) -> f64 {
    let mut keys: Vec<f64> = candidates
        .iter()
        .zip(distances_m)
        .map(|(slot, &d)| oracle_key(slot, d, success_distance_m))
        .filter(|k| k.is_finite())
        .collect();
    keys.sort_by(f64::total_cmp);
    match keys.as_slice() {
        [a, b, ..] => b - a,
        _ => f64::INFINITY,
    }
}

/// A simulated reasoner whose mistakes are not uniform: its error probability falls with the
/// query's goal-distance margin `m` ([`oracle_margin`]) as `err(m) = min(1, c · e^(−m/s))`,
/// so near-ties (the hard steps) are where it errs. `c` is fitted ([`MarginModel::fit`]) so
/// that the mean accuracy over calibration states equals a given `p`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarginModel {
    /// The margin scale `s` (m).
    pub scale_m: f64,
    pub c: f64,
}

impl MarginModel {
    /// The probability of answering right at margin `margin_m`.
    pub fn accuracy(&self, margin_m: f64) -> f64 {
        let m = if margin_m.is_nan() {
            0.0
        } else {
            margin_m.max(0.0)
        };
        1.0 - (self.c * (-m / self.scale_m).exp()).min(1.0)
    }

    /// The `c` whose mean accuracy over `margins` is `p` (bisection: the mean falls
    /// monotonically in `c`); `None` when no `c` reaches it (`p` above what the margins allow
    /// with `c` → 0, i.e. `p` > 1, or the margins are empty).
    pub fn fit(margins: &[f64], p: f64, scale_m: f64) -> Option<Self> {
        if margins.is_empty() || !(0.0..=1.0).contains(&p) || scale_m <= 0.0 {
            return None;
        }
        let mean = |c: f64| {
            let m = MarginModel { scale_m, c };
            margins.iter().map(|&x| m.accuracy(x)).sum::<f64>() / margins.len() as f64
        };
        // mean(0) = 1; grow the upper end until the mean is at or below p.
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        while mean(hi) > p {
            hi *= 2.0;
            if hi > 1e12 {
                return None;
            }
        }
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if mean(mid) > p {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Some(MarginModel {
            scale_m,
            c: 0.5 * (lo + hi),
        })
    }
}

/// A stand-in for a VLM on the built-in world only: with probability `p_correct` it picks
/// the candidate geodesically closest to the goal (`stop` when the agent is within the
/// success distance and `stop` is in the set), else a uniformly random other member of the
/// set. It reads the simulator's distances, so it is privileged: its name says `simulated`.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedReasoner {
    pub p_correct: f64,
    pub confidence: f64,
    pub success_distance_m: f64,
    /// With a margin model, the chance of the right answer is `margin.accuracy(m)` at each
    /// query instead of `p_correct` (which then names the mean it was fitted to).
    pub margin: Option<MarginModel>,
}

impl Default for SimulatedReasoner {
    fn default() -> Self {
        Self {
            p_correct: 0.8,
            confidence: 0.8,
            success_distance_m: 3.0,
            margin: None,
        }
    }
}

impl Reasoner for SimulatedReasoner {
    fn name(&self) -> String {
        match &self.margin {
            None => format!("simulated-oracle(p={})", self.p_correct),
            Some(m) => format!(
                "simulated-oracle-margin(p={}, s={} m)",
                self.p_correct, m.scale_m
            ),
        }
    }
    fn privileged(&self) -> bool {
        true
    }
    fn reason(&self, q: &Query) -> Reply {
        let hash = format!("simulated-{:016x}", q.seed);
        let Some(d) = &q.oracle_distances_m else {
            return Reply {
                outcome: Err(Fallback::Parse(ParseFailure::NoDecision)),
                text: None,
                prompt_hash: hash,
                cached: false,
                truncated: false,
            };
        };
        let best = oracle_best(&q.candidates, d, self.success_distance_m);
        let p_right = match &self.margin {
            Some(m) => m.accuracy(oracle_margin(&q.candidates, d, self.success_distance_m)),
            None => self.p_correct,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(q.seed);
        let pick = if q.candidates.len() < 2 || rng.gen::<f64>() < p_right {
            best
        } else {
            let k = rng.gen_range(0..q.candidates.len() - 1);
            if k >= best {
                k + 1
            } else {
                k
            }
        };
        let decision = q.candidates.get(pick).cloned().unwrap_or(Slot::Stop);
        let raw = format!(
            "{{\"decision\": \"{decision}\", \"confidence\": {}, \"reason\": \"simulated: geodesic oracle with p = {}\"}}",
            self.confidence, self.p_correct
        );
        Reply {
            text: Some(raw.clone()),
            outcome: Ok(Answer {
                raw,
                decision,
                confidence: self.confidence,
                reason: "simulated".into(),
            }),
            prompt_hash: hash,
            cached: false,
            truncated: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_margin_model_keeps_the_mean_accuracy_and_errs_on_near_ties() {
        // Margins from near-ties to clear choices.
        let margins: Vec<f64> = (0..500).map(|i| (i % 50) as f64 * 0.1).collect();
        for p in [0.5, 0.8, 0.95] {
            let m = MarginModel::fit(&margins, p, 1.0).expect("fits");
            let mean = margins.iter().map(|&x| m.accuracy(x)).sum::<f64>() / 500.0;
            assert!((mean - p).abs() < 1e-9, "{p}: {mean}");
            assert!(m.accuracy(0.0) < p && m.accuracy(4.9) > p);
        }
        assert!(MarginModel::fit(&[], 0.8, 1.0).is_none());
    }

    #[test]
    fn the_margin_is_between_the_oracles_best_two() {
        let ids: Vec<Slot> = ["stop", "g0", "g1"]
            .map(|s| s.parse().expect("slot id"))
            .to_vec();
        // Not within 3 m: stop is out; the ghosts at 4 and 6.5 m differ by 2.5 m.
        assert_eq!(oracle_margin(&ids, &[5.0, 4.0, 6.5], 3.0), 2.5);
        // Within 3 m: stop counts as −1 m, the nearest ghost at 2 m.
        assert_eq!(oracle_margin(&ids, &[2.5, 2.0, 6.0], 3.0), 3.0);
        assert_eq!(
            oracle_margin(&ids[..2], &[5.0, f64::INFINITY], 3.0),
            f64::INFINITY
        );
    }
}
