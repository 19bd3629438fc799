//! A run's site, written: the index, a page per episode, the maps and the visual prompts.

use crate::episode::{copy_pvps, episode_extras, episode_html, EpisodeExtras};
use crate::html::{REPORT_CSS, REPORT_JS};
use crate::index::index_html;
use crate::run::{episode_rows, RunData};
use anyhow::{Context, Result};
use std::path::Path;

/// What [`write_site`] wrote, and what it could not put in.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WrittenSite {
    pub files: usize,
    pub bytes: u64,
    /// What the site lacks and why (no dataset, a scene not found, missing visual
    /// prompts); also shown on its pages.
    pub notes: Vec<String>,
}

/// Write the site of `data` into `out`, its maps and instructions from `data_dir`.
pub fn write_site(data: &RunData, data_dir: Option<&Path>, out: &Path) -> Result<WrittenSite> {
    std::fs::create_dir_all(out.join("episodes"))
        .with_context(|| format!("creating {}", out.display()))?;
    std::fs::create_dir_all(out.join("maps"))
        .with_context(|| format!("creating {}", out.join("maps").display()))?;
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
            &episode_html(data, e, x, prev, next, &pvps)?,
        )?;
    }
    let (mut files, mut bytes) = (0usize, 0u64);
    let mut dirs = vec![out.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        let entries =
            std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))?;
        for entry in entries.flatten() {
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
    Ok(WrittenSite {
        files,
        bytes,
        notes,
    })
}
