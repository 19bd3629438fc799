//! Depth views made from a planar LiDAR scan, for robots without a depth camera.
//!
//! The paper's robot (Sec. "Real-world Experiments") carries a panoramic RGB camera and a
//! LiDAR, no depth camera, while RSMP's view features include each view's depth pooled to a
//! 4×4 grid. This module gives the planner that input from the scan: every obstacle the scan
//! sees is extruded into a wall from the floor to the ceiling, and the floor and ceiling are
//! planes at the camera's known height below and the room's height above. Each depth pixel
//! is the z-depth of the nearest of the three along its ray. What the scan cannot see
//! (furniture below or above the scan plane) is missing, which is the price of the choice;
//! `clash eval --depth lidar` measures it on the built-in world against the rendered depth.

use crate::{DepthImage, LidarScan};

/// Geometry of the extrusion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScanDepthConfig {
    /// Height of the camera above the floor (VLN-CE: 1.25 m; the paper's robot: 1.5 m).
    pub camera_height_m: f64,
    /// Height of the ceiling above the floor (the built-in houses: 2.6 m).
    pub ceiling_height_m: f64,
    /// Horizontal field of view of the depth view (VLN-CE: 90°).
    pub hfov_deg: f64,
    /// Depth clipping range, as the depth sensor it stands in for.
    pub depth_min_m: f64,
    pub depth_max_m: f64,
}

impl Default for ScanDepthConfig {
    fn default() -> Self {
        Self {
            camera_height_m: 1.25,
            ceiling_height_m: 2.6,
            hfov_deg: 90.0,
            depth_min_m: 0.0,
            depth_max_m: 10.0,
        }
    }
}

/// The `size × size` depth view looking `view_rel_heading_rad` counter-clockwise of the scan's
/// ray 0 (the agent's heading), made from `scan` as the module says. Rays without a return
/// (`+inf`) are open up to `depth_max_m`; a scan with no rays gives the floor and ceiling only.
pub fn depth_view_from_scan(
    scan: &LidarScan,
    view_rel_heading_rad: f64,
    size: usize,
    cfg: &ScanDepthConfig,
) -> DepthImage {
    let mut img = DepthImage::new(size, size);
    if size == 0 {
        return img;
    }
    let n = scan.ranges_m.len();
    let half = (cfg.hfov_deg.to_radians() / 2.0).tan();
    let f = size as f64 / 2.0 / half;
    let below = cfg.camera_height_m.max(1e-6);
    let above = (cfg.ceiling_height_m - cfg.camera_height_m).max(1e-6);
    for u in 0..size {
        let xc = u as f64 + 0.5 - size as f64 / 2.0;
        let hn = (xc * xc + f * f).sqrt();
        // The column looks `atan(xc / f)` to the right of the view's axis.
        let rel = view_rel_heading_rad - xc.atan2(f);
        let wall = if n == 0 || scan.angle_increment_rad <= 0.0 {
            f64::INFINITY
        } else {
            let k = (rel / scan.angle_increment_rad).round() as i64;
            let r = scan.ranges_m[k.rem_euclid(n as i64) as usize] as f64;
            if r.is_finite() {
                r
            } else {
                f64::INFINITY
            }
        };
        let cos = f / hn;
        for v in 0..size {
            let yc = size as f64 / 2.0 - v as f64 - 0.5;
            let slope = yc / hn;
            let plane = if slope < 0.0 {
                below / -slope
            } else if slope > 0.0 {
                above / slope
            } else {
                f64::INFINITY
            };
            let d = (wall.min(plane) * cos).clamp(cfg.depth_min_m, cfg.depth_max_m);
            img.data_m[v * size + u] = d as f32;
        }
    }
    img
}

/// An environment whose panorama depth is made from its LiDAR scan instead of its depth
/// camera: the robot's sensor set on a simulator, to measure what the choice costs
/// (`clash eval --depth lidar`). Each view keeps its depth image's size.
pub struct DepthFromLidar<E> {
    pub inner: E,
    pub config: ScanDepthConfig,
}

impl<E: crate::Environment> crate::Environment for DepthFromLidar<E> {
    fn reset(&mut self, episode: &crate::Episode) -> Result<(), crate::CoreError> {
        self.inner.reset(episode)
    }
    fn step(&mut self, action: crate::Action) -> Result<crate::StepOutcome, crate::CoreError> {
        self.inner.step(action)
    }
    fn pose(&self) -> crate::Pose {
        self.inner.pose()
    }
    fn observe(&mut self) -> Result<crate::Observation, crate::CoreError> {
        self.observe_parts(true, true)
    }
    fn observe_parts(
        &mut self,
        panorama: bool,
        lidar: bool,
    ) -> Result<crate::Observation, crate::CoreError> {
        let mut o = self.inner.observe_parts(panorama, panorama || lidar)?;
        if panorama {
            let scan = o.lidar.as_ref().ok_or_else(|| crate::CoreError::Sensor {
                sensor: "LiDAR".into(),
                reason: "depth from LiDAR needs a scan, and the environment gave none".into(),
            })?;
            for v in &mut o.panorama.views {
                if let Some(d) = v.depth.as_mut() {
                    let rel = crate::wrap_angle_rad(v.heading_rad - o.pose.heading_rad);
                    *d = depth_view_from_scan(scan, rel, d.width, &self.config);
                }
            }
        }
        if !lidar {
            o.lidar = None;
        }
        Ok(o)
    }
    fn front_depth(&mut self, size_px: usize) -> Result<DepthImage, crate::CoreError> {
        let o = self.inner.observe_parts(false, true)?;
        let scan = o.lidar.ok_or_else(|| crate::CoreError::Sensor {
            sensor: "LiDAR".into(),
            reason: "depth from LiDAR needs a scan, and the environment gave none".into(),
        })?;
        Ok(depth_view_from_scan(&scan, 0.0, size_px, &self.config))
    }
    fn equirect_rgb(
        &mut self,
        width: usize,
        height: usize,
    ) -> Result<crate::RgbImage, crate::CoreError> {
        self.inner.equirect_rgb(width, height)
    }
    fn action_config(&self) -> crate::ActionConfig {
        self.inner.action_config()
    }
    fn oracle(&mut self) -> Option<&mut dyn crate::GeodesicOracle> {
        self.inner.oracle()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(range: f32, rays: usize) -> LidarScan {
        LidarScan {
            angle_increment_rad: std::f64::consts::TAU / rays as f64,
            range_min_m: 0.1,
            range_max_m: 12.0,
            ranges_m: vec![range; rays],
        }
    }

    #[test]
    fn a_wall_at_two_metres_gives_its_z_depth_at_the_horizon() {
        let cfg = ScanDepthConfig::default();
        // Round room of radius 2 m: at the horizon the ray runs 2 m horizontally, so the
        // z-depth is 2·cos(angle off the axis).
        let img = depth_view_from_scan(&ring(2.0, 360), 0.0, 64, &cfg);
        let row = 31; // just above the horizon: the wall, not the ceiling (1.35 m up)
        for u in [0usize, 16, 31, 48, 63] {
            let xc = u as f64 + 0.5 - 32.0;
            let f = 32.0;
            let want = 2.0 * f / (xc * xc + f * f).sqrt();
            assert!((img.at(u, row) as f64 - want).abs() < 1e-4, "col {u}");
        }
    }

    #[test]
    fn floor_and_ceiling_close_the_view_in_open_space() {
        let cfg = ScanDepthConfig::default();
        let img = depth_view_from_scan(&ring(f32::INFINITY, 360), 0.0, 64, &cfg);
        // Bottom row, centre column: the floor 1.25 m below, seen at slope yc/hn.
        let yc = 32.0 - 63.0 - 0.5;
        let xc = 0.5;
        let f = 32.0f64;
        let hn = (xc * xc + f * f).sqrt();
        let want = 1.25 / (-yc / hn) * f / hn;
        assert!((img.at(32, 63) as f64 - want).abs() < 1e-4);
        // Top row: the ceiling 1.35 m above.
        let want_top = 1.35 / ((32.0 - 0.5) / hn) * f / hn;
        assert!((img.at(32, 0) as f64 - want_top).abs() < 1e-4);
        // Nothing is farther than the depth range.
        assert!(img.data_m.iter().all(|&d| d <= 10.0));
    }

    #[test]
    fn a_view_reads_the_rays_it_looks_along() {
        let cfg = ScanDepthConfig::default();
        // Obstacle at 1 m only on the left (rays 80–100°), open elsewhere at 5 m.
        let mut scan = ring(5.0, 360);
        for r in &mut scan.ranges_m[80..=100] {
            *r = 1.0;
        }
        let left = depth_view_from_scan(&scan, std::f64::consts::FRAC_PI_2, 32, &cfg);
        let front = depth_view_from_scan(&scan, 0.0, 32, &cfg);
        // Centre columns at the horizon row.
        assert!((left.at(16, 15) - 1.0).abs() < 0.01, "{}", left.at(16, 15));
        assert!(front.at(16, 15) > 4.9);
    }
}
