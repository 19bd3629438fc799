//! The panoramic visual prompt (paper Sec. PVP; CLASH's [`visual_pano.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/common/visual_pano.py)): an
//! equirectangular panorama stitched from the 12 views with the current heading at the
//! centre, each candidate drawn at its pixel with its id, the rear 90° washed out, the front
//! region outlined and a heading arrow.
//!
//! Geometry (official code): `x = (heading offset / 360°)·W`, wrapped, with the heading at
//! the centre and the agent's right to the right; `y = (1 − distance / 10 m)·H`. Rear mask:
//! white blended at 0.5 over the outer `W/8` on each side; green 2-px lines at `W/8` and
//! `7W/8`. Markers: red filled circle of radius 8 and the id on a white box at alpha 0.6.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont};
use clash_core::{Panorama, RgbImage};

/// DejaVu Sans Bold, shipped with its licence (`assets/fonts/LICENSE-DejaVu.txt`); system
/// fonts are never read.
pub const FONT_TTF: &[u8] = include_bytes!("../assets/fonts/DejaVuSans-Bold.ttf");

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PvpConfig {
    /// Output width; the height follows the views' vertical field of view.
    pub width_px: usize,
    /// Distance mapped to the top row (official: 10 m).
    pub max_distance_m: f64,
    pub rear_mask_alpha: f32,
    pub marker_radius_px: f64,
    pub label_px: f32,
    pub label_alpha: f32,
}

impl Default for PvpConfig {
    fn default() -> Self {
        Self {
            width_px: 1024,
            max_distance_m: 10.0,
            rear_mask_alpha: 0.5,
            marker_radius_px: 8.0,
            label_px: 16.0,
            label_alpha: 0.6,
        }
    }
}

/// One node to draw: relative heading (CCW positive, radians) and distance.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub id: String,
    pub heading_rad: f64,
    pub distance_m: f64,
}

/// Where a marker lands: `x = (0.5 − heading/2π)·W` (wrapped; left of centre is left of the
/// agent), `y = (1 − d / d_max)·H`, clamped into the image.
pub fn marker_pixel(
    heading_rad: f64,
    distance_m: f64,
    w: usize,
    h: usize,
    max_d: f64,
) -> (f64, f64) {
    let x = (0.5 - heading_rad / std::f64::consts::TAU).rem_euclid(1.0) * w as f64;
    let y = (1.0 - (distance_m / max_d).clamp(0.0, 1.0)) * h as f64;
    (x.min(w as f64 - 1.0), y.clamp(0.0, h as f64 - 1.0))
}

/// Why a panorama cannot be stitched.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StitchError {
    #[error("panorama has no views")]
    NoViews,
    #[error("view {view} has no RGB image")]
    NoRgb { view: usize },
    #[error("view {view} is {}×{}, view 0 is {}×{}", .size[0], .size[1], .first[0], .first[1])]
    Mismatch {
        view: usize,
        size: [usize; 2],
        first: [usize; 2],
    },
}

/// Stitch the views into an equirectangular image centred on the agent's heading. Each
/// column looks at heading offset `φ = π − 2π(x + ½)/W`; it samples the view whose centre is
/// nearest, through that view's pinhole, over the views' vertical field of view.
pub fn stitch(pano: &Panorama, hfov_deg: f64, width: usize) -> Result<RgbImage, StitchError> {
    let n = pano.views.len();
    if n == 0 {
        return Err(StitchError::NoViews);
    }
    let first = pano.views[0]
        .rgb
        .as_ref()
        .ok_or(StitchError::NoRgb { view: 0 })?;
    let (vw, vh) = (first.width, first.height);
    let tan_h = (hfov_deg.to_radians() / 2.0).tan();
    let tan_v = tan_h * vh as f64 / vw as f64;
    // Rows span the vertical field of view at the centre column (elevation ±atan(tan_v)).
    let height = ((width as f64) * 2.0 * tan_v.atan() / std::f64::consts::TAU).round() as usize;
    let mut out = RgbImage::new(width, height.max(1));
    let step = std::f64::consts::TAU / n as f64;
    for (k, v) in pano.views.iter().enumerate() {
        let rgb = v.rgb.as_ref().ok_or(StitchError::NoRgb { view: k })?;
        if rgb.width != vw || rgb.height != vh {
            return Err(StitchError::Mismatch {
                view: k,
                size: [rgb.width, rgb.height],
                first: [vw, vh],
            });
        }
    }
    for x in 0..width {
        let phi = std::f64::consts::PI - std::f64::consts::TAU * (x as f64 + 0.5) / width as f64;
        // View i looks at relative heading −i·step.
        let i = ((-phi / step).round().rem_euclid(n as f64) as usize) % n;
        let rel = clash_core::wrap_angle_rad(phi + i as f64 * step);
        let img = pano.views[i]
            .rgb
            .as_ref()
            .ok_or(StitchError::NoRgb { view: i })?;
        let u = (0.5 - rel.tan() / (2.0 * tan_h)) * vw as f64;
        let cu = (u.max(0.0) as usize).min(vw - 1);
        for y in 0..out.height {
            let elev = tan_v.atan() * (1.0 - 2.0 * (y as f64 + 0.5) / out.height as f64);
            // Along this column's ray the image-plane height is tan(elev)/cos(rel).
            let t = elev.tan() / rel.cos();
            let vpix = (0.5 - t / (2.0 * tan_v)) * vh as f64;
            let cv = (vpix.max(0.0) as usize).min(vh - 1);
            let p = img.pixel(cu, cv);
            let o = (y * width + x) * 3;
            out.data[o..o + 3].copy_from_slice(&p);
        }
    }
    Ok(out)
}

fn blend(img: &mut RgbImage, x: usize, y: usize, c: [u8; 3], a: f32) {
    if x >= img.width || y >= img.height {
        return;
    }
    let o = (y * img.width + x) * 3;
    for (dst, src) in img.data[o..o + 3].iter_mut().zip(c) {
        let v = *dst as f32 * (1.0 - a) + src as f32 * a;
        *dst = v.round().clamp(0.0, 255.0) as u8;
    }
}

fn disc(img: &mut RgbImage, cx: f64, cy: f64, r: f64, c: [u8; 3]) {
    let (x0, x1) = ((cx - r).floor().max(0.0) as usize, (cx + r).ceil() as usize);
    let (y0, y1) = ((cy - r).floor().max(0.0) as usize, (cy + r).ceil() as usize);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
            if dx * dx + dy * dy <= r * r {
                blend(img, x, y, c, 1.0);
            }
        }
    }
}

fn vline(img: &mut RgbImage, x: usize, width: usize, c: [u8; 3]) {
    for y in 0..img.height {
        for dx in 0..width {
            blend(img, x + dx, y, c, 1.0);
        }
    }
}

/// Draw `text` with its top-left at (x, y), over a white box at `box_alpha`.
pub fn label(img: &mut RgbImage, text: &str, x: f64, y: f64, px: f32, box_alpha: f32) {
    let Ok(font) = FontRef::try_from_slice(FONT_TTF) else {
        return;
    };
    let scaled = font.as_scaled(PxScale::from(px));
    let width: f32 = text
        .chars()
        .map(|c| scaled.h_advance(font.glyph_id(c)))
        .sum();
    let h = scaled.ascent() - scaled.descent();
    for yy in 0..(h.ceil() as usize + 2) {
        for xx in 0..(width.ceil() as usize + 4) {
            blend(
                img,
                (x as usize) + xx,
                (y as usize) + yy,
                [255, 255, 255],
                box_alpha,
            );
        }
    }
    let mut caret = x as f32 + 2.0;
    for c in text.chars() {
        let id = font.glyph_id(c);
        let glyph = id.with_scale_and_position(
            PxScale::from(px),
            ab_glyph::point(caret, y as f32 + 1.0 + scaled.ascent()),
        );
        caret += scaled.h_advance(id);
        if let Some(outline) = font.outline_glyph(glyph) {
            let b = outline.px_bounds();
            outline.draw(|gx, gy, cov| {
                let px_x = b.min.x as i64 + gx as i64;
                let px_y = b.min.y as i64 + gy as i64;
                if px_x >= 0 && px_y >= 0 {
                    blend(img, px_x as usize, px_y as usize, [0, 0, 0], cov);
                }
            });
        }
    }
}

/// The whole prompt image.
pub fn draw_pvp(pano_equirect: &RgbImage, markers: &[Marker], cfg: &PvpConfig) -> RgbImage {
    let mut img = pano_equirect.clone();
    let (w, h) = (img.width, img.height);
    // Rear 90°: the outer W/8 on each side.
    let strip = w / 8;
    for y in 0..h {
        for x in (0..strip).chain(w - strip..w) {
            blend(&mut img, x, y, [255, 255, 255], cfg.rear_mask_alpha);
        }
    }
    let green = [0, 200, 0];
    vline(&mut img, strip, 2, green);
    vline(&mut img, 7 * w / 8, 2, green);
    // Heading arrow at the bottom centre: a 3-px shaft of H/6 and an 8-row head.
    let cx = w / 2;
    let shaft = (h / 6).max(4);
    for k in 0..shaft {
        for dx in 0..3 {
            blend(&mut img, (cx + dx).saturating_sub(1), h - 1 - k, green, 1.0);
        }
    }
    for t in 0..8usize {
        let yy = h.saturating_sub(shaft + 8) + t;
        for dx in 0..(2 * t + 1) {
            blend(&mut img, (cx + dx).saturating_sub(t), yy, green, 1.0);
        }
    }
    for m in markers {
        let (x, y) = marker_pixel(m.heading_rad, m.distance_m, w, h, cfg.max_distance_m);
        disc(&mut img, x, y, cfg.marker_radius_px, [220, 0, 0]);
        label(
            &mut img,
            &m.id,
            x + cfg.marker_radius_px,
            (y - cfg.marker_radius_px - cfg.label_px as f64).max(0.0),
            cfg.label_px,
            cfg.label_alpha,
        );
    }
    img
}

/// PNG bytes of an image (what the chat request carries as a data URL).
pub fn encode_png(img: &RgbImage) -> Result<Vec<u8>, EncodeError> {
    let buf = image::RgbImage::from_raw(img.width as u32, img.height as u32, img.data.clone())
        .ok_or(EncodeError::Size {
            width: img.width,
            height: img.height,
            bytes: img.data.len(),
        })?;
    let mut out = std::io::Cursor::new(Vec::new());
    buf.write_to(&mut out, image::ImageFormat::Png)
        .map_err(EncodeError::Png)?;
    Ok(out.into_inner())
}

/// Why an image cannot be encoded.
#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error("image buffer of {bytes} bytes does not match its size {width}×{height}")]
    Size {
        width: usize,
        height: usize,
        bytes: usize,
    },
    #[error("PNG encoding: {0}")]
    Png(#[source] image::ImageError),
}
