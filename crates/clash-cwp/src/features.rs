//! Depth features of a panorama: each view's depth average-pooled to a `g × g` grid and
//! divided by the depth range, so they are the same whatever the rendered resolution.

use crate::CwpError;
use clash_core::Panorama;

/// Row-major features [views][g·g].
pub fn depth_features(
    pano: &Panorama,
    views: usize,
    g: usize,
    depth_max_m: f64,
) -> Result<Vec<f32>, CwpError> {
    if pano.views.len() != views {
        return Err(CwpError::Observation(format!(
            "panorama has {} views, the model needs {views}",
            pano.views.len()
        )));
    }
    let mut out = Vec::with_capacity(views * g * g);
    for (k, v) in pano.views.iter().enumerate() {
        let d = v
            .depth
            .as_ref()
            .ok_or_else(|| CwpError::Observation(format!("view {k} has no depth image")))?;
        if d.width < g || d.height < g {
            return Err(CwpError::Observation(format!(
                "view {k}: depth {}×{} is smaller than the {g}×{g} grid",
                d.width, d.height
            )));
        }
        let mut sums = vec![0.0f64; g * g];
        let mut counts = vec![0usize; g * g];
        for y in 0..d.height {
            let gy = y * g / d.height;
            for x in 0..d.width {
                let gx = x * g / d.width;
                let val = d.data_m[y * d.width + x];
                // NaN depth (a broken sensor pixel) is left out of the average and counted as far.
                if val.is_finite() {
                    sums[gy * g + gx] += val as f64;
                    counts[gy * g + gx] += 1;
                }
            }
        }
        out.extend(sums.iter().zip(&counts).map(|(s, c)| {
            if *c > 0 {
                (s / *c as f64 / depth_max_m).clamp(0.0, 1.0) as f32
            } else {
                1.0
            }
        }));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clash_core::observation::{DepthImage, View};

    fn pano(n: usize, w: usize, fill: f32) -> Panorama {
        Panorama {
            views: (0..n)
                .map(|i| View {
                    heading_rad: i as f64,
                    rgb: None,
                    depth: Some(DepthImage {
                        width: w,
                        height: w,
                        data_m: vec![fill; w * w],
                    }),
                })
                .collect(),
        }
    }

    #[test]
    fn pooling_normalises_and_survives_nan_pixels() {
        let mut p = pano(12, 8, 5.0);
        // One NaN pixel is left out of its cell's mean; a cell of only NaN reads as far (1.0).
        if let Some(d) = p.views[0].depth.as_mut() {
            d.data_m[0] = f32::NAN;
            for y in 4..8 {
                for x in 4..8 {
                    d.data_m[y * 8 + x] = f32::NAN;
                }
            }
        }
        let f = depth_features(&p, 12, 2, 10.0).expect("features");
        assert_eq!(f.len(), 12 * 4);
        assert_eq!(&f[..4], &[0.5, 0.5, 0.5, 1.0]);
        assert!(f[4..].iter().all(|v| *v == 0.5));
    }

    #[test]
    fn wrong_panoramas_are_errors() {
        assert!(depth_features(&pano(11, 8, 1.0), 12, 2, 10.0).is_err());
        assert!(depth_features(&pano(12, 1, 1.0), 12, 2, 10.0).is_err());
        let mut p = pano(12, 8, 1.0);
        p.views[3].depth = None;
        let e = depth_features(&p, 12, 2, 10.0)
            .expect_err("no depth")
            .to_string();
        assert!(e.contains("view 3"), "{e}");
    }
}
