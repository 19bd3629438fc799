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
