//! The training-free LiDAR clustering waypoint predictor (paper Algorithm 2).
//!
//! 1. A robot-centred cost map (default 120 × 120 cells at 0.05 m) from the scan alone: cells
//!    a ray passes through are observed free, ray end points are occupied, the rest unknown;
//!    cells within the robot radius plus a margin of an occupied cell (Euclidean, exact: a
//!    disc stamped around each occupied cell, the same cells as thresholding an exact
//!    distance transform) are not navigable.
//! 2. Navigable cells reachable from the robot (a 4-connected flood fill, a row span at a
//!    time).
//! 3. K-means (k-means++ seeding, seeded ChaCha RNG) over the reachable cells
//!    ([`kmeans_grid`], which uses their being cells of a grid).
//! 4. Centres snapped to their cluster's nearest member (a centroid of a bent cluster can lie in
//!    an obstacle), then filtered: too close to obstacles (the exact distance to the nearest
//!    occupied cell), too close to the robot, or too close to a bigger cluster's centre.
//! 5. Output in the robot frame (distance, heading) and the world frame.
//!
//! Step 1 walks a table of the cells each ray direction crosses, built at the first scan of a
//! geometry (`RayTable`), instead of converting every half-cell sample to a cell at every scan.
//! Waypoints are bit for bit those of the first, per-cell implementation (kept as the
//! reference in `tests/lidar_reference.rs`, compared on the 300 `clash bench waypoints`
//! scans); [`LidarWaypointPredictor::predict_profiled`] times each stage (`clash bench
//! waypoints`; its numbers and their history are in docs/results.md).
//!
//! It uses no map knowledge, so the same code runs on a robot's `LaserScan`.

use crate::{Waypoint, WaypointError};
use clash_core::{LidarScan, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::sync::{Arc, Mutex};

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

/// The predictor. (Its buffers are allocated per scan: a dozen allocations of at most
/// 14 400 cells, microseconds against the stages `clash bench waypoints` prints.)
#[derive(Debug, Clone)]
pub struct LidarWaypointPredictor {
    pub config: LidarConfig,
    /// The cells each ray direction crosses, built at the first scan of a geometry (shared
    /// by clones).
    rays: Arc<Mutex<Option<Arc<RayTable>>>>,
}

/// For one scan geometry (ray count and spacing) and grid: each ray's direction, its
/// sample cap at the map's edge, and the cells its half-cell samples fall in, each with
/// the first sample that reaches it. Marking a ray's free cells is then a walk along its
/// list, where the samples were each converted to a cell at every scan; the cells are the
/// same (the same arithmetic made the list).
#[derive(Debug)]
struct RayTable {
    key: (usize, u64, usize, u64),
    dirs: Vec<(f64, f64)>,
    caps: Vec<usize>,
    /// Ray k's entries are `start[k]..start[k + 1]` of `first_sample` and `cell`.
    start: Vec<usize>,
    first_sample: Vec<u32>,
    cell: Vec<u32>,
}

impl RayTable {
    fn key(c: &LidarConfig, rays: usize, increment: f64) -> (usize, u64, usize, u64) {
        (
            c.grid_cells,
            c.resolution_m.to_bits(),
            rays,
            increment.to_bits(),
        )
    }

    fn new(c: &LidarConfig, rays: usize, increment: f64) -> Self {
        let n = c.grid_cells;
        let res = c.resolution_m;
        let half = n as f64 * res / 2.0;
        let reach = half * std::f64::consts::SQRT_2;
        let ts: Vec<f64> = (0..(reach / (res * 0.5)).ceil() as usize + 1)
            .map(|s| s as f64 * res * 0.5)
            .collect();
        let mut t = Self {
            key: Self::key(c, rays, increment),
            dirs: Vec::with_capacity(rays),
            caps: Vec::with_capacity(rays),
            start: Vec::with_capacity(rays + 1),
            first_sample: Vec::new(),
            cell: Vec::new(),
        };
        for k in 0..rays {
            let a = k as f64 * increment;
            let (du, dv) = (a.cos(), a.sin());
            // The cell index along a ray is monotone in t and the map is convex, so once a
            // sample leaves the map every later one is outside too (two of slack).
            let exit = half / du.abs().max(dv.abs()) / (res * 0.5);
            let cap = (exit as usize + 2).min(ts.len());
            t.dirs.push((du, dv));
            t.caps.push(cap);
            t.start.push(t.cell.len());
            let mut last = usize::MAX;
            for (s, &ts) in ts[..cap].iter().enumerate() {
                let x = (du * ts + half) / res;
                let y = (dv * ts + half) / res;
                // `floor(x) >= 0` exactly when `x >= 0`, and then `x as usize` truncates to
                // the same integer.
                if !(x >= 0.0 && y >= 0.0 && (x as usize) < n && (y as usize) < n) {
                    break;
                }
                let i = y as usize * n + x as usize;
                if i != last {
                    t.first_sample.push(s as u32);
                    t.cell.push(i as u32);
                    last = i;
                }
            }
        }
        t.start.push(t.cell.len());
        t
    }
}

impl LidarWaypointPredictor {
    pub fn new(config: LidarConfig) -> Result<Self, WaypointError> {
        if config.grid_cells < 4
            || !config.resolution_m.is_finite()
            || config.resolution_m <= 0.0
            || config.clusters == 0
            || !(config.robot_radius_m + config.inflation_margin_m).is_finite()
            || config.robot_radius_m + config.inflation_margin_m < 0.0
        {
            return Err(WaypointError::Config(format!(
                "grid_cells {} / resolution {} / clusters {} / robot radius {} + inflation margin {} are not usable",
                config.grid_cells, config.resolution_m, config.clusters, config.robot_radius_m, config.inflation_margin_m
            )));
        }
        Ok(Self {
            config,
            rays: Arc::new(Mutex::new(None)),
        })
    }

    /// The ray table of this scan's geometry (built once, then shared).
    fn ray_table(&self, scan: &LidarScan) -> Arc<RayTable> {
        let key = RayTable::key(&self.config, scan.ranges_m.len(), scan.angle_increment_rad);
        // A poisoned lock only means another thread panicked while building; the table is
        // rebuilt then.
        let mut slot = self.rays.lock().unwrap_or_else(|p| p.into_inner());
        match slot.as_ref() {
            Some(t) if t.key == key => t.clone(),
            _ => {
                let t = Arc::new(RayTable::new(
                    &self.config,
                    scan.ranges_m.len(),
                    scan.angle_increment_rad,
                ));
                *slot = Some(t.clone());
                t
            }
        }
    }

    /// Predict waypoints from one scan taken at `pose`.
    pub fn predict(&self, scan: &LidarScan, pose: &Pose) -> Result<LidarPrediction, WaypointError> {
        self.run(scan, pose, None)
    }

    /// [`Self::predict`], also returning how long each stage took (for `clash bench
    /// waypoints`: where the time goes).
    pub fn predict_profiled(
        &self,
        scan: &LidarScan,
        pose: &Pose,
    ) -> Result<(LidarPrediction, StageTimes), WaypointError> {
        let mut times = StageTimes::default();
        let out = self.run(scan, pose, Some(&mut times))?;
        Ok((out, times))
    }

    fn run(
        &self,
        scan: &LidarScan,
        pose: &Pose,
        mut times: Option<&mut StageTimes>,
    ) -> Result<LidarPrediction, WaypointError> {
        let c = &self.config;
        if scan.ranges_m.is_empty() {
            return Err(WaypointError::EmptyScan);
        }
        if !(scan.angle_increment_rad.is_finite() && scan.angle_increment_rad > 0.0) {
            return Err(WaypointError::BadIncrement(scan.angle_increment_rad));
        }
        let mut clock = Stopwatch::new(times.is_some());
        let n = c.grid_cells;
        let res = c.resolution_m;
        let half = n as f64 * res / 2.0;
        let (state, occupied, invalid) = self.cost_map(scan);
        if invalid == scan.ranges_m.len() {
            return Err(WaypointError::NoValidRays { rays: invalid });
        }
        let rays_ms = clock.lap();
        let inflate_cells = (c.robot_radius_m + c.inflation_margin_m) / res;
        let blocked = inflated(&occupied, n, inflate_cells);
        let distance_ms = clock.lap();
        // 0: not navigable, 1: navigable, not reached yet, 2: reached.
        let mut mark: Vec<u8> = state
            .iter()
            .zip(&blocked)
            .map(|(s, b)| u8::from(*s == FREE && !*b))
            .collect();
        flood_fill(&mut mark, c);
        let reached = ReachedCells::of(&mark, n, res, half);
        let flood_ms = clock.lap();
        let reachable_cells = reached.cells.len();
        if reached.cells.is_empty() {
            if let Some(t) = times.as_deref_mut() {
                *t = StageTimes {
                    rays_ms,
                    distance_ms,
                    flood_ms,
                    ..StageTimes::default()
                };
            }
            return Ok(LidarPrediction {
                waypoints: Vec::new(),
                invalid_rays: invalid,
                reachable_cells,
                points: Vec::new(),
            });
        }
        // K-means on the cells' indices (exact sums; [`kmeans_grid`]).
        let fit = kmeans_grid(
            &reached.cols,
            &reached.rows,
            res,
            half,
            c.clusters,
            c.max_iterations,
            c.tolerance_m,
            c.seed,
        );
        let kmeans_ms = clock.lap();
        let kept = select_centres(c, &fit, &reached, &occupied);
        let waypoints = kept
            .into_iter()
            .map(|(u, v, share)| Waypoint::from_polar(pose, u.hypot(v), v.atan2(u), share))
            .collect();
        if let Some(t) = times {
            *t = StageTimes {
                rays_ms,
                distance_ms,
                flood_ms,
                kmeans_ms,
                select_ms: clock.lap(),
                points: reachable_cells,
                kmeans_iterations: fit.iterations,
            };
        }
        Ok(LidarPrediction {
            waypoints,
            invalid_rays: invalid,
            reachable_cells,
            points: reached.xs.into_iter().zip(reached.ys).collect(),
        })
    }

    /// Step 1: the cell states from the rays, and the number of invalid rays. A ray marks the
    /// cells of samples every half cell free up to its return (or the map's reach), and the
    /// cell of its return occupied.
    fn cost_map(&self, scan: &LidarScan) -> (Vec<u8>, Vec<usize>, usize) {
        let c = &self.config;
        let n = c.grid_cells;
        let res = c.resolution_m;
        let half = n as f64 * res / 2.0;
        // Robot frame: u = forward, v = left. Cell (a, b) has centre (u, v) =
        // (−half + (a + ½)·res, −half + (b + ½)·res).
        // `floor(x) >= 0` exactly when `x >= 0`, and then `x as usize` truncates to the same
        // integer: no call to `floor`, which is a library call on baseline x86-64 (no SSE4.1).
        let cell = |u: f64, v: f64| -> Option<usize> {
            let a = (u + half) / res;
            let b = (v + half) / res;
            (a >= 0.0 && b >= 0.0 && (a as usize) < n && (b as usize) < n)
                .then(|| b as usize * n + a as usize)
        };
        let mut state = vec![UNKNOWN; n * n];
        let mut hits: Vec<usize> = Vec::with_capacity(scan.ranges_m.len());
        let mut invalid = 0;
        let reach = half * std::f64::consts::SQRT_2;
        let table = self.ray_table(scan);
        for (k, &r) in scan.ranges_m.iter().enumerate() {
            let r = r as f64;
            if r.is_nan() || r < 0.0 {
                invalid += 1;
                continue;
            }
            let (du, dv) = table.dirs[k];
            // Infinite = no return within range: free as far as the map reaches.
            let free_to = if r.is_finite() {
                r.min(reach)
            } else {
                reach.min(scan.range_max_m.max(0.0))
            };
            // Samples every half cell up to `free_to` (none past the map's edge).
            let steps = ((free_to / (res * 0.5)).ceil() as usize).min(table.caps[k]);
            let span = table.start[k]..table.start[k + 1];
            // The ray's cells whose first sample comes before `steps` (first samples rise
            // along the list), all free: no cell is occupied until every ray is walked.
            let before =
                table.first_sample[span.clone()].partition_point(|&s| (s as usize) < steps);
            for &i in &table.cell[span][..before] {
                state[i as usize] = FREE;
            }
            if r.is_finite() && r <= scan.range_max_m {
                if let Some(i) = cell(du * r, dv * r) {
                    hits.push(i);
                }
            }
        }
        let mut occupied = Vec::with_capacity(hits.len());
        for &i in &hits {
            if state[i] != OCCUPIED {
                state[i] = OCCUPIED;
                occupied.push(i);
            }
        }
        (state, occupied, invalid)
    }
}

/// Cells within `radius_cells` of an occupied cell (Euclidean, centre to centre): a disc
/// stamped around each occupied cell, row span by row span. The disc holds exactly the
/// integer offsets whose `sqrt(da² + db²)` is at most the radius, so a cell is marked exactly
/// when its exact Euclidean distance to the nearest occupied cell is `<= radius_cells` (the
/// square root is monotone and squared distances are integers); [`clearance_cells`] gives the
/// distance itself where it is needed. Costs the occupied cells times the disc, not the whole grid.
fn inflated(occupied: &[usize], n: usize, radius_cells: f64) -> Vec<bool> {
    let mut blocked = vec![false; n * n];
    if radius_cells.is_nan() || radius_cells < 0.0 {
        return blocked;
    }
    let r = (radius_cells.min(n as f64) as usize).min(n);
    // Half-width of the disc in each row offset db = 0..=r.
    let spans: Vec<Option<usize>> = (0..=r)
        .map(|db| {
            (0..=r)
                .rev()
                .find(|&da| (((da * da + db * db) as f64).sqrt()) <= radius_cells)
        })
        .collect();
    for &i in occupied {
        let (a0, b0) = (i % n, i / n);
        for (db, w) in spans.iter().enumerate() {
            let Some(w) = *w else { continue };
            let (lo, hi) = (a0.saturating_sub(w), (a0 + w).min(n - 1));
            for b in [b0.checked_sub(db), (db > 0).then_some(b0 + db)]
                .into_iter()
                .flatten()
                .filter(|&b| b < n)
            {
                blocked[b * n + lo..=b * n + hi].fill(true);
            }
        }
    }
    blocked
}

/// Cells' (column, row), for [`clearance_cells`].
fn cells_at(cells: &[usize], n: usize) -> Vec<(i32, i32)> {
    cells
        .iter()
        .map(|&j| ((j % n) as i32, (j / n) as i32))
        .collect()
}

/// Distance in cells from cell `i` to the nearest occupied cell (`occupied_at`, from
/// [`cells_at`]; infinite when there is none): the same number an exact distance transform
/// gives there.
fn clearance_cells(occupied_at: &[(i32, i32)], n: usize, i: usize) -> f64 {
    let (a, b) = ((i % n) as i32, (i / n) as i32);
    occupied_at
        .iter()
        .map(|&(ja, jb)| {
            let (da, db) = (ja - a, jb - b);
            da * da + db * db
        })
        .min()
        .map_or(f64::INFINITY, |d2| (d2 as f64).sqrt())
}

const UNKNOWN: u8 = 0;
const FREE: u8 = 1;
const OCCUPIED: u8 = 2;

/// Milliseconds per stage of one prediction ([`LidarWaypointPredictor::predict_profiled`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageTimes {
    /// Ray casting into the cost map.
    pub rays_ms: f64,
    /// The Euclidean distance transform.
    pub distance_ms: f64,
    /// Navigability, the flood fill and the point list.
    pub flood_ms: f64,
    pub kmeans_ms: f64,
    /// Snapping, scoring and filtering the centres.
    pub select_ms: f64,
    /// Points clustered.
    pub points: usize,
    /// Lloyd iterations K-means ran.
    pub kmeans_iterations: usize,
}

/// Laps of a clock that only reads the time when asked to.
struct Stopwatch(Option<std::time::Instant>);

impl Stopwatch {
    fn new(on: bool) -> Self {
        Self(on.then(std::time::Instant::now))
    }
    fn lap(&mut self) -> f64 {
        match self.0.as_mut() {
            Some(t) => {
                let ms = t.elapsed().as_secs_f64() * 1000.0;
                *t = std::time::Instant::now();
                ms
            }
            None => 0.0,
        }
    }
}

/// Lloyd's K-means with k-means++ seeding. Returns centres and the cluster of every point.
///
/// The assignment pass, where the time goes, runs several points at once in SIMD lanes
/// ([`Assign`]), four registers of them through the centres together so that their
/// compare-and-select chains overlap (one register at a time waits on that chain's
/// latency; `clash bench waypoints`, K-means alone, quiet machine: 0.62–0.65 → 0.49–0.57
/// ms median; the ordered sums are a serial chain too). With AVX-512 (pulp's `x86-v4`,
/// enabled for the workspace) eight f64 lanes instead of four: 0.48–0.53 → 0.32–0.33 ms,
/// 8.4–8.7× scikit-learn and 11.3–11.4× OpenCV on the same sets (the predictor now runs
/// [`kmeans_grid`], 1.8× faster again). Its arithmetic (`dx·dx + dy·dy`,
/// no fused multiply-add), the order of the comparisons and their strict `<` (ties go to
/// the lower centre) are the scalar loop's, so the result is bit for bit the same (`tests::kmeans_matches_the_per_point_reference`).
pub fn kmeans(
    points: &[(f64, f64)],
    k: usize,
    max_iter: usize,
    tol: f64,
    seed: u64,
) -> (Vec<(f64, f64)>, Vec<usize>) {
    let xs: Vec<f64> = points.iter().map(|p| p.0).collect();
    let ys: Vec<f64> = points.iter().map(|p| p.1).collect();
    let fit = kmeans_soa(&xs, &ys, k, max_iter, tol, seed);
    (
        fit.centres,
        fit.assign.into_iter().map(|a| a as usize).collect(),
    )
}

/// What [`kmeans_soa`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct KMeansFit {
    pub centres: Vec<(f64, f64)>,
    /// The cluster of every point.
    pub assign: Vec<u32>,
    /// Lloyd iterations run (at most the cap).
    pub iterations: usize,
}

/// [`kmeans`] on points given as separate x and y slices (what the predictor holds).
pub fn kmeans_soa(
    xs: &[f64],
    ys: &[f64],
    k: usize,
    max_iter: usize,
    tol: f64,
    seed: u64,
) -> KMeansFit {
    let len = xs.len().min(ys.len());
    let (xs, ys) = (&xs[..len], &ys[..len]);
    if len == 0 {
        return KMeansFit {
            centres: Vec::new(),
            assign: Vec::new(),
            iterations: 0,
        };
    }
    let d2 = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2);
    let mut centres: Vec<(f64, f64)> = seed_plus_plus(xs, ys, k, seed)
        .into_iter()
        .map(|i| (xs[i], ys[i]))
        .collect();
    let mut assign = vec![0u64; len];
    let arch = pulp::Arch::new();
    let mut iterations = 0;
    for _ in 0..max_iter.max(1) {
        iterations += 1;
        arch.dispatch(Assign {
            xs,
            ys,
            centres: &centres,
            assign: &mut assign,
        });
        let sums = ordered_sums(&assign, xs, ys, centres.len());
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
    KMeansFit {
        centres,
        assign: assign.into_iter().map(|a| a as u32).collect(),
        iterations,
    }
}

/// Each cluster's (sum of x, sum of y, count), every sum adding its points in point order.
/// Neighbouring cells mostly share a cluster: each run of equal clusters is added in
/// registers and stored once, instead of a load-add-store per point; the rounding is the
/// per-point loop's.
fn ordered_sums<T: Copy + PartialEq + Into<u64>>(
    assign: &[T],
    xs: &[f64],
    ys: &[f64],
    k: usize,
) -> Vec<(f64, f64, usize)> {
    let len = assign.len();
    let mut sums = vec![(0.0, 0.0, 0usize); k];
    let mut i = 0;
    while i < len {
        let c = assign[i];
        let s = &mut sums[c.into() as usize];
        let (mut sx, mut sy, start) = (s.0, s.1, i);
        while i < len && assign[i] == c {
            sx += xs[i];
            sy += ys[i];
            i += 1;
        }
        *s = (sx, sy, s.2 + (i - start));
    }
    sums
}

/// The nearest centre to `(x, y)` in `f64`, the first of equals: the reference's loop, which
/// every vector kernel here must agree with.
#[inline(always)]
fn nearest_f64(x: f64, y: f64, centres: &[(f64, f64)]) -> usize {
    let (mut best, mut arg) = (f64::INFINITY, 0);
    for (c, cen) in centres.iter().enumerate() {
        let (dx, dy) = (x - cen.0, y - cen.1);
        let d = dx * dx + dy * dy;
        if d < best {
            best = d;
            arg = c;
        }
    }
    arg
}

/// [`kmeans_soa`] for the predictor's points: cells of a grid, given as column and row
/// indices, cell `(a, b)` at `((a + ½)·cell − half, (b + ½)·cell − half)` metres (what
/// [`LidarPrediction::points`] holds). `clash bench waypoints` times both on the same sets
/// (docs/results.md has the numbers).
///
/// It uses the points being integers where that saves work, and keeps the metre arithmetic
/// wherever a result depends on its rounding:
/// - **Sums.** The clusters' coordinate sums are exact `u64` cell sums, updated only for the
///   points that changed cluster (after the first iterations a few dozen of some 3 000),
///   where [`kmeans_soa`] re-adds every point in order, a serial chain of `f64` additions.
///   The final centres are then summed in metres in point order, as [`kmeans_soa`] does:
///   snapping a centre to its nearest cell meets exact ties that their rounding decides.
/// - **Seeding.** The k-means++ weights are the exact integer squared distances between
///   cells, so their total and the running sum the draw walks are summed in lanes and by
///   blocks (`seed_plus_plus_grid`: the same draws).
/// - **Assignment.** In metres, so that exact ties between the lattice seeds (common) go as
///   in [`kmeans_soa`]; screened in `f32` on twice the lanes, the close calls decided in
///   `f64` by [`kmeans_soa`]'s loop (`AssignScreened`).
///
/// What can still differ from [`kmeans_soa`] on the same points: a centre between the first
/// and the last iteration is here the correctly rounded mean, there a sum rounded at every
/// point, so a point within rounding of equidistant from two such centres can go the other
/// way. `tests/lidar_reference.rs` finds the same assignments, iteration counts and
/// bit-identical centres with the predictor's settings on the point sets of all 300 bench
/// scans; with K = 24 two runs of 915 parted.
#[allow(clippy::too_many_arguments)]
pub fn kmeans_grid(
    cols: &[u32],
    rows: &[u32],
    cell_m: f64,
    half_m: f64,
    k: usize,
    max_iter: usize,
    tol_m: f64,
    seed: u64,
) -> KMeansFit {
    // Compiled for this CPU's vector width (seeding and bookkeeping too, not only the
    // assignment kernel): pulp runs the inlined body under its target features. (A closure
    // given to `dispatch` is not inlined and stays baseline SSE2.)
    struct Body<'a>(&'a [u32], &'a [u32], f64, f64, usize, usize, f64, u64);
    impl pulp::WithSimd for Body<'_> {
        type Output = KMeansFit;
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, simd: S) -> KMeansFit {
            let Body(cols, rows, cell_m, half_m, k, max_iter, tol_m, seed) = self;
            kmeans_grid_body(simd, cols, rows, cell_m, half_m, k, max_iter, tol_m, seed)
        }
    }
    pulp::Arch::new().dispatch(Body(cols, rows, cell_m, half_m, k, max_iter, tol_m, seed))
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn kmeans_grid_body<S: pulp::Simd>(
    simd: S,
    cols: &[u32],
    rows: &[u32],
    cell_m: f64,
    half_m: f64,
    k: usize,
    max_iter: usize,
    tol_m: f64,
    seed: u64,
) -> KMeansFit {
    let len = cols.len().min(rows.len());
    let (cols, rows) = (&cols[..len], &rows[..len]);
    if len == 0 {
        return KMeansFit {
            centres: Vec::new(),
            assign: Vec::new(),
            iterations: 0,
        };
    }
    let metre = |a: f64| (a + 0.5) * cell_m - half_m;
    let xs: Vec<f64> = cols.iter().map(|&a| metre(a as f64)).collect();
    let ys: Vec<f64> = rows.iter().map(|&b| metre(b as f64)).collect();
    let mut centres: Vec<(f64, f64)> = seed_plus_plus_grid(simd, cols, rows, k, seed)
        .into_iter()
        .map(|i| (xs[i], ys[i]))
        .collect();
    let kc = centres.len();
    let xs32: Vec<f32> = xs.iter().map(|&x| x as f32).collect();
    let ys32: Vec<f32> = ys.iter().map(|&y| y as f32).collect();
    let slack = screen_slack(&xs, &ys);
    let mut centres32: Vec<(f32, f32, f32)> = Vec::with_capacity(kc);
    let mut assign = vec![0u32; len];
    let mut changed: Vec<(u32, u32, u32)> = Vec::with_capacity(len);
    // (sum of columns, sum of rows, count) per cluster, exact.
    let mut sums = vec![(0u64, 0u64, 0u64); kc];
    let mut iterations = 0;
    for it in 0..max_iter.max(1) {
        iterations += 1;
        centres32.clear();
        centres32.extend(centres.iter().map(|c| {
            (
                (-2.0 * c.0) as f32,
                (-2.0 * c.1) as f32,
                (c.0 * c.0 + c.1 * c.1) as f32,
            )
        }));
        changed.clear();
        // Already under this CPU's target features (`kmeans_grid`'s dispatch).
        pulp::WithSimd::with_simd(
            AssignScreened {
                xs32: &xs32,
                ys32: &ys32,
                centres32: &centres32,
                xs: &xs,
                ys: &ys,
                centres: &centres,
                slack_sq: slack,
                first: it == 0,
                assign: &mut assign,
                changed: &mut changed,
            },
            simd,
        );
        if it == 0 {
            add_runs(&assign, cols, rows, &mut sums);
        }
        move_points(&changed, cols, rows, &mut sums);
        if move_centres(&sums, &mut centres, metre) < tol_m {
            break;
        }
    }
    // The final centres as [`kmeans_soa`] rounds them: each cluster's metres in point order.
    for (c, s) in ordered_sums(&assign, &xs, &ys, kc).iter().enumerate() {
        if s.2 > 0 {
            centres[c] = (s.0 / s.2 as f64, s.1 / s.2 as f64);
        }
    }
    KMeansFit {
        centres,
        assign,
        iterations,
    }
}

/// How far the kernel's f32 `|c|² − 2p·c` can be from the f64 one (inputs rounded to f32,
/// two fused multiply-adds; every |coordinate| ≤ r, so every term is at most 4r²): a generous
/// 64 units in the last place of 4r², well over twice the worst case.
fn screen_slack(xs: &[f64], ys: &[f64]) -> f32 {
    let r = xs.iter().chain(ys).fold(0.0f64, |m, v| m.max(v.abs()));
    (64.0 * f32::EPSILON as f64 * 4.0 * r * r).max(f32::MIN_POSITIVE as f64) as f32
}

/// The first assignment's exact per-cluster (columns, rows, count) sums: runs of equal
/// clusters (neighbouring cells mostly share one) added in registers.
#[inline(always)]
fn add_runs(assign: &[u32], cols: &[u32], rows: &[u32], sums: &mut [(u64, u64, u64)]) {
    let len = assign.len();
    let mut i = 0;
    while i < len {
        let c = assign[i];
        let (mut sa, mut sb, start) = (0u64, 0u64, i);
        while i < len && assign[i] == c {
            sa += cols[i] as u64;
            sb += rows[i] as u64;
            i += 1;
        }
        let s = &mut sums[c as usize];
        *s = (s.0 + sa, s.1 + sb, s.2 + (i - start) as u64);
    }
}

/// Moves each changed point `(point, old, new)` from its old cluster's sums to its new one's.
#[inline(always)]
fn move_points(
    changed: &[(u32, u32, u32)],
    cols: &[u32],
    rows: &[u32],
    sums: &mut [(u64, u64, u64)],
) {
    for &(p, o, n) in changed {
        let (a, b) = (cols[p as usize] as u64, rows[p as usize] as u64);
        let s = &mut sums[o as usize];
        *s = (s.0 - a, s.1 - b, s.2 - 1);
        let s = &mut sums[n as usize];
        *s = (s.0 + a, s.1 + b, s.2 + 1);
    }
}

/// Every non-empty cluster's centre to its cells' mean, in metres; the largest shift.
#[inline(always)]
fn move_centres(
    sums: &[(u64, u64, u64)],
    centres: &mut [(f64, f64)],
    metre: impl Fn(f64) -> f64,
) -> f64 {
    let mut shift: f64 = 0.0;
    for (c, s) in sums.iter().enumerate() {
        if s.2 > 0 {
            let m = (
                metre(s.0 as f64 / s.2 as f64),
                metre(s.1 as f64 / s.2 as f64),
            );
            let (dx, dy) = (m.0 - centres[c].0, m.1 - centres[c].1);
            shift = shift.max((dx * dx + dy * dy).sqrt());
            centres[c] = m;
        }
    }
    shift
}

/// [`seed_plus_plus`] on integer points: the same draws (unless a draw lands within rounding
/// of a boundary between two points' shares, the metre weights carrying rounding these do
/// not), with each total and running sum taken in lanes and blocks, exact because every
/// weight is an integer (below 2⁵³ in all).
/// The walk `t -= w` it replaces is exact too (`t` stays a multiple of its own last place
/// and integers are), so "first `i` with `t < w_i` after subtracting the earlier weights" is
/// "first `i` whose running sum exceeds `t`".
#[inline(always)]
fn seed_plus_plus_grid<S: pulp::Simd>(
    simd: S,
    cols: &[u32],
    rows: &[u32],
    k: usize,
    seed: u64,
) -> Vec<usize> {
    // In f32 every weight, and every register's sum of them, is an exact integer while it
    // stays below 2^24: squared distances below 2^19 (indices below 512) over at most 16
    // lanes. Larger grids take the f64 walk, exact for integers too.
    if cols.iter().chain(rows).any(|&i| i >= 512) || std::mem::size_of::<S::f32s>() > 64 {
        let xs: Vec<f64> = cols.iter().map(|&a| a as f64).collect();
        let ys: Vec<f64> = rows.iter().map(|&b| b as f64).collect();
        return seed_plus_plus(&xs, &ys, k, seed);
    }
    let xs: Vec<f32> = cols.iter().map(|&a| a as f32).collect();
    let ys: Vec<f32> = rows.iter().map(|&b| b as f32).collect();
    let lanes = std::mem::size_of::<S::f32s>() / 4;
    let len = xs.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = k.min(len).max(1);
    let first = rng.gen_range(0..len);
    let mut picks = vec![first];
    let mut nearest = vec![f32::INFINITY; len];
    let mut sums = vec![0.0f64; len.div_ceil(lanes)];
    lower_weights(
        simd,
        &mut nearest,
        &xs,
        &ys,
        (xs[first], ys[first]),
        &mut sums,
    );
    while picks.len() < k {
        let total: f64 = sums.iter().sum();
        let pick = if total > 0.0 {
            first_past(rng.gen::<f64>() * total, &sums, &nearest, lanes)
        } else {
            rng.gen_range(0..len)
        };
        picks.push(pick);
        if picks.len() < k {
            lower_weights(
                simd,
                &mut nearest,
                &xs,
                &ys,
                (xs[pick], ys[pick]),
                &mut sums,
            );
        }
    }
    picks
}

/// The weights brought down to the squared distance to `(cx, cy)` where that is nearer,
/// and each register's sum of them (block `b` is points `b·lanes..`), in one pass.
#[inline(always)]
fn lower_weights<S: pulp::Simd>(
    simd: S,
    w: &mut [f32],
    xs: &[f32],
    ys: &[f32],
    (cx, cy): (f32, f32),
    sums: &mut [f64],
) {
    let (wh, wt) = S::as_mut_simd_f32s(w);
    let (xh, xt) = S::as_simd_f32s(xs);
    let (yh, yt) = S::as_simd_f32s(ys);
    let (vx, vy) = (simd.splat_f32s(cx), simd.splat_f32s(cy));
    let regs = wh.len();
    for (((w, x), y), s) in wh.iter_mut().zip(xh).zip(yh).zip(sums.iter_mut()) {
        let dx = simd.sub_f32s(*x, vx);
        let dy = simd.sub_f32s(*y, vy);
        let d = simd.add_f32s(simd.mul_f32s(dx, dx), simd.mul_f32s(dy, dy));
        *w = simd.min_f32s(*w, d);
        *s = simd.reduce_sum_f32s(*w) as f64;
    }
    let mut tail = 0.0f32;
    for ((w, x), y) in wt.iter_mut().zip(xt).zip(yt) {
        let d = (x - cx) * (x - cx) + (y - cy) * (y - cy);
        *w = if d < *w { d } else { *w };
        tail += *w;
    }
    if let Some(s) = sums.get_mut(regs) {
        *s = tail as f64;
    }
}

/// The first point whose running weight sum exceeds `t`: the block by the registers' sums,
/// then the point within it; the last point when rounding leaves `t` past them all.
fn first_past(t: f64, sums: &[f64], weights: &[f32], lanes: usize) -> usize {
    let mut before = 0.0;
    for (b, &s) in sums.iter().enumerate() {
        if t < before + s {
            let mut run = before;
            for (j, &w) in weights[b * lanes..].iter().take(lanes).enumerate() {
                run += w as f64;
                if t < run {
                    return b * lanes + j;
                }
            }
            break;
        }
        before += s;
    }
    weights.len() - 1
}

/// k-means++ seeding (seeded ChaCha8): the first centre uniformly, each next one with
/// probability proportional to the squared distance to the nearest centre so far. Returns
/// the indices of the points picked.
fn seed_plus_plus(xs: &[f64], ys: &[f64], k: usize, seed: u64) -> Vec<usize> {
    let len = xs.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = k.min(len).max(1);
    let d2 = |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2);
    let point = |i: usize| (xs[i], ys[i]);
    let first = rng.gen_range(0..len);
    let mut picks = vec![first];
    let mut nearest: Vec<f64> = (0..len).map(|i| d2(point(i), point(first))).collect();
    while picks.len() < k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 {
            let mut t = rng.gen::<f64>() * total;
            let mut idx = len - 1;
            for (i, w) in nearest.iter().enumerate() {
                if t < *w {
                    idx = i;
                    break;
                }
                t -= w;
            }
            idx
        } else {
            rng.gen_range(0..len)
        };
        picks.push(pick);
        let c = point(pick);
        for (i, w) in nearest.iter_mut().enumerate() {
            *w = w.min(d2(point(i), c));
        }
    }
    picks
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
        // Each point's running minimum is a chain of compare-and-select over the centres,
        // so one register of points at a time waits on that chain's latency: `LANES`
        // registers of points go through the centres together (independent chains), the
        // arithmetic of each point unchanged.
        const LANES: usize = 4;
        let (mut xc, mut yc, mut ac) = (
            xh.chunks_exact(LANES),
            yh.chunks_exact(LANES),
            ah.chunks_exact_mut(LANES),
        );
        for ((x, y), a) in (&mut xc).zip(&mut yc).zip(&mut ac) {
            let mut best = [simd.splat_f64s(f64::INFINITY); LANES];
            let mut arg = [simd.splat_u64s(0); LANES];
            for (c, cen) in centres.iter().enumerate() {
                let (cx, cy) = (simd.splat_f64s(cen.0), simd.splat_f64s(cen.1));
                let cid = simd.splat_u64s(c as u64);
                for j in 0..LANES {
                    let dx = simd.sub_f64s(x[j], cx);
                    let dy = simd.sub_f64s(y[j], cy);
                    let d = simd.add_f64s(simd.mul_f64s(dx, dx), simd.mul_f64s(dy, dy));
                    let closer = simd.less_than_f64s(d, best[j]);
                    best[j] = simd.select_f64s(closer, d, best[j]);
                    arg[j] = simd.select_u64s(closer, cid, arg[j]);
                }
            }
            a.copy_from_slice(&arg);
        }
        for ((x, y), a) in xc
            .remainder()
            .iter()
            .zip(yc.remainder())
            .zip(ac.into_remainder())
        {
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
            *a = nearest_f64(*x, *y, centres) as u64;
        }
    }
}

/// [`Assign`]'s result for [`kmeans_grid`], with twice the lanes: distances in `f32`, each
/// point's nearest and second-nearest kept; a point whose two are closer than the `f32`
/// error bound (`slack_sq`) is decided again in `f64` by [`Assign`]'s scalar loop. Every
/// other point has one centre nearer than any rounding of either precision reaches, which
/// the `f64` loop finds too, so the result is [`Assign`]'s exactly (exact ties, common
/// between lattice seeds, are among the points decided again).
///
/// Tried and dropped here: Hamerly's bounds, vectorised (a register of points skipped when
/// every lane's margin between its two nearest centres exceeds the centres' moves since),
/// also over 4 × 4 tiles of cells instead of 16 cells of a row. They skipped 37 % and 63 %
/// of the registers, but testing a register cost about what computing it does (ten
/// centres, nine operations each on sixteen lanes), and it came out slower. So did leaving
/// out, per register, the centres that cannot be nearest anywhere in its points' bounding
/// box (Kanungo et al.'s filtering): 3.6 of 10 centres stayed on average, the box test and a
/// register at a time (no independent chains) made K-means 0.39 ms against 0.20.
///
/// Past the first pass (`first`), the points whose cluster changed are listed in `changed`
/// (point, old, new).
struct AssignScreened<'a> {
    xs32: &'a [f32],
    ys32: &'a [f32],
    /// Per centre `(−2·cx, −2·cy, cx² + cy²)`: `|p − c|² − |p|²` is two fused multiply-adds.
    centres32: &'a [(f32, f32, f32)],
    xs: &'a [f64],
    ys: &'a [f64],
    centres: &'a [(f64, f64)],
    slack_sq: f32,
    first: bool,
    assign: &'a mut [u32],
    changed: &'a mut Vec<(u32, u32, u32)>,
}

/// [`Assign`]'s scalar loop, for the points the vector pass leaves.
#[derive(Clone, Copy)]
struct ExactNearest<'a> {
    xs: &'a [f64],
    ys: &'a [f64],
    centres: &'a [(f64, f64)],
}

impl ExactNearest<'_> {
    #[inline(always)]
    fn at(self, p: usize) -> u32 {
        nearest_f64(self.xs[p], self.ys[p], self.centres) as u32
    }
}

/// [`AssignScreened`]'s slow paths after its vector pass: the lanes too close to call in f32
/// (`redo`: register, flags) decided again in f64, the changes of the registers whose
/// clusters moved (`moved`: register, old clusters) listed, and the points past the last
/// whole register assigned in f64.
#[inline(always)]
fn settle<S: pulp::Simd>(
    exact: ExactNearest<'_>,
    lanes: usize,
    redo: Vec<(usize, S::u32s)>,
    moved: Vec<(usize, S::u32s)>,
    first: bool,
    assign: &mut [u32],
    changed: &mut Vec<(u32, u32, u32)>,
) {
    for (r, flags) in redo {
        let flags: &[u32] = pulp::bytemuck::cast_slice(std::slice::from_ref(&flags));
        for (l, &f) in flags.iter().enumerate() {
            if f != 0 {
                let p = r * lanes + l;
                assign[p] = exact.at(p);
            }
        }
    }
    if !first {
        for (r, old) in moved {
            let old: &[u32] = pulp::bytemuck::cast_slice(std::slice::from_ref(&old));
            for (l, &o) in old.iter().enumerate() {
                let p = r * lanes + l;
                if assign[p] != o {
                    changed.push((p as u32, o, assign[p]));
                }
            }
        }
    }
    let tail = exact.xs.len() / lanes * lanes;
    for (p, slot) in assign.iter_mut().enumerate().skip(tail) {
        let a = exact.at(p);
        if !first && a != *slot {
            changed.push((p as u32, *slot, a));
        }
        *slot = a;
    }
}

impl pulp::WithSimd for AssignScreened<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let AssignScreened {
            xs32,
            ys32,
            centres32,
            xs,
            ys,
            centres,
            slack_sq,
            first,
            assign,
            changed,
        } = self;
        let (xh, _) = S::as_simd_f32s(xs32);
        let (yh, _) = S::as_simd_f32s(ys32);
        let (ah, _) = S::as_mut_simd_u32s(assign);
        let lanes = std::mem::size_of::<S::f32s>() / 4;
        let regs = xh.len();
        let slack_sq = simd.splat_f32s(slack_sq);
        // (register, lanes too close to call in f32) and (register, old clusters) for the
        // slow paths, taken out of the loop so that its registers stay registers.
        let mut redo: Vec<(usize, S::u32s)> = Vec::new();
        let mut moved: Vec<(usize, S::u32s)> = Vec::new();
        // Four registers through the centres together (independent chains); a short last
        // group repeats its last register.
        const REGS: usize = 4;
        let mut g = 0;
        while g < regs {
            let n = (regs - g).min(REGS);
            let reg = |j: usize| g + j.min(n - 1);
            let mut best = [simd.splat_f32s(f32::INFINITY); REGS];
            let mut second = [simd.splat_f32s(f32::INFINITY); REGS];
            let mut arg = [simd.splat_u32s(0); REGS];
            for (c, cen) in centres32.iter().enumerate() {
                let (cx, cy, cc) = (
                    simd.splat_f32s(cen.0),
                    simd.splat_f32s(cen.1),
                    simd.splat_f32s(cen.2),
                );
                let cid = simd.splat_u32s(c as u32);
                for j in 0..REGS {
                    let d = simd.mul_add_e_f32s(
                        xh[reg(j)],
                        cx,
                        simd.mul_add_e_f32s(yh[reg(j)], cy, cc),
                    );
                    let closer = simd.less_than_f32s(d, best[j]);
                    second[j] = simd.min_f32s(second[j], simd.max_f32s(d, best[j]));
                    best[j] = simd.min_f32s(best[j], d);
                    arg[j] = simd.select_u32s(closer, cid, arg[j]);
                }
            }
            for j in 0..n {
                let r = g + j;
                let near = simd.less_than_f32s(simd.sub_f32s(second[j], best[j]), slack_sq);
                // (No lane set is `lanes`; a byte test of the mask reloads it through memory.)
                let any_near = simd.first_true_m32s(near) < lanes;
                if any_near {
                    redo.push((
                        r,
                        simd.select_u32s(near, simd.splat_u32s(1), simd.splat_u32s(0)),
                    ));
                }
                let old = ah[r];
                ah[r] = arg[j];
                // A lane decided again may change too: its register is checked after.
                if !first
                    && (any_near
                        || simd.first_true_m32s(simd.not_m32s(simd.equal_u32s(old, arg[j])))
                            < lanes)
                {
                    moved.push((r, old));
                }
            }
            g += n;
        }
        let exact = ExactNearest { xs, ys, centres };
        settle::<S>(exact, lanes, redo, moved, first, assign, changed);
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

/// Step 2: mark (2) the navigable cells (1) reachable from the robot.
fn flood_fill(mark: &mut [u8], c: &LidarConfig) {
    let n = c.grid_cells;
    let res = c.resolution_m;
    let half = n as f64 * res / 2.0;
    let centre = |a: usize| (a as f64 + 0.5) * res - half;
    // Flood fill (4-connected) from navigable cells near the robot, a row span at a
    // time: a popped cell is extended left and right over unreached navigable cells,
    // the span marked, and the start of every unreached run in the rows above and
    // below it pushed. The same cells as a cell-by-cell fill, fewer pushes and a
    // sequential walk. Only cells inside the seed disc's bounding box (one cell of
    // slack either side) can be seeds.
    let lo = (((half - c.seed_radius_m) / res - 1.5).floor().max(0.0) as usize).min(n);
    let hi = ((((half + c.seed_radius_m) / res + 0.5).ceil().max(0.0)) as usize).min(n);
    let mut stack: Vec<u32> = Vec::with_capacity(4 * n);
    for b in lo..hi {
        for a in lo..hi {
            let i = b * n + a;
            if mark[i] == 1 && centre(a).hypot(centre(b)) <= c.seed_radius_m {
                stack.push(i as u32);
            }
        }
    }
    while let Some(i) = stack.pop() {
        let i = i as usize;
        if mark[i] != 1 {
            continue;
        }
        let row = i / n * n;
        let (mut l, mut r) = (i, i);
        while l > row && mark[l - 1] == 1 {
            l -= 1;
        }
        while r + 1 < row + n && mark[r + 1] == 1 {
            r += 1;
        }
        mark[l..=r].fill(2);
        for next in [row.checked_sub(n), (row + n < n * n).then_some(row + n)]
            .into_iter()
            .flatten()
        {
            let (l, r) = (next + (l - row), next + (r - row));
            let mut in_run = false;
            for (k, &m) in mark[l..=r].iter().enumerate() {
                if m == 1 && !in_run {
                    stack.push((l + k) as u32);
                }
                in_run = m == 1;
            }
        }
    }
}

/// The reached cells in cell order: their indices, grid positions and centres (metres).
struct ReachedCells {
    cols: Vec<u32>,
    rows: Vec<u32>,
    cells: Vec<usize>,
    xs: Vec<f64>,
    ys: Vec<f64>,
}

impl ReachedCells {
    fn of(mark: &[u8], n: usize, res: f64, half: f64) -> Self {
        let centre = |a: usize| (a as f64 + 0.5) * res - half;
        let reached = mark.iter().filter(|&&m| m == 2).count();
        let mut cols: Vec<u32> = Vec::with_capacity(reached);
        let mut rows: Vec<u32> = Vec::with_capacity(reached);
        for (b, line) in mark.chunks_exact(n).enumerate() {
            for (a, &m) in line.iter().enumerate() {
                if m == 2 {
                    cols.push(a as u32);
                    rows.push(b as u32);
                }
            }
        }
        let cells: Vec<usize> = cols
            .iter()
            .zip(&rows)
            .map(|(&a, &b)| b as usize * n + a as usize)
            .collect();
        let xs: Vec<f64> = cols.iter().map(|&a| centre(a as usize)).collect();
        let ys: Vec<f64> = rows.iter().map(|&b| centre(b as usize)).collect();
        Self {
            cols,
            rows,
            cells,
            xs,
            ys,
        }
    }
}

/// Step 4: the kept centres `(u, v, share)` in the robot frame, biggest cluster first.
fn select_centres(
    c: &LidarConfig,
    fit: &KMeansFit,
    reached: &ReachedCells,
    occupied: &[usize],
) -> Vec<(f64, f64, f64)> {
    let (n, res) = (c.grid_cells, c.resolution_m);
    let ReachedCells { cells, xs, ys, .. } = reached;
    // Snap each centre to its nearest member (the first of equals, in cell order) and
    // score it by cluster size: one pass over the points.
    let k = fit.centres.len();
    let mut size = vec![0usize; k];
    let mut best = vec![(f64::INFINITY, usize::MAX); k];
    for (p, &a) in fit.assign.iter().enumerate() {
        let a = a as usize;
        size[a] += 1;
        let (cu, cv) = fit.centres[a];
        let d = (xs[p] - cu).powi(2) + (ys[p] - cv).powi(2);
        if d < best[a].0 {
            best[a] = (d, p);
        }
    }
    let mut cands: Vec<(f64, f64, f64, usize)> = (0..k) // (u, v, share, cell)
        .filter(|&a| size[a] > 0)
        .map(|a| {
            let p = best[a].1;
            (xs[p], ys[p], size[a] as f64 / cells.len() as f64, cells[p])
        })
        .collect();
    cands.sort_by(|a, b| b.2.total_cmp(&a.2).then(a.3.cmp(&b.3)));
    let mut kept: Vec<(f64, f64, f64)> = Vec::new();
    let occupied_at = cells_at(occupied, n);
    // A candidate must pass all three tests; the costly clearance goes last.
    for (u, v, share, i) in cands {
        if u.hypot(v) < c.min_robot_distance_m
            || kept
                .iter()
                .any(|k| (k.0 - u).hypot(k.1 - v) < c.min_separation_m)
            || clearance_cells(&occupied_at, n, i) * res < c.min_obstacle_distance_m
        {
            continue;
        }
        kept.push((u, v, share));
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact distance in cells from every cell to the nearest occupied one, by brute force
    /// (infinite where there is none).
    fn brute_distance(occ: &[bool], n: usize) -> Vec<f64> {
        let occupied: Vec<usize> = (0..n * n).filter(|&i| occ[i]).collect();
        (0..n * n)
            .map(|i| {
                let (a, b) = ((i % n) as i64, (i / n) as i64);
                occupied
                    .iter()
                    .map(|&j| {
                        let (da, db) = ((j % n) as i64 - a, (j / n) as i64 - b);
                        da * da + db * db
                    })
                    .min()
                    .map_or(f64::INFINITY, |d2| (d2 as f64).sqrt())
            })
            .collect()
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

    /// The stamped discs mark exactly the cells within the radius of an occupied cell, and
    /// the clearance is the exact distance, on random sparse grids and radii
    /// (integer, fractional, and the default 0.25 m / 0.05 m).
    #[test]
    fn inflation_and_clearance_match_brute_force_distances() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for case in 0..30 {
            let n = [7usize, 31, 120][case % 3];
            let mut occ = vec![false; n * n];
            for _ in 0..rng.gen_range(0..(n * n / 20 + 2)) {
                occ[rng.gen_range(0..n * n)] = true;
            }
            let occupied: Vec<usize> = (0..n * n).filter(|&i| occ[i]).collect();
            let dist = brute_distance(&occ, n);
            let radius = [0.0, 1.0, 2.5, 5.0, (0.1 + 0.15) / 0.05, 7.3][case % 6];
            let blocked = inflated(&occupied, n, radius);
            for i in 0..n * n {
                assert_eq!(
                    blocked[i],
                    dist[i] <= radius,
                    "case {case}: cell {i}, distance {}, radius {radius}",
                    dist[i]
                );
                if i % 7 == 0 {
                    assert_eq!(
                        clearance_cells(&cells_at(&occupied, n), n, i),
                        dist[i],
                        "case {case}: cell {i}"
                    );
                }
            }
        }
    }
}
