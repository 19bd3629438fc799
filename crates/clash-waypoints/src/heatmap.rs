//! Decoding a waypoint heatmap: 120 angles × 12 distances, softmax over all 1440 cells, then
//! non-maximum suppression (CWP, Hong et al. 2022; as ETPNav and CLASH decode it).
//!
//! Cell (i, j): angle index i is `3·i°` clockwise of the agent's heading (so the candidate's
//! counter-clockwise heading is `−3·i°`), distance index j is `0.25·(j + 1)` m.
//!
//! Two NMS modes, both with the published parameters `sigma = (distance bins, angle bins)`
//! (ETPNav/CWP (7, 5); CLASH (10, 7)) and up to `max_predictions` (5) peaks:
//! - [`NmsMode::Clean`] (default): the suppression window wraps the *angle* axis circularly,
//!   uses integer rows, and always returns `max_predictions` peaks when the map has them.
//! - [`NmsMode::Reference`]: reproduces the published code for checkpoint compatibility. It pads
//!   the angle axis with one wrapped row on each side, wraps the *distance* axis (one-sided,
//!   `min(|dx|, |dx + 12|)`), computes the peak row as `index / 12` in floating point (so for a
//!   peak in distance column c > 0 the window covers rows `[r − σ + c/12, r + σ + c/12]`,
//!   i.e. one row more on the far side), and drops peaks that land in a padding row after
//!   cropping: fewer than `max_predictions` candidates can come out.

use crate::{Waypoint, WaypointError};
use clash_core::Pose;
use serde::{Deserialize, Serialize};

pub const ANGLES: usize = 120;
pub const DISTANCES: usize = 12;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NmsMode {
    Clean,
    Reference,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NmsConfig {
    pub mode: NmsMode,
    pub max_predictions: usize,
    /// Half-widths of the suppression window: (distance bins, angle bins), as published.
    pub sigma: (f64, f64),
}

impl Default for NmsConfig {
    fn default() -> Self {
        Self {
            mode: NmsMode::Clean,
            max_predictions: 5,
            sigma: (7.0, 5.0),
        }
    }
}

impl NmsConfig {
    /// CLASH's window (10, 7).
    pub fn clash() -> Self {
        Self {
            sigma: (10.0, 7.0),
            ..Self::default()
        }
    }
}

/// A peak of the heatmap: angle index, distance index, probability.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    pub angle_index: usize,
    pub distance_index: usize,
    pub prob: f64,
}

impl Peak {
    pub fn distance_m(&self) -> f64 {
        0.25 * (self.distance_index as f64 + 1.0)
    }
    /// Counter-clockwise heading relative to the agent.
    pub fn heading_rad(&self) -> f64 {
        clash_core::wrap_angle_rad(
            -(self.angle_index as f64) * std::f64::consts::TAU / ANGLES as f64,
        )
    }
}

/// Softmax over all cells of a row-major `[ANGLES][DISTANCES]` logit map.
pub fn softmax(logits: &[f32]) -> Result<Vec<f64>, WaypointError> {
    check(logits)?;
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let exp: Vec<f64> = logits.iter().map(|&v| (v as f64 - max).exp()).collect();
    let sum: f64 = exp.iter().sum();
    Ok(exp.into_iter().map(|e| e / sum).collect())
}

fn check(logits: &[f32]) -> Result<(), WaypointError> {
    if logits.len() != ANGLES * DISTANCES {
        return Err(WaypointError::HeatmapShape {
            got: logits.len(),
            angles: ANGLES,
            distances: DISTANCES,
            expected: ANGLES * DISTANCES,
        });
    }
    if let Some((index, &value)) = logits.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(WaypointError::HeatmapValue { index, value });
    }
    Ok(())
}

/// First index of the maximum (torch.max's tie rule on CPU).
fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (k, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = k;
        }
    }
    best
}

/// Peaks of a probability map (row-major angles × distances), strongest first for the clean
/// mode; in row-major order of the cropped map for the reference mode, as the published code
/// reads them with `nonzero()`.
pub fn nms(probs: &[f64], cfg: &NmsConfig) -> Vec<Peak> {
    let (sd, sa) = cfg.sigma;
    match cfg.mode {
        NmsMode::Clean => {
            let mut supp = probs.to_vec();
            let mut out = Vec::new();
            for _ in 0..cfg.max_predictions {
                let k = argmax(&supp);
                if supp[k] <= 0.0 {
                    break;
                }
                let (ci, cj) = (k / DISTANCES, k % DISTANCES);
                out.push(Peak {
                    angle_index: ci,
                    distance_index: cj,
                    prob: probs[k],
                });
                for i in 0..ANGLES {
                    let di = (i as i64 - ci as i64).rem_euclid(ANGLES as i64);
                    let di = di.min(ANGLES as i64 - di) as f64;
                    if di > sa {
                        continue;
                    }
                    for j in 0..DISTANCES {
                        if (j as f64 - cj as f64).abs() <= sd {
                            supp[i * DISTANCES + j] = 0.0;
                        }
                    }
                }
            }
            out
        }
        NmsMode::Reference => {
            let rows = ANGLES + 2;
            let w = DISTANCES;
            // Pad: [last angle row, rows 0..120, first angle row].
            let mut padded = Vec::with_capacity(rows * w);
            padded.extend_from_slice(&probs[(ANGLES - 1) * w..ANGLES * w]);
            padded.extend_from_slice(probs);
            padded.extend_from_slice(&probs[..w]);
            let mut supp = padded.clone();
            let mut output = vec![0.0; rows * w];
            for _ in 0..cfg.max_predictions {
                let ix = argmax(&supp);
                output[ix] = padded[ix];
                let mu_y = ix as f64 / w as f64; // float division, as published
                let mu_x = (ix % w) as f64;
                for y in 0..rows {
                    if (y as f64 - mu_y).abs() > sa {
                        continue;
                    }
                    for x in 0..w {
                        let dx = (x as f64 - mu_x)
                            .abs()
                            .min((x as f64 - mu_x + w as f64).abs());
                        if dx <= sd {
                            supp[y * w + x] = 0.0;
                        }
                    }
                }
            }
            let mut out = Vec::new();
            for i in 0..ANGLES {
                for j in 0..w {
                    let v = output[(i + 1) * w + j];
                    if v > 0.0 {
                        out.push(Peak {
                            angle_index: i,
                            distance_index: j,
                            prob: v,
                        });
                    }
                }
            }
            out
        }
    }
}

/// Logits → waypoints in the robot and world frames.
pub fn decode(
    logits: &[f32],
    cfg: &NmsConfig,
    pose: &Pose,
) -> Result<Vec<Waypoint>, WaypointError> {
    let probs = softmax(logits)?;
    Ok(nms(&probs, cfg)
        .into_iter()
        .map(|p| Waypoint::from_polar(pose, p.distance_m(), p.heading_rad(), p.prob))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(peaks: &[(usize, usize, f64)]) -> Vec<f64> {
        // Probabilities directly (softmax is monotone, so NMS sees the same order).
        let mut m = vec![0.0; ANGLES * DISTANCES];
        for &(i, j, v) in peaks {
            m[i * DISTANCES + j] = v;
        }
        m
    }

    fn cells(p: &[Peak]) -> Vec<(usize, usize)> {
        p.iter()
            .map(|p| (p.angle_index, p.distance_index))
            .collect()
    }

    /// Worked by hand. Peaks (angle, distance, p):
    ///   A (60, 6, .30); B (55, 1, .20); C (65, 2, .15); D (118, 5, .10); E (2, 5, .09);
    ///   F (90, 0, .05).
    /// Clean, sigma (7, 5), 5 predictions: A suppresses angles 55..=65 at distances 0..=11
    /// (|dj| ≤ 7 covers all from column 6): B and C go. D is next; it suppresses angles 113..=3
    /// circularly, so E goes. F is next. Then nothing is left: A, D, F.
    /// Reference: A is at padded row 61, column 6: μy = (61·12 + 6)/12 = 61.5, so rows
    /// 56.5..=66.5 are suppressed, i.e. rows 57..=66 = angles 56..=65: B (angle 55, row 56)
    /// survives, C (row 66) goes. Then B (row 56, col 1: μy = 56 + 1/12) suppresses rows
    /// 52..=61. D (row 119, col 5: μy = 119.42) suppresses rows 115..=121 — the top pad row 121
    /// holds angle 0's copy, not angle 2 — so E (row 3) survives; the distance axis wraps but
    /// all columns are within 7 of 5 anyway. Then E, then F: A, B, D, E, F in five iterations,
    /// reported in row-major order of the cropped map.
    #[test]
    fn worked_example_clean_and_reference() {
        let m = map(&[
            (60, 6, 0.30),
            (55, 1, 0.20),
            (65, 2, 0.15),
            (118, 5, 0.10),
            (2, 5, 0.09),
            (90, 0, 0.05),
        ]);
        let clean = nms(&m, &NmsConfig::default());
        assert_eq!(cells(&clean), vec![(60, 6), (118, 5), (90, 0)]);
        let reference = nms(
            &m,
            &NmsConfig {
                mode: NmsMode::Reference,
                ..Default::default()
            },
        );
        assert_eq!(
            cells(&reference),
            vec![(2, 5), (55, 1), (60, 6), (90, 0), (118, 5)]
        );
    }

    /// The global maximum at angle 119 is found first in the padding row above angle 0 (its
    /// copy), which is cropped: that iteration yields nothing, so the reference mode returns
    /// fewer peaks than requested while the clean mode returns all.
    #[test]
    fn reference_loses_a_peak_in_the_padding_row() {
        let m = map(&[(119, 3, 0.5), (30, 3, 0.2), (60, 3, 0.1), (90, 3, 0.05)]);
        let cfg = NmsConfig {
            max_predictions: 4,
            ..Default::default()
        };
        assert_eq!(
            cells(&nms(&m, &cfg)),
            vec![(119, 3), (30, 3), (60, 3), (90, 3)]
        );
        let r = nms(
            &m,
            &NmsConfig {
                mode: NmsMode::Reference,
                ..cfg
            },
        );
        // Iteration 1 picks pad row 0 (cropped); 2 picks row 120 = angle 119; 3 and 4 pick 30, 60.
        assert_eq!(cells(&r), vec![(30, 3), (60, 3), (119, 3)]);
    }

    #[test]
    fn decoding_maps_indices_to_metres_and_ccw_headings() {
        let mut logits = vec![0.0f32; ANGLES * DISTANCES];
        logits[30 * DISTANCES + 7] = 20.0; // 90° clockwise = to the right, 2.0 m
        let pose = Pose::new(clash_core::Vec3::ZERO, 0.0);
        let w = decode(
            &logits,
            &NmsConfig {
                max_predictions: 1,
                ..Default::default()
            },
            &pose,
        )
        .expect("decode");
        assert_eq!(w.len(), 1);
        assert!((w[0].distance_m - 2.0).abs() < 1e-12);
        assert!((w[0].heading_rad + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // Facing −z, right is +x.
        assert!((w[0].position - clash_core::Vec3::new(2.0, 0.0, 0.0)).length() < 1e-9);
    }

    #[test]
    fn bad_heatmaps_are_errors() {
        assert!(matches!(
            softmax(&[0.0; 100]),
            Err(WaypointError::HeatmapShape { got: 100, .. })
        ));
        let mut v = vec![0.0f32; ANGLES * DISTANCES];
        v[7] = f32::NAN;
        assert!(matches!(
            softmax(&v),
            Err(WaypointError::HeatmapValue { index: 7, .. })
        ));
    }
}
