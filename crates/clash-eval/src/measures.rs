//! VLN-CE's measures as pure functions of an episode trace, registered by name.
//!
//! Semantics follow VLN-CE's [`habitat_extensions/measures.py`](https://github.com/jacobkrantz/VLN-CE/blob/00cae2638e4cd2f66390a012b8d829dcd0fccafb/habitat_extensions/measures.py) and ETPNav's evaluation:
//! distances are geodesic distances to the goal at each position the agent occupied
//! (consecutive duplicates dropped, the start included); NE is the last; SR needs STOP
//! called and NE ≤ the success distance (VLN-CE: 3 m; VLN-CE writes `<`, which differs only
//! on a set of measure zero); OSR = any distance ≤ it; TL sums Euclidean steps (VLN-CE's
//! docstring says geodesic, its code is Euclidean); SPL = SR · d0 / max(d0, TL) with d0 the
//! episode's geodesic start distance; nDTW = exp(−DTW(path, gt) / (|gt| · success distance))
//! with Euclidean point cost, SDTW = SR · nDTW.
//!
//! DTW here is exact (the O(n·m) recurrence). VLN-CE uses `fastdtw` by default, an
//! approximation that can over-estimate the warping cost, so its nDTW can be slightly lower.

/// What happened in one episode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeTrace {
    /// Positions occupied, consecutive duplicates dropped; the start first.
    pub positions: Vec<[f64; 3]>,
    /// Heading (radians) at each entry of `positions`.
    pub headings: Vec<f64>,
    /// Geodesic distance to the goal at each entry of `positions` (empty without a goal).
    pub distances: Vec<f64>,
    /// The agent called STOP (rather than running out of steps).
    pub stopped: bool,
    /// Low-level actions taken, STOP included.
    pub steps: usize,
    /// Actions that collided.
    pub collisions: usize,
}

/// Everything a measure may read.
#[derive(Debug, Clone, Copy)]
pub struct MeasureInput<'a> {
    pub trace: &'a EpisodeTrace,
    /// Dense ground-truth follower path (for nDTW/SDTW), if the split has one.
    pub gt_locations: Option<&'a [[f64; 3]]>,
    /// Geodesic start-to-goal distance, if the episode has a goal.
    pub d0: Option<f64>,
    pub success_distance: f64,
}

/// One measure. `None` when the episode lacks what it needs (no goal, no gt path).
pub trait Measure: Send + Sync {
    fn name(&self) -> &'static str;
    fn compute(&self, x: &MeasureInput) -> Option<f64>;
}

/// The measures clash registers, each under the name files and tables give it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeasureId {
    Tl,
    Ne,
    OracleNe,
    Osr,
    Sr,
    Spl,
    Ndtw,
    Sdtw,
    Steps,
    Collisions,
    CollisionRate,
}

impl MeasureId {
    /// The name in `episodes.jsonl`, `summary.json` and the tables.
    pub const fn name(self) -> &'static str {
        match self {
            MeasureId::Tl => "tl",
            MeasureId::Ne => "ne",
            MeasureId::OracleNe => "oracle_ne",
            MeasureId::Osr => "osr",
            MeasureId::Sr => "sr",
            MeasureId::Spl => "spl",
            MeasureId::Ndtw => "ndtw",
            MeasureId::Sdtw => "sdtw",
            MeasureId::Steps => "steps",
            MeasureId::Collisions => "collisions",
            MeasureId::CollisionRate => "collision_rate",
        }
    }
}

struct Fn(MeasureId, fn(&MeasureInput) -> Option<f64>);

impl Measure for Fn {
    fn name(&self) -> &'static str {
        self.0.name()
    }
    fn compute(&self, x: &MeasureInput) -> Option<f64> {
        (self.1)(x)
    }
}

fn euclid(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

pub fn trajectory_length(t: &EpisodeTrace) -> f64 {
    // A fold from +0.0: `Sum for f64` starts at -0.0, so an agent that never moved had TL
    // written as `-0.0`.
    t.positions
        .windows(2)
        .map(|w| euclid(&w[0], &w[1]))
        .fold(0.0, |a, b| a + b)
}

fn ne(x: &MeasureInput) -> Option<f64> {
    x.trace.distances.last().copied()
}

fn oracle_ne(x: &MeasureInput) -> Option<f64> {
    x.trace.distances.iter().copied().reduce(f64::min)
}

fn sr(x: &MeasureInput) -> Option<f64> {
    ne(x).map(|d| {
        if x.trace.stopped && d <= x.success_distance {
            1.0
        } else {
            0.0
        }
    })
}

fn osr(x: &MeasureInput) -> Option<f64> {
    oracle_ne(x).map(|d| if d <= x.success_distance { 1.0 } else { 0.0 })
}

fn spl(x: &MeasureInput) -> Option<f64> {
    let s = sr(x)?;
    let d0 = x.d0?;
    let tl = trajectory_length(x.trace);
    let denom = d0.max(tl);
    Some(if denom > 0.0 { s * d0 / denom } else { s })
}

fn ndtw(x: &MeasureInput) -> Option<f64> {
    let gt = x.gt_locations?;
    if gt.is_empty() || x.trace.positions.is_empty() {
        return None;
    }
    Some((-dtw(&x.trace.positions, gt) / (gt.len() as f64 * x.success_distance)).exp())
}

fn sdtw(x: &MeasureInput) -> Option<f64> {
    Some(sr(x)? * ndtw(x)?)
}

/// Exact dynamic time warping cost with Euclidean point distance.
pub fn dtw(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let (n, m) = (a.len(), b.len());
    if n == 0 || m == 0 {
        return f64::INFINITY;
    }
    let mut prev = vec![f64::INFINITY; m + 1];
    let mut cur = vec![f64::INFINITY; m + 1];
    prev[0] = 0.0;
    for ai in a {
        cur[0] = f64::INFINITY;
        for j in 1..=m {
            let c = euclid(ai, &b[j - 1]);
            cur[j] = c + prev[j].min(cur[j - 1]).min(prev[j - 1]);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[m]
}

/// All measures, in report order.
pub fn registry() -> Vec<Box<dyn Measure>> {
    vec![
        Box::new(Fn(MeasureId::Tl, |x| Some(trajectory_length(x.trace)))),
        Box::new(Fn(MeasureId::Ne, ne)),
        Box::new(Fn(MeasureId::OracleNe, oracle_ne)),
        Box::new(Fn(MeasureId::Osr, osr)),
        Box::new(Fn(MeasureId::Sr, sr)),
        Box::new(Fn(MeasureId::Spl, spl)),
        Box::new(Fn(MeasureId::Ndtw, ndtw)),
        Box::new(Fn(MeasureId::Sdtw, sdtw)),
        Box::new(Fn(MeasureId::Steps, |x| Some(x.trace.steps as f64))),
        Box::new(Fn(MeasureId::Collisions, |x| {
            Some(x.trace.collisions as f64)
        })),
        Box::new(Fn(MeasureId::CollisionRate, |x| {
            Some(if x.trace.steps > 0 {
                x.trace.collisions as f64 / x.trace.steps as f64
            } else {
                0.0
            })
        })),
    ]
}

/// A measure by name.
pub fn measure(name: &str) -> Option<Box<dyn Measure>> {
    registry().into_iter().find(|m| m.name() == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(points: &[[f64; 3]], goal: [f64; 3], stopped: bool) -> EpisodeTrace {
        EpisodeTrace {
            positions: points.to_vec(),
            headings: vec![0.0; points.len()],
            // Open floor: geodesic = Euclidean.
            distances: points.iter().map(|p| euclid(p, &goal)).collect(),
            stopped,
            steps: points.len(),
            collisions: 1,
        }
    }

    fn get(name: &str, x: &MeasureInput) -> f64 {
        measure(name).and_then(|m| m.compute(x)).unwrap_or(f64::NAN)
    }

    #[test]
    fn hand_worked_episode() {
        // Start (0,0,0), walk 4 m along x then 3 m along z; goal at (4, 0, 5); d0 = √41.
        let pts = [[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [4.0, 0.0, 3.0]];
        let t = trace(&pts, [4.0, 0.0, 5.0], true);
        let d0 = 41f64.sqrt();
        let x = MeasureInput {
            trace: &t,
            gt_locations: None,
            d0: Some(d0),
            success_distance: 3.0,
        };
        assert!((get("tl", &x) - 7.0).abs() < 1e-12);
        assert!((get("ne", &x) - 2.0).abs() < 1e-12);
        assert_eq!(get("sr", &x), 1.0);
        assert_eq!(get("osr", &x), 1.0);
        // SPL = 1 · √41 / max(√41, 7) = 6.403 / 7.
        assert!((get("spl", &x) - d0 / 7.0).abs() < 1e-12);
        assert!(measure("ndtw").and_then(|m| m.compute(&x)).is_none());
        assert!((get("collision_rate", &x) - 1.0 / 3.0).abs() < 1e-12);
        // Stopping 2 m off with a 1.5 m success distance fails, as does not stopping at all.
        let strict = MeasureInput {
            success_distance: 1.5,
            ..x
        };
        assert_eq!(get("sr", &strict), 0.0);
        let t2 = trace(&pts, [4.0, 0.0, 5.0], false);
        assert_eq!(get("sr", &MeasureInput { trace: &t2, ..x }), 0.0);
        assert_eq!(get("osr", &MeasureInput { trace: &t2, ..x }), 1.0);
    }

    #[test]
    fn oracle_success_on_the_way_but_not_at_the_end() {
        // Passes within 1 m of the goal, ends 5 m away.
        let pts = [[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        let t = trace(&pts, [5.0, 0.0, 1.0], true);
        let x = MeasureInput {
            trace: &t,
            gt_locations: None,
            d0: Some(26f64.sqrt()),
            success_distance: 3.0,
        };
        assert_eq!(get("osr", &x), 1.0);
        assert_eq!(get("sr", &x), 0.0);
        assert_eq!(get("spl", &x), 0.0);
        assert!((get("oracle_ne", &x) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn dtw_hand_worked() {
        // a = (0),(1),(2) on x; b = (0),(2): alignment (0-0)=0, (1-0)=1 or (1-2)=1, (2-2)=0 → 1.
        let a = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        let b = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert!((dtw(&a, &b) - 1.0).abs() < 1e-12);
        assert_eq!(dtw(&a, &a), 0.0);
        // nDTW of an identical path is 1; SDTW is then SR.
        let t = trace(&a, [2.0, 0.0, 0.0], true);
        let x = MeasureInput {
            trace: &t,
            gt_locations: Some(&a),
            d0: Some(2.0),
            success_distance: 3.0,
        };
        assert!((get("ndtw", &x) - 1.0).abs() < 1e-12);
        assert!((get("sdtw", &x) - 1.0).abs() < 1e-12);
        let x2 = MeasureInput {
            gt_locations: Some(&b),
            ..x
        };
        assert!((get("ndtw", &x2) - (-1.0f64 / 6.0).exp()).abs() < 1e-12);
    }

    /// An independent DTW: the full-matrix recursion with memoisation, compared on random paths.
    #[test]
    fn dtw_matches_full_matrix_recursion() {
        fn naive(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
            let (n, m) = (a.len(), b.len());
            let mut d = vec![vec![f64::INFINITY; m]; n];
            for i in 0..n {
                for j in 0..m {
                    let c = euclid(&a[i], &b[j]);
                    d[i][j] = if i == 0 && j == 0 {
                        c
                    } else {
                        let mut best = f64::INFINITY;
                        if i > 0 {
                            best = best.min(d[i - 1][j]);
                        }
                        if j > 0 {
                            best = best.min(d[i][j - 1]);
                        }
                        if i > 0 && j > 0 {
                            best = best.min(d[i - 1][j - 1]);
                        }
                        c + best
                    };
                }
            }
            d[n - 1][m - 1]
        }
        let mut s = 12345u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as f64 / (1u64 << 31) as f64 * 10.0
        };
        for _ in 0..20 {
            let n = 1 + (next() as usize % 15);
            let m = 1 + (next() as usize % 15);
            let a: Vec<[f64; 3]> = (0..n).map(|_| [next(), 0.0, next()]).collect();
            let b: Vec<[f64; 3]> = (0..m).map(|_| [next(), 0.0, next()]).collect();
            assert!((dtw(&a, &b) - naive(&a, &b)).abs() < 1e-9);
        }
    }

    #[test]
    fn registry_names_are_unique() {
        let names: Vec<&str> = registry().iter().map(|m| m.name()).collect();
        let set: std::collections::BTreeSet<&str> = names.iter().copied().collect();
        assert_eq!(names.len(), set.len());
    }

    #[test]
    fn an_agent_that_never_moved_has_tl_plus_zero() {
        let mut t = EpisodeTrace::default();
        t.positions.push([1.0, 0.0, 2.0]);
        let tl = trajectory_length(&t);
        assert_eq!(tl, 0.0);
        assert!(tl.is_sign_positive(), "TL is -0.0");
        assert_eq!(serde_json::to_string(&tl).ok().as_deref(), Some("0.0"));
    }
}
