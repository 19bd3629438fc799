//! R2R-style episodes on built-in scenes: paths between rooms, reference nodes, dense
//! follower paths and three instructions per path.

use crate::env::WorldEnv;
use crate::house::{generate_house, HouseConfig};
use crate::scene::{Category, Scene};
use crate::speaker::{speak, Event};
use crate::world::{scene_id, SceneLibrary, World};
use clash_core::geometry::{heading_from_direction, wrap_angle_rad};
use clash_core::{
    Action, ActionConfig, Environment, Episode, EpisodeInfo, GeodesicFollower, Goal,
    GroundTruthPath, Instruction, Pose, SensorConfig, TaskStyle, Vec3,
};
use glam::DVec2;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Arc;

/// One split to generate.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SplitSpec {
    pub name: String,
    /// Which scene set the split's paths are drawn in (`train`, `val_unseen`, `test`).
    pub scene_set: String,
    pub paths_per_scene: usize,
    /// The test split hides goals, reference paths and geodesic distances, as R2R-CE's.
    pub hide_goals: bool,
}

/// Everything `clash gen` needs. Defaults: R2R-CE's scene counts (61 train scenes shared by
/// train and val_seen, 11 val_unseen, 18 test).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default)]
pub struct DatasetConfig {
    pub seed: u64,
    pub house: HouseConfig,
    /// (scene set, number of scenes)
    pub scene_sets: Vec<(String, usize)>,
    pub splits: Vec<SplitSpec>,
    pub min_geodesic_m: f64,
    pub max_geodesic_m: f64,
    pub instructions_per_path: usize,
    pub min_reference_nodes: usize,
    pub max_reference_nodes: usize,
    /// Spacing of reference nodes along the path (R2R's nav-graph nodes are ~2 m apart).
    pub node_spacing_m: f64,
    pub goal_radius_m: f64,
    /// R2R routes (default) or REVERIE-style object goals (`clash gen --style reverie`).
    pub style: TaskStyle,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        let split = |name: &str, set: &str, n: usize, hide: bool| SplitSpec {
            name: name.into(),
            scene_set: set.into(),
            paths_per_scene: n,
            hide_goals: hide,
        };
        Self {
            seed: 0,
            house: HouseConfig::default(),
            scene_sets: vec![
                ("train".into(), 61),
                ("val_unseen".into(), 11),
                ("test".into(), 18),
            ],
            splits: vec![
                split("train", "train", 20, false),
                split("val_seen", "train", 2, false),
                split("val_unseen", "val_unseen", 24, false),
                split("test", "test", 20, true),
            ],
            min_geodesic_m: 5.0,
            max_geodesic_m: 20.0,
            instructions_per_path: 3,
            min_reference_nodes: 4,
            max_reference_nodes: 7,
            node_spacing_m: 2.2,
            goal_radius_m: 3.0,
            style: TaskStyle::R2r,
        }
    }
}

/// A generated split: episodes (instruction tokens left empty for the data layer to fill) and
/// ground-truth follower paths by episode id.
#[derive(Debug, Clone, Default)]
pub struct GeneratedSplit {
    pub episodes: Vec<Episode>,
    pub gt: BTreeMap<u64, GroundTruthPath>,
}

#[derive(Debug, Clone)]
pub struct GeneratedDataset {
    pub scenes: Vec<Scene>,
    pub splits: Vec<(String, GeneratedSplit)>,
}

/// Name of the pretraining corpus's scene set and split (`clash gen --augment`).
pub const AUGMENT: &str = "augment";

impl DatasetConfig {
    /// The pretraining corpus of `clash gen --augment` (ScaleVLN's role: many more houses than
    /// the train split, with teacher paths and speaker instructions): `scenes` houses of the
    /// scene set [`AUGMENT`], whose seeds are drawn from a stream of their own (the set's
    /// name enters every house seed, [`scene_seeds`]), so no house equals one of a
    /// train/val/test set of any dataset seed; one split, also named [`AUGMENT`]. Everything
    /// else (house and path settings) is the default dataset's.
    #[must_use]
    pub fn augment(seed: u64, scenes: usize, paths_per_scene: usize) -> Self {
        Self {
            seed,
            scene_sets: vec![(AUGMENT.into(), scenes)],
            splits: vec![SplitSpec {
                name: AUGMENT.into(),
                scene_set: AUGMENT.into(),
                paths_per_scene,
                hide_goals: false,
            }],
            ..Self::default()
        }
    }
}

/// The (scene name, house seed) of every scene [`generate_scenes`] makes for `cfg`, in its
/// order: a house is a function of its seed and `cfg.house`.
pub fn scene_seeds(cfg: &DatasetConfig) -> Vec<(String, u64)> {
    cfg.scene_sets
        .iter()
        .flat_map(|(set, n)| {
            (0..*n).map(move |i| {
                (
                    format!("{set}-{i:03}"),
                    mix(cfg.seed, set_index(set), i as u64),
                )
            })
        })
        .collect()
}

fn mix(seed: u64, a: u64, b: u64) -> u64 {
    let mut h = seed ^ 0x51_7C_C1_B7_27_22_0A_95;
    for v in [a, b] {
        h = (h ^ v).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        h ^= h >> 31;
    }
    h
}

fn set_index(name: &str) -> u64 {
    name.bytes().fold(1469598103934665603u64, |h, b| {
        (h ^ b as u64).wrapping_mul(1099511628211)
    })
}

/// The scenes of every scene set, generated in parallel-safe order (one seed per scene).
pub fn generate_scenes(cfg: &DatasetConfig) -> Vec<Scene> {
    use rayon::prelude::*;
    scene_seeds(cfg)
        .par_iter()
        .map(|(name, seed)| generate_house(name, *seed, &cfg.house))
        .collect()
}

/// A path before instructions are written.
#[derive(Debug, Clone)]
pub struct SampledPath {
    pub start: Pose,
    pub goal: Vec3,
    pub geodesic_m: f64,
    pub reference: Vec<Vec3>,
    pub gt: GroundTruthPath,
    pub events: Vec<Event>,
    /// REVERIE-style paths: the target object.
    pub target: Option<SampledTarget>,
}

/// The target object of a REVERIE-style path.
#[derive(Debug, Clone)]
pub struct SampledTarget {
    /// The object's id in its scene.
    pub object_id: u64,
    pub position: [f64; 3],
    pub description: crate::reverie::TargetDescription,
}

/// Sample `count` paths in one scene. Deterministic in `seed`.
pub fn sample_paths(
    world: &Arc<World>,
    library: &Arc<SceneLibrary>,
    cfg: &DatasetConfig,
    count: usize,
    seed: u64,
) -> Vec<SampledPath> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut env = WorldEnv::new(
        library.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    let mut out = Vec::new();
    let mut attempts = 0;
    while out.len() < count && attempts < count * 40 {
        attempts += 1;
        if let Some(p) = sample_one(world, &mut env, cfg, &mut rng) {
            out.push(p);
        }
    }
    out
}

fn random_point_in_room(
    world: &World,
    room: usize,
    min_clearance: f64,
    rng: &mut ChaCha8Rng,
) -> Option<DVec2> {
    let r = world.scene.rooms[room].rect.shrink(0.15);
    for _ in 0..60 {
        let p = DVec2::new(
            rng.gen_range(r.min[0]..r.max[0]),
            rng.gen_range(r.min[1]..r.max[1]),
        );
        if world.nav.clearance(p) > min_clearance {
            return Some(p);
        }
    }
    None
}

/// An R2R goal: a random navigable point of the landmark's room 0.3–1 m from it (40 tries).
fn goal_near(world: &World, landmark: usize, rng: &mut ChaCha8Rng) -> Option<DVec2> {
    let scene = &world.scene;
    let obj = &scene.objects[landmark];
    let fp = obj.footprint();
    for _ in 0..40 {
        let p = DVec2::new(
            rng.gen_range(fp.min[0] - 1.0..fp.max[0] + 1.0),
            rng.gen_range(fp.min[1] - 1.0..fp.max[1] + 1.0),
        );
        let d = fp.distance([p.x, p.y]);
        if (0.3..=1.0).contains(&d)
            && world.nav.clearance(p) > 0.05
            && scene.room_at([p.x, p.y]).map(|r| r.id) == Some(obj.room)
        {
            return Some(p);
        }
    }
    None
}

fn sample_one(
    world: &Arc<World>,
    env: &mut WorldEnv,
    cfg: &DatasetConfig,
    rng: &mut ChaCha8Rng,
) -> Option<SampledPath> {
    let scene = &world.scene;
    let nav = &world.nav;
    // Goal: near a landmark object in some room.
    let candidates: Vec<usize> = scene
        .objects
        .iter()
        .enumerate()
        .filter(|(_, o)| o.category != Category::Rug)
        .map(|(i, _)| i)
        .collect();
    let landmark = *candidates.choose(rng)?;
    let obj = &scene.objects[landmark];
    let goal_room = obj.room;
    let (goal, target) = match cfg.style {
        // A target the instruction can name unambiguously; the goal is where one stands
        // nearest to it.
        TaskStyle::Reverie => {
            let description = crate::reverie::describe_uniquely(scene, landmark, rng)?;
            let goal = crate::reverie::nearest_standing_point(world, landmark)?;
            let target = SampledTarget {
                object_id: obj.id as u64,
                position: crate::reverie::object_position(obj),
                description,
            };
            (goal, Some(target))
        }
        TaskStyle::R2r => (goal_near(world, landmark, rng)?, None),
    };
    let start_rooms: Vec<usize> = (0..scene.rooms.len()).filter(|&r| r != goal_room).collect();
    env.use_scene(&scene_id(&scene.name)).ok()?;
    // Through the environment's cache, so that the follower below reuses it.
    let field = env.field(Vec3::new(goal.x, 0.0, goal.y)).ok()?;
    // One field serves several start candidates: the field is the expensive part.
    let mut found = None;
    for _ in 0..12 {
        let start_room = *start_rooms.choose(rng)?;
        let Some(start) = random_point_in_room(world, start_room, 0.1, rng) else {
            continue;
        };
        let d0 = field.distance(nav, start);
        if d0.is_finite() && d0 >= cfg.min_geodesic_m && d0 <= cfg.max_geodesic_m {
            found = Some((start, d0));
            break;
        }
    }
    let (start, d0) = found?;
    let corners = field.path(nav, start);
    if corners.len() < 2 {
        return None;
    }
    let heading = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
    let start_pose = Pose::new(Vec3::new(start.x, 0.0, start.y), heading);
    let goal3 = Vec3::new(goal.x, 0.0, goal.y);
    // Dense follower path: the geodesic follower on the low-level actions.
    env.place(&scene_id(&scene.name), start_pose).ok()?;
    let follower = GeodesicFollower::default();
    let mut locations = vec![start_pose.position.to_array()];
    let mut actions = Vec::new();
    let mut forward = 0;
    for _ in 0..ActionConfig::default().max_steps {
        let a = follower.next_action(env, goal3).ok()??;
        actions.push(a.id());
        if a == Action::Stop {
            break;
        }
        env.step(a).ok()?;
        if a == Action::MoveForward {
            forward += 1;
            locations.push(env.pose().position.to_array());
        }
    }
    if actions.last() != Some(&Action::Stop.id()) {
        return None;
    }
    let reference = reference_nodes(&corners, cfg);
    let events = path_events(world, &corners, &locations, start_pose, landmark);
    Some(SampledPath {
        start: start_pose,
        goal: goal3,
        geodesic_m: d0,
        reference,
        gt: GroundTruthPath {
            locations,
            forward_steps: forward,
            actions,
        },
        events,
        target,
    })
}

fn polyline_length(p: &[DVec2]) -> f64 {
    p.windows(2).map(|w| (w[1] - w[0]).length()).sum()
}

fn point_at(p: &[DVec2], s: f64) -> DVec2 {
    let mut acc = 0.0;
    for w in p.windows(2) {
        let l = (w[1] - w[0]).length();
        if acc + l >= s && l > 0.0 {
            return w[0] + (w[1] - w[0]) * ((s - acc) / l);
        }
        acc += l;
    }
    *p.last().unwrap_or(&DVec2::ZERO)
}

/// Reference nodes at equal arc length along the geodesic, start and goal included.
fn reference_nodes(corners: &[DVec2], cfg: &DatasetConfig) -> Vec<Vec3> {
    let len = polyline_length(corners);
    let n = ((len / cfg.node_spacing_m).round() as usize + 1)
        .clamp(cfg.min_reference_nodes, cfg.max_reference_nodes);
    (0..n)
        .map(|i| {
            let p = point_at(corners, len * i as f64 / (n - 1) as f64);
            Vec3::new(p.x, 0.0, p.y)
        })
        .collect()
}

/// Read a path as speaker events, in walking order.
fn path_events(
    world: &World,
    corners: &[DVec2],
    locations: &[[f64; 3]],
    start: Pose,
    landmark: usize,
) -> Vec<Event> {
    let scene = &world.scene;
    let dense: Vec<DVec2> = locations.iter().map(|l| DVec2::new(l[0], l[2])).collect();
    let mut arc = vec![0.0];
    for w in dense.windows(2) {
        arc.push(arc.last().copied().unwrap_or(0.0) + (w[1] - w[0]).length());
    }
    // Events at their arc length (−1: before the first step), in the order they are found;
    // the stable sort below keeps that order among equal arcs.
    let mut timed: Vec<(f64, Event)> = Vec::new();
    if let Some(e) = initial_turn(corners, start) {
        timed.push((-1.0, e));
    }
    room_events(scene, &dense, &arc, &mut timed);
    corner_turns(corners, &mut timed);
    timed.extend(passed_objects(scene, &dense, &arc, landmark));
    timed.sort_by(|a, b| a.0.total_cmp(&b.0));
    // A long stretch without events reads as "walk straight".
    let mut events = Vec::new();
    let mut last = 0.0;
    for (s, e) in timed {
        if s - last > 3.5 {
            events.push(Event::Straight);
        }
        last = s.max(last);
        events.push(e);
    }
    let obj = &scene.objects[landmark];
    events.push(Event::Stop {
        landmark: obj.describe(),
        room: scene.rooms[obj.room].room_type,
    });
    events
}

fn xz_heading(from: DVec2, to: DVec2) -> f64 {
    heading_from_direction(Vec3::new(to.x - from.x, 0.0, to.y - from.y))
}

/// The turn the path starts with, from the start heading to its first leg.
fn initial_turn(corners: &[DVec2], start: Pose) -> Option<Event> {
    let [c0, c1, ..] = corners else {
        return None;
    };
    let d = wrap_angle_rad(xz_heading(*c0, *c1) - start.heading_rad);
    if d.abs() > 135f64.to_radians() {
        Some(Event::TurnAround)
    } else if d.abs() > 45f64.to_radians() {
        Some(Event::Turn {
            left: d > 0.0,
            sharp: false,
        })
    } else {
        None
    }
}

/// Rooms exited and entered along the dense path. A path that clips the corner of a room near
/// a doorway for a step or two has not entered it: a room counts once the path stays in it
/// for at least `MIN_STAY` locations (or ends there).
fn room_events(
    scene: &crate::scene::Scene,
    dense: &[DVec2],
    arc: &[f64],
    timed: &mut Vec<(f64, Event)>,
) {
    const MIN_STAY: usize = 4;
    let rooms: Vec<Option<usize>> = dense
        .iter()
        .map(|p| scene.room_at([p.x, p.y]).map(|r| r.id))
        .collect();
    let Some(&first) = rooms.first() else {
        return;
    };
    let mut current = first;
    let mut exited = false;
    let mut k = 0;
    while k < rooms.len() {
        let r = rooms[k];
        let run = rooms[k..].iter().take_while(|x| **x == r).count();
        let stays = run >= MIN_STAY || k + run == rooms.len();
        if r.is_some() && r != current && stays {
            if let (Some(prev), false) = (current, exited) {
                timed.push((arc[k] - 0.01, Event::Exit(scene.rooms[prev].room_type)));
                exited = true;
            }
            if let Some(id) = r {
                timed.push((arc[k], Event::Enter(scene.rooms[id].room_type)));
            }
            current = r;
        }
        k += run.max(1);
    }
}

/// Turns at corners of the geodesic (merging corners closer than 0.6 m).
fn corner_turns(corners: &[DVec2], timed: &mut Vec<(f64, Event)>) {
    let mut s = 0.0;
    let mut pending: Option<(f64, f64)> = None; // (arc, accumulated turn)
    for i in 1..corners.len().saturating_sub(1) {
        s += (corners[i] - corners[i - 1]).length();
        let a = xz_heading(corners[i - 1], corners[i]);
        let b = xz_heading(corners[i], corners[i + 1]);
        let d = wrap_angle_rad(b - a);
        pending = match pending {
            Some((ps, acc)) if s - ps < 0.6 => Some((ps, acc + d)),
            Some((ps, acc)) => {
                push_turn(timed, ps, acc);
                Some((s, d))
            }
            None => Some((s, d)),
        };
    }
    if let Some((ps, acc)) = pending {
        push_turn(timed, ps, acc);
    }
}

/// Objects passed closely (not the landmark, not in the start room, not flat on a wall or
/// the floor), the two biggest, at the arc where the path comes closest.
fn passed_objects(
    scene: &crate::scene::Scene,
    dense: &[DVec2],
    arc: &[f64],
    landmark: usize,
) -> Vec<(f64, Event)> {
    let total = *arc.last().unwrap_or(&0.0);
    let start_room = dense
        .first()
        .and_then(|p| scene.room_at([p.x, p.y]))
        .map(|r| r.id);
    let mut passes: Vec<(f64, f64, String)> = Vec::new();
    for (i, o) in scene.objects.iter().enumerate() {
        if i == landmark
            || Some(o.room) == start_room
            || matches!(
                o.category,
                Category::Rug | Category::Painting | Category::Mirror
            )
        {
            continue;
        }
        let fp = o.footprint();
        let (k, d) = dense
            .iter()
            .enumerate()
            .map(|(k, p)| (k, fp.distance([p.x, p.y])))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((0, f64::INFINITY));
        if d < 1.0 && arc[k] > 1.0 && arc[k] < total - 1.5 {
            passes.push((arc[k], fp.area(), o.describe()));
        }
    }
    passes.sort_by(|a, b| b.1.total_cmp(&a.1));
    passes
        .into_iter()
        .take(2)
        .map(|(s, _, name)| (s, Event::Pass(name)))
        .collect()
}

fn push_turn(timed: &mut Vec<(f64, Event)>, s: f64, d: f64) {
    if d.abs() > 35f64.to_radians() {
        timed.push((
            s,
            Event::Turn {
                left: d > 0.0,
                sharp: d.abs() > 110f64.to_radians(),
            },
        ));
    }
}

/// Write the instructions of a path: `n` of them, with decreasing detail.
pub fn instructions_for(path: &SampledPath, n: usize, rng: &mut impl Rng) -> Vec<String> {
    if let Some(t) = &path.target {
        return crate::reverie::instructions(&t.description, n, rng);
    }
    (0..n)
        .map(|i| {
            speak(
                &path.events,
                0.9 - 0.55 * i as f64 / n.max(2).saturating_sub(1) as f64,
                rng,
            )
        })
        .collect()
}

/// One finished (split, scene) job: split index, scene name, paths with their instructions.
type SceneJob = (usize, String, Vec<(SampledPath, Vec<String>)>);

/// Generate the whole dataset. `progress` is called once per finished (split, scene) job.
pub fn generate_dataset(
    cfg: &DatasetConfig,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> GeneratedDataset {
    use rayon::prelude::*;
    let scenes = generate_scenes(cfg);
    let library = Arc::new(SceneLibrary::from_scenes(
        scenes.clone(),
        crate::nav::NavConfig::default(),
    ));
    // Jobs: (split index, scene index within the split's scene set).
    let mut jobs = Vec::new();
    for (si, sp) in cfg.splits.iter().enumerate() {
        for (k, s) in scenes
            .iter()
            .filter(|s| s.name.starts_with(&format!("{}-", sp.scene_set)))
            .enumerate()
        {
            jobs.push((si, k, s.name.clone()));
        }
    }
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<SceneJob> = jobs
        .par_iter()
        .map(|(si, k, name)| {
            let sp = &cfg.splits[*si];
            let world = library.get(name).ok();
            let seed = mix(cfg.seed, set_index(&sp.name), *k as u64);
            let paths = match world {
                Some(w) => sample_paths(&w, &library, cfg, sp.paths_per_scene, seed),
                None => Vec::new(),
            };
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xA5A5);
            let with_text = paths
                .into_iter()
                .map(|p| {
                    let t = instructions_for(&p, cfg.instructions_per_path, &mut rng);
                    (p, t)
                })
                .collect();
            progress(
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
                total,
            );
            (*si, name.clone(), with_text)
        })
        .collect();
    let mut splits: Vec<(String, GeneratedSplit)> = cfg
        .splits
        .iter()
        .map(|s| (s.name.clone(), GeneratedSplit::default()))
        .collect();
    let mut trajectory_id = 0u64;
    for (si, name, paths) in results {
        let sp = &cfg.splits[si];
        let split = &mut splits[si].1;
        for (p, texts) in paths {
            trajectory_id += 1;
            for text in texts {
                let episode_id = split.episodes.len() as u64 + 1;
                let ep = Episode {
                    episode_id,
                    trajectory_id,
                    scene_id: scene_id(&name),
                    start_position: p.start.position.to_array(),
                    start_rotation: p.start.rotation_xyzw(),
                    info: (!sp.hide_goals).then_some(EpisodeInfo {
                        geodesic_distance: p.geodesic_m,
                    }),
                    goals: if sp.hide_goals {
                        Vec::new()
                    } else {
                        vec![Goal {
                            position: p.goal.to_array(),
                            radius: cfg.goal_radius_m,
                        }]
                    },
                    instruction: Instruction {
                        instruction_text: text,
                        instruction_tokens: Vec::new(),
                    },
                    reference_path: (!sp.hide_goals)
                        .then(|| p.reference.iter().map(|v| v.to_array()).collect()),
                    obj_id: p.target.as_ref().map(|t| t.object_id),
                    object_category: p
                        .target
                        .as_ref()
                        .map(|t| t.description.category.words().to_string()),
                    object_position: p.target.as_ref().map(|t| t.position),
                };
                split.gt.insert(episode_id, p.gt.clone());
                split.episodes.push(ep);
            }
        }
    }
    GeneratedDataset { scenes, splits }
}
