//! The CWP network: depth features → view transformer (±1 neighbour attention) → heatmap.

use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{linear, Linear, VarBuilder};
// Differentiable versions: candle-nn's fused layer norm and softmax have no backward pass.
use clash_nn::{layer_norm, LayerNorm};
use serde::{Deserialize, Serialize};

/// Sizes. `tiny` is trained on the built-in world; CWP's published model uses hidden 768,
/// 12 heads, 2 layers on ResNet depth features.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CwpConfig {
    pub views: usize,
    /// Depth images are average-pooled to `depth_grid × depth_grid` per view.
    pub depth_grid: usize,
    pub hidden: usize,
    pub heads: usize,
    pub layers: usize,
    pub intermediate: usize,
    /// Angle bins each view predicts (views × this = 120).
    pub angles_per_view: usize,
    pub distances: usize,
    /// Roll of the concatenated view outputs (CWP's HEATMAP_OFFSET).
    pub heatmap_offset: usize,
    /// Depth range used to normalise depths to [0, 1].
    pub depth_max_m: f64,
}

impl CwpConfig {
    pub fn tiny() -> Self {
        Self {
            views: 12,
            depth_grid: 16,
            hidden: 128,
            heads: 4,
            layers: 2,
            intermediate: 256,
            angles_per_view: 10,
            distances: 12,
            heatmap_offset: 5,
            depth_max_m: 10.0,
        }
    }
    /// Ranges and cross-checks, at load: a config that cannot run fails there, not in every
    /// episode.
    pub fn validate(&self) -> Result<(), String> {
        let panorama = clash_core::SensorConfig::default().num_views;
        if self.views != panorama {
            return Err(format!(
                "views {} but the agent's panorama has {panorama} views",
                self.views
            ));
        }
        if self.heads == 0 || !self.hidden.is_multiple_of(self.heads) {
            return Err(format!(
                "hidden {} must be a positive multiple of heads {}",
                self.hidden, self.heads
            ));
        }
        for (name, v) in [
            ("depth_grid", self.depth_grid),
            ("layers", self.layers),
            ("intermediate", self.intermediate),
            ("angles_per_view", self.angles_per_view),
            ("distances", self.distances),
        ] {
            if v == 0 {
                return Err(format!("{name} must be positive"));
            }
        }
        if self.heatmap_offset >= self.angles() {
            return Err(format!(
                "heatmap_offset {} must be below the {} angle bins",
                self.heatmap_offset,
                self.angles()
            ));
        }
        if !(self.depth_max_m.is_finite() && self.depth_max_m > 0.0) {
            return Err(format!(
                "depth_max_m {} must be a positive distance",
                self.depth_max_m
            ));
        }
        Ok(())
    }
    pub fn angles(&self) -> usize {
        self.views * self.angles_per_view
    }
    pub fn feature_len(&self) -> usize {
        self.depth_grid * self.depth_grid
    }
}

struct EncoderLayer {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    ln1: LayerNorm,
    ff1: Linear,
    ff2: Linear,
    ln2: LayerNorm,
    heads: usize,
}

impl EncoderLayer {
    fn new(cfg: &CwpConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let h = cfg.hidden;
        Ok(Self {
            q: linear(h, h, vb.pp("q"))?,
            k: linear(h, h, vb.pp("k"))?,
            v: linear(h, h, vb.pp("v"))?,
            o: linear(h, h, vb.pp("o"))?,
            ln1: layer_norm(h, 1e-5, vb.pp("ln1"))?,
            ff1: linear(h, cfg.intermediate, vb.pp("ff1"))?,
            ff2: linear(cfg.intermediate, h, vb.pp("ff2"))?,
            ln2: layer_norm(h, 1e-5, vb.pp("ln2"))?,
            heads: cfg.heads,
        })
    }

    /// Post-norm transformer layer (as BERT and CWP's encoder); `mask` [views, views] is 0
    /// where attention is allowed and −1e9 elsewhere.
    fn forward(&self, x: &Tensor, mask: &Tensor) -> candle_core::Result<Tensor> {
        let (b, n, h) = x.dims3()?;
        let d = h / self.heads;
        let split = |t: Tensor| -> candle_core::Result<Tensor> {
            t.reshape((b, n, self.heads, d))?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = split(self.q.forward(x)?)?;
        let k = split(self.k.forward(x)?)?;
        let v = split(self.v.forward(x)?)?;
        let scores = (q.matmul(&k.transpose(2, 3)?.contiguous()?)? / (d as f64).sqrt())?;
        let att = clash_nn::softmax_last_dim(&scores.broadcast_add(mask)?)?;
        let ctx = att
            .matmul(&v)?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, n, h))?;
        let x = self.ln1.forward(&(x + self.o.forward(&ctx)?)?)?;
        let ff = self.ff2.forward(&self.ff1.forward(&x)?.relu()?)?;
        self.ln2.forward(&(x + ff)?)
    }
}

/// The model. Weights live under `depth_proj`, `view_emb`, `layers.{i}.*`, `head1`, `head2`.
pub struct Cwp {
    pub config: CwpConfig,
    depth_proj: Linear,
    view_emb: Tensor,
    layers: Vec<EncoderLayer>,
    head1: Linear,
    head2: Linear,
    mask: Tensor,
}

impl Cwp {
    pub fn new(config: CwpConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let h = config.hidden;
        let depth_proj = linear(config.feature_len(), h, vb.pp("depth_proj"))?;
        let view_emb = vb.get_with_hints(
            (config.views, h),
            "view_emb",
            candle_nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        )?;
        let layers = (0..config.layers)
            .map(|i| EncoderLayer::new(&config, vb.pp(format!("layers.{i}"))))
            .collect::<candle_core::Result<Vec<_>>>()?;
        let head1 = linear(h, h, vb.pp("head1"))?;
        let head2 = linear(h, config.angles_per_view * config.distances, vb.pp("head2"))?;
        let n = config.views;
        let mask: Vec<f32> = (0..n * n)
            .map(|k| {
                let (i, j) = (k / n, k % n);
                let d = (i + n - j) % n;
                if d == 0 || d == 1 || d == n - 1 {
                    0.0
                } else {
                    -1e9
                }
            })
            .collect();
        let mask = Tensor::from_vec(mask, (n, n), vb.device())?;
        Ok(Self {
            config,
            depth_proj,
            view_emb,
            layers,
            head1,
            head2,
            mask,
        })
    }

    /// `x`: [batch, views, depth_grid²] → heatmap logits [batch, angles, distances], angle index
    /// i = 3·i° clockwise of the agent's heading.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let c = &self.config;
        let (b, _, _) = x.dims3()?;
        let mut h = self
            .depth_proj
            .forward(x)?
            .relu()?
            .broadcast_add(&self.view_emb)?;
        for l in &self.layers {
            h = l.forward(&h, &self.mask)?;
        }
        let out = self.head2.forward(&self.head1.forward(&h)?.relu()?)?;
        // [b, views, apv·dist] → [b, views·apv, dist], view-major: bin k = view·apv + a.
        let out = out.reshape((b, c.angles(), c.distances))?;
        // Roll: heatmap[(k − offset) mod A] = out[k], so view v's middle bin lands on 30·v°.
        let a = c.angles();
        let off = c.heatmap_offset % a;
        if off == 0 {
            return Ok(out);
        }
        Tensor::cat(&[&out.narrow(1, off, a - off)?, &out.narrow(1, 0, off)?], 1)
    }

    /// Soft-target cross-entropy over all cells: −Σ t·log softmax(logits), averaged over the batch.
    pub fn loss(logits: &Tensor, target: &Tensor) -> candle_core::Result<Tensor> {
        let (b, a, d) = logits.dims3()?;
        let logp = candle_nn::ops::log_softmax(&logits.reshape((b, a * d))?, D::Minus1)?;
        let t = target.reshape((b, a * d))?;
        ((t * logp)?.sum_all()? / (-(b as f64)))?.to_dtype(DType::F32)
    }

    pub fn device(&self) -> &Device {
        self.mask.device()
    }
}
