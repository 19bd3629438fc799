//! Shared helpers for the world's tests.
#![allow(dead_code)]

use clash_world::scene::*;

/// The 4 m × 4 m test room (x, z ∈ [0, 4]), optionally with one obstacle.
pub fn box_room(obstacle: Option<Rect>) -> Scene {
    Scene::box_room("box", 4.0, 4.0, obstacle.as_slice())
}
