//! The episode pages: the map with the paths, the decisions' slider, the visual prompts.

use crate::html::{esc, page, script_json};
use crate::run::{actions_between, decision_indices, EpisodeLine, RunData};
use crate::MAP_PX_PER_M;
use anyhow::{bail, Context, Result};
use clash_agent::ucm::TraceStep;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::Path;

/// What an episode page draws on its map, in world (x, z).
#[derive(Clone)]
pub(crate) struct MapInfo {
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

pub(crate) struct EpisodeExtras {
    pub instruction: Option<String>,
    pub goal: Option<[f64; 2]>,
    pub gt_path: Vec<[f64; 2]>,
    pub map: Option<MapInfo>,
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

pub(crate) fn episode_html(
    data: &RunData,
    e: &EpisodeLine,
    extras: &EpisodeExtras,
    prev: Option<u64>,
    next: Option<u64>,
    pvps: &BTreeSet<String>,
) -> Result<String> {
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
    b.push_str(&lacks_box(data, extras, steps));
    b.push_str("<div class=\"episode\">");
    if let Some(m) = &extras.map {
        b.push_str(&map_svg(data, e, extras, m));
    }
    b.push_str("<div class=\"steps\">");
    b.push_str(&decisions_panel(data, e, steps)?);
    b.push_str("</div></div>");
    Ok(page(&format!("episode {}", e.episode_id), "../", &b))
}

/// What the page cannot show, because the run lacks it.
fn lacks_box(data: &RunData, extras: &EpisodeExtras, steps: Option<&Vec<TraceStep>>) -> String {
    let mut b = String::new();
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
    b
}

/// The top-down map with the success radius, the ground-truth path, the trajectory, the
/// start, and the layer the decisions' marks are drawn in; its legend.
fn map_svg(data: &RunData, e: &EpisodeLine, extras: &EpisodeExtras, m: &MapInfo) -> String {
    let mut b = String::new();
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
        let r = data.summary.success_distance * MAP_PX_PER_M;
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
    b
}

/// The slider through the decisions, with their records and actions as JSON for the script.
fn decisions_panel(
    data: &RunData,
    e: &EpisodeLine,
    steps: Option<&Vec<TraceStep>>,
) -> Result<String> {
    let mut b = String::new();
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
                data.conformal_tau().map_or(String::new(), |t| format!("{t}")),
                script_json(s, "the decisions")?,
                script_json(&decision_actions(e, s), "the decisions' actions")?
            );
        }
        Some(_) => b.push_str("<p>The trace has no decisions for this episode.</p>"),
        None => b.push_str("<p>No decision trace in this run.</p>"),
    }
    Ok(b)
}

/// Link (or, across file systems, copy) the decisions' visual prompts of the reported
/// episodes into `out/pvp/`; returns the trace paths now in the site and notes on the
/// missing ones.
pub(crate) fn copy_pvps(data: &RunData, out: &Path) -> (BTreeSet<String>, Vec<String>) {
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
fn decision_actions(e: &EpisodeLine, steps: &[TraceStep]) -> Vec<Option<Vec<&'static str>>> {
    let idx = decision_indices(e, steps);
    let end = e.trajectory.len().saturating_sub(1);
    idx.iter()
        .enumerate()
        .map(|(i, k)| {
            let k = (*k)?;
            let next = idx[i + 1..].iter().flatten().next().copied().unwrap_or(end);
            Some(actions_between(&e.trajectory, k, next))
        })
        .collect()
}

/// Dataset pieces per episode: instruction, goal, gt path, and the scene's map (drawn once).
pub(crate) fn episode_extras(
    data: &RunData,
    data_dir: Option<&Path>,
    out: &Path,
) -> (BTreeMap<u64, EpisodeExtras>, Vec<String>) {
    let mut notes = Vec::new();
    let mut extras = BTreeMap::new();
    let split = data.summary.split.as_str();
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
