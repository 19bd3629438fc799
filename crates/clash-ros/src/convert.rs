//! Between ROS messages and clash's types: frames, scans, images, the panorama's views.
//!
//! Frames: clash uses Habitat's (y up, heading 0 looking along −z, heading growing
//! counter-clockwise seen from above); ROS uses REP 103 (x forward, y left, z up). The map
//! frame is the world frame rotated so that `x_ros = −z, y_ros = −x, z_ros = y`; then the
//! robot's yaw in ROS equals clash's heading, and a scan's angle 0 is the robot's heading in
//! both. The laser is assumed mounted level and facing forward (its frame = `base_link`).

use crate::msgs::{geometry_msgs, sensor_msgs, std_msgs};
use clash_core::lidar_depth::{depth_view_from_scan, ScanDepthConfig};
use clash_core::{LidarScan, Panorama, Pose, RgbImage, Vec3};
use rayon::prelude::*;
use roslibrust::codegen::integral_types::Time;
use std::f64::consts::{PI, TAU};

/// A position in clash's world frame as a ROS map-frame point.
pub fn to_ros_point(p: Vec3) -> geometry_msgs::Point {
    geometry_msgs::Point {
        x: -p.z,
        y: -p.x,
        z: p.y,
    }
}

/// A ROS map-frame point in clash's world frame.
pub fn from_ros_point(p: &geometry_msgs::Point) -> Vec3 {
    Vec3::new(-p.y, p.z, -p.x)
}

/// The yaw quaternion (about ROS z) of a heading.
pub fn yaw_quaternion(heading_rad: f64) -> geometry_msgs::Quaternion {
    geometry_msgs::Quaternion {
        x: 0.0,
        y: 0.0,
        z: (heading_rad / 2.0).sin(),
        w: (heading_rad / 2.0).cos(),
    }
}

/// The yaw of a ROS quaternion (any unit quaternion; roll and pitch are dropped).
pub fn yaw_of(q: &geometry_msgs::Quaternion) -> f64 {
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

/// A clash pose as a ROS pose in the map frame.
pub fn to_ros_pose(p: &Pose) -> geometry_msgs::Pose {
    geometry_msgs::Pose {
        position: to_ros_point(p.position),
        orientation: yaw_quaternion(p.heading_rad),
    }
}

/// A ROS map-frame pose as a clash pose; `None` when it holds NaN or infinity.
pub fn from_ros_pose(p: &geometry_msgs::Pose) -> Option<Pose> {
    let q = &p.orientation;
    let values = [p.position.x, p.position.y, p.position.z, q.x, q.y, q.z, q.w];
    if values.iter().any(|v| !v.is_finite())
        || (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) < 1e-12
    {
        return None;
    }
    Some(Pose::new(from_ros_point(&p.position), yaw_of(q)))
}

/// Seconds since the Unix epoch as a ROS time.
pub fn ros_time(seconds: f64) -> Time {
    let secs = seconds.floor();
    Time {
        secs: secs as i32,
        nsecs: ((seconds - secs) * 1e9) as i32,
    }
}

/// A ROS time in seconds.
pub fn seconds(t: &Time) -> f64 {
    t.secs as f64 + t.nsecs as f64 * 1e-9
}

/// Wall-clock now in seconds (the robot-sim stamps with wall time; a real robot too).
pub fn now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// A header stamped `t` in `frame`.
pub fn header(frame: &str, t: f64) -> std_msgs::Header {
    std_msgs::Header {
        seq: 0,
        stamp: ros_time(t),
        frame_id: frame.to_string(),
    }
}

/// A clash scan as a full-circle `LaserScan` (angle_min 0, counter-clockwise).
pub fn to_laser_scan(scan: &LidarScan, frame: &str, t: f64) -> sensor_msgs::LaserScan {
    let n = scan.ranges_m.len();
    sensor_msgs::LaserScan {
        header: header(frame, t),
        angle_min: 0.0,
        angle_max: (scan.angle_increment_rad * n.saturating_sub(1) as f64) as f32,
        angle_increment: scan.angle_increment_rad as f32,
        time_increment: 0.0,
        scan_time: 0.0,
        range_min: scan.range_min_m as f32,
        range_max: scan.range_max_m as f32,
        ranges: scan.ranges_m.clone(),
        intensities: Vec::new(),
    }
}

/// What [`from_laser_scan`] had to repair.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ScanRepairs {
    /// NaN or −inf readings (REP 117: invalid / too close), set to `range_min`.
    pub invalid: usize,
    /// Output rays the scan's field of view does not cover, set to `range_min`.
    pub unseen: usize,
}

/// A `LaserScan` (any angle_min, any field of view) resampled to a full circle of `rays`
/// rays starting at the robot's heading, as the LiDAR waypoint predictor reads it.
///
/// REP 117: +inf means no return within range (kept: open space); NaN and −inf mean no valid
/// reading or too close, and rays outside the scan's field of view were not seen: those are
/// set to `range_min`, an obstacle right at the robot, so no waypoint is ever proposed
/// through what the sensor did not see. Both are counted in the returned [`ScanRepairs`].
/// Errors on a scan that cannot be used at all (no rays, a non-positive or non-finite angle
/// increment, or no finite range limits).
pub fn from_laser_scan(
    msg: &sensor_msgs::LaserScan,
    rays: usize,
) -> Result<(LidarScan, ScanRepairs), String> {
    check_scan_geometry(msg)?;
    let n = msg.ranges.len();
    let inc = msg.angle_increment as f64;
    if rays == 0 {
        return Err("asked for a scan of 0 rays".into());
    }
    let range_min = msg.range_min.max(0.0);
    let mut repairs = ScanRepairs::default();
    let out_inc = TAU / rays as f64;
    let span = inc.abs() * n as f64;
    let ranges = (0..rays)
        .map(|k| {
            let a = k as f64 * out_inc;
            // Index of the input ray nearest to angle a (either direction of sweep).
            let rel = (a - msg.angle_min as f64).rem_euclid(TAU);
            let rel = if inc > 0.0 { rel } else { (TAU - rel) % TAU };
            let j = (rel / inc.abs()).round() as usize;
            let covered = span >= TAU - inc.abs() * 0.5 || rel <= span - inc.abs() * 0.5;
            if !covered {
                repairs.unseen += 1;
                return range_min;
            }
            let r = msg.ranges[j % n];
            if r.is_nan() || r == f32::NEG_INFINITY {
                repairs.invalid += 1;
                range_min
            } else if r == f32::INFINITY || r > msg.range_max {
                f32::INFINITY
            } else {
                r.max(range_min)
            }
        })
        .collect();
    Ok((
        LidarScan {
            angle_increment_rad: out_inc,
            range_min_m: range_min as f64,
            range_max_m: msg.range_max as f64,
            ranges_m: ranges,
        },
        repairs,
    ))
}

/// Whether a scan's rays can be placed: some ranges, a finite non-zero angle increment that
/// does not sweep more than one turn, finite range limits.
fn check_scan_geometry(msg: &sensor_msgs::LaserScan) -> Result<(), String> {
    let n = msg.ranges.len();
    let inc = msg.angle_increment as f64;
    if n == 0 {
        return Err("the scan has no ranges".into());
    }
    if !(inc.is_finite() && inc.abs() > 1e-9 && (msg.angle_min as f64).is_finite()) {
        return Err(format!(
            "angle_min {} / angle_increment {} cannot place the rays",
            msg.angle_min, msg.angle_increment
        ));
    }
    // An increment against the scan's own direction (angle_min → angle_max) is impossible.
    let sweep = msg.angle_max as f64 - msg.angle_min as f64;
    if sweep.is_finite() && sweep.abs() > inc.abs() && sweep * inc < 0.0 {
        return Err(format!(
            "angle_increment {} runs against angle_min {} → angle_max {}",
            msg.angle_increment, msg.angle_min, msg.angle_max
        ));
    }
    // A sweep over more than a turn (1 % slack for rounding) has an impossible increment.
    if inc.abs() * (n - 1) as f64 > TAU * 1.01 {
        return Err(format!(
            "{n} rays of angle_increment {} sweep {:.1} rad, more than one turn",
            msg.angle_increment,
            inc.abs() * (n - 1) as f64
        ));
    }
    if !(msg.range_min.is_finite() && msg.range_max.is_finite() && msg.range_max > msg.range_min) {
        return Err(format!(
            "range_min {} / range_max {} are not a range",
            msg.range_min, msg.range_max
        ));
    }
    Ok(())
}

/// Whether a received `LaserScan` is worth keeping: its rays can be placed
/// ([`from_laser_scan`] would accept it) and at least one is a reading (a range or +inf, not
/// NaN or −inf): a scan of no readings would turn into walls all around the robot.
pub fn check_laser_scan(msg: &sensor_msgs::LaserScan) -> Result<(), String> {
    check_scan_geometry(msg)?;
    if msg
        .ranges
        .iter()
        .all(|r| r.is_nan() || *r == f32::NEG_INFINITY)
    {
        return Err(format!(
            "none of its {} ranges is a reading (all NaN or −inf)",
            msg.ranges.len()
        ));
    }
    Ok(())
}

/// Whether a received `Image` can be read by [`from_image`]: its size, a known encoding, and a
/// step and data length that hold it. Returns the bytes per pixel and the channel order.
pub fn check_image(msg: &sensor_msgs::Image) -> Result<(usize, [usize; 3]), String> {
    let (w, h) = (msg.width as usize, msg.height as usize);
    if w == 0 || h == 0 {
        return Err(format!("the image is {w}×{h}"));
    }
    let (channels, order): (usize, [usize; 3]) = match msg.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        other => {
            return Err(format!(
                "encoding `{other}` (clash reads rgb8, bgr8, rgba8, bgra8, mono8)"
            ))
        }
    };
    let step = msg.step as usize;
    if step < w * channels {
        return Err(format!(
            "step {step} is shorter than a row of {w} × {channels} bytes"
        ));
    }
    // Checked arithmetic: a huge height or step in a corrupt header must not overflow.
    let need = step
        .checked_mul(h - 1)
        .and_then(|b| b.checked_add(w * channels));
    if need.is_none_or(|need| msg.data.len() < need) {
        return Err(format!(
            "{} bytes of data cannot hold {h} rows of step {step}",
            msg.data.len()
        ));
    }
    Ok((channels, order))
}

/// An RGB image as a ROS `Image` (`rgb8`).
pub fn to_image(img: &RgbImage, frame: &str, t: f64) -> sensor_msgs::Image {
    sensor_msgs::Image {
        header: header(frame, t),
        height: img.height as u32,
        width: img.width as u32,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: (img.width * 3) as u32,
        data: img.data.clone(),
    }
}

/// A ROS `Image` in `rgb8`, `bgr8`, `rgba8`, `bgra8` or `mono8` as an RGB image; errors name
/// what does not fit (unknown encoding, a step or data length that cannot hold the image).
pub fn from_image(msg: &sensor_msgs::Image) -> Result<RgbImage, String> {
    let (channels, order) = check_image(msg)?;
    let (w, h, step) = (msg.width as usize, msg.height as usize, msg.step as usize);
    let mut out = RgbImage::new(w, h);
    for y in 0..h {
        let row = &msg.data[y * step..];
        for x in 0..w {
            let px = &row[x * channels..x * channels + channels];
            let o = (y * w + x) * 3;
            for c in 0..3 {
                out.data[o + c] = px[order[c]];
            }
        }
    }
    Ok(out)
}

/// How the robot's panorama becomes the planner's views.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewCut {
    pub num_views: usize,
    pub hfov_deg: f64,
    pub rgb_px: usize,
    pub depth_px: usize,
    pub depth: ScanDepthConfig,
}

impl Default for ViewCut {
    fn default() -> Self {
        Self {
            num_views: 12,
            hfov_deg: 90.0,
            rgb_px: 224,
            depth_px: 64,
            depth: ScanDepthConfig::default(),
        }
    }
}

/// Cut an equirectangular panorama (centre column = the robot's heading, left half = its
/// left, rows from +90° to −90° elevation, as an Insta360 exports) into `cut.num_views`
/// pinhole views in clash's order (view `i` looks `i · 360°/n` to the right), bilinear; each
/// view's depth from `scan` ([`depth_view_from_scan`]) when given. `heading_rad` is the
/// robot's heading, stored on each view. Builds the sampling table each call; a node that
/// cuts every frame keeps an [`EquirectCutter`].
pub fn cut_views(
    equirect: &RgbImage,
    scan: Option<&LidarScan>,
    heading_rad: f64,
    cut: &ViewCut,
) -> Panorama {
    EquirectCutter::new(equirect.width, equirect.height, *cut).cut(equirect, scan, heading_rad)
}

/// One output pixel's bilinear source: the top-left source pixel and the weights.
#[derive(Debug, Clone, Copy)]
struct Tap {
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
    fx: f32,
    fy: f32,
}

/// [`cut_views`] with its sampling table computed once for an image size: the directions of
/// the views' pixels do not change from frame to frame, so each frame costs only the
/// bilinear fetches (`clash bench robot` times it).
#[derive(Debug, Clone)]
pub struct EquirectCutter {
    pub width: usize,
    pub height: usize,
    pub cut: ViewCut,
    /// `num_views × rgb_px²` taps, view-major.
    taps: Vec<Tap>,
}

impl EquirectCutter {
    pub fn new(width: usize, height: usize, cut: ViewCut) -> Self {
        let n = cut.num_views.max(1);
        let size = cut.rgb_px;
        let (w, h) = (width.max(1) as f64, height.max(1) as f64);
        let f = size as f64 / 2.0 / (cut.hfov_deg.to_radians() / 2.0).tan();
        let mut taps = Vec::with_capacity(n * size * size);
        for i in 0..n {
            let rel = -(i as f64) * TAU / n as f64;
            for v in 0..size {
                let yc = size as f64 / 2.0 - v as f64 - 0.5;
                for u in 0..size {
                    let xc = u as f64 + 0.5 - size as f64 / 2.0;
                    let hn = (xc * xc + f * f).sqrt();
                    let az = rel - xc.atan2(f);
                    let el = yc.atan2(hn);
                    let x = (PI - az).rem_euclid(TAU) * w / TAU - 0.5;
                    let y = ((PI / 2.0 - el) * h / PI - 0.5).clamp(0.0, h - 1.0);
                    let (x0, y0) = (x.floor(), y.floor());
                    let wrap = |k: f64| (k as i64).rem_euclid(width.max(1) as i64) as u32;
                    let clampy = |k: f64| (k as i64).clamp(0, height.max(1) as i64 - 1) as u32;
                    taps.push(Tap {
                        x0: wrap(x0),
                        x1: wrap(x0 + 1.0),
                        y0: clampy(y0),
                        y1: clampy(y0 + 1.0),
                        fx: (x - x0) as f32,
                        fy: (y - y0) as f32,
                    });
                }
            }
        }
        Self {
            width,
            height,
            cut,
            taps,
        }
    }

    /// Cut `eq`, which must be `width × height` (else the table is rebuilt for it).
    pub fn cut(&self, eq: &RgbImage, scan: Option<&LidarScan>, heading_rad: f64) -> Panorama {
        if eq.width != self.width || eq.height != self.height {
            return EquirectCutter::new(eq.width, eq.height, self.cut).cut(eq, scan, heading_rad);
        }
        let cut = &self.cut;
        let n = cut.num_views.max(1);
        let px = cut.rgb_px * cut.rgb_px;
        let views = (0..n)
            .into_par_iter()
            .map(|i| {
                let rel = -(i as f64) * TAU / n as f64;
                let rgb = (cut.rgb_px > 0).then(|| {
                    let mut out = RgbImage::new(cut.rgb_px, cut.rgb_px);
                    for (k, t) in self.taps[i * px..(i + 1) * px].iter().enumerate() {
                        let at = |x: u32, y: u32| (y as usize * eq.width + x as usize) * 3;
                        let (a, b, c, d) = (
                            at(t.x0, t.y0),
                            at(t.x1, t.y0),
                            at(t.x0, t.y1),
                            at(t.x1, t.y1),
                        );
                        for ch in 0..3 {
                            let top = eq.data[a + ch] as f32 * (1.0 - t.fx)
                                + eq.data[b + ch] as f32 * t.fx;
                            let bot = eq.data[c + ch] as f32 * (1.0 - t.fx)
                                + eq.data[d + ch] as f32 * t.fx;
                            out.data[k * 3 + ch] =
                                (top * (1.0 - t.fy) + bot * t.fy).round().clamp(0.0, 255.0) as u8;
                        }
                    }
                    out
                });
                let depth = scan.map(|s| {
                    let cfg = ScanDepthConfig {
                        hfov_deg: cut.hfov_deg,
                        ..cut.depth
                    };
                    depth_view_from_scan(s, rel, cut.depth_px, &cfg)
                });
                clash_core::observation::View {
                    heading_rad: clash_core::wrap_angle_rad(heading_rad + rel),
                    rgb,
                    depth,
                }
            })
            .collect();
        Panorama { views }
    }
}

/// The pinhole view looking `rel` counter-clockwise of the panorama's centre, sampled
/// directly (the reference [`EquirectCutter`] is tested against).
#[cfg(test)]
fn perspective(eq: &RgbImage, rel: f64, hfov_deg: f64, size: usize) -> RgbImage {
    let mut out = RgbImage::new(size, size);
    let (w, h) = (eq.width as f64, eq.height as f64);
    let f = size as f64 / 2.0 / (hfov_deg.to_radians() / 2.0).tan();
    for v in 0..size {
        let yc = size as f64 / 2.0 - v as f64 - 0.5;
        for u in 0..size {
            let xc = u as f64 + 0.5 - size as f64 / 2.0;
            let hn = (xc * xc + f * f).sqrt();
            let az = rel - xc.atan2(f);
            let el = yc.atan2(hn);
            let x = (PI - az).rem_euclid(TAU) * w / TAU - 0.5;
            let y = ((PI / 2.0 - el) * h / PI - 0.5).clamp(0.0, h - 1.0);
            let px = bilinear(eq, x, y);
            let o = (v * size + u) * 3;
            out.data[o..o + 3].copy_from_slice(&px);
        }
    }
    out
}

/// Bilinear sample; x wraps around (the panorama is a full circle), y is clamped.
#[cfg(test)]
fn bilinear(img: &RgbImage, x: f64, y: f64) -> [u8; 3] {
    let w = img.width as i64;
    let x0 = x.floor();
    let y0 = y.floor();
    let (fx, fy) = (x - x0, y - y0);
    let xi = |dx: i64| ((x0 as i64 + dx).rem_euclid(w)) as usize;
    let yi = |dy: i64| ((y0 as i64 + dy).clamp(0, img.height as i64 - 1)) as usize;
    let mut out = [0u8; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let p = |xx: usize, yy: usize| img.data[(yy * img.width + xx) * 3 + c] as f64;
        let top = p(xi(0), yi(0)) * (1.0 - fx) + p(xi(1), yi(0)) * fx;
        let bot = p(xi(0), yi(1)) * (1.0 - fx) + p(xi(1), yi(1)) * fx;
        *o = (top * (1.0 - fy) + bot * fy).round().clamp(0.0, 255.0) as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ros_map_frame_keeps_the_heading_as_yaw() {
        let p = Pose::new(Vec3::new(1.0, 0.2, -3.0), 0.7);
        let r = to_ros_pose(&p);
        // Habitat's forward at heading h, (−sin h, 0, −cos h), is ROS (cos h, sin h, 0).
        let fwd = to_ros_point(p.forward());
        assert!((fwd.x - 0.7f64.cos()).abs() < 1e-12 && (fwd.y - 0.7f64.sin()).abs() < 1e-12);
        assert!((yaw_of(&r.orientation) - 0.7).abs() < 1e-12);
        let back = from_ros_pose(&r).expect("finite pose");
        assert!((back.position - p.position).length() < 1e-12);
        assert!((back.heading_rad - p.heading_rad).abs() < 1e-12);
        let mut bad = r.clone();
        bad.position.x = f64::NAN;
        assert!(from_ros_pose(&bad).is_none());
    }

    fn scan_msg(angle_min: f32, inc: f32, ranges: Vec<f32>) -> sensor_msgs::LaserScan {
        sensor_msgs::LaserScan {
            angle_min,
            angle_increment: inc,
            angle_max: angle_min + inc * (ranges.len() as f32 - 1.0),
            range_min: 0.1,
            range_max: 10.0,
            ranges,
            ..Default::default()
        }
    }

    #[test]
    fn a_scan_starting_behind_the_robot_is_rotated_to_start_ahead() {
        // 360 rays from −π: input ray j is at −180° + j°. Mark the ray straight ahead (0°, j=180).
        let mut r = vec![5.0f32; 360];
        r[180] = 1.0;
        r[270] = 2.0; // +90°: left
        let m = scan_msg(-PI as f32, (TAU / 360.0) as f32, r);
        let (s, rep) = from_laser_scan(&m, 360).expect("valid scan");
        assert_eq!(rep, ScanRepairs::default());
        assert_eq!(s.ranges_m[0], 1.0);
        assert_eq!(s.ranges_m[90], 2.0);
    }

    #[test]
    fn invalid_and_unseen_rays_become_obstacles_and_are_counted() {
        // A 180° scan in front (−90°..+90°), one NaN, one +inf, one beyond range_max.
        let mut r = vec![3.0f32; 181];
        r[90] = f32::NAN; // straight ahead
        r[100] = f32::INFINITY;
        r[110] = 50.0;
        let m = scan_msg(-(PI / 2.0) as f32, (PI / 180.0) as f32, r);
        let (s, rep) = from_laser_scan(&m, 360).expect("valid scan");
        assert_eq!(s.ranges_m[0], 0.1);
        assert_eq!(s.ranges_m[10], f32::INFINITY);
        assert_eq!(s.ranges_m[20], f32::INFINITY);
        assert_eq!(s.ranges_m[180], 0.1, "behind the robot: not seen");
        assert_eq!(rep.invalid, 1);
        assert_eq!(rep.unseen, 179);
        assert!(from_laser_scan(&scan_msg(0.0, 0.0, vec![1.0]), 360).is_err());
        assert!(from_laser_scan(&scan_msg(0.0, 0.1, vec![]), 360).is_err());
    }

    #[test]
    fn images_decode_by_encoding_and_refuse_short_data() {
        let img = sensor_msgs::Image {
            width: 2,
            height: 1,
            encoding: "bgr8".into(),
            step: 6,
            data: vec![1, 2, 3, 4, 5, 6],
            ..Default::default()
        };
        assert_eq!(from_image(&img).expect("bgr8").data, vec![3, 2, 1, 6, 5, 4]);
        let mut short = img.clone();
        short.data.pop();
        assert!(from_image(&short)
            .expect_err("short data")
            .contains("cannot hold"));
        let mut enc = img;
        enc.encoding = "16UC1".into();
        assert!(from_image(&enc)
            .expect_err("unknown encoding")
            .contains("16UC1"));
    }

    #[test]
    fn views_cut_from_the_equirect_look_where_their_heading_says() {
        // Paint the equirect by azimuth: red where the column looks within 20° of the robot's
        // right (−90°), green within 20° of straight ahead, blue elsewhere.
        let (w, h) = (720, 360);
        let mut eq = RgbImage::new(w, h);
        for x in 0..w {
            let az = PI - TAU * (x as f64 + 0.5) / w as f64;
            let c = if (az + PI / 2.0).abs() < 20f64.to_radians() {
                [255, 0, 0]
            } else if az.abs() < 20f64.to_radians() {
                [0, 255, 0]
            } else {
                [0, 0, 255]
            };
            for y in 0..h {
                eq.data[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&c);
            }
        }
        let cut = ViewCut {
            rgb_px: 32,
            ..Default::default()
        };
        let pano = cut_views(&eq, None, 0.3, &cut);
        assert_eq!(pano.views.len(), 12);
        let centre = |i: usize| pano.views[i].rgb.as_ref().expect("rgb").pixel(16, 16);
        assert_eq!(centre(0), [0, 255, 0], "view 0 looks ahead");
        assert_eq!(centre(3), [255, 0, 0], "view 3 looks 90° to the right");
        assert_eq!(centre(6), [0, 0, 255]);
        assert!((pano.views[3].heading_rad - (0.3 - PI / 2.0)).abs() < 1e-12);
    }

    #[test]
    fn the_cached_cutter_samples_as_the_direct_reprojection() {
        // A panorama with detail in both directions.
        let (w, h) = (256, 128);
        let mut eq = RgbImage::new(w, h);
        for (k, v) in eq.data.iter_mut().enumerate() {
            let (p, c) = (k / 3, k % 3);
            *v = ((p % w) * 7 + (p / w) * 13 + c * 50) as u8;
        }
        let cut = ViewCut {
            rgb_px: 24,
            ..Default::default()
        };
        let pano = EquirectCutter::new(w, h, cut).cut(&eq, None, 0.0);
        for (i, view) in pano.views.iter().enumerate() {
            let rel = -(i as f64) * TAU / 12.0;
            let direct = perspective(&eq, rel, 90.0, 24);
            let got = view.rgb.as_ref().expect("rgb");
            let worst = got
                .data
                .iter()
                .zip(&direct.data)
                .map(|(a, b)| (*a as i32 - *b as i32).abs())
                .max()
                .unwrap_or(0);
            assert!(worst <= 1, "view {i}: off by {worst}");
        }
    }
}
