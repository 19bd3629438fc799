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
