//! Command-line options of the large reasoner and the collaboration strategy (`--agent clash`).

use anyhow::{bail, Context, Result};
use clash_agent::RlmrSpec;
use clash_ucm::{Strategy, StrategyKind};
use std::path::{Path, PathBuf};

/// The reasoner and the strategy (`clash eval --agent clash`).
#[derive(clap::Args, Clone, Debug)]
pub struct RlmrArgs {
    #[command(flatten)]
    pub reasoner: ReasonerArgs,
    #[command(flatten)]
    pub strategy: StrategyArgs,
}

/// Which large reasoner, and how to reach it.
#[derive(clap::Args, Clone, Debug)]
pub struct ReasonerArgs {
    /// `simulated` (privileged stand-in for the built-in world: the geodesically best member
    /// of the set with probability --rlmr-p), or an OpenAI-compatible base URL
    /// (`http://localhost:8000/v1`).
    #[arg(long, default_value = "simulated")]
    pub rlmr: String,
    #[arg(long, default_value = "Qwen2-VL-72B-Instruct")]
    pub rlmr_model: String,
    /// Probability that the simulated reasoner picks the best candidate; `auto` (`clash study
    /// ucm` only): the p at which RLMR deciding every step is as good as RSMP alone on the
    /// calibration episodes (the paper's regime), found by bisection.
    #[arg(long, default_value = "0.8")]
    pub rlmr_p: RlmrP,
    /// The simulated reasoner errs more on near-ties: its error falls with the query's
    /// goal-distance margin m as min(1, c·e^(−m/S)), S this scale (m); `clash study ucm`
    /// fits c so that its mean accuracy on the calibration states is --rlmr-p.
    #[arg(long, value_parser = crate::numeric::positive)]
    pub rlmr_margin_scale: Option<f64>,
    /// The margin model's c (`clash eval`; the study fits it). Needs --rlmr-margin-scale.
    #[arg(long, value_parser = crate::numeric::non_negative)]
    pub rlmr_margin_c: Option<f64>,
    /// Confidence the simulated reasoner reports.
    #[arg(long, default_value_t = 0.8, value_parser = crate::numeric::unit)]
    pub rlmr_confidence: f64,
    /// Send no image (text-only models).
    #[arg(long)]
    pub rlmr_no_images: bool,
    #[arg(long, default_value_t = 120.0, value_parser = crate::numeric::seconds)]
    pub rlmr_timeout: f64,
    #[arg(long, default_value_t = 3)]
    pub rlmr_retries: usize,
    #[arg(long, default_value_t = 1024, value_parser = crate::numeric::at_least_one)]
    pub rlmr_max_tokens: usize,
    #[arg(long, default_value_t = 0.0, value_parser = crate::numeric::non_negative)]
    pub rlmr_temperature: f64,
    /// Requests in flight at once (over all worker threads).
    #[arg(long, default_value_t = 4, value_parser = crate::numeric::at_least_one)]
    pub rlmr_max_in_flight: usize,
    /// Environment variable holding the API key (sent as a bearer token, never logged).
    #[arg(long, default_value = "OPENAI_API_KEY")]
    pub rlmr_api_key_env: String,
    #[arg(long)]
    pub rlmr_stream: bool,
    /// Response cache folder (answers by request hash); replays need no server.
    #[arg(long)]
    pub rlmr_cache: Option<PathBuf>,
    /// Answer only from the cache (a miss falls back to RSMP and is counted).
    #[arg(long)]
    pub rlmr_cache_only: bool,
    /// Folder with `system.txt` and `user.txt` prompt templates (default: the shipped ones).
    #[arg(long)]
    pub rlmr_prompts: Option<PathBuf>,
    /// Record every call (prompt, panoramic image, answer, the geodesic label) in
    /// RUN/rlmr_calls.jsonl and RUN/rlmr_images/, for `clash export sft`.
    #[arg(long)]
    pub rlmr_record: bool,
    /// Write each decision's panoramic visual prompt to RUN/pvp/EPISODE/STEP.png (named in
    /// trace.jsonl; `clash report` shows it per decision). About 40 kB a decision.
    #[arg(long)]
    pub trace_pvp: bool,
}

/// When to ask, and on which candidates.
#[derive(clap::Args, Clone, Debug)]
pub struct StrategyArgs {
    /// When to ask the large model (conformal is the paper's UCM).
    #[arg(long, value_enum, default_value_t = StrategyKind::Conformal)]
    pub strategy: StrategyKind,
    /// Conformal threshold; default: from --epsilon and the checkpoint's calibration.json.
    #[arg(long, value_parser = crate::numeric::unit)]
    pub tau: Option<f64>,
    /// Miscoverage rate for the conformal threshold.
    #[arg(long, default_value_t = 0.1, value_parser = crate::numeric::open_unit)]
    pub epsilon: f64,
    /// Calibration file (`clash calibrate --json`); default CHECKPOINT/calibration.json.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Normalised-entropy threshold of `--strategy entropy`.
    #[arg(long, default_value_t = 0.5, value_parser = crate::numeric::unit)]
    pub entropy_threshold: f64,
    /// Dropout passes and agreement threshold of `--strategy mc-dropout`.
    #[arg(long, default_value_t = 8, value_parser = crate::numeric::at_least_one)]
    pub mc_samples: usize,
    #[arg(long, default_value_t = 0.75, value_parser = crate::numeric::unit)]
    pub mc_agreement: f64,
    /// Share of decision steps `--strategy random-ask` asks at (about every candidate).
    #[arg(long, default_value_t = 0.25, value_parser = crate::numeric::unit)]
    pub ask_rate: f64,
}

/// `--rlmr-p`: a probability, or `auto` (found by the study).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RlmrP {
    Fixed(f64),
    Auto,
}

impl std::str::FromStr for RlmrP {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.trim() == "auto" {
            return Ok(RlmrP::Auto);
        }
        let p: f64 = s
            .trim()
            .parse()
            .map_err(|_| format!("`{s}` is neither a probability nor `auto`"))?;
        if !(0.0..=1.0).contains(&p) {
            return Err(format!("{p} is not in [0, 1]"));
        }
        Ok(RlmrP::Fixed(p))
    }
}

impl std::fmt::Display for RlmrP {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RlmrP::Fixed(p) => write!(f, "{p}"),
            RlmrP::Auto => f.write_str("auto"),
        }
    }
}

/// `--calibration`, else the checkpoint's `calibration.json`.
pub fn calibration_file(calibration: Option<&Path>, checkpoint: &Path) -> PathBuf {
    calibration
        .map(Path::to_path_buf)
        .unwrap_or_else(|| checkpoint.join("calibration.json"))
}

/// τ for `epsilon` from a calibration file (`scores`: the calibration nonconformity scores).
pub fn tau_from_file(path: &Path, epsilon: f64) -> Result<f64> {
    let scores = clash_train::calibrate::CalibrationFile::read_scores(path).with_context(|| {
        format!(
            "reading the calibration (make one with `clash calibrate --epsilon {epsilon} --json FILE`, or pass --tau)"
        )
    })?;
    Ok(clash_ucm::calibrate(&scores, epsilon)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
        .tau)
}

impl RlmrArgs {
    pub fn spec(&self, checkpoint: &Path) -> Result<RlmrSpec> {
        let strategy = self.strategy.strategy(checkpoint)?;
        self.reasoner.spec(strategy)
    }
}

impl StrategyArgs {
    /// The strategy named by `--strategy`; the conformal τ from `--tau`, or from `--epsilon`
    /// and the calibration file (default CHECKPOINT/calibration.json).
    pub fn strategy(&self, checkpoint: &Path) -> Result<Strategy> {
        Ok(match self.strategy {
            StrategyKind::Conformal => Strategy::Conformal {
                tau: match self.tau {
                    Some(t) => t,
                    None => tau_from_file(&self.calibration_file(checkpoint), self.epsilon)?,
                },
            },
            StrategyKind::Entropy => self.entropy(),
            StrategyKind::McDropout => self.mc_dropout(),
            StrategyKind::Rlmr => Strategy::RlmrDirect,
            StrategyKind::Arbiter => Strategy::Arbiter,
            StrategyKind::RsmpOnly => Strategy::RsmpOnly,
            StrategyKind::RandomAsk => Strategy::RandomAsk {
                rate: self.ask_rate,
            },
        })
    }

    pub fn calibration_file(&self, checkpoint: &Path) -> PathBuf {
        calibration_file(self.calibration.as_deref(), checkpoint)
    }

    pub fn entropy(&self) -> Strategy {
        Strategy::Entropy {
            threshold: self.entropy_threshold,
            mass: clash_ucm::ENTROPY_MASS,
        }
    }

    pub fn mc_dropout(&self) -> Strategy {
        Strategy::McDropout {
            samples: self.mc_samples,
            agreement: self.mc_agreement,
            tie_top_p: None,
        }
    }
}

impl ReasonerArgs {
    pub fn spec(&self, strategy: Strategy) -> Result<RlmrSpec> {
        if self.rlmr != "simulated" && !self.rlmr.starts_with("http") {
            bail!(
                "--rlmr must be `simulated` or an http(s) base URL, got `{}`",
                self.rlmr
            );
        }
        let RlmrP::Fixed(p_correct) = self.rlmr_p else {
            bail!("--rlmr-p auto is found by `clash study ucm` (on its calibration episodes); give a probability here");
        };
        if !(0.0..=1.0).contains(&self.rlmr_confidence) {
            bail!("--rlmr-confidence must lie in [0, 1]");
        }
        let margin = match (self.rlmr_margin_scale, self.rlmr_margin_c) {
            (None, None) => None,
            (Some(scale_m), Some(c)) => Some(clash_rlmr::MarginModel { scale_m, c }),
            (Some(_), None) => bail!(
                "--rlmr-margin-scale needs --rlmr-margin-c here (`clash study ucm` fits it on its calibration states)"
            ),
            (None, Some(_)) => bail!("--rlmr-margin-c needs --rlmr-margin-scale"),
        };
        if margin.is_some() && self.rlmr != "simulated" {
            bail!("--rlmr-margin-scale is a setting of the simulated reasoner (--rlmr simulated)");
        }
        let templates = match &self.rlmr_prompts {
            Some(dir) => clash_rlmr::prompt::Templates::load(dir).context("--rlmr-prompts")?,
            None => Default::default(),
        };
        let client = clash_rlmr::client::ClientConfig {
            base_url: self.rlmr.clone(),
            model: self.rlmr_model.clone(),
            timeout_s: self.rlmr_timeout,
            retries: self.rlmr_retries,
            max_tokens: self.rlmr_max_tokens,
            temperature: self.rlmr_temperature,
            max_in_flight: self.rlmr_max_in_flight.max(1),
            api_key_env: self.rlmr_api_key_env.clone(),
            images: !self.rlmr_no_images,
            stream: self.rlmr_stream,
            cache_dir: self.rlmr_cache.clone(),
            cache_only: self.rlmr_cache_only,
            ..Default::default()
        };
        Ok(RlmrSpec {
            endpoint: self.rlmr.clone(),
            client,
            p_correct,
            confidence: self.rlmr_confidence,
            margin,
            strategy,
            trace: None,
            templates,
            recorder: None,
            trace_pvp: None,
        })
    }

    /// The reasoner's part of a run's options (what changes its results).
    pub fn options(&self, o: &mut clash_eval::RunOptions) {
        o.rlmr = Some(self.rlmr.clone());
        if self.rlmr == "simulated" {
            o.rlmr_p = Some(self.rlmr_p.to_string());
            if let (Some(s), Some(c)) = (self.rlmr_margin_scale, self.rlmr_margin_c) {
                o.rlmr_margin_scale = Some(s.to_string());
                o.rlmr_margin_c = Some(c.to_string());
            }
            o.rlmr_confidence = Some(self.rlmr_confidence.to_string());
        } else {
            o.rlmr_model = Some(self.rlmr_model.clone());
            o.rlmr_images = Some((!self.rlmr_no_images).to_string());
            // Sampling settings change the answers. Timeouts, retries, streaming, the
            // in-flight bound and the cache change only how an answer is fetched (a failed
            // fetch is a counted fallback in the episode's record), so they may differ on
            // resume.
            o.rlmr_temperature = Some(self.rlmr_temperature.to_string());
            o.rlmr_max_tokens = Some(self.rlmr_max_tokens.to_string());
        }
        if let Some(dir) = &self.rlmr_prompts {
            let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.clone());
            o.rlmr_prompts = Some(dir.display().to_string());
        }
    }
}
