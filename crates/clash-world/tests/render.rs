//! Rendering against analytic distances in a hand-built room.

mod common;

use clash_core::{ActionConfig, Pose, SensorConfig, Vec3};
use clash_world::scene::Rect;
use clash_world::{SceneLibrary, WorldEnv};
use std::sync::Arc;

fn env(x: f64, z: f64, heading_deg: f64, obstacle: Option<Rect>) -> WorldEnv {
    let lib = Arc::new(SceneLibrary::from_scenes(
        vec![common::box_room(obstacle)],
        Default::default(),
    ));
    let mut env = WorldEnv::new(lib, SensorConfig::default(), ActionConfig::default());
    env.place(
        "box",
        Pose::new(Vec3::new(x, 0.0, z), heading_deg.to_radians()),
    )
    .expect("start");
    env
}

#[test]
fn depth_of_a_facing_wall_is_constant_z_depth() {
    // Facing −z from z = 3: the wall face at z = 0 is 3 m ahead. Habitat's depth is z-depth,
    // so every pixel that sees that wall reads 3 m, also off-centre.
    let e = env(2.0, 3.0, 0.0, None);
    let pano = e.render_panorama().expect("render");
    let front = pano.views[0].depth.as_ref().expect("depth");
    let mid = front.height / 2;
    for u in [front.width / 2, front.width / 4, front.width * 3 / 4] {
        let d = front.at(u, mid - 10);
        assert!((d - 3.0).abs() < 0.01, "pixel {u}: depth {d}");
    }
    // Depth is clipped to the sensor's 10 m.
    assert!(front.data_m.iter().all(|d| (0.0..=10.0).contains(d)));
}

#[test]
fn views_go_clockwise_from_the_heading() {
    // View 3 looks 90° to the right of −z, i.e. along +x: the wall at x = 4 is 2 m away.
    let e = env(2.0, 3.0, 0.0, None);
    let pano = e.render_panorama().expect("render");
    assert_eq!(pano.views.len(), 12);
    let right = pano.views[3].depth.as_ref().expect("depth");
    let d = right.at(right.width / 2, right.height / 2 - 10);
    assert!((d - 2.0).abs() < 0.01, "right view depth {d}");
    let back = pano.views[6].depth.as_ref().expect("depth");
    let d = back.at(back.width / 2, back.height / 2 - 10);
    assert!((d - 1.0).abs() < 0.01, "back view depth {d}");
}

#[test]
fn floor_is_seen_below_the_horizon_at_the_right_distance() {
    // The bottom row of a 90° view looks 45°·(1 − 1/W) down; from 1.25 m the floor is then
    // ≈ 1.25 m ahead in z-depth at the centre column.
    // Facing +z from z = 0.5: the far wall is 3.5 m away, beyond where the bottom row meets the floor.
    let e = env(2.0, 0.5, 180.0, None);
    let pano = e.render_panorama().expect("render");
    let front = pano.views[0].depth.as_ref().expect("depth");
    let w = front.width as f64;
    let yc = w / 2.0 - 0.5;
    let xc = 0.5;
    let f = w / 2.0;
    let hn = (xc * xc + f * f).sqrt();
    let expect = 1.25 / (yc / hn) * (f / hn);
    let d = front.at(front.width / 2, front.height - 1) as f64;
    assert!((d - expect).abs() < 0.01, "floor depth {d} vs {expect}");
}

#[test]
fn lidar_ranges_match_the_room() {
    let obstacle = Rect::new([1.5, 1.0], [2.5, 1.5]);
    let e = env(2.0, 3.0, 0.0, Some(obstacle));
    let scan = e.render_lidar().expect("scan");
    assert_eq!(scan.ranges_m.len(), 360);
    // Ahead (−z): the obstacle's face at z = 1.5, 1.5 m away. Left (+90°, −x): wall at x = 0.
    assert!(
        (scan.ranges_m[0] - 1.5).abs() < 1e-4,
        "ahead {}",
        scan.ranges_m[0]
    );
    assert!(
        (scan.ranges_m[90] - 2.0).abs() < 1e-4,
        "left {}",
        scan.ranges_m[90]
    );
    // Behind (+z): wall at z = 4. Right (−90°, +x): wall at x = 4.
    assert!(
        (scan.ranges_m[180] - 1.0).abs() < 1e-4,
        "behind {}",
        scan.ranges_m[180]
    );
    assert!(
        (scan.ranges_m[270] - 2.0).abs() < 1e-4,
        "right {}",
        scan.ranges_m[270]
    );
}

#[test]
fn rgb_sees_the_red_obstacle_ahead() {
    let obstacle = Rect::new([1.5, 1.0], [2.5, 1.5]);
    let e = env(2.0, 3.0, 0.0, Some(obstacle));
    let pano = e.render_panorama().expect("render");
    let rgb = pano.views[0].rgb.as_ref().expect("rgb");
    // 40 rows below the horizon the ray is at 0.71 m height when it reaches the box 1.5 m ahead.
    let [r, g, b] = rgb.pixel(rgb.width / 2, rgb.height / 2 + 40);
    assert!(r > 120 && g < 60 && b < 60, "centre pixel {r},{g},{b}");
}
