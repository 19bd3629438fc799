//! Summaries and tables.

use crate::runner::EpisodeRecord;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One row of the success-distance sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    pub success_distance: f64,
    pub sr: f64,
    pub osr: f64,
    pub spl: f64,
}

/// The means over a run's episodes. Rates are fractions in [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub split: String,
    pub agent: String,
    pub episodes: usize,
    pub success_distance: f64,
    /// Mean of every measure over the episodes that have it (null when none has).
    #[serde(flatten)]
    pub means: BTreeMap<String, Option<f64>>,
    /// SR, OSR and SPL at success distances 1.0, 1.5, …, 3.0 m.
    pub sweep: Vec<SweepRow>,
    /// Share of decision steps that asked the large model (agents that have one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_call_rate: Option<f64>,
    /// The agent's counters summed over the episodes (decisions, rlmr_calls, fallbacks, …).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub agent_totals: BTreeMap<String, f64>,
}

/// Success distances of the sweep.
pub const SWEEP: [f64; 5] = [1.0, 1.5, 2.0, 2.5, 3.0];

impl Summary {
    /// Summarise records (any order: they are sorted by episode id first, so sums are taken
    /// in one order and the result does not depend on threads or finishing order).
    pub fn from_records(
        split: &str,
        agent: &str,
        success_distance: f64,
        records: &[EpisodeRecord],
    ) -> Self {
        let mut recs: Vec<&EpisodeRecord> = records.iter().collect();
        recs.sort_by_key(|r| r.episode_id);
        let mut names: Vec<String> = Vec::new();
        for r in &recs {
            for k in r.measures.keys() {
                if !names.contains(k) {
                    names.push(k.clone());
                }
            }
        }
        let means = names
            .into_iter()
            .map(|name| {
                let vals: Vec<f64> = recs
                    .iter()
                    .filter_map(|r| r.measures.get(&name).copied().flatten())
                    .collect();
                let mean = (!vals.is_empty()).then(|| vals.iter().sum::<f64>() / vals.len() as f64);
                (name, mean)
            })
            .collect();
        let sweep = SWEEP
            .iter()
            .map(|&sd| {
                let n = recs.len().max(1) as f64;
                let mut sr = 0.0;
                let mut osr = 0.0;
                let mut spl = 0.0;
                for r in &recs {
                    let get = |k: &str| r.measures.get(k).copied().flatten();
                    if let (Some(ne), Some(one)) = (get("ne"), get("oracle_ne")) {
                        let s = if r.stopped && ne <= sd { 1.0 } else { 0.0 };
                        sr += s;
                        osr += if one <= sd { 1.0 } else { 0.0 };
                        if let (Some(d0), Some(tl)) = (r.d0, get("tl")) {
                            let den = d0.max(tl);
                            spl += if den > 0.0 { s * d0 / den } else { s };
                        }
                    }
                }
                SweepRow {
                    success_distance: sd,
                    sr: sr / n,
                    osr: osr / n,
                    spl: spl / n,
                }
            })
            .collect();
        let mut agent_totals: BTreeMap<String, f64> = BTreeMap::new();
        for r in &recs {
            for (k, v) in &r.agent_stats {
                *agent_totals.entry(k.clone()).or_default() += v;
            }
        }
        let rlmr_call_rate = agent_totals.get("rlmr_calls").map(|calls| {
            let d = agent_totals.get("decisions").copied().unwrap_or(0.0);
            if d > 0.0 {
                calls / d
            } else {
                0.0
            }
        });
        Self {
            split: split.into(),
            agent: agent.into(),
            episodes: recs.len(),
            success_distance,
            means,
            sweep,
            rlmr_call_rate,
            agent_totals,
        }
    }

    pub fn get(&self, name: &str) -> Option<f64> {
        self.means.get(name).copied().flatten()
    }
}

/// A markdown table, one row per summary: TL, NE, OSR, SR, SPL, nDTW, SDTW (rates in %),
/// steps and collisions.
pub fn markdown_table(rows: &[&Summary]) -> String {
    let mut s = String::from("| agent | split | episodes | TL | NE↓ | OSR↑ | SR↑ | SPL↑ | nDTW↑ | SDTW↑ | steps | collisions |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    let f = |v: Option<f64>, pct: bool| match v {
        Some(x) if pct => format!("{:.1}", 100.0 * x),
        Some(x) => format!("{x:.2}"),
        None => "–".into(),
    };
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.agent,
            r.split,
            r.episodes,
            f(r.get("tl"), false),
            f(r.get("ne"), false),
            f(r.get("osr"), true),
            f(r.get("sr"), true),
            f(r.get("spl"), true),
            f(r.get("ndtw"), true),
            f(r.get("sdtw"), true),
            f(r.get("steps"), false),
            f(r.get("collisions"), false),
        ));
    }
    s
}

/// The success-distance sweep as a markdown table.
pub fn sweep_table(s: &Summary) -> String {
    let mut out =
        String::from("| success distance (m) | SR↑ | OSR↑ | SPL↑ |\n|---:|---:|---:|---:|\n");
    for r in &s.sweep {
        out.push_str(&format!(
            "| {:.1} | {:.1} | {:.1} | {:.1} |\n",
            r.success_distance,
            100.0 * r.sr,
            100.0 * r.osr,
            100.0 * r.spl
        ));
    }
    out
}
