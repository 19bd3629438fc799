//! The LiDAR predictor on hand-built scans: corridor, T junction, closed room, bad input.

use clash_core::{LidarScan, Pose, Vec3};
use clash_waypoints::lidar::{LidarConfig, LidarWaypointPredictor};
use clash_waypoints::WaypointError;

/// Robot frame (u forward, v left) segments; ray k at angle k·1° counter-clockwise.
/// A wall from one (u, v) point to another.
type Segment = ((f64, f64), (f64, f64));

fn scan(segments: &[Segment], max_range: f64) -> LidarScan {
    let rays = 360;
    let ranges = (0..rays)
        .map(|k| {
            let a = (k as f64).to_radians();
            let d = (a.cos(), a.sin());
            let mut best = f64::INFINITY;
            for &((x1, y1), (x2, y2)) in segments {
                // Solve t·d = p1 + s·(p2 − p1).
                let (ex, ey) = (x2 - x1, y2 - y1);
                let den = d.0 * ey - d.1 * ex;
                if den.abs() < 1e-12 {
                    continue;
                }
                let t = (x1 * ey - y1 * ex) / den;
                let s = (x1 * d.1 - y1 * d.0) / den;
                if t > 0.0 && (0.0..=1.0).contains(&s) {
                    best = best.min(t);
                }
            }
            if best > max_range {
                f32::INFINITY
            } else {
                best as f32
            }
        })
        .collect();
    LidarScan {
        angle_increment_rad: std::f64::consts::TAU / rays as f64,
        range_min_m: 0.1,
        range_max_m: max_range,
        ranges_m: ranges,
    }
}

fn predictor() -> LidarWaypointPredictor {
    LidarWaypointPredictor::new(LidarConfig::default()).expect("config")
}

fn origin() -> Pose {
    Pose::new(Vec3::ZERO, 0.0)
}

/// (forward, left) of a waypoint in the robot frame.
fn uv(w: &clash_waypoints::Waypoint) -> (f64, f64) {
    (
        w.distance_m * w.heading_rad.cos(),
        w.distance_m * w.heading_rad.sin(),
    )
}

#[test]
fn corridor_gives_waypoints_along_it_in_both_directions() {
    // Walls 0.8 m either side, running far ahead and behind.
    let s = scan(
        &[((-20.0, 0.8), (20.0, 0.8)), ((-20.0, -0.8), (20.0, -0.8))],
        12.0,
    );
    let p = predictor().predict(&s, &origin()).expect("predict");
    assert!(p.waypoints.len() >= 2, "{:?}", p.waypoints);
    for w in &p.waypoints {
        let (_, v) = uv(w);
        assert!(v.abs() < 0.3, "waypoint off the corridor axis: {w:?}");
    }
    assert!(p.waypoints.iter().any(|w| uv(w).0 > 1.0), "none ahead");
    assert!(p.waypoints.iter().any(|w| uv(w).0 < -1.0), "none behind");
}

#[test]
fn t_junction_gives_waypoints_in_the_three_open_directions() {
    // Stem: the robot stands in a corridor running back (−u), walls at v = ±0.8 up to u = 1.5;
    // there it meets a crossing corridor between u = 1.5 and u = 3.1, open left and right.
    // "Left" and "right" waypoints lie in the crossing corridor beyond the stem walls (|v| > 0.8).
    let segs = [
        ((-20.0, 0.8), (1.5, 0.8)),
        ((-20.0, -0.8), (1.5, -0.8)),
        ((1.5, 0.8), (1.5, 20.0)),
        ((1.5, -0.8), (1.5, -20.0)),
        ((3.1, -20.0), (3.1, 20.0)),
    ];
    let p = predictor()
        .predict(&scan(&segs, 12.0), &origin())
        .expect("predict");
    let back = p
        .waypoints
        .iter()
        .any(|w| uv(w).0 < -1.0 && uv(w).1.abs() < 0.5);
    let left = p
        .waypoints
        .iter()
        .any(|w| uv(w).1 > 0.8 && (1.5..3.1).contains(&uv(w).0));
    let right = p
        .waypoints
        .iter()
        .any(|w| uv(w).1 < -0.8 && (1.5..3.1).contains(&uv(w).0));
    assert!(
        back && left && right,
        "back {back} left {left} right {right}: {:?}",
        p.waypoints.iter().map(uv).collect::<Vec<_>>()
    );
}

#[test]
fn closed_room_gives_none_outside() {
    // A 2.4 m × 2.0 m room around the robot.
    let (a, b) = (1.2, 1.0);
    let segs = [
        ((-a, -b), (a, -b)),
        ((a, -b), (a, b)),
        ((a, b), (-a, b)),
        ((-a, b), (-a, -b)),
    ];
    let p = predictor()
        .predict(&scan(&segs, 12.0), &origin())
        .expect("predict");
    assert!(!p.waypoints.is_empty());
    for w in &p.waypoints {
        let (u, v) = uv(w);
        assert!(
            u.abs() < a - 0.25 && v.abs() < b - 0.25,
            "waypoint outside or at the wall: ({u:.2}, {v:.2})"
        );
    }
}

#[test]
fn world_frame_follows_the_pose() {
    let s = scan(
        &[((-20.0, 0.8), (20.0, 0.8)), ((-20.0, -0.8), (20.0, -0.8))],
        12.0,
    );
    let pose = Pose::new(Vec3::new(5.0, 0.0, 2.0), std::f64::consts::FRAC_PI_2);
    let p = predictor().predict(&s, &pose).expect("predict");
    for w in &p.waypoints {
        // Heading +90° looks along −x: robot-forward u maps to −x, left v maps to +z.
        let (u, v) = uv(w);
        assert!(
            (w.position.x - (5.0 - u)).abs() < 1e-9 && (w.position.z - (2.0 + v)).abs() < 1e-9,
            "{w:?}"
        );
    }
}

#[test]
fn bad_scans_are_errors_or_counted() {
    let pred = predictor();
    let empty = LidarScan {
        angle_increment_rad: 0.1,
        range_min_m: 0.1,
        range_max_m: 10.0,
        ranges_m: vec![],
    };
    assert_eq!(
        pred.predict(&empty, &origin()).expect_err("empty"),
        WaypointError::EmptyScan
    );
    let nan = LidarScan {
        ranges_m: vec![f32::NAN; 360],
        angle_increment_rad: 0.0175,
        ..empty.clone()
    };
    assert_eq!(
        pred.predict(&nan, &origin()).expect_err("all NaN"),
        WaypointError::NoValidRays { rays: 360 }
    );
    let mut some = scan(
        &[((-20.0, 0.8), (20.0, 0.8)), ((-20.0, -0.8), (20.0, -0.8))],
        12.0,
    );
    for k in (0..360).step_by(10) {
        some.ranges_m[k] = f32::NAN;
    }
    some.ranges_m[5] = -1.0;
    let p = pred.predict(&some, &origin()).expect("partly bad scan");
    assert_eq!(p.invalid_rays, 37);
    assert!(!p.waypoints.is_empty());
    let all_inf = LidarScan {
        ranges_m: vec![f32::INFINITY; 360],
        angle_increment_rad: 0.0175,
        ..empty
    };
    let open = pred.predict(&all_inf, &origin()).expect("open space");
    assert!(
        open.waypoints.len() >= 5,
        "open space should give many waypoints: {}",
        open.waypoints.len()
    );
}
