//! The run's `index.html`: run settings, metrics, the success-distance sweep, the episodes.

use crate::html::{esc, fmt_opt, line_plot, page};
use crate::run::{EpisodeRow, RunData};
use std::fmt::Write as _;

/// The run's index page: its settings, what it lacks, the metrics and the sweep, the share
/// of decisions that asked the large model, and the episode table.
pub(crate) fn index_html(data: &RunData, rows: &[EpisodeRow], notes: &[String]) -> String {
    let mut b = String::new();
    let agent = data.run.as_ref().map_or("?", |r| r.agent.as_str());
    let _ = write!(
        b,
        "<h1>clash run: {} on {}</h1>",
        esc(&data.summary.agent),
        esc(&data.summary.split)
    );
    if !data.lacks.is_empty() || !notes.is_empty() {
        b.push_str("<div class=\"lacks\"><b>This run lacks:</b><ul>");
        for l in data.lacks.iter().chain(notes) {
            let _ = write!(b, "<li>{}</li>", esc(l));
        }
        b.push_str("</ul></div>");
    }
    b.push_str("<h2>Run</h2><table class=\"kv\">");
    for (k, v) in data.run.as_ref().map(run_settings).unwrap_or_default() {
        let _ = write!(b, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
    }
    b.push_str("</table>");
    b.push_str(&metrics(data));
    if let Some(t) = &data.trace {
        let asked: usize = t.values().flatten().filter(|s| s.asked).count();
        let all: usize = t.values().map(Vec::len).sum();
        let _ = write!(
            b,
            "<p>Decisions: {all}; the large model was asked at {asked} ({:.1} %).</p>",
            100.0 * asked as f64 / all.max(1) as f64
        );
    }
    b.push_str(&episode_table(rows));
    page(&format!("clash report: {agent}"), "", &b)
}

/// The metrics table and the plot of SR, OSR and SPL against the success distance.
fn metrics(data: &RunData) -> String {
    let mut b = String::new();
    b.push_str("<h2>Metrics</h2><table class=\"metrics\"><tr>");
    let keys = [
        ("episodes", "episodes"),
        ("tl", "TL"),
        ("ne", "NE"),
        ("osr", "OSR"),
        ("sr", "SR"),
        ("spl", "SPL"),
        ("ndtw", "nDTW"),
        ("sdtw", "SDTW"),
        ("collisions", "collisions"),
    ];
    for (_, name) in keys {
        let _ = write!(b, "<th>{name}</th>");
    }
    b.push_str("</tr><tr>");
    for (k, _) in keys {
        let v = match k {
            "episodes" => Some(data.summary.episodes as f64),
            _ => data.summary.means.get(k).copied().flatten(),
        };
        let cell = match v {
            Some(x) if k == "episodes" => format!("{x}"),
            Some(x) if ["osr", "sr", "spl", "ndtw", "sdtw"].contains(&k) => {
                format!("{:.1}", 100.0 * x)
            }
            Some(x) => format!("{x:.2}"),
            None => "—".into(),
        };
        let _ = write!(b, "<td>{cell}</td>");
    }
    b.push_str("</tr></table>");
    let sweep = &data.summary.sweep;
    if !sweep.is_empty() {
        let get = |value: fn(&clash_eval::report::SweepRow) -> Option<f64>| -> Vec<(f64, f64)> {
            sweep
                .iter()
                .filter_map(|s| Some((s.success_distance, value(s)?)))
                .collect()
        };
        b.push_str(&line_plot(
            "SR, OSR, SPL vs success distance",
            "success distance (m)",
            &[
                ("SR", get(|s| s.sr)),
                ("OSR", get(|s| s.osr)),
                ("SPL", get(|s| s.spl)),
            ],
        ));
    }
    b
}

/// The episode table: sortable by any column, filtered by success.
fn episode_table(rows: &[EpisodeRow]) -> String {
    let mut b = String::new();
    b.push_str(
        "<h2>Episodes</h2><p><label>Show <select id=\"filter\"><option value=\"all\">all</option>\
         <option value=\"success\">successes</option><option value=\"failure\">failures</option>\
         </select></label> <span id=\"shown\"></span> · click a column to sort</p>\
         <table id=\"episodes\" class=\"sortable\"><thead><tr>",
    );
    for (k, name) in [
        ("num", "episode"),
        ("num", "SR"),
        ("num", "SPL"),
        ("num", "NE"),
        ("num", "nDTW"),
        ("num", "steps"),
        ("num", "collisions"),
        ("num", "LLM calls"),
    ] {
        let _ = write!(b, "<th data-type=\"{k}\">{name}</th>");
    }
    b.push_str("</tr></thead><tbody>");
    for r in rows {
        let _ = write!(
            b,
            "<tr data-success=\"{}\"><td data-v=\"{id}\"><a href=\"episodes/{id}.html\">{id}</a></td>\
             <td data-v=\"{}\">{:.0}</td><td data-v=\"{}\">{:.3}</td><td data-v=\"{}\">{:.2}</td>\
             <td data-v=\"{}\">{:.3}</td><td data-v=\"{}\">{:.0}</td><td data-v=\"{}\">{:.0}</td>\
             <td data-v=\"{}\">{}</td></tr>",
            r.sr >= 0.5,
            r.sr,
            r.sr,
            r.spl,
            r.spl,
            r.ne,
            r.ne,
            r.ndtw,
            r.ndtw,
            r.steps,
            r.steps,
            r.collisions,
            r.collisions,
            r.llm_calls.map_or(-1.0, |v| v as f64),
            fmt_opt(r.llm_calls),
            id = r.id
        );
    }
    b.push_str("</tbody></table>");
    b
}

/// run.json's settings as the run table lists them: the manifest's fields, then each option
/// the run set.
fn run_settings(r: &clash_eval::RunManifest) -> Vec<(&'static str, String)> {
    let mut rows = vec![
        ("split", r.split.clone()),
        ("agent", r.agent.clone()),
        ("data", r.data.clone()),
        ("limit", r.limit.map_or("none".into(), |n| n.to_string())),
        (
            "shard",
            r.shard.map_or("none".into(), |(i, n)| format!("{i}/{n}")),
        ),
        ("success_distance", r.success_distance.to_string()),
        ("max_steps", r.max_steps.to_string()),
        ("seed", r.seed.to_string()),
    ];
    rows.extend(
        r.options
            .entries()
            .into_iter()
            .filter_map(|(k, v)| Some((k, v?))),
    );
    rows
}
