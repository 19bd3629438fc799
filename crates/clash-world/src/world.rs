//! A compiled scene (navigation + renderer) and the library that loads scenes by id.

use crate::error::WorldError;
use crate::nav::{NavConfig, NavMap};
use crate::render::Renderer;
use crate::scene::Scene;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// A scene ready to navigate and render.
#[derive(Debug)]
pub struct World {
    pub scene: Scene,
    pub nav: NavMap,
    pub renderer: Renderer,
}

impl World {
    pub fn new(scene: Scene, nav: NavConfig) -> Self {
        let navmap = NavMap::build(&scene, nav);
        let renderer = Renderer::new(&scene);
        Self {
            scene,
            nav: navmap,
            renderer,
        }
    }

    /// A uniformly random pose in the scene's footprint whose position has more than
    /// `min_clearance_m` of free space (rejection sampling), with a random heading.
    pub fn random_free_pose(
        &self,
        rng: &mut impl rand::Rng,
        min_clearance_m: f64,
    ) -> clash_core::Pose {
        let fp = self.scene.footprint;
        loop {
            let p = glam::DVec2::new(
                rng.gen_range(fp.min[0]..fp.max[0]),
                rng.gen_range(fp.min[1]..fp.max[1]),
            );
            if self.nav.clearance(p) > min_clearance_m {
                return clash_core::Pose::new(
                    clash_core::Vec3::new(p.x, 0.0, p.y),
                    rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI),
                );
            }
        }
    }
}

/// The scene id R2R-CE-style episodes carry for a built-in scene.
pub fn scene_id(name: &str) -> String {
    format!("clash/{name}/{name}.json")
}

/// The scene name in a built-in scene id.
pub fn scene_name(scene_id: &str) -> Option<&str> {
    let rest = scene_id.strip_prefix("clash/")?;
    let (name, file) = rest.split_once('/')?;
    (file == format!("{name}.json")).then_some(name)
}

/// Read and validate a scene file.
pub fn load_scene(path: &Path) -> Result<Scene, WorldError> {
    let text = std::fs::read_to_string(path).map_err(|source| WorldError::Io {
        path: path.into(),
        source,
    })?;
    let scene: Scene = serde_json::from_str(&text).map_err(|e| WorldError::BadScene {
        path: path.into(),
        reason: e.to_string(),
    })?;
    scene.validate().map_err(|e| WorldError::BadScene {
        path: path.into(),
        reason: e.0,
    })?;
    Ok(scene)
}

/// Write a scene file (pretty JSON).
pub fn save_scene(scene: &Scene, path: &Path) -> Result<(), WorldError> {
    let text = serde_json::to_string_pretty(scene).map_err(|e| WorldError::BadScene {
        path: path.into(),
        reason: e.to_string(),
    })?;
    std::fs::write(path, text).map_err(|source| WorldError::Io {
        path: path.into(),
        source,
    })
}

/// Scenes of a dataset directory (`DIR/scenes/<name>.json`), compiled on first use and shared
/// between threads.
#[derive(Debug)]
pub struct SceneLibrary {
    dir: PathBuf,
    nav: NavConfig,
    cache: Mutex<HashMap<String, Arc<World>>>,
}

impl SceneLibrary {
    pub fn new(scenes_dir: impl Into<PathBuf>, nav: NavConfig) -> Self {
        Self {
            dir: scenes_dir.into(),
            nav,
            cache: Mutex::new(HashMap::new()),
        }
    }

    /// A library holding given scenes only (tests, single-scene tools).
    pub fn from_scenes(scenes: Vec<Scene>, nav: NavConfig) -> Self {
        let lib = Self::new(PathBuf::from("<memory>"), nav);
        if let Ok(mut c) = lib.cache.lock() {
            for s in scenes {
                c.insert(s.name.clone(), Arc::new(World::new(s, nav)));
            }
        }
        lib
    }

    pub fn nav_config(&self) -> NavConfig {
        self.nav
    }

    /// The world of a scene id (`clash/<name>/<name>.json`) or a bare scene name.
    pub fn get(&self, scene_id: &str) -> Result<Arc<World>, WorldError> {
        let name = scene_name(scene_id).unwrap_or(scene_id);
        if let Some(w) = self.cache.lock().ok().and_then(|c| c.get(name).cloned()) {
            return Ok(w);
        }
        let path = self.dir.join(format!("{name}.json"));
        if !path.is_file() {
            return Err(WorldError::UnknownScene {
                scene_id: scene_id.into(),
                dir: self.dir.clone(),
            });
        }
        let world = Arc::new(World::new(load_scene(&path)?, self.nav));
        if let Ok(mut c) = self.cache.lock() {
            c.insert(name.to_string(), world.clone());
        }
        Ok(world)
    }
}
