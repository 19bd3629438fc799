//! The walls of a house, with the doorway gaps.

use super::HouseConfig;
use crate::scene::*;

/// Walls along every room edge, each interior boundary emitted once (as the min-x or min-z
/// edge of the room beyond it), plus the footprint's max-x and max-z sides; doorway gaps cut.
pub(super) fn build_walls(
    rooms: &[Room],
    footprint: &Rect,
    doors: &[Doorway],
    cfg: &HouseConfig,
) -> Vec<Box3> {
    let mut segs: Vec<(bool, f64, f64, f64)> = Vec::new(); // (along_x, line, lo, hi)
    for r in rooms {
        segs.push((false, r.rect.min[0], r.rect.min[1], r.rect.max[1]));
        segs.push((true, r.rect.min[1], r.rect.min[0], r.rect.max[0]));
    }
    segs.push((false, footprint.max[0], footprint.min[1], footprint.max[1]));
    segs.push((true, footprint.max[1], footprint.min[0], footprint.max[0]));
    let h = cfg.ceiling_height_m;
    let t = cfg.wall_thickness_m / 2.0;
    let mut walls = Vec::new();
    for (along_x, line, lo, hi) in segs {
        let mut pieces = vec![(lo, hi)];
        for d in doors {
            let (d_line, d_c) = if along_x {
                (d.center[1], d.center[0])
            } else {
                (d.center[0], d.center[1])
            };
            if (d.axis == 'x') != along_x || (d_line - line).abs() > 1e-6 {
                continue;
            }
            let (g0, g1) = (d_c - d.width_m / 2.0, d_c + d.width_m / 2.0);
            pieces = pieces
                .into_iter()
                .flat_map(|(a, b)| {
                    let mut out = Vec::new();
                    if g0 > a {
                        out.push((a, g0.min(b)));
                    }
                    if g1 < b {
                        out.push((g1.max(a), b));
                    }
                    out
                })
                .filter(|(a, b)| b - a > 1e-6)
                .collect();
        }
        for (a, b) in pieces {
            // Extend by half a thickness so that corners close.
            let (a, b) = (a - t, b + t);
            walls.push(if along_x {
                Box3::new([a, 0.0, line - t], [b, h, line + t])
            } else {
                Box3::new([line - t, 0.0, a], [line + t, h, b])
            });
        }
    }
    walls
}
