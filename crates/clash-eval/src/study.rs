//! `study.json`: what `clash study ucm` measured, typed, for its table's readers (the report,
//! scripts) to read back.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The study folder's `study.json`. Fields are in the alphabetical order the file has always
/// had.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyFile {
    /// The calibration states the equal-cost rows' thresholds were chosen on.
    pub calibration_states: Option<CalibrationStates>,
    /// Episodes per row (`--limit`).
    pub episodes: usize,
    /// Exact McNemar tests between rows on the same episodes.
    #[serde(default)]
    pub paired: Vec<Paired>,
    /// The large reasoner's name, as the rows label it.
    pub reasoner: String,
    /// The reasoner reads the simulator (the simulated stand-in).
    pub reasoner_privileged: bool,
    /// The simulated reasoner's margin model, when it has one.
    #[serde(default)]
    pub rlmr_margin: Option<MarginFit>,
    /// What `--rlmr-p auto` found.
    #[serde(default)]
    pub rlmr_p_auto: Option<AutoP>,
    pub rows: Vec<StudyRow>,
    pub split: String,
}

/// Where the calibration states are and how many.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationStates {
    pub file: PathBuf,
    pub states: usize,
}

/// The simulated reasoner's margin model: its scale (m) and the fitted constant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarginFit {
    pub c: Option<f64>,
    pub scale_m: f64,
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StudyRow {
    pub index: usize,
    pub method: String,
    /// The large reasoner (`simulated-oracle(p=…)` for the privileged stand-in), `–` for RSMP.
    pub reasoner: String,
    pub tau: Option<f64>,
    pub epsilon: Option<f64>,
    pub run: PathBuf,
    pub episodes: usize,
    pub osr: Option<f64>,
    pub sr: Option<f64>,
    pub spl: Option<f64>,
    pub ndtw: Option<f64>,
    pub ne: Option<f64>,
    /// Share of decision steps that asked the large model.
    pub rlmr_call_rate: f64,
    /// Requests per episode (the arbiter sends two when the models disagree).
    pub requests_per_episode: f64,
    /// Share of decision steps whose final choice differs from RSMP's argmax.
    pub override_rate: f64,
    pub fallbacks: f64,
    pub wall_time_s: f64,
    /// The equal-cost rows (`--call-rates`): trigger, target call rate, the
    /// rate its threshold gives on the calibration states, and the rate it reached here.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trigger: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_call_rate: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_call_rate: Option<f64>,
    /// The last four came with the equal-cost study (2026-12-22): a study made before
    /// lacks them, and reads with `call_rate` 0, no successes, the interval (0, 0) and no
    /// strategy.
    #[serde(default)]
    pub call_rate: f64,
    /// Episodes that succeeded, and the 95 % Wilson interval of SR over episodes.
    #[serde(default)]
    pub successes: usize,
    #[serde(default)]
    pub sr_ci95: (f64, f64),
    /// The strategy as run (thresholds in full precision).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<clash_ucm::Strategy>,
}

/// An exact McNemar test between two rows on the same episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Paired {
    pub target_call_rate: f64,
    pub a: String,
    pub b: String,
    pub sr_a: Option<f64>,
    pub sr_b: Option<f64>,
    pub only_a: usize,
    pub only_b: usize,
    pub p_value: f64,
}

/// One step of the `--rlmr-p auto` bisection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AutoStep {
    pub p: f64,
    pub sr: f64,
}

/// What `--rlmr-p auto` found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AutoP {
    pub p: f64,
    pub rsmp_sr: f64,
    pub rlmr_sr: f64,
    pub episodes: usize,
    pub split: String,
    pub steps: Vec<AutoStep>,
}
