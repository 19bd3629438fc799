//! A map-based controller for robots: an occupancy grid built online from LiDAR scans and the
//! pose, A* on the grid with obstacles inflated by the robot radius plus a margin, and path
//! following with the discrete actions, replanning on collision and every few steps, within a
//! step budget. It stands in for the paper's SLAM + `move_base` pipeline; on a robot the same
//! code runs on the robot's `LaserScan` and odometry.

use crate::{act, face, horizontal_distance, ControlOutcome, Controller};
use clash_core::geometry::{heading_from_direction, wrap_angle_rad};
use clash_core::{Action, CoreError, Environment, LidarScan, Pose, Vec3};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapControllerConfig {
    pub resolution_m: f64,
    /// Side of the square map, centred on the first pose of the episode.
    pub size_m: f64,
    pub robot_radius_m: f64,
    pub inflation_margin_m: f64,
    /// Low-level actions allowed per waypoint.
    pub max_steps: usize,
    /// The waypoint counts as reached within this distance.
    pub goal_tolerance_m: f64,
    /// Aim at the path point this far ahead.
    pub lookahead_m: f64,
    /// Replan after this many forward steps even without a collision.
    pub replan_every: usize,
    /// A* searches a box around start and goal grown by this margin.
    pub search_margin_m: f64,
}

impl Default for MapControllerConfig {
    fn default() -> Self {
        Self {
            resolution_m: 0.05,
            size_m: 40.0,
            robot_radius_m: 0.1,
            inflation_margin_m: 0.1,
            max_steps: 80,
            goal_tolerance_m: 0.25,
            lookahead_m: 0.5,
            replan_every: 4,
            search_margin_m: 3.0,
        }
    }
}

/// Occupancy grid: 0 unknown, 1 free, 2 occupied; `blocked` counts inflated obstacles.
#[derive(Debug, Clone)]
pub struct OccupancyGrid {
    pub origin: [f64; 2],
    pub resolution_m: f64,
    pub n: usize,
    pub state: Vec<u8>,
    pub blocked: Vec<u16>,
    inflate: Vec<(i64, i64)>,
}

impl OccupancyGrid {
    pub fn new(centre: [f64; 2], cfg: &MapControllerConfig) -> Self {
        let n = (cfg.size_m / cfg.resolution_m).ceil() as usize;
        let r = (cfg.robot_radius_m + cfg.inflation_margin_m) / cfg.resolution_m;
        let ri = r.ceil() as i64;
        let inflate = (-ri..=ri)
            .flat_map(|a| (-ri..=ri).map(move |b| (a, b)))
            .filter(|(a, b)| ((a * a + b * b) as f64).sqrt() <= r)
            .collect();
        Self {
            origin: [centre[0] - cfg.size_m / 2.0, centre[1] - cfg.size_m / 2.0],
            resolution_m: cfg.resolution_m,
            n,
            state: vec![0; n * n],
            blocked: vec![0; n * n],
            inflate,
        }
    }

    pub fn cell(&self, x: f64, z: f64) -> Option<(usize, usize)> {
        let i = ((x - self.origin[0]) / self.resolution_m).floor();
        let j = ((z - self.origin[1]) / self.resolution_m).floor();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.n && (j as usize) < self.n)
            .then_some((i as usize, j as usize))
    }

    pub fn centre(&self, i: usize, j: usize) -> [f64; 2] {
        [
            self.origin[0] + (i as f64 + 0.5) * self.resolution_m,
            self.origin[1] + (j as f64 + 0.5) * self.resolution_m,
        ]
    }

    /// Ray-trace a scan taken at `pose` into the grid. NaN and negative ranges are skipped.
    pub fn integrate(&mut self, scan: &LidarScan, pose: &Pose) -> usize {
        let mut skipped = 0;
        for (k, &r) in scan.ranges_m.iter().enumerate() {
            let r = r as f64;
            if r.is_nan() || r < 0.0 {
                skipped += 1;
                continue;
            }
            let h = pose.heading_rad + k as f64 * scan.angle_increment_rad;
            let d = clash_core::geometry::forward_from_heading(h);
            let free_to = if r.is_finite() { r } else { scan.range_max_m };
            let steps = (free_to / (self.resolution_m * 0.5)) as usize;
            for s in 0..steps {
                let t = s as f64 * self.resolution_m * 0.5;
                if let Some((i, j)) =
                    self.cell(pose.position.x + d.x * t, pose.position.z + d.z * t)
                {
                    let c = j * self.n + i;
                    if self.state[c] == 0 {
                        self.state[c] = 1;
                    }
                }
            }
            if r.is_finite() && r <= scan.range_max_m {
                if let Some((i, j)) =
                    self.cell(pose.position.x + d.x * r, pose.position.z + d.z * r)
                {
                    let c = j * self.n + i;
                    if self.state[c] != 2 {
                        self.state[c] = 2;
                        for &(a, b) in &self.inflate {
                            let (ii, jj) = (i as i64 + a, j as i64 + b);
                            if ii >= 0
                                && jj >= 0
                                && (ii as usize) < self.n
                                && (jj as usize) < self.n
                            {
                                let cc = jj as usize * self.n + ii as usize;
                                self.blocked[cc] = self.blocked[cc].saturating_add(1);
                            }
                        }
                    }
                }
            }
        }
        skipped
    }

    /// A* (8-connected, octile heuristic) from `start` to the free cell nearest `goal`.
    /// Unknown cells are traversable (optimistic); cells within the robot's own footprint at
    /// the start are freed so that a robot standing near a wall can leave it.
    pub fn plan(&self, start: [f64; 2], goal: [f64; 2], margin_m: f64) -> Option<Vec<[f64; 2]>> {
        let (si, sj) = self.cell(start[0], start[1])?;
        let (gi, gj) = self.cell(goal[0], goal[1])?;
        let m = (margin_m / self.resolution_m).ceil() as i64;
        let lo_i = (si.min(gi) as i64 - m).max(0) as usize;
        let hi_i = ((si.max(gi) as i64 + m) as usize).min(self.n - 1);
        let lo_j = (sj.min(gj) as i64 - m).max(0) as usize;
        let hi_j = ((sj.max(gj) as i64 + m) as usize).min(self.n - 1);
        let w = hi_i - lo_i + 1;
        let h = hi_j - lo_j + 1;
        let free_start = |i: usize, j: usize| {
            ((i as f64 - si as f64).powi(2) + (j as f64 - sj as f64).powi(2)).sqrt()
                * self.resolution_m
                <= 0.2
        };
        let ok = |i: usize, j: usize| self.blocked[j * self.n + i] == 0 || free_start(i, j);
        // Goal: nearest traversable cell within 0.5 m.
        let reach = (0.5 / self.resolution_m).ceil() as i64;
        let mut goal_cell = None;
        let mut best = f64::INFINITY;
        for b in -reach..=reach {
            for a in -reach..=reach {
                let (i, j) = (gi as i64 + a, gj as i64 + b);
                if i < lo_i as i64 || j < lo_j as i64 || i > hi_i as i64 || j > hi_j as i64 {
                    continue;
                }
                let d = ((a * a + b * b) as f64).sqrt();
                if d < best && ok(i as usize, j as usize) {
                    best = d;
                    goal_cell = Some((i as usize, j as usize));
                }
            }
        }
        let (gi, gj) = goal_cell?;
        let idx = |i: usize, j: usize| (j - lo_j) * w + (i - lo_i);
        let mut g = vec![f64::INFINITY; w * h];
        let mut parent = vec![u32::MAX; w * h];
        let heur = |i: usize, j: usize| {
            let dx = (i as f64 - gi as f64).abs();
            let dy = (j as f64 - gj as f64).abs();
            dx.max(dy) + (std::f64::consts::SQRT_2 - 1.0) * dx.min(dy)
        };
        #[derive(PartialEq)]
        struct E(f64, u32);
        impl Eq for E {}
        impl Ord for E {
            fn cmp(&self, o: &Self) -> Ordering {
                o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
            }
        }
        impl PartialOrd for E {
            fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
                Some(self.cmp(o))
            }
        }
        let mut open = BinaryHeap::new();
        g[idx(si, sj)] = 0.0;
        open.push(E(heur(si, sj), idx(si, sj) as u32));
        while let Some(E(_, k)) = open.pop() {
            let k = k as usize;
            let (i, j) = (k % w + lo_i, k / w + lo_j);
            if (i, j) == (gi, gj) {
                let mut path = vec![self.centre(i, j)];
                let mut c = k;
                while parent[c] != u32::MAX {
                    c = parent[c] as usize;
                    path.push(self.centre(c % w + lo_i, c / w + lo_j));
                }
                path.reverse();
                return Some(path);
            }
            for (a, b, cost) in [
                (-1i64, 0i64, 1.0),
                (1, 0, 1.0),
                (0, -1, 1.0),
                (0, 1, 1.0),
                (-1, -1, std::f64::consts::SQRT_2),
                (1, -1, std::f64::consts::SQRT_2),
                (-1, 1, std::f64::consts::SQRT_2),
                (1, 1, std::f64::consts::SQRT_2),
            ] {
                let (ni, nj) = (i as i64 + a, j as i64 + b);
                if ni < lo_i as i64 || nj < lo_j as i64 || ni > hi_i as i64 || nj > hi_j as i64 {
                    continue;
                }
                let (ni, nj) = (ni as usize, nj as usize);
                if !ok(ni, nj) || (a != 0 && b != 0 && (!ok(ni, j) || !ok(i, nj))) {
                    continue;
                }
                let nk = idx(ni, nj);
                let cand = g[k] + cost;
                if cand < g[nk] {
                    g[nk] = cand;
                    parent[nk] = k as u32;
                    open.push(E(cand + heur(ni, nj), nk as u32));
                }
            }
        }
        None
    }
}

/// The controller: keeps one grid per episode.
#[derive(Debug, Clone, Default)]
pub struct MapController {
    pub config: MapControllerConfig,
    pub grid: Option<OccupancyGrid>,
    /// LiDAR rays skipped for NaN or negative ranges (documented fallback: counted, not fatal).
    pub skipped_rays: usize,
    /// Waypoints given up because no path was found.
    pub no_path: usize,
}

impl MapController {
    fn observe(&mut self, env: &mut dyn Environment) -> Result<(), CoreError> {
        let obs = env.observe_parts(false, true)?;
        let pose = obs.pose;
        let cfg = self.config;
        let grid = self
            .grid
            .get_or_insert_with(|| OccupancyGrid::new([pose.position.x, pose.position.z], &cfg));
        if let Some(scan) = &obs.lidar {
            self.skipped_rays += grid.integrate(scan, &pose);
        }
        Ok(())
    }
}

impl Controller for MapController {
    fn name(&self) -> &str {
        "map"
    }
    fn reset(&mut self) {
        self.grid = None;
    }
    fn go_to(
        &mut self,
        env: &mut dyn Environment,
        target: Vec3,
        _rng: &mut ChaCha8Rng,
    ) -> Result<ControlOutcome, CoreError> {
        let mut out = ControlOutcome::default();
        let cfg = self.config;
        let half_turn = env.action_config().turn_angle_rad() / 2.0;
        let mut path: Option<Vec<[f64; 2]>> = None;
        let mut since_plan = 0;
        let mut failures = 0;
        while out.steps < cfg.max_steps {
            let pos = env.pose().position;
            if horizontal_distance(pos, target) <= cfg.goal_tolerance_m {
                out.reached = true;
                return Ok(out);
            }
            self.observe(env)?;
            if path.is_none() || since_plan >= cfg.replan_every {
                let grid = self.grid.as_ref().ok_or(CoreError::NoEpisode)?;
                path = grid.plan([pos.x, pos.z], [target.x, target.z], cfg.search_margin_m);
                since_plan = 0;
                if path.is_none() {
                    failures += 1;
                    if failures > 2 {
                        self.no_path += 1;
                        return Ok(out);
                    }
                    // No path on the map yet: face the target and look again.
                    if !face(env, target, &mut out)? {
                        return Ok(out);
                    }
                    continue;
                }
            }
            let p = path.as_deref().unwrap_or(&[]);
            // Progress along the plan: the nearest path point, then the first one beyond the
            // lookahead distance after it.
            let d = |q: &[f64; 2]| ((q[0] - pos.x).powi(2) + (q[1] - pos.z).powi(2)).sqrt();
            let nearest = p
                .iter()
                .enumerate()
                .min_by(|a, b| d(a.1).total_cmp(&d(b.1)))
                .map(|(k, _)| k)
                .unwrap_or(0);
            let aim = p[nearest.min(p.len().saturating_sub(1))..]
                .iter()
                .find(|q| d(q) >= cfg.lookahead_m)
                .or(p.last())
                .copied()
                .unwrap_or([target.x, target.z]);
            if ((aim[0] - pos.x).powi(2) + (aim[1] - pos.z).powi(2)).sqrt() < 0.1 {
                // At the end of the plan: the target itself is not reachable any closer (it
                // lies in an inflated obstacle), so this is as near as it gets.
                out.reached = horizontal_distance(pos, target) <= cfg.goal_tolerance_m;
                return Ok(out);
            }
            let want = heading_from_direction(Vec3::new(aim[0] - pos.x, 0.0, aim[1] - pos.z));
            let err = wrap_angle_rad(want - env.pose().heading_rad);
            let action = if err > half_turn + 1e-9 {
                Action::TurnLeft
            } else if err < -half_turn - 1e-9 {
                Action::TurnRight
            } else {
                Action::MoveForward
            };
            let before = out.collisions;
            if !act(env, action, &mut out)? {
                return Ok(out);
            }
            if action == Action::MoveForward {
                since_plan += 1;
                if out.collisions > before {
                    // The map missed something (a thin leg, a scan gap): replan now.
                    path = None;
                }
            }
        }
        out.reached = horizontal_distance(env.pose().position, target) <= cfg.goal_tolerance_m;
        Ok(out)
    }
}
