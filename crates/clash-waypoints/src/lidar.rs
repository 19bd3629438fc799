//! The training-free LiDAR clustering waypoint predictor (paper Algorithm 2).
//!
//! 1. A robot-centred cost map (default 120 × 120 cells at 0.05 m) from the scan alone: cells
//!    a ray passes through are observed free, ray end points are occupied, the rest unknown;
//!    the distance to the nearest occupied cell (exact Euclidean distance transform) gives
//!    the cost, and cells closer than the robot radius plus a margin are not navigable.
//! 2. Navigable cells reachable from the robot (flood fill).
//! 3. K-means (k-means++ seeding, seeded ChaCha RNG) over the reachable cells.
//! 4. Centres snapped to their cluster's nearest member (a centroid of a bent cluster can lie in
//!    an obstacle), then filtered: too close to obstacles, too close to the robot, or too close
//!    to a bigger cluster's centre.
//! 5. Output in the robot frame (distance, heading) and the world frame.
//!
//! It uses no map knowledge, so the same code runs on a robot's `LaserScan`.

use crate::{Waypoint, WaypointError};
use clash_core::{LidarScan, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Every parameter of the predictor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    /// Cells per side of the square cost map (paper: 120).
    pub grid_cells: usize,
    /// Cell size (paper: 0.05 m).
    pub resolution_m: f64,
    /// Robot radius (Habitat agent: 0.1 m).
    pub robot_radius_m: f64,
    /// Extra clearance added to the radius when inflating obstacles.
    pub inflation_margin_m: f64,
    /// Number of clusters (paper: K = 10).
    pub clusters: usize,
    pub max_iterations: usize,
    /// K-means stops when no centre moves more than this (metres).
    pub tolerance_m: f64,
    /// Drop centres whose clearance to the nearest obstacle is below this.
    pub min_obstacle_distance_m: f64,
    /// Drop centres closer than this to the robot.
    pub min_robot_distance_m: f64,
    /// Drop centres closer than this to a kept (bigger) cluster's centre.
    pub min_separation_m: f64,
    /// Navigable cells within this distance of the robot seed the reachability flood fill.
    pub seed_radius_m: f64,
    pub seed: u64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            grid_cells: 120,
            resolution_m: 0.05,
            robot_radius_m: 0.1,
            inflation_margin_m: 0.15,
            clusters: 10,
            max_iterations: 50,
            tolerance_m: 1e-3,
            min_obstacle_distance_m: 0.3,
            min_robot_distance_m: 0.5,
            min_separation_m: 0.75,
            seed_radius_m: 0.5,
            seed: 0,
        }
    }
}

/// Waypoints plus what the predictor had to work with.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarPrediction {
    pub waypoints: Vec<Waypoint>,
    /// Rays with NaN or negative ranges, skipped (counted so that callers can log them).
    pub invalid_rays: usize,
    /// Reachable navigable cells that were clustered.
    pub reachable_cells: usize,
    /// Their centres in the robot frame (forward, left), the points K-means saw.
    pub points: Vec<(f64, f64)>,
}

/// The predictor with its scratch buffers (reused between scans).
#[derive(Debug, Clone)]
pub struct LidarWaypointPredictor {
    pub config: LidarConfig,
}

impl LidarWaypointPredictor {
    pub fn new(config: LidarConfig) -> Result<Self, WaypointError> {
        if config.grid_cells < 4
            || !config.resolution_m.is_finite()
            || config.resolution_m <= 0.0
            || config.clusters == 0
        {
            return Err(WaypointError::Config(format!(
                "grid_cells {} / resolution {} / clusters {} are not usable",
                config.grid_cells, config.resolution_m, config.clusters
            )));
        }
        Ok(Self { config })
    }

    /// Predict waypoints from one scan taken at `pose`.
    pub fn predict(&self, scan: &LidarScan, pose: &Pose) -> Result<LidarPrediction, WaypointError> {
        let c = &self.config;
        if scan.ranges_m.is_empty() {
            return Err(WaypointError::EmptyScan);
        }
        if !(scan.angle_increment_rad.is_finite() && scan.angle_increment_rad > 0.0) {
            return Err(WaypointError::BadIncrement(scan.angle_increment_rad));
        }
        let n = c.grid_cells;
        let res = c.resolution_m;
        let half = n as f64 * res / 2.0;
        // Robot frame: u = forward, v = left. Cell (a, b) has centre (u, v) =
        // (−half + (a + ½)·res, −half + (b + ½)·res).
        let cell = |u: f64, v: f64| -> Option<usize> {
            let a = ((u + half) / res).floor();
            let b = ((v + half) / res).floor();
            (a >= 0.0 && b >= 0.0 && (a as usize) < n && (b as usize) < n)
                .then(|| b as usize * n + a as usize)
        };
        const UNKNOWN: u8 = 0;
        const FREE: u8 = 1;
        const OCCUPIED: u8 = 2;
        let mut state = vec![UNKNOWN; n * n];
        let mut hits: Vec<usize> = Vec::new();
        let mut invalid = 0;
        let reach = half * std::f64::consts::SQRT_2;
        for (k, &r) in scan.ranges_m.iter().enumerate() {
            let r = r as f64;
            if r.is_nan() || r < 0.0 {
                invalid += 1;
                continue;
            }
            let a = k as f64 * scan.angle_increment_rad;
            let (du, dv) = (a.cos(), a.sin());
            // Infinite = no return within range: free as far as the map reaches.
            let free_to = if r.is_finite() {
                r.min(reach)
            } else {
                reach.min(scan.range_max_m.max(0.0))
            };
            let steps = (free_to / (res * 0.5)).ceil() as usize;
            for s in 0..steps {
                let t = s as f64 * res * 0.5;
                if let Some(i) = cell(du * t, dv * t) {
                    if state[i] == UNKNOWN {
                        state[i] = FREE;
                    }
                }
            }
            if r.is_finite() && r <= scan.range_max_m {
                if let Some(i) = cell(du * r, dv * r) {
                    hits.push(i);
                }
            }
        }
        if invalid == scan.ranges_m.len() {
            return Err(WaypointError::NoValidRays { rays: invalid });
        }
        for &i in &hits {
            state[i] = OCCUPIED;
        }
        let dist = distance_transform(&state.iter().map(|s| *s == OCCUPIED).collect::<Vec<_>>(), n);
        let inflate_cells = (c.robot_radius_m + c.inflation_margin_m) / res;
        let navigable: Vec<bool> = (0..n * n)
            .map(|i| state[i] == FREE && dist[i] > inflate_cells)
            .collect();
        let centre = |i: usize| ((i % n) as f64 + 0.5) * res - half;
        let centre_v = |i: usize| ((i / n) as f64 + 0.5) * res - half;
        // Flood fill from navigable cells near the robot.
        let mut reachable = vec![false; n * n];
        let mut stack: Vec<usize> = (0..n * n)
            .filter(|&i| navigable[i] && centre(i).hypot(centre_v(i)) <= c.seed_radius_m)
            .collect();
        for &i in &stack {
            reachable[i] = true;
        }
        while let Some(i) = stack.pop() {
            let (a, b) = (i % n, i / n);
            let mut visit = |j: usize| {
                if navigable[j] && !reachable[j] {
                    reachable[j] = true;
                    stack.push(j);
                }
            };
            if a > 0 {
                visit(i - 1);
            }
            if a + 1 < n {
                visit(i + 1);
            }
            if b > 0 {
                visit(i - n);
            }
            if b + 1 < n {
                visit(i + n);
            }
        }
        let points: Vec<(f64, f64, usize)> = (0..n * n)
            .filter(|&i| reachable[i])
            .map(|i| (centre(i), centre_v(i), i))
            .collect();
        let reachable_cells = points.len();
        if points.is_empty() {
            return Ok(LidarPrediction {
                waypoints: Vec::new(),
                invalid_rays: invalid,
                reachable_cells,
                points: Vec::new(),
            });
        }
        let xy: Vec<(f64, f64)> = points.iter().map(|p| (p.0, p.1)).collect();
        let (centres, assign) = kmeans(&xy, c.clusters, c.max_iterations, c.tolerance_m, c.seed);
        // Snap each centre to its nearest member and score it by cluster size.
        let mut cands: Vec<(f64, f64, f64, usize)> = Vec::new(); // (u, v, share, cell)
        for (k, &(cu, cv)) in centres.iter().enumerate() {
            let members: Vec<usize> = (0..xy.len()).filter(|&p| assign[p] == k).collect();
            if members.is_empty() {
                continue;
            }
            let best = members
                .iter()
                .copied()
                .min_by(|&a, &b| {
                    ((xy[a].0 - cu).powi(2) + (xy[a].1 - cv).powi(2))
                        .total_cmp(&((xy[b].0 - cu).powi(2) + (xy[b].1 - cv).powi(2)))
                })
                .unwrap_or(members[0]);
            cands.push((
                xy[best].0,
                xy[best].1,
                members.len() as f64 / xy.len() as f64,
                points[best].2,
            ));
        }
        cands.sort_by(|a, b| b.2.total_cmp(&a.2).then(a.3.cmp(&b.3)));
        let mut kept: Vec<(f64, f64, f64)> = Vec::new();
        for (u, v, share, i) in cands {
            let clearance = dist[i] * res;
            if clearance < c.min_obstacle_distance_m || u.hypot(v) < c.min_robot_distance_m {
                continue;
            }
            if kept
                .iter()
                .any(|k| (k.0 - u).hypot(k.1 - v) < c.min_separation_m)
            {
                continue;
            }
            kept.push((u, v, share));
        }
        let waypoints = kept
            .into_iter()
            .map(|(u, v, share)| Waypoint::from_polar(pose, u.hypot(v), v.atan2(u), share))
            .collect();
        Ok(LidarPrediction {
            waypoints,
            invalid_rays: invalid,
            reachable_cells,
            points: xy,
        })
    }
}

/// Exact Euclidean distance (in cells) from every cell to the nearest `true` cell
/// (Felzenszwalb & Huttenlocher's separable transform). Infinite where there is none.
pub fn distance_transform(occupied: &[bool], n: usize) -> Vec<f64> {
    let inf = 1e20;
    let mut f: Vec<f64> = occupied
        .iter()
        .map(|&o| if o { 0.0 } else { inf })
        .collect();
    let mut buf = vec![0.0; n];
    let mut out = vec![0.0; n];
    // Columns then rows, on squared distances.
    for a in 0..n {
        for b in 0..n {
            buf[b] = f[b * n + a];
        }
        edt_1d(&buf, &mut out);
        for b in 0..n {
            f[b * n + a] = out[b];
        }
    }
    for b in 0..n {
        buf.copy_from_slice(&f[b * n..(b + 1) * n]);
        edt_1d(&buf, &mut out);
        f[b * n..(b + 1) * n].copy_from_slice(&out);
    }
    f.into_iter()
        .map(|d| {
            if d >= inf / 2.0 {
                f64::INFINITY
            } else {
                d.sqrt()
            }
        })
        .collect()
}

/// 1-D squared distance transform of a sampled function (lower envelope of parabolas).
fn edt_1d(f: &[f64], d: &mut [f64]) {
    let n = f.len();
    let mut v = vec![0usize; n];
    let mut z = vec![0.0f64; n + 1];
    let mut k = 0;
    z[0] = f64::NEG_INFINITY;
    z[1] = f64::INFINITY;
    for q in 1..n {
        loop {
            let p = v[k];
            let s = ((f[q] + (q * q) as f64) - (f[p] + (p * p) as f64))
                / (2.0 * q as f64 - 2.0 * p as f64);
            if s <= z[k] && k > 0 {
                k -= 1;
                continue;
            }
            if s <= z[k] {
                // k == 0 and the new parabola dominates everywhere.
                v[0] = q;
                z[0] = f64::NEG_INFINITY;
                z[1] = f64::INFINITY;
                break;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
            break;
        }
    }
    k = 0;
    for (q, dq) in d.iter_mut().enumerate().take(n) {
        while z[k + 1] < q as f64 {
            k += 1;
        }
        let p = v[k];
        *dq = (q as f64 - p as f64).powi(2) + f[p];
    }
}

/// Lloyd's K-means with k-means++ seeding. Returns centres and the cluster of every point.
///
/// The assignment pass, where the time goes, runs several points at once in SIMD lanes
/// ([`Assign`]); its arithmetic (`dx·dx + dy·dy`, no fused multiply-add), the order of the
/// comparisons and their strict `<` (ties go to the lower centre) are the scalar loop's, so
/// the result is bit for bit the same (`tests::kmeans_matches_the_per_point_reference`).
pub fn kmeans(
    points: &[(f64, f64)],
    k: usize,
    max_iter: usize,
    tol: f64,
    seed: u64,
) -> (Vec<(f64, f64)>, Vec<usize>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = k.min(points.len()).max(1);
    let d2 = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2);
    let mut centres = vec![points[rng.gen_range(0..points.len())]];
    let mut nearest: Vec<f64> = points.iter().map(|p| d2(*p, centres[0])).collect();
    while centres.len() < k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let mut t = rng.gen::<f64>() * total;
            let mut idx = points.len() - 1;
            for (i, w) in nearest.iter().enumerate() {
                if t < *w {
                    idx = i;
                    break;
                }
                t -= w;
            }
            idx
        } else {
            rng.gen_range(0..points.len())
        };
        centres.push(points[pick]);
        for (i, p) in points.iter().enumerate() {
            nearest[i] = nearest[i].min(d2(*p, points[pick]));
        }
    }
    let xs: Vec<f64> = points.iter().map(|p| p.0).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.1).collect();
    let mut assign = vec![0u64; points.len()];
    let arch = pulp::Arch::new();
    for _ in 0..max_iter.max(1) {
        arch.dispatch(Assign {
            xs: &xs,
            ys: &ys,
            centres: &centres,
            assign: &mut assign,
        });
        let mut sums = vec![(0.0, 0.0, 0usize); centres.len()];
        for (i, p) in points.iter().enumerate() {
            let s = &mut sums[assign[i] as usize];
            s.0 += p.0;
            s.1 += p.1;
            s.2 += 1;
        }
        let mut shift: f64 = 0.0;
        for (c, s) in sums.iter().enumerate() {
            if s.2 > 0 {
                let n = (s.0 / s.2 as f64, s.1 / s.2 as f64);
                shift = shift.max(d2(n, centres[c]).sqrt());
                centres[c] = n;
            }
        }
        if shift < tol {
            break;
        }
    }
    (centres, assign.into_iter().map(|a| a as usize).collect())
}

/// One assignment pass: each point's nearest centre (the first of equals), lanes of points
/// at a time, chosen for this CPU at run time (AVX2 on x86-64 where present, NEON on
/// aarch64, scalar otherwise).
struct Assign<'a> {
    xs: &'a [f64],
    ys: &'a [f64],
    centres: &'a [(f64, f64)],
    assign: &'a mut [u64],
}

impl pulp::WithSimd for Assign<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let Assign {
            xs,
            ys,
            centres,
            assign,
        } = self;
        let (xh, xt) = S::as_simd_f64s(xs);
        let (yh, yt) = S::as_simd_f64s(ys);
        let (ah, at) = S::as_mut_simd_u64s(assign);
        for ((x, y), a) in xh.iter().zip(yh).zip(ah.iter_mut()) {
            let mut best = simd.splat_f64s(f64::INFINITY);
            let mut arg = simd.splat_u64s(0);
            for (c, cen) in centres.iter().enumerate() {
                let dx = simd.sub_f64s(*x, simd.splat_f64s(cen.0));
                let dy = simd.sub_f64s(*y, simd.splat_f64s(cen.1));
                let d = simd.add_f64s(simd.mul_f64s(dx, dx), simd.mul_f64s(dy, dy));
                let closer = simd.less_than_f64s(d, best);
                best = simd.select_f64s(closer, d, best);
                arg = simd.select_u64s(closer, simd.splat_u64s(c as u64), arg);
            }
            *a = arg;
        }
        for ((x, y), a) in xt.iter().zip(yt).zip(at.iter_mut()) {
            let mut best = f64::INFINITY;
            for (c, cen) in centres.iter().enumerate() {
                let (dx, dy) = (x - cen.0, y - cen.1);
                let d = dx * dx + dy * dy;
                if d < best {
                    best = d;
                    *a = c as u64;
                }
            }
        }
    }
}

impl crate::WaypointPredictor for LidarWaypointPredictor {
    fn name(&self) -> &str {
        "lidar"
    }
    fn needs_lidar(&self) -> bool {
        true
    }
    fn predict(
        &mut self,
        obs: &clash_core::Observation,
    ) -> Result<Vec<Waypoint>, crate::PredictError> {
        let scan = obs
            .lidar
            .as_ref()
            .ok_or(crate::PredictError::Missing("a LiDAR scan"))?;
        Ok(LidarWaypointPredictor::predict(self, scan, &obs.pose)?.waypoints)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The per-point K-means before the SIMD assignment pass: the reference.
    fn kmeans_reference(
        points: &[(f64, f64)],
        k: usize,
        max_iter: usize,
        tol: f64,
        seed: u64,
    ) -> (Vec<(f64, f64)>, Vec<usize>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let k = k.min(points.len()).max(1);
        let d2 = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2);
        let mut centres = vec![points[rng.gen_range(0..points.len())]];
        let mut nearest: Vec<f64> = points.iter().map(|p| d2(*p, centres[0])).collect();
        while centres.len() < k {
            let total: f64 = nearest.iter().sum();
            let pick = if total > 0.0 {
                let mut t = rng.gen::<f64>() * total;
                let mut idx = points.len() - 1;
                for (i, w) in nearest.iter().enumerate() {
                    if t < *w {
                        idx = i;
                        break;
                    }
                    t -= w;
                }
                idx
            } else {
                rng.gen_range(0..points.len())
            };
            centres.push(points[pick]);
            for (i, p) in points.iter().enumerate() {
                nearest[i] = nearest[i].min(d2(*p, points[pick]));
            }
        }
        let mut assign = vec![0usize; points.len()];
        for _ in 0..max_iter.max(1) {
            for (i, p) in points.iter().enumerate() {
                let mut best = 0;
                let mut bd = f64::INFINITY;
                for (c, cen) in centres.iter().enumerate() {
                    let d = d2(*p, *cen);
                    if d < bd {
                        bd = d;
                        best = c;
                    }
                }
                assign[i] = best;
            }
            let mut sums = vec![(0.0, 0.0, 0usize); centres.len()];
            for (i, p) in points.iter().enumerate() {
                let s = &mut sums[assign[i]];
                s.0 += p.0;
                s.1 += p.1;
                s.2 += 1;
            }
            let mut shift: f64 = 0.0;
            for (c, s) in sums.iter().enumerate() {
                if s.2 > 0 {
                    let n = (s.0 / s.2 as f64, s.1 / s.2 as f64);
                    shift = shift.max(d2(n, centres[c]).sqrt());
                    centres[c] = n;
                }
            }
            if shift < tol {
                break;
            }
        }
        (centres, assign)
    }

    /// Bit-identical centres and assignments on cell-centre grids (exact ties included) and
    /// on random clouds, over seeds and cluster counts, lane tails included.
    #[test]
    fn kmeans_matches_the_per_point_reference() {
        let mut sets: Vec<Vec<(f64, f64)>> = Vec::new();
        for w in [3usize, 17, 60] {
            sets.push(
                (0..w * w)
                    .map(|i| {
                        (
                            ((i % w) as f64 + 0.5) * 0.05 - 3.0,
                            ((i / w) as f64 + 0.5) * 0.05 - 3.0,
                        )
                    })
                    .collect(),
            );
        }
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for n in [1usize, 5, 999, 4001] {
            sets.push(
                (0..n)
                    .map(|_| (rng.gen_range(-3.0..3.0), rng.gen_range(-3.0..3.0)))
                    .collect(),
            );
        }
        for pts in &sets {
            for (k, seed) in [(1usize, 0u64), (10, 0), (10, 7), (24, 3)] {
                let a = kmeans(pts, k, 50, 1e-3, seed);
                let b = kmeans_reference(pts, k, 50, 1e-3, seed);
                assert_eq!(a.1, b.1, "assignments, {} points, k {k}", pts.len());
                for (p, q) in a.0.iter().zip(&b.0) {
                    assert_eq!(
                        (p.0.to_bits(), p.1.to_bits()),
                        (q.0.to_bits(), q.1.to_bits())
                    );
                }
            }
        }
    }

    #[test]
    fn distance_transform_matches_brute_force() {
        let n = 17;
        let mut occ = vec![false; n * n];
        for &(a, b) in &[(3usize, 4usize), (10, 12), (16, 0), (8, 8)] {
            occ[b * n + a] = true;
        }
        let d = distance_transform(&occ, n);
        for b in 0..n {
            for a in 0..n {
                let brute = (0..n * n)
                    .filter(|&i| occ[i])
                    .map(|i| {
                        (((i % n) as f64 - a as f64).powi(2) + ((i / n) as f64 - b as f64).powi(2))
                            .sqrt()
                    })
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    (d[b * n + a] - brute).abs() < 1e-9,
                    "({a},{b}): {} vs {brute}",
                    d[b * n + a]
                );
            }
        }
    }

    #[test]
    fn kmeans_finds_two_blobs() {
        let mut pts = Vec::new();
        for i in 0..50 {
            let t = i as f64 * 0.01;
            pts.push((t, 0.0));
            pts.push((10.0 + t, 5.0));
        }
        let (c, _) = kmeans(&pts, 2, 100, 1e-9, 3);
        let mut c = c;
        c.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert!(
            (c[0].0 - 0.245).abs() < 1e-9 && (c[1].0 - 10.245).abs() < 1e-9,
            "{c:?}"
        );
    }
}
