//! Geodesic distances: any-angle distance fields on the free-space grid, and an exact-corner
//! visibility graph used to check them.
//!
//! An 8-connected grid Dijkstra over-estimates straight distances by up to 8%. The field here
//! is a Dijkstra wavefront whose cells keep a *parent point* they can see (Theta*'s rule): a
//! cell's distance is the Euclidean distance to its parent plus the parent's distance, so
//! straight stretches are exact and paths bend only at obstacle corners.

use crate::nav::NavMap;
use glam::DVec2;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

const NONE: u32 = u32::MAX;
/// Parent id of the field's source point itself.
const SOURCE: u32 = u32::MAX - 1;

/// Geodesic distance from every free grid cell to one target point.
#[derive(Debug, Clone)]
pub struct DistanceField {
    pub target: DVec2,
    /// Distance of each cell centre (infinite where unreachable).
    pub dist: Vec<f32>,
    /// Parent of each cell: a cell index, [`SOURCE`] or [`NONE`].
    parent: Vec<u32>,
}

#[derive(Copy, Clone, PartialEq)]
struct Entry(f64, u32);
impl Eq for Entry {}
impl Ord for Entry {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then_with(|| o.1.cmp(&self.1))
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// The eight neighbours of a cell, as (column, row) offsets, in the order they are tried.
const NEIGHBOURS: [(i64, i64); 8] = [
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

impl DistanceField {
    /// Compute the field towards `target`. The target snaps to the nearest free cell when it is
    /// not itself navigable (as habitat-sim snaps goals onto the navmesh); `None` when no free
    /// cell lies within 1 m of it.
    pub fn compute(nav: &NavMap, target: DVec2) -> Option<Self> {
        Self::compute_within(nav, target, f64::INFINITY)
    }

    /// [`DistanceField::compute`] expanded only to geodesic distance `max_m`: cells further
    /// away stay unreachable (infinite). Point-goal training needs only the neighbourhood of
    /// a goal, and the whole-house field is the slow part of drawing an episode.
    pub fn compute_within(nav: &NavMap, target: DVec2, max_m: f64) -> Option<Self> {
        let g = &nav.grid;
        let n = g.nx * g.nz;
        let mut dist = vec![f64::INFINITY; n];
        let mut parent = vec![NONE; n];
        let mut heap = BinaryHeap::new();
        let (ti, tj) = nearest_free_cell(nav, target, 1.0)?;
        let src_point = if nav.is_navigable(target) {
            target
        } else {
            g.centre(ti, tj)
        };
        // Seed every free cell within 2 cells that sees the target directly.
        let r = 2i64;
        for dj in -r..=r {
            for di in -r..=r {
                let Some((i, j)) = g.free_cell(ti as i64 + di, tj as i64 + dj) else {
                    continue;
                };
                let c = g.centre(i, j);
                if g.line_of_sight(src_point, c) || (di == 0 && dj == 0) {
                    let k = g.index(i, j);
                    dist[k] = (c - src_point).length();
                    parent[k] = SOURCE;
                    heap.push(Entry(dist[k], k as u32));
                }
            }
        }
        let point_of = |p: u32| {
            if p == SOURCE {
                src_point
            } else {
                g.centre(p as usize % g.nx, p as usize / g.nx)
            }
        };
        let dist_of = |d: &Vec<f64>, p: u32| if p == SOURCE { 0.0 } else { d[p as usize] };
        let mut done = vec![false; n];
        while let Some(Entry(d, k)) = heap.pop() {
            let k = k as usize;
            if done[k] || d > dist[k] {
                continue;
            }
            if d > max_m {
                break;
            }
            done[k] = true;
            let (i, j) = (k % g.nx, k / g.nx);
            let ck = g.centre(i, j);
            let pk = parent[k];
            let p_point = point_of(pk);
            let p_dist = dist_of(&dist, pk);
            for (di, dj) in NEIGHBOURS {
                let (ni, nj) = (i as i64 + di, j as i64 + dj);
                if ni < 0 || nj < 0 || ni >= g.nx as i64 || nj >= g.nz as i64 {
                    continue;
                }
                let (ni, nj) = (ni as usize, nj as usize);
                let m = g.index(ni, nj);
                if done[m] || !g.free[m] {
                    continue;
                }
                // Diagonal moves may not cut a blocked corner.
                if di != 0 && dj != 0 && (!g.is_free(ni, j) || !g.is_free(i, nj)) {
                    continue;
                }
                let cm = g.centre(ni, nj);
                let (cand, par) = if g.line_of_sight(p_point, cm) || nav.segment_free(p_point, cm) {
                    (p_dist + (cm - p_point).length(), pk)
                } else {
                    (d + (cm - ck).length(), k as u32)
                };
                if cand < dist[m] - 1e-12 {
                    dist[m] = cand;
                    parent[m] = par;
                    heap.push(Entry(cand, m as u32));
                }
            }
        }
        if max_m.is_finite() {
            // Tentative distances of the unsettled frontier are only upper bounds: drop them.
            for (d, settled) in dist.iter_mut().zip(&done) {
                if !settled {
                    *d = f64::INFINITY;
                }
            }
        }
        Some(Self {
            target: src_point,
            dist: dist.into_iter().map(|d| d as f32).collect(),
            parent,
        })
    }

    /// Geodesic distance from `p` to the target. Exact (Euclidean) when the straight segment
    /// is free; otherwise through the parent point of `p`'s cell. Infinite when unreachable.
    pub fn distance(&self, nav: &NavMap, p: DVec2) -> f64 {
        if nav.segment_free(p, self.target) {
            return (p - self.target).length();
        }
        match self.anchor(nav, p) {
            Some((point, d)) => d + (p - point).length(),
            None => f64::INFINITY,
        }
    }

    /// A point `p` can walk to in a straight line, with its geodesic distance to the target.
    fn anchor(&self, nav: &NavMap, p: DVec2) -> Option<(DVec2, f64)> {
        let g = &nav.grid;
        let (i, j) = nearest_free_cell(nav, p, 0.3)?;
        let k = g.index(i, j);
        if !self.dist[k].is_finite() {
            return None;
        }
        let par = self.parent[k];
        if par != NONE {
            let (pp, pd) = if par == SOURCE {
                (self.target, 0.0)
            } else {
                (
                    g.centre(par as usize % g.nx, par as usize / g.nx),
                    self.dist[par as usize] as f64,
                )
            };
            if nav.segment_free(p, pp) {
                return Some((pp, pd));
            }
        }
        Some((g.centre(i, j), self.dist[k] as f64))
    }

    /// The corners of the shortest path from `p` to the target, `p` and the target included.
    pub fn path(&self, nav: &NavMap, p: DVec2) -> Vec<DVec2> {
        if nav.segment_free(p, self.target) {
            return vec![p, self.target];
        }
        let g = &nav.grid;
        let Some((i, j)) = nearest_free_cell(nav, p, 0.3) else {
            return Vec::new();
        };
        let mut k = g.index(i, j) as u32;
        if !self.dist[k as usize].is_finite() {
            return Vec::new();
        }
        let mut out = vec![p];
        // The parent of p's cell if p sees it, else the cell centre.
        let par = self.parent[k as usize];
        if par != SOURCE
            && par != NONE
            && nav.segment_free(p, g.centre(par as usize % g.nx, par as usize / g.nx))
        {
            k = par;
        }
        let mut guard = 0;
        loop {
            out.push(g.centre(k as usize % g.nx, k as usize / g.nx));
            let par = self.parent[k as usize];
            if par == SOURCE || par == NONE || guard > g.nx * g.nz {
                break;
            }
            k = par;
            guard += 1;
        }
        out.push(self.target);
        out
    }
}

/// The free cell nearest to `p` within `max_m`.
pub fn nearest_free_cell(nav: &NavMap, p: DVec2, max_m: f64) -> Option<(usize, usize)> {
    let g = &nav.grid;
    let ci = ((p.x - g.origin[0]) / g.resolution_m).floor() as i64;
    let cj = ((p.y - g.origin[1]) / g.resolution_m).floor() as i64;
    let reach = (max_m / g.resolution_m).ceil() as i64;
    let mut best: Option<((usize, usize), f64)> = None;
    for ring in 0..=reach {
        for dj in -ring..=ring {
            for di in -ring..=ring {
                if di.abs() != ring && dj.abs() != ring {
                    continue;
                }
                let Some((i, j)) = g.free_cell(ci + di, cj + dj) else {
                    continue;
                };
                let d = (g.centre(i, j) - p).length();
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some(((i, j), d));
                }
            }
        }
        // Anything in a later ring is at least `ring` cells away.
        if let Some((c, d)) = best {
            if d <= ring as f64 * g.resolution_m {
                return Some(c);
            }
        }
    }
    best.map(|(c, _)| c)
}

/// Shortest paths through obstacle corners: the exact answer for the free space of squares
/// inflated by the agent radius (a slight over-estimate of the round-cornered true free space,
/// by at most (2 − π/2)·r per corner turned). Used to check the distance fields.
#[derive(Debug, Clone)]
pub struct VisibilityGraph {
    pub vertices: Vec<DVec2>,
    edges: Vec<Vec<(usize, f64)>>,
}

impl VisibilityGraph {
    pub fn build(nav: &NavMap) -> Self {
        let r = nav.config.agent_radius_m + 0.005;
        let mut vertices = Vec::new();
        for rect in &nav.obstacles.rects {
            for c in [
                [rect.min[0] - r, rect.min[1] - r],
                [rect.max[0] + r, rect.min[1] - r],
                [rect.min[0] - r, rect.max[1] + r],
                [rect.max[0] + r, rect.max[1] + r],
            ] {
                let v = DVec2::new(c[0], c[1]);
                if nav.is_navigable(v) && !vertices.iter().any(|w: &DVec2| (*w - v).length() < 1e-6)
                {
                    vertices.push(v);
                }
            }
        }
        let mut edges = vec![Vec::new(); vertices.len()];
        for a in 0..vertices.len() {
            for b in (a + 1)..vertices.len() {
                if nav.segment_free(vertices[a], vertices[b]) {
                    let d = (vertices[a] - vertices[b]).length();
                    edges[a].push((b, d));
                    edges[b].push((a, d));
                }
            }
        }
        Self { vertices, edges }
    }

    /// Shortest distance between two navigable points.
    pub fn distance(&self, nav: &NavMap, a: DVec2, b: DVec2) -> f64 {
        if nav.segment_free(a, b) {
            return (a - b).length();
        }
        let n = self.vertices.len();
        let mut dist = vec![f64::INFINITY; n];
        let mut heap = BinaryHeap::new();
        for (k, v) in self.vertices.iter().enumerate() {
            if nav.segment_free(a, *v) {
                dist[k] = (a - *v).length();
                heap.push(Entry(dist[k], k as u32));
            }
        }
        let mut best = f64::INFINITY;
        while let Some(Entry(d, k)) = heap.pop() {
            let k = k as usize;
            if d > dist[k] || d >= best {
                continue;
            }
            if nav.segment_free(self.vertices[k], b) {
                best = best.min(d + (self.vertices[k] - b).length());
            }
            for &(m, w) in &self.edges[k] {
                if d + w < dist[m] {
                    dist[m] = d + w;
                    heap.push(Entry(d + w, m as u32));
                }
            }
        }
        best
    }
}
