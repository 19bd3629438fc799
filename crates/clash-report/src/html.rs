//! HTML and SVG pieces the pages share.

use anyhow::{Context, Result};
use serde::Serialize;
use std::fmt::Write as _;

pub(crate) const REPORT_JS: &str = include_str!("../assets/report.js");
pub(crate) const REPORT_CSS: &str = include_str!("../assets/report.css");

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// JSON for a `<script type="application/json">` block (no `</script>` inside).
pub(crate) fn script_json(v: &impl Serialize, what: &str) -> Result<String> {
    let text = serde_json::to_string(v).with_context(|| format!("writing {what} as JSON"))?;
    Ok(text.replace("</", "<\\/"))
}

pub(crate) fn page(title: &str, root: &str, body: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title>\
         <link rel=\"icon\" href=\"data:,\"><link rel=\"stylesheet\" href=\"{root}report.css\"></head>\
         <body>\n{body}\n<script src=\"{root}report.js\"></script></body></html>\n",
        esc(title)
    )
}

/// A line plot in SVG: `series` of (name, points) over a shared x axis.
pub fn line_plot(title: &str, x_label: &str, series: &[(&str, Vec<(f64, f64)>)]) -> String {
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

pub(crate) fn fmt_opt(v: Option<usize>) -> String {
    v.map_or("—".to_string(), |v| v.to_string())
}
