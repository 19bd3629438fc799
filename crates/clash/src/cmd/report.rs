//! `clash report RUN [--out DIR]`: a run as a static site one opens from `file://`.
//!
//! - `index.html`: the run's agent and options (run.json), the metrics table and the
//!   success-distance sweep as a plot (summary.json), and a table of episodes that sorts by
//!   any column and filters success / failure.
//! - `episodes/ID.html`: the instruction, the top-down map (the scene drawn once per scene
//!   into `maps/`, lazily loaded) with the ground-truth path, the agent's trajectory, the
//!   goal and its success radius; for runs with a decision trace (`--agent clash`), a slider
//!   (and the arrow keys) through the decisions, each with RSMP's probabilities over the
//!   candidates, the conformal set, whether the large model was asked and its answer,
//!   α, the fused probabilities, the choice and the low-level actions until the next
//!   decision (read off the trajectory at the decision's pose); where the trace records
//!   them, the agent's pose, the candidates and the topological map (visited nodes, ghosts,
//!   edges) on the map, and the decision's panoramic visual prompt (`--trace-pvp` runs:
//!   hard-linked, or copied, into `pvp/` and loaded only when its decision is shown).
//!
//! What a run lacks (no trace for baseline agents, no dataset to draw the map from) is said
//! on the page and printed, not an error. The JavaScript and CSS are this project's own
//! (`assets/report/`), copied into the site; nothing is fetched.

use anyhow::{bail, Context, Result};
use clash_agent::ucm::TraceStep;
use clash_eval::runner::{EpisodeRecord, TrajectoryPoint};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

const REPORT_JS: &str = include_str!("../../assets/report/report.js");
const REPORT_CSS: &str = include_str!("../../assets/report/report.css");
/// Pixels per metre of the top-down maps.
const MAP_PX_PER_M: f64 = 30.0;

#[derive(clap::Args)]
pub struct Args {
    /// The run directory (`clash eval --out`): run.json, summary.json, episodes.jsonl and,
    /// for the clash agent, trace.jsonl. Or a `clash study` folder (study.json): its table,
    /// SR and LLM call rate against τ, and a report of each row's run.
    run: PathBuf,
    /// Where to write the site (default: RUN/report).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The dataset the run used (default: run.json's `data`), for maps and instructions.
    #[arg(long)]
    data: Option<PathBuf>,
    /// With --gif: the episode to animate.
    #[arg(long, requires = "gif")]
    episode: Option<u64>,
    /// Write an animated GIF of --episode (for slides): the top-down map with the
    /// ground-truth path and the goal, the trajectory growing one frame per decision (per
    /// 4 actions for runs without a trace). Writes only the GIF, not the site.
    #[arg(long, requires = "episode")]
    gif: Option<PathBuf>,
}

/// An episode of episodes.jsonl ([`EpisodeRecord`], read by the runner's own reader) as the
/// report shows it: the measures it tabulates (NaN where the record has none).
#[derive(Debug, Clone)]
pub(crate) struct EpisodeLine {
    pub episode_id: u64,
    pub scene_id: String,
    pub sr: f64,
    pub spl: f64,
    pub ne: f64,
    pub osr: f64,
    pub ndtw: f64,
    pub tl: f64,
    pub steps: f64,
    pub collisions: f64,
    pub trajectory: Vec<TrajectoryPoint>,
}

impl From<EpisodeRecord> for EpisodeLine {
    fn from(r: EpisodeRecord) -> Self {
        let m = |k: &str| r.measures.get(k).copied().flatten().unwrap_or(f64::NAN);
        Self {
            episode_id: r.episode_id,
            sr: m("sr"),
            spl: m("spl"),
            ne: m("ne"),
            osr: m("osr"),
            ndtw: m("ndtw"),
            tl: m("tl"),
            steps: m("steps"),
            collisions: m("collisions"),
            scene_id: r.scene_id,
            trajectory: r.trajectory,
        }
    }
}

/// The trajectory index of each decision (the first point at or after the previous
/// decision's within 1 cm of its recorded pose), `None` where the trace has no pose.
pub(crate) fn decision_indices(e: &EpisodeLine, steps: &[TraceStep]) -> Vec<Option<usize>> {
    let n = e.trajectory.len();
    let mut from = 0;
    steps
        .iter()
        .map(|d| {
            let p = d.pose?;
            let k = (from..n).find(|&k| {
                let q = e.trajectory[k].position;
                (q[0] - p[0]).hypot(q[2] - p[1]) < 0.01
            })?;
            from = k;
            Some(k)
        })
        .collect()
}

/// The low-level actions between trajectory points `from` and `to`, read off the
/// trajectory: a turn changes the heading (left = counter-clockwise), FORWARD the position
/// (a FORWARD that moved nothing was blocked), STOP is flagged.
pub(crate) fn actions_between(t: &[TrajectoryPoint], from: usize, to: usize) -> Vec<&'static str> {
    let to = to.min(t.len().saturating_sub(1));
    (from..to)
        .map(|k| {
            let (a, b) = (&t[k], &t[k + 1]);
            let turn = clash_core::wrap_angle_rad(b.heading - a.heading);
            let moved = (b.position[0] - a.position[0]).hypot(b.position[2] - a.position[2]);
            if b.stop {
                "STOP"
            } else if turn > 1e-6 {
                "LEFT"
            } else if turn < -1e-6 {
                "RIGHT"
            } else if moved > 1e-6 {
                "FORWARD"
            } else {
                "FORWARD (blocked)"
            }
        })
        .collect()
}

/// Everything the site is made from.
pub(crate) struct RunData {
    /// The run directory (the decisions' visual prompts are read from under it).
    pub dir: PathBuf,
    pub run: Value,
    pub summary: Value,
    pub episodes: Vec<EpisodeLine>,
    /// Decision steps per episode, when the run has a trace.
    pub trace: Option<BTreeMap<u64, Vec<TraceStep>>>,
    /// What the run does not have, in words (shown on the pages).
    pub lacks: Vec<String>,
}

/// The row of the episode table.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EpisodeRow {
    pub id: u64,
    pub sr: f64,
    pub spl: f64,
    pub ne: f64,
    pub ndtw: f64,
    pub steps: f64,
    pub collisions: f64,
    /// Decisions where the large model was asked; `None` without a trace.
    pub llm_calls: Option<usize>,
    pub decisions: Option<usize>,
}

fn read_json(path: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))
}

/// Read a run directory. summary.json and episodes.jsonl are required; run.json and
/// trace.jsonl are optional (their absence is listed in `lacks`).
pub(crate) fn load_run(dir: &Path) -> Result<RunData> {
    if !dir.is_dir() {
        bail!("{} is not a run directory", dir.display());
    }
    let mut lacks = Vec::new();
    let run = match dir.join("run.json") {
        p if p.is_file() => read_json(&p)?,
        _ => {
            lacks.push("run.json (agent and options unknown)".to_string());
            Value::Null
        }
    };
    let summary = read_json(&dir.join("summary.json"))?;
    let path = dir.join("episodes.jsonl");
    if !path.is_file() {
        bail!("{} not found: not a finished run", path.display());
    }
    let read = clash_eval::read_run_records(&path)?;
    if !read.duplicates.is_empty() {
        bail!(
            "{} has {} episodes more than once (ids {}): resume the run with its command first (it keeps one line of each and rewrites summary.json)",
            path.display(),
            read.duplicates.len(),
            clash_eval::runner::id_list(&read.duplicates)
        );
    }
    let mut episodes: Vec<EpisodeLine> = read.records.into_iter().map(EpisodeLine::from).collect();
    episodes.sort_by_key(|e| e.episode_id);
    let path = dir.join("trace.jsonl");
    let trace = if path.is_file() {
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let mut by: BTreeMap<u64, Vec<TraceStep>> = BTreeMap::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let s: TraceStep = serde_json::from_str(line).with_context(|| {
                format!("{} line {}: not a decision record", path.display(), i + 1)
            })?;
            by.entry(s.episode_id).or_default().push(s);
        }
        for steps in by.values_mut() {
            steps.sort_by_key(|s| s.step);
        }
        Some(by)
    } else {
        lacks.push(format!(
            "trace.jsonl: the {} agent records no decision trace (only `--agent clash` does), so there are no per-decision probabilities",
            run["agent"].as_str().unwrap_or("run's")
        ));
        None
    };
    Ok(RunData {
        dir: dir.to_path_buf(),
        run,
        summary,
        episodes,
        trace,
        lacks,
    })
}

/// The episode table's rows (episode order).
pub(crate) fn episode_rows(data: &RunData) -> Vec<EpisodeRow> {
    data.episodes
        .iter()
        .map(|e| {
            let steps = data.trace.as_ref().map(|t| t.get(&e.episode_id));
            EpisodeRow {
                id: e.episode_id,
                sr: e.sr,
                spl: e.spl,
                ne: e.ne,
                ndtw: e.ndtw,
                steps: e.steps,
                collisions: e.collisions,
                llm_calls: steps.map(|s| s.map_or(0, |s| s.iter().filter(|d| d.asked).count())),
                decisions: steps.map(|s| s.map_or(0, |s| s.len())),
            }
        })
        .collect()
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// JSON for a `<script type="application/json">` block (no `</script>` inside).
fn script_json(v: &Value) -> String {
    v.to_string().replace("</", "<\\/")
}

fn page(title: &str, root: &str, body: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title>\
         <link rel=\"icon\" href=\"data:,\"><link rel=\"stylesheet\" href=\"{root}report.css\"></head>\
         <body>\n{body}\n<script src=\"{root}report.js\"></script></body></html>\n",
        esc(title)
    )
}

/// A line plot in SVG: `series` of (name, points) over a shared x axis.
pub(crate) fn line_plot(title: &str, x_label: &str, series: &[(&str, Vec<(f64, f64)>)]) -> String {
    let (w, h, l, r, t, b) = (480.0, 260.0, 48.0, 110.0, 28.0, 40.0);
    let xs: Vec<f64> = series
        .iter()
        .flat_map(|s| s.1.iter().map(|p| p.0))
        .collect();
    let (x0, x1) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let (x0, x1) = if x0.is_finite() && x1 > x0 {
        (x0, x1)
    } else {
        (0.0, 1.0)
    };
    let px = |x: f64| l + (x - x0) / (x1 - x0) * (w - l - r);
    let py = |y: f64| t + (1.0 - y.clamp(0.0, 1.0)) * (h - t - b);
    let colours = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"];
    let mut s = format!(
        "<svg class=\"plot\" viewBox=\"0 0 {w} {h}\" width=\"{w}\" height=\"{h}\" role=\"img\">\
         <text x=\"{}\" y=\"18\" class=\"title\">{}</text>",
        w / 2.0,
        esc(title)
    );
    for k in 0..=4 {
        let y = k as f64 / 4.0;
        let _ = write!(
            s,
            "<line x1=\"{l}\" x2=\"{}\" y1=\"{py}\" y2=\"{py}\" class=\"grid\"/><text x=\"{}\" y=\"{}\" class=\"tick\" text-anchor=\"end\">{y:.2}</text>",
            w - r,
            l - 6.0,
            py(y) + 4.0,
            py = py(y)
        );
    }
    // Five evenly spaced ticks, with as many decimals as their spacing needs.
    let step = (x1 - x0) / 4.0;
    let decimals = (-step.log10()).ceil().clamp(0.0, 4.0) as usize;
    for k in 0..=4 {
        let x = x0 + step * k as f64;
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\" class=\"tick\" text-anchor=\"middle\">{x:.decimals$}</text>",
            px(x),
            h - b + 16.0,
        );
    }
    let _ = write!(
        s,
        "<text x=\"{}\" y=\"{}\" class=\"tick\" text-anchor=\"middle\">{}</text>",
        (l + w - r) / 2.0,
        h - 6.0,
        esc(x_label)
    );
    for (i, (name, pts)) in series.iter().enumerate() {
        let c = colours[i % colours.len()];
        let d: Vec<String> = pts
            .iter()
            .map(|p| format!("{:.1},{:.1}", px(p.0), py(p.1)))
            .collect();
        let _ = write!(
            s,
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{c}\" stroke-width=\"2\"/>",
            d.join(" ")
        );
        for p in pts {
            let _ = write!(
                s,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"3\" fill=\"{c}\"/>",
                px(p.0),
                py(p.1)
            );
        }
        let ly = t + 14.0 + 18.0 * i as f64;
        let _ = write!(
            s,
            "<line x1=\"{}\" x2=\"{}\" y1=\"{ly}\" y2=\"{ly}\" stroke=\"{c}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{}\" class=\"tick\">{}</text>",
            w - r + 10.0,
            w - r + 30.0,
            w - r + 36.0,
            ly + 4.0,
            esc(name)
        );
    }
    s.push_str("</svg>");
    s
}

fn fmt_opt(v: Option<usize>) -> String {
    v.map_or("—".to_string(), |v| v.to_string())
}

fn index_html(data: &RunData, rows: &[EpisodeRow], notes: &[String]) -> String {
    let mut b = String::new();
    let agent = data.run["agent"].as_str().unwrap_or("?");
    let split = data.summary["split"].as_str().unwrap_or("?");
    let _ = write!(
        b,
        "<h1>clash run: {} on {}</h1>",
        esc(data.summary["agent"].as_str().unwrap_or(agent)),
        esc(split)
    );
    if !data.lacks.is_empty() || !notes.is_empty() {
        b.push_str("<div class=\"lacks\"><b>This run lacks:</b><ul>");
        for l in data.lacks.iter().chain(notes) {
            let _ = write!(b, "<li>{}</li>", esc(l));
        }
        b.push_str("</ul></div>");
    }
    b.push_str("<h2>Run</h2><table class=\"kv\">");
    if let Some(o) = data.run.as_object() {
        for (k, v) in o {
            if k == "options" {
                continue;
            }
            let v = v.as_str().map_or_else(|| v.to_string(), str::to_string);
            let _ = write!(b, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
        }
        if let Some(opts) = o.get("options").and_then(Value::as_object) {
            for (k, v) in opts {
                let v = v.as_str().map_or_else(|| v.to_string(), str::to_string);
                let _ = write!(b, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(&v));
            }
        }
    }
    b.push_str("</table><h2>Metrics</h2><table class=\"metrics\"><tr>");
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
        let v = &data.summary[k];
        let cell = match v.as_f64() {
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
    if let Some(sweep) = data.summary["sweep"].as_array() {
        let get = |key: &str| -> Vec<(f64, f64)> {
            sweep
                .iter()
                .filter_map(|s| Some((s["success_distance"].as_f64()?, s[key].as_f64()?)))
                .collect()
        };
        b.push_str(&line_plot(
            "SR, OSR, SPL vs success distance",
            "success distance (m)",
            &[("SR", get("sr")), ("OSR", get("osr")), ("SPL", get("spl"))],
        ));
    }
    if let Some(t) = &data.trace {
        let asked: usize = t.values().flatten().filter(|s| s.asked).count();
        let all: usize = t.values().map(Vec::len).sum();
        let _ = write!(
            b,
            "<p>Decisions: {all}; the large model was asked at {asked} ({:.1} %).</p>",
            100.0 * asked as f64 / all.max(1) as f64
        );
    }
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
    page(&format!("clash report: {agent}"), "", &b)
}

/// What an episode page draws on its map, in world (x, z).
#[derive(Clone)]
struct MapInfo {
    /// File name under maps/.
    file: String,
    width: u32,
    height: u32,
    /// World (x, z) of pixel (0, 0), and pixels per metre.
    origin: [f64; 2],
}

impl MapInfo {
    fn px(&self, x: f64, z: f64) -> (f64, f64) {
        (
            (x - self.origin[0]) * MAP_PX_PER_M,
            (z - self.origin[1]) * MAP_PX_PER_M,
        )
    }
}

struct EpisodeExtras {
    instruction: Option<String>,
    goal: Option<[f64; 2]>,
    gt_path: Vec<[f64; 2]>,
    map: Option<MapInfo>,
}

fn polyline(m: &MapInfo, pts: &[[f64; 2]], class: &str) -> String {
    let d: Vec<String> = pts
        .iter()
        .map(|p| {
            let (x, y) = m.px(p[0], p[1]);
            format!("{x:.1},{y:.1}")
        })
        .collect();
    format!("<polyline class=\"{class}\" points=\"{}\"/>", d.join(" "))
}

fn episode_html(
    data: &RunData,
    e: &EpisodeLine,
    extras: &EpisodeExtras,
    prev: Option<u64>,
    next: Option<u64>,
    pvps: &BTreeSet<String>,
) -> String {
    let mut b = String::new();
    let _ = write!(
        b,
        "<p class=\"nav\"><a href=\"../index.html\">← all episodes</a>{}{}</p>\
         <h1>Episode {} <span class=\"{}\">{}</span></h1>",
        prev.map_or(String::new(), |p| format!(
            " · <a href=\"{p}.html\" id=\"prev\">previous ({p})</a>"
        )),
        next.map_or(String::new(), |n| format!(
            " · <a href=\"{n}.html\" id=\"next\">next ({n})</a>"
        )),
        e.episode_id,
        if e.sr >= 0.5 { "ok" } else { "fail" },
        if e.sr >= 0.5 { "success" } else { "failure" }
    );
    let _ = write!(b, "<p>scene {}</p>", esc(&e.scene_id));
    if let Some(t) = &extras.instruction {
        let _ = write!(b, "<blockquote>{}</blockquote>", esc(t));
    }
    let _ = write!(
        b,
        "<table class=\"metrics\"><tr><th>SR</th><th>OSR</th><th>SPL</th><th>NE</th><th>nDTW</th><th>TL</th><th>steps</th><th>collisions</th></tr>\
         <tr><td>{:.0}</td><td>{:.0}</td><td>{:.3}</td><td>{:.2}</td><td>{:.3}</td><td>{:.2}</td><td>{:.0}</td><td>{:.0}</td></tr></table>",
        e.sr, e.osr, e.spl, e.ne, e.ndtw, e.tl, e.steps, e.collisions
    );
    // Visual prompts named in the trace but not in the run folder are not linked.
    let steps: Option<Vec<TraceStep>> =
        data.trace
            .as_ref()
            .and_then(|t| t.get(&e.episode_id))
            .map(|s| {
                s.iter()
                    .cloned()
                    .map(|mut d| {
                        d.pvp = d.pvp.filter(|p| pvps.contains(p));
                        d
                    })
                    .collect()
            });
    let steps = steps.as_ref();
    let mut lacks: Vec<String> = data.lacks.clone();
    if extras.map.is_none() {
        lacks.push("a map: the run's dataset or scene was not found".into());
    }
    if steps.is_some_and(|s| s.iter().all(|d| d.pose.is_none())) {
        lacks.push(
            "decision poses and candidate positions (a trace from before they were recorded)"
                .into(),
        );
    }
    if steps.is_some_and(|s| s.iter().all(|d| d.map.is_none())) {
        lacks.push("the topological map per decision (a trace from before it was recorded)".into());
    }
    if steps.is_some_and(|s| s.iter().all(|d| d.pvp.is_none())) {
        lacks.push(
            "the panoramic visual prompt per decision (record it with `clash eval --agent clash --trace-pvp`)"
                .into(),
        );
    }
    if !lacks.is_empty() {
        b.push_str("<div class=\"lacks\"><b>Not shown, because the run lacks:</b><ul>");
        for l in &lacks {
            let _ = write!(b, "<li>{}</li>", esc(l));
        }
        b.push_str("</ul></div>");
    }
    b.push_str("<div class=\"episode\">");
    if let Some(m) = &extras.map {
        let traj: Vec<[f64; 2]> = e
            .trajectory
            .iter()
            .map(|p| [p.position[0], p.position[2]])
            .collect();
        let _ = write!(
            b,
            "<div class=\"mapcol\" style=\"width:{w}px\"><div class=\"map\" style=\"width:{w}px;height:{h}px\"><img src=\"../maps/{}\" width=\"{w}\" height=\"{h}\" loading=\"lazy\" alt=\"top-down map\">\
             <svg id=\"overlay\" viewBox=\"0 0 {w} {h}\" width=\"{w}\" height=\"{h}\" data-origin-x=\"{}\" data-origin-z=\"{}\" data-ppm=\"{MAP_PX_PER_M}\">",
            m.file,
            m.origin[0],
            m.origin[1],
            w = m.width,
            h = m.height,
        );
        if let Some(g) = extras.goal {
            let (x, y) = m.px(g[0], g[1]);
            let r = data.summary["success_distance"].as_f64().unwrap_or(3.0) * MAP_PX_PER_M;
            let _ = write!(
                b,
                "<circle class=\"radius\" cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"{r:.1}\"/><circle class=\"goal\" cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"6\"><title>goal</title></circle>"
            );
        }
        if extras.gt_path.len() > 1 {
            b.push_str(&polyline(m, &extras.gt_path, "gt"));
        }
        if traj.len() > 1 {
            b.push_str(&polyline(m, &traj, "traj"));
        }
        if let Some(s) = traj.first() {
            let (x, y) = m.px(s[0], s[1]);
            let _ = write!(
                b,
                "<circle class=\"start\" cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"5\"><title>start</title></circle>"
            );
        }
        b.push_str("<g id=\"step-marks\"></g></svg></div>");
        b.push_str("<p class=\"legend\"><span class=\"k gt\"></span>ground truth <span class=\"k traj\"></span>agent <span class=\"k goal\"></span>goal and success radius <span class=\"k robot\"></span>pose at the decision <span class=\"k cand\"></span>candidates (size: fused p) <span class=\"k map\"></span>topological map: visited nodes (filled), ghosts (open), edges (dashed: ghost to where it was seen from)</p></div>");
    }
    b.push_str("<div class=\"steps\">");
    match steps {
        Some(s) if !s.is_empty() => {
            let _ = write!(
                b,
                "<h2>Decisions</h2><p><input type=\"range\" id=\"slider\" min=\"0\" max=\"{}\" value=\"0\" aria-label=\"decision\"> \
                 decision <b id=\"step-no\">1</b> of {} (← → keys)</p><div id=\"step\" data-tau=\"{}\"></div>\
                 <script type=\"application/json\" id=\"decisions\">{}</script>\
                 <script type=\"application/json\" id=\"actions\">{}</script>",
                s.len() - 1,
                s.len(),
                conformal_tau(&data.run).map_or(String::new(), |t| format!("{t}")),
                script_json(&serde_json::to_value(s).unwrap_or(Value::Null)),
                script_json(&decision_actions(e, s))
            );
        }
        Some(_) => b.push_str("<p>The trace has no decisions for this episode.</p>"),
        None => b.push_str("<p>No decision trace in this run.</p>"),
    }
    b.push_str("</div></div>");
    page(&format!("episode {}", e.episode_id), "../", &b)
}

/// τ of a conformal run, from run.json's `strategy_spec`.
pub(crate) fn conformal_tau(run: &Value) -> Option<f64> {
    let spec = run["options"]["strategy_spec"].as_str()?;
    match serde_json::from_str::<clash_ucm::Strategy>(spec).ok()? {
        clash_ucm::Strategy::Conformal { tau } => Some(tau),
        _ => None,
    }
}

/// Link (or, across file systems, copy) the decisions' visual prompts of the reported
/// episodes into `out/pvp/`; returns the trace paths now in the site and notes on the
/// missing ones.
fn copy_pvps(data: &RunData, out: &Path) -> (BTreeSet<String>, Vec<String>) {
    let mut ok = BTreeSet::new();
    let mut missing = 0usize;
    let mut first_err = None;
    let wanted: BTreeSet<u64> = data.episodes.iter().map(|e| e.episode_id).collect();
    for (id, steps) in data.trace.iter().flatten() {
        if !wanted.contains(id) {
            continue;
        }
        for rel in steps.iter().filter_map(|s| s.pvp.as_ref()) {
            // Trace paths are relative and inside the run; anything else is not followed.
            let safe = Path::new(rel)
                .components()
                .all(|c| matches!(c, std::path::Component::Normal(_)));
            let (src, dst) = (data.dir.join(rel), out.join(rel));
            let res = if !safe {
                Err(anyhow::anyhow!("not a relative path inside the run"))
            } else {
                link_or_copy(&src, &dst)
            };
            match res {
                Ok(()) => {
                    ok.insert(rel.clone());
                }
                Err(e) => {
                    missing += 1;
                    first_err.get_or_insert(format!("{}: {e:#}", src.display()));
                }
            }
        }
    }
    let notes = first_err
        .map(|e| {
            vec![format!(
                "{missing} visual prompts named in trace.jsonl could not be put in the report (first: {e})"
            )]
        })
        .unwrap_or_default();
    (ok, notes)
}

fn link_or_copy(src: &Path, dst: &Path) -> Result<()> {
    if !src.is_file() {
        bail!("not found");
    }
    if let Some(d) = dst.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    if let (Ok(a), Ok(b)) = (std::fs::canonicalize(src), std::fs::canonicalize(dst)) {
        if a == b {
            // The site is written into the run itself: the file is already there.
            return Ok(());
        }
    }
    if dst.exists() {
        std::fs::remove_file(dst).with_context(|| format!("replacing {}", dst.display()))?;
    }
    if std::fs::hard_link(src, dst).is_err() {
        std::fs::copy(src, dst).with_context(|| format!("copying to {}", dst.display()))?;
    }
    Ok(())
}

/// Per decision, the low-level actions until the next decision (or the episode's end);
/// `null` where the decision's pose is unknown.
fn decision_actions(e: &EpisodeLine, steps: &[TraceStep]) -> Value {
    let idx = decision_indices(e, steps);
    let end = e.trajectory.len().saturating_sub(1);
    Value::Array(
        idx.iter()
            .enumerate()
            .map(|(i, k)| match k {
                Some(k) => {
                    let next = idx[i + 1..].iter().flatten().next().copied().unwrap_or(end);
                    serde_json::json!(actions_between(&e.trajectory, *k, next))
                }
                None => Value::Null,
            })
            .collect(),
    )
}

/// Dataset pieces per episode: instruction, goal, gt path, and the scene's map (drawn once).
fn episode_extras(
    data: &RunData,
    data_dir: Option<&Path>,
    out: &Path,
) -> (BTreeMap<u64, EpisodeExtras>, Vec<String>) {
    let mut notes = Vec::new();
    let mut extras = BTreeMap::new();
    let split = data.summary["split"]
        .as_str()
        .or(data.run["split"].as_str())
        .unwrap_or("val_unseen");
    let Some(dir) = data_dir else {
        notes.push(
            "no dataset directory (run.json has no `data`; give --data): no maps or instructions"
                .to_string(),
        );
        return (extras, notes);
    };
    let ds = clash_data::Dataset::new(dir);
    let episodes = match ds.split(split) {
        Ok(s) => s.episodes,
        Err(e) => {
            notes.push(format!(
                "dataset {}: {e}: no maps or instructions",
                dir.display()
            ));
            return (extras, notes);
        }
    };
    let gt = ds.gt(split).ok().flatten();
    let library = clash_world::SceneLibrary::new(dir.join("scenes"), Default::default());
    let mut maps: BTreeMap<String, Option<MapInfo>> = BTreeMap::new();
    let wanted: std::collections::BTreeSet<u64> =
        data.episodes.iter().map(|e| e.episode_id).collect();
    for ep in episodes.iter().filter(|e| wanted.contains(&e.episode_id)) {
        let map = maps
            .entry(ep.scene_id.clone())
            .or_insert_with(|| match library.get(&ep.scene_id) {
                Ok(world) => {
                    let img =
                        clash_world::image_io::top_down(&world, None, &[], None, MAP_PX_PER_M);
                    let name = format!(
                        "{}.png",
                        world
                            .scene
                            .name
                            .replace(|c: char| !c.is_ascii_alphanumeric() && c != '-', "_")
                    );
                    let (w, h) = (img.width(), img.height());
                    match clash_world::image_io::save_top_down(img, &out.join("maps").join(&name)) {
                        Ok(()) => {
                            let fp = world.scene.footprint;
                            // image_io::top_down's frame: a 0.5 m margin around the footprint.
                            Some(MapInfo {
                                file: name,
                                width: w,
                                height: h,
                                origin: [fp.min[0] - 0.5, fp.min[1] - 0.5],
                            })
                        }
                        Err(e) => {
                            notes.push(format!("map of {}: {e}", ep.scene_id));
                            None
                        }
                    }
                }
                Err(e) => {
                    notes.push(format!("scene {}: {e}", ep.scene_id));
                    None
                }
            })
            .clone();
        let gt_path = gt
            .as_ref()
            .and_then(|g| g.get(&ep.episode_id.to_string()))
            .map(|g| g.locations.iter().map(|l| [l[0], l[2]]).collect())
            .unwrap_or_default();
        extras.insert(
            ep.episode_id,
            EpisodeExtras {
                instruction: Some(ep.instruction.instruction_text.clone()),
                goal: ep.goal_position().map(|g| [g.x, g.z]),
                gt_path,
                map,
            },
        );
    }
    (extras, notes)
}

/// Write the site; returns the number of files and bytes written.
pub(crate) fn write_site(
    data: &RunData,
    data_dir: Option<&Path>,
    out: &Path,
) -> Result<(usize, u64)> {
    std::fs::create_dir_all(out.join("episodes"))
        .with_context(|| format!("creating {}", out.display()))?;
    std::fs::create_dir_all(out.join("maps"))?;
    let write = |rel: &str, text: &str| -> Result<()> {
        let p = out.join(rel);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
    };
    write("report.js", REPORT_JS)?;
    write("report.css", REPORT_CSS)?;
    let (extras, mut notes) = episode_extras(data, data_dir, out);
    let (pvps, pvp_notes) = copy_pvps(data, out);
    notes.extend(pvp_notes);
    write("index.html", &index_html(data, &episode_rows(data), &notes))?;
    let none = EpisodeExtras {
        instruction: None,
        goal: None,
        gt_path: Vec::new(),
        map: None,
    };
    for (i, e) in data.episodes.iter().enumerate() {
        let prev = i.checked_sub(1).map(|j| data.episodes[j].episode_id);
        let next = data.episodes.get(i + 1).map(|n| n.episode_id);
        let x = extras.get(&e.episode_id).unwrap_or(&none);
        write(
            &format!("episodes/{}.html", e.episode_id),
            &episode_html(data, e, x, prev, next, &pvps),
        )?;
    }
    let (mut files, mut bytes) = (0usize, 0u64);
    let mut dirs = vec![out.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir)?.flatten() {
            if let Ok(m) = entry.metadata() {
                if m.is_file() {
                    files += 1;
                    bytes += m.len();
                } else if m.is_dir() {
                    dirs.push(entry.path());
                }
            }
        }
    }
    for n in &notes {
        eprintln!("report: {n}");
    }
    Ok((files, bytes))
}

/// The frames of `--gif`: the trajectory index each frame ends at.
pub(crate) fn gif_frames(e: &EpisodeLine, steps: Option<&Vec<TraceStep>>) -> Vec<usize> {
    let n = e.trajectory.len();
    if n == 0 {
        return Vec::new();
    }
    let mut frames: Vec<usize> = match steps.filter(|s| s.iter().any(|d| d.pose.is_some())) {
        Some(steps) => decision_indices(e, steps).into_iter().flatten().collect(),
        None => (0..n).step_by(4).collect(),
    };
    if frames.last() != Some(&(n - 1)) {
        frames.push(n - 1);
    }
    frames
}

fn write_gif(data: &RunData, data_dir: Option<&Path>, id: u64, path: &Path) -> Result<usize> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let e = data
        .episodes
        .iter()
        .find(|e| e.episode_id == id)
        .with_context(|| format!("episode {id} is not in this run"))?;
    let dir = data_dir.context("--gif needs the run's dataset (run.json's `data`, or --data)")?;
    let split = data.summary["split"].as_str().unwrap_or("val_unseen");
    let ds = clash_data::Dataset::new(dir);
    let ep = ds
        .split(split)?
        .episodes
        .into_iter()
        .find(|x| x.episode_id == id)
        .with_context(|| format!("episode {id} is not in {} split {split}", dir.display()))?;
    let gt: Vec<[f64; 2]> = ds
        .gt(split)?
        .and_then(|g| g.get(&id.to_string()).cloned())
        .map(|g| g.locations.iter().map(|l| [l[0], l[2]]).collect())
        .unwrap_or_default();
    let library = clash_world::SceneLibrary::new(dir.join("scenes"), Default::default());
    let world = library.get(&ep.scene_id)?;
    let goal = ep.goal_position().map(|g| [g.x, g.z]);
    let base = clash_world::image_io::top_down(&world, None, &gt, goal, MAP_PX_PER_M);
    let traj: Vec<[f64; 2]> = e
        .trajectory
        .iter()
        .map(|p| [p.position[0], p.position[2]])
        .collect();
    let frames = gif_frames(e, data.trace.as_ref().and_then(|t| t.get(&id)));
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    enc.set_repeat(Repeat::Infinite)?;
    for &k in &frames {
        let mut img = base.clone();
        let lines: Vec<([f64; 2], [f64; 2], [u8; 3])> = traj[..=k]
            .windows(2)
            .map(|w| (w[0], w[1], [31, 119, 180]))
            .collect();
        clash_world::image_io::overlay(
            &mut img,
            &world,
            MAP_PX_PER_M,
            &lines,
            &[(traj[k], 5.0, [0, 0, 0])],
        );
        let rgba = image::DynamicImage::ImageRgb8(img).to_rgba8();
        let delay =
            image::Delay::from_numer_denom_ms(if k + 1 == traj.len() { 1500 } else { 500 }, 1);
        enc.encode_frame(image::Frame::from_parts(rgba, 0, 0, delay))?;
    }
    Ok(frames.len())
}

/// `clash report STUDY` (a `clash study` folder: study.json and one run per row): an index
/// with the study's table, SR and the LLM call rate against τ for the rows that have one,
/// and each row's run report under `rows/`.
fn study_site(dir: &Path, study: &Value, out: &Path, data: Option<&Path>) -> Result<()> {
    let rows = study["rows"]
        .as_array()
        .with_context(|| format!("{}: no `rows`", dir.join("study.json").display()))?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join("report.js"), REPORT_JS)?;
    std::fs::write(out.join("report.css"), REPORT_CSS)?;
    let mut b = format!(
        "<h1>clash study on {} ({} episodes)</h1>",
        esc(study["split"].as_str().unwrap_or("?")),
        study["episodes"]
    );
    if study["reasoner_privileged"].as_bool() == Some(true) {
        let _ = write!(
            b,
            "<div class=\"lacks\">The large reasoner here is <b>{}</b>, a simulated stand-in that reads the simulator's geodesic distances (privileged): rows that use it measure the collaboration mechanism, not a real model.</div>",
            esc(study["reasoner"].as_str().unwrap_or("?"))
        );
    }
    let mut sr_tau = Vec::new();
    let mut rate_tau = Vec::new();
    b.push_str("<table class=\"kv\"><tr><th>#</th><th>method</th><th>reasoner</th><th>τ</th><th>SR</th><th>SPL</th><th>LLM call rate</th><th>report</th></tr>");
    for (i, r) in rows.iter().enumerate() {
        let pct = |k: &str| {
            r[k].as_f64()
                .map_or("—".to_string(), |v| format!("{:.1}", 100.0 * v))
        };
        let tau = r["tau"].as_f64();
        if let (Some(t), Some(sr), Some(rate)) =
            (tau, r["sr"].as_f64(), r["rlmr_call_rate"].as_f64())
        {
            sr_tau.push((t, sr));
            rate_tau.push((t, rate));
        }
        let run = r["run"].as_str().map(PathBuf::from);
        let link = match run.as_deref().map(load_run) {
            Some(Ok(d)) => {
                let rel = format!("rows/{}", i + 1);
                let dd = data
                    .map(Path::to_path_buf)
                    .or_else(|| d.run["data"].as_str().map(PathBuf::from));
                write_site(&d, dd.as_deref(), &out.join(&rel))?;
                format!("<a href=\"{rel}/index.html\">run</a>")
            }
            Some(Err(e)) => format!("run not readable: {}", esc(&format!("{e:#}"))),
            None => "—".into(),
        };
        let _ = write!(
            b,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{link}</td></tr>",
            i + 1,
            esc(r["method"].as_str().unwrap_or("?")),
            esc(r["reasoner"].as_str().unwrap_or("?")),
            tau.map_or("—".to_string(), |t| format!("{t:.3}")),
            pct("sr"),
            pct("spl"),
            pct("rlmr_call_rate"),
        );
    }
    b.push_str("</table>");
    sr_tau.sort_by(|a, b| a.0.total_cmp(&b.0));
    rate_tau.sort_by(|a, b| a.0.total_cmp(&b.0));
    if sr_tau.len() >= 2 {
        b.push_str(&line_plot(
            "SR and LLM call rate vs τ",
            "τ",
            &[("SR", sr_tau), ("LLM call rate", rate_tau)],
        ));
    }
    std::fs::write(out.join("index.html"), page("clash study", "", &b))?;
    println!(
        "wrote {} ({} rows): open {}",
        out.display(),
        rows.len(),
        out.join("index.html").display()
    );
    Ok(())
}

pub fn run(a: Args) -> Result<()> {
    let study = a.run.join("study.json");
    if study.is_file() && !a.run.join("summary.json").is_file() {
        let out = a.out.clone().unwrap_or_else(|| a.run.join("report"));
        let _writer = clash_eval::RunDir::lock(&out)?;
        return study_site(&a.run, &read_json(&study)?, &out, a.data.as_deref());
    }
    let data = load_run(&a.run)?;
    if let (Some(id), Some(gif)) = (a.episode, &a.gif) {
        let dir = a
            .data
            .clone()
            .or_else(|| data.run["data"].as_str().map(PathBuf::from));
        let n = write_gif(&data, dir.as_deref(), id, gif)?;
        println!("wrote {} ({n} frames)", gif.display());
        return Ok(());
    }
    let out = a.out.clone().unwrap_or_else(|| a.run.join("report"));
    let data_dir = a
        .data
        .clone()
        .or_else(|| data.run["data"].as_str().map(PathBuf::from));
    for l in &data.lacks {
        eprintln!("report: the run lacks {l}");
    }
    let _writer = clash_eval::RunDir::lock(&out)?;
    let (files, bytes) = write_site(&data, data_dir.as_deref(), &out)?;
    println!(
        "wrote {} ({} episodes, {files} files, {:.1} MB): open {}",
        out.display(),
        data.episodes.len(),
        bytes as f64 / 1e6,
        out.join("index.html").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(episode_id: u64, step: usize, asked: bool, pose: Option<[f64; 3]>) -> TraceStep {
        TraceStep {
            episode_id,
            step,
            candidates: vec!["stop".into(), "g1".into()],
            rsmp_probs: vec![0.4, 0.6],
            set: if asked {
                vec!["stop".into(), "g1".into()]
            } else {
                vec!["g1".into()]
            },
            asked,
            prompt_hash: None,
            rlmr_decision: None,
            rlmr_confidence: None,
            rlmr_text: None,
            arbiter_decision: None,
            fallback: None,
            alpha: 0.2,
            fused_probs: vec![0.4, 0.6],
            choice: "g1".into(),
            pose,
            candidate_positions: Vec::new(),
            map: None,
            pvp: None,
        }
    }

    fn episode(id: u64, sr: f64, points: &[[f64; 2]]) -> EpisodeLine {
        EpisodeLine {
            episode_id: id,
            scene_id: "s".into(),
            sr,
            spl: sr * 0.5,
            ne: 1.0,
            osr: sr,
            ndtw: 0.5,
            tl: 3.0,
            steps: points.len() as f64,
            collisions: 0.0,
            trajectory: points
                .iter()
                .map(|p| TrajectoryPoint {
                    position: [p[0], 0.0, p[1]],
                    heading: 0.0,
                    stop: false,
                })
                .collect(),
        }
    }

    /// LLM calls and decisions per episode come from the trace (an episode with no trace
    /// lines has none); without a trace they are unknown, not zero.
    #[test]
    fn rows_count_llm_calls_from_the_trace() {
        let mut trace = BTreeMap::new();
        trace.insert(
            7,
            vec![
                step(7, 0, true, None),
                step(7, 1, false, None),
                step(7, 2, true, None),
            ],
        );
        let mut data = RunData {
            dir: PathBuf::new(),
            run: Value::Null,
            summary: Value::Null,
            episodes: vec![episode(7, 1.0, &[]), episode(9, 0.0, &[])],
            trace: Some(trace),
            lacks: Vec::new(),
        };
        let rows = episode_rows(&data);
        assert_eq!((rows[0].llm_calls, rows[0].decisions), (Some(2), Some(3)));
        assert_eq!((rows[1].llm_calls, rows[1].decisions), (Some(0), Some(0)));
        data.trace = None;
        assert_eq!(episode_rows(&data)[0].llm_calls, None);
    }

    /// A malformed episode line is an error naming the file and the line.
    #[test]
    fn a_bad_episode_line_names_file_and_line() {
        let dir = tempfile::tempdir().expect("tmp");
        std::fs::write(dir.path().join("summary.json"), "{}").expect("w");
        std::fs::write(
            dir.path().join("episodes.jsonl"),
            "{\"episode_id\":1,\"trajectory_id\":1,\"scene_id\":\"s\",\"sr\":1,\"spl\":1,\"ne\":0,\"steps\":3,\"d0\":1.0,\"stopped\":true,\"trajectory\":[],\"wall_time_s\":0.1}\n{\"episode_id\":2}\n",
        )
        .expect("w");
        let e = load_run(dir.path()).err().expect("an error");
        let msg = format!("{e:#}");
        assert!(msg.contains("episodes.jsonl: line 2"), "{msg}");
        // No run.json and no trace: listed, not an error.
        std::fs::write(
            dir.path().join("episodes.jsonl"),
            "{\"episode_id\":1,\"trajectory_id\":1,\"scene_id\":\"s\",\"sr\":1,\"spl\":1,\"ne\":0,\"steps\":3,\"d0\":1.0,\"stopped\":true,\"trajectory\":[],\"wall_time_s\":0.1}\n",
        )
        .expect("w");
        let d = load_run(dir.path()).expect("loads");
        assert_eq!(d.episodes.len(), 1);
        assert_eq!(d.lacks.len(), 2, "{:?}", d.lacks);
    }

    /// GIF frames: one per decision at the trajectory point of its pose, then the end; every
    /// 4 actions without poses.
    #[test]
    fn gif_frames_follow_the_decisions() {
        let pts: Vec<[f64; 2]> = (0..10).map(|i| [i as f64 * 0.25, 0.0]).collect();
        let e = episode(1, 1.0, &pts);
        let steps = vec![
            step(1, 0, false, Some([0.0, 0.0, 0.0])),
            step(1, 1, false, Some([1.0, 0.0, 0.0])),
            step(1, 2, false, Some([1.75, 0.0, 0.0])),
        ];
        assert_eq!(gif_frames(&e, Some(&steps)), vec![0, 4, 7, 9]);
        assert_eq!(gif_frames(&e, None), vec![0, 4, 8, 9]);
    }

    /// The plot puts y = 1 at the top of the axes and y = 0 at the bottom.
    #[test]
    fn line_plot_maps_values_to_the_axes() {
        let svg = line_plot("t", "x", &[("a", vec![(1.0, 0.0), (3.0, 1.0)])]);
        assert!(svg.contains("points=\"48.0,220.0 370.0,28.0\""), "{svg}");
    }

    /// A study folder: its table, the SR and call-rate plot over the rows with a τ, and a
    /// row whose run folder is gone is said, not fatal.
    #[test]
    fn a_study_gets_a_table_and_a_tau_plot() {
        let dir = tempfile::tempdir().expect("tmp");
        let study = serde_json::json!({
            "split": "val_unseen", "episodes": 3, "reasoner": "simulated-oracle(p=0.8)",
            "reasoner_privileged": true,
            "rows": [
                {"method": "RSMP alone", "reasoner": "–", "tau": null, "sr": 0.3, "spl": 0.2, "rlmr_call_rate": 0.0},
                {"method": "UCM (CP, τ = 0.9)", "reasoner": "sim", "tau": 0.9, "sr": 0.5, "spl": 0.4, "rlmr_call_rate": 0.6, "run": dir.path().join("gone").display().to_string()},
                {"method": "UCM (CP, τ = 0.99)", "reasoner": "sim", "tau": 0.99, "sr": 0.7, "spl": 0.6, "rlmr_call_rate": 0.9}
            ]
        });
        let out = dir.path().join("site");
        study_site(dir.path(), &study, &out, None).expect("site");
        let index = std::fs::read_to_string(out.join("index.html")).expect("index");
        assert!(index.contains("SR and LLM call rate vs τ"), "no plot");
        assert!(
            index.contains("run not readable"),
            "the missing run is not said"
        );
        assert!(
            index.contains("simulated stand-in"),
            "the privileged reasoner is not said"
        );
        assert_eq!(index.matches("<tr>").count(), 4, "header + 3 rows");
    }

    /// Actions read off the trajectory: turns by the sign of the heading change, FORWARD by
    /// motion, a FORWARD into a wall, STOP.
    #[test]
    fn actions_are_read_off_the_trajectory() {
        let p = |x: f64, h: f64, stop: bool| TrajectoryPoint {
            position: [x, 0.0, 0.0],
            heading: h,
            stop,
        };
        let t = vec![
            p(0.0, 0.0, false),
            p(0.25, 0.0, false),
            p(0.25, 0.26, false),
            p(0.25, 0.0, false),
            p(0.25, 0.0, false),
            p(0.25, 0.0, true),
        ];
        assert_eq!(
            actions_between(&t, 0, 5),
            vec!["FORWARD", "LEFT", "RIGHT", "FORWARD (blocked)", "STOP"]
        );
        // Across ±π a left turn stays a left turn.
        let w = vec![p(0.0, 3.1, false), p(0.0, -3.0, false)];
        assert_eq!(actions_between(&w, 0, 1), vec!["LEFT"]);
    }
}
