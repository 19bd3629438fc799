//! The equal-cost curve of `clash study ucm --call-rates`: SR against the share of decision
//! steps that asked the large model, one line per trigger, the endpoints (RSMP alone, RLMR
//! deciding every step) marked, each point with its 95 % interval. An SVG for a paper.

use super::study_table::StudyRow;
use anyhow::{anyhow, Result};
use plotters::prelude::*;
use std::path::Path;

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// Write the curve of the rows that carry a trigger to `path`.
pub(crate) fn write_curve(rows: &[StudyRow], title: &str, path: &Path) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    let root = SVGBackend::new(path, (720, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0f64..100.0, 0.0f64..100.0)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_desc("large-model call rate (% of decision steps)")
        .y_desc("SR (%)")
        .draw()
        .map_err(|e| err(&e))?;
    let mut triggers: Vec<&str> = rows
        .iter()
        .filter_map(|r| r.trigger.as_deref())
        .filter(|t| !matches!(*t, "never" | "always"))
        .collect();
    triggers.sort();
    triggers.dedup();
    let point = |r: &StudyRow| (100.0 * r.call_rate, 100.0 * r.sr.unwrap_or(0.0));
    for (k, t) in triggers.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let mut pts: Vec<&StudyRow> = rows
            .iter()
            .filter(|r| r.trigger.as_deref() == Some(*t))
            .collect();
        pts.sort_by(|a, b| a.call_rate.total_cmp(&b.call_rate));
        chart
            .draw_series(LineSeries::new(pts.iter().map(|r| point(r)), colour))
            .map_err(|e| err(&e))?
            .label(*t)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
        chart
            .draw_series(
                pts.iter()
                    .map(|r| Circle::new(point(r), 4, colour.filled())),
            )
            .map_err(|e| err(&e))?;
        chart
            .draw_series(pts.iter().map(|r| {
                let (x, _) = point(r);
                PathElement::new(
                    vec![(x, 100.0 * r.sr_ci95.0), (x, 100.0 * r.sr_ci95.1)],
                    colour.mix(0.5),
                )
            }))
            .map_err(|e| err(&e))?;
    }
    for (name, label) in [("never", "RSMP alone"), ("always", "RLMR decides")] {
        if let Some(r) = rows.iter().find(|r| r.trigger.as_deref() == Some(name)) {
            let p = point(r);
            chart
                .draw_series([EmptyElement::at(p)
                    + TriangleMarker::new((0, 0), 8, BLACK.filled())
                    + Text::new(
                        format!("{label} {:.1}", p.1),
                        (if name == "never" { 10 } else { -110 }, -18),
                        ("sans-serif", 13),
                    )])
                .map_err(|e| err(&e))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
