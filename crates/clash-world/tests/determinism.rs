//! Golden hashes: the same seed must give the same house and the same walk, on every machine
//! and every run. A change here means generation or motion changed: bump the built-in
//! dataset version (`BUILTIN_VERSION` in the CLI) together with the hashes.

use clash_core::{Action, ActionConfig, Environment, GeodesicFollower, Pose, SensorConfig, Vec3};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::{SceneLibrary, WorldEnv};
use std::sync::Arc;

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ *b as u64).wrapping_mul(0x0100_0000_01b3)
    })
}

const HOUSE_HASH: u64 = 0xdf53f9186a31e522;
const WALK_HASH: u64 = 0xceb74f8c122f8f0d;

#[test]
fn house_and_walk_match_their_golden_hashes() {
    let scene = generate_house("golden", 2024, &HouseConfig::default());
    let json = serde_json::to_string(&scene).expect("json");
    let house = fnv1a(json.as_bytes());

    let a = scene.rooms[0].rect.center();
    let b = scene.rooms[scene.rooms.len() - 1].rect.center();
    let lib = Arc::new(SceneLibrary::from_scenes(vec![scene], Default::default()));
    let world = lib.get("golden").expect("scene");
    let snap = |c: [f64; 2]| {
        let (i, j) =
            clash_world::geodesic::nearest_free_cell(&world.nav, glam::DVec2::new(c[0], c[1]), 5.0)
                .expect("free");
        world.nav.grid.centre(i, j)
    };
    let (s, g) = (snap(a), snap(b));
    let mut env = WorldEnv::new(
        lib.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    env.place("golden", Pose::new(Vec3::new(s.x, 0.0, s.y), 0.3))
        .expect("start");
    let follower = GeodesicFollower::default();
    let goal = Vec3::new(g.x, 0.0, g.y);
    let mut trace = String::new();
    for _ in 0..500 {
        let act = follower
            .next_action(&mut env, goal)
            .expect("step")
            .unwrap_or(Action::Stop);
        let out = env.step(act).expect("step");
        trace.push_str(&format!(
            "{:?} {:.9} {:.9} {:.9} {}\n",
            act, out.pose.position.x, out.pose.position.z, out.pose.heading_rad, out.collided
        ));
        if act == Action::Stop {
            break;
        }
    }
    let walk = fnv1a(trace.as_bytes());
    assert!(
        trace.ends_with("false\n") && trace.lines().last().is_some_and(|l| l.starts_with("Stop")),
        "the walk did not reach the goal"
    );
    assert_eq!(
        (house, walk),
        (HOUSE_HASH, WALK_HASH),
        "golden hashes changed: house {house:#x}, walk {walk:#x}"
    );
}

/// REVERIE-style generation (`clash gen --style reverie`) is deterministic per seed: a small
/// dataset's episodes hash to a golden value, and every episode names its target.
#[test]
fn reverie_style_episodes_match_their_golden_hash() {
    use clash_world::episodes::{generate_dataset, DatasetConfig, SplitSpec};
    let cfg = DatasetConfig {
        seed: 7,
        scene_sets: vec![("train".into(), 2)],
        splits: vec![SplitSpec {
            name: "train".into(),
            scene_set: "train".into(),
            paths_per_scene: 3,
            hide_goals: false,
        }],
        style: clash_core::TaskStyle::Reverie,
        ..Default::default()
    };
    let data = generate_dataset(&cfg, &|_, _| {});
    let split = &data.splits[0].1;
    assert!(
        split.episodes.len() >= 6,
        "{} episodes",
        split.episodes.len()
    );
    for e in &split.episodes {
        assert_eq!(e.style(), clash_core::TaskStyle::Reverie);
        let cat = e.object_category.as_deref().expect("category");
        assert!(e.instruction.instruction_text.contains(cat), "{e:?}");
    }
    // The goal is where one stands nearest the target: no navigable point of its room, on
    // a random sample around it, is nearer the object by more than the 5 cm lattice allows.
    let lib = SceneLibrary::from_scenes(data.scenes.clone(), Default::default());
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    for e in &split.episodes {
        let name = e
            .scene_id
            .trim_start_matches("clash/")
            .split('/')
            .next()
            .expect("name");
        let world = lib.get(name).expect("scene");
        let obj = world
            .scene
            .objects
            .iter()
            .find(|o| Some(o.id as u64) == e.obj_id)
            .expect("the target is an object of the scene");
        let fp = obj.footprint();
        let g = e.goals[0].position;
        let dg = fp.distance([g[0], g[2]]);
        assert!(dg > 0.0 && dg < 1.5, "goal {dg} m from the object");
        assert!(world.nav.is_navigable(glam::DVec2::new(g[0], g[2])));
        for _ in 0..3000 {
            let p = glam::DVec2::new(
                fp.min[0] - 1.5 + uniform() * (fp.max[0] - fp.min[0] + 3.0),
                fp.min[1] - 1.5 + uniform() * (fp.max[1] - fp.min[1] + 3.0),
            );
            let d = fp.distance([p.x, p.y]);
            if d > 0.0
                && d < dg - 0.08
                && world.nav.clearance(p) > 0.06
                && world.scene.room_at([p.x, p.y]).map(|r| r.id) == Some(obj.room)
            {
                panic!(
                    "episode {}: {p} is {d:.3} m from the object, the goal {dg:.3} m",
                    e.episode_id
                );
            }
        }
    }
    let json = serde_json::to_string(&split.episodes).expect("json");
    let h = fnv1a(json.as_bytes());
    assert_eq!(h, REVERIE_HASH, "golden hash changed: {h:#x}");
}

const REVERIE_HASH: u64 = 0x57d6cfe2a17c60b6;
