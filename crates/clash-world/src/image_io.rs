//! PNG export: RGB views, depth, LiDAR scans and a top-down map.
//!
//! The few drawing primitives (filled discs, lines, rectangles) are written here rather than
//! taken from imageproc: they are a dozen lines and keep the build small.

use crate::error::WorldError;
use crate::world::World;
use clash_core::observation::{DepthImage, LidarScan, RgbImage};
use clash_core::Pose;
use std::path::Path;

fn save(path: &Path, img: image::RgbImage) -> Result<(), WorldError> {
    img.save(path).map_err(|e| WorldError::Image {
        path: path.into(),
        reason: e.to_string(),
    })
}

fn to_image(rgb: &RgbImage) -> image::RgbImage {
    image::RgbImage::from_raw(rgb.width as u32, rgb.height as u32, rgb.data.clone())
        .unwrap_or_else(|| image::RgbImage::new(rgb.width as u32, rgb.height as u32))
}

pub fn save_rgb(rgb: &RgbImage, path: &Path) -> Result<(), WorldError> {
    save(path, to_image(rgb))
}

/// Depth as grey levels, near = white, `max_m` and beyond = black.
pub fn save_depth(depth: &DepthImage, max_m: f32, path: &Path) -> Result<(), WorldError> {
    let mut img = image::RgbImage::new(depth.width as u32, depth.height as u32);
    for (i, d) in depth.data_m.iter().enumerate() {
        let v = (255.0 * (1.0 - (d / max_m).clamp(0.0, 1.0))) as u8;
        img.put_pixel(
            (i % depth.width) as u32,
            (i / depth.width) as u32,
            image::Rgb([v, v, v]),
        );
    }
    save(path, img)
}

/// Side by side: views left to right in the panorama's order.
pub fn concat_horizontal(images: &[&RgbImage]) -> RgbImage {
    let h = images.iter().map(|i| i.height).max().unwrap_or(0);
    let w: usize = images.iter().map(|i| i.width).sum();
    let mut out = RgbImage::new(w, h);
    let mut x0 = 0;
    for img in images {
        for y in 0..img.height {
            let src = &img.data[y * img.width * 3..(y + 1) * img.width * 3];
            out.data[(y * w + x0) * 3..(y * w + x0 + img.width) * 3].copy_from_slice(src);
        }
        x0 += img.width;
    }
    out
}

/// A canvas with primitives.
pub struct Canvas {
    pub img: image::RgbImage,
}

impl Canvas {
    pub fn new(w: u32, h: u32, bg: [u8; 3]) -> Self {
        Self {
            img: image::RgbImage::from_pixel(w, h, image::Rgb(bg)),
        }
    }
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }
    pub fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3]) {
        for y in y0.floor() as i64..=y1.ceil() as i64 {
            for x in x0.floor() as i64..=x1.ceil() as i64 {
                self.put(x, y, c);
            }
        }
    }
    pub fn disc(&mut self, cx: f64, cy: f64, r: f64, c: [u8; 3]) {
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if (dx * dx + dy * dy) as f64 <= r * r {
                    self.put(cx.round() as i64 + dx, cy.round() as i64 + dy, c);
                }
            }
        }
    }
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, width: f64, c: [u8; 3]) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.disc(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, width / 2.0, c);
        }
    }
}

/// A LiDAR scan drawn from above, robot at the centre facing up.
pub fn save_lidar(scan: &LidarScan, path: &Path) -> Result<(), WorldError> {
    let size = 400u32;
    let mut cv = Canvas::new(size, size, [255, 255, 255]);
    let scale = size as f64 / 2.0 / scan.range_max_m.min(8.0);
    let c = size as f64 / 2.0;
    for (i, r) in scan.ranges_m.iter().enumerate() {
        if !r.is_finite() {
            continue;
        }
        let a = i as f64 * scan.angle_increment_rad;
        // Robot frame: ahead = up, positive angles to the left.
        let (x, y) = (
            c - a.sin() * *r as f64 * scale,
            c - a.cos() * *r as f64 * scale,
        );
        cv.disc(x, y, 1.5, [200, 30, 30]);
    }
    cv.disc(c, c, 4.0, [30, 30, 200]);
    cv.line(c, c, c, c - 14.0, 2.0, [30, 30, 200]);
    save(path, cv.img)
}

/// A top-down map: rooms, walls, objects, the agent (arrow), an optional path and goal.
/// `px_per_m` sets the scale. North is −z (up).
pub fn top_down(
    world: &World,
    pose: Option<Pose>,
    path: &[[f64; 2]],
    goal: Option<[f64; 2]>,
    px_per_m: f64,
) -> image::RgbImage {
    let s = &world.scene;
    let fp = s.footprint;
    let margin = 0.5;
    let w = ((fp.width() + 2.0 * margin) * px_per_m).ceil() as u32;
    let h = ((fp.depth() + 2.0 * margin) * px_per_m).ceil() as u32;
    let mut cv = Canvas::new(w, h, [255, 255, 255]);
    let tx = |x: f64| (x - fp.min[0] + margin) * px_per_m;
    let ty = |z: f64| (z - fp.min[1] + margin) * px_per_m;
    for r in &s.rooms {
        cv.rect(
            tx(r.rect.min[0]),
            ty(r.rect.min[1]),
            tx(r.rect.max[0]),
            ty(r.rect.max[1]),
            r.floor_rgb,
        );
    }
    // Navigable space, lightly.
    let g = &world.nav.grid;
    for j in 0..g.nz {
        for i in 0..g.nx {
            if !g.is_free(i, j) {
                let c = g.centre(i, j);
                let (x, y) = (tx(c.x), ty(c.y));
                let px = cv
                    .img
                    .get_pixel_mut_checked(x as u32, y as u32)
                    .map(|p| p.0);
                if let Some(p) = px {
                    cv.put(
                        x as i64,
                        y as i64,
                        [p[0] / 2 + 60, p[1] / 2 + 60, p[2] / 2 + 60],
                    );
                }
            }
        }
    }
    for o in &s.objects {
        for p in &o.parts {
            let f = p.bounds.footprint();
            cv.rect(
                tx(f.min[0]),
                ty(f.min[1]),
                tx(f.max[0]) - 1.0,
                ty(f.max[1]) - 1.0,
                p.rgb,
            );
        }
    }
    for wall in &s.walls {
        let f = wall.footprint();
        cv.rect(
            tx(f.min[0]),
            ty(f.min[1]),
            tx(f.max[0]),
            ty(f.max[1]),
            [20, 20, 20],
        );
    }
    for win in path.windows(2) {
        cv.line(
            tx(win[0][0]),
            ty(win[0][1]),
            tx(win[1][0]),
            ty(win[1][1]),
            2.0,
            [230, 120, 0],
        );
    }
    if let Some(gp) = goal {
        cv.disc(tx(gp[0]), ty(gp[1]), 6.0, [0, 170, 0]);
    }
    if let Some(p) = pose {
        let (x, y) = (tx(p.position.x), ty(p.position.z));
        let f = p.forward();
        cv.disc(x, y, 5.0, [200, 0, 0]);
        cv.line(x, y, x + f.x * 14.0, y + f.z * 14.0, 3.0, [200, 0, 0]);
    }
    cv.img
}

pub fn save_top_down(img: image::RgbImage, path: &Path) -> Result<(), WorldError> {
    save(path, img)
}

/// Draw lines and discs given in world coordinates (x, z) onto a [`top_down`] image made with
/// the same `px_per_m`: for trajectories, topological maps, waypoints.
pub fn overlay(
    img: &mut image::RgbImage,
    world: &World,
    px_per_m: f64,
    lines: &[([f64; 2], [f64; 2], [u8; 3])],
    discs: &[([f64; 2], f64, [u8; 3])],
) {
    let fp = world.scene.footprint;
    let margin = 0.5;
    let tx = |x: f64| (x - fp.min[0] + margin) * px_per_m;
    let ty = |z: f64| (z - fp.min[1] + margin) * px_per_m;
    let mut cv = Canvas {
        img: std::mem::take(img),
    };
    for (a, b, c) in lines {
        cv.line(tx(a[0]), ty(a[1]), tx(b[0]), ty(b[1]), 2.0, *c);
    }
    for (p, r, c) in discs {
        cv.disc(tx(p[0]), ty(p[1]), *r, *c);
    }
    *img = cv.img;
}
