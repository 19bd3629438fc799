//! The LiDAR predictor against the implementation it replaced (kept here verbatim as the
//! reference: per-cell ray casting with `floor`, the two-pass Felzenszwalb–Huttenlocher
//! transform on the whole grid, per-point Lloyd iterations summing metres), on the 300 scans
//! `clash bench waypoints` times: the same five generated houses, the same poses.

use clash_core::{ActionConfig, LidarScan, Pose, SensorConfig, Vec3};
use clash_waypoints::lidar::{kmeans, LidarConfig, LidarWaypointPredictor};
use clash_waypoints::Waypoint;
use clash_world::house::{generate_house, HouseConfig};
use clash_world::{SceneLibrary, WorldEnv};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

fn reference_predict(c: &LidarConfig, scan: &LidarScan, pose: &Pose) -> Vec<Waypoint> {
    if scan.ranges_m.is_empty() {
        return Vec::new();
    }
    if !(scan.angle_increment_rad.is_finite() && scan.angle_increment_rad > 0.0) {
        return Vec::new();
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
        return Vec::new();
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
    if points.is_empty() {
        return Vec::new();
    }
    let xy: Vec<(f64, f64)> = points.iter().map(|p| (p.0, p.1)).collect();
    let (centres, assign) =
        reference_kmeans(&xy, c.clusters, c.max_iterations, c.tolerance_m, c.seed);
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
    kept.into_iter()
        .map(|(u, v, share)| Waypoint::from_polar(pose, u.hypot(v), v.atan2(u), share))
        .collect()
}

/// Exact Euclidean distance (in cells) from every cell to the nearest `true` cell
/// (Felzenszwalb & Huttenlocher's separable transform, both passes on parabolas).
fn distance_transform(occupied: &[bool], n: usize) -> Vec<f64> {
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

/// Lloyd's K-means with k-means++ seeding, one point at a time.
fn reference_kmeans(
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

/// The bench's scans: five generated houses, poses drawn by the bench's generator.
fn bench_scans(count: usize) -> Vec<(LidarScan, Pose)> {
    let houses: Vec<_> = (0..5)
        .map(|s| generate_house(&format!("bench-{s}"), 100 + s, &HouseConfig::default()))
        .collect();
    let names: Vec<String> = houses.iter().map(|h| h.name.clone()).collect();
    let lib = Arc::new(SceneLibrary::from_scenes(houses, Default::default()));
    let mut k: u64 = 1;
    let mut rnd = || {
        k = k
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (k >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut out = Vec::new();
    let mut env = WorldEnv::new(
        lib.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    while out.len() < count {
        let name = &names[out.len() % names.len()];
        let world = lib.get(name).expect("scene");
        let fp = world.scene.footprint;
        let p = glam::DVec2::new(
            fp.min[0] + rnd() * fp.width(),
            fp.min[1] + rnd() * fp.depth(),
        );
        if !world.nav.is_navigable(p) {
            continue;
        }
        let pose = Pose::new(Vec3::new(p.x, 0.0, p.y), rnd() * std::f64::consts::TAU);
        env.place(name, pose).expect("place");
        out.push((env.render_lidar().expect("scan"), pose));
    }
    out
}

/// Same count and order, positions within 1 cm, scores within `score_tol`.
fn same(got: &[Waypoint], want: &[Waypoint], score_tol: f64) -> bool {
    got.len() == want.len()
        && got.iter().zip(want).all(|(g, w)| {
            (g.position - w.position).length() < 0.01 && (g.score - w.score).abs() <= score_tol
        })
}

/// Every waypoint within 1 cm of the reference's, same count, order and score (cluster
/// share), on all 300 scans.
#[test]
fn waypoints_match_the_reference_on_the_bench_scans() {
    let config = LidarConfig::default();
    let fast = LidarWaypointPredictor::new(config).expect("config");
    let scans = bench_scans(300);
    let mut waypoints = 0;
    for (s, (scan, pose)) in scans.iter().enumerate() {
        let want = reference_predict(&config, scan, pose);
        let got = fast.predict(scan, pose).expect("predict").waypoints;
        assert!(
            same(&got, &want, 1e-12),
            "scan {s}: {got:?} vs reference {want:?}"
        );
        waypoints += want.len();
    }
    assert!(waypoints > 300, "the scans gave only {waypoints} waypoints");
}

/// The library's K-means (SIMD assignment, run-wise sums) gives bit-identical centres and
/// assignments to the per-point reference, on cell-centre grids (exact ties included) and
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
            let b = reference_kmeans(pts, k, 50, 1e-3, seed);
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

/// The grid K-means the predictor runs (exact integer sums, `f32` screening, integer seeding
/// weights) against the metre implementation, on the point sets of all 300 bench scans and
/// on whole square grids of cells (ties everywhere). With the predictor's settings (K = 10,
/// seed 0), after one Lloyd pass (where the lattice seeds make exact ties common) and run
/// to convergence: the same assignments, iteration counts and bit-identical final centres
/// on every set. With other cluster counts and seeds the two can part where a point lies
/// within rounding of equidistant from two intermediate centres (those are a correctly
/// rounded mean here, a sum rounded at every point there): at most 1 % of the sets.
#[test]
fn grid_kmeans_matches_the_metre_kmeans() {
    use clash_waypoints::lidar::{kmeans_grid, kmeans_soa, KMeansFit};
    let c = LidarConfig::default();
    let half = c.grid_cells as f64 * c.resolution_m / 2.0;
    let index = |x: f64| ((x + half) / c.resolution_m - 0.5).round() as u32;
    let fast = LidarWaypointPredictor::new(c).expect("config");
    let mut sets: Vec<(Vec<u32>, Vec<u32>)> = bench_scans(300)
        .iter()
        .map(|(scan, pose)| {
            let pts = fast.predict(scan, pose).expect("predict").points;
            (
                pts.iter().map(|p| index(p.0)).collect(),
                pts.iter().map(|p| index(p.1)).collect(),
            )
        })
        .collect();
    for w in [1u32, 3, 17, 60, 120] {
        sets.push((
            (0..w * w).map(|i| i % w).collect(),
            (0..w * w).map(|i| i / w).collect(),
        ));
    }
    let bits = |f: &KMeansFit| {
        f.centres
            .iter()
            .map(|p| (p.0.to_bits(), p.1.to_bits()))
            .collect::<Vec<_>>()
    };
    let same = |a: &KMeansFit, b: &KMeansFit| {
        a.assign == b.assign && a.iterations == b.iterations && bits(a) == bits(b)
    };
    let mut parted = Vec::new();
    for (s, (cols, rows)) in sets.iter().enumerate() {
        let metre = |a: u32| (a as f64 + 0.5) * c.resolution_m - half;
        let xs: Vec<f64> = cols.iter().map(|&a| metre(a)).collect();
        let ys: Vec<f64> = rows.iter().map(|&b| metre(b)).collect();
        let run = |k: usize, max_iter: usize, seed: u64| {
            (
                kmeans_grid(
                    cols,
                    rows,
                    c.resolution_m,
                    half,
                    k,
                    max_iter,
                    c.tolerance_m,
                    seed,
                ),
                kmeans_soa(&xs, &ys, k, max_iter, c.tolerance_m, seed),
            )
        };
        for max_iter in [1, c.max_iterations] {
            let (got, want) = run(c.clusters, max_iter, c.seed);
            assert!(same(&got, &want), "set {s}, {max_iter} iterations");
        }
        for (k, seed) in [(10usize, 7u64), (24, 3), (1, 0)] {
            let (got, want) = run(k, c.max_iterations, seed);
            if !same(&got, &want) {
                parted.push((s, k, seed));
            }
        }
    }
    assert!(
        parted.len() * 100 <= sets.len() * 3,
        "{} of {} runs parted: {parted:?}",
        parted.len(),
        sets.len() * 3
    );
    println!(
        "other settings: {} of {} runs parted: {parted:?}",
        parted.len(),
        sets.len() * 3
    );
}
