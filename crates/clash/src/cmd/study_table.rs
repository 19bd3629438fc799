//! The rows and the table of `clash study ucm`.

use super::study_plan::Planned;
use crate::job::Evaluated;
use clash_agent::AgentKind;
use clash_core::Counter;
pub use clash_eval::study::{Paired, StudyRow};
use clash_eval::MeasureId;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// A share as a percentage with one decimal, `–` when absent.
fn pct(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{:.1}", 100.0 * x))
}

/// Which episodes of a row's run succeeded (`sr` ≥ ½), by id.
pub(crate) fn successes(run: &std::path::Path) -> anyhow::Result<BTreeMap<u64, bool>> {
    let read = clash_eval::read_run_records(&run.join(clash_eval::RunDir::EPISODES))?;
    Ok(read
        .records
        .iter()
        .map(|r| {
            let sr = r.measure(MeasureId::Sr).unwrap_or(0.0);
            (r.episode_id, sr >= 0.5)
        })
        .collect())
}

/// At each target call rate, conformal against every other trigger there and against the
/// two endpoints (RSMP alone, RLMR-direct): the paper's claims, tested.
pub(crate) fn paired_tests(rows: &[StudyRow], wins: &[BTreeMap<u64, bool>]) -> Vec<Paired> {
    let mut out = Vec::new();
    let find = |trigger: &str, rate: Option<f64>| {
        rows.iter().position(|r| {
            r.trigger.as_deref() == Some(trigger) && (rate.is_none() || r.target_call_rate == rate)
        })
    };
    let mut rates: Vec<f64> = rows
        .iter()
        .filter(|r| !matches!(r.trigger.as_deref(), None | Some("never") | Some("always")))
        .filter_map(|r| r.target_call_rate)
        .collect();
    rates.sort_by(f64::total_cmp);
    rates.dedup();
    for rate in rates {
        let Some(cp) = find("conformal", Some(rate)) else {
            continue;
        };
        let others = rows
            .iter()
            .enumerate()
            .filter(|(i, r)| *i != cp && r.target_call_rate == Some(rate) && r.trigger.is_some())
            .map(|(i, _)| i)
            .chain(find("never", None))
            .chain(find("always", None));
        for o in others {
            let (only_a, only_b, _) = clash_eval::stats::paired_counts(&wins[cp], &wins[o]);
            out.push(Paired {
                target_call_rate: rate,
                a: rows[cp].method.clone(),
                b: rows[o].method.clone(),
                sr_a: rows[cp].sr,
                sr_b: rows[o].sr,
                only_a,
                only_b,
                p_value: clash_eval::stats::mcnemar_exact(only_a, only_b),
            });
        }
    }
    out
}

/// The equal-cost table: the endpoints, then each target rate's triggers, SR with its
/// interval, and the rate reached against the target.
pub fn rates_table(rows: &[StudyRow], split: &str) -> String {
    let mut s = format!(
        "| trigger ({split}) | target call rate | on calibration states | reached | SR↑ [95 % CI] | SPL↑ | nDTW↑ | requests / episode |\n|---|---:|---:|---:|---|---:|---:|---:|\n"
    );
    let mut curve: Vec<&StudyRow> = rows.iter().filter(|r| r.trigger.is_some()).collect();
    curve.sort_by(|a, b| {
        let key = |r: &StudyRow| r.target_call_rate.unwrap_or(0.0);
        key(a).total_cmp(&key(b))
    });
    for r in curve {
        let label = match r.trigger.as_deref() {
            Some("never") => "never ask (RSMP alone)".to_string(),
            Some("always") => format!("always ask (RLMR decides) · {}", r.reasoner),
            Some(t) => format!("{t} · {}", r.reasoner),
            None => r.method.clone(),
        };
        s.push_str(&format!(
            "| {label} | {} | {} | {:.1} % | {} [{:.1}, {:.1}] | {} | {} | {:.2} |\n",
            pct(r.target_call_rate),
            pct(r.calibration_call_rate),
            100.0 * r.call_rate,
            pct(r.sr),
            100.0 * r.sr_ci95.0,
            100.0 * r.sr_ci95.1,
            pct(r.spl),
            pct(r.ndtw),
            r.requests_per_episode,
        ));
    }
    s
}

/// The paired tests as a table.
pub fn paired_table(tests: &[Paired]) -> String {
    let mut s = String::from(
        "| call rate | A | B | SR A | SR B | only A | only B | exact McNemar p |\n|---:|---|---|---:|---:|---:|---:|---:|\n",
    );
    for t in tests {
        s.push_str(&format!(
            "| {:.0} % | {} | {} | {} | {} | {} | {} | {:.4} |\n",
            100.0 * t.target_call_rate,
            t.a,
            t.b,
            pct(t.sr_a),
            pct(t.sr_b),
            t.only_a,
            t.only_b,
            t.p_value
        ));
    }
    s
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
    let decisions = t.get(Counter::Decisions);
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
        osr: s.get(MeasureId::Osr),
        sr: s.get(MeasureId::Sr),
        spl: s.get(MeasureId::Spl),
        ndtw: s.get(MeasureId::Ndtw),
        ne: s.get(MeasureId::Ne),
        rlmr_call_rate: s.rlmr_call_rate.unwrap_or(0.0),
        requests_per_episode: per(t.get(Counter::RlmrRequests), s.episodes as f64),
        override_rate: per(t.get(Counter::RlmrOverrides), decisions),
        fallbacks: t.get(Counter::Fallbacks),
        wall_time_s: e.wall_time_s,
        trigger: p.trigger.clone(),
        target_call_rate: p.target_call_rate,
        calibration_call_rate: p.calibration_call_rate,
        call_rate: s.rlmr_call_rate.unwrap_or(0.0),
        successes: 0,
        sr_ci95: (0.0, 1.0),
        strategy: Some(p.strategy.clone()),
    }
}

/// The table, each row labelled with its reasoner (simulated ones say so).
pub fn table(rows: &[StudyRow], split: &str) -> String {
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
