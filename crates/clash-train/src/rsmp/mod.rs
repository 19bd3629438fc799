//! RSMP training on the built-in world, in stages that each leave a file in the output
//! folder (a re-run skips the stages whose files exist):
//!
//! 1. `text/` — the pretrained text encoder pruned to the data's word pieces, in f16
//!    ([`export_text`]);
//! 2. `cnn.safetensors` — the view CNN, trained on renders of the train scenes with the free
//!    room-type and object labels ([`cnn::train_cnn`]);
//! 3. `dictionaries.safetensors` — the confounder dictionaries ([`dicts::build_dictionaries`]);
//! 4. `rsmp.safetensors` — imitation learning with DAgger as CLASH's [`ss_trainer_CLASH.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/ss_trainer_CLASH.py):
//!    round 0 follows the teacher (the network starts untrained here, CLASH's from a
//!    pretrained DUET); each later round k rolls out the same episodes twice, once
//!    teacher-forced (loss weight `teacher_weight`, CLASH 0.25) and once following the
//!    teacher with probability `sample_ratio`^k (CLASH: 0.75^(k+1) from a pretrained start)
//!    and otherwise an action *sampled* from RSMP. The teacher stops within
//!    `teacher_stop_distance` (1.5 m); steps it cannot label are dropped. Every round's steps
//!    join one buffer that AdamW samples from, with linear warm-up and cosine decay of the
//!    learning rate, on the fused + global + local losses ([`train_round`]); after each
//!    round greedy RSMP runs on `eval_episodes` of val_unseen (the learning curve, kept in
//!    `state.json` and the checkpoint's provenance). The train scenes listed in the
//!    provenance as `calibration_scenes` are held out for `clash calibrate`. Checkpoints
//!    every `checkpoint_every` steps; a resumed run reloads the weights and recollects the
//!    buffer (round 0 with the teacher, later rounds with the resumed weights), and AdamW's
//!    moments start again from zero.

pub mod bench;
pub mod bench_infer;
pub mod bench_torch;
pub mod cnn;
pub mod dicts;
pub mod frontdoor;
pub mod kept_rollouts;
/// The planner's initial weights live with the model ([`clash_rsmp::init`]); re-exported
/// here, where the trainer's configuration names them.
pub use clash_rsmp::init;
pub mod labels;
pub mod pretrain;
pub mod probe;
pub mod revert;
pub mod step;

use crate::rollouts::val_success;
use crate::{Progress, TrainError};
use candle_core::{DType, Device};
use candle_nn::{ParamsAdamW, VarBuilder, VarMap};
use clash_core::{Episode, SensorConfig};
use clash_data::Dataset;
use clash_rsmp::checkpoint::{
    load_module, save_dictionaries, write_config, PlannerConfig, PlannerFiles, FORMAT_VERSION,
};
use clash_rsmp::dict::KEYWORDS;
use clash_rsmp::text::{export_pruned, PruneReport, TextEncoder};
use clash_rsmp::visual::{ViewCnn, VisualConfig};
use clash_rsmp::{DecisionSample, Dictionaries, Planner, Rsmp, RsmpConfig};
use clash_world::SceneLibrary;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Settings of `clash train rsmp` (the defaults are the short recipe,
/// [`RsmpTrainConfig::DEFAULT`]; the shipped checkpoint ran it for more rounds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RsmpTrainConfig {
    /// Folder of the pretrained text encoder (model.safetensors, tokenizer.json,
    /// config.json); `None`: `$CLASH_MINILM_DIR`.
    pub text_encoder: Option<PathBuf>,
    /// Extra R2R-CE split files whose instructions the pruned vocabulary must cover.
    pub vocab_from: Vec<PathBuf>,
    /// Panoramas rendered for the view CNN (12 views each).
    pub cnn_panoramas: usize,
    pub cnn_steps: usize,
    /// How the view CNN is built and trained.
    pub view_cnn: labels::ViewCnnRecipe,
    /// Stop after the view CNN (its accuracy report), before dictionaries and DAgger.
    pub cnn_only: bool,
    /// Train episodes rolled out per DAgger round.
    pub episodes_per_round: usize,
    /// DAgger rounds (round 0 is the teacher alone with [`Schedule::Scratch`]).
    pub rounds: usize,
    /// Optimiser steps after each round's collection.
    pub steps_per_round: usize,
    /// Which decision steps a round's optimisation samples from ([`Replay`]).
    pub replay: Replay,
    /// What each round rolls out ([`Schedule`]).
    pub schedule: Schedule,
    /// Keep every round's rollouts in `OUT/rollouts/` so a resumed run reads the finished
    /// rounds instead of rolling them out again ([`kept_rollouts`]; ~50 MB a round).
    pub keep_rollouts: bool,
    /// EnvDrop's probability in the DAgger rollouts (CLASH: 0.3; 0: off, the shipped
    /// recipe): one mask over the view features' channels per episode
    /// ([`clash_agent::rsmp::RsmpPolicy::with_env_drop`]).
    pub env_drop: f64,
    pub batch: usize,
    /// Peak learning rate (after the warm-up; cosine decay to `lr / 20` at the last step).
    pub lr: f64,
    /// Linear warm-up steps of the learning rate.
    pub warmup_steps: usize,
    /// Round k ≥ 1 follows the teacher with probability `sample_ratio`^k (CLASH: 0.75).
    pub sample_ratio: f64,
    /// Loss weight of the teacher-forced rollouts of rounds ≥ 1 (CLASH: 0.25; 0 skips them).
    pub teacher_weight: f64,
    /// The teacher stops within this geodesic distance of the goal (ETPNav/CLASH: 1.5 m).
    pub teacher_stop_distance: f64,
    /// Success distance of the periodic validation (the eval's, 3 m).
    pub success_distance: f64,
    /// Train scenes held out for UCM's calibration.
    pub calibration_scenes: usize,
    /// Select the checkpoint instead of shipping the last round's: after every round greedy
    /// RSMP runs on `select_episodes` episodes of `select_scenes` train scenes held out of
    /// training (besides the calibration scenes; never val_unseen, the test of record), and
    /// the round with the highest SR (ties: lower NE) is the one written as `rsmp.safetensors`.
    pub keep_best: bool,
    /// Train scenes held out for `keep_best`'s selection (only with `keep_best`).
    pub select_scenes: usize,
    /// Episodes of the selection scenes scored after every round (only with `keep_best`).
    pub select_episodes: usize,
    /// val_unseen episodes of the learning curve (after every round).
    pub eval_episodes: usize,
    /// Also validate every this many optimiser steps (0: only after rounds).
    pub eval_every: usize,
    pub checkpoint_every: usize,
    /// The causal modules (off: the ablation).
    pub causal: bool,
    /// How a ghost takes its candidates' local logits (a network trained from scratch only).
    pub candidate_logits: clash_rsmp::CandidateLogits,
    /// Trainable self-attention layers over the frozen text encoder's states (CLASH fine-tunes
    /// its BERT; 0 in `tiny`; a network trained from scratch only).
    pub text_layers: usize,
    /// CLASH's gates on the causal modules ([`clash_rsmp::CausalConfig::gated`]; a network
    /// trained from scratch only: `init` brings its own).
    pub gated_causal: bool,
    /// CLASH's text back-door, one attention for the direction rows and one for the landmark
    /// rows ([`clash_rsmp::CausalConfig::split_text_backdoor`]; needs `gated_causal` and
    /// `text_dicts` contextual; a network trained from scratch only).
    pub split_text_backdoor: bool,
    /// Front-door dictionaries as CLASH's trainer makes them ([`frontdoor`]): one random
    /// member of each K-means cluster of trajectory-level rows, drawn again every this many
    /// optimiser steps (CLASH: 3000). 0: the K-means centres, fixed (the shipped recipe).
    pub frontdoor_redraw_every: usize,
    /// The text back-door dictionary ([`dicts::TextDicts`]).
    pub text_dicts: dicts::TextDicts,
    /// Where the visual back-door acts ([`clash_rsmp::VisualBackdoorAt`]; a network trained
    /// from scratch only: `init` brings its own).
    pub visual_backdoor_at: clash_rsmp::VisualBackdoorAt,
    /// The local branch (off: the ablation).
    pub local_branch: bool,
    pub seed: u64,
    /// Side of the RGB views rendered for training rollouts and for the patch64 CNN's
    /// renders (the view CNN reads 32² or 64² area averages; evaluation renders 224): far
    /// fewer rays, with features within a few per cent of the full-size ones
    /// (`tests/render_size.rs`).
    pub render_rgb_px: usize,
    /// Side of the depth views rendered for training rollouts (pooled to a 4×4 grid).
    pub render_depth_px: usize,
    /// Fine-tune from this planner folder (CLASH fine-tunes REVERIE-CE from the best R2R-CE
    /// checkpoint): its text encoder, view CNN, dictionaries and network configuration are
    /// copied into the output folder and its weights start the optimisation (the DAgger
    /// rounds then run as for a fresh model). `None`: train from scratch.
    pub init: Option<PathBuf>,
    /// Weight of the instruction–path matching loss (0: off, the shipped recipe). On, the
    /// network gets a matching head on its [CLS] states, and each half-batch also runs its
    /// first half with the instruction of another sample of the batch, to be told apart from
    /// the true pairs ([`clash_rsmp::model::matching_loss`]): a task no scene prior solves,
    /// so the cross-modal layers must read the instruction.
    pub match_weight: f64,
    /// Decision steps of each training rollout (the eval's 15); at the last the agent stops
    /// whatever the policy says, and that state is labelled too. Lower: the first decisions
    /// of many more episodes (instructions) for the same rollout time (1: only each
    /// episode's first decision).
    pub max_decisions: usize,
    /// val_unseen episodes of the instruction probe ([`probe`]): after every round, the
    /// planner's agreement with the teacher on their teacher states, with the episodes' own
    /// instructions and with shuffled ones (0: off).
    pub probe_episodes: usize,
    /// How a network trained from scratch starts ([`init::WeightInit`]; not used with
    /// `init`, whose weights start it, nor on resuming).
    pub weight_init: init::WeightInit,
    /// Fixes of issue 11 to undo, to measure each ([`revert::Revert`]; empty: none, every
    /// shipped recipe).
    pub reverts: Vec<revert::Revert>,
}

/// Which decision steps the DAgger rounds train on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Replay {
    /// Every round's steps in one growing buffer (the shipped recipe).
    All,
    /// Only this round's: CLASH's trainer learns online from fresh rollouts of the current
    /// policy ([`ss_trainer_CLASH.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/ss_trainer_CLASH.py)), with no replay of past rounds.
    Round,
}

/// What the DAgger rounds roll out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Round 0 follows the teacher alone; round k ≥ 1 rolls out teacher-forced (at
    /// `teacher_weight`) and following the teacher with probability `sample_ratio`^k, else
    /// sampling from RSMP (the shipped recipe, for a network that starts untrained).
    #[default]
    Scratch,
    /// CLASH's from a pretrained start: every round, round 0 included, rolls out
    /// teacher-forced and sampled, the sampled rollout following the teacher with probability
    /// `sample_ratio`^(k+1) ([`ss_trainer_CLASH.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/ss_trainer_CLASH.py): 0.75^(⌊it/3000⌋+1)), so a fine-tuned start
    /// is not first trained on the teacher's states alone.
    Pretrained,
}

impl Schedule {
    /// (teacher probability, loss weight) of each rollout of round `round`.
    fn rollouts(self, round: usize, cfg: &RsmpTrainConfig) -> Vec<(f64, f64)> {
        let k = match self {
            Schedule::Scratch if round == 0 => return vec![(1.0, 1.0)],
            Schedule::Scratch => round,
            Schedule::Pretrained => round + 1,
        };
        let mut plan = vec![];
        if cfg.teacher_weight > 0.0 && !cfg.reverted(revert::Revert::Dagger) {
            plan.push((1.0, cfg.teacher_weight));
        }
        plan.push((cfg.sample_ratio.powi(k as i32), 1.0));
        plan
    }
}

/// Copy a planner folder's text encoder, view CNN, dictionaries and configuration into `out`
/// (files already there are kept: a resumed fine-tuning run) and return its configuration.
fn copy_init(init: &Path, out: &Path) -> Result<PlannerConfig, TrainError> {
    let config = clash_rsmp::checkpoint::read_config(init)?;
    std::fs::create_dir_all(out).map_err(TrainError::io(out))?;
    let copy = |rel: &str| -> Result<(), TrainError> {
        let (src, dst) = (init.join(rel), out.join(rel));
        if dst.exists() {
            return Ok(());
        }
        if src.is_dir() {
            std::fs::create_dir_all(&dst).map_err(TrainError::io(&dst))?;
            for e in std::fs::read_dir(&src).map_err(TrainError::io(&src))? {
                let e = e.map_err(TrainError::io(&src))?;
                if e.path().is_file() {
                    let to = dst.join(e.file_name());
                    std::fs::copy(e.path(), &to).map_err(TrainError::io(&to))?;
                }
            }
            Ok(())
        } else {
            std::fs::copy(&src, &dst)
                .map(|_| ())
                .map_err(TrainError::io(&src))
        }
    };
    for rel in [
        PlannerFiles::TEXT,
        PlannerFiles::CNN,
        PlannerFiles::DICTS,
        PlannerFiles::CONFIG,
    ] {
        copy(rel)?;
    }
    Ok(config)
}

/// The sensors of training rollouts: the eval's, with views at `render_*_px`.
pub fn training_sensors(cfg: &RsmpTrainConfig) -> SensorConfig {
    SensorConfig {
        rgb_size_px: cfg.render_rgb_px,
        depth_size_px: cfg.render_depth_px,
        ..SensorConfig::default()
    }
}

impl Default for RsmpTrainConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

impl RsmpTrainConfig {
    /// The short recipe: 4 rounds of 400 episodes and 950 steps, from BERT's initialisation
    /// ([`init::WeightInit::Bert`], which trains far better planners than candle's layer
    /// defaults; docs/rsmp.md, "Initialisation"). The shipped checkpoint used these settings
    /// with 16 rounds of 500 episodes and 2 500 steps (the README's command).
    pub const DEFAULT: Self = Self {
        text_encoder: None,
        vocab_from: Vec::new(),
        cnn_panoramas: 1500,
        cnn_steps: 800,
        view_cnn: labels::ViewCnnRecipe::Conv32,
        cnn_only: false,
        episodes_per_round: 400,
        rounds: 4,
        steps_per_round: 950,
        replay: Replay::All,
        schedule: Schedule::Scratch,
        keep_rollouts: false,
        env_drop: 0.0,
        batch: 16,
        lr: 5e-4,
        warmup_steps: 300,
        sample_ratio: 0.75,
        teacher_weight: 0.25,
        teacher_stop_distance: 1.5,
        success_distance: 3.0,
        calibration_scenes: 10,
        keep_best: false,
        select_scenes: 5,
        select_episodes: 200,
        init: None,
        eval_episodes: 200,
        eval_every: 0,
        checkpoint_every: 500,
        causal: true,
        gated_causal: false,
        split_text_backdoor: false,
        frontdoor_redraw_every: 0,
        text_dicts: dicts::TextDicts::Keywords,
        visual_backdoor_at: clash_rsmp::VisualBackdoorAt::Panorama,
        candidate_logits: clash_rsmp::CandidateLogits::Mean,
        text_layers: 0,
        local_branch: true,
        seed: 0,
        render_rgb_px: 96,
        render_depth_px: 64,
        match_weight: 0.0,
        max_decisions: 15,
        probe_episodes: 0,
        weight_init: init::WeightInit::Bert,
        reverts: Vec::new(),
    };

    /// The command that reproduces a run, kept in the checkpoint's provenance.
    pub fn command_line(&self, out: &Path) -> String {
        let mut s = format!(
            "clash train rsmp --out {} --cnn-panoramas {} --cnn-steps {} --episodes-per-round {} --rounds {} --steps-per-round {} --batch {} --lr {} --warmup-steps {} --sample-ratio {} --teacher-weight {} --teacher-stop-distance {} --calibration-scenes {} --eval-episodes {} --seed {}",
            out.display(), self.cnn_panoramas, self.cnn_steps, self.episodes_per_round, self.rounds,
            self.steps_per_round, self.batch, self.lr, self.warmup_steps, self.sample_ratio,
            self.teacher_weight, self.teacher_stop_distance, self.calibration_scenes,
            self.eval_episodes, self.seed
        );
        s.push_str(&format!(
            " --render-rgb-px {} --render-depth-px {}",
            self.render_rgb_px, self.render_depth_px
        ));
        match self.view_cnn {
            labels::ViewCnnRecipe::Conv32 => {}
            labels::ViewCnnRecipe::Patch64 => s.push_str(" --view-cnn patch64"),
        }
        for v in &self.vocab_from {
            s.push_str(&format!(" --vocab-from {}", v.display()));
        }
        if !self.causal {
            s.push_str(" --no-causal");
        }
        if self.gated_causal {
            s.push_str(" --gated-causal");
        }
        if self.split_text_backdoor {
            s.push_str(" --split-text-backdoor");
        }
        if self.visual_backdoor_at == clash_rsmp::VisualBackdoorAt::Views {
            s.push_str(" --visual-backdoor-at views");
        }
        if self.text_dicts == dicts::TextDicts::Contextual {
            s.push_str(" --text-dicts contextual");
        }
        if self.keep_rollouts {
            s.push_str(" --keep-rollouts");
        }
        if self.frontdoor_redraw_every > 0 {
            s.push_str(&format!(
                " --frontdoor-redraw-every {}",
                self.frontdoor_redraw_every
            ));
        }
        if self.candidate_logits == clash_rsmp::CandidateLogits::Sum {
            s.push_str(" --candidate-logits sum");
        }
        if self.text_layers > 0 {
            s.push_str(&format!(" --text-layers {}", self.text_layers));
        }
        if !self.local_branch {
            s.push_str(" --no-local");
        }
        if let Some(i) = &self.init {
            s.push_str(&format!(" --init {}", i.display()));
        }
        if self.match_weight > 0.0 {
            s.push_str(&format!(" --match-weight {}", self.match_weight));
        }
        if self.replay == Replay::Round {
            s.push_str(" --replay round");
        }
        if self.schedule == Schedule::Pretrained {
            s.push_str(" --schedule pretrained");
        }
        if self.env_drop > 0.0 {
            s.push_str(&format!(" --env-drop {}", self.env_drop));
        }
        if self.max_decisions != Self::DEFAULT.max_decisions {
            s.push_str(&format!(" --max-decisions {}", self.max_decisions));
        }
        if self.probe_episodes > 0 {
            s.push_str(&format!(" --probe-episodes {}", self.probe_episodes));
        }
        if self.weight_init != Self::DEFAULT.weight_init {
            s.push_str(&format!(" --weight-init {}", self.weight_init.name()));
        }
        for r in &self.reverts {
            s.push_str(&format!(" --revert {}", r.name()));
        }
        if self.keep_best {
            s.push_str(&format!(
                " --keep-best --select-scenes {} --select-episodes {}",
                self.select_scenes, self.select_episodes
            ));
        }
        s
    }

    fn reverted(&self, r: revert::Revert) -> bool {
        self.reverts.contains(&r)
    }

    /// The teacher's stop radius: `teacher_stop_distance`, or the success distance where
    /// that fix is reverted.
    pub fn teacher_stop(&self) -> f64 {
        if self.reverted(revert::Revert::TeacherStop) {
            self.success_distance
        } else {
            self.teacher_stop_distance
        }
    }

    fn check(&self) -> Result<(), TrainError> {
        if self.batch == 0 || self.checkpoint_every == 0 {
            return Err(TrainError::Setting(
                "batch and checkpoint_every must be positive".into(),
            ));
        }
        if self.max_decisions == 0 {
            return Err(TrainError::Setting(
                "max_decisions 0 leaves no decision to learn from; give at least 1".into(),
            ));
        }
        if !(self.env_drop.is_finite() && (0.0..1.0).contains(&self.env_drop)) {
            return Err(TrainError::Setting(format!(
                "env_drop {} must lie in [0, 1)",
                self.env_drop
            )));
        }
        if self.keep_best && (self.select_scenes == 0 || self.select_episodes == 0) {
            return Err(TrainError::Setting(
                "--keep-best needs at least one selection scene and episode".into(),
            ));
        }
        if !(self.match_weight.is_finite() && self.match_weight >= 0.0) {
            return Err(TrainError::Setting(format!(
                "match_weight {} must be finite and not negative",
                self.match_weight
            )));
        }
        let unit = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
        if !unit(self.sample_ratio) || !unit(self.teacher_weight) {
            return Err(TrainError::Setting(
                "sample_ratio and teacher_weight must lie in [0, 1]".into(),
            ));
        }
        let cnn_px = self.view_cnn.visual().input_px;
        if self.render_rgb_px < cnn_px || self.render_depth_px < 4 {
            return Err(TrainError::Setting(format!(
                "render_rgb_px {} must be at least the view CNN's {cnn_px} px and render_depth_px at least 4",
                self.render_rgb_px
            )));
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.lr) || !pos(self.teacher_stop_distance) || !pos(self.success_distance) {
            return Err(TrainError::Setting(
                "lr, teacher_stop_distance and success_distance must be positive and finite".into(),
            ));
        }
        Ok(())
    }

    /// The learning rate at optimiser step `step` (0-based): linear warm-up to `lr`, then
    /// cosine decay to `lr / 20` at the last step.
    pub fn lr_at(&self, step: usize) -> f64 {
        if self.reverted(revert::Revert::Dagger) {
            return self.lr;
        }
        let total = (self.rounds * self.steps_per_round).max(1);
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = total.saturating_sub(self.warmup_steps).max(1) as f64;
        let t = ((step - self.warmup_steps) as f64 / span).min(1.0);
        let floor = self.lr / 20.0;
        floor + (self.lr - floor) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

/// What a training run did.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct TrainState {
    pub step: usize,
    /// One point per validation (the learning curve).
    pub history: Vec<CurvePoint>,
    /// Smoothed fused, global and local losses at the last checkpoint.
    #[serde(default)]
    pub last_loss: Option<[f32; 3]>,
    /// With `keep_best`: the best round so far on the selection episodes.
    #[serde(default)]
    pub best: Option<Selected>,
}

pub use clash_rsmp::checkpoint::{CurvePoint, Selected};

/// Stage 1: the pretrained text encoder pruned to the word pieces of every split of `ds`,
/// the `vocab_from` files and the causal keywords, written to `out` in f16.
pub fn export_text(
    ds: &Dataset,
    vocab_from: &[PathBuf],
    src: &Path,
    out: &Path,
) -> Result<PruneReport, TrainError> {
    let mut texts: Vec<String> = Vec::new();
    for split in ["train", "val_seen", "val_unseen", "test"] {
        if let Ok(s) = ds.split(split) {
            texts.extend(
                s.episodes
                    .into_iter()
                    .map(|e| e.instruction.instruction_text),
            );
        }
    }
    for f in vocab_from {
        let s = clash_data::r2r::read_split(f)?;
        texts.extend(
            s.episodes
                .into_iter()
                .map(|e| e.instruction.instruction_text),
        );
    }
    texts.extend(KEYWORDS.iter().map(|s| s.to_string()));
    Ok(export_pruned(src, out, texts.iter().map(String::as_str))?)
}

/// What every stage starts from: the dataset's episodes, the fixed parts (text encoder, view
/// CNN) built or reused, the network initialised, fine-tuned from `init` or resumed.
pub(crate) struct Setup {
    pub t0: std::time::Instant,
    /// Train episodes outside the calibration and selection scenes.
    pub train: Vec<Episode>,
    /// Episodes of the selection scenes (`keep_best`; empty otherwise).
    pub select: Vec<Episode>,
    pub val: Vec<Episode>,
    pub lib: Arc<SceneLibrary>,
    pub planner: Arc<Planner>,
    pub varmap: VarMap,
    pub planner_cfg: PlannerConfig,
    pub rcfg: RsmpConfig,
    pub state: TrainState,
    /// View features and room labels of the CNN's renders, when the CNN was trained here
    /// (the dictionaries are built from them); `None` when it was reused.
    pub views_for_dicts: Option<(Vec<f32>, Vec<usize>)>,
    pub probe: Option<probe::InstructionProbe>,
    /// With `frontdoor_redraw_every`: the pools the front-door members are drawn from.
    pub frontdoor: Option<frontdoor::FrontDoorPools>,
}

/// Train RSMP into `out` on the dataset at `data` (its train split; val_unseen for the
/// periodic success rate). Returns the final state; the checkpoint in `out` loads as the
/// agent loads it.
pub fn train_rsmp(
    data: &Path,
    out: &Path,
    cfg: &RsmpTrainConfig,
    progress: &dyn Progress,
) -> Result<TrainState, TrainError> {
    let Some(mut su) = setup(data, out, cfg, progress)? else {
        return Ok(TrainState::default());
    };
    let sensors = training_sensors(cfg);
    let mut buffer: Vec<DecisionSample> = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut order: Vec<usize> = (0..su.train.len()).collect();
    rand::seq::SliceRandom::shuffle(order.as_mut_slice(), &mut rng);
    let mut opt = optimiser(&su.varmap, cfg, su.state.step)?;
    let kept = cfg
        .keep_rollouts
        .then(|| kept_rollouts::prepare(out, su.state.step == 0, progress))
        .transpose()?;
    for round in 0..cfg.rounds {
        let round_end = (round + 1) * cfg.steps_per_round;
        let eps: Vec<Episode> = (0..cfg.episodes_per_round)
            .map(|k| su.train[order[(round * cfg.episodes_per_round + k) % su.train.len()]].clone())
            .collect();
        let plan = cfg.schedule.rollouts(round, cfg);
        if cfg.replay == Replay::Round {
            buffer.clear();
        }
        for (index, (teacher_prob, weight)) in plan.into_iter().enumerate() {
            let tc = std::time::Instant::now();
            let r = kept_rollouts::RoundRollout {
                round,
                index,
                teacher_prob,
                weight,
                episodes: &eps,
            };
            let (collected, read) = kept_rollouts::collect(
                &su.planner,
                &su.lib,
                sensors,
                cfg,
                &r,
                out,
                kept.as_deref(),
                progress,
            )?;
            progress.report(&format!(
                "round {round}: {} decision steps from {} episodes (teacher p = {teacher_prob:.3}, weight {weight}) {} in {:.0} s",
                collected.len(),
                eps.len(),
                if read { "read from the kept rollouts" } else { "rolled out" },
                tc.elapsed().as_secs_f64()
            ));
            buffer.extend(collected);
        }
        if round == 0 {
            with_dictionaries(&mut su, &buffer, cfg, out)?;
        }
        if su.state.step >= round_end {
            continue;
        }
        optimise_round(
            &mut su, cfg, round, &buffer, &mut opt, &mut rng, out, progress,
        )?;
    }
    finish(su, out, progress)
}

/// Each of `episodes`' instruction states by episode id, encoded in parallel under a progress
/// bar named `what` (the sample caches store no text: it is encoded again on reading).
pub(crate) fn encode_instructions(
    planner: &Planner,
    episodes: &[Episode],
    what: &str,
    progress: &dyn Progress,
) -> Result<std::collections::HashMap<u64, Arc<clash_rsmp::TextStates>>, TrainError> {
    use rayon::prelude::*;
    progress.begin(what, episodes.len());
    let encoded = episodes
        .par_iter()
        .map(|e| {
            let s = planner.encode_text(&e.instruction.instruction_text)?;
            progress.advance(1);
            Ok((e.episode_id, s))
        })
        .collect();
    progress.end();
    encoded
}

/// AdamW on every variable of `varmap`, at the learning rate of `step`.
pub(crate) fn optimiser(
    varmap: &VarMap,
    cfg: &RsmpTrainConfig,
    step: usize,
) -> Result<step::Optimiser, TrainError> {
    let params = ParamsAdamW {
        lr: cfg.lr_at(step),
        weight_decay: 0.01,
        ..Default::default()
    };
    Ok(step::Optimiser::fused(varmap.all_vars(), params)?)
}

/// One round's optimisation on `buffer`, then its validation and checkpoint.
#[allow(clippy::too_many_arguments)]
pub(crate) fn optimise_round(
    su: &mut Setup,
    cfg: &RsmpTrainConfig,
    round: usize,
    buffer: &[DecisionSample],
    opt: &mut step::Optimiser,
    rng: &mut ChaCha8Rng,
    out: &Path,
    progress: &dyn Progress,
) -> Result<(), TrainError> {
    // The state is taken out while `run` borrows the rest of `su`.
    let mut state = std::mem::take(&mut su.state);
    let steps_before = state.step;
    let tt = std::time::Instant::now();
    let run = round_run(su, out);
    let (times, drawn) = train_round(&run, cfg, round, buffer, opt, rng, &mut state, progress)?;
    progress.report(&format!(
        "round {round}: {} optimiser steps in {:.0} s (buffer {} steps; per step: collate {:.1} ms, forward + backward {:.1} ms per half-batch, both halves on the two cores, then gradient sum + AdamW {:.1} ms)",
        state.step - steps_before,
        tt.elapsed().as_secs_f64(),
        buffer.len(),
        times.collate_ms, times.forward_ms, times.backward_ms
    ));
    // The front-door draw in force now is the one the next rollouts, the validation and
    // the checkpoint use (CLASH's inference reads its trainer's last draw).
    if let Some(d) = drawn {
        su.planner = Arc::new(with_dicts(&su.planner, d)?);
    }
    let run = round_run(su, out);
    validate(&run, cfg, round, true, &mut state, progress)?;
    su.state = state;
    save(out, &su.varmap, &su.planner_cfg, &su.state)?;
    if su.state.best.is_some_and(|b| b.step == su.state.step) {
        let (from, to) = (out.join(PlannerFiles::RSMP), out.join(BEST_WEIGHTS));
        std::fs::copy(&from, &to).map_err(TrainError::io(&to))?;
    }
    Ok(())
}

fn round_run<'a>(su: &'a Setup, out: &'a Path) -> RoundRun<'a> {
    RoundRun {
        planner: &su.planner,
        varmap: &su.varmap,
        planner_cfg: &su.planner_cfg,
        lib: &su.lib,
        val: &su.val,
        select: &su.select,
        probe: su.probe.as_ref(),
        frontdoor: su.frontdoor.as_ref(),
        out,
        t0: su.t0,
    }
}

/// `planner` with other dictionaries (its network, CNN and text encoder reloaded or shared).
fn with_dicts(planner: &Planner, dicts: Dictionaries) -> Result<Planner, TrainError> {
    Ok(Planner {
        config: planner.config.clone(),
        rsmp: planner.rsmp.clone(),
        cnn: planner.cnn.clone(),
        dicts,
        text: TextEncoder::load(&planner.text.dir, planner.text.max_len)?,
        dir: planner.dir.clone(),
    })
}

/// `keep_best`'s copy of the best round's weights (kept: a rerun with more rounds may find
/// no better one).
pub const BEST_WEIGHTS: &str = "best-rsmp.safetensors";
/// The last round's weights of a finished `keep_best` run (whose `rsmp.safetensors` is the
/// best round's), from which a rerun with more rounds goes on.
pub const LAST_WEIGHTS: &str = "last-rsmp.safetensors";

/// The confounder dictionaries, built from `buffer` (and the CNN's renders) when the folder
/// had none, else the folder's that [`setup`] loaded; the planner then uses them (its
/// network variables are shared).
pub(crate) fn with_dictionaries(
    su: &mut Setup,
    buffer: &[DecisionSample],
    cfg: &RsmpTrainConfig,
    out: &Path,
) -> Result<(), TrainError> {
    let dicts = match &su.views_for_dicts {
        Some((feats, rooms)) => {
            let d =
                dicts::build_dictionaries(&su.planner, &su.rcfg, feats, rooms, buffer, cfg.seed)?;
            save_dictionaries(&out.join(PlannerFiles::DICTS), &d)?;
            contextual_if_asked(d, &su.planner.text, &su.rcfg, &su.train, cfg, out)?
        }
        None => su.planner.dicts.clone(),
    };
    dicts.check_complete(&su.rcfg)?;
    if cfg.frontdoor_redraw_every > 0 && su.rcfg.causal.frontdoor {
        su.frontdoor = Some(frontdoor_pools(su, buffer, cfg, out)?);
    }
    su.planner = Arc::new(Planner {
        config: su.planner_cfg.clone(),
        rsmp: su.planner.rsmp.clone(),
        cnn: su.planner.cnn.clone(),
        dicts,
        text: TextEncoder::load(&out.join(PlannerFiles::TEXT), 80)?,
        dir: out.to_path_buf(),
    });
    Ok(())
}

/// `d` with GOAT's text dictionary over the train instructions when `cfg` asks for it and
/// `d` is not one yet (or was written before the landmark mask, which the split back-door
/// reads), saved in the folder.
fn contextual_if_asked(
    d: Dictionaries,
    text: &TextEncoder,
    rcfg: &RsmpConfig,
    train: &[Episode],
    cfg: &RsmpTrainConfig,
    out: &Path,
) -> Result<Dictionaries, TrainError> {
    let stale = d.text_backdoor_prior.is_none()
        || (rcfg.causal.split_text_backdoor && d.text_backdoor_is_landmark.is_none());
    if cfg.text_dicts != dicts::TextDicts::Contextual || !stale {
        return Ok(d);
    }
    let texts: Vec<&str> = train
        .iter()
        .map(|e| e.instruction.instruction_text.as_str())
        .collect();
    let d = dicts::contextual_text_backdoor(text, rcfg, &texts, d)?;
    save_dictionaries(&out.join(PlannerFiles::DICTS), &d)?;
    Ok(d)
}

/// The dictionaries of the first rollouts (round 0's, and the instruction probe's): the
/// folder's, copied from `--init` or a resumed run's (with GOAT's text dictionary when
/// asked), so a fine-tuning run's first sampled rollouts act with its planner's own; zeros of
/// the right shapes when the CNN was trained now and stage 3 builds them after round 0.
fn start_dictionaries(
    fresh_cnn: bool,
    text: &TextEncoder,
    rcfg: &RsmpConfig,
    train: &[Episode],
    cfg: &RsmpTrainConfig,
    out: &Path,
) -> Result<Dictionaries, TrainError> {
    if fresh_cnn {
        return Ok(Dictionaries::zeros(rcfg, &Device::Cpu)?);
    }
    let d = clash_rsmp::checkpoint::load_dictionaries(&out.join(PlannerFiles::DICTS), rcfg)?;
    contextual_if_asked(d, text, rcfg, train, cfg, out)
}

/// The pools of `frontdoor_redraw_every`: the folder's, else built from `buffer` and kept
/// there (a resumed run, whose buffer is collected again, draws from the same pools).
fn frontdoor_pools(
    su: &Setup,
    buffer: &[DecisionSample],
    cfg: &RsmpTrainConfig,
    out: &Path,
) -> Result<frontdoor::FrontDoorPools, TrainError> {
    let path = out.join(frontdoor::POOL_FILE);
    if path.is_file() {
        return frontdoor::FrontDoorPools::load(&path);
    }
    let c = &su.rcfg;
    let pools = frontdoor::FrontDoorPools::from_samples(
        buffer,
        c.text_dim,
        c.view_dim,
        c.causal.frontdoor_clusters,
        cfg.seed,
    )?;
    pools.save(&path)?;
    Ok(pools)
}

/// The final configuration (with the learning curve and the time) and a check that the
/// checkpoint loads as the agent will load it.
pub(crate) fn finish(
    su: Setup,
    out: &Path,
    progress: &dyn Progress,
) -> Result<TrainState, TrainError> {
    let mut final_cfg = su.planner_cfg.clone();
    final_cfg.provenance.history.clone_from(&su.state.history);
    final_cfg.provenance.seconds = Some(su.t0.elapsed().as_secs_f64());
    if let Some(best) = su.state.best {
        let (weights, best_file, last) = (
            out.join(PlannerFiles::RSMP),
            out.join(BEST_WEIGHTS),
            out.join(LAST_WEIGHTS),
        );
        // The network's own weights are the last round's (a resumed run loaded them from
        // `last`), so a rerun of a finished run writes the same files again.
        su.varmap.save(&last)?;
        std::fs::copy(&best_file, &weights).map_err(TrainError::io(&best_file))?;
        final_cfg.provenance.selected = Some(best);
        progress.report(&format!(
            "kept round {} (step {}): SR {:.3}, NE {:.2} m on the held-out selection episodes",
            best.round, best.step, best.sr, best.ne
        ));
    }
    write_config(out, &final_cfg)?;
    Planner::load(out)?;
    progress.report(&format!(
        "checkpoint written to {} ({:.0} s)",
        out.display(),
        su.t0.elapsed().as_secs_f64()
    ));
    Ok(su.state)
}

/// Everything before the optimisation: stages 1 (text encoder) and 2 (view CNN), the
/// network, and the weights it starts from. `None` with `cnn_only`, after the CNN.
pub(crate) fn setup(
    data: &Path,
    out: &Path,
    cfg: &RsmpTrainConfig,
    progress: &dyn Progress,
) -> Result<Option<Setup>, TrainError> {
    cfg.check()?;
    let t0 = std::time::Instant::now();
    let ds = Dataset::new(data);
    let sp = splits(&ds, cfg)?;
    std::fs::create_dir_all(out).map_err(TrainError::io(out))?;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));

    // 0. Fine-tuning: the starting planner's fixed parts (text encoder, view CNN,
    // dictionaries, configuration) become this folder's, so the stages below reuse them.
    let init_cfg = match &cfg.init {
        Some(init) => Some(copy_init(init, out)?),
        None => None,
    };
    let text = text_encoder(&ds, out, cfg, progress)?;
    let Some((cnn, visual, views_for_dicts)) = view_cnn(data, out, cfg, &lib, progress)? else {
        return Ok(None);
    };
    let rcfg = network_config(cfg, visual, text.hidden(), init_cfg.as_ref())?;
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let rsmp = Rsmp::new(&rcfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let planner_cfg = PlannerConfig {
        format_version: FORMAT_VERSION,
        rsmp: rcfg.clone(),
        visual,
        provenance: clash_rsmp::checkpoint::Provenance {
            command: Some(cfg.command_line(out)),
            data: Some(data.display().to_string()),
            calibration_scenes: sp.calibration_scenes,
            selection_scenes: sp.select_scenes,
            ..Default::default()
        },
    };
    let dicts = start_dictionaries(views_for_dicts.is_some(), &text, &rcfg, &sp.train, cfg, out)?;
    let planner = Arc::new(Planner {
        config: planner_cfg.clone(),
        rsmp,
        cnn,
        dicts,
        text,
        dir: out.to_path_buf(),
    });
    let state = start_weights(out, cfg, &varmap, progress)?;
    let probe = instruction_probe(&planner, &lib, &sp.val, cfg, progress)?;
    Ok(Some(Setup {
        t0,
        train: sp.train,
        select: sp.select,
        val: sp.val,
        lib,
        planner,
        varmap,
        planner_cfg,
        rcfg,
        state,
        views_for_dicts,
        probe,
        frontdoor: None,
    }))
}

/// The episodes a run uses: train (less the held-out calibration scenes and, with
/// `keep_best`, the selection scenes), the selection episodes, val_unseen.
struct Splits {
    train: Vec<Episode>,
    select: Vec<Episode>,
    val: Vec<Episode>,
    calibration_scenes: Vec<String>,
    select_scenes: Vec<String>,
}

fn splits(ds: &Dataset, cfg: &RsmpTrainConfig) -> Result<Splits, TrainError> {
    let all_train = ds.split("train")?.episodes;
    let calibration_scenes = crate::scenes::held_out_scenes(&all_train, cfg.calibration_scenes);
    let (train, _calibration) = crate::scenes::split_by_scenes(all_train, &calibration_scenes);
    let select_scenes = if cfg.keep_best {
        crate::scenes::held_out_scenes(&train, cfg.select_scenes)
    } else {
        Vec::new()
    };
    let (train, select) = crate::scenes::split_by_scenes(train, &select_scenes);
    if train.is_empty() {
        return Err(TrainError::Setting(format!(
            "holding out {} calibration scenes leaves no train episodes",
            cfg.calibration_scenes
        )));
    }
    Ok(Splits {
        train,
        select,
        val: ds.split("val_unseen")?.episodes,
        calibration_scenes,
        select_scenes,
    })
}

/// Stage 1, the text encoder: the folder's, else exported (pruned to the data's word pieces)
/// from the pretrained one.
fn text_encoder(
    ds: &Dataset,
    out: &Path,
    cfg: &RsmpTrainConfig,
    progress: &dyn Progress,
) -> Result<TextEncoder, TrainError> {
    let text_dir = out.join(PlannerFiles::TEXT);
    if !text_dir.join("model.safetensors").is_file() {
        let src = cfg
            .text_encoder
            .clone()
            .or_else(clash_rsmp::text::default_pretrained_dir)
            .ok_or_else(|| {
                TrainError::Setting(format!(
                    "no pretrained text encoder given; {}",
                    clash_rsmp::text::PRETRAINED_HELP
                ))
            })?;
        let report = export_text(ds, &cfg.vocab_from, &src, &text_dir)?;
        progress.report(&format!(
            "text encoder: vocabulary {} → {} word pieces ({} texts), {:.1} MB in f16",
            report.vocab_before,
            report.vocab_after,
            report.texts,
            report.bytes as f64 / 1e6
        ));
    }
    Ok(TextEncoder::load(&text_dir, 80)?)
}

/// The view CNN, its sizes, and (when it was trained now) a sample of view features for
/// the dictionaries, which need the trained CNN.
type CnnStage = (ViewCnn, VisualConfig, Option<(Vec<f32>, Vec<usize>)>);

/// Stage 2, the view CNN: the folder's (with its dictionaries), else trained. `None` after
/// it with `cnn_only`.
fn view_cnn(
    data: &Path,
    out: &Path,
    cfg: &RsmpTrainConfig,
    lib: &Arc<SceneLibrary>,
    progress: &dyn Progress,
) -> Result<Option<CnnStage>, TrainError> {
    let cnn_path = out.join(PlannerFiles::CNN);
    let reuse_cnn = cnn_path.is_file() && out.join(PlannerFiles::DICTS).is_file();
    // A CNN already in the folder keeps the sizes it was trained with: a resumed run's
    // config says which; a CNN copied in without a config is taken as the recipe's.
    let visual = if reuse_cnn && out.join(PlannerFiles::CONFIG).is_file() {
        clash_rsmp::checkpoint::read_config(out)?.visual
    } else {
        cfg.view_cnn.visual()
    };
    let (cnn, views_for_dicts) = if reuse_cnn {
        (load_module(&cnn_path, |vb| ViewCnn::new(visual, vb))?, None)
    } else {
        let (cnn, feats) = cnn::train_cnn(cfg, data, out, lib, visual, progress)?;
        (cnn, Some(feats))
    };
    if cfg.cnn_only {
        progress.report(&format!(
            "view CNN in {}; stopping there (cnn_only)",
            cnn_path.display()
        ));
        return Ok(None);
    }
    Ok(Some((cnn, visual, views_for_dicts)))
}

/// The network to train: the recipe's switches on the tiny sizes, or with `--init` the
/// starting planner's own (a switch that would change its shape is refused, naming it).
fn network_config(
    cfg: &RsmpTrainConfig,
    visual: VisualConfig,
    text_hidden: usize,
    init_cfg: Option<&PlannerConfig>,
) -> Result<RsmpConfig, TrainError> {
    let mut rcfg = RsmpConfig::tiny(visual.view_dim(), text_hidden);
    if !cfg.causal {
        rcfg.causal = clash_rsmp::CausalConfig::all(false);
    }
    rcfg.causal.gated = cfg.gated_causal && cfg.causal;
    rcfg.causal.split_text_backdoor = cfg.split_text_backdoor && cfg.causal;
    if rcfg.causal.split_text_backdoor && cfg.text_dicts != dicts::TextDicts::Contextual {
        return Err(TrainError::Setting(
            "--split-text-backdoor attends to the direction and landmark rows of GOAT's dictionary: add --text-dicts contextual".into(),
        ));
    }
    rcfg.causal.visual_backdoor_at = cfg.visual_backdoor_at;
    rcfg.candidate_logits = cfg.candidate_logits;
    rcfg.text_layers = cfg.text_layers;
    rcfg.local_branch = cfg.local_branch;
    rcfg.match_head = cfg.match_weight > 0.0;
    rcfg.reverted = revert::Revert::network(&cfg.reverts);
    let Some(c) = init_cfg else {
        return Ok(rcfg);
    };
    // The weights must fit: the network is the starting planner's.
    if !rcfg.reverted.is_none() && rcfg.reverted != c.rsmp.reverted {
        return Err(TrainError::Setting(
            "--revert way-back / candidate-position change the network, and --init starts from another planner's; train from scratch to revert them".into(),
        ));
    }
    let asked_other = (cfg.candidate_logits != RsmpTrainConfig::DEFAULT.candidate_logits
        && cfg.candidate_logits != c.rsmp.candidate_logits)
        || (cfg.text_layers != 0 && cfg.text_layers != c.rsmp.text_layers);
    if asked_other {
        return Err(TrainError::Setting(format!(
            "--candidate-logits and --text-layers shape a new network; the --init planner {} brings its own ({:?}, {} text layers)",
            cfg.init.as_deref().unwrap_or(Path::new("")).display(),
            c.rsmp.candidate_logits,
            c.rsmp.text_layers
        )));
    }
    if !cfg.visual_backdoor_at.is_default()
        && cfg.visual_backdoor_at != c.rsmp.causal.visual_backdoor_at
    {
        return Err(TrainError::Setting(format!(
            "--visual-backdoor-at changes the network, and the --init planner {} has its visual back-door at {:?}",
            cfg.init.as_deref().unwrap_or(Path::new("")).display(),
            c.rsmp.causal.visual_backdoor_at
        )));
    }
    if cfg.gated_causal && !c.rsmp.causal.gated {
        return Err(TrainError::Setting(format!(
            "--gated-causal changes the network, and the --init planner {} has no gates; pretrain a gated one",
            cfg.init.as_deref().unwrap_or(Path::new("")).display()
        )));
    }
    if cfg.split_text_backdoor && !c.rsmp.causal.split_text_backdoor {
        return Err(TrainError::Setting(format!(
            "--split-text-backdoor changes the network, and the --init planner {} has one text back-door attention; pretrain a split one",
            cfg.init.as_deref().unwrap_or(Path::new("")).display()
        )));
    }
    rcfg = c.rsmp.clone();
    if cfg.match_weight > 0.0 && !rcfg.match_head {
        return Err(TrainError::Setting(format!(
            "--match-weight needs a network with a matching head, and the --init planner {} has none",
            cfg.init.as_deref().unwrap_or(Path::new("")).display()
        )));
    }
    Ok(rcfg)
}

/// The weights the run starts from, and its state: a resumed run's (its last round's
/// weights), the `--init` planner's, or drawn from the seed.
fn start_weights(
    out: &Path,
    cfg: &RsmpTrainConfig,
    varmap: &VarMap,
    progress: &dyn Progress,
) -> Result<TrainState, TrainError> {
    let state_path = out.join("state.json");
    let state: TrainState = match std::fs::read_to_string(&state_path) {
        Ok(s) => serde_json::from_str(&s).map_err(|source| TrainError::Json {
            path: state_path.clone(),
            source,
        })?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => TrainState::default(),
        Err(e) => return Err(TrainError::io(&state_path)(e)),
    };
    let rsmp_path = out.join(PlannerFiles::RSMP);
    if state.step > 0 {
        let mut vm = varmap.clone();
        // A finished --keep-best run shipped its best round; it goes on from its last.
        let last = out.join(LAST_WEIGHTS);
        vm.load(if last.is_file() { &last } else { &rsmp_path })?;
        progress.report(&format!("resuming at step {}", state.step));
    } else if let Some(init) = &cfg.init {
        let mut vm = varmap.clone();
        let from = init.join(PlannerFiles::RSMP);
        vm.load(&from)?;
        progress.report(&format!("fine-tuning from {}", from.display()));
    } else {
        let (drawn, zeroed) = init::initialise(varmap, cfg.weight_init, cfg.seed)?;
        if drawn + zeroed > 0 {
            progress.report(&format!(
                "weights: {} initialisation ({drawn} tensors drawn from N(0, {}²), {zeroed} biases zeroed)",
                cfg.weight_init.name(),
                init::BERT_STD
            ));
        }
    }
    Ok(state)
}

/// The instruction probe's teacher states on val_unseen (`probe_episodes` of them).
fn instruction_probe(
    planner: &Arc<Planner>,
    lib: &Arc<SceneLibrary>,
    val: &[Episode],
    cfg: &RsmpTrainConfig,
    progress: &dyn Progress,
) -> Result<Option<probe::InstructionProbe>, TrainError> {
    if cfg.probe_episodes == 0 {
        return Ok(None);
    }
    let tp = std::time::Instant::now();
    let p = probe::InstructionProbe::collect(
        planner,
        lib,
        val,
        cfg.probe_episodes,
        cfg.teacher_stop_distance,
        progress,
    )?;
    progress.report(&format!(
        "instruction probe: {} teacher states of {} val_unseen episodes, with their own and with shuffled instructions ({:.0} s)",
        p.score_states(),
        p.episodes,
        tp.elapsed().as_secs_f64()
    ));
    Ok(Some(p))
}

/// What one round's optimisation works on.
pub struct RoundRun<'a> {
    pub planner: &'a Arc<Planner>,
    pub varmap: &'a VarMap,
    pub planner_cfg: &'a PlannerConfig,
    pub lib: &'a Arc<SceneLibrary>,
    pub val: &'a [Episode],
    /// The selection episodes of `keep_best`.
    pub select: &'a [Episode],
    /// The instruction probe scored at every validation, if on.
    pub probe: Option<&'a probe::InstructionProbe>,
    /// The pools of `frontdoor_redraw_every`.
    pub frontdoor: Option<&'a frontdoor::FrontDoorPools>,
    pub out: &'a Path,
    pub t0: std::time::Instant,
}

/// Mean time per optimiser step of a round, by part.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepTimes {
    pub collate_ms: f64,
    pub forward_ms: f64,
    pub backward_ms: f64,
}

/// The learning curve: the smoothed losses, and greedy RSMP on the first `eval_episodes` of
/// val_unseen (with the instruction probe, if on).
fn validate(
    run: &RoundRun,
    cfg: &RsmpTrainConfig,
    round: usize,
    round_end: bool,
    state: &mut TrainState,
    progress: &dyn Progress,
) -> Result<(), TrainError> {
    // Every entry has the smoothed fused, global and local losses at this point.
    let mut entry = CurvePoint {
        round,
        step: state.step,
        loss: state.last_loss.map(|l| l.map(f64::from)),
        ..CurvePoint::default()
    };
    if let Some(p) = run.probe {
        let s = p.score(run.planner)?;
        progress.report(&format!(
            "round {round}, step {}: instruction probe top-1 {:.3} own / {:.3} shuffled (gap ± {:.3}), NLL {:.3} / {:.3} ({} states); first decisions {:.3} / {:.3} ({} states)",
            state.step, s.top1_given, s.top1_shuffled, s.top1_gap_se, s.nll_given, s.nll_shuffled, s.states,
            s.first_top1_given, s.first_top1_shuffled, s.first_states
        ));
        entry.probe = Some(s);
    }
    if cfg.eval_episodes > 0 {
        let tv = std::time::Instant::now();
        let v = val_success(
            run.planner,
            run.lib,
            SensorConfig::default(),
            run.val,
            cfg.eval_episodes,
            cfg.success_distance,
        )?;
        progress.report(&format!(
            "round {round}, step {}: val_unseen SR {:.3}, node OSR {:.3}, NE {:.2} m ({} episodes, {:.0} s); {:.0} s in all",
            state.step,
            v.sr,
            v.osr_nodes,
            v.ne,
            v.episodes,
            tv.elapsed().as_secs_f64(),
            run.t0.elapsed().as_secs_f64()
        ));
        entry.val_unseen_sr = Some(v.sr);
        entry.val_unseen_osr_nodes = Some(v.osr_nodes);
        entry.val_unseen_ne = Some(v.ne);
        entry.episodes = Some(v.episodes);
    }
    // Selection only where a round's checkpoint is written (not at `eval_every`'s points).
    if cfg.keep_best && round_end {
        let v = val_success(
            run.planner,
            run.lib,
            SensorConfig::default(),
            run.select,
            cfg.select_episodes,
            cfg.success_distance,
        )?;
        let here = Selected {
            round,
            step: state.step,
            sr: v.sr,
            ne: v.ne,
        };
        progress.report(&format!(
            "round {round}, step {}: selection SR {:.3}, NE {:.2} m ({} held-out train episodes){}",
            state.step,
            v.sr,
            v.ne,
            v.episodes,
            if here.beats(&state.best) {
                ", the best so far"
            } else {
                ""
            }
        ));
        entry.select_sr = Some(v.sr);
        entry.select_ne = Some(v.ne);
        if here.beats(&state.best) {
            state.best = Some(here);
        }
    }
    entry.seconds = run.t0.elapsed().as_secs_f64();
    state.history.push(entry);
    Ok(())
}

/// One DAgger round's optimisation: AdamW steps on batches sampled from `buffer` (the
/// weighted fused + global + local cross entropies of [`clash_rsmp::Rsmp::losses`]) until
/// `state.step` reaches the round's end, at the learning rate of [`RsmpTrainConfig::lr_at`],
/// with checkpoints (and the val_unseen success rate every `eval_every` steps if set).
/// With `frontdoor_redraw_every`, the front-door members are drawn again on schedule (each
/// draw written to the folder's dictionaries at once); the last draw is returned.
#[allow(clippy::too_many_arguments)]
pub fn train_round(
    run: &RoundRun,
    cfg: &RsmpTrainConfig,
    round: usize,
    buffer: &[DecisionSample],
    opt: &mut step::Optimiser,
    rng: &mut ChaCha8Rng,
    state: &mut TrainState,
    progress: &dyn Progress,
) -> Result<(StepTimes, Option<Dictionaries>), TrainError> {
    let planner = run.planner;
    let mut drawn: Option<(u64, Dictionaries)> = None;
    let total_steps = cfg.rounds * cfg.steps_per_round;
    let round_end = (round + 1) * cfg.steps_per_round;
    if buffer.is_empty() {
        return Err(TrainError::NothingCollected);
    }
    progress.begin(&format!("train r{round}"), round_end - state.step);
    // Loss of the uniform choice among the selectable slots, for reference.
    let uniform = buffer
        .iter()
        .map(|s| (1 + s.nodes.iter().filter(|n| n.ghost).count()) as f64)
        .map(f64::ln)
        .sum::<f64>()
        / buffer.len().max(1) as f64;
    let mut ema: Option<[f32; 4]> = None;
    let (mut tc, mut tf, mut tb, mut n) = (0f64, 0f64, 0f64, 0usize);
    while state.step < round_end {
        opt.set_learning_rate(cfg.lr_at(state.step));
        if let (Some(pools), true) = (run.frontdoor, cfg.frontdoor_redraw_every > 0) {
            let index = frontdoor::draw_index(state.step, cfg.frontdoor_redraw_every);
            if drawn.as_ref().is_none_or(|(i, _)| *i != index) {
                let d = pools.dictionaries(&planner.dicts, index, cfg.seed)?;
                save_dictionaries(&run.out.join(PlannerFiles::DICTS), &d)?;
                drawn = Some((index, d));
            }
        }
        let dicts = drawn.as_ref().map_or(&planner.dicts, |(_, d)| d);
        let idx: Vec<&DecisionSample> = (0..cfg.batch)
            .map(|_| &buffer[rng.gen_range(0..buffer.len())])
            .collect();
        let done = step::optimiser_step(planner, dicts, run.varmap, cfg, &idx, state.step, opt)?;
        let l = done.losses;
        (tc, tf, tb, n) = (
            tc + done.collate_s,
            tf + done.forward_backward_s,
            tb + done.optimiser_s,
            n + 1,
        );
        if !l.iter().all(|v| v.is_finite()) {
            return Err(TrainError::Setting(format!(
                "the loss became non-finite at step {} (fused, global, local: {l:?}); lower --lr",
                state.step
            )));
        }
        let e = ema.map_or(l, |e| [0, 1, 2, 3].map(|i| 0.98 * e[i] + 0.02 * l[i]));
        ema = Some(e);
        state.step += 1;
        progress.advance(1);
        report_losses(progress, cfg, state.step, e, uniform);
        if state.step.is_multiple_of(cfg.checkpoint_every) || state.step == total_steps {
            state.last_loss = Some([e[0], e[1], e[2]]);
            save(run.out, run.varmap, run.planner_cfg, state)?;
        }
        if cfg.eval_every > 0 && state.step.is_multiple_of(cfg.eval_every) {
            validate(run, cfg, round, false, state, progress)?;
            save(run.out, run.varmap, run.planner_cfg, state)?;
        }
    }
    progress.end();
    state.last_loss = ema.map(|e| [e[0], e[1], e[2]]);
    let per = |t: f64| 1e3 * t / n.max(1) as f64;
    let times = StepTimes {
        collate_ms: per(tc),
        forward_ms: per(tf),
        backward_ms: per(tb),
    };
    Ok((times, drawn.map(|(_, d)| d)))
}

/// The smoothed losses (fused, global, local, matching) after `step`: on the progress bar
/// every 10 steps, in the log every 250 beside the uniform choice's loss.
fn report_losses(
    progress: &dyn Progress,
    cfg: &RsmpTrainConfig,
    step: usize,
    e: [f32; 4],
    uniform: f64,
) {
    let matching = if cfg.match_weight > 0.0 {
        format!(" match {:.3}", e[3])
    } else {
        String::new()
    };
    if step.is_multiple_of(10) {
        progress.status(&format!(
            "loss fused {:.3} global {:.3} local {:.3}{matching} lr {:.1e}",
            e[0],
            e[1],
            e[2],
            cfg.lr_at(step)
        ));
    }
    if step.is_multiple_of(250) {
        tracing::info!(
            "step {step}: loss fused {:.3} global {:.3} local {:.3}{matching} (uniform {uniform:.3})",
            e[0],
            e[1],
            e[2]
        );
    }
}

fn save(
    out: &Path,
    varmap: &VarMap,
    cfg: &PlannerConfig,
    state: &TrainState,
) -> Result<(), TrainError> {
    varmap.save(out.join(PlannerFiles::RSMP))?;
    // The working weights are `rsmp.safetensors` again (a finished --keep-best run went on).
    let last = out.join(LAST_WEIGHTS);
    if last.is_file() {
        std::fs::remove_file(&last).map_err(TrainError::io(&last))?;
    }
    write_config(out, cfg)?;
    let path = out.join("state.json");
    let text = serde_json::to_string_pretty(state).map_err(|source| TrainError::Json {
        path: path.clone(),
        source,
    })?;
    std::fs::write(&path, text).map_err(TrainError::io(&path))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_schedules_roll_out_as_documented() {
        let cfg = RsmpTrainConfig::DEFAULT;
        let (w, r) = (cfg.teacher_weight, cfg.sample_ratio);
        assert_eq!(Schedule::Scratch.rollouts(0, &cfg), [(1.0, 1.0)]);
        assert_eq!(
            Schedule::Scratch.rollouts(2, &cfg),
            [(1.0, w), (r * r, 1.0)]
        );
        // CLASH's from a pretrained start: sampled from the first round on, at 0.75^(k+1).
        assert_eq!(Schedule::Pretrained.rollouts(0, &cfg), [(1.0, w), (r, 1.0)]);
        assert_eq!(
            Schedule::Pretrained.rollouts(1, &cfg),
            [(1.0, w), (r * r, 1.0)]
        );
        let no_teacher = RsmpTrainConfig {
            teacher_weight: 0.0,
            ..RsmpTrainConfig::DEFAULT
        };
        assert_eq!(Schedule::Pretrained.rollouts(0, &no_teacher), [(r, 1.0)]);
    }
}
