//! The panoramic visual prompt, checked pixel by pixel on a synthetic panorama whose views
//! each have one flat colour, so every column's source view is known independently.

use clash_core::observation::View;
use clash_core::{Panorama, RgbImage};
use clash_rlmr::pvp::{draw_pvp, encode_png, marker_pixel, stitch, Marker, PvpConfig};

/// View `i` filled with a colour that encodes `i` (the red channel is 20·i + 10).
fn coloured_panorama(n: usize, size: usize) -> Panorama {
    let views = (0..n)
        .map(|i| {
            let mut rgb = RgbImage::new(size, size);
            for px in rgb.data.chunks_mut(3) {
                px.copy_from_slice(&[(20 * i + 10) as u8, 100, 60]);
            }
            View {
                heading_rad: -(i as f64) * std::f64::consts::TAU / n as f64,
                rgb: Some(rgb),
                depth: None,
            }
        })
        .collect();
    Panorama { views }
}

fn view_of(img: &RgbImage, x: usize, y: usize) -> usize {
    ((img.pixel(x, y)[0] as usize) - 10) / 20
}

#[test]
fn stitched_columns_come_from_the_view_that_looks_there() {
    let pano = coloured_panorama(12, 32);
    let w = 1200;
    let img = stitch(&pano, 90.0, w).expect("stitch");
    // 90° horizontal, 90° vertical field of view: the equirect is a quarter as tall as wide.
    assert_eq!(img.height, 300);
    let y = img.height / 2;
    // Centre = heading (view 0); view i looks i·30° to the right, so it sits i·W/12 right
    // of the centre; the left edge (x = 0) is straight behind (view 6).
    for i in 0..12 {
        let x = (w / 2 + i * w / 12) % w;
        assert_eq!(view_of(&img, x, y), i, "column {x}");
    }
    assert_eq!(view_of(&img, 0, y), 6);
    // A view covers ±15° around its centre: 50 columns either side at 1200 px.
    assert_eq!(view_of(&img, w / 2 + 49, y), 0);
    assert_eq!(view_of(&img, w / 2 + 51, y), 1);
    assert_eq!(view_of(&img, w / 2 - 51, y), 11);
}

#[test]
fn stitching_rejects_missing_and_mismatched_views() {
    let mut pano = coloured_panorama(12, 32);
    pano.views[3].rgb = None;
    let e = stitch(&pano, 90.0, 400).expect_err("must be rejected");
    assert!(e.to_string().contains("view 3"), "{e}");
    let mut pano = coloured_panorama(12, 32);
    pano.views[5].rgb = Some(RgbImage::new(16, 16));
    let e = stitch(&pano, 90.0, 400).expect_err("must be rejected");
    assert!(e.to_string().contains("view 5"), "{e}");
    assert!(stitch(&Panorama { views: vec![] }, 90.0, 400).is_err());
}

#[test]
fn marker_geometry_follows_the_official_projection() {
    let (w, h) = (1000, 250);
    // Straight ahead at 0 m: bottom centre; 10 m (or more) is the top row.
    assert_eq!(marker_pixel(0.0, 0.0, w, h, 10.0), (500.0, 249.0));
    assert_eq!(marker_pixel(0.0, 10.0, w, h, 10.0).1, 0.0);
    assert_eq!(marker_pixel(0.0, 25.0, w, h, 10.0).1, 0.0);
    // Headings are counter-clockwise: +90° (left) is a quarter width left of the centre.
    let (x, y) = marker_pixel(std::f64::consts::FRAC_PI_2, 5.0, w, h, 10.0);
    assert!((x - 250.0).abs() < 1e-9 && (y - 125.0).abs() < 1e-9);
    let (x, _) = marker_pixel(-std::f64::consts::FRAC_PI_2, 5.0, w, h, 10.0);
    assert!((x - 750.0).abs() < 1e-9);
    // Straight behind wraps to the left edge, never past the right one.
    let (x, _) = marker_pixel(std::f64::consts::PI, 5.0, w, h, 10.0);
    assert!(x < 1.0 || x >= w as f64 - 1.0, "{x}");
    assert!(x <= w as f64 - 1.0);
}

#[test]
fn prompt_image_has_rear_mask_front_lines_markers_and_labels() {
    let pano = coloured_panorama(12, 32);
    let w = 1200;
    let base = stitch(&pano, 90.0, w).expect("stitch");
    let cfg = PvpConfig::default();
    let markers = vec![
        Marker {
            id: "g1".into(),
            heading_rad: std::f64::consts::FRAC_PI_4,
            distance_m: 5.0,
        },
        Marker {
            id: "g12".into(),
            heading_rad: -1.0,
            distance_m: 2.0,
        },
    ];
    let img = draw_pvp(&base, &markers, &cfg);
    assert_eq!((img.width, img.height), (base.width, base.height));
    let h = img.height;
    // Rear mask: white at alpha 0.5 over the outer W/8 on each side, nothing in between.
    for &x in &[0, 10, w / 8 - 1, w - w / 8 + 2, w - 1] {
        let (a, b) = (base.pixel(x, 20), img.pixel(x, 20));
        for c in 0..3 {
            let want = (a[c] as f32 * 0.5 + 127.5).round() as u8;
            assert_eq!(b[c], want, "rear mask at column {x}");
        }
    }
    assert_eq!(img.pixel(w / 8 + 30, 20), base.pixel(w / 8 + 30, 20));
    // Green front lines at W/8 and 7W/8.
    assert_eq!(img.pixel(w / 8, h / 2), [0, 200, 0]);
    assert_eq!(img.pixel(7 * w / 8, h / 2), [0, 200, 0]);
    // Heading arrow at the bottom centre.
    assert_eq!(img.pixel(w / 2, h - 1), [0, 200, 0]);
    // Each marker is a red disc at its projected pixel, with a label box above and to its
    // right that has dark glyph pixels on a whitened background.
    for m in &markers {
        let (x, y) = marker_pixel(m.heading_rad, m.distance_m, w, h, cfg.max_distance_m);
        assert_eq!(img.pixel(x as usize, y as usize), [220, 0, 0], "{}", m.id);
        let (bx, by) = (
            (x + cfg.marker_radius_px) as usize,
            (y - 8.0 - 16.0) as usize,
        );
        let mut dark = 0;
        let mut light = 0;
        for yy in by..by + 18 {
            for xx in bx..bx + 24 {
                let p = img.pixel(xx, yy);
                let lum = p.iter().map(|&v| v as u32).sum::<u32>() / 3;
                if lum < 40 {
                    dark += 1;
                } else if lum > 120 {
                    light += 1;
                }
            }
        }
        assert!(dark > 15, "label {} has {dark} glyph pixels", m.id);
        assert!(light > 100, "label {} box has {light} light pixels", m.id);
    }
    // Away from every drawing the panorama is untouched.
    assert_eq!(img.pixel(w / 2 + 200, 10), base.pixel(w / 2 + 200, 10));
    // It encodes as a PNG that decodes back to the same pixels.
    let png = encode_png(&img).expect("png");
    assert_eq!(&png[1..4], b"PNG");
    let back = image::load_from_memory(&png).expect("decode").to_rgb8();
    assert_eq!(back.as_raw(), &img.data);
}
