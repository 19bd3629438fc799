//! Recording every call to the large model (`clash eval --agent clash --rlmr-record`): one
//! JSON line per call in `RUN/rlmr_calls.jsonl` with its prompt, answer and the geodesic
//! label, and the panoramic visual prompt in `RUN/rlmr_images/`. `clash export sft` reads
//! them back to build a fine-tuning set.

use crate::prompt::{PromptInput, Templates};
use crate::Reply;
use clash_core::Slot;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Why a call could not be recorded.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("recording RLMR calls: {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("RLMR call record: {0}")]
    Json(#[source] serde_json::Error),
    #[error("the RLMR call recorder was poisoned by a panic in another worker")]
    Poisoned,
}

/// Which call of a decision step: the main question, or the arbiter's second one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CallKind {
    Decide,
    Arbiter,
}

/// One call to the large model, as a line of `RUN/rlmr_calls.jsonl` (what `clash export sft`
/// reads).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CallRecord {
    pub episode_id: u64,
    pub step: usize,
    pub kind: CallKind,
    pub reasoner: String,
    /// The reasoner reads the simulator (`Reasoner::privileged`); absent in records written
    /// before this field existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub privileged: Option<bool>,
    pub prompt_hash: String,
    pub system: String,
    pub user: String,
    /// The panoramic visual prompt, relative to the run folder.
    pub image: Option<String>,
    pub candidates: Vec<Slot>,
    /// The member of the set geodesically closest to the goal (`stop` within the success
    /// distance); known when the episode has its goal. Used only to label answers.
    pub oracle_best: Option<Slot>,
    /// The model's text (also when it was unusable); `None` when no answer came.
    pub answer: Option<String>,
    pub decision: Option<Slot>,
    pub confidence: Option<f64>,
    pub fallback: Option<String>,
}

/// What a call was about (everything of a [`CallRecord`] but the prompt and the answer).
#[derive(Debug, Clone)]
pub struct CallContext {
    pub episode_id: u64,
    pub step: usize,
    pub kind: CallKind,
    pub reasoner: String,
    pub privileged: bool,
    pub candidates: Vec<Slot>,
    pub oracle_best: Option<Slot>,
}

/// Writes every call to `DIR/rlmr_calls.jsonl` and its image to `DIR/rlmr_images/`, line by
/// line as calls happen (so an interrupted run keeps what it asked).
#[derive(Debug)]
pub struct CallRecorder {
    dir: PathBuf,
    templates: Templates,
    file: Mutex<std::fs::File>,
}

impl CallRecord {
    /// Whether a privileged (simulated) reasoner answered. Records written before the
    /// `privileged` field existed are judged by the simulated reasoner's name.
    pub fn is_privileged(&self) -> bool {
        self.privileged
            .unwrap_or_else(|| self.reasoner.starts_with("simulated"))
    }
}

impl CallRecorder {
    pub const CALLS_FILE: &'static str = "rlmr_calls.jsonl";
    pub const IMAGE_DIR: &'static str = "rlmr_images";

    pub fn new(dir: &Path, templates: Templates) -> Result<Self, RecordError> {
        let io = |p: &Path, e: std::io::Error| RecordError::Io {
            path: p.to_path_buf(),
            source: e,
        };
        let images = dir.join(Self::IMAGE_DIR);
        std::fs::create_dir_all(&images).map_err(|e| io(&images, e))?;
        let path = dir.join(Self::CALLS_FILE);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|e| io(&path, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            templates,
            file: Mutex::new(file),
        })
    }

    pub fn record(
        &self,
        ctx: CallContext,
        prompt: &PromptInput,
        png: Option<&[u8]>,
        reply: &Reply,
    ) -> Result<(), RecordError> {
        let (system, user) = crate::prompt::render(&self.templates, prompt);
        let image = match png {
            Some(bytes) => {
                let kind = match ctx.kind {
                    CallKind::Decide => "decide",
                    CallKind::Arbiter => "arbiter",
                };
                let rel = format!(
                    "{}/{}-{}-{kind}.png",
                    Self::IMAGE_DIR,
                    ctx.episode_id,
                    ctx.step
                );
                let path = self.dir.join(&rel);
                std::fs::write(&path, bytes).map_err(|e| RecordError::Io {
                    path: path.clone(),
                    source: e,
                })?;
                Some(rel)
            }
            None => None,
        };
        let (decision, confidence, fallback) = match &reply.outcome {
            Ok(a) => (Some(a.decision.clone()), Some(a.confidence), None),
            Err(f) => (None, None, Some(f.to_string())),
        };
        let answer = reply.text.clone();
        let rec = CallRecord {
            episode_id: ctx.episode_id,
            step: ctx.step,
            kind: ctx.kind,
            reasoner: ctx.reasoner,
            privileged: Some(ctx.privileged),
            prompt_hash: reply.prompt_hash.clone(),
            system,
            user,
            image,
            candidates: ctx.candidates,
            oracle_best: ctx.oracle_best,
            answer,
            decision,
            confidence,
            fallback,
        };
        let mut line = serde_json::to_string(&rec).map_err(RecordError::Json)?;
        line.push('\n');
        let path = self.dir.join(Self::CALLS_FILE);
        self.file
            .lock()
            .map_err(|_| RecordError::Poisoned)?
            .write_all(line.as_bytes())
            .map_err(|e| RecordError::Io { path, source: e })
    }
}
