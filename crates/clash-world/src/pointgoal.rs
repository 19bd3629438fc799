//! Point-goal episodes on the built-in world: a start pose and a nearby reachable goal, the
//! kind of target a point-goal controller is given by the hierarchical agent (a waypoint
//! 0.5–3 m away). The learned controller trains on them (`clash train ddppo`) and every
//! controller is scored on them (`clash eval-pointnav`).
//!
//! Sampling follows habitat's PointNav generator in spirit (navigable start, navigable goal,
//! a finite geodesic, a cap on the geodesic/Euclidean ratio so that most goals are near-line
//! of sight and some lie around furniture or through a door frame), with the distances of
//! waypoints instead of PointNav's 1–30 m.

use crate::geodesic::DistanceField;
use crate::world::World;
use clash_core::{Pose, Vec3};
use glam::DVec2;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// How point goals are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PointGoalSampling {
    /// Straight-line distance from the start, metres (drawn uniformly in the range).
    pub min_distance_m: f64,
    pub max_distance_m: f64,
    /// Goals whose geodesic exceeds this multiple of the straight-line distance are redrawn
    /// (a waypoint the map offers is seen from the node; long detours are not waypoints).
    pub max_geodesic_ratio: f64,
    /// Starts tried around one goal before a new goal is drawn.
    pub tries_per_start: usize,
}

impl Default for PointGoalSampling {
    fn default() -> Self {
        Self {
            min_distance_m: 0.5,
            max_distance_m: 3.0,
            max_geodesic_ratio: 2.0,
            tries_per_start: 32,
        }
    }
}

/// One point-goal episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointGoal {
    pub scene_id: String,
    pub start: Pose,
    pub goal: Vec3,
    /// Geodesic start → goal, metres (SPL's shortest path length).
    pub geodesic_m: f64,
    pub euclidean_m: f64,
}

impl PointGoal {
    /// The geodesic is longer than the straight line by more than 5 %: the goal lies around
    /// an obstacle.
    pub fn is_detour(&self) -> bool {
        self.geodesic_m > 1.05 * self.euclidean_m
    }
}

/// A goal with its (bounded) distance field, from which several starts can be drawn: the
/// field is the costly part, so training draws a few episodes per goal.
pub struct GoalSite {
    pub goal: Vec3,
    pub field: Arc<DistanceField>,
}

impl GoalSite {
    /// A random navigable goal in `world` and its field out to the farthest geodesic a start
    /// may have (`max_geodesic_ratio · max_distance_m`).
    pub fn draw(world: &World, cfg: &PointGoalSampling, rng: &mut impl Rng) -> Option<Self> {
        for _ in 0..64 {
            let p = world.random_free_pose(rng, 0.0).position;
            let g = DVec2::new(p.x, p.z);
            let reach = cfg.max_geodesic_ratio * cfg.max_distance_m + 0.5;
            if let Some(field) = DistanceField::compute_within(&world.nav, g, reach) {
                return Some(Self {
                    goal: Vec3::new(g.x, p.y, g.y),
                    field: Arc::new(field),
                });
            }
        }
        None
    }

    /// Geodesic distance from `p` to the goal (infinite beyond the field's reach).
    pub fn distance(&self, world: &World, p: Vec3) -> f64 {
        self.field.distance(&world.nav, DVec2::new(p.x, p.z))
    }

    /// A start for this goal: navigable, 0.5–3 m away in a straight line, geodesic within the
    /// ratio, random heading. `None` when `tries_per_start` draws found none.
    pub fn start(
        &self,
        world: &World,
        scene_id: &str,
        cfg: &PointGoalSampling,
        rng: &mut impl Rng,
    ) -> Option<PointGoal> {
        let nav = &world.nav;
        let g = DVec2::new(self.goal.x, self.goal.z);
        for _ in 0..cfg.tries_per_start.max(1) {
            let r = rng.gen_range(cfg.min_distance_m..=cfg.max_distance_m);
            let a = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
            let s = g + DVec2::new(a.cos(), a.sin()) * r;
            if !nav.is_navigable(s) {
                continue;
            }
            let geo = self.field.distance(nav, s);
            if !geo.is_finite() || geo > cfg.max_geodesic_ratio * r {
                continue;
            }
            let heading = rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI);
            return Some(PointGoal {
                scene_id: scene_id.to_string(),
                start: Pose::new(Vec3::new(s.x, self.goal.y, s.y), heading),
                goal: self.goal,
                geodesic_m: geo,
                euclidean_m: r,
            });
        }
        None
    }
}

/// Draw a point goal in `world` (scene id `scene_id`). `None` when no goal of 64 tried has a
/// valid start (a scene without free space that large).
pub fn sample_point_goal(
    world: &World,
    scene_id: &str,
    cfg: &PointGoalSampling,
    rng: &mut impl Rng,
) -> Option<PointGoal> {
    for _ in 0..64 {
        let site = GoalSite::draw(world, cfg, rng)?;
        if let Some(p) = site.start(world, scene_id, cfg, rng) {
            return Some(p);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::house::{generate_house, HouseConfig};
    use rand::SeedableRng;

    #[test]
    fn goals_are_navigable_reachable_in_range_and_deterministic() {
        let scene = generate_house("t", 3, &HouseConfig::default());
        let world = World::new(scene, Default::default());
        let cfg = PointGoalSampling::default();
        let draw = |seed| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            (0..20)
                .map(|_| sample_point_goal(&world, "t", &cfg, &mut rng).expect("a goal"))
                .collect::<Vec<_>>()
        };
        let goals = draw(5);
        assert_eq!(goals, draw(5));
        for g in &goals {
            assert!(world.nav.is_navigable(DVec2::new(g.goal.x, g.goal.z)));
            assert!((0.5..=3.0).contains(&g.euclidean_m));
            let straight = (DVec2::new(g.goal.x, g.goal.z)
                - DVec2::new(g.start.position.x, g.start.position.z))
            .length();
            assert!((straight - g.euclidean_m).abs() < 1e-9);
            assert!(g.geodesic_m >= straight - 0.05 && g.geodesic_m <= 2.0 * straight);
        }
    }
}
