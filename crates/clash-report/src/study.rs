//! A `clash study` folder's site.

use crate::html::{esc, line_plot, page, REPORT_CSS, REPORT_JS};
use crate::run::{load_run, read_json};
use crate::site::write_site;
use anyhow::{Context, Result};
use clash_eval::study::StudyFile;
use std::fmt::Write as _;
use std::path::Path;

/// `DIR/study.json`, typed.
pub fn read_study(dir: &Path) -> Result<StudyFile> {
    read_json(&dir.join("study.json"), "a study table (study.json)")
}

/// `clash report STUDY` (a `clash study` folder: study.json and one run per row): an index
/// with the study's table, SR and the LLM call rate against τ for the rows that have one,
/// and each row's run report under `rows/`. Returns the number of rows.
pub fn write_study_site(study: &StudyFile, out: &Path, data: Option<&Path>) -> Result<usize> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let write = |name: &str, text: &str| -> Result<()> {
        let p = out.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
    };
    write("report.js", REPORT_JS)?;
    write("report.css", REPORT_CSS)?;
    let mut b = format!(
        "<h1>clash study on {} ({} episodes)</h1>",
        esc(&study.split),
        study.episodes
    );
    if study.reasoner_privileged {
        let _ = write!(
            b,
            "<div class=\"lacks\">The large reasoner here is <b>{}</b>, a simulated stand-in that reads the simulator's geodesic distances (privileged): rows that use it measure the collaboration mechanism, not a real model.</div>",
            esc(&study.reasoner)
        );
    }
    let mut sr_tau = Vec::new();
    let mut rate_tau = Vec::new();
    b.push_str("<table class=\"kv\"><tr><th>#</th><th>method</th><th>reasoner</th><th>τ</th><th>SR</th><th>SPL</th><th>LLM call rate</th><th>report</th></tr>");
    for (i, r) in study.rows.iter().enumerate() {
        let pct = |v: Option<f64>| v.map_or("—".to_string(), |v| format!("{:.1}", 100.0 * v));
        if let (Some(t), Some(sr)) = (r.tau, r.sr) {
            sr_tau.push((t, sr));
            rate_tau.push((t, r.rlmr_call_rate));
        }
        let link = match load_run(&r.run) {
            Ok(d) => {
                let rel = format!("rows/{}", i + 1);
                let dd = data.map(Path::to_path_buf).or_else(|| d.data_dir());
                write_site(&d, dd.as_deref(), &out.join(&rel))?;
                format!("<a href=\"{rel}/index.html\">run</a>")
            }
            Err(e) => format!("run not readable: {}", esc(&format!("{e:#}"))),
        };
        let _ = write!(
            b,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{link}</td></tr>",
            i + 1,
            esc(&r.method),
            esc(&r.reasoner),
            r.tau.map_or("—".to_string(), |t| format!("{t:.3}")),
            pct(r.sr),
            pct(r.spl),
            pct(Some(r.rlmr_call_rate)),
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
    write("index.html", &page("clash study", "", &b))?;
    Ok(study.rows.len())
}
