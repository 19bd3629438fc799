//! Geodesic distance fields against Euclidean distance and an independent visibility graph.

use clash_world::geodesic::{DistanceField, VisibilityGraph};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::nav::NavConfig;
use clash_world::World;
use glam::DVec2;
use rand::{Rng, SeedableRng};

fn random_free_point(world: &World, rng: &mut impl Rng) -> DVec2 {
    let g = &world.nav.grid;
    loop {
        let i = rng.gen_range(0..g.nx);
        let j = rng.gen_range(0..g.nz);
        if g.is_free(i, j) {
            let c = g.centre(i, j);
            let p = c + DVec2::new(rng.gen_range(-0.02..0.02), rng.gen_range(-0.02..0.02));
            if world.nav.is_navigable(p) {
                return p;
            }
        }
    }
}

#[test]
fn field_matches_visibility_graph_within_two_percent() {
    let mut worst: f64 = 0.0;
    let mut compared = 0;
    for seed in 0..4u64 {
        let world = World::new(
            generate_house("g", seed, &HouseConfig::default()),
            NavConfig::default(),
        );
        let vg = VisibilityGraph::build(&world.nav);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..6 {
            let target = random_free_point(&world, &mut rng);
            let field = DistanceField::compute(&world.nav, target).expect("field");
            for _ in 0..10 {
                let p = random_free_point(&world, &mut rng);
                let fd = field.distance(&world.nav, p);
                let vd = vg.distance(&world.nav, p, target);
                assert_eq!(
                    fd.is_finite(),
                    vd.is_finite(),
                    "reachability differs at {p} → {target}"
                );
                if !vd.is_finite() || vd < 1.0 {
                    continue;
                }
                let rel = (fd - vd).abs() / vd;
                worst = worst.max(rel);
                compared += 1;
                assert!(rel <= 0.02, "seed {seed}: field {fd:.3} vs visibility graph {vd:.3} ({:.2}%) from {p} to {target}", 100.0 * rel);
            }
        }
    }
    assert!(compared > 100, "only {compared} pairs compared");
    eprintln!(
        "worst relative difference {:.3}% over {compared} pairs",
        100.0 * worst
    );
}

#[test]
fn grid_values_are_euclidean_where_the_target_is_visible() {
    // The raw field (no straight-line shortcut at query time) must be within 1% of the
    // Euclidean distance wherever the segment to the target is free: 8-connected Dijkstra
    // would be up to 8% over.
    let world = World::new(
        generate_house("g", 11, &HouseConfig::default()),
        NavConfig::default(),
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let g = &world.nav.grid;
    let mut checked = 0;
    for _ in 0..5 {
        let target = random_free_point(&world, &mut rng);
        let field = DistanceField::compute(&world.nav, target).expect("field");
        for j in (0..g.nz).step_by(3) {
            for i in (0..g.nx).step_by(3) {
                let c = g.centre(i, j);
                let d = field.dist[g.index(i, j)] as f64;
                let e = (c - field.target).length();
                if g.is_free(i, j) && e > 1.0 && world.nav.segment_free(c, field.target) {
                    assert!(
                        d <= e * 1.01 + 1e-6 && d >= e * (1.0 - 1e-6),
                        "cell {i},{j}: field {d:.4} vs Euclidean {e:.4}"
                    );
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 1000, "only {checked} cells checked");
}

#[test]
fn paths_are_navigable_polylines_of_the_field_length() {
    let world = World::new(
        generate_house("g", 3, &HouseConfig::default()),
        NavConfig::default(),
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    for _ in 0..20 {
        let target = random_free_point(&world, &mut rng);
        let p = random_free_point(&world, &mut rng);
        let field = DistanceField::compute(&world.nav, target).expect("field");
        let d = field.distance(&world.nav, p);
        if !d.is_finite() {
            continue;
        }
        let path = field.path(&world.nav, p);
        assert!(path.len() >= 2);
        assert_eq!(path[0], p);
        assert!((*path.last().expect("end") - field.target).length() < 1e-9);
        let len: f64 = path.windows(2).map(|w| (w[1] - w[0]).length()).sum();
        assert!(
            (len - d).abs() / d.max(1.0) < 0.02,
            "path length {len:.3} vs distance {d:.3}"
        );
    }
}
