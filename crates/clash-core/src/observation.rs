//! What an environment shows the agent: a 12-view RGB-D panorama, a 2-D LiDAR scan, the pose.

use crate::geometry::Pose;
use serde::{Deserialize, Serialize};

/// An 8-bit RGB image, row-major, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// A depth image in metres (z-depth along the optical axis, as Habitat's depth sensor),
/// clipped to the sensor's range.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: usize,
    pub height: usize,
    pub data_m: Vec<f32>,
}

impl DepthImage {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data_m: vec![0.0; width * height],
        }
    }
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data_m[y * self.width + x]
    }
}

/// One of the panorama's views.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// World heading the camera looks along.
    pub heading_rad: f64,
    pub rgb: Option<RgbImage>,
    pub depth: Option<DepthImage>,
}

/// The panorama: `num_views` views. View `i` looks `i · 360°/num_views` to the right
/// (clockwise seen from above) of the agent's heading, as VLN-CE's and CWP's camera order.
#[derive(Debug, Clone, PartialEq)]
pub struct Panorama {
    pub views: Vec<View>,
}

/// A 360° planar range scan. Ray `i` points at heading `pose.heading + i · 360°/rays`
/// (counter-clockwise, as ROS `LaserScan` with angle_increment > 0). Ranges beyond the sensor's
/// reach are `f32::INFINITY`, as ROS reports them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LidarScan {
    pub angle_increment_rad: f64,
    pub range_min_m: f64,
    pub range_max_m: f64,
    pub ranges_m: Vec<f32>,
}

/// Camera set-up. Defaults are VLN-CE's R2R-CE ones.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorConfig {
    pub num_views: usize,
    pub rgb_size_px: usize,
    pub depth_size_px: usize,
    pub hfov_deg: f64,
    pub camera_height_m: f64,
    pub depth_min_m: f64,
    pub depth_max_m: f64,
    pub rgb: bool,
    pub depth: bool,
    pub lidar: LidarConfig,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            num_views: 12,
            rgb_size_px: 224,
            depth_size_px: 256,
            hfov_deg: 90.0,
            camera_height_m: 1.25,
            depth_min_m: 0.0,
            depth_max_m: 10.0,
            rgb: true,
            depth: true,
            lidar: LidarConfig::default(),
        }
    }
}

/// A 2-D LiDAR. Defaults resemble a base-mounted RPLIDAR: 360 rays, 0.15–12 m, 0.3 m high.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    pub enabled: bool,
    pub rays: usize,
    pub range_min_m: f64,
    pub range_max_m: f64,
    pub height_m: f64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rays: 360,
            range_min_m: 0.15,
            range_max_m: 12.0,
            height_m: 0.3,
        }
    }
}

/// Everything an agent sees at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    pub pose: Pose,
    pub panorama: Panorama,
    pub lidar: Option<LidarScan>,
}
