//! Shared helpers for the world's tests.
#![allow(dead_code)]

use clash_world::scene::*;

/// A hand-built single room, 4 m × 4 m interior between x, z ∈ [0, 4], walls 0.1 m thick
/// outside it, ceiling at 2.5 m, optionally one box obstacle.
pub fn box_room(obstacle: Option<Rect>) -> Scene {
    let h = 2.5;
    let walls = vec![
        Box3::new([-0.1, 0.0, -0.1], [4.1, h, 0.0]),
        Box3::new([-0.1, 0.0, 4.0], [4.1, h, 4.1]),
        Box3::new([-0.1, 0.0, -0.1], [0.0, h, 4.1]),
        Box3::new([4.0, 0.0, -0.1], [4.1, h, 4.1]),
    ];
    let objects = obstacle
        .map(|r| {
            vec![Object {
                id: 0,
                category: Category::Cabinet,
                color: NamedColor::Red,
                room: 0,
                parts: vec![Part {
                    bounds: Box3::new([r.min[0], 0.0, r.min[1]], [r.max[0], 1.0, r.max[1]]),
                    rgb: [200, 40, 40],
                }],
            }]
        })
        .unwrap_or_default();
    Scene {
        format_version: SCENE_FORMAT_VERSION,
        name: "box".into(),
        seed: 0,
        ceiling_height_m: h,
        footprint: Rect::new([-0.1, -0.1], [4.1, 4.1]),
        rooms: vec![Room {
            id: 0,
            room_type: RoomType::LivingRoom,
            rect: Rect::new([-0.05, -0.05], [4.05, 4.05]),
            floor_rgb: [150, 100, 60],
            floor_rgb2: [140, 90, 50],
            floor_pattern: FloorPattern::Planks,
            wall_rgb: [220, 200, 170],
            wall_pattern: WallPattern::Plain,
        }],
        walls,
        doorways: vec![],
        objects,
    }
}
