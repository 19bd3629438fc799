//! The free labels the built-in world gives each rendered view, for the view CNN's training
//! (they need the scene, so they live here and not in `clash-rsmp`, which loads on any
//! environment).

use clash_core::Pose;
use clash_world::scene::{Category, RoomType, Scene};

/// Room classes: the world's room types and "none" (outside every room).
pub const ROOM_CLASSES: usize = clash_rsmp::visual::ROOM_CLASSES;

/// The view CNN's sizes for the built-in world: one category output per object category.
pub fn visual_config() -> clash_rsmp::visual::VisualConfig {
    clash_rsmp::visual::VisualConfig::with_categories(Category::ALL.len())
}

/// Free labels of one rendered view: the room class at the point the view's centre ray hits
/// (pulled back 0.1 m so it stays on the near side of the wall), and the object categories
/// whose centre lies within the horizontal field of view, closer than 6 m and not behind what
/// the centre row's depth shows at that column.
pub fn view_labels(
    scene: &Scene,
    pose: &Pose,
    view_heading_rad: f64,
    hfov_deg: f64,
    depth: &clash_core::DepthImage,
) -> (usize, Vec<f32>) {
    let row = depth.height / 2;
    let center = depth.at(depth.width / 2, row) as f64;
    let dir = clash_core::geometry::forward_from_heading(view_heading_rad);
    let reach = if center.is_finite() {
        (center - 0.1).max(0.0)
    } else {
        0.0
    };
    let p = pose.position + dir * reach;
    let room = scene
        .room_at([p.x, p.z])
        .map(|r| {
            RoomType::ALL
                .iter()
                .position(|t| *t == r.room_type)
                .unwrap_or(8)
        })
        .unwrap_or(8);
    let mut cats = vec![0f32; Category::ALL.len()];
    let half = (hfov_deg / 2.0).to_radians();
    for o in &scene.objects {
        let c = o.center();
        let d = clash_core::Vec3::new(c[0] - pose.position.x, 0.0, c[1] - pose.position.z);
        let dist = d.length();
        if !(0.2..6.0).contains(&dist) {
            continue;
        }
        let rel = clash_core::wrap_angle_rad(
            clash_core::geometry::heading_from_direction(d) - view_heading_rad,
        );
        if rel.abs() >= half {
            continue;
        }
        // Pinhole column of the object's centre (positive rel = left of centre).
        let x = (0.5 - rel.tan() / (2.0 * half.tan())) * depth.width as f64;
        let col = (x.max(0.0) as usize).min(depth.width - 1);
        let seen = depth.at(col, row) as f64;
        let forward = dist * rel.cos();
        let fp = o.footprint();
        let radius = 0.5 * fp.width().max(fp.depth());
        if !seen.is_finite() || forward - radius <= seen + 0.3 {
            if let Some(i) = Category::ALL.iter().position(|k| *k == o.category) {
                cats[i] = 1.0;
            }
        }
    }
    (room, cats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_planner_has_one_room_class_per_room_type_and_none() {
        assert_eq!(ROOM_CLASSES, RoomType::ALL.len() + 1);
        assert_eq!(visual_config().categories, Category::ALL.len());
    }
}
