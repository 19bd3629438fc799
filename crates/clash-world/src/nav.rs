//! Navigation: where the agent's base (a cylinder of radius `agent_radius_m`) can stand, how a
//! move slides along obstacles, and the free-space grid that geodesics are computed on.
//!
//! The free space is exact: obstacles are floor rectangles (walls and furniture that reach
//! below the agent's height), and a point is navigable when it is farther than the agent
//! radius from all of them. Moves are swept with sphere tracing on that distance, so they
//! never tunnel, and blocked moves slide along the obstacle's surface as habitat-sim's
//! navmesh `try_step` does with sliding on.

use crate::scene::{Rect, Scene};
use glam::DVec2;
use serde::{Deserialize, Serialize};

/// Navigation parameters (Habitat's defaults for R2R-CE).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NavConfig {
    pub agent_radius_m: f64,
    pub agent_height_m: f64,
    /// Objects whose top is at most this high are stepped over (rugs).
    pub max_step_height_m: f64,
    /// Cell size of the free-space grid (≤ 0.05 m).
    pub grid_resolution_m: f64,
    /// With sliding off, a blocked move stops at the contact instead of sliding.
    pub allow_sliding: bool,
}

impl Default for NavConfig {
    fn default() -> Self {
        Self {
            agent_radius_m: 0.1,
            agent_height_m: 1.5,
            max_step_height_m: 0.1,
            grid_resolution_m: 0.05,
            allow_sliding: true,
        }
    }
}

/// Obstacle rectangles with a bucket grid for nearby look-ups.
#[derive(Debug, Clone)]
pub struct Obstacles {
    pub rects: Vec<Rect>,
    origin: DVec2,
    bucket_m: f64,
    nx: usize,
    nz: usize,
    buckets: Vec<Vec<u32>>,
    /// Rectangles bucketed with this reach beyond their edges.
    reach_m: f64,
}

impl Obstacles {
    fn new(rects: Vec<Rect>, bounds: Rect, reach_m: f64) -> Self {
        let bucket_m = 0.5;
        let origin = DVec2::new(bounds.min[0] - 1.0, bounds.min[1] - 1.0);
        let nx = ((bounds.width() + 2.0) / bucket_m).ceil() as usize + 1;
        let nz = ((bounds.depth() + 2.0) / bucket_m).ceil() as usize + 1;
        let mut buckets = vec![Vec::new(); nx * nz];
        for (k, r) in rects.iter().enumerate() {
            let e = r.expand(reach_m);
            let (i0, j0) = (
                ((e.min[0] - origin.x) / bucket_m).floor().max(0.0) as usize,
                ((e.min[1] - origin.y) / bucket_m).floor().max(0.0) as usize,
            );
            let (i1, j1) = (
                ((e.max[0] - origin.x) / bucket_m).floor() as usize,
                ((e.max[1] - origin.y) / bucket_m).floor() as usize,
            );
            for j in j0..=j1.min(nz - 1) {
                for i in i0..=i1.min(nx - 1) {
                    buckets[j * nx + i].push(k as u32);
                }
            }
        }
        Self {
            rects,
            origin,
            bucket_m,
            nx,
            nz,
            buckets,
            reach_m,
        }
    }

    fn bucket(&self, p: DVec2) -> Option<&[u32]> {
        let i = ((p.x - self.origin.x) / self.bucket_m).floor();
        let j = ((p.y - self.origin.y) / self.bucket_m).floor();
        if i < 0.0 || j < 0.0 || i as usize >= self.nx || j as usize >= self.nz {
            return None;
        }
        Some(&self.buckets[j as usize * self.nx + i as usize])
    }

    /// Distance from `p` to the nearest obstacle, capped at `reach_m` (exact below it), and that
    /// obstacle's index.
    pub fn clearance(&self, p: DVec2) -> (f64, Option<usize>) {
        let mut best = self.reach_m;
        let mut arg = None;
        if let Some(b) = self.bucket(p) {
            for &k in b {
                let d = self.rects[k as usize].signed_distance([p.x, p.y]);
                if d < best {
                    best = d;
                    arg = Some(k as usize);
                }
            }
        } else {
            // Outside the house's grid: treat as blocked.
            return (-1.0, None);
        }
        (best, arg)
    }
}

/// The compiled navigation data of a scene.
#[derive(Debug, Clone)]
pub struct NavMap {
    pub config: NavConfig,
    pub obstacles: Obstacles,
    /// The house interior; points outside are never navigable.
    pub bounds: Rect,
    pub grid: NavGrid,
    /// Floor height (y) of the scene.
    pub floor_y: f64,
}

/// The free-space grid: cell (i, j) has its centre at `origin + (i + ½, j + ½) · res`.
#[derive(Debug, Clone)]
pub struct NavGrid {
    pub origin: [f64; 2],
    pub resolution_m: f64,
    pub nx: usize,
    pub nz: usize,
    /// Navigable cell centres.
    pub free: Vec<bool>,
}

impl NavGrid {
    pub fn index(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }
    pub fn centre(&self, i: usize, j: usize) -> DVec2 {
        DVec2::new(
            self.origin[0] + (i as f64 + 0.5) * self.resolution_m,
            self.origin[1] + (j as f64 + 0.5) * self.resolution_m,
        )
    }
    /// The cell containing `p`.
    pub fn cell_of(&self, p: DVec2) -> Option<(usize, usize)> {
        let i = ((p.x - self.origin[0]) / self.resolution_m).floor();
        let j = ((p.y - self.origin[1]) / self.resolution_m).floor();
        if i < 0.0 || j < 0.0 || i as usize >= self.nx || j as usize >= self.nz {
            None
        } else {
            Some((i as usize, j as usize))
        }
    }
    pub fn is_free(&self, i: usize, j: usize) -> bool {
        self.free[self.index(i, j)]
    }
    /// The cell (i, j) if it lies on the grid and is free.
    pub fn free_cell(&self, i: i64, j: i64) -> Option<(usize, usize)> {
        (i >= 0
            && j >= 0
            && i < self.nx as i64
            && j < self.nz as i64
            && self.free[j as usize * self.nx + i as usize])
            .then_some((i as usize, j as usize))
    }
    /// Whether every cell the segment a→b passes through is free (a supercover walk).
    pub fn line_of_sight(&self, a: DVec2, b: DVec2) -> bool {
        let res = self.resolution_m;
        let fa = DVec2::new((a.x - self.origin[0]) / res, (a.y - self.origin[1]) / res);
        let fb = DVec2::new((b.x - self.origin[0]) / res, (b.y - self.origin[1]) / res);
        let (mut i, mut j) = (fa.x.floor() as i64, fa.y.floor() as i64);
        let (ti, tj) = (fb.x.floor() as i64, fb.y.floor() as i64);
        let d = fb - fa;
        let step_i = if d.x > 0.0 { 1 } else { -1 };
        let step_j = if d.y > 0.0 { 1 } else { -1 };
        let t_delta_x = if d.x != 0.0 {
            1.0 / d.x.abs()
        } else {
            f64::INFINITY
        };
        let t_delta_y = if d.y != 0.0 {
            1.0 / d.y.abs()
        } else {
            f64::INFINITY
        };
        let mut t_max_x = if d.x > 0.0 {
            (fa.x.floor() + 1.0 - fa.x) * t_delta_x
        } else if d.x < 0.0 {
            (fa.x - fa.x.floor()) * t_delta_x
        } else {
            f64::INFINITY
        };
        let mut t_max_y = if d.y > 0.0 {
            (fa.y.floor() + 1.0 - fa.y) * t_delta_y
        } else if d.y < 0.0 {
            (fa.y - fa.y.floor()) * t_delta_y
        } else {
            f64::INFINITY
        };
        let free = |i: i64, j: i64| self.free_cell(i, j).is_some();
        loop {
            if !free(i, j) {
                return false;
            }
            if i == ti && j == tj {
                return true;
            }
            if (t_max_x - t_max_y).abs() < 1e-12 {
                // Passing exactly through a corner: both side cells must be free.
                if !free(i + step_i, j) || !free(i, j + step_j) {
                    return false;
                }
                i += step_i;
                j += step_j;
                t_max_x += t_delta_x;
                t_max_y += t_delta_y;
            } else if t_max_x < t_max_y {
                i += step_i;
                t_max_x += t_delta_x;
            } else {
                j += step_j;
                t_max_y += t_delta_y;
            }
            if t_max_x.min(t_max_y) > 1.0 + 1e-9 && (i != ti || j != tj) {
                // Numerical guard: we passed the end cell.
                return free(ti, tj);
            }
        }
    }
}

impl NavMap {
    /// Compile the navigation data of a scene.
    pub fn build(scene: &Scene, config: NavConfig) -> Self {
        let mut rects: Vec<Rect> = scene.walls.iter().map(|w| w.footprint()).collect();
        for o in &scene.objects {
            for p in &o.parts {
                let b = p.bounds;
                // Only what the agent's body would hit: below its head, above a step.
                if b.min[1] < config.agent_height_m && b.max[1] > config.max_step_height_m {
                    rects.push(b.footprint());
                }
            }
        }
        let bounds = scene.footprint;
        let obstacles = Obstacles::new(rects, bounds, 1.0);
        let res = config.grid_resolution_m;
        let nx = (bounds.width() / res).ceil() as usize;
        let nz = (bounds.depth() / res).ceil() as usize;
        let mut grid = NavGrid {
            origin: bounds.min,
            resolution_m: res,
            nx,
            nz,
            free: vec![false; nx * nz],
        };
        let r = config.agent_radius_m;
        for j in 0..nz {
            for i in 0..nx {
                let c = grid.centre(i, j);
                let inside = bounds.contains([c.x, c.y]);
                grid.free[j * nx + i] = inside && obstacles.clearance(c).0 > r;
            }
        }
        Self {
            config,
            obstacles,
            bounds,
            grid,
            floor_y: 0.0,
        }
    }

    /// Clearance of the agent at `p`: distance to the nearest obstacle minus the radius.
    pub fn clearance(&self, p: DVec2) -> f64 {
        if !self.bounds.contains([p.x, p.y]) {
            return -1.0;
        }
        self.obstacles.clearance(p).0 - self.config.agent_radius_m
    }

    pub fn is_navigable(&self, p: DVec2) -> bool {
        self.clearance(p) > 0.0
    }

    /// Whether the whole straight segment a→b is navigable (exact, by sphere tracing).
    pub fn segment_free(&self, a: DVec2, b: DVec2) -> bool {
        let len = (b - a).length();
        if len < 1e-12 {
            return self.is_navigable(a);
        }
        let dir = (b - a) / len;
        let mut t = 0.0;
        loop {
            let c = self.clearance(a + dir * t);
            if c <= 1e-9 {
                return false;
            }
            if t >= len {
                return true;
            }
            t = (t + c.max(1e-4)).min(len);
        }
    }

    /// Obstacle indices within reach of `p` (the bucket's list).
    fn nearby(&self, p: DVec2) -> &[u32] {
        self.obstacles.bucket(p).unwrap_or(&[])
    }

    /// Move from `from` towards `to`: the furthest point reached, sliding along obstacles when
    /// sliding is on (at most four contacts a move, like a navmesh step filter). Contacts are
    /// found analytically: the first time the swept disc touches a rectangle.
    pub fn try_step(&self, from: DVec2, to: DVec2) -> DVec2 {
        const SKIN: f64 = 1e-4;
        let r = self.config.agent_radius_m;
        if self.clearance(from) <= 0.0 {
            // Starting in collision (only from outside data): refuse to move.
            return from;
        }
        let mut pos = from;
        let mut motion = to - from;
        for _ in 0..4 {
            let len = motion.length();
            if len < 1e-9 {
                break;
            }
            let dir = motion / len;
            let mut first: Option<(f64, usize)> = None;
            for &k in self.nearby(pos) {
                let rect = &self.obstacles.rects[k as usize];
                if let Some(t) = sweep_disc_rect(pos, dir, len, rect, r + SKIN) {
                    if first.is_none_or(|(ft, _)| t < ft) {
                        first = Some((t, k as usize));
                    }
                }
            }
            let Some((t, k)) = first else {
                pos += motion;
                break;
            };
            let contact = pos + dir * t;
            let rect = self.obstacles.rects[k];
            let q = DVec2::new(
                contact.x.clamp(rect.min[0], rect.max[0]),
                contact.y.clamp(rect.min[1], rect.max[1]),
            );
            let n = (contact - q).try_normalize().unwrap_or(-dir);
            // Rest exactly one skin away from the surface touched.
            let rest = q + n * (r + SKIN);
            if self.clearance(rest) > 0.0 {
                pos = rest;
            } else if self.clearance(contact) > 0.0 {
                pos = contact;
            }
            if !self.config.allow_sliding {
                break;
            }
            let remaining = dir * (len - t);
            let into = remaining.dot(n);
            motion = if into < 0.0 {
                remaining - n * into
            } else {
                remaining
            };
            if motion.length() < 1e-6 {
                break;
            }
        }
        if self.clearance(pos) > 0.0 && self.bounds.contains([pos.x, pos.y]) {
            pos
        } else {
            from
        }
    }
}

/// First time `t ∈ [0, len]` at which a disc of radius `radius` centred at `p + dir·t` touches
/// `rect`, if it does while moving into it. A disc already touching counts only when it
/// moves inwards (so sliding along a wall is free).
fn sweep_disc_rect(p: DVec2, dir: DVec2, len: f64, rect: &Rect, radius: f64) -> Option<f64> {
    let q = DVec2::new(
        p.x.clamp(rect.min[0], rect.max[0]),
        p.y.clamp(rect.min[1], rect.max[1]),
    );
    let d = p - q;
    let dist = d.length();
    if dist <= radius {
        let n = if dist > 1e-12 { d / dist } else { -dir };
        return if dir.dot(n) < -1e-9 { Some(0.0) } else { None };
    }
    let mut best: Option<f64> = None;
    let mut take = |t: Option<f64>| {
        if let Some(t) = t {
            if (0.0..=len).contains(&t) && best.is_none_or(|b| t < b) {
                best = Some(t);
            }
        }
    };
    // The rounded rectangle = two crossed slabs + four corner discs.
    take(ray_aabb(
        p,
        dir,
        [rect.min[0] - radius, rect.min[1]],
        [rect.max[0] + radius, rect.max[1]],
    ));
    take(ray_aabb(
        p,
        dir,
        [rect.min[0], rect.min[1] - radius],
        [rect.max[0], rect.max[1] + radius],
    ));
    for c in [
        [rect.min[0], rect.min[1]],
        [rect.max[0], rect.min[1]],
        [rect.min[0], rect.max[1]],
        [rect.max[0], rect.max[1]],
    ] {
        take(ray_circle(p, dir, DVec2::new(c[0], c[1]), radius));
    }
    best
}

/// Entry time of a ray into an axis-aligned box (None if it misses or starts inside).
pub(crate) fn ray_aabb(p: DVec2, dir: DVec2, min: [f64; 2], max: [f64; 2]) -> Option<f64> {
    let mut t0 = f64::NEG_INFINITY;
    let mut t1 = f64::INFINITY;
    for (o, d, lo, hi) in [(p.x, dir.x, min[0], max[0]), (p.y, dir.y, min[1], max[1])] {
        if d.abs() < 1e-15 {
            if o < lo || o > hi {
                return None;
            }
        } else {
            let a = (lo - o) / d;
            let b = (hi - o) / d;
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    if t0 <= t1 && t0 >= 0.0 {
        Some(t0)
    } else {
        None
    }
}

fn ray_circle(p: DVec2, dir: DVec2, c: DVec2, radius: f64) -> Option<f64> {
    let m = p - c;
    let b = m.dot(dir);
    let cc = m.length_squared() - radius * radius;
    if cc <= 0.0 {
        return None;
    }
    let disc = b * b - cc;
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t >= 0.0).then_some(t)
}
