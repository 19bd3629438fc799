//! Summaries and tables.

use crate::measures::MeasureId;
use crate::runner::EpisodeRecord;
use clash_core::{Counter, Counters};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One row of the success-distance sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    pub success_distance: f64,
    /// Null when the run has no episodes or an episode lacks the distances.
    pub sr: Option<f64>,
    pub osr: Option<f64>,
    pub spl: Option<f64>,
}

/// The means over a run's episodes. Rates are fractions in [0, 1].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub split: String,
    pub agent: String,
    /// Episodes measured: every mean below is over exactly these.
    pub episodes: usize,
    /// Episodes the run was asked for (the split after --limit and --shard); more than
    /// `episodes` when some failed or the run was cut short.
    #[serde(default)]
    pub planned_episodes: usize,
    /// Episodes that failed in the last invocation (not written; a rerun retries them).
    #[serde(default)]
    pub failed_episodes: usize,
    /// `episodes == planned_episodes`: the summary covers the whole run.
    #[serde(default)]
    pub complete: bool,
    pub success_distance: f64,
    /// Mean of every measure over all `episodes`; null when any episode lacks it (then
    /// `missing` counts the episodes without it), never a mean over a subset.
    #[serde(flatten)]
    pub means: BTreeMap<String, Option<f64>>,
    /// Measures some episodes lack, with how many lack them (e.g. `ndtw` without a gt file).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub missing: BTreeMap<String, usize>,
    /// SR, OSR and SPL at success distances 1.0, 1.5, …, 3.0 m.
    pub sweep: Vec<SweepRow>,
    /// Share of decision steps that asked the large model (agents that have one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rlmr_call_rate: Option<f64>,
    /// The agent's counters summed over the episodes (decisions, rlmr_calls, fallbacks, …).
    #[serde(default, skip_serializing_if = "Counters::is_empty")]
    pub agent_totals: Counters,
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
        let mut missing = BTreeMap::new();
        let means = names
            .into_iter()
            .map(|name| {
                let vals: Vec<f64> = recs
                    .iter()
                    .filter_map(|r| r.measures.get(&name).copied().flatten())
                    .collect();
                let lacking = recs.len() - vals.len();
                if lacking > 0 {
                    missing.insert(name.clone(), lacking);
                }
                let mean = (lacking == 0 && !vals.is_empty())
                    .then(|| vals.iter().sum::<f64>() / vals.len() as f64);
                (name, mean)
            })
            .collect();
        let sweep = SWEEP
            .iter()
            .map(|&sd| {
                let mut sr = 0.0;
                let mut osr = 0.0;
                let mut spl = 0.0;
                let mut measurable = !recs.is_empty();
                for r in &recs {
                    let get = |id| r.measure(id);
                    match (
                        get(MeasureId::Ne),
                        get(MeasureId::OracleNe),
                        r.d0,
                        get(MeasureId::Tl),
                    ) {
                        (Some(ne), Some(one), Some(d0), Some(tl)) => {
                            let s = if r.stopped && ne <= sd { 1.0 } else { 0.0 };
                            sr += s;
                            osr += if one <= sd { 1.0 } else { 0.0 };
                            let den = d0.max(tl);
                            spl += if den > 0.0 { s * d0 / den } else { s };
                        }
                        _ => measurable = false,
                    }
                }
                let n = recs.len() as f64;
                let mean = |x: f64| measurable.then_some(x / n);
                SweepRow {
                    success_distance: sd,
                    sr: mean(sr),
                    osr: mean(osr),
                    spl: mean(spl),
                }
            })
            .collect();
        let mut agent_totals = Counters::default();
        for r in &recs {
            agent_totals.add(&r.agent_stats);
        }
        let rlmr_call_rate = agent_totals.has(Counter::RlmrCalls).then(|| {
            let d = agent_totals.get(Counter::Decisions);
            if d > 0.0 {
                agent_totals.get(Counter::RlmrCalls) / d
            } else {
                0.0
            }
        });
        Self {
            split: split.into(),
            agent: agent.into(),
            episodes: recs.len(),
            planned_episodes: recs.len(),
            failed_episodes: 0,
            complete: true,
            success_distance,
            means,
            missing,
            sweep,
            rlmr_call_rate,
            agent_totals,
        }
    }

    /// Record how many episodes the run was asked for and how many failed now.
    pub fn with_plan(mut self, planned: usize, failed: usize) -> Self {
        self.planned_episodes = planned;
        self.failed_episodes = failed;
        self.complete = self.episodes == planned && failed == 0;
        self
    }

    /// The mean of a registered measure; `None` when an episode lacks it.
    pub fn get(&self, id: MeasureId) -> Option<f64> {
        self.means.get(id.name()).copied().flatten()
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
            if r.planned_episodes > r.episodes {
                format!("{} of {}", r.episodes, r.planned_episodes)
            } else {
                r.episodes.to_string()
            },
            f(r.get(MeasureId::Tl), false),
            f(r.get(MeasureId::Ne), false),
            f(r.get(MeasureId::Osr), true),
            f(r.get(MeasureId::Sr), true),
            f(r.get(MeasureId::Spl), true),
            f(r.get(MeasureId::Ndtw), true),
            f(r.get(MeasureId::Sdtw), true),
            f(r.get(MeasureId::Steps), false),
            f(r.get(MeasureId::Collisions), false),
        ));
    }
    s
}

/// The success-distance sweep as a markdown table.
pub fn sweep_table(s: &Summary) -> String {
    let mut out =
        String::from("| success distance (m) | SR↑ | OSR↑ | SPL↑ |\n|---:|---:|---:|---:|\n");
    for r in &s.sweep {
        let pct = |v: Option<f64>| v.map_or("–".to_string(), |x| format!("{:.1}", 100.0 * x));
        out.push_str(&format!(
            "| {:.1} | {} | {} | {} |\n",
            r.success_distance,
            pct(r.sr),
            pct(r.osr),
            pct(r.spl)
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(id: u64, sr: f64, ndtw: Option<f64>) -> EpisodeRecord {
        let mut measures = BTreeMap::new();
        for (k, v) in [
            ("ne", Some(1.0)),
            ("oracle_ne", Some(0.5)),
            ("tl", Some(4.0)),
            ("sr", Some(sr)),
            ("ndtw", ndtw),
        ] {
            measures.insert(k.to_string(), v);
        }
        EpisodeRecord {
            episode_id: id,
            trajectory_id: id,
            scene_id: "clash/x/x.json".into(),
            measures,
            d0: Some(4.0),
            stopped: true,
            trajectory: vec![],
            wall_time_s: 0.0,
            agent_stats: Counters::default(),
        }
    }

    #[test]
    fn no_episodes_give_null_rates_not_zero() {
        let s = Summary::from_records("val_unseen", "rsmp", 3.0, &[]).with_plan(6, 6);
        assert_eq!(s.episodes, 0);
        assert!(!s.complete);
        assert!(s.sweep.iter().all(|r| r.sr.is_none() && r.spl.is_none()));
        assert!(sweep_table(&s).contains("| 3.0 | – | – | – |"));
        assert!(markdown_table(&[&s]).contains("| 0 of 6 |"));
    }

    #[test]
    fn a_mean_is_over_every_counted_episode_or_null() {
        let recs = [record(1, 1.0, Some(0.5)), record(2, 0.0, None)];
        let s = Summary::from_records("val_unseen", "rsmp", 3.0, &recs).with_plan(2, 0);
        assert_eq!(s.get(MeasureId::Sr), Some(0.5));
        assert_eq!(s.get(MeasureId::Ndtw), None, "a mean over 1 of 2 episodes");
        assert_eq!(s.missing.get("ndtw"), Some(&1));
        assert!(s.complete);
        assert_eq!(s.sweep[4].sr, Some(1.0));
    }
}
