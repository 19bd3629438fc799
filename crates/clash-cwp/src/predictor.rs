//! The trained model as a [`WaypointPredictor`], and checkpoint files.
//!
//! A checkpoint is a folder with `config.json` ({"model": CwpConfig, "nms": NmsConfig, ...})
//! and `model.safetensors`.

use crate::features::depth_features;
use crate::model::{Cwp, CwpConfig};
use crate::CwpError;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clash_core::Observation;
use clash_waypoints::heatmap::{decode, NmsConfig};
use clash_waypoints::{PredictError, Waypoint, WaypointPredictor};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// `config.json` of a checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointConfig {
    pub model: CwpConfig,
    pub nms: NmsConfig,
    /// How it was trained (`clash train waypoints`); absent for a checkpoint made otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<Training>,
}

/// How a checkpoint was trained: the command that reproduces it, its data and the
/// validation loss. Fields in alphabetical order, as the earlier untyped record was written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Training {
    pub command: String,
    /// The dataset folder the samples were rendered from.
    pub data: String,
    /// Training samples.
    pub samples: usize,
    /// Wall time of the run.
    pub seconds: f64,
    pub train: crate::train::TrainConfig,
    /// Mean loss on the validation samples after training.
    pub val_loss: f64,
    pub val_samples: usize,
}

pub struct LearnedWaypointPredictor {
    pub model: Cwp,
    pub nms: NmsConfig,
    pub path: PathBuf,
}

/// Write a checkpoint folder.
pub fn save_checkpoint(
    dir: &Path,
    varmap: &VarMap,
    config: &CheckpointConfig,
) -> Result<(), CwpError> {
    let err = |reason: String| CwpError::Checkpoint {
        path: dir.into(),
        reason,
    };
    std::fs::create_dir_all(dir).map_err(|e| err(e.to_string()))?;
    varmap
        .save(dir.join("model.safetensors"))
        .map_err(|e| err(e.to_string()))?;
    std::fs::write(
        dir.join("config.json"),
        serde_json::to_string_pretty(config).map_err(|e| err(e.to_string()))?,
    )
    .map_err(|e| err(e.to_string()))
}

impl LearnedWaypointPredictor {
    /// Load a checkpoint folder. A missing file, a missing tensor or a tensor of the wrong
    /// shape is an error naming the file and the tensor.
    pub fn load(dir: &Path) -> Result<Self, CwpError> {
        let cfg_path = dir.join("config.json");
        let text = std::fs::read_to_string(&cfg_path).map_err(|e| CwpError::Checkpoint {
            path: cfg_path.clone(),
            reason: e.to_string(),
        })?;
        let cfg: CheckpointConfig =
            serde_json::from_str(&text).map_err(|e| CwpError::Checkpoint {
                path: cfg_path.clone(),
                reason: e.to_string(),
            })?;
        let bad_cfg = |reason: String| CwpError::Checkpoint {
            path: cfg_path.clone(),
            reason,
        };
        cfg.model.validate().map_err(bad_cfg)?;
        if cfg.nms.max_predictions == 0 {
            return Err(bad_cfg("nms.max_predictions must be at least 1".into()));
        }
        let (sd, sa) = cfg.nms.sigma;
        if !(sd.is_finite() && sa.is_finite() && sd >= 0.0 && sa >= 0.0) {
            return Err(bad_cfg(format!(
                "nms.sigma ({sd}, {sa}) must be two non-negative window sizes"
            )));
        }
        let w = dir.join("model.safetensors");
        let tensors =
            candle_core::safetensors::load(&w, &Device::Cpu).map_err(|e| CwpError::Checkpoint {
                path: w.clone(),
                reason: e.to_string(),
            })?;
        for (name, t) in &tensors {
            let bad = clash_nn::non_finite_count(t).map_err(|e| CwpError::Checkpoint {
                path: w.clone(),
                reason: format!("tensor {name}: {e}"),
            })?;
            if bad > 0 {
                return Err(CwpError::Checkpoint {
                    path: w.clone(),
                    reason: format!(
                        "tensor {name}: {bad} of {} values are NaN or infinite (a diverged or corrupt checkpoint)",
                        t.elem_count()
                    ),
                });
            }
        }
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        let model = Cwp::new(cfg.model, vb).map_err(|e| CwpError::Checkpoint {
            path: w.clone(),
            reason: e.to_string(),
        })?;
        Ok(Self {
            model,
            nms: cfg.nms,
            path: dir.into(),
        })
    }

    /// Heatmap logits (row-major [angles][distances]) of one observation.
    pub fn logits(&self, obs: &Observation) -> Result<Vec<f32>, CwpError> {
        let c: CwpConfig = self.model.config;
        let f = depth_features(&obs.panorama, c.views, c.depth_grid, c.depth_max_m)?;
        let x = Tensor::from_vec(f, (1, c.views, c.feature_len()), self.model.device())?;
        Ok(self.model.forward(&x)?.flatten_all()?.to_vec1::<f32>()?)
    }

    pub fn predict_waypoints(&self, obs: &Observation) -> Result<Vec<Waypoint>, CwpError> {
        Ok(decode(&self.logits(obs)?, &self.nms, &obs.pose)?)
    }
}

impl WaypointPredictor for LearnedWaypointPredictor {
    fn name(&self) -> &str {
        "learned"
    }
    fn needs_panorama(&self) -> bool {
        true
    }
    fn predict(&mut self, obs: &Observation) -> Result<Vec<Waypoint>, PredictError> {
        self.predict_waypoints(obs)
            .map_err(|e| PredictError::Model(e.to_string()))
    }
}
