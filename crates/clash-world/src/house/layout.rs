//! Room geometry helpers, room types by size, and room styles.

use crate::scene::*;
use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

pub(super) fn round_to(v: f64, step: f64) -> f64 {
    (v / step).round() * step
}

/// A straight piece two rooms share: on line `line` (z when `along_x`, else x), from lo to hi.
#[derive(Debug, Clone, Copy)]
pub(super) struct Shared {
    pub(super) along_x: bool,
    pub(super) line: f64,
    pub(super) lo: f64,
    pub(super) hi: f64,
}

pub(super) fn shared_edge(a: &Rect, b: &Rect) -> Option<Shared> {
    let eps = 1e-6;
    // Vertical boundary (constant x).
    for (x1, x2) in [(a.max[0], b.min[0]), (b.max[0], a.min[0])] {
        if (x1 - x2).abs() < eps {
            let lo = a.min[1].max(b.min[1]);
            let hi = a.max[1].min(b.max[1]);
            if hi > lo {
                return Some(Shared {
                    along_x: false,
                    line: x1,
                    lo,
                    hi,
                });
            }
        }
    }
    for (z1, z2) in [(a.max[1], b.min[1]), (b.max[1], a.min[1])] {
        if (z1 - z2).abs() < eps {
            let lo = a.min[0].max(b.min[0]);
            let hi = a.max[0].min(b.max[0]);
            if hi > lo {
                return Some(Shared {
                    along_x: true,
                    line: z1,
                    lo,
                    hi,
                });
            }
        }
    }
    None
}

pub(super) fn assign_types(rects: &[(Rect, bool)], rng: &mut ChaCha8Rng) -> Vec<RoomType> {
    let mut types = vec![RoomType::Bedroom; rects.len()];
    let mut free: Vec<usize> = (0..rects.len()).filter(|&i| !rects[i].1).collect();
    for (i, (_, hall)) in rects.iter().enumerate() {
        if *hall {
            types[i] = RoomType::Hallway;
        }
    }
    let mut wanted = vec![
        RoomType::LivingRoom,
        RoomType::Kitchen,
        RoomType::Bedroom,
        RoomType::Bathroom,
    ];
    let mut pool = vec![
        RoomType::DiningRoom,
        RoomType::Office,
        RoomType::Bedroom,
        RoomType::Laundry,
        RoomType::Bathroom,
        RoomType::Bedroom,
        RoomType::DiningRoom,
    ];
    pool.shuffle(rng);
    while wanted.len() < free.len() {
        wanted.push(pool.pop().unwrap_or(RoomType::Bedroom));
    }
    wanted.truncate(free.len());
    // Small types take the smallest rooms, the living room the largest, the rest at random.
    free.sort_by(|&a, &b| rects[a].0.area().total_cmp(&rects[b].0.area()));
    let small: Vec<RoomType> = wanted
        .iter()
        .copied()
        .filter(|t| matches!(t, RoomType::Bathroom | RoomType::Laundry))
        .collect();
    let mut others: Vec<RoomType> = wanted
        .iter()
        .copied()
        .filter(|t| {
            !matches!(
                t,
                RoomType::Bathroom | RoomType::Laundry | RoomType::LivingRoom
            )
        })
        .collect();
    others.shuffle(rng);
    let has_living = wanted.contains(&RoomType::LivingRoom);
    let mut k = 0;
    for t in small {
        types[free[k]] = t;
        k += 1;
    }
    let largest = *free.last().unwrap_or(&0);
    if has_living {
        types[largest] = RoomType::LivingRoom;
    }
    for &i in &free[k..] {
        if has_living && i == largest {
            continue;
        }
        types[i] = others.pop().unwrap_or(RoomType::Bedroom);
    }
    types
}

pub(super) fn jitter(rgb: [u8; 3], rng: &mut ChaCha8Rng, amount: i32) -> [u8; 3] {
    let mut out = rgb;
    for c in &mut out {
        *c = (*c as i32 + rng.gen_range(-amount..=amount)).clamp(0, 255) as u8;
    }
    out
}

/// Each room type has its own floor colour and pattern and wall colour and pattern, jittered a
/// little per house, so a learned model can tell room types apart.
pub(super) fn style_room(id: usize, t: RoomType, rect: Rect, rng: &mut ChaCha8Rng) -> Room {
    let (floor, floor2, pattern, wall, wall_pattern) = match t {
        RoomType::Bedroom => (
            [150, 120, 170],
            [150, 120, 170],
            FloorPattern::Carpet,
            [175, 200, 230],
            WallPattern::Plain,
        ),
        RoomType::Bathroom => (
            [110, 175, 200],
            [235, 235, 235],
            FloorPattern::Tiles,
            [200, 235, 240],
            WallPattern::Tiled,
        ),
        RoomType::Kitchen => (
            [235, 235, 225],
            [40, 40, 40],
            FloorPattern::Checker,
            [240, 225, 150],
            WallPattern::Tiled,
        ),
        RoomType::LivingRoom => (
            [160, 110, 60],
            [140, 95, 50],
            FloorPattern::Planks,
            [225, 205, 170],
            WallPattern::Plain,
        ),
        RoomType::DiningRoom => (
            [95, 60, 35],
            [80, 50, 30],
            FloorPattern::Planks,
            [200, 120, 100],
            WallPattern::Striped,
        ),
        RoomType::Office => (
            [110, 115, 120],
            [110, 115, 120],
            FloorPattern::Carpet,
            [170, 205, 160],
            WallPattern::Plain,
        ),
        RoomType::Hallway => (
            [190, 185, 175],
            [150, 145, 140],
            FloorPattern::Tiles,
            [245, 245, 240],
            WallPattern::Plain,
        ),
        RoomType::Laundry => (
            [120, 140, 170],
            [100, 120, 150],
            FloorPattern::Tiles,
            [200, 180, 225],
            WallPattern::Striped,
        ),
    };
    Room {
        id,
        room_type: t,
        rect,
        floor_rgb: jitter(floor, rng, 8),
        floor_rgb2: jitter(floor2, rng, 8),
        floor_pattern: pattern,
        wall_rgb: jitter(wall, rng, 8),
        wall_pattern,
    }
}
