//! `clash train rsmp`: the arguments of [`clash_train::rsmp::train_rsmp`], which documents
//! the stages.

use crate::dataset::ensure_builtin;
use crate::progress::Bars;
use anyhow::Result;
use clash_train::rsmp::RsmpTrainConfig;
use std::path::PathBuf;

/// The library's defaults are the flags' defaults.
const D: RsmpTrainConfig = RsmpTrainConfig::DEFAULT;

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
    #[arg(long, default_value_t = D.cnn_panoramas)]
    cnn_panoramas: usize,
    #[arg(long, default_value_t = D.cnn_steps)]
    cnn_steps: usize,
    /// How the view CNN is built and trained: conv32 (the shipped checkpoint's) or patch64
    /// (64 px patch convolutions with colour labels; give --render-rgb-px 128).
    #[arg(long, value_enum, default_value_t = D.view_cnn)]
    view_cnn: clash_train::rsmp::labels::ViewCnnRecipe,
    /// Train and report the view CNN, then stop (no dictionaries, no DAgger).
    #[arg(long)]
    cnn_only: bool,
    /// Train episodes rolled out per DAgger round.
    #[arg(long, default_value_t = D.episodes_per_round)]
    episodes_per_round: usize,
    /// DAgger rounds (round 0 is the teacher alone with `--schedule scratch`).
    #[arg(long, default_value_t = D.rounds)]
    rounds: usize,
    /// Optimiser steps after each round's collection.
    #[arg(long, default_value_t = D.steps_per_round)]
    steps_per_round: usize,
    /// Which decision steps a round's optimisation samples: all (every round's, one growing
    /// buffer; the shipped recipe) or round (only this round's fresh rollouts, CLASH's
    /// online rule).
    #[arg(long, value_enum, default_value_t = D.replay)]
    replay: clash_train::rsmp::Replay,
    /// Rounds: scratch (round 0 the teacher alone) or pretrained (CLASH's: sampled from round 0).
    #[arg(long, value_enum, default_value_t = D.schedule)]
    schedule: clash_train::rsmp::Schedule,
    /// Keep every round's rollouts in OUT/rollouts/ (the features in f16, ~50 MB a round), so
    /// a resumed run reads the finished rounds instead of rolling them out again; a run that
    /// starts from step 0 empties the folder.
    #[arg(long)]
    keep_rollouts: bool,
    /// EnvDrop in the DAgger rollouts (CLASH: 0.3; 0: off): one dropout mask over the view
    /// features' channels per episode, on every view the episode sees.
    #[arg(long, default_value_t = D.env_drop, value_parser = crate::cmd::numeric::unit)]
    env_drop: f64,
    #[arg(long, default_value_t = D.batch, value_parser = crate::cmd::numeric::at_least_one)]
    batch: usize,
    /// Peak learning rate (linear warm-up, then cosine decay to lr / 20).
    #[arg(long, default_value_t = D.lr, value_parser = crate::cmd::numeric::positive)]
    lr: f64,
    #[arg(long, default_value_t = D.warmup_steps)]
    warmup_steps: usize,
    /// Round k ≥ 1 follows the teacher with probability sample_ratio^k, else samples from
    /// RSMP (CLASH: 0.75).
    #[arg(long, default_value_t = D.sample_ratio, value_parser = crate::cmd::numeric::unit)]
    sample_ratio: f64,
    /// Loss weight of the teacher-forced rollouts of rounds ≥ 1 (CLASH: 0.25; 0 skips them).
    #[arg(long, default_value_t = D.teacher_weight, value_parser = crate::cmd::numeric::non_negative)]
    teacher_weight: f64,
    /// The teacher stops within this geodesic distance of the goal (ETPNav/CLASH: 1.5 m).
    #[arg(long, default_value_t = D.teacher_stop_distance, value_parser = crate::cmd::numeric::positive)]
    teacher_stop_distance: f64,
    /// Success distance of the learning curve's validation.
    #[arg(long, default_value_t = D.success_distance, value_parser = crate::cmd::numeric::positive)]
    success_distance: f64,
    /// Train scenes held out of training for `clash calibrate`.
    #[arg(long, default_value_t = D.calibration_scenes)]
    calibration_scenes: usize,
    /// Ship the best round instead of the last: after every round greedy RSMP runs on
    /// --select-episodes episodes of --select-scenes train houses held out of training
    /// (never val_unseen), and the round with the highest SR (ties: lower NE) is kept.
    #[arg(long)]
    keep_best: bool,
    /// Train houses held out for --keep-best's selection.
    #[arg(long, default_value_t = D.select_scenes, requires = "keep_best")]
    select_scenes: usize,
    /// Episodes of the selection houses scored after every round (--keep-best).
    #[arg(long, default_value_t = D.select_episodes, requires = "keep_best")]
    select_episodes: usize,
    /// val_unseen episodes of the learning curve (after every round).
    #[arg(long, default_value_t = D.eval_episodes)]
    eval_episodes: usize,
    /// Also validate every this many optimiser steps (0: after rounds only).
    #[arg(long, default_value_t = D.eval_every)]
    eval_every: usize,
    #[arg(long, default_value_t = D.checkpoint_every)]
    checkpoint_every: usize,
    /// Side of the RGB views of training rollouts and of the patch64 CNN's renders
    /// (evaluation renders 224; the view CNN reads 32×32 or 64×64 area averages).
    #[arg(long, default_value_t = D.render_rgb_px)]
    render_rgb_px: usize,
    /// Side of the depth views of training rollouts.
    #[arg(long, default_value_t = D.render_depth_px)]
    render_depth_px: usize,
    /// Train without the causal modules (ablation).
    #[arg(long)]
    no_causal: bool,
    /// CLASH's gates on the causal modules: each module's output is blended with its input by
    /// a learned sigmoid gate (closed, the module is off), and the text back-door and
    /// front-door run side by side, summed, then gated.
    #[arg(long, conflicts_with = "no_causal")]
    gated_causal: bool,
    /// CLASH's text back-door: one attention over the dictionary's direction rows and another
    /// over its landmark rows, their outputs summed with the front-door's before the gate
    /// (with --gated-causal and --text-dicts contextual). A new network only.
    #[arg(long, requires = "gated_causal", conflicts_with = "no_causal")]
    split_text_backdoor: bool,
    /// Front-door dictionaries as CLASH's trainer makes them: one random member of each of
    /// the 24 K-means clusters of trajectory-level rows (mean instruction state, mean view
    /// feature, mean map-node feature of each training trajectory), drawn again every N
    /// optimiser steps (CLASH: 3000); the checkpoint keeps the last draw. 0: the K-means
    /// centres of token, view and node rows, fixed (the shipped recipe).
    #[arg(long, default_value_t = D.frontdoor_redraw_every, conflicts_with = "no_causal")]
    frontdoor_redraw_every: usize,
    /// The text back-door dictionary: keywords or contextual (GOAT's, with frequency priors).
    /// Rebuilt over an --init planner's.
    #[arg(long, value_enum, default_value_t = D.text_dicts, conflicts_with = "no_causal")]
    text_dicts: clash_train::rsmp::dicts::TextDicts,
    /// Where the visual back-door acts: panorama (attention from each encoded view to the
    /// room-type prototypes, after the panorama encoder; every checkpoint so far) or views
    /// (CLASH's: the prior-weighted mean of the prototypes added to every view's embedding
    /// before the panorama encoder). A new network only.
    #[arg(long, value_enum, default_value_t = D.visual_backdoor_at, conflicts_with = "no_causal")]
    visual_backdoor_at: clash_rsmp::VisualBackdoorAt,
    /// How a ghost seen from here takes its candidates' local logits: mean (every
    /// checkpoint so far) or sum (CLASH's released code). A new network only.
    #[arg(long, value_enum, default_value_t = D.candidate_logits)]
    candidate_logits: clash_rsmp::CandidateLogits,
    /// Trainable self-attention layers over the frozen text encoder's states (CLASH fine-tunes
    /// its BERT; 0: none, the shipped network). A new network only.
    #[arg(long, default_value_t = D.text_layers)]
    text_layers: usize,
    /// Train without the local branch (ablation).
    #[arg(long)]
    no_local: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Fine-tune from this planner folder (e.g. `models/rsmp-tiny` on REVERIE-style data):
    /// its text encoder, view CNN, dictionaries and network are copied into --out, and its
    /// weights start the DAgger rounds.
    #[arg(long)]
    init: Option<PathBuf>,
    /// Weight of the auxiliary instruction–path matching loss (0: off, the shipped recipe):
    /// a head on the [CLS] states tells each sample's own instruction from another's, which
    /// scene priors alone cannot do.
    #[arg(long, default_value_t = D.match_weight, value_parser = crate::cmd::numeric::non_negative)]
    match_weight: f64,
    /// Decision steps of each training rollout (the eval's 15; the last one's state is
    /// labelled, then the agent stops); 1 keeps only each episode's first decision, so a
    /// round can roll out many more episodes (instructions) in the same time.
    #[arg(long, default_value_t = D.max_decisions)]
    max_decisions: usize,
    /// val_unseen episodes of the instruction probe, scored after every round: the
    /// planner's agreement with the teacher on their teacher states with the episodes' own
    /// and with shuffled instructions (0: off). Equal scores: it does not read the words.
    #[arg(long, default_value_t = D.probe_episodes)]
    probe_episodes: usize,
    /// How a network trained from scratch starts: bert (N(0, 0.02²) weights and embeddings,
    /// zero biases, as DUET and CLASH start theirs; the shipped checkpoint's) or kaiming
    /// (candle's layer defaults, with which the previous checkpoints were trained). Not used
    /// with --init.
    #[arg(long, value_enum, default_value_t = D.weight_init)]
    weight_init: clash_train::rsmp::init::WeightInit,
    /// Undo one of issue 11's fixes (repeatable), to measure what it did: way-back (DUET's
    /// way-back rule, no navigation types on candidates), branch-losses (fused loss only),
    /// teacher-stop (the teacher stops at the success distance), false-stops (label STOP
    /// where no ghost is reachable), candidate-position (no graph position on candidates),
    /// dagger (argmax rollouts, no teacher-forced ones, constant learning rate). Not for
    /// planners meant to be used (docs/rsmp.md, "What each fix did").
    #[arg(long = "revert", value_enum)]
    reverts: Vec<clash_train::rsmp::revert::Revert>,
    /// What to run: `full` (every stage, DAgger from scratch or from --init), `pretrain`
    /// (single-step action prediction on the teacher paths of the train split and of
    /// --augment's generated houses, --rounds × --steps-per-round steps on the whole sample
    /// set) or `finetune` (the DAgger rounds from the --init planner, e.g. a pretrained one).
    #[arg(long, value_enum, default_value_t = Stage::Full)]
    stage: Stage,
    /// The pretraining corpus of `--stage pretrain`, a `clash gen --augment` folder.
    #[arg(long)]
    augment: Option<PathBuf>,
    /// Where `--stage pretrain` keeps its rolled-out samples (f16 features, keyed by the view
    /// CNN's hash); default AUGMENT/cache, else OUT/cache.
    #[arg(long)]
    feature_cache: Option<PathBuf>,
}

/// `clash train rsmp --stage`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Stage {
    Full,
    Pretrain,
    Finetune,
}

impl RsmpArgs {
    fn config(&self) -> RsmpTrainConfig {
        RsmpTrainConfig {
            text_encoder: self.text_encoder.clone(),
            vocab_from: self.vocab_from.clone(),
            cnn_panoramas: self.cnn_panoramas,
            cnn_steps: self.cnn_steps,
            view_cnn: self.view_cnn,
            cnn_only: self.cnn_only,
            episodes_per_round: self.episodes_per_round,
            rounds: self.rounds,
            steps_per_round: self.steps_per_round,
            replay: self.replay,
            schedule: self.schedule,
            keep_rollouts: self.keep_rollouts,
            env_drop: self.env_drop,
            batch: self.batch,
            lr: self.lr,
            warmup_steps: self.warmup_steps,
            sample_ratio: self.sample_ratio,
            teacher_weight: self.teacher_weight,
            teacher_stop_distance: self.teacher_stop_distance,
            success_distance: self.success_distance,
            calibration_scenes: self.calibration_scenes,
            keep_best: self.keep_best,
            select_scenes: self.select_scenes,
            select_episodes: self.select_episodes,
            eval_episodes: self.eval_episodes,
            eval_every: self.eval_every,
            checkpoint_every: self.checkpoint_every,
            causal: !self.no_causal,
            gated_causal: self.gated_causal,
            split_text_backdoor: self.split_text_backdoor,
            frontdoor_redraw_every: self.frontdoor_redraw_every,
            text_dicts: self.text_dicts,
            visual_backdoor_at: self.visual_backdoor_at,
            candidate_logits: self.candidate_logits,
            text_layers: self.text_layers,
            local_branch: !self.no_local,
            seed: self.seed,
            render_rgb_px: self.render_rgb_px,
            render_depth_px: self.render_depth_px,
            init: self.init.clone(),
            match_weight: self.match_weight,
            max_decisions: self.max_decisions,
            probe_episodes: self.probe_episodes,
            weight_init: self.weight_init,
            reverts: self.reverts.clone(),
        }
    }
}

pub fn run(a: RsmpArgs) -> Result<()> {
    let data = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let cfg = a.config();
    if a.stage != Stage::Pretrain && (a.augment.is_some() || a.feature_cache.is_some()) {
        anyhow::bail!("--augment and --feature-cache belong to --stage pretrain");
    }
    match a.stage {
        Stage::Full | Stage::Finetune => {
            if a.stage == Stage::Finetune && a.init.is_none() {
                anyhow::bail!(
                    "--stage finetune needs --init PLANNER (e.g. the --out of a --stage pretrain run)"
                );
            }
            clash_train::rsmp::train_rsmp(&data, &a.out, &cfg, &Bars::default())?;
        }
        Stage::Pretrain => {
            if a.init.is_some() {
                anyhow::bail!(
                    "--stage pretrain starts a network; --init belongs to --stage finetune"
                );
            }
            let pre = clash_train::rsmp::pretrain::PretrainData {
                augment: a.augment.clone(),
                cache_dir: a.feature_cache.clone(),
            };
            clash_train::rsmp::pretrain::pretrain_rsmp(
                &data,
                &pre,
                &a.out,
                &cfg,
                &Bars::default(),
            )?;
        }
    }
    Ok(())
}
