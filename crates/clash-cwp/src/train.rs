//! Fitting the model: AdamW on the soft-target cross-entropy, mini-batches drawn with a
//! seeded RNG.

use crate::model::{Cwp, CwpConfig};
use crate::CwpError;
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One training example: depth features [views·g²] and the target heatmap [angles·distances].
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    pub features: Vec<f32>,
    pub target: Vec<f32>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 3000,
            batch: 32,
            lr: 1e-3,
            weight_decay: 0.01,
            seed: 0,
        }
    }
}

fn batch_tensors(
    cfg: &CwpConfig,
    samples: &[&Sample],
    dev: &Device,
) -> candle_core::Result<(Tensor, Tensor)> {
    let b = samples.len();
    let x: Vec<f32> = samples
        .iter()
        .flat_map(|s| s.features.iter().copied())
        .collect();
    let t: Vec<f32> = samples
        .iter()
        .flat_map(|s| s.target.iter().copied())
        .collect();
    Ok((
        Tensor::from_vec(x, (b, cfg.views, cfg.feature_len()), dev)?,
        Tensor::from_vec(t, (b, cfg.angles(), cfg.distances), dev)?,
    ))
}

/// Mean loss over `samples` (no gradient).
pub fn evaluate_loss(model: &Cwp, samples: &[Sample]) -> Result<f64, CwpError> {
    let mut total = 0.0;
    for chunk in samples.chunks(64) {
        let refs: Vec<&Sample> = chunk.iter().collect();
        let (x, t) = batch_tensors(&model.config, &refs, model.device())?;
        let l = Cwp::loss(&model.forward(&x)?, &t)?.to_scalar::<f32>()? as f64;
        total += l * chunk.len() as f64;
    }
    Ok(total / samples.len().max(1) as f64)
}

/// Train a fresh model. `progress(step, loss)` is called every step.
pub fn train(
    cfg: CwpConfig,
    tc: &TrainConfig,
    samples: &[Sample],
    progress: &mut dyn FnMut(usize, f32),
) -> Result<(VarMap, Cwp), CwpError> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let model = Cwp::new(cfg, vb)?;
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: tc.lr,
            weight_decay: tc.weight_decay,
            ..Default::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(tc.seed);
    if samples.is_empty() {
        return Err(CwpError::Observation("no training samples".into()));
    }
    for step in 0..tc.steps {
        // Cosine decay to 10% of the learning rate.
        let lr = tc.lr
            * (0.1
                + 0.9
                    * 0.5
                    * (1.0 + (std::f64::consts::PI * step as f64 / tc.steps.max(1) as f64).cos()));
        opt.set_learning_rate(lr);
        let batch: Vec<&Sample> = (0..tc.batch)
            .map(|_| &samples[rng.gen_range(0..samples.len())])
            .collect();
        let (x, t) = batch_tensors(&cfg, &batch, &dev)?;
        let loss = Cwp::loss(&model.forward(&x)?, &t)?;
        opt.backward_step(&loss)?;
        progress(step, loss.to_scalar::<f32>()?);
    }
    Ok((varmap, model))
}
