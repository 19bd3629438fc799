//! `clash render --pvp`: the panoramic visual prompt at a pose.

use anyhow::{Context, Result};
use clash_agent::WaypointKind;
use clash_core::SensorConfig;

/// The panoramic visual prompt of one observation, with its predicted waypoints as the
/// candidates (the same drawing `clash eval --agent clash` sends to the large model).
pub(crate) fn write_pvp(
    obs: &clash_core::Observation,
    waypoints: WaypointKind,
    width: usize,
    path: &std::path::Path,
) -> Result<()> {
    use clash_rlmr::pvp::{draw_pvp, encode_png, stitch, Marker, PvpConfig};
    let mut predictor = clash_agent::make_predictor(waypoints, None)?;
    let wps = predictor
        .predict(obs)
        .with_context(|| format!("waypoint predictor {waypoints}"))?;
    let markers: Vec<Marker> = wps
        .iter()
        .enumerate()
        .map(|(i, w)| Marker {
            id: format!("g{}", i + 1),
            heading_rad: w.heading_rad,
            distance_m: w.distance_m,
        })
        .collect();
    let cfg = PvpConfig {
        width_px: width,
        ..PvpConfig::default()
    };
    let pano = stitch(
        &obs.panorama,
        SensorConfig::default().hfov_deg,
        cfg.width_px,
    )
    .context("panoramic visual prompt")?;
    let png = encode_png(&draw_pvp(&pano, &markers, &cfg)).context("panoramic visual prompt")?;
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))?;
    println!("panoramic visual prompt with {} candidates:", markers.len());
    for m in &markers {
        println!(
            "  {}: {:.0}° {} at {:.2} m",
            m.id,
            m.heading_rad.to_degrees().abs(),
            clash_rlmr::prompt::direction_words(m.heading_rad),
            m.distance_m
        );
    }
    println!("wrote {}", path.display());
    Ok(())
}
