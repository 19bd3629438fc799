//! REVERIE-style object-goal episodes on built-in scenes (`clash gen --style reverie`).
//!
//! REVERIE (Qi et al., CVPR 2020) gives short, high-level instructions that name a remote
//! target object and its room — "Go to the bedroom and bring me the pillow on the bed" —
//! without the route. Here an instruction names the goal room and the target with an
//! attribute (its colour) or a relation (the object of another category nearest to it:
//! "the lamp next to the sofa"), and is written only when that description picks out exactly
//! one object of the scene ([`matches`]). The goal is the navigable point nearest the object
//! (REVERIE's goal viewpoints are the ones the object is visible from within 3 m; in a
//! continuous world the nearest standing point is the analogue).

use crate::scene::{Category, NamedColor, Object, RoomType, Scene};
use crate::world::World;
use glam::DVec2;
use rand::seq::SliceRandom;
use rand::Rng;

/// Within this distance (metres, footprint to footprint) another object is "next to" the
/// target.
pub const NEAR_M: f64 = 1.2;

/// How an instruction singles out its target.
#[derive(Debug, Clone, PartialEq)]
pub enum Qualifier {
    /// "the red lamp"
    Color(NamedColor),
    /// "the lamp next to the sofa": the nearest other object, within [`NEAR_M`].
    NextTo(Category),
}

/// What an instruction says of its target: the room type, the category and a qualifier.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetDescription {
    pub room: RoomType,
    pub category: Category,
    pub qualifier: Qualifier,
}

fn gap(a: &Object, b: &Object) -> f64 {
    let (fa, fb) = (a.footprint(), b.footprint());
    let dx = (fa.min[0] - fb.max[0]).max(fb.min[0] - fa.max[0]).max(0.0);
    let dz = (fa.min[1] - fb.max[1]).max(fb.min[1] - fa.max[1]).max(0.0);
    dx.hypot(dz)
}

/// The category of the object nearest to `target` (not a rug, not its own category), if
/// one is within [`NEAR_M`]. Ties go to the lower object index.
pub fn nearest_other(scene: &Scene, target: usize) -> Option<Category> {
    let t = &scene.objects[target];
    scene
        .objects
        .iter()
        .enumerate()
        .filter(|(i, o)| *i != target && o.category != t.category && o.category != Category::Rug)
        .map(|(_, o)| (gap(t, o), o.category))
        .filter(|(d, _)| *d <= NEAR_M)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c)
}

/// Whether object `i` fits description `d`: its room's type, its category, and the
/// qualifier (its colour; or an object of that category within [`NEAR_M`]).
pub fn matches(scene: &Scene, i: usize, d: &TargetDescription) -> bool {
    let o = &scene.objects[i];
    if o.category != d.category || scene.rooms.get(o.room).map(|r| r.room_type) != Some(d.room) {
        return false;
    }
    match &d.qualifier {
        Qualifier::Color(c) => o.color == *c,
        Qualifier::NextTo(c) => scene
            .objects
            .iter()
            .enumerate()
            .any(|(j, p)| j != i && p.category == *c && gap(o, p) <= NEAR_M),
    }
}

/// A description of object `target` that no other object of the scene fits, trying the
/// qualifiers in a random order; `None` when each fits another object too.
pub fn describe_uniquely(
    scene: &Scene,
    target: usize,
    rng: &mut impl Rng,
) -> Option<TargetDescription> {
    let o = &scene.objects[target];
    let room = scene.rooms.get(o.room)?.room_type;
    let mut options = vec![Qualifier::Color(o.color)];
    if let Some(c) = nearest_other(scene, target) {
        options.push(Qualifier::NextTo(c));
    }
    options.shuffle(rng);
    options.into_iter().find_map(|qualifier| {
        let d = TargetDescription {
            room,
            category: o.category,
            qualifier,
        };
        let fits = (0..scene.objects.len())
            .filter(|&i| matches(scene, i, &d))
            .count();
        (fits == 1).then_some(d)
    })
}

/// The navigable point of the object's room nearest to its footprint (a 5 cm lattice out to
/// 1.5 m, clearance above 5 cm as for R2R goals); ties go to the first in scan order.
pub fn nearest_standing_point(world: &World, target: usize) -> Option<DVec2> {
    let scene = &world.scene;
    let o = &scene.objects[target];
    let fp = o.footprint();
    let step = 0.05;
    let reach = 1.5;
    let nx = ((fp.max[0] - fp.min[0] + 2.0 * reach) / step).ceil() as usize;
    let nz = ((fp.max[1] - fp.min[1] + 2.0 * reach) / step).ceil() as usize;
    let mut best: Option<(f64, DVec2)> = None;
    for j in 0..=nz {
        for i in 0..=nx {
            let p = DVec2::new(
                fp.min[0] - reach + i as f64 * step,
                fp.min[1] - reach + j as f64 * step,
            );
            let d = fp.distance([p.x, p.y]);
            if d <= 0.0 || best.is_some_and(|(b, _)| d >= b) {
                continue;
            }
            if world.nav.clearance(p) > 0.05
                && scene.room_at([p.x, p.y]).map(|r| r.id) == Some(o.room)
            {
                best = Some((d, p));
            }
        }
    }
    best.map(|(_, p)| p)
}

/// The target's centre: its footprint's centre at half its height.
pub fn object_position(o: &Object) -> [f64; 3] {
    let c = o.center();
    let (lo, hi) = o
        .parts
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.min(p.bounds.min[1]), a.1.max(p.bounds.max[1]))
        });
    let y = if lo.is_finite() { (lo + hi) / 2.0 } else { 0.0 };
    [c[0], y, c[1]]
}

const VERBS: &[&str] = &[
    "bring me",
    "clean",
    "touch",
    "check",
    "wipe down",
    "look at",
    "take a picture of",
    "dust",
    "inspect",
    "find",
];
const GO: &[&str] = &[
    "Go to the {r} and {v} the {o}",
    "Walk to the {r} and {v} the {o}",
    "Head into the {r} and {v} the {o}",
    "In the {r}, {v} the {o}",
    "Please go to the {r} and {v} the {o} there",
    "Go into the {r} and {v} the {o}",
    "Find the {r}; {v} the {o}",
    "Enter the {r} and {v} the {o}",
    "Make your way to the {r} and {v} the {o}",
    "Can you go to the {r} and {v} the {o}",
    "There is a {o} in the {r}; please go there and {v} it for me",
    "I left something in the {r}: go over there and {v} the {o} for me",
    "Go to the {r} in this house and {v} the {o} you find there",
    "Someone needs help in the {r}, so walk over there and {v} the {o}",
];
const NEXT_TO: &[&str] = &[
    "next to the {c}",
    "beside the {c}",
    "by the {c}",
    "near the {c}",
];

/// "the red lamp", "the lamp next to the sofa".
pub fn object_phrase(d: &TargetDescription, rng: &mut impl Rng) -> String {
    match &d.qualifier {
        Qualifier::Color(c) => format!("{c} {}", d.category),
        Qualifier::NextTo(c) => {
            let rel = NEXT_TO.choose(rng).copied().unwrap_or("next to the {c}");
            format!("{} {}", d.category, rel.replace("{c}", c.words()))
        }
    }
}

/// `n` instructions for one target, each with its own phrasing.
pub fn instructions(d: &TargetDescription, n: usize, rng: &mut impl Rng) -> Vec<String> {
    let mut go: Vec<&str> = GO.to_vec();
    go.shuffle(rng);
    (0..n)
        .map(|k| {
            let v = VERBS.choose(rng).copied().unwrap_or("find");
            let t = go[k % go.len()];
            let mut s = t
                .replace("{r}", d.room.words())
                .replace("{v}", v)
                .replace("{o}", &object_phrase(d, rng));
            s.push('.');
            s
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::house::{generate_house, HouseConfig};
    use rand::SeedableRng;

    /// Over many houses: every description [`describe_uniquely`] gives fits its object and no
    /// other — checked by a second, independent count over the scene's objects.
    #[test]
    fn descriptions_pick_out_one_object() {
        let mut described = 0;
        let mut refused = 0;
        for seed in 0..40u64 {
            let scene = generate_house("t", seed, &HouseConfig::default());
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            for i in 0..scene.objects.len() {
                match describe_uniquely(&scene, i, &mut rng) {
                    Some(d) => {
                        described += 1;
                        let o = &scene.objects[i];
                        let others: Vec<usize> = scene
                            .objects
                            .iter()
                            .enumerate()
                            .filter(|(j, p)| {
                                p.category == o.category
                                    && scene.rooms[p.room].room_type == d.room
                                    && match &d.qualifier {
                                        Qualifier::Color(c) => p.color == *c,
                                        Qualifier::NextTo(c) => {
                                            scene.objects.iter().enumerate().any(|(k, q)| {
                                                k != *j && q.category == *c && gap(p, q) <= NEAR_M
                                            })
                                        }
                                    }
                            })
                            .map(|(j, _)| j)
                            .collect();
                        assert_eq!(others, vec![i], "seed {seed}: {d:?}");
                    }
                    None => refused += 1,
                }
            }
        }
        assert!(described > 200, "{described} described, {refused} refused");
    }

    #[test]
    fn instructions_name_the_room_and_the_target() {
        let d = TargetDescription {
            room: RoomType::Bedroom,
            category: Category::Lamp,
            qualifier: Qualifier::NextTo(Category::Bed),
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let v = instructions(&d, 3, &mut rng);
        assert_eq!(v.len(), 3);
        for s in &v {
            assert!(
                s.contains("bedroom") && s.contains("lamp") && s.contains("bed"),
                "{s}"
            );
        }
        assert!(v[0] != v[1] && v[1] != v[2], "{v:?}");
    }
}
