//! Properties of generated houses.

use clash_world::geodesic::{nearest_free_cell, DistanceField};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::nav::NavConfig;
use clash_world::scene::{Category, NamedColor, RoomType, Scene};
use clash_world::World;
use glam::DVec2;
use std::collections::BTreeSet;

#[test]
fn houses_have_rooms_of_several_types_objects_and_colours() {
    let mut types = BTreeSet::new();
    let mut cats = BTreeSet::new();
    let mut colours = BTreeSet::new();
    let mut passages = 0;
    for seed in 0..40 {
        let s = generate_house("h", seed, &HouseConfig::default());
        s.validate().expect("valid scene");
        assert!(
            (4..=9).contains(&s.rooms.len()),
            "seed {seed}: {} rooms",
            s.rooms.len()
        );
        types.extend(s.rooms.iter().map(|r| r.room_type));
        cats.extend(s.objects.iter().map(|o| o.category));
        colours.extend(s.objects.iter().map(|o| o.color));
        passages += s.doorways.iter().filter(|d| d.kind == "passage").count();
    }
    assert_eq!(
        types.len(),
        RoomType::ALL.len(),
        "room types seen: {types:?}"
    );
    assert!(cats.len() >= 20, "only {} categories: {cats:?}", cats.len());
    assert!(colours.len() >= 8, "only {} colours", colours.len());
    assert!(passages > 0, "no open passages generated");
    assert!(Category::ALL.len() >= 20 && NamedColor::ALL.len() >= 8);
}

#[test]
fn room_types_look_different() {
    // Two types look alike only if floor, second floor and wall colours are all close and the
    // patterns are the same: no pair of types may.
    let scenes = (0..20)
        .map(|seed| generate_house("h", seed, &HouseConfig::default()))
        .collect::<Vec<_>>();
    let mut by_type: std::collections::BTreeMap<RoomType, &clash_world::scene::Room> =
        Default::default();
    for scene in &scenes {
        for r in &scene.rooms {
            by_type.entry(r.room_type).or_insert(r);
        }
    }
    assert_eq!(by_type.len(), RoomType::ALL.len());
    let close = |a: [u8; 3], b: [u8; 3]| {
        (0..3)
            .map(|k| (a[k] as i32 - b[k] as i32).abs())
            .sum::<i32>()
            < 60
    };
    let rooms: Vec<_> = by_type.values().collect();
    for (i, a) in rooms.iter().enumerate() {
        for b in &rooms[i + 1..] {
            let alike = close(a.floor_rgb, b.floor_rgb)
                && close(a.floor_rgb2, b.floor_rgb2)
                && close(a.wall_rgb, b.wall_rgb)
                && a.floor_pattern == b.floor_pattern
                && a.wall_pattern == b.wall_pattern;
            assert!(!alike, "{} and {} look alike", a.room_type, b.room_type);
        }
    }
}

#[test]
fn every_room_is_reachable_from_every_other() {
    for seed in 0..15 {
        let world = World::new(
            generate_house("h", seed, &HouseConfig::default()),
            NavConfig::default(),
        );
        let rooms = &world.scene.rooms;
        let c0 = rooms[0].rect.center();
        let (i, j) = nearest_free_cell(&world.nav, DVec2::new(c0[0], c0[1]), 3.0)
            .expect("room 0 has free space");
        let field = DistanceField::compute(&world.nav, world.nav.grid.centre(i, j)).expect("field");
        for r in rooms {
            let c = r.rect.center();
            let (i, j) = nearest_free_cell(&world.nav, DVec2::new(c[0], c[1]), 3.0)
                .unwrap_or_else(|| panic!("seed {seed}: {} has no free space", r.room_type));
            let d = field.dist[world.nav.grid.index(i, j)];
            assert!(
                d.is_finite(),
                "seed {seed}: {} (room {}) unreachable",
                r.room_type,
                r.id
            );
        }
    }
}

#[test]
fn same_seed_same_house_and_json_round_trip() {
    let a = generate_house("h", 77, &HouseConfig::default());
    let b = generate_house("h", 77, &HouseConfig::default());
    assert_eq!(a, b);
    assert_ne!(a, generate_house("h", 78, &HouseConfig::default()));
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("h.json");
    clash_world::save_scene(&a, &p).expect("save");
    let back: Scene = clash_world::load_scene(&p).expect("load");
    assert_eq!(a, back);
}

#[test]
fn malformed_scene_files_are_rejected_with_the_reason() {
    let dir = tempfile::tempdir().expect("tmp");
    let p = dir.path().join("bad.json");
    let mut s = generate_house("h", 1, &HouseConfig::default());
    s.objects[0].room = 99;
    clash_world::save_scene(&s, &p).expect("save");
    let e = clash_world::load_scene(&p).expect_err("bad room");
    assert!(
        e.to_string().contains("objects[0].room") && e.to_string().contains("bad.json"),
        "{e}"
    );
    std::fs::write(&p, "{\"format_version\": 1, \"name\": 3}").expect("write");
    let e = clash_world::load_scene(&p).expect_err("bad json");
    assert!(e.to_string().contains("bad.json"), "{e}");
}
