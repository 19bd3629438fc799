//! A planner checkpoint: one folder with every weight RSMP needs at run time.
//!
//! ```text
//! config.json               PlannerConfig (RSMP sizes and switches, visual encoder, provenance)
//! rsmp.safetensors          the network
//! cnn.safetensors           the view CNN
//! dictionaries.safetensors  the confounder dictionaries
//! text/                     the text encoder (config.json, tokenizer.json, model.safetensors)
//! ```

use crate::model::{Batch, Dictionaries, InstructionMemory, Rsmp, RsmpConfig};
use crate::sample::{collate, DecisionSample, TextStates};
use crate::text::{load_f32, TextEncoder};
use crate::visual::{ViewCnn, VisualConfig};
use crate::RsmpError;
use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use clash_core::Panorama;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// File names inside a checkpoint folder.
pub struct PlannerFiles;

impl PlannerFiles {
    pub const CONFIG: &'static str = "config.json";
    pub const RSMP: &'static str = "rsmp.safetensors";
    pub const CNN: &'static str = "cnn.safetensors";
    pub const DICTS: &'static str = "dictionaries.safetensors";
    pub const TEXT: &'static str = "text";
}

/// 2: navigation-type embedding, 10-d candidate and 7-d start positions on the local tokens,
/// and the way-back rule of CLASH (version 1 checkpoints were trained without them).
pub const FORMAT_VERSION: u32 = 2;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerConfig {
    pub format_version: u32,
    pub rsmp: RsmpConfig,
    pub visual: VisualConfig,
    /// How it was made (command line, steps, data).
    #[serde(default)]
    pub provenance: Provenance,
}

/// How a planner was made: informational, except `calibration_scenes`, which `clash
/// calibrate` reads (the train scenes the planner never saw).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The command that reproduces it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command: Option<String>,
    /// The dataset it was trained on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<String>,
    /// `pretrain` for a pretraining run (fine-tuning and the DAgger recipe leave it out).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage: Option<String>,
    /// The pretraining corpus (`clash gen --augment`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub augment: Option<String>,
    /// Train scenes held out of training for calibration.
    #[serde(default)]
    pub calibration_scenes: Vec<String>,
    /// Train scenes held out for checkpoint selection (`--keep-best`).
    #[serde(default)]
    pub selection_scenes: Vec<String>,
    /// Wall time of the training run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seconds: Option<f64>,
    /// The trainer's learning curve, one point per validation.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub history: Vec<CurvePoint>,
    /// The round `--keep-best` kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selected: Option<Selected>,
    /// Who made it when it is not a training run (`clash bench train --size base`), and
    /// from which planner.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub made_by: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<String>,
}

/// One point of a training run's learning curve (`clash train rsmp` validates at each round's
/// end and every `--eval-every` steps). Fields in alphabetical order, as the earlier untyped
/// records were written, so files stay the same.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurvePoint {
    /// val_unseen episodes behind the `val_unseen_*` numbers (with `--eval-episodes`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<usize>,
    /// Smoothed fused, global and local losses (`null` before the first step).
    #[serde(default)]
    pub loss: Option<[f64; 3]>,
    /// The instruction probe (with `--probe-episodes`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub probe: Option<ProbeScore>,
    /// DAgger round.
    pub round: usize,
    /// Wall time since the run started.
    pub seconds: f64,
    /// Success and navigation error on the held-out selection episodes (with `--keep-best`,
    /// at a round's end).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub select_ne: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub select_sr: Option<f64>,
    /// Optimiser steps so far.
    pub step: usize,
    /// Greedy RSMP on the first `episodes` of val_unseen: NE (m), node OSR and SR.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_unseen_ne: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_unseen_osr_nodes: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub val_unseen_sr: Option<f64>,
}

/// The planner against the teacher on the instruction probe's states (`clash-train`'s
/// `InstructionProbe`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ProbeScore {
    /// Labelled states (the same number in both sets).
    pub states: usize,
    /// Share of states where the planner's top choice is the teacher's, with the episode's
    /// own instruction.
    pub top1_given: f64,
    /// The same with another route's instruction of the same house.
    pub top1_shuffled: f64,
    /// Standard error of `top1_given − top1_shuffled`, paired by state (McNemar).
    pub top1_gap_se: f64,
    /// Of them, the episodes' first decisions (one visited node), where the opening words
    /// ("turn left", "go right") pick the way.
    pub first_states: usize,
    /// Top-1 on the first decisions, own instruction.
    pub first_top1_given: f64,
    /// Top-1 on the first decisions, shuffled instruction.
    pub first_top1_shuffled: f64,
    /// Mean negative log-probability of the teacher's choice, own instruction (nats).
    pub nll_given: f64,
    /// The same, another route's instruction.
    pub nll_shuffled: f64,
}

/// The round `--keep-best` selected, and its score on the held-out selection episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Selected {
    pub round: usize,
    pub step: usize,
    pub sr: f64,
    pub ne: f64,
}

impl Selected {
    /// Higher success, then lower navigation error.
    pub fn beats(&self, other: &Option<Selected>) -> bool {
        other.is_none_or(|o| self.sr > o.sr || (self.sr == o.sr && self.ne < o.ne))
    }
}

fn err(path: &Path, reason: impl Into<String>) -> RsmpError {
    RsmpError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Build a module from a safetensors file; a missing or mis-shaped tensor is an error naming
/// the file and the tensor.
pub fn load_module<T>(
    path: &Path,
    build: impl FnOnce(VarBuilder) -> candle_core::Result<T>,
) -> Result<T, RsmpError> {
    let tensors = load_f32(path)?;
    let vb = VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu);
    build(vb).map_err(|e| err(path, e.to_string()))
}

pub fn load_dictionaries(path: &Path, cfg: &RsmpConfig) -> Result<Dictionaries, RsmpError> {
    let mut t = load_f32(path)?;
    let mut take = |name: &str| {
        t.remove(name)
            .ok_or_else(|| err(path, format!("missing dictionary `{name}`")))
    };
    let d = Dictionaries {
        text_backdoor: take("text_backdoor")?,
        visual_backdoor: take("visual_backdoor")?,
        text_frontdoor: take("text_frontdoor")?,
        view_frontdoor: take("view_frontdoor")?,
        node_frontdoor: take("node_frontdoor")?,
        text_backdoor_prior: t.remove(Dictionaries::TEXT_PRIOR),
        visual_backdoor_prior: t.remove(Dictionaries::VISUAL_PRIOR),
        text_backdoor_is_landmark: t.remove(Dictionaries::TEXT_IS_LANDMARK),
    };
    d.check(cfg).map_err(|e| err(path, e.to_string()))?;
    Ok(d)
}

pub fn read_config(dir: &Path) -> Result<PlannerConfig, RsmpError> {
    let path = dir.join(PlannerFiles::CONFIG);
    if !dir.is_dir() {
        return Err(err(dir, "checkpoint folder not found"));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| err(&path, e.to_string()))?;
    let cfg: PlannerConfig =
        serde_json::from_str(&text).map_err(|e| err(&path, format!("bad config: {e}")))?;
    if cfg.format_version != FORMAT_VERSION {
        return Err(err(
            &path,
            format!(
                "format_version {} (this build reads {FORMAT_VERSION}; retrain with `clash train rsmp`)",
                cfg.format_version
            ),
        ));
    }
    cfg.rsmp.validate().map_err(|e| err(&path, e.to_string()))?;
    Ok(cfg)
}

/// A loaded planner: network, view CNN, dictionaries and text encoder.
pub struct Planner {
    pub config: PlannerConfig,
    pub rsmp: Rsmp,
    pub cnn: ViewCnn,
    pub dicts: Dictionaries,
    pub text: TextEncoder,
    pub dir: PathBuf,
}

impl Planner {
    pub fn load(dir: &Path) -> Result<Self, RsmpError> {
        let config = read_config(dir)?;
        let rsmp = load_module(&dir.join(PlannerFiles::RSMP), |vb| {
            Rsmp::new(&config.rsmp, vb)
        })?;
        let cnn = load_module(&dir.join(PlannerFiles::CNN), |vb| {
            ViewCnn::new(config.visual, vb)
        })?;
        let dicts_path = dir.join(PlannerFiles::DICTS);
        let dicts = load_dictionaries(&dicts_path, &config.rsmp)?;
        dicts
            .check_complete(&config.rsmp)
            .map_err(|e| err(&dicts_path, e.to_string()))?;
        let text = TextEncoder::load(&dir.join(PlannerFiles::TEXT), config.rsmp.max_text_len)?;
        if text.hidden() != config.rsmp.text_dim {
            return Err(err(
                &dir.join(PlannerFiles::TEXT),
                format!(
                    "text encoder is {}-d, the network reads {}-d",
                    text.hidden(),
                    config.rsmp.text_dim
                ),
            ));
        }
        if config.visual.view_dim() != config.rsmp.view_dim {
            return Err(err(
                &dir.join(PlannerFiles::CONFIG),
                format!(
                    "visual features are {}-d, the network reads {}-d",
                    config.visual.view_dim(),
                    config.rsmp.view_dim
                ),
            ));
        }
        Ok(Self {
            config,
            rsmp,
            cnn,
            dicts,
            text,
            dir: dir.to_path_buf(),
        })
    }

    /// Token states of an instruction.
    pub fn encode_text(&self, instruction: &str) -> Result<Arc<TextStates>, RsmpError> {
        encode_text(&self.text, instruction)
    }

    pub fn view_features(&self, pano: &Panorama) -> Result<Vec<f32>, RsmpError> {
        self.cnn.panorama_features(pano)
    }

    pub fn batch(&self, samples: &[&DecisionSample]) -> Result<Batch, RsmpError> {
        let c = &self.config.rsmp;
        collate(samples, c.views, c.view_dim, c.text_dim)
    }

    /// Slot probabilities of one decision step (softmax of the fused logits).
    pub fn probabilities(&self, sample: &DecisionSample) -> Result<Vec<f32>, RsmpError> {
        self.probabilities_with(sample, false)
    }

    /// As [`Planner::probabilities`]; `dropout` keeps the training-time dropout on (one
    /// Monte-Carlo sample for MC-dropout uncertainty).
    pub fn probabilities_with(
        &self,
        sample: &DecisionSample,
        dropout: bool,
    ) -> Result<Vec<f32>, RsmpError> {
        let memory = self.instruction_memory(&sample.text, dropout)?;
        self.probabilities_in(sample, &memory, dropout)
    }

    /// The network's instruction branch for `text` ([`Rsmp::instruction_memory`]), which an
    /// agent computes once per episode and passes to [`Planner::probabilities_in`] at each
    /// step. `dropout` as in [`Planner::probabilities_with`].
    pub fn instruction_memory(
        &self,
        text: &TextStates,
        dropout: bool,
    ) -> Result<InstructionMemory, RsmpError> {
        let c = &self.config.rsmp;
        if text.dim != c.text_dim || text.data.len() != text.len * text.dim || text.len == 0 {
            return Err(RsmpError::Observation(format!(
                "text states are {}-d ({} values for {} tokens), the model reads {}-d",
                text.dim,
                text.data.len(),
                text.len,
                c.text_dim
            )));
        }
        let dev = Device::Cpu;
        let states = Tensor::from_slice(&text.data, (1, text.len, text.dim), &dev)?;
        let mask = Tensor::ones((1, text.len), DType::F32, &dev)?;
        Ok(self
            .rsmp
            .instruction_memory(&states, &mask, &self.dicts, dropout)?)
    }

    /// Slot probabilities of one decision step whose instruction's memory was computed
    /// before. With `dropout` and trainable text layers the memory is computed again, since
    /// dropout must act on it too.
    pub fn probabilities_in(
        &self,
        sample: &DecisionSample,
        memory: &InstructionMemory,
        dropout: bool,
    ) -> Result<Vec<f32>, RsmpError> {
        if memory.states.dim(1)? != sample.text.len {
            return Err(RsmpError::Observation(format!(
                "instruction memory of {} tokens for a step whose instruction has {}",
                memory.states.dim(1)?,
                sample.text.len
            )));
        }
        let fresh;
        let memory = if dropout && self.config.rsmp.text_layers > 0 {
            fresh = self.instruction_memory(&sample.text, true)?;
            &fresh
        } else {
            memory
        };
        let batch = self.batch(&[sample])?;
        let out = self.rsmp.step(&batch, memory, dropout)?;
        let p = candle_nn::ops::softmax_last_dim(&out.fused)?;
        let p = p.squeeze(0)?.to_vec1::<f32>()?;
        let p = p[..sample.slot_ids.len()].to_vec();
        // NaN would make every choice STOP at step 0 (argmax over NaN) with a clean exit.
        if let Some(bad) = p.iter().find(|x| !x.is_finite()) {
            return Err(err(
                &self.dir,
                format!(
                    "the planner gave a non-finite probability ({bad}) over {} slots: its weights or this step's inputs hold NaN or infinity",
                    p.len()
                ),
            ));
        }
        Ok(p)
    }
}

/// Token states of one instruction as a sample holds them.
pub fn encode_text(text: &TextEncoder, instruction: &str) -> Result<Arc<TextStates>, RsmpError> {
    let e = text.encode(&[instruction])?;
    let states: Tensor = e.states.squeeze(0)?;
    let (len, dim) = states.dims2()?;
    Ok(Arc::new(TextStates {
        data: states.flatten_all()?.to_vec1::<f32>()?,
        len,
        dim,
    }))
}

/// Write `config.json`; the weight files are written by their owners (VarMap::save).
pub fn write_config(dir: &Path, cfg: &PlannerConfig) -> Result<(), RsmpError> {
    std::fs::create_dir_all(dir).map_err(|e| err(dir, e.to_string()))?;
    let path = dir.join(PlannerFiles::CONFIG);
    let s = serde_json::to_string_pretty(cfg).map_err(|e| err(&path, e.to_string()))?;
    std::fs::write(&path, s + "\n").map_err(|e| err(&path, e.to_string()))
}

pub fn save_dictionaries(path: &Path, d: &Dictionaries) -> Result<(), RsmpError> {
    candle_core::safetensors::save(&d.to_map(), path).map_err(|e| err(path, e.to_string()))
}
