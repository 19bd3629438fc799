//! `SimCore`: the built-in world behind `clash.habitat.ClashSim`, habitat-lab's `Simulator`
//! interface (scene switch, agent state, steps, cameras at any yaw, geodesics).

use crate::errors;
use clash_core::{ActionConfig, Environment, GeodesicOracle, Pose, SensorConfig, Vec3};
use clash_world::{nav::NavConfig, SceneLibrary, WorldEnv};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::Arc;

#[pyclass(module = "clash._clash")]
pub struct SimCore {
    env: WorldEnv,
    scene: Option<String>,
    collided: bool,
}

/// The scene name of a habitat scene path: `…/clash/val_unseen-000/val_unseen-000.json`
/// (what R2RVLN-v1 makes of an episode's `scene_id` under `scenes_dir`) or a bare name.
fn scene_name(scene: &str) -> PyResult<String> {
    let stem = std::path::Path::new(scene)
        .file_stem()
        .and_then(|s| s.to_str())
        .filter(|s| !s.is_empty())
        .ok_or_else(|| errors::value(format!("scene `{scene}` names no scene file")))?;
    Ok(stem.to_string())
}

fn vec3(p: [f64; 3], what: &str) -> PyResult<Vec3> {
    if p.iter().all(|v| v.is_finite()) {
        Ok(Vec3::from_array(p))
    } else {
        Err(errors::value(format!("{what} {p:?} is not finite")))
    }
}

#[pymethods]
impl SimCore {
    /// `scenes_dir`: the dataset's `scenes/` folder (scene files `<name>.json`).
    #[new]
    #[pyo3(signature = (scenes_dir, forward_step_m=0.25, turn_angle_deg=15.0, camera_height_m=1.25, depth_min_m=0.0, depth_max_m=10.0, sliding=true))]
    fn new(
        scenes_dir: PathBuf,
        forward_step_m: f64,
        turn_angle_deg: f64,
        camera_height_m: f64,
        depth_min_m: f64,
        depth_max_m: f64,
        sliding: bool,
    ) -> PyResult<Self> {
        if !scenes_dir.is_dir() {
            return Err(errors::DatasetError::new_err(format!(
                "scenes folder {} does not exist",
                scenes_dir.display()
            )));
        }
        if !(forward_step_m > 0.0 && turn_angle_deg > 0.0 && depth_max_m > depth_min_m) {
            return Err(errors::value(format!(
                "forward_step_m {forward_step_m}, turn_angle_deg {turn_angle_deg} must be positive and depth_max_m {depth_max_m} above depth_min_m {depth_min_m}"
            )));
        }
        let nav = NavConfig {
            allow_sliding: sliding,
            ..Default::default()
        };
        let library = Arc::new(SceneLibrary::new(scenes_dir, nav));
        let sensors = SensorConfig {
            camera_height_m,
            depth_min_m,
            depth_max_m,
            ..SensorConfig::default()
        };
        let actions = ActionConfig {
            forward_step_m,
            turn_angle_deg,
            ..ActionConfig::default()
        };
        Ok(Self {
            env: WorldEnv::new(library, sensors, actions),
            scene: None,
            collided: false,
        })
    }

    /// Load the scene (a path ending in `<name>.json`, or the name) and place the agent at
    /// `position` facing `rotation` (quaternion `[x, y, z, w]`).
    fn place(
        &mut self,
        py: Python<'_>,
        scene: &str,
        position: [f64; 3],
        rotation: [f64; 4],
    ) -> PyResult<()> {
        let name = scene_name(scene)?;
        let position = vec3(position, "start position")?;
        if !rotation.iter().all(|v| v.is_finite()) || rotation.iter().all(|v| *v == 0.0) {
            return Err(errors::value(format!(
                "start rotation {rotation:?} is not a quaternion"
            )));
        }
        let pose = Pose::new(position, clash_core::heading_from_quat(rotation));
        let env = &mut self.env;
        py.detach(|| env.place(&name, pose))
            .map_err(errors::clash)?;
        self.scene = Some(name);
        self.collided = false;
        Ok(())
    }

    /// One action id (0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT); whether it collided.
    fn step(&mut self, action: i64) -> PyResult<bool> {
        let action = errors::action(action)?;
        self.need_scene()?;
        let out = self.env.step(action).map_err(errors::clash)?;
        self.collided = out.collided;
        Ok(out.collided)
    }

    #[getter]
    fn previous_step_collided(&self) -> bool {
        self.collided
    }

    /// `(position [x, y, z], rotation [x, y, z, w], heading in radians)`.
    fn agent_state(&self) -> ([f64; 3], [f64; 4], f64) {
        let p = self.env.pose();
        (
            p.position.to_array(),
            clash_core::quat_from_heading(p.heading_rad),
            p.heading_rad,
        )
    }

    /// Several cameras at once, rendered in parallel with the GIL released: `cameras` is a
    /// list of `(yaw_deg, hfov_deg, rgb_px, depth_px)`; the result a list of `(rgb, depth)`
    /// (`rgb` (H, W, 3) uint8, `depth` (H, W, 1) float32, `None` where a size is 0; square
    /// images only, the built-in renderer's).
    fn render_cameras<'py>(
        &self,
        py: Python<'py>,
        cameras: Vec<(f64, f64, usize, usize)>,
    ) -> PyResult<Vec<Images<'py>>> {
        use rayon::prelude::*;
        self.need_scene()?;
        for &(yaw, hfov, _, _) in &cameras {
            check_camera(yaw, hfov)?;
        }
        let env = &self.env;
        let images = py
            .detach(|| {
                cameras
                    .par_iter()
                    .map(|&(yaw, hfov, rgb, depth)| {
                        env.render_camera(yaw.to_radians(), hfov, rgb, depth)
                    })
                    .collect::<Result<Vec<_>, _>>()
            })
            .map_err(errors::clash)?;
        images
            .into_iter()
            .map(|(rgb, depth)| to_numpy(py, rgb, depth))
            .collect()
    }

    /// The 2-D LiDAR scan (ranges in metres, counter-clockwise from the heading).
    fn lidar<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        self.need_scene()?;
        let scan = self.env.render_lidar().map_err(errors::clash)?;
        Ok(PyArray1::from_vec(py, scan.ranges_m))
    }

    /// Geodesic distance from `position` to the nearest of `targets` (`inf` if none is
    /// reachable).
    fn geodesic_distance(
        &mut self,
        py: Python<'_>,
        position: [f64; 3],
        targets: Vec<[f64; 3]>,
    ) -> PyResult<f64> {
        self.need_scene()?;
        let from = vec3(position, "position")?;
        let targets = targets
            .into_iter()
            .map(|t| vec3(t, "target"))
            .collect::<PyResult<Vec<_>>>()?;
        if targets.is_empty() {
            return Err(errors::value("geodesic_distance needs at least one target"));
        }
        let env = &mut self.env;
        py.detach(|| -> anyhow::Result<f64> {
            let mut best = f64::INFINITY;
            for t in targets {
                best = best.min(env.geodesic_distance(from, t)?);
            }
            Ok(best)
        })
        .map_err(errors::clash)
    }

    fn is_navigable(&self, position: [f64; 3]) -> PyResult<bool> {
        self.need_scene()?;
        Ok(self.env.is_navigable(vec3(position, "position")?))
    }

    /// A navigable point drawn from `seed`.
    fn sample_navigable_point(&self, seed: u64) -> PyResult<[f64; 3]> {
        self.need_scene()?;
        match self.env.sample_navigable(seed).map_err(errors::clash)? {
            Some(p) => Ok(p.to_array()),
            None => Err(errors::clash(anyhow::anyhow!(
                "no navigable point found in scene {}",
                self.scene.as_deref().unwrap_or("?")
            ))),
        }
    }

    #[getter]
    fn scene(&self) -> Option<String> {
        self.scene.clone()
    }
}

/// A camera's RGB and depth images as NumPy arrays (`None` where not rendered).
type Images<'py> = (Option<Bound<'py, PyAny>>, Option<Bound<'py, PyAny>>);

fn check_camera(yaw_deg: f64, hfov_deg: f64) -> PyResult<()> {
    if hfov_deg > 0.0 && hfov_deg < 180.0 && yaw_deg.is_finite() {
        Ok(())
    } else {
        Err(errors::value(format!(
            "camera yaw {yaw_deg}° / hfov {hfov_deg}° out of range (hfov in (0, 180))"
        )))
    }
}

fn to_numpy<'py>(
    py: Python<'py>,
    rgb: Option<clash_core::RgbImage>,
    depth: Option<clash_core::DepthImage>,
) -> PyResult<Images<'py>> {
    let rgb = rgb
        .map(|i| {
            PyArray1::from_vec(py, i.data)
                .reshape([i.height, i.width, 3])
                .map(|a| a.into_any())
        })
        .transpose()?;
    let depth = depth
        .map(|i| {
            PyArray1::from_vec(py, i.data_m)
                .reshape([i.height, i.width, 1])
                .map(|a| a.into_any())
        })
        .transpose()?;
    Ok((rgb, depth))
}

impl SimCore {
    fn need_scene(&self) -> PyResult<()> {
        match self.scene {
            Some(_) => Ok(()),
            None => Err(errors::ClashError::new_err(
                "no scene loaded: reconfigure the simulator with an episode's scene first",
            )),
        }
    }
}
