//! The built-in world as an [`Environment`].

use crate::geodesic::DistanceField;
use crate::world::{SceneLibrary, World};
use crate::WorldError;
use clash_core::geometry::forward_from_heading;
use clash_core::observation::{DepthImage, LidarScan, Panorama, RgbImage, View};
use clash_core::{
    Action, ActionConfig, CoreError, Environment, Episode, GeodesicOracle, Observation, Pose,
    SensorConfig, StepOutcome, Vec3,
};
use glam::DVec2;
use rayon::prelude::*;
use std::collections::VecDeque;
use std::sync::Arc;

/// How many distance fields an environment keeps (one per goal; episodes of one path share).
const FIELD_CACHE: usize = 8;

/// One agent in the built-in world. Cheap to create; scenes are shared through the library.
pub struct WorldEnv {
    library: Arc<SceneLibrary>,
    pub sensors: SensorConfig,
    pub actions: ActionConfig,
    world: Option<Arc<World>>,
    scene_name: String,
    pose: Pose,
    fields: VecDeque<(String, [i64; 2], Arc<DistanceField>)>,
}

impl WorldEnv {
    pub fn new(library: Arc<SceneLibrary>, sensors: SensorConfig, actions: ActionConfig) -> Self {
        Self {
            library,
            sensors,
            actions,
            world: None,
            scene_name: String::new(),
            pose: Pose::new(Vec3::ZERO, 0.0),
            fields: VecDeque::new(),
        }
    }

    /// The current scene's world.
    pub fn world(&self) -> Result<&Arc<World>, CoreError> {
        self.world.as_ref().ok_or(CoreError::NoEpisode)
    }

    /// Load a scene and place the agent, without an episode.
    pub fn place(&mut self, scene_id: &str, pose: Pose) -> Result<(), CoreError> {
        self.use_scene(scene_id)?;
        let world = self.world()?;
        if !world
            .nav
            .is_navigable(DVec2::new(pose.position.x, pose.position.z))
        {
            return Err(WorldError::NotNavigable {
                scene: scene_id.to_string(),
                position: pose.position.to_array(),
            }
            .into());
        }
        self.pose = pose;
        Ok(())
    }

    /// Make `scene_id` the current scene (for distance fields and paths) without moving the
    /// agent; the field cache is kept when the scene does not change.
    pub fn use_scene(&mut self, scene_id: &str) -> Result<(), CoreError> {
        let world = self.library.get(scene_id)?;
        if self.scene_name != world.scene.name {
            self.fields.clear();
        }
        self.scene_name = world.scene.name.clone();
        self.world = Some(world);
        Ok(())
    }

    /// The distance field towards `target` (cached).
    pub fn field(&mut self, target: Vec3) -> Result<Arc<DistanceField>, CoreError> {
        let world = self.world()?.clone();
        let key = [
            (target.x * 1000.0).round() as i64,
            (target.z * 1000.0).round() as i64,
        ];
        if let Some(pos) = self
            .fields
            .iter()
            .position(|(s, k, _)| *s == self.scene_name && *k == key)
        {
            let f = self.fields[pos].2.clone();
            return Ok(f);
        }
        let field = DistanceField::compute(&world.nav, DVec2::new(target.x, target.z)).ok_or_else(
            || WorldError::NoNavigableNear {
                scene: self.scene_name.clone(),
                target: [target.x, target.z],
            },
        )?;
        let field = Arc::new(field);
        if self.fields.len() >= FIELD_CACHE {
            self.fields.pop_front();
        }
        self.fields
            .push_back((self.scene_name.clone(), key, field.clone()));
        Ok(field)
    }

    fn eye(&self, world: &World) -> [f64; 3] {
        [
            self.pose.position.x,
            world.nav.floor_y + self.sensors.camera_height_m,
            self.pose.position.z,
        ]
    }

    /// Render only the panorama (no LiDAR).
    pub fn render_panorama(&self) -> Result<Panorama, CoreError> {
        let world = self.world()?;
        let eye = self.eye(world);
        let s = &self.sensors;
        let n = s.num_views.max(1);
        // Views render in parallel (rayon): a single agent gets all cores, and inside a
        // parallel evaluation the pool just interleaves them with other episodes.
        let views = (0..n)
            .into_par_iter()
            .map(|i| {
                // View i looks i·(360°/n) clockwise of the agent's heading.
                let heading = self.pose.heading_rad - std::f64::consts::TAU * i as f64 / n as f64;
                let (rgb, depth) = world.renderer.render_view(
                    eye,
                    heading,
                    s.hfov_deg,
                    if s.rgb { s.rgb_size_px } else { 0 },
                    if s.depth { s.depth_size_px } else { 0 },
                    (s.depth_min_m, s.depth_max_m),
                );
                View {
                    heading_rad: clash_core::wrap_angle_rad(heading),
                    rgb,
                    depth,
                }
            })
            .collect();
        Ok(Panorama { views })
    }

    /// One camera `yaw_rad` to the left of the agent's heading (habitat's sensor
    /// orientation: yaw turns the camera counter-clockwise seen from above), at the sensors'
    /// height and depth range; an image of size 0 is skipped.
    pub fn render_camera(
        &self,
        yaw_rad: f64,
        hfov_deg: f64,
        rgb_px: usize,
        depth_px: usize,
    ) -> Result<(Option<RgbImage>, Option<DepthImage>), CoreError> {
        let world = self.world()?;
        let s = &self.sensors;
        Ok(world.renderer.render_view(
            self.eye(world),
            self.pose.heading_rad + yaw_rad,
            hfov_deg,
            rgb_px,
            depth_px,
            (s.depth_min_m, s.depth_max_m),
        ))
    }

    /// A navigable point of the current scene drawn from `seed` (uniform over the house's
    /// bounds, rejecting points where the agent cannot stand); `None` after 10 000 misses.
    pub fn sample_navigable(&self, seed: u64) -> Result<Option<Vec3>, CoreError> {
        use rand::{Rng, SeedableRng};
        let world = self.world()?;
        let b = world.nav.bounds;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..10_000 {
            let p = DVec2::new(
                rng.gen_range(b.min[0]..b.max[0]),
                rng.gen_range(b.min[1]..b.max[1]),
            );
            if world.nav.is_navigable(p) {
                return Ok(Some(Vec3::new(p.x, world.nav.floor_y, p.y)));
            }
        }
        Ok(None)
    }

    /// Render only the LiDAR scan.
    pub fn render_lidar(&self) -> Result<LidarScan, CoreError> {
        let world = self.world()?;
        let l = self.sensors.lidar;
        let ranges = world.renderer.lidar(
            [self.pose.position.x, self.pose.position.z],
            l.height_m,
            self.pose.heading_rad,
            l.rays,
            l.range_min_m,
            l.range_max_m,
        );
        Ok(LidarScan {
            angle_increment_rad: std::f64::consts::TAU / l.rays.max(1) as f64,
            range_min_m: l.range_min_m,
            range_max_m: l.range_max_m,
            ranges_m: ranges,
        })
    }
}

impl Environment for WorldEnv {
    fn reset(&mut self, episode: &Episode) -> Result<(), CoreError> {
        let pose = episode.start_pose();
        self.place(&episode.scene_id, pose)
            .map_err(|e| CoreError::BadEpisode {
                episode_id: episode.episode_id,
                reason: e.to_string(),
            })
    }

    fn step(&mut self, action: Action) -> Result<StepOutcome, CoreError> {
        let world = self.world()?.clone();
        match action {
            Action::Stop => {}
            Action::TurnLeft => {
                self.pose = Pose::new(
                    self.pose.position,
                    self.pose.heading_rad + self.actions.turn_angle_rad(),
                )
            }
            Action::TurnRight => {
                self.pose = Pose::new(
                    self.pose.position,
                    self.pose.heading_rad - self.actions.turn_angle_rad(),
                )
            }
            Action::MoveForward => {
                let from = DVec2::new(self.pose.position.x, self.pose.position.z);
                let f = forward_from_heading(self.pose.heading_rad) * self.actions.forward_step_m;
                let to = from + DVec2::new(f.x, f.z);
                let end = world.nav.try_step(from, to);
                self.pose = Pose::new(
                    Vec3::new(end.x, self.pose.position.y, end.y),
                    self.pose.heading_rad,
                );
                return Ok(StepOutcome {
                    pose: self.pose,
                    collided: (end - to).length() > 1e-5,
                });
            }
        }
        Ok(StepOutcome {
            pose: self.pose,
            collided: false,
        })
    }

    fn pose(&self) -> Pose {
        self.pose
    }

    fn observe(&mut self) -> Result<Observation, CoreError> {
        let (pano, lidar) = (
            self.sensors.rgb || self.sensors.depth,
            self.sensors.lidar.enabled,
        );
        self.observe_parts(pano, lidar)
    }

    fn observe_parts(&mut self, panorama: bool, lidar: bool) -> Result<Observation, CoreError> {
        let panorama = if panorama {
            self.render_panorama()?
        } else {
            Panorama { views: Vec::new() }
        };
        let lidar = if lidar {
            Some(self.render_lidar()?)
        } else {
            None
        };
        Ok(Observation {
            pose: self.pose,
            panorama,
            lidar,
        })
    }

    /// Renders only the front view's depth, at `size_px` (no panorama, no RGB).
    fn equirect_rgb(
        &mut self,
        width: usize,
        height: usize,
    ) -> Result<clash_core::RgbImage, CoreError> {
        let world = self.world()?;
        let (rgb, _) =
            world
                .renderer
                .render_equirect(self.eye(world), self.pose.heading_rad, width, height);
        Ok(rgb)
    }
    fn front_depth(&mut self, size_px: usize) -> Result<DepthImage, CoreError> {
        let world = self.world()?;
        let s = &self.sensors;
        let (_, depth) = world.renderer.render_view(
            self.eye(world),
            self.pose.heading_rad,
            s.hfov_deg,
            0,
            size_px,
            (s.depth_min_m, s.depth_max_m),
        );
        depth.ok_or_else(|| CoreError::Sensor {
            sensor: "front depth".into(),
            reason: format!("no depth image at {size_px} px"),
        })
    }

    fn action_config(&self) -> ActionConfig {
        self.actions
    }

    fn oracle(&mut self) -> Option<&mut dyn GeodesicOracle> {
        Some(self)
    }
}

/// The built-in world knows its navigation mesh: it answers the privileged queries.
impl GeodesicOracle for WorldEnv {
    fn geodesic_distance(&mut self, from: Vec3, to: Vec3) -> Result<f64, CoreError> {
        let field = self.field(to)?;
        let world = self.world()?;
        Ok(field.distance(&world.nav, DVec2::new(from.x, from.z)))
    }

    fn shortest_path(&mut self, from: Vec3, to: Vec3) -> Result<Vec<Vec3>, CoreError> {
        let field = self.field(to)?;
        let world = self.world()?;
        let y = from.y;
        Ok(field
            .path(&world.nav, DVec2::new(from.x, from.z))
            .into_iter()
            .map(|p| Vec3::new(p.x, y, p.y))
            .collect())
    }

    fn is_navigable(&self, point: Vec3) -> bool {
        self.world
            .as_ref()
            .is_some_and(|w| w.nav.is_navigable(DVec2::new(point.x, point.z)))
    }
}
