//! Motion with sliding, collisions, navigability.

mod common;

use clash_core::{Action, ActionConfig, Environment, GeodesicOracle, Pose, SensorConfig, Vec3};
use clash_world::nav::NavConfig;
use clash_world::{SceneLibrary, WorldEnv};
use std::sync::Arc;

fn env_at(x: f64, z: f64, heading_deg: f64, sliding: bool) -> WorldEnv {
    let nav = NavConfig {
        allow_sliding: sliding,
        ..Default::default()
    };
    let lib = Arc::new(SceneLibrary::from_scenes(vec![common::box_room(None)], nav));
    let mut env = WorldEnv::new(lib, SensorConfig::default(), ActionConfig::default());
    env.place(
        "box",
        Pose::new(Vec3::new(x, 0.0, z), heading_deg.to_radians()),
    )
    .expect("navigable start");
    env
}

#[test]
fn free_forward_step_is_exact_and_does_not_collide() {
    let mut env = env_at(2.0, 2.0, 0.0, true);
    let out = env.step(Action::MoveForward).expect("step");
    assert!(!out.collided);
    assert!(
        (out.pose.position - Vec3::new(2.0, 0.0, 1.75)).length() < 1e-9,
        "{:?}",
        out.pose.position
    );
}

#[test]
fn head_on_wall_stops_at_contact_and_collides() {
    // Wall face at z = 0; agent radius 0.1; start 0.3 m from the wall facing it (−z).
    let mut env = env_at(2.0, 0.3, 0.0, true);
    let out = env.step(Action::MoveForward).expect("step");
    assert!(out.collided);
    let z = out.pose.position.z;
    assert!((z - 0.1).abs() < 1e-3, "stopped at z = {z}");
    let again = env.step(Action::MoveForward).expect("step");
    assert!(again.collided);
    assert!((again.pose.position - out.pose.position).length() < 1e-6);
}

#[test]
fn oblique_move_slides_along_the_wall() {
    // 45° towards the wall at z = 0 from 0.11 m away: most of the step becomes a slide along −x.
    let mut env = env_at(2.0, 0.11, 45.0, true);
    let out = env.step(Action::MoveForward).expect("step");
    assert!(out.collided);
    let p = out.pose.position;
    let slid = 2.0 - p.x;
    assert!(slid > 0.15, "slid only {slid} m along the wall");
    assert!(p.z >= 0.1 - 1e-9 && p.z < 0.12, "z = {}", p.z);
    // Without sliding the same move stops at the contact.
    let mut stiff = env_at(2.0, 0.11, 45.0, false);
    let o2 = stiff.step(Action::MoveForward).expect("step");
    assert!(o2.collided);
    assert!(2.0 - o2.pose.position.x < 0.02);
}

#[test]
fn turns_change_heading_by_the_turn_angle_only() {
    let mut env = env_at(2.0, 2.0, 0.0, true);
    env.step(Action::TurnLeft).expect("step");
    assert!((env.pose().heading_rad - 15f64.to_radians()).abs() < 1e-12);
    env.step(Action::TurnRight).expect("step");
    env.step(Action::TurnRight).expect("step");
    assert!((env.pose().heading_rad + 15f64.to_radians()).abs() < 1e-12);
    assert_eq!(env.pose().position, Vec3::new(2.0, 0.0, 2.0));
}

#[test]
fn never_leaves_free_space_on_random_walks() {
    let obstacle = clash_world::scene::Rect::new([1.5, 1.5], [2.5, 2.5]);
    let lib = Arc::new(SceneLibrary::from_scenes(
        vec![common::box_room(Some(obstacle))],
        NavConfig::default(),
    ));
    let mut env = WorldEnv::new(lib, SensorConfig::default(), ActionConfig::default());
    env.place("box", Pose::new(Vec3::new(0.5, 0.0, 0.5), 0.0))
        .expect("start");
    let mut s = 99u64;
    for _ in 0..5000 {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let a = [
            Action::MoveForward,
            Action::MoveForward,
            Action::TurnLeft,
            Action::TurnRight,
        ][(s >> 33) as usize % 4];
        let out = env.step(a).expect("step");
        let p = out.pose.position;
        assert!(env.is_navigable(p), "left free space at {p:?}");
        // The disc never overlaps the obstacle or the walls.
        let d = obstacle.distance([p.x, p.z]);
        assert!(d >= 0.1 - 1e-9, "inside the obstacle's margin: {d}");
        assert!(p.x >= 0.1 - 1e-9 && p.x <= 3.9 + 1e-9 && p.z >= 0.1 - 1e-9 && p.z <= 3.9 + 1e-9);
    }
}

#[test]
fn start_in_an_obstacle_is_refused_with_a_clear_error() {
    let lib = Arc::new(SceneLibrary::from_scenes(
        vec![common::box_room(None)],
        NavConfig::default(),
    ));
    let mut env = WorldEnv::new(lib, SensorConfig::default(), ActionConfig::default());
    let err = env
        .place("box", Pose::new(Vec3::new(0.02, 0.0, 2.0), 0.0))
        .expect_err("inside the wall margin");
    assert!(err.to_string().contains("not navigable"), "{err}");
}
