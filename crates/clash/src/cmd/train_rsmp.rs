//! `clash train rsmp`: the arguments of [`clash_train::rsmp::train_rsmp`], which documents
//! the stages.

use crate::dataset::ensure_builtin;
use crate::progress::Bars;
use anyhow::Result;
use clash_train::rsmp::RsmpTrainConfig;
use std::path::PathBuf;

#[derive(clap::Args, Clone)]
pub struct RsmpArgs {
    /// Dataset directory; the built-in default when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Checkpoint folder to write.
    #[arg(long, default_value = "models/rsmp-tiny")]
    out: PathBuf,
    /// Folder of the pretrained text encoder (model.safetensors, tokenizer.json, config.json);
    /// default $CLASH_MINILM_DIR.
    #[arg(long)]
    text_encoder: Option<PathBuf>,
    /// Extra R2R-CE split files whose instructions the pruned vocabulary must cover.
    #[arg(long)]
    vocab_from: Vec<PathBuf>,
    /// Panoramas rendered for the view CNN (12 views each).
    #[arg(long, default_value_t = 1500)]
    cnn_panoramas: usize,
    #[arg(long, default_value_t = 800)]
    cnn_steps: usize,
    /// Train episodes rolled out per DAgger round.
    #[arg(long, default_value_t = 1000)]
    episodes_per_round: usize,
    /// DAgger rounds (round 0 is the teacher alone).
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Optimiser steps after each round's collection.
    #[arg(long, default_value_t = 1300)]
    steps_per_round: usize,
    #[arg(long, default_value_t = 16)]
    batch: usize,
    #[arg(long, default_value_t = 5e-4)]
    lr: f64,
    /// Probability of following the teacher in rounds ≥ 1 (CLASH: 0.75).
    #[arg(long, default_value_t = 0.75)]
    sample_ratio: f64,
    /// The teacher stops within this geodesic distance of the goal.
    #[arg(long, default_value_t = 3.0)]
    success_distance: f64,
    /// val_unseen episodes for the periodic success rate.
    #[arg(long, default_value_t = 60)]
    eval_episodes: usize,
    #[arg(long, default_value_t = 1300)]
    eval_every: usize,
    #[arg(long, default_value_t = 500)]
    checkpoint_every: usize,
    /// Train without the causal modules (ablation).
    #[arg(long)]
    no_causal: bool,
    /// Train without the local branch (ablation).
    #[arg(long)]
    no_local: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

impl RsmpArgs {
    fn config(&self) -> RsmpTrainConfig {
        RsmpTrainConfig {
            text_encoder: self.text_encoder.clone(),
            vocab_from: self.vocab_from.clone(),
            cnn_panoramas: self.cnn_panoramas,
            cnn_steps: self.cnn_steps,
            episodes_per_round: self.episodes_per_round,
            rounds: self.rounds,
            steps_per_round: self.steps_per_round,
            batch: self.batch,
            lr: self.lr,
            sample_ratio: self.sample_ratio,
            success_distance: self.success_distance,
            eval_episodes: self.eval_episodes,
            eval_every: self.eval_every,
            checkpoint_every: self.checkpoint_every,
            causal: !self.no_causal,
            local_branch: !self.no_local,
            seed: self.seed,
        }
    }
}

pub fn run(a: RsmpArgs) -> Result<()> {
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    clash_train::rsmp::train_rsmp(&data, &a.out, &a.config(), &Bars::default())?;
    Ok(())
}
