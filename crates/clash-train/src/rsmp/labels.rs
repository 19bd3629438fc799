//! The free labels the built-in world gives each rendered view, for the view CNN's training
//! (they need the scene, so they live here and not in `clash-rsmp`, which loads on any
//! environment).

use clash_core::Pose;
use clash_rsmp::visual::{CnnArch, VisualConfig};
use clash_world::scene::{Category, NamedColor, RoomType, Scene};
use serde::{Deserialize, Serialize};

/// Room classes: the world's room types and "none" (outside every room).
pub const ROOM_CLASSES: usize = clash_rsmp::visual::ROOM_CLASSES;

/// Outputs of the view CNN's object head with colour labels: one per category (is there a
/// lamp?), then one per category and colour (is there a yellow lamp?), because the
/// instructions name objects by colour and a feature trained on categories alone need not
/// keep it.
pub const OBJECT_LABELS: usize = Category::ALL.len() * (1 + NamedColor::ALL.len());

/// How the view CNN is built and trained: layers, input side, labels, object-loss weight and
/// the renders it learns from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "snake_case")]
pub enum ViewCnnRecipe {
    /// The shipped checkpoint's CNN: 3×3 convolutions on 32×32, category labels, the object
    /// loss a mean over labels ×4, renders at the eval's 224 px.
    #[default]
    Conv32,
    /// Patch convolutions on 64×64 (`--render-rgb-px` ≥ 64, 128 for an even 2× average),
    /// category and (category, colour) labels, the object loss a sum over categories, renders
    /// as the training rollouts render them: room accuracy 0.96 against 0.63, its CNN stage
    /// 6 min against ~15 on the same panoramas (docs/rsmp.md).
    Patch64,
}

impl ViewCnnRecipe {
    /// The CNN's sizes for the built-in world.
    pub fn visual(self) -> VisualConfig {
        match self {
            ViewCnnRecipe::Conv32 => VisualConfig::with_categories(Category::ALL.len())
                .with_input_px(32)
                .with_arch(CnnArch::Conv3x3),
            ViewCnnRecipe::Patch64 => VisualConfig::with_categories(OBJECT_LABELS)
                .with_input_px(64)
                .with_arch(CnnArch::Patch),
        }
    }

    /// Weight of the object BCE (a mean over the labels).
    pub fn object_loss_scale(self) -> f64 {
        match self {
            ViewCnnRecipe::Conv32 => 4.0,
            // A sum over the categories: a mean over mostly-absent labels let the first CNN's
            // head settle on "nothing here" (category accuracy 0.913 against 0.912).
            ViewCnnRecipe::Patch64 => Category::ALL.len() as f64,
        }
    }

    /// Whether the object head also has the (category, colour) outputs.
    pub fn colour_labels(self) -> bool {
        matches!(self, ViewCnnRecipe::Patch64)
    }

    /// Whether the CNN learns from the training rollouts' renders (else the eval's).
    pub fn renders_like_training(self) -> bool {
        matches!(self, ViewCnnRecipe::Patch64)
    }
}

/// The shipped checkpoint's CNN sizes (the default recipe's).
pub fn visual_config() -> VisualConfig {
    ViewCnnRecipe::default().visual()
}

/// Index of the (category, colour) output in the object head.
fn colour_label(category: usize, color: NamedColor) -> usize {
    let c = NamedColor::ALL
        .iter()
        .position(|k| *k == color)
        .unwrap_or(0);
    Category::ALL.len() + category * NamedColor::ALL.len() + c
}

/// Free labels of one rendered view: the room class at the point the view's centre ray hits
/// (pulled back 0.1 m so it stays on the near side of the wall), and the object labels: the
/// categories whose centre lies within the horizontal field of view, closer than 6 m and not
/// behind what the centre row's depth shows at that column, and with `colours` each such
/// object's (category, colour) too ([`OBJECT_LABELS`] outputs, else one per category).
pub fn view_labels(
    scene: &Scene,
    pose: &Pose,
    view_heading_rad: f64,
    hfov_deg: f64,
    depth: &clash_core::DepthImage,
    colours: bool,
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
    let mut cats = vec![
        0f32;
        if colours {
            OBJECT_LABELS
        } else {
            Category::ALL.len()
        }
    ];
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
                if colours {
                    cats[colour_label(i, o.color)] = 1.0;
                }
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
        assert_eq!(
            ViewCnnRecipe::Patch64.visual().categories,
            Category::ALL.len() * (1 + NamedColor::ALL.len())
        );
        // Every (category, colour) pair has its own output after the categories.
        let mut seen = std::collections::BTreeSet::new();
        for i in 0..Category::ALL.len() {
            for c in NamedColor::ALL {
                let k = colour_label(i, *c);
                assert!((Category::ALL.len()..OBJECT_LABELS).contains(&k));
                assert!(seen.insert(k));
            }
        }
    }
}
