//! Procedural single-floor houses (the built-in world's scenes).
//!
//! A footprint is cut into 4–9 rooms by binary space partition, optionally with a hallway
//! strip; rooms get types by size, doorways along a random spanning tree of the adjacency
//! graph (plus a few loops), walls with the doorway gaps, and furniture placed by type with a
//! check that every doorway of a room stays reachable.

use crate::scene::*;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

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
    // Binary space partition: split the largest splittable room until we have n_rooms.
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

    // Adjacency: shared edge pieces of at least 1.2 m.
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
    // Random spanning tree (randomised Prim from the hallway or the living room).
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

fn round_to(v: f64, step: f64) -> f64 {
    (v / step).round() * step
}

/// A straight piece two rooms share: on line `line` (z when `along_x`, else x), from lo to hi.
#[derive(Debug, Clone, Copy)]
struct Shared {
    along_x: bool,
    line: f64,
    lo: f64,
    hi: f64,
}

fn shared_edge(a: &Rect, b: &Rect) -> Option<Shared> {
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

fn assign_types(rects: &[(Rect, bool)], rng: &mut ChaCha8Rng) -> Vec<RoomType> {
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

fn jitter(rgb: [u8; 3], rng: &mut ChaCha8Rng, amount: i32) -> [u8; 3] {
    let mut out = rgb;
    for c in &mut out {
        *c = (*c as i32 + rng.gen_range(-amount..=amount)).clamp(0, 255) as u8;
    }
    out
}

/// Each room type has its own floor colour and pattern and wall colour and pattern, jittered a
/// little per house, so a learned model can tell room types apart.
fn style_room(id: usize, t: RoomType, rect: Rect, rng: &mut ChaCha8Rng) -> Room {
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

/// Walls along every room edge, each interior boundary emitted once (as the min-x or min-z
/// edge of the room beyond it), plus the footprint's max-x and max-z sides; doorway gaps cut.
fn build_walls(
    rooms: &[Room],
    footprint: &Rect,
    doors: &[Doorway],
    cfg: &HouseConfig,
) -> Vec<Box3> {
    let mut segs: Vec<(bool, f64, f64, f64)> = Vec::new(); // (along_x, line, lo, hi)
    for r in rooms {
        segs.push((false, r.rect.min[0], r.rect.min[1], r.rect.max[1]));
        segs.push((true, r.rect.min[1], r.rect.min[0], r.rect.max[0]));
    }
    segs.push((false, footprint.max[0], footprint.min[1], footprint.max[1]));
    segs.push((true, footprint.max[1], footprint.min[0], footprint.max[0]));
    let h = cfg.ceiling_height_m;
    let t = cfg.wall_thickness_m / 2.0;
    let mut walls = Vec::new();
    for (along_x, line, lo, hi) in segs {
        let mut pieces = vec![(lo, hi)];
        for d in doors {
            let (d_line, d_c) = if along_x {
                (d.center[1], d.center[0])
            } else {
                (d.center[0], d.center[1])
            };
            if (d.axis == 'x') != along_x || (d_line - line).abs() > 1e-6 {
                continue;
            }
            let (g0, g1) = (d_c - d.width_m / 2.0, d_c + d.width_m / 2.0);
            pieces = pieces
                .into_iter()
                .flat_map(|(a, b)| {
                    let mut out = Vec::new();
                    if g0 > a {
                        out.push((a, g0.min(b)));
                    }
                    if g1 < b {
                        out.push((g1.max(a), b));
                    }
                    out
                })
                .filter(|(a, b)| b - a > 1e-6)
                .collect();
        }
        for (a, b) in pieces {
            // Extend by half a thickness so that corners close.
            let (a, b) = (a - t, b + t);
            walls.push(if along_x {
                Box3::new([a, 0.0, line - t], [b, h, line + t])
            } else {
                Box3::new([line - t, 0.0, a], [line + t, h, b])
            });
        }
    }
    walls
}

/// How a category is placed.
#[derive(Clone, Copy, PartialEq)]
enum Mount {
    /// Back against a wall.
    Wall,
    /// Free-standing in the middle part of the room.
    Center,
    /// Hung on a wall at height.
    Hung,
}

struct Spec {
    cat: Category,
    /// Size along the wall, depth into the room, height.
    size: [f64; 3],
    mount: Mount,
    colors: &'static [NamedColor],
}

use NamedColor as C;

fn spec(cat: Category) -> Spec {
    let (size, mount, colors): ([f64; 3], Mount, &'static [NamedColor]) = match cat {
        Category::Bed => (
            [1.5, 2.0, 0.55],
            Mount::Wall,
            &[C::White, C::Blue, C::Red, C::Gray, C::Pink, C::Green],
        ),
        Category::Nightstand => (
            [0.45, 0.4, 0.55],
            Mount::Wall,
            &[C::Brown, C::White, C::Black],
        ),
        Category::Wardrobe => (
            [1.2, 0.6, 2.0],
            Mount::Wall,
            &[C::Brown, C::White, C::Black, C::Gray],
        ),
        Category::Dresser => (
            [1.0, 0.5, 0.9],
            Mount::Wall,
            &[C::Brown, C::White, C::Yellow],
        ),
        Category::Sofa => (
            [2.0, 0.9, 0.85],
            Mount::Wall,
            &[
                C::Gray,
                C::Blue,
                C::Red,
                C::Green,
                C::Brown,
                C::Black,
                C::White,
            ],
        ),
        Category::Armchair => (
            [0.85, 0.85, 0.9],
            Mount::Wall,
            &[C::Red, C::Blue, C::Green, C::Yellow, C::Gray, C::Orange],
        ),
        Category::CoffeeTable => (
            [1.0, 0.6, 0.45],
            Mount::Center,
            &[C::Brown, C::Black, C::White],
        ),
        Category::Tv => ([1.2, 0.45, 1.2], Mount::Wall, &[C::Black, C::Gray]),
        Category::Shelf => (
            [0.9, 0.35, 1.9],
            Mount::Wall,
            &[C::Brown, C::White, C::Black],
        ),
        Category::Plant => ([0.45, 0.45, 1.1], Mount::Wall, &[C::Green]),
        Category::Lamp => (
            [0.35, 0.35, 1.6],
            Mount::Wall,
            &[C::White, C::Yellow, C::Orange, C::Black],
        ),
        Category::Rug => (
            [2.0, 1.4, 0.01],
            Mount::Center,
            &[C::Red, C::Blue, C::Orange, C::Purple, C::Gray, C::Green],
        ),
        Category::Painting => (
            [0.8, 0.04, 0.6],
            Mount::Hung,
            &[C::Blue, C::Red, C::Yellow, C::Green, C::Orange, C::Purple],
        ),
        Category::Piano => (
            [1.5, 0.6, 1.2],
            Mount::Wall,
            &[C::Black, C::Brown, C::White],
        ),
        Category::Table => (
            [1.6, 0.9, 0.75],
            Mount::Center,
            &[C::Brown, C::White, C::Black],
        ),
        Category::Chair => (
            [0.45, 0.45, 0.9],
            Mount::Wall,
            &[C::Brown, C::Black, C::White, C::Red, C::Blue],
        ),
        Category::Desk => (
            [1.2, 0.6, 0.75],
            Mount::Wall,
            &[C::Brown, C::White, C::Black, C::Gray],
        ),
        Category::Fridge => (
            [0.75, 0.7, 1.8],
            Mount::Wall,
            &[C::White, C::Gray, C::Black, C::Red],
        ),
        Category::Oven => ([0.6, 0.6, 0.9], Mount::Wall, &[C::Black, C::White, C::Gray]),
        Category::Cabinet => (
            [1.2, 0.6, 0.9],
            Mount::Wall,
            &[C::White, C::Brown, C::Gray, C::Blue, C::Green],
        ),
        Category::Sink => ([0.6, 0.5, 0.9], Mount::Wall, &[C::White, C::Gray]),
        Category::Toilet => ([0.4, 0.7, 0.8], Mount::Wall, &[C::White]),
        Category::Bathtub => (
            [1.7, 0.75, 0.55],
            Mount::Wall,
            &[C::White, C::Pink, C::Blue],
        ),
        Category::WashingMachine => ([0.6, 0.6, 0.85], Mount::Wall, &[C::White, C::Gray]),
        Category::Mirror => ([0.6, 0.03, 0.9], Mount::Hung, &[C::Gray, C::White]),
    };
    Spec {
        cat,
        size,
        mount,
        colors,
    }
}

/// What each room type holds: (category, chance, max count).
fn furnishing(t: RoomType) -> &'static [(Category, f64, usize)] {
    use Category::*;
    match t {
        RoomType::Bedroom => &[
            (Bed, 1.0, 1),
            (Nightstand, 0.8, 2),
            (Wardrobe, 0.8, 1),
            (Dresser, 0.5, 1),
            (Lamp, 0.5, 1),
            (Rug, 0.4, 1),
            (Painting, 0.6, 1),
            (Plant, 0.3, 1),
            (Chair, 0.3, 1),
        ],
        RoomType::Bathroom => &[
            (Toilet, 1.0, 1),
            (Sink, 1.0, 1),
            (Bathtub, 0.7, 1),
            (Mirror, 0.8, 1),
            (Cabinet, 0.3, 1),
            (Plant, 0.2, 1),
        ],
        RoomType::Kitchen => &[
            (Fridge, 1.0, 1),
            (Oven, 1.0, 1),
            (Sink, 0.9, 1),
            (Cabinet, 0.9, 2),
            (Table, 0.4, 1),
            (Chair, 0.5, 2),
            (Plant, 0.3, 1),
        ],
        RoomType::LivingRoom => &[
            (Sofa, 1.0, 1),
            (CoffeeTable, 0.8, 1),
            (Tv, 0.8, 1),
            (Armchair, 0.7, 2),
            (Rug, 0.6, 1),
            (Lamp, 0.6, 1),
            (Plant, 0.6, 2),
            (Shelf, 0.5, 1),
            (Painting, 0.7, 2),
            (Piano, 0.25, 1),
        ],
        RoomType::DiningRoom => &[
            (Table, 1.0, 1),
            (Chair, 1.0, 4),
            (Cabinet, 0.5, 1),
            (Painting, 0.7, 1),
            (Plant, 0.5, 1),
            (Lamp, 0.3, 1),
            (Piano, 0.2, 1),
        ],
        RoomType::Office => &[
            (Desk, 1.0, 1),
            (Chair, 1.0, 1),
            (Shelf, 0.9, 2),
            (Lamp, 0.6, 1),
            (Plant, 0.5, 1),
            (Painting, 0.5, 1),
            (Armchair, 0.3, 1),
        ],
        RoomType::Hallway => &[
            (Painting, 0.7, 2),
            (Plant, 0.6, 2),
            (Cabinet, 0.3, 1),
            (Lamp, 0.3, 1),
            (Mirror, 0.3, 1),
        ],
        RoomType::Laundry => &[
            (WashingMachine, 1.0, 2),
            (Sink, 0.6, 1),
            (Cabinet, 0.7, 1),
            (Shelf, 0.4, 1),
        ],
    }
}

fn furnish(scene: &mut Scene, cfg: &HouseConfig, rng: &mut ChaCha8Rng) {
    let t = cfg.wall_thickness_m / 2.0;
    let mut objects: Vec<Object> = Vec::new();
    for room in scene.rooms.clone() {
        let inner = room.rect.shrink(t);
        // Keep the floor in front of every doorway of this room free.
        let door_zones: Vec<Rect> = scene
            .doorways
            .iter()
            .filter(|d| d.rooms.contains(&room.id))
            .map(|d| {
                let half = d.width_m / 2.0 + 0.2;
                if d.axis == 'x' {
                    Rect::new(
                        [d.center[0] - half, d.center[1] - 1.0],
                        [d.center[0] + half, d.center[1] + 1.0],
                    )
                } else {
                    Rect::new(
                        [d.center[0] - 1.0, d.center[1] - half],
                        [d.center[0] + 1.0, d.center[1] + half],
                    )
                }
            })
            .collect();
        let mut placed: Vec<Rect> = Vec::new(); // footprints of floor objects in this room
        let mut hung: Vec<(usize, f64, f64)> = Vec::new(); // (side, lo, hi) of hung objects
        for &(cat, chance, max_count) in furnishing(room.room_type) {
            for _ in 0..max_count {
                if !rng.gen_bool(chance) {
                    continue;
                }
                let sp = spec(cat);
                let color = *sp.colors.choose(rng).unwrap_or(&NamedColor::Gray);
                for _try in 0..25 {
                    let candidate = match sp.mount {
                        Mount::Hung => place_hung(&sp, &inner, scene, rng, &hung),
                        Mount::Wall => place_wall(&sp, &inner, rng),
                        Mount::Center => place_center(&sp, &inner, rng),
                    };
                    let Some((fp, side)) = candidate else {
                        continue;
                    };
                    let blocks = sp.cat != Category::Rug && sp.mount != Mount::Hung;
                    if blocks {
                        if door_zones.iter().any(|z| z.overlaps(&fp))
                            || placed.iter().any(|p| p.expand(0.05).overlaps(&fp))
                        {
                            continue;
                        }
                        let mut trial = placed.clone();
                        trial.push(fp);
                        if !room_passable(&inner, &trial, &door_zones, cfg.passage_radius_m) {
                            continue;
                        }
                    } else if sp.cat == Category::Rug && placed.iter().any(|p| p.overlaps(&fp)) {
                        continue;
                    }
                    let parts = build_parts(&sp, color, fp, side);
                    if blocks {
                        placed.push(fp);
                    }
                    if sp.mount == Mount::Hung {
                        let (lo, hi) = if side % 2 == 0 {
                            (fp.min[0], fp.max[0])
                        } else {
                            (fp.min[1], fp.max[1])
                        };
                        hung.push((side, lo, hi));
                    }
                    objects.push(Object {
                        id: objects.len(),
                        category: cat,
                        color,
                        room: room.id,
                        parts,
                    });
                    break;
                }
            }
        }
    }
    scene.objects = objects;
}

/// Sides: 0 = min-z wall (object faces +z), 1 = max-x wall, 2 = max-z wall, 3 = min-x wall.
fn wall_footprint(inner: &Rect, side: usize, along: f64, size: [f64; 3]) -> Rect {
    let (w, d) = (size[0], size[1]);
    match side {
        0 => Rect::new(
            [along - w / 2.0, inner.min[1]],
            [along + w / 2.0, inner.min[1] + d],
        ),
        1 => Rect::new(
            [inner.max[0] - d, along - w / 2.0],
            [inner.max[0], along + w / 2.0],
        ),
        2 => Rect::new(
            [along - w / 2.0, inner.max[1] - d],
            [along + w / 2.0, inner.max[1]],
        ),
        _ => Rect::new(
            [inner.min[0], along - w / 2.0],
            [inner.min[0] + d, along + w / 2.0],
        ),
    }
}

fn place_wall(sp: &Spec, inner: &Rect, rng: &mut ChaCha8Rng) -> Option<(Rect, usize)> {
    let side = rng.gen_range(0..4);
    let (lo, hi) = if side % 2 == 0 {
        (inner.min[0], inner.max[0])
    } else {
        (inner.min[1], inner.max[1])
    };
    let half = sp.size[0] / 2.0;
    if hi - lo < sp.size[0] + 0.02
        || (if side % 2 == 0 {
            inner.depth()
        } else {
            inner.width()
        }) < sp.size[1] + 0.8
    {
        return None;
    }
    let along = rng.gen_range((lo + half)..(hi - half));
    Some((wall_footprint(inner, side, along, sp.size), side))
}

fn place_center(sp: &Spec, inner: &Rect, rng: &mut ChaCha8Rng) -> Option<(Rect, usize)> {
    let rotate = rng.gen_bool(0.5);
    let (w, d) = if rotate {
        (sp.size[1], sp.size[0])
    } else {
        (sp.size[0], sp.size[1])
    };
    let margin = 0.9;
    if inner.width() <= w + 2.0 * margin + 1e-6 || inner.depth() <= d + 2.0 * margin + 1e-6 {
        return None;
    }
    let cx = rng.gen_range((inner.min[0] + margin + w / 2.0)..(inner.max[0] - margin - w / 2.0));
    let cz = rng.gen_range((inner.min[1] + margin + d / 2.0)..(inner.max[1] - margin - d / 2.0));
    Some((
        Rect::new([cx - w / 2.0, cz - d / 2.0], [cx + w / 2.0, cz + d / 2.0]),
        if rotate { 1 } else { 0 },
    ))
}

fn place_hung(
    sp: &Spec,
    inner: &Rect,
    scene: &Scene,
    rng: &mut ChaCha8Rng,
    hung: &[(usize, f64, f64)],
) -> Option<(Rect, usize)> {
    let (fp, side) = place_wall(
        &Spec {
            size: [sp.size[0], sp.size[1], sp.size[2]],
            ..*sp
        },
        &inner.expand(0.0),
        rng,
    )
    .or_else(|| {
        // Narrow rooms (hallways) fail the depth test of place_wall; hung things need none.
        let side = rng.gen_range(0..4);
        let (lo, hi) = if side % 2 == 0 {
            (inner.min[0], inner.max[0])
        } else {
            (inner.min[1], inner.max[1])
        };
        if hi - lo < sp.size[0] + 0.2 {
            return None;
        }
        let along = rng.gen_range((lo + sp.size[0] / 2.0)..(hi - sp.size[0] / 2.0));
        Some((wall_footprint(inner, side, along, sp.size), side))
    })?;
    // Only on solid wall: not across a doorway.
    let gap = scene.doorways.iter().any(|d| {
        let half = d.width_m / 2.0 + 0.1;
        let zone = Rect::new(
            [d.center[0] - half, d.center[1] - half],
            [d.center[0] + half, d.center[1] + half],
        )
        .expand(0.2);
        zone.overlaps(&fp)
    });
    let (lo, hi) = if side % 2 == 0 {
        (fp.min[0], fp.max[0])
    } else {
        (fp.min[1], fp.max[1])
    };
    let crowded = hung
        .iter()
        .any(|&(s, a, b)| s == side && a < hi + 0.3 && lo < b + 0.3);
    if gap || crowded {
        None
    } else {
        Some((fp, side))
    }
}

fn darker(rgb: [u8; 3], f: f64) -> [u8; 3] {
    [
        (rgb[0] as f64 * f) as u8,
        (rgb[1] as f64 * f) as u8,
        (rgb[2] as f64 * f) as u8,
    ]
}

/// The boxes an object is drawn with: a main body in its colour and, for some categories, a
/// second part (headboard, backrest, screen, frame) so shapes differ beyond their sizes.
fn build_parts(sp: &Spec, color: NamedColor, fp: Rect, side: usize) -> Vec<Part> {
    let rgb = color.rgb();
    let h = sp.size[2];
    let body = |y0: f64, y1: f64, r: Rect, rgb: [u8; 3]| Part {
        bounds: Box3::new([r.min[0], y0, r.min[1]], [r.max[0], y1, r.max[1]]),
        rgb,
    };
    // The strip of the footprint along the wall it stands against, `depth` deep.
    let back = |depth: f64| -> Rect {
        match side {
            0 => Rect::new(fp.min, [fp.max[0], fp.min[1] + depth]),
            1 => Rect::new([fp.max[0] - depth, fp.min[1]], fp.max),
            2 => Rect::new([fp.min[0], fp.max[1] - depth], fp.max),
            _ => Rect::new(fp.min, [fp.min[0] + depth, fp.max[1]]),
        }
    };
    match sp.cat {
        Category::Bed => vec![
            body(0.0, 0.5, fp, rgb),
            body(0.0, 1.05, back(0.08), darker(NamedColor::Brown.rgb(), 0.9)),
        ],
        Category::Sofa | Category::Armchair => vec![
            body(0.0, 0.45, fp, rgb),
            body(0.0, h, back(0.25), darker(rgb, 0.8)),
        ],
        Category::Chair => vec![
            body(0.0, 0.46, fp, rgb),
            body(0.0, h, back(0.06), darker(rgb, 0.85)),
        ],
        Category::Tv => vec![
            body(0.0, 0.5, fp, darker(NamedColor::Brown.rgb(), 0.8)),
            body(0.55, h, back(0.08), rgb),
        ],
        Category::Plant => vec![
            body(
                0.0,
                0.35,
                fp.shrink(0.08),
                darker(NamedColor::Brown.rgb(), 1.1),
            ),
            body(0.35, h, fp, rgb),
        ],
        Category::Lamp => vec![
            body(0.0, 1.3, fp.shrink(0.13), NamedColor::Gray.rgb()),
            body(1.3, h, fp, rgb),
        ],
        Category::Table | Category::Desk | Category::CoffeeTable => {
            let top = 0.05;
            let leg = 0.06;
            let mut parts = vec![body(h - top, h, fp, rgb)];
            for (x, z) in [
                (fp.min[0], fp.min[1]),
                (fp.max[0] - leg, fp.min[1]),
                (fp.min[0], fp.max[1] - leg),
                (fp.max[0] - leg, fp.max[1] - leg),
            ] {
                parts.push(body(
                    0.0,
                    h - top,
                    Rect::new([x, z], [x + leg, z + leg]),
                    darker(rgb, 0.7),
                ));
            }
            parts
        }
        Category::Painting | Category::Mirror => {
            let y0 = 1.25;
            vec![body(y0, y0 + h, fp, rgb)]
        }
        _ => vec![body(0.0, h, fp, rgb)],
    }
}

/// Whether a room with these floor obstacles stays passable: every doorway zone reachable and
/// no free pocket cut off, on a 0.1 m grid with obstacles inflated by `radius`.
fn room_passable(inner: &Rect, obstacles: &[Rect], door_zones: &[Rect], radius: f64) -> bool {
    let res = 0.1;
    let nx = (inner.width() / res).floor() as usize;
    let nz = (inner.depth() / res).floor() as usize;
    if nx == 0 || nz == 0 {
        return false;
    }
    let centre = |i: usize, j: usize| {
        [
            inner.min[0] + (i as f64 + 0.5) * res,
            inner.min[1] + (j as f64 + 0.5) * res,
        ]
    };
    let mut free = vec![false; nx * nz];
    for j in 0..nz {
        for i in 0..nx {
            let p = centre(i, j);
            let wall_clear = (p[0] - inner.min[0])
                .min(inner.max[0] - p[0])
                .min(p[1] - inner.min[1])
                .min(inner.max[1] - p[1])
                > radius;
            // Cells inside a doorway zone near the wall stay free: the doorway is the way in.
            let near_door = door_zones.iter().any(|z| z.contains(p));
            free[j * nx + i] =
                (wall_clear || near_door) && obstacles.iter().all(|o| o.distance(p) > radius);
        }
    }
    let total = free.iter().filter(|f| **f).count();
    let Some(start) = free.iter().position(|f| *f) else {
        return false;
    };
    let mut seen = vec![false; nx * nz];
    let mut stack = vec![start];
    seen[start] = true;
    let mut count = 0;
    while let Some(c) = stack.pop() {
        count += 1;
        let (i, j) = (c % nx, c / nx);
        let mut push = |ii: usize, jj: usize| {
            let n = jj * nx + ii;
            if free[n] && !seen[n] {
                seen[n] = true;
                stack.push(n);
            }
        };
        if i > 0 {
            push(i - 1, j);
        }
        if i + 1 < nx {
            push(i + 1, j);
        }
        if j > 0 {
            push(i, j - 1);
        }
        if j + 1 < nz {
            push(i, j + 1);
        }
    }
    if count != total {
        return false;
    }
    // Every doorway zone must touch the reachable region.
    door_zones
        .iter()
        .all(|z| (0..nx * nz).any(|c| seen[c] && z.contains(centre(c % nx, c / nx))))
}
