//! The checkpoint folder of the point-goal policy:
//!
//! ```text
//! config.json        {"format_version", "model": DdppoConfig, "provenance": {...}}
//! model.safetensors  the network's tensors (f32)
//! ```

use crate::model::{DdppoConfig, DdppoNet};
use crate::DdppoError;
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub const FORMAT_VERSION: u32 = 1;
pub const CONFIG_FILE: &str = "config.json";
pub const MODEL_FILE: &str = "model.safetensors";

/// `config.json` as a policy reads it: the format and the network. Its `provenance` (how the
/// checkpoint was made, `clash_train::ddppo::Provenance`) is the trainer's record, which the
/// policy does not need.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct CheckpointConfig {
    pub format_version: u32,
    pub model: DdppoConfig,
}

/// `config.json` as [`save`] writes it.
#[derive(Serialize)]
struct Written<'a, P> {
    format_version: u32,
    model: &'a DdppoConfig,
    provenance: &'a P,
}

fn err(path: &Path, reason: impl Into<String>) -> DdppoError {
    DdppoError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// A loaded policy.
#[derive(Debug)]
pub struct DdppoPolicy {
    pub config: CheckpointConfig,
    pub net: DdppoNet,
    pub dir: PathBuf,
}

/// Read and check `dir/config.json`.
pub fn read_config(dir: &Path) -> Result<CheckpointConfig, DdppoError> {
    if !dir.is_dir() {
        return Err(err(dir, "checkpoint folder not found"));
    }
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| err(&path, e.to_string()))?;
    let cfg: CheckpointConfig =
        serde_json::from_str(&text).map_err(|e| err(&path, format!("bad config: {e}")))?;
    if cfg.format_version != FORMAT_VERSION {
        return Err(err(
            &path,
            format!(
                "format_version {} (this build reads {FORMAT_VERSION}; retrain with `clash train ddppo`)",
                cfg.format_version
            ),
        ));
    }
    cfg.model.validate().map_err(|e| err(&path, e))?;
    Ok(cfg)
}

/// Load the tensors of `path`, refusing non-finite values (a NaN weight makes every action
/// NaN-scored), naming the tensor.
fn load_tensors(path: &Path) -> Result<HashMap<String, Tensor>, DdppoError> {
    let tensors = candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| err(path, format!("unreadable safetensors ({e})")))?;
    let mut out = HashMap::new();
    for (name, t) in tensors {
        let t = t
            .to_dtype(DType::F32)
            .map_err(|e| err(path, e.to_string()))?;
        let bad = clash_nn::non_finite_count(&t).map_err(|e| err(path, e.to_string()))?;
        if bad > 0 {
            return Err(err(
                path,
                format!("tensor `{name}` has {bad} NaN or infinite values"),
            ));
        }
        out.insert(name, t);
    }
    Ok(out)
}

impl DdppoPolicy {
    pub fn load(dir: &Path) -> Result<Self, DdppoError> {
        let config = read_config(dir)?;
        let path = dir.join(MODEL_FILE);
        let tensors = load_tensors(&path)?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
        let net = DdppoNet::new(config.model, vb).map_err(|e| err(&path, e.to_string()))?;
        Ok(Self {
            config,
            net,
            dir: dir.to_path_buf(),
        })
    }
}

/// Write `dir/config.json` and `dir/model.safetensors` (the latter through a temporary file,
/// so an interrupted save never leaves a truncated checkpoint under the final name).
pub fn save(
    dir: &Path,
    model: &DdppoConfig,
    varmap: &VarMap,
    provenance: &impl Serialize,
) -> Result<(), DdppoError> {
    std::fs::create_dir_all(dir).map_err(|e| err(dir, e.to_string()))?;
    let tmp = dir.join(format!("{MODEL_FILE}.tmp"));
    varmap.save(&tmp).map_err(|e| err(&tmp, e.to_string()))?;
    let path = dir.join(MODEL_FILE);
    std::fs::rename(&tmp, &path).map_err(|e| err(&path, e.to_string()))?;
    let cfg = Written {
        format_version: FORMAT_VERSION,
        model,
        provenance,
    };
    let text = serde_json::to_string_pretty(&cfg).map_err(|e| err(dir, e.to_string()))?;
    let cpath = dir.join(CONFIG_FILE);
    std::fs::write(&cpath, text + "\n").map_err(|e| err(&cpath, e.to_string()))?;
    Ok(())
}
