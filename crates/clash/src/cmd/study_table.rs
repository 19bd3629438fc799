//! The rows and the table of `clash study ucm`.

use super::study_plan::Planned;
use crate::job::Evaluated;
use clash_agent::AgentKind;
use serde::Serialize;
use std::path::PathBuf;

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct StudyRow {
    pub index: usize,
    pub method: String,
    /// The large reasoner (`simulated-oracle(p=…)` for the privileged stand-in), `–` for RSMP.
    pub reasoner: String,
    pub tau: Option<f64>,
    pub epsilon: Option<f64>,
    pub run: PathBuf,
    pub episodes: usize,
    pub osr: Option<f64>,
    pub sr: Option<f64>,
    pub spl: Option<f64>,
    pub ndtw: Option<f64>,
    pub ne: Option<f64>,
    /// Share of decision steps that asked the large model.
    pub rlmr_call_rate: f64,
    /// Requests per episode (the arbiter sends two when the models disagree).
    pub requests_per_episode: f64,
    /// Share of decision steps whose final choice differs from RSMP's argmax.
    pub override_rate: f64,
    pub fallbacks: f64,
    pub wall_time_s: f64,
}

pub(crate) fn row_of(
    index: usize,
    p: &Planned,
    reasoner: &str,
    run: PathBuf,
    e: &Evaluated,
) -> StudyRow {
    let s = &e.summary;
    let t = &s.agent_totals;
    let get = |k: &str| t.get(k).copied().unwrap_or(0.0);
    let decisions = get("decisions");
    let per = |x: f64, n: f64| if n > 0.0 { x / n } else { 0.0 };
    StudyRow {
        index,
        method: p.method.clone(),
        reasoner: if p.agent == AgentKind::Rsmp {
            "–".into()
        } else {
            reasoner.to_string()
        },
        tau: p.tau,
        epsilon: p.epsilon,
        run,
        episodes: s.episodes,
        osr: s.get("osr"),
        sr: s.get("sr"),
        spl: s.get("spl"),
        ndtw: s.get("ndtw"),
        ne: s.get("ne"),
        rlmr_call_rate: s.rlmr_call_rate.unwrap_or(0.0),
        requests_per_episode: per(get("rlmr_requests"), s.episodes as f64),
        override_rate: per(get("rlmr_overrides"), decisions),
        fallbacks: get("fallbacks"),
        wall_time_s: e.wall_time_s,
    }
}

/// The table, each row labelled with its reasoner (simulated ones say so).
pub fn table(rows: &[StudyRow], split: &str) -> String {
    let pct = |v: Option<f64>| v.map_or("–".into(), |x| format!("{:.1}", 100.0 * x));
    let mut s = format!(
        "| # | method ({split}) | OSR↑ | SR↑ | SPL↑ | nDTW↑ | NE↓ (m) | LLM call rate | requests / episode | overrides | fallbacks |\n|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    );
    for r in rows {
        let label = if r.reasoner == "–" {
            r.method.clone()
        } else {
            format!("{} · {}", r.method, r.reasoner)
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.1} % | {:.2} | {:.1} % | {} |\n",
            r.index,
            label,
            pct(r.osr),
            pct(r.sr),
            pct(r.spl),
            pct(r.ndtw),
            r.ne.map_or("–".into(), |x| format!("{x:.2}")),
            100.0 * r.rlmr_call_rate,
            r.requests_per_episode,
            100.0 * r.override_rate,
            r.fallbacks,
        ));
    }
    s
}
