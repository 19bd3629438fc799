//! The visual encoder of the built-in default (paper Sec. RSMP b, `F_V`): a small CNN over
//! each view's RGB, area-averaged to 32×32, trained on the built-in world's renders with the
//! labels the world gives for free — the room type seen at the view's centre and the object
//! categories in view (computed by `clash-train`, which knows the world; this crate does not). Its 64-d output plus the view's depth pooled to 4×4 is the raw view
//! feature RSMP reads. For real data a CLIP-class encoder (user-supplied weights) or
//! precomputed feature files take its place through the same `view_dim`-wide features.

use crate::RsmpError;
use candle_core::{Device, Module, Result, Tensor};
use candle_nn::{conv2d, linear, Conv2d, Conv2dConfig, Linear, VarBuilder};
use clash_core::{Panorama, RgbImage};
use serde::{Deserialize, Serialize};

/// Side of the CNN input.
pub const CNN_PX: usize = 32;
/// Room classes: the 8 room types and "none" (outside every room).
pub const ROOM_CLASSES: usize = 9;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisualConfig {
    pub feature_dim: usize,
    pub depth_grid: usize,
    pub depth_max_m: f64,
    pub categories: usize,
}

impl VisualConfig {
    /// The built-in default's sizes, with a category head of `categories` outputs (the
    /// object categories of the world the CNN is trained on; the planner itself never reads
    /// them, so it loads on any environment).
    pub fn with_categories(categories: usize) -> Self {
        Self {
            feature_dim: 64,
            depth_grid: 4,
            depth_max_m: 10.0,
            categories,
        }
    }

    /// Width of one view's raw feature (CNN output + pooled depth).
    pub fn view_dim(&self) -> usize {
        self.feature_dim + self.depth_grid * self.depth_grid
    }
}

/// Area-average an RGB image to `CNN_PX²`, channels first, scaled to [0, 1].
pub fn downsample_rgb(img: &RgbImage) -> std::result::Result<Vec<f32>, RsmpError> {
    let (w, h) = (img.width, img.height);
    if w < CNN_PX || h < CNN_PX || img.data.len() != w * h * 3 {
        return Err(RsmpError::Observation(format!(
            "RGB view {w}×{h} ({} bytes) is smaller than {CNN_PX}×{CNN_PX} or malformed",
            img.data.len()
        )));
    }
    let mut sums = vec![0f32; 3 * CNN_PX * CNN_PX];
    let mut counts = vec![0f32; CNN_PX * CNN_PX];
    for y in 0..h {
        let gy = y * CNN_PX / h;
        for x in 0..w {
            let gx = x * CNN_PX / w;
            let cell = gy * CNN_PX + gx;
            let px = &img.data[(y * w + x) * 3..(y * w + x) * 3 + 3];
            for c in 0..3 {
                sums[c * CNN_PX * CNN_PX + cell] += px[c] as f32;
            }
            counts[cell] += 1.0;
        }
    }
    for c in 0..3 {
        for cell in 0..CNN_PX * CNN_PX {
            sums[c * CNN_PX * CNN_PX + cell] /= counts[cell].max(1.0) * 255.0;
        }
    }
    Ok(sums)
}

/// Three conv blocks (3→16→32→64, 3×3, ReLU, 2×2 max-pool) and a linear layer to the feature;
/// two heads for pretraining (room class, multi-label categories).
#[derive(Debug, Clone)]
pub struct ViewCnn {
    pub config: VisualConfig,
    c1: Conv2d,
    c2: Conv2d,
    c3: Conv2d,
    fc: Linear,
    room_head: Linear,
    cat_head: Linear,
}

impl ViewCnn {
    pub fn new(config: VisualConfig, vb: VarBuilder) -> Result<Self> {
        let cc = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        Ok(Self {
            config,
            c1: conv2d(3, 16, 3, cc, vb.pp("c1"))?,
            c2: conv2d(16, 32, 3, cc, vb.pp("c2"))?,
            c3: conv2d(32, 64, 3, cc, vb.pp("c3"))?,
            fc: linear(64 * 4 * 4, config.feature_dim, vb.pp("fc"))?,
            room_head: linear(config.feature_dim, ROOM_CLASSES, vb.pp("room_head"))?,
            cat_head: linear(config.feature_dim, config.categories, vb.pp("cat_head"))?,
        })
    }

    /// `[N, 3, 32, 32]` → `[N, feature_dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = (x - 0.5)?;
        let x = self.c1.forward(&x)?.relu()?.max_pool2d(2)?;
        let x = self.c2.forward(&x)?.relu()?.max_pool2d(2)?;
        let x = self.c3.forward(&x)?.relu()?.max_pool2d(2)?;
        let x = x.flatten_from(1)?;
        self.fc.forward(&x)?.relu()
    }

    /// Room logits `[N, 9]` and category logits `[N, categories]`.
    pub fn heads(&self, feat: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((self.room_head.forward(feat)?, self.cat_head.forward(feat)?))
    }

    /// Raw view features of a panorama: `[views][view_dim]` row-major.
    pub fn panorama_features(&self, pano: &Panorama) -> std::result::Result<Vec<f32>, RsmpError> {
        let n = pano.views.len();
        let mut pixels = Vec::with_capacity(n * 3 * CNN_PX * CNN_PX);
        for (k, v) in pano.views.iter().enumerate() {
            let rgb = v
                .rgb
                .as_ref()
                .ok_or_else(|| RsmpError::Observation(format!("view {k} has no RGB image")))?;
            pixels.extend(
                downsample_rgb(rgb)
                    .map_err(|e| RsmpError::Observation(format!("view {k}: {e}")))?,
            );
        }
        let x = Tensor::from_vec(pixels, (n, 3, CNN_PX, CNN_PX), &Device::Cpu)?;
        let feat = self.forward(&x)?.to_vec2::<f32>()?;
        let g = self.config.depth_grid;
        let depth = clash_cwp::features::depth_features(pano, n, g, self.config.depth_max_m)
            .map_err(|e| RsmpError::Observation(e.to_string()))?;
        let mut out = Vec::with_capacity(n * self.config.view_dim());
        for (k, f) in feat.iter().enumerate() {
            out.extend_from_slice(f);
            out.extend_from_slice(&depth[k * g * g..(k + 1) * g * g]);
        }
        Ok(out)
    }
}

/// Binary cross-entropy with logits, mean over all entries.
pub fn bce_with_logits(logits: &Tensor, targets: &Tensor) -> Result<Tensor> {
    // max(x, 0) − x·t + log(1 + exp(−|x|))
    let relu = logits.relu()?;
    let xt = (logits * targets)?;
    let soft = ((logits.abs()?.neg()?.exp()? + 1.0)?).log()?;
    ((relu - xt)? + soft)?.mean_all()
}
