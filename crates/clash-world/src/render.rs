//! Ray-cast rendering of the 3-D scene: pinhole RGB-D views, the equirectangular panorama,
//! the planar LiDAR scan and a top-down map.
//!
//! Every surface is vertical-sided: walls and furniture are axis-aligned boxes between a
//! floor and a ceiling. For a level camera all pixels of an image column share one horizontal
//! direction, so each column is intersected with the boxes once in 2-D (sorted entry
//! distances), and each pixel only walks that short list with its own vertical slope. This is
//! exact ray casting at a fraction of the per-pixel cost.

use crate::nav::ray_aabb;
use crate::scene::{FloorPattern, Scene, WallPattern};
use clash_core::observation::{DepthImage, RgbImage};
use glam::DVec2;

/// A box as the renderer sees it.
#[derive(Debug, Clone, Copy)]
struct RBox {
    min: [f64; 3],
    max: [f64; 3],
    rgb: [f32; 3],
    /// Walls take their colour from the room they are seen from.
    wall: bool,
}

/// Scene data laid out for ray casting.
#[derive(Debug, Clone)]
pub struct Renderer {
    boxes: Vec<RBox>,
    ceiling_y: f64,
    /// Room lookup grid (0.1 m): room index or u16::MAX.
    room_grid: Vec<u16>,
    room_origin: [f64; 2],
    room_nx: usize,
    room_nz: usize,
    rooms: Vec<RoomLook>,
}

#[derive(Debug, Clone, Copy)]
struct RoomLook {
    floor: [f32; 3],
    floor2: [f32; 3],
    pattern: FloorPattern,
    wall: [f32; 3],
    wall_pattern: WallPattern,
}

/// One intersection of a column's horizontal ray with a box.
#[derive(Debug, Clone, Copy)]
struct Span {
    s_in: f64,
    s_out: f64,
    /// 0: entered through an x face, 1: through a z face.
    face: u8,
    k: u32,
}

/// What a ray hit.
#[derive(Debug, Clone, Copy)]
enum Hit {
    Floor,
    Ceiling,
    Side(u32, u8),
    Top(u32),
    Bottom(u32),
    Nothing,
}

fn to_f(rgb: [u8; 3]) -> [f32; 3] {
    [
        rgb[0] as f32 / 255.0,
        rgb[1] as f32 / 255.0,
        rgb[2] as f32 / 255.0,
    ]
}

fn hash2(i: i64, j: i64) -> f32 {
    let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h & 0xFFFF) as f32 / 65535.0
}

impl Renderer {
    pub fn new(scene: &Scene) -> Self {
        let mut boxes: Vec<RBox> = scene
            .walls
            .iter()
            .map(|w| RBox {
                min: w.min,
                max: w.max,
                rgb: [0.9; 3],
                wall: true,
            })
            .collect();
        for o in &scene.objects {
            for p in &o.parts {
                boxes.push(RBox {
                    min: p.bounds.min,
                    max: p.bounds.max,
                    rgb: to_f(p.rgb),
                    wall: false,
                });
            }
        }
        let res = 0.1;
        let fp = scene.footprint;
        let room_nx = (fp.width() / res).ceil() as usize + 1;
        let room_nz = (fp.depth() / res).ceil() as usize + 1;
        let mut room_grid = vec![u16::MAX; room_nx * room_nz];
        for j in 0..room_nz {
            for i in 0..room_nx {
                let p = [
                    fp.min[0] + (i as f64 + 0.5) * res,
                    fp.min[1] + (j as f64 + 0.5) * res,
                ];
                if let Some(r) = scene.room_at(p) {
                    room_grid[j * room_nx + i] = r.id as u16;
                }
            }
        }
        let rooms = scene
            .rooms
            .iter()
            .map(|r| RoomLook {
                floor: to_f(r.floor_rgb),
                floor2: to_f(r.floor_rgb2),
                pattern: r.floor_pattern,
                wall: to_f(r.wall_rgb),
                wall_pattern: r.wall_pattern,
            })
            .collect();
        Self {
            boxes,
            ceiling_y: scene.ceiling_height_m,
            room_grid,
            room_origin: fp.min,
            room_nx,
            room_nz,
            rooms,
        }
    }

    fn room_at(&self, x: f64, z: f64) -> Option<&RoomLook> {
        let i = ((x - self.room_origin[0]) / 0.1).floor();
        let j = ((z - self.room_origin[1]) / 0.1).floor();
        if i < 0.0 || j < 0.0 || i as usize >= self.room_nx || j as usize >= self.room_nz {
            return None;
        }
        let r = self.room_grid[j as usize * self.room_nx + i as usize];
        self.rooms.get(r as usize)
    }

    /// The sorted spans of a horizontal ray from `o` along unit `dir` up to `max_s`.
    /// Indices of the boxes a view looking along `fwd` with half field of view `half_rad` can
    /// see: their footprint's angular extent from `o` overlaps the view's (boxes around the
    /// camera are always kept). Culling once per view saves most slab tests per column.
    fn view_boxes(&self, o: DVec2, fwd: DVec2, half_rad: f64) -> Vec<u32> {
        let right = DVec2::new(-fwd.y, fwd.x);
        let mut out = Vec::new();
        for (k, b) in self.boxes.iter().enumerate() {
            let (x0, x1, z0, z1) = (b.min[0], b.max[0], b.min[2], b.max[2]);
            if o.x >= x0 - 1e-6 && o.x <= x1 + 1e-6 && o.y >= z0 - 1e-6 && o.y <= z1 + 1e-6 {
                out.push(k as u32);
                continue;
            }
            // Angles of the corners relative to the view axis; a box that straddles the
            // direction behind the camera spans more than π and is kept.
            let mut lo = f64::INFINITY;
            let mut hi = f64::NEG_INFINITY;
            for c in [
                DVec2::new(x0, z0),
                DVec2::new(x1, z0),
                DVec2::new(x0, z1),
                DVec2::new(x1, z1),
            ] {
                let d = c - o;
                let a = d.dot(right).atan2(d.dot(fwd));
                lo = lo.min(a);
                hi = hi.max(a);
            }
            let straddles_back = hi - lo > std::f64::consts::PI;
            if straddles_back || (hi >= -half_rad - 1e-3 && lo <= half_rad + 1e-3) {
                out.push(k as u32);
            }
        }
        out
    }

    /// Every box index (for rays that can go anywhere, as the equirect panorama's).
    fn all_boxes(&self) -> Vec<u32> {
        (0..self.boxes.len() as u32).collect()
    }

    fn column_spans_of(
        &self,
        candidates: &[u32],
        o: DVec2,
        dir: DVec2,
        max_s: f64,
        spans: &mut Vec<Span>,
    ) {
        spans.clear();
        for &k in candidates {
            let b = &self.boxes[k as usize];
            // Slab test in 2-D; keep boxes the ray starts inside too (s_in < 0).
            let mut t0 = f64::NEG_INFINITY;
            let mut t1 = f64::INFINITY;
            let mut face = 0u8;
            let mut miss = false;
            for (axis, (oc, dc, lo, hi)) in [
                (o.x, dir.x, b.min[0], b.max[0]),
                (o.y, dir.y, b.min[2], b.max[2]),
            ]
            .into_iter()
            .enumerate()
            {
                if dc.abs() < 1e-12 {
                    if oc < lo || oc > hi {
                        miss = true;
                        break;
                    }
                } else {
                    let a = (lo - oc) / dc;
                    let c = (hi - oc) / dc;
                    let (near, far) = if a < c { (a, c) } else { (c, a) };
                    if near > t0 {
                        t0 = near;
                        face = axis as u8;
                    }
                    t1 = t1.min(far);
                }
            }
            if miss || t0 > t1 || t1 < 0.0 || t0 > max_s {
                continue;
            }
            spans.push(Span {
                s_in: t0,
                s_out: t1,
                face,
                k,
            });
        }
        spans.sort_by(|a, b| a.s_in.total_cmp(&b.s_in));
    }

    /// Trace one pixel: camera height `cy`, vertical slope `slope` (dy per metre of horizontal
    /// travel). Returns the hit and its horizontal distance.
    fn trace(&self, spans: &[Span], cy: f64, slope: f64) -> (Hit, f64) {
        let mut best_s = f64::INFINITY;
        let mut best = Hit::Nothing;
        if slope < -1e-12 {
            best_s = cy / -slope;
            best = Hit::Floor;
        } else if slope > 1e-12 {
            best_s = (self.ceiling_y - cy) / slope;
            best = Hit::Ceiling;
        }
        for sp in spans {
            if sp.s_in >= best_s {
                break;
            }
            let b = &self.boxes[sp.k as usize];
            let s_in = sp.s_in.max(0.0);
            let y_in = cy + slope * s_in;
            if sp.s_in >= 0.0 && y_in >= b.min[1] && y_in <= b.max[1] {
                best_s = s_in;
                best = Hit::Side(sp.k, sp.face);
                break;
            }
            if y_in > b.max[1] && slope < 0.0 {
                let s = (b.max[1] - cy) / slope;
                if s <= sp.s_out && s < best_s && s >= s_in {
                    best_s = s;
                    best = Hit::Top(sp.k);
                }
            } else if y_in < b.min[1] && slope > 0.0 {
                let s = (b.min[1] - cy) / slope;
                if s <= sp.s_out && s < best_s && s >= s_in {
                    best_s = s;
                    best = Hit::Bottom(sp.k);
                }
            }
        }
        (best, best_s)
    }

    fn shade(&self, hit: Hit, o: DVec2, dir: DVec2, cy: f64, slope: f64, s: f64) -> [f32; 3] {
        let x = o.x + dir.x * s;
        let z = o.y + dir.y * s;
        let y = cy + slope * s;
        let fog = 1.0 / (1.0 + 0.04 * s as f32);
        let c = match hit {
            Hit::Nothing => [0.0; 3],
            Hit::Ceiling => [0.93, 0.93, 0.92],
            Hit::Floor => match self.room_at(x, z) {
                None => [0.3, 0.3, 0.3],
                Some(r) => floor_colour(r, x, z),
            },
            Hit::Side(k, face) => {
                let b = &self.boxes[k as usize];
                let light = if face == 0 { 0.88 } else { 0.74 };
                if b.wall {
                    // The room the wall is seen from: step back towards the camera.
                    let back = 0.08;
                    let look = self.room_at(x - dir.x * back, z - dir.y * back);
                    let base = look
                        .map(|r| wall_colour(r, x, y, z, face))
                        .unwrap_or([0.8; 3]);
                    let skirting = y < 0.1;
                    let c = if skirting {
                        [base[0] * 0.6, base[1] * 0.6, base[2] * 0.6]
                    } else {
                        base
                    };
                    [c[0] * light, c[1] * light, c[2] * light]
                } else {
                    [b.rgb[0] * light, b.rgb[1] * light, b.rgb[2] * light]
                }
            }
            Hit::Top(k) => self.boxes[k as usize].rgb,
            Hit::Bottom(k) => {
                let c = self.boxes[k as usize].rgb;
                [c[0] * 0.5, c[1] * 0.5, c[2] * 0.5]
            }
        };
        [c[0] * fog, c[1] * fog, c[2] * fog]
    }

    /// Render one level pinhole view looking along `heading_rad` from `eye` (x, y, z).
    /// Either image may be skipped by passing size 0.
    pub fn render_view(
        &self,
        eye: [f64; 3],
        heading_rad: f64,
        hfov_deg: f64,
        rgb_size: usize,
        depth_size: usize,
        depth_range_m: (f64, f64),
    ) -> (Option<RgbImage>, Option<DepthImage>) {
        let o = DVec2::new(eye[0], eye[2]);
        let fwd = DVec2::new(-heading_rad.sin(), -heading_rad.cos());
        // Camera right = forward rotated clockwise seen from above.
        let right = DVec2::new(-fwd.y, fwd.x);
        let half = (hfov_deg.to_radians() / 2.0).tan();
        let mut spans = Vec::new();
        let max_s = 50.0;
        let visible = self.view_boxes(o, fwd, hfov_deg.to_radians() / 2.0);
        let rgb = (rgb_size > 0).then(|| {
            let mut img = RgbImage::new(rgb_size, rgb_size);
            let f = rgb_size as f64 / 2.0 / half;
            for u in 0..rgb_size {
                let xc = u as f64 + 0.5 - rgb_size as f64 / 2.0;
                let hn = (xc * xc + f * f).sqrt();
                let dir = (fwd * f + right * xc) / hn;
                self.column_spans_of(&visible, o, dir, max_s, &mut spans);
                for v in 0..rgb_size {
                    let yc = rgb_size as f64 / 2.0 - v as f64 - 0.5;
                    let slope = yc / hn;
                    let (hit, s) = self.trace(&spans, eye[1], slope);
                    let c = self.shade(hit, o, dir, eye[1], slope, s);
                    let i = (v * rgb_size + u) * 3;
                    img.data[i] = (c[0].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                    img.data[i + 1] = (c[1].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                    img.data[i + 2] = (c[2].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                }
            }
            img
        });
        let depth = (depth_size > 0).then(|| {
            let mut img = DepthImage::new(depth_size, depth_size);
            let f = depth_size as f64 / 2.0 / half;
            for u in 0..depth_size {
                let xc = u as f64 + 0.5 - depth_size as f64 / 2.0;
                let hn = (xc * xc + f * f).sqrt();
                let dir = (fwd * f + right * xc) / hn;
                self.column_spans_of(&visible, o, dir, max_s, &mut spans);
                // z-depth = horizontal distance · cos(angle off the optical axis).
                let cos = f / hn;
                for v in 0..depth_size {
                    let yc = depth_size as f64 / 2.0 - v as f64 - 0.5;
                    let (_, s) = self.trace(&spans, eye[1], yc / hn);
                    let d = (s * cos).clamp(depth_range_m.0, depth_range_m.1);
                    img.data_m[v * depth_size + u] = d as f32;
                }
            }
            img
        });
        (rgb, depth)
    }

    /// Equirectangular panorama centred on `heading_rad`: column x looks at heading
    /// `heading + π − 2π(x + ½)/W`, so the centre column looks straight ahead, the right half
    /// is to the agent's right and both edges are behind it; rows span elevation +90° (top)
    /// to −90° (bottom). Depth is the Euclidean range along each ray.
    pub fn render_equirect(
        &self,
        eye: [f64; 3],
        heading_rad: f64,
        width: usize,
        height: usize,
    ) -> (RgbImage, DepthImage) {
        let o = DVec2::new(eye[0], eye[2]);
        let mut rgb = RgbImage::new(width, height);
        let mut depth = DepthImage::new(width, height);
        let mut spans = Vec::new();
        let all = self.all_boxes();
        for u in 0..width {
            let h = heading_rad + std::f64::consts::PI
                - std::f64::consts::TAU * (u as f64 + 0.5) / width as f64;
            let dir = DVec2::new(-h.sin(), -h.cos());
            self.column_spans_of(&all, o, dir, 50.0, &mut spans);
            for v in 0..height {
                let elev = std::f64::consts::FRAC_PI_2
                    - std::f64::consts::PI * (v as f64 + 0.5) / height as f64;
                let slope = elev.tan();
                let (hit, s) = self.trace(&spans, eye[1], slope);
                let c = self.shade(hit, o, dir, eye[1], slope, s);
                let i = (v * width + u) * 3;
                for (dst, v) in rgb.data[i..i + 3].iter_mut().zip(c) {
                    *dst = (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
                }
                // Euclidean range along the ray.
                depth.data_m[v * width + u] = (s * (1.0 + slope * slope).sqrt()).min(1e3) as f32;
            }
        }
        (rgb, depth)
    }

    /// Planar scan at height `height_m`: ray `i` at heading `heading + i·2π/rays`. Ranges past
    /// `range_max` are infinite; below `range_min` are clamped up to it.
    pub fn lidar(
        &self,
        origin: [f64; 2],
        height_m: f64,
        heading_rad: f64,
        rays: usize,
        range_min: f64,
        range_max: f64,
    ) -> Vec<f32> {
        let o = DVec2::new(origin[0], origin[1]);
        (0..rays)
            .map(|i| {
                let h = heading_rad + std::f64::consts::TAU * i as f64 / rays as f64;
                let dir = DVec2::new(-h.sin(), -h.cos());
                let mut best = f64::INFINITY;
                for b in &self.boxes {
                    if b.min[1] > height_m || b.max[1] < height_m {
                        continue;
                    }
                    if let Some(t) = ray_aabb(o, dir, [b.min[0], b.min[2]], [b.max[0], b.max[2]]) {
                        best = best.min(t);
                    }
                }
                if best > range_max {
                    f32::INFINITY
                } else {
                    best.max(range_min) as f32
                }
            })
            .collect()
    }
}

fn floor_colour(r: &RoomLook, x: f64, z: f64) -> [f32; 3] {
    match r.pattern {
        FloorPattern::Planks => {
            let plank = (z / 0.15).floor() as i64;
            let seam = (z / 0.15).fract().abs() < 0.06;
            let along = ((x + hash2(plank, 7) as f64 * 3.0) / 1.2).floor() as i64;
            let t = 0.9 + 0.2 * hash2(plank, along);
            let c = if plank % 2 == 0 { r.floor } else { r.floor2 };
            let t = if seam { t * 0.7 } else { t };
            [c[0] * t, c[1] * t, c[2] * t]
        }
        FloorPattern::Checker => {
            let a = (x / 0.3).floor() as i64 + (z / 0.3).floor() as i64;
            if a.rem_euclid(2) == 0 {
                r.floor
            } else {
                r.floor2
            }
        }
        FloorPattern::Carpet => {
            let t = 0.93 + 0.1 * hash2((x / 0.03).floor() as i64, (z / 0.03).floor() as i64);
            [r.floor[0] * t, r.floor[1] * t, r.floor[2] * t]
        }
        FloorPattern::Tiles => {
            let gx = (x / 0.6).fract().abs();
            let gz = (z / 0.6).fract().abs();
            if gx < 0.03 || gz < 0.03 {
                r.floor2
            } else {
                r.floor
            }
        }
    }
}

fn wall_colour(r: &RoomLook, x: f64, y: f64, z: f64, face: u8) -> [f32; 3] {
    let along = if face == 0 { z } else { x };
    match r.wall_pattern {
        WallPattern::Plain => r.wall,
        WallPattern::Tiled => {
            if y < 1.4 && ((along / 0.2).fract().abs() < 0.06 || (y / 0.2).fract().abs() < 0.06) {
                [r.wall[0] * 0.75, r.wall[1] * 0.75, r.wall[2] * 0.75]
            } else {
                r.wall
            }
        }
        WallPattern::Striped => {
            if (along / 0.25).floor() as i64 % 2 == 0 {
                r.wall
            } else {
                [r.wall[0] * 0.85, r.wall[1] * 0.85, r.wall[2] * 0.85]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::house::{generate_house, HouseConfig};

    /// Culling boxes per view must not change a single depth value: compare against tracing
    /// every column through all boxes.
    #[test]
    fn view_culling_is_exact() {
        let scene = generate_house("c", 5, &HouseConfig::default());
        let r = Renderer::new(&scene);
        let c = scene.rooms[0].rect.center();
        let eye = [c[0], 1.25, c[1]];
        for heading in [0.0f64, 0.7, 2.0, -2.5] {
            let size = 64;
            let (_, depth) = r.render_view(eye, heading, 90.0, 0, size, (0.0, 10.0));
            let depth = depth.expect("depth");
            let o = DVec2::new(eye[0], eye[2]);
            let fwd = DVec2::new(-heading.sin(), -heading.cos());
            let right = DVec2::new(-fwd.y, fwd.x);
            let f = size as f64 / 2.0;
            let mut spans = Vec::new();
            let all = r.all_boxes();
            for u in 0..size {
                let xc = u as f64 + 0.5 - size as f64 / 2.0;
                let hn = (xc * xc + f * f).sqrt();
                let dir = (fwd * f + right * xc) / hn;
                r.column_spans_of(&all, o, dir, 50.0, &mut spans);
                for v in 0..size {
                    let yc = size as f64 / 2.0 - v as f64 - 0.5;
                    let (_, s) = r.trace(&spans, eye[1], yc / hn);
                    let want = (s * f / hn).clamp(0.0, 10.0) as f32;
                    assert_eq!(depth.at(u, v), want, "heading {heading}, pixel {u},{v}");
                }
            }
        }
    }
}
