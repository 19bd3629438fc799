//! The visual encoder of the built-in default (paper Sec. RSMP b, `F_V`): a small CNN over
//! each view's RGB, area-averaged to `input_px`² (32 for the shipped checkpoint, which leaves
//! a lamp across the room two pixels wide; 64 for the patch CNN), trained on the built-in
//! world's renders with the labels the world gives for free — the room type seen at the
//! view's centre and the object categories in view (computed by `clash-train`, which knows
//! the world; this crate does not). Its 64-d output plus the view's depth pooled to 4×4 is the
//! raw view feature RSMP reads. For real data a CLIP-class encoder (user-supplied weights) or
//! precomputed feature files take its place through the same `view_dim`-wide features.

use crate::RsmpError;
use candle_core::{Device, Module, Result, Tensor};
use candle_nn::{conv2d, linear, Conv2d, Conv2dConfig, Linear, VarBuilder};
use clash_core::{Panorama, RgbImage};
use clash_nn::PatchConv;
use serde::{Deserialize, Serialize};

/// Side of the CNN input of checkpoints whose config does not name one.
pub const CNN_PX: usize = 32;
/// Side of the patch CNN's input.
pub const CNN_PX_DEFAULT: usize = 64;

fn legacy_input_px() -> usize {
    CNN_PX
}

/// The view CNN's layers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CnnArch {
    /// Three 3×3 convolutions (16/32/64 channels), each with ReLU and a 2×2 max-pool: the
    /// first checkpoints' CNN (configs without an `arch` field). candle 0.11's CPU conv2d
    /// backward made it take ~0.8 s a training step of 128 views at 32 px.
    #[default]
    Conv3x3,
    /// Three patch convolutions (kernel = stride 4, 2, 2; 48/96/96 channels; ReLU), each a
    /// reshape and a matmul (a 16× reduction: 64 px leave the 4×4 grid the 3×3 CNN left of
    /// 32 px), at gemm speed.
    Patch,
}

impl CnnArch {
    /// How much the layers shrink each side of the input.
    pub fn reduction(self) -> usize {
        match self {
            CnnArch::Conv3x3 => 8,
            CnnArch::Patch => 16,
        }
    }
}
/// Room classes: the 8 room types and "none" (outside every room).
pub const ROOM_CLASSES: usize = 9;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisualConfig {
    pub feature_dim: usize,
    pub depth_grid: usize,
    pub depth_max_m: f64,
    pub categories: usize,
    /// Side of the CNN's input (a multiple of [`CnnArch::reduction`]); 32 when the config is
    /// older than the field.
    #[serde(default = "legacy_input_px")]
    pub input_px: usize,
    #[serde(default)]
    pub arch: CnnArch,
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
            input_px: CNN_PX_DEFAULT,
            arch: CnnArch::Patch,
        }
    }

    /// The same sizes with another CNN input side.
    pub fn with_input_px(self, input_px: usize) -> Self {
        Self { input_px, ..self }
    }

    /// The same sizes with other CNN layers.
    pub fn with_arch(self, arch: CnnArch) -> Self {
        Self { arch, ..self }
    }

    /// Width of one view's raw feature (CNN output + pooled depth).
    pub fn view_dim(&self) -> usize {
        self.feature_dim + self.depth_grid * self.depth_grid
    }
}

/// Area-average an RGB image to `px²`, channels first, scaled to [0, 1].
pub fn downsample_rgb(img: &RgbImage, px: usize) -> std::result::Result<Vec<f32>, RsmpError> {
    let (w, h) = (img.width, img.height);
    if px == 0 || w < px || h < px || img.data.len() != w * h * 3 {
        return Err(RsmpError::Observation(format!(
            "RGB view {w}×{h} ({} bytes) is smaller than {px}×{px} or malformed",
            img.data.len()
        )));
    }
    let mut sums = vec![0f32; 3 * px * px];
    let mut counts = vec![0f32; px * px];
    for y in 0..h {
        let gy = y * px / h;
        for x in 0..w {
            let gx = x * px / w;
            let cell = gy * px + gx;
            let rgb = &img.data[(y * w + x) * 3..(y * w + x) * 3 + 3];
            for c in 0..3 {
                sums[c * px * px + cell] += rgb[c] as f32;
            }
            counts[cell] += 1.0;
        }
    }
    for c in 0..3 {
        for cell in 0..px * px {
            sums[c * px * px + cell] /= counts[cell].max(1.0) * 255.0;
        }
    }
    Ok(sums)
}

/// The view CNN ([`CnnArch`]) and a linear layer to the feature; two heads for pretraining
/// (room class, multi-label objects).
#[derive(Debug, Clone)]
pub struct ViewCnn {
    pub config: VisualConfig,
    layers: CnnLayers,
    fc: Linear,
    room_head: Linear,
    cat_head: Linear,
}

#[derive(Debug, Clone)]
enum CnnLayers {
    Conv3x3([Conv2d; 3]),
    Patch([PatchConv; 3]),
}

impl ViewCnn {
    pub fn new(config: VisualConfig, vb: VarBuilder) -> Result<Self> {
        let reduction = config.arch.reduction();
        if config.input_px == 0 || !config.input_px.is_multiple_of(reduction) {
            candle_core::bail!(
                "view CNN input_px {} must be a positive multiple of {reduction} for {:?}",
                config.input_px,
                config.arch
            );
        }
        let side = config.input_px / reduction;
        let (layers, channels) = match config.arch {
            CnnArch::Conv3x3 => {
                let cc = Conv2dConfig {
                    padding: 1,
                    ..Default::default()
                };
                (
                    CnnLayers::Conv3x3([
                        conv2d(3, 16, 3, cc, vb.pp("c1"))?,
                        conv2d(16, 32, 3, cc, vb.pp("c2"))?,
                        conv2d(32, 64, 3, cc, vb.pp("c3"))?,
                    ]),
                    64,
                )
            }
            CnnArch::Patch => (
                CnnLayers::Patch([
                    PatchConv::new(3, 48, 4, vb.pp("c1"))?,
                    PatchConv::new(48, 96, 2, vb.pp("c2"))?,
                    PatchConv::new(96, 96, 2, vb.pp("c3"))?,
                ]),
                96,
            ),
        };
        Ok(Self {
            config,
            layers,
            fc: linear(channels * side * side, config.feature_dim, vb.pp("fc"))?,
            room_head: linear(config.feature_dim, ROOM_CLASSES, vb.pp("room_head"))?,
            cat_head: linear(config.feature_dim, config.categories, vb.pp("cat_head"))?,
        })
    }

    /// `[N, 3, px, px]` (channels first) → `[N, feature_dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = (x - 0.5)?;
        let x = match &self.layers {
            CnnLayers::Conv3x3(c) => {
                let mut x = x;
                for conv in c {
                    x = conv.forward(&x)?.relu()?.max_pool2d(2)?;
                }
                x
            }
            CnnLayers::Patch(p) => {
                let mut x = x.permute((0, 2, 3, 1))?.contiguous()?;
                for layer in p {
                    x = layer.forward(&x)?;
                }
                x
            }
        };
        let x = x.flatten_from(1)?;
        self.fc.forward(&x)?.relu()
    }

    /// Room logits `[N, 9]` and object logits `[N, categories]`.
    pub fn heads(&self, feat: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((self.room_head.forward(feat)?, self.cat_head.forward(feat)?))
    }

    /// Raw view features of a panorama: `[views][view_dim]` row-major.
    pub fn panorama_features(&self, pano: &Panorama) -> std::result::Result<Vec<f32>, RsmpError> {
        let n = pano.views.len();
        let px = self.config.input_px;
        let mut pixels = Vec::with_capacity(n * 3 * px * px);
        for (k, v) in pano.views.iter().enumerate() {
            let rgb = v
                .rgb
                .as_ref()
                .ok_or_else(|| RsmpError::Observation(format!("view {k} has no RGB image")))?;
            pixels.extend(
                downsample_rgb(rgb, px)
                    .map_err(|e| RsmpError::Observation(format!("view {k}: {e}")))?,
            );
        }
        let x = Tensor::from_vec(pixels, (n, 3, px, px), &Device::Cpu)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::DType;
    use candle_nn::VarMap;

    fn features(cfg: VisualConfig) -> Result<Vec<usize>> {
        let vm = VarMap::new();
        let cnn = ViewCnn::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu))?;
        let px = cfg.input_px;
        let x = Tensor::zeros((2, 3, px, px), DType::F32, &Device::Cpu)?;
        Ok(cnn.forward(&x)?.dims().to_vec())
    }

    #[test]
    fn a_config_without_input_px_and_arch_is_the_first_checkpoints_cnn() {
        let cfg: VisualConfig = serde_json::from_str(
            r#"{"feature_dim": 64, "depth_grid": 4, "depth_max_m": 10.0, "categories": 25}"#,
        )
        .expect("old config");
        assert_eq!((cfg.input_px, cfg.arch), (32, CnnArch::Conv3x3));
        assert_eq!(features(cfg).expect("forward"), vec![2, 64]);
    }

    #[test]
    fn the_patch_cnn_reads_its_input_side_and_refuses_others() {
        let cfg = VisualConfig::with_categories(300);
        assert_eq!((cfg.input_px, cfg.arch), (CNN_PX_DEFAULT, CnnArch::Patch));
        assert_eq!(features(cfg).expect("forward"), vec![2, 64]);
        assert_eq!(
            features(cfg.with_input_px(32)).expect("forward"),
            vec![2, 64]
        );
        let err = features(cfg.with_input_px(40)).expect_err("40 is no multiple of 16");
        assert!(err.to_string().contains("multiple of 16"), "{err}");
    }

    #[test]
    fn downsampling_averages_each_cell_and_refuses_small_views() {
        // 4×4 image, left half black, right half white → 2×2: columns 0 and 1.
        let mut data = vec![0u8; 4 * 4 * 3];
        for y in 0..4 {
            for x in 2..4 {
                for c in 0..3 {
                    data[(y * 4 + x) * 3 + c] = 255;
                }
            }
        }
        let img = RgbImage {
            width: 4,
            height: 4,
            data,
        };
        let out = downsample_rgb(&img, 2).expect("downsample");
        assert_eq!(&out[0..4], &[0.0, 1.0, 0.0, 1.0]);
        assert!(downsample_rgb(&img, 8).is_err());
    }
}
