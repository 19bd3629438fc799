//! The furniture catalogue and its placement: each category's size, mount and colours, what
//! each room type holds, and placement that keeps every doorway of a room reachable.

use super::HouseConfig;
use crate::scene::*;
use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// How a category is placed.
#[derive(Clone, Copy, PartialEq)]
pub(super) enum Mount {
    /// Back against a wall.
    Wall,
    /// Free-standing in the middle part of the room.
    Center,
    /// Hung on a wall at height.
    Hung,
}

pub(super) struct Spec {
    cat: Category,
    /// Size along the wall, depth into the room, height.
    size: [f64; 3],
    mount: Mount,
    colors: &'static [NamedColor],
}

use NamedColor as C;

/// One row per category: its size, how it stands and its colours.
#[rustfmt::skip]
pub(super) fn spec(cat: Category) -> Spec {
    let (size, mount, colors): ([f64; 3], Mount, &'static [NamedColor]) = match cat {
        Category::Bed            => ([1.5, 2.0, 0.55],   Mount::Wall,   &[C::White, C::Blue, C::Red, C::Gray, C::Pink, C::Green]),
        Category::Nightstand     => ([0.45, 0.4, 0.55],  Mount::Wall,   &[C::Brown, C::White, C::Black]),
        Category::Wardrobe       => ([1.2, 0.6, 2.0],    Mount::Wall,   &[C::Brown, C::White, C::Black, C::Gray]),
        Category::Dresser        => ([1.0, 0.5, 0.9],    Mount::Wall,   &[C::Brown, C::White, C::Yellow]),
        Category::Sofa           => ([2.0, 0.9, 0.85],   Mount::Wall,   &[C::Gray, C::Blue, C::Red, C::Green, C::Brown, C::Black, C::White]),
        Category::Armchair       => ([0.85, 0.85, 0.9],  Mount::Wall,   &[C::Red, C::Blue, C::Green, C::Yellow, C::Gray, C::Orange]),
        Category::CoffeeTable    => ([1.0, 0.6, 0.45],   Mount::Center, &[C::Brown, C::Black, C::White]),
        Category::Tv             => ([1.2, 0.45, 1.2],   Mount::Wall,   &[C::Black, C::Gray]),
        Category::Shelf          => ([0.9, 0.35, 1.9],   Mount::Wall,   &[C::Brown, C::White, C::Black]),
        Category::Plant          => ([0.45, 0.45, 1.1],  Mount::Wall,   &[C::Green]),
        Category::Lamp           => ([0.35, 0.35, 1.6],  Mount::Wall,   &[C::White, C::Yellow, C::Orange, C::Black]),
        Category::Rug            => ([2.0, 1.4, 0.01],   Mount::Center, &[C::Red, C::Blue, C::Orange, C::Purple, C::Gray, C::Green]),
        Category::Painting       => ([0.8, 0.04, 0.6],   Mount::Hung,   &[C::Blue, C::Red, C::Yellow, C::Green, C::Orange, C::Purple]),
        Category::Piano          => ([1.5, 0.6, 1.2],    Mount::Wall,   &[C::Black, C::Brown, C::White]),
        Category::Table          => ([1.6, 0.9, 0.75],   Mount::Center, &[C::Brown, C::White, C::Black]),
        Category::Chair          => ([0.45, 0.45, 0.9],  Mount::Wall,   &[C::Brown, C::Black, C::White, C::Red, C::Blue]),
        Category::Desk           => ([1.2, 0.6, 0.75],   Mount::Wall,   &[C::Brown, C::White, C::Black, C::Gray]),
        Category::Fridge         => ([0.75, 0.7, 1.8],   Mount::Wall,   &[C::White, C::Gray, C::Black, C::Red]),
        Category::Oven           => ([0.6, 0.6, 0.9],    Mount::Wall,   &[C::Black, C::White, C::Gray]),
        Category::Cabinet        => ([1.2, 0.6, 0.9],    Mount::Wall,   &[C::White, C::Brown, C::Gray, C::Blue, C::Green]),
        Category::Sink           => ([0.6, 0.5, 0.9],    Mount::Wall,   &[C::White, C::Gray]),
        Category::Toilet         => ([0.4, 0.7, 0.8],    Mount::Wall,   &[C::White]),
        Category::Bathtub        => ([1.7, 0.75, 0.55],  Mount::Wall,   &[C::White, C::Pink, C::Blue]),
        Category::WashingMachine => ([0.6, 0.6, 0.85],   Mount::Wall,   &[C::White, C::Gray]),
        Category::Mirror         => ([0.6, 0.03, 0.9],   Mount::Hung,   &[C::Gray, C::White]),
    };
    Spec {
        cat,
        size,
        mount,
        colors,
    }
}

/// What each room type holds: (category, chance, max count).
pub(super) fn furnishing(t: RoomType) -> &'static [(Category, f64, usize)] {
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

pub(super) fn furnish(scene: &mut Scene, cfg: &HouseConfig, rng: &mut ChaCha8Rng) {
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
pub(super) fn wall_footprint(inner: &Rect, side: usize, along: f64, size: [f64; 3]) -> Rect {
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

pub(super) fn place_wall(sp: &Spec, inner: &Rect, rng: &mut ChaCha8Rng) -> Option<(Rect, usize)> {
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

pub(super) fn place_center(sp: &Spec, inner: &Rect, rng: &mut ChaCha8Rng) -> Option<(Rect, usize)> {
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

pub(super) fn place_hung(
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

pub(super) fn darker(rgb: [u8; 3], f: f64) -> [u8; 3] {
    [
        (rgb[0] as f64 * f) as u8,
        (rgb[1] as f64 * f) as u8,
        (rgb[2] as f64 * f) as u8,
    ]
}

/// The boxes an object is drawn with: a main body in its colour and, for some categories, a
/// second part (headboard, backrest, screen, frame) so shapes differ beyond their sizes.
pub(super) fn build_parts(sp: &Spec, color: NamedColor, fp: Rect, side: usize) -> Vec<Part> {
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
pub(super) fn room_passable(
    inner: &Rect,
    obstacles: &[Rect],
    door_zones: &[Rect],
    radius: f64,
) -> bool {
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
