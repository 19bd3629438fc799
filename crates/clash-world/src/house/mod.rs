//! Procedural single-floor houses (the built-in world's scenes).
//!
//! A footprint is cut into 4–9 rooms by binary space partition, optionally with a hallway
//! strip; rooms get types by size, doorways along a random spanning tree of the adjacency
//! graph (plus a few loops), walls with the doorway gaps, and furniture placed by type with a
//! check that every doorway of a room stays reachable.
//!
//! - this file: the generator's settings and the layout (partition, hallway, doorways);
//! - [`layout`]: room geometry helpers, room types and room styles;
//! - [`walls`]: the walls with their doorway gaps;
//! - [`furniture`]: the furniture catalogue (size, mount, colours per category), what each
//!   room type holds, and placement that keeps doorways reachable.

mod furniture;
mod layout;
mod walls;

use crate::scene::*;
use furniture::furnish;
use layout::{assign_types, round_to, shared_edge, style_room, Shared};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use walls::build_walls;

/// Knobs of the house generator.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HouseConfig {
    pub min_rooms: usize,
    pub max_rooms: usize,
    pub ceiling_height_m: f64,
    pub wall_thickness_m: f64,
    pub min_room_side_m: f64,
    /// Chance that a house has a hallway strip.
    pub hallway_probability: f64,
    /// Chance of an extra doorway on an adjacency that the spanning tree did not use.
    pub extra_door_probability: f64,
    /// Clearance kept free when checking that furniture leaves rooms passable: the agent
    /// radius plus a margin.
    pub passage_radius_m: f64,
}

impl Default for HouseConfig {
    fn default() -> Self {
        Self {
            min_rooms: 4,
            max_rooms: 9,
            ceiling_height_m: 2.6,
            wall_thickness_m: 0.1,
            min_room_side_m: 2.6,
            hallway_probability: 0.6,
            extra_door_probability: 0.25,
            passage_radius_m: 0.25,
        }
    }
}

/// Generate the house of `seed`. Same seed and config, same house.
pub fn generate_house(name: &str, seed: u64, cfg: &HouseConfig) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Retry with a derived seed in the rare case a layout cannot be connected.
    for attempt in 0..64u64 {
        if attempt > 0 {
            rng = ChaCha8Rng::seed_from_u64(seed ^ (attempt.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
        }
        if let Some(scene) = try_generate(name, cfg, &mut rng) {
            return scene;
        }
    }
    // Unreachable in practice: the partition always yields an adjacency graph.
    try_generate(
        name,
        &HouseConfig {
            hallway_probability: 0.0,
            ..cfg.clone()
        },
        &mut rng,
    )
    .unwrap_or_else(|| panic!("house generator failed for seed {seed}"))
}

fn try_generate(name: &str, cfg: &HouseConfig, rng: &mut ChaCha8Rng) -> Option<Scene> {
    let n_rooms = rng.gen_range(cfg.min_rooms..=cfg.max_rooms);
    // Footprint area grows with the room count (R2R houses: ~10–20 m² a room).
    let area = n_rooms as f64 * rng.gen_range(11.0..17.0);
    let aspect = rng.gen_range(1.0..1.7);
    let w = (area * aspect).sqrt();
    let d = area / w;
    let footprint = Rect::new([0.0, 0.0], [round_to(w, 0.1), round_to(d, 0.1)]);
    let mut rects = hallway_and_halves(footprint, n_rooms, cfg, rng);
    split_rooms(&mut rects, n_rooms, cfg, rng);
    if rects.len() < cfg.min_rooms {
        return None;
    }
    let types = assign_types(&rects, rng);
    let mut rooms: Vec<Room> = rects
        .iter()
        .zip(&types)
        .enumerate()
        .map(|(id, ((rect, _), &t))| style_room(id, t, *rect, rng))
        .collect();
    rooms.sort_by_key(|r| r.id);
    let adjacency = adjacency(&rooms);
    let used = connect_rooms(&rooms, &adjacency, cfg, rng)?;
    let doorways = doorways(&rooms, &adjacency, &used, rng);
    let walls = build_walls(&rooms, &footprint, &doorways, cfg);
    let mut scene = Scene {
        format_version: SCENE_FORMAT_VERSION,
        name: name.to_string(),
        seed: 0,
        ceiling_height_m: cfg.ceiling_height_m,
        footprint,
        rooms,
        walls,
        doorways,
        objects: Vec::new(),
    };
    scene.seed = rng.gen();
    furnish(&mut scene, cfg, rng);
    Some(scene)
}

/// Rooms still to be split, `(rect, is_hallway)`: the whole footprint, or (houses of 5 rooms
/// or more, with `cfg.hallway_probability`) a hallway strip along the long side and the two
/// halves it cuts the house into.
fn hallway_and_halves(
    footprint: Rect,
    n_rooms: usize,
    cfg: &HouseConfig,
    rng: &mut ChaCha8Rng,
) -> Vec<(Rect, bool)> {
    let mut rects: Vec<(Rect, bool)> = Vec::new(); // (rect, is_hallway)
    let with_hallway = n_rooms >= 5 && rng.gen_bool(cfg.hallway_probability);
    if with_hallway {
        let hw = round_to(rng.gen_range(1.3..1.7), 0.05);
        // The strip runs along the long side, cutting the house in two halves.
        let (a, b, hall) = if footprint.width() >= footprint.depth() {
            let z0 = round_to(footprint.depth() * rng.gen_range(0.4..0.6) - hw / 2.0, 0.05);
            (
                Rect::new(footprint.min, [footprint.max[0], z0]),
                Rect::new([footprint.min[0], z0 + hw], footprint.max),
                Rect::new([footprint.min[0], z0], [footprint.max[0], z0 + hw]),
            )
        } else {
            let x0 = round_to(footprint.width() * rng.gen_range(0.4..0.6) - hw / 2.0, 0.05);
            (
                Rect::new(footprint.min, [x0, footprint.max[1]]),
                Rect::new([x0 + hw, footprint.min[1]], footprint.max),
                Rect::new([x0, footprint.min[1]], [x0 + hw, footprint.max[1]]),
            )
        };
        rects.push((hall, true));
        rects.push((a, false));
        rects.push((b, false));
    } else {
        rects.push((footprint, false));
    }
    rects
}

/// Binary space partition: split the largest splittable room until there are `n_rooms`
/// (or none can be split without a side under `cfg.min_room_side_m`).
fn split_rooms(
    rects: &mut Vec<(Rect, bool)>,
    n_rooms: usize,
    cfg: &HouseConfig,
    rng: &mut ChaCha8Rng,
) {
    while rects.len() < n_rooms {
        let mut order: Vec<usize> = (0..rects.len()).filter(|&i| !rects[i].1).collect();
        order.sort_by(|&a, &b| rects[b].0.area().total_cmp(&rects[a].0.area()));
        let mut split = false;
        for i in order {
            let r = rects[i].0;
            let along_x = r.width() >= r.depth();
            let side = if along_x { r.width() } else { r.depth() };
            if side < 2.0 * cfg.min_room_side_m {
                continue;
            }
            let lo = cfg.min_room_side_m / side;
            let t = rng.gen_range(lo.max(0.35)..(1.0 - lo).min(0.65).max(lo.max(0.35) + 1e-6));
            let (a, b) = if along_x {
                let x = round_to(r.min[0] + side * t, 0.05);
                (
                    Rect::new(r.min, [x, r.max[1]]),
                    Rect::new([x, r.min[1]], r.max),
                )
            } else {
                let z = round_to(r.min[1] + side * t, 0.05);
                (
                    Rect::new(r.min, [r.max[0], z]),
                    Rect::new([r.min[0], z], r.max),
                )
            };
            rects[i] = (a, false);
            rects.push((b, false));
            split = true;
            break;
        }
        if !split {
            break;
        }
    }
}

/// Pairs of rooms that share an edge piece of at least 1.2 m, with the piece.
fn adjacency(rooms: &[Room]) -> Vec<(usize, usize, Shared)> {
    let mut adjacency: Vec<(usize, usize, Shared)> = Vec::new();
    for a in 0..rooms.len() {
        for b in (a + 1)..rooms.len() {
            if let Some(s) = shared_edge(&rooms[a].rect, &rooms[b].rect) {
                if s.hi - s.lo >= 1.2 {
                    adjacency.push((a, b, s));
                }
            }
        }
    }
    adjacency
}

/// Which adjacencies get a doorway: a random spanning tree (randomised Prim from the hallway
/// or the living room, bathrooms and laundries kept leaves) plus extra doors between public
/// rooms with `cfg.extra_door_probability`; `None` when the rooms cannot all be connected.
fn connect_rooms(
    rooms: &[Room],
    adjacency: &[(usize, usize, Shared)],
    cfg: &HouseConfig,
    rng: &mut ChaCha8Rng,
) -> Option<Vec<bool>> {
    let root = rooms
        .iter()
        .position(|r| r.room_type == RoomType::Hallway)
        .or_else(|| {
            rooms
                .iter()
                .position(|r| r.room_type == RoomType::LivingRoom)
        })
        .unwrap_or(0);
    let mut in_tree = vec![false; rooms.len()];
    in_tree[root] = true;
    let mut used = vec![false; adjacency.len()];
    let private = |t: RoomType| matches!(t, RoomType::Bathroom | RoomType::Laundry);
    loop {
        let frontier: Vec<usize> = (0..adjacency.len())
            .filter(|&e| {
                let (a, b, _) = adjacency[e];
                in_tree[a] != in_tree[b]
            })
            .collect();
        // Bathrooms and laundries stay leaves: no path should lead through them.
        let through_public: Vec<usize> = frontier
            .iter()
            .copied()
            .filter(|&e| {
                let (a, b, _) = adjacency[e];
                let inside = if in_tree[a] { a } else { b };
                !private(rooms[inside].room_type)
            })
            .collect();
        let pool = if through_public.is_empty() {
            &frontier
        } else {
            &through_public
        };
        let Some(&e) = pool.choose(rng) else { break };
        used[e] = true;
        in_tree[adjacency[e].0] = true;
        in_tree[adjacency[e].1] = true;
    }
    if in_tree.iter().any(|t| !t) {
        return None;
    }
    for (e, u) in used.iter_mut().enumerate() {
        let (a, b, _) = adjacency[e];
        if !*u
            && !private(rooms[a].room_type)
            && !private(rooms[b].room_type)
            && rng.gen_bool(cfg.extra_door_probability)
        {
            *u = true;
        }
    }
    Some(used)
}

/// A doorway on each used adjacency: a wide passage between two open rooms (half of the
/// time), else a door of 0.9–1.1 m, at a random place along the shared piece.
fn doorways(
    rooms: &[Room],
    adjacency: &[(usize, usize, Shared)],
    used: &[bool],
    rng: &mut ChaCha8Rng,
) -> Vec<Doorway> {
    let mut doorways = Vec::new();
    for (e, &(a, b, s)) in adjacency.iter().enumerate() {
        if !used[e] {
            continue;
        }
        let open = |t: RoomType| {
            matches!(
                t,
                RoomType::LivingRoom | RoomType::DiningRoom | RoomType::Kitchen | RoomType::Hallway
            )
        };
        let passage = open(rooms[a].room_type) && open(rooms[b].room_type) && rng.gen_bool(0.5);
        let avail = s.hi - s.lo;
        let width = if passage {
            (avail - 0.6).clamp(1.0, 2.4)
        } else {
            rng.gen_range(0.9..1.1f64).min(avail - 0.4)
        };
        let margin = 0.2 + width / 2.0;
        let c = if s.hi - margin > s.lo + margin {
            rng.gen_range((s.lo + margin)..(s.hi - margin))
        } else {
            (s.lo + s.hi) / 2.0
        };
        let c = round_to(c, 0.05);
        let (center, axis) = if s.along_x {
            ([c, s.line], 'x')
        } else {
            ([s.line, c], 'z')
        };
        doorways.push(Doorway {
            rooms: [a, b],
            center,
            width_m: width,
            axis,
            kind: if passage {
                "passage".into()
            } else {
                "door".into()
            },
        });
    }
    doorways
}
