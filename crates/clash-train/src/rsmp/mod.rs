//! RSMP training on the built-in world, in stages that each leave a file in the output
//! folder (a re-run skips the stages whose files exist):
//!
//! 1. `text/` — the pretrained text encoder pruned to the data's word pieces, in f16
//!    ([`export_text`]);
//! 2. `cnn.safetensors` — the view CNN, trained on renders of the train scenes with the free
//!    room-type and object labels ([`cnn::train_cnn`]);
//! 3. `dictionaries.safetensors` — the confounder dictionaries ([`dicts::build_dictionaries`]);
//! 4. `rsmp.safetensors` — imitation learning with DAgger: round 0 follows the teacher, later
//!    rounds follow it with probability `sample_ratio` (CLASH: 0.75) and RSMP's argmax
//!    otherwise; every round's decision steps join one buffer that AdamW samples from
//!    ([`train_round`]). Checkpoints every `checkpoint_every` steps (`state.json` holds the
//!    step); a resumed run reloads the weights and recollects the buffer (round 0 with the
//!    teacher, later rounds with the resumed weights), and AdamW's moments start again from
//!    zero.

pub mod cnn;
pub mod dicts;
pub mod labels;

use crate::rollouts::{rollouts, val_success};
use crate::{Progress, TrainError};
use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use clash_agent::rsmp::RsmpMode;
use clash_core::{Episode, SensorConfig};
use clash_data::Dataset;
use clash_rsmp::checkpoint::{
    load_module, save_dictionaries, write_config, PlannerConfig, PlannerFiles, FORMAT_VERSION,
};
use clash_rsmp::dict::KEYWORDS;
use clash_rsmp::text::{export_pruned, PruneReport, TextEncoder};
use clash_rsmp::visual::ViewCnn;
use clash_rsmp::{DecisionSample, Dictionaries, Planner, Rsmp, RsmpConfig};
use clash_world::SceneLibrary;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Settings of `clash train rsmp` (the defaults are the shipped checkpoint's).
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
    /// Train episodes rolled out per DAgger round.
    pub episodes_per_round: usize,
    /// DAgger rounds (round 0 is the teacher alone).
    pub rounds: usize,
    /// Optimiser steps after each round's collection.
    pub steps_per_round: usize,
    pub batch: usize,
    pub lr: f64,
    /// Probability of following the teacher in rounds ≥ 1 (CLASH: 0.75).
    pub sample_ratio: f64,
    /// The teacher stops within this geodesic distance of the goal.
    pub success_distance: f64,
    /// val_unseen episodes for the periodic success rate.
    pub eval_episodes: usize,
    pub eval_every: usize,
    pub checkpoint_every: usize,
    /// The causal modules (off: the ablation).
    pub causal: bool,
    /// The local branch (off: the ablation).
    pub local_branch: bool,
    pub seed: u64,
}

impl Default for RsmpTrainConfig {
    fn default() -> Self {
        Self {
            text_encoder: None,
            vocab_from: Vec::new(),
            cnn_panoramas: 1500,
            cnn_steps: 800,
            episodes_per_round: 1000,
            rounds: 3,
            steps_per_round: 1300,
            batch: 16,
            lr: 5e-4,
            sample_ratio: 0.75,
            success_distance: 3.0,
            eval_episodes: 60,
            eval_every: 1300,
            checkpoint_every: 500,
            causal: true,
            local_branch: true,
            seed: 0,
        }
    }
}

impl RsmpTrainConfig {
    /// The command that reproduces a run, kept in the checkpoint's provenance.
    pub fn command_line(&self, out: &Path) -> String {
        let mut s = format!(
            "clash train rsmp --out {} --cnn-panoramas {} --cnn-steps {} --episodes-per-round {} --rounds {} --steps-per-round {} --batch {} --lr {} --sample-ratio {} --seed {}",
            out.display(), self.cnn_panoramas, self.cnn_steps, self.episodes_per_round, self.rounds,
            self.steps_per_round, self.batch, self.lr, self.sample_ratio, self.seed
        );
        for v in &self.vocab_from {
            s.push_str(&format!(" --vocab-from {}", v.display()));
        }
        if !self.causal {
            s.push_str(" --no-causal");
        }
        if !self.local_branch {
            s.push_str(" --no-local");
        }
        s
    }

    fn check(&self) -> Result<(), TrainError> {
        if self.batch == 0 || self.checkpoint_every == 0 || self.eval_every == 0 {
            return Err(TrainError::Setting(
                "batch, checkpoint_every and eval_every must be positive".into(),
            ));
        }
        Ok(())
    }
}

/// What a training run did.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct TrainState {
    pub step: usize,
    /// One entry per validation: step, loss, val_unseen SR, seconds.
    pub history: Vec<serde_json::Value>,
}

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

/// Train RSMP into `out` on the dataset at `data` (its train split; val_unseen for the
/// periodic success rate). Returns the final state; the checkpoint in `out` loads as the
/// agent loads it.
pub fn train_rsmp(
    data: &Path,
    out: &Path,
    cfg: &RsmpTrainConfig,
    progress: &dyn Progress,
) -> Result<TrainState, TrainError> {
    cfg.check()?;
    let t0 = std::time::Instant::now();
    let ds = Dataset::new(data);
    let train = ds.split("train")?.episodes;
    let val = ds.split("val_unseen")?.episodes;
    std::fs::create_dir_all(out).map_err(TrainError::io(out))?;
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));

    // 1. Text encoder.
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
        let report = export_text(&ds, &cfg.vocab_from, &src, &text_dir)?;
        progress.report(&format!(
            "text encoder: vocabulary {} → {} word pieces ({} texts), {:.1} MB in f16",
            report.vocab_before,
            report.vocab_after,
            report.texts,
            report.bytes as f64 / 1e6
        ));
    }
    let text = TextEncoder::load(&text_dir, 80)?;

    // 2. View CNN (+ a sample of view features for the dictionaries, which need the trained
    // CNN).
    let visual = labels::visual_config();
    let cnn_path = out.join(PlannerFiles::CNN);
    let (cnn, views_for_dicts) = if cnn_path.is_file() && out.join(PlannerFiles::DICTS).is_file() {
        (load_module(&cnn_path, |vb| ViewCnn::new(visual, vb))?, None)
    } else {
        let (cnn, feats) = cnn::train_cnn(cfg, data, out, &lib, visual, progress)?;
        (cnn, Some(feats))
    };

    let mut rcfg = RsmpConfig::tiny(visual.view_dim(), text.hidden());
    if !cfg.causal {
        rcfg.causal = clash_rsmp::CausalConfig::all(false);
    }
    rcfg.local_branch = cfg.local_branch;
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let rsmp = Rsmp::new(&rcfg, VarBuilder::from_varmap(&varmap, DType::F32, &dev))?;
    let planner_cfg = PlannerConfig {
        format_version: FORMAT_VERSION,
        rsmp: rcfg.clone(),
        visual,
        provenance: serde_json::json!({ "command": cfg.command_line(out), "data": data.display().to_string() }),
    };
    let mut planner = Arc::new(Planner {
        config: planner_cfg.clone(),
        rsmp,
        cnn,
        dicts: Dictionaries::zeros(&rcfg, &dev)?,
        text,
        dir: out.to_path_buf(),
    });

    // Resume.
    let state_path = out.join("state.json");
    let mut state: TrainState = match std::fs::read_to_string(&state_path) {
        Ok(s) => serde_json::from_str(&s).map_err(|source| TrainError::Json {
            path: state_path.clone(),
            source,
        })?,
        Err(_) => TrainState::default(),
    };
    let rsmp_path = out.join(PlannerFiles::RSMP);
    if state.step > 0 {
        let mut vm = varmap.clone();
        vm.load(&rsmp_path)?;
        progress.report(&format!("resuming at step {}", state.step));
    }

    let sensors = SensorConfig::default();
    let mut buffer: Vec<DecisionSample> = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut order: Vec<usize> = (0..train.len()).collect();
    rand::seq::SliceRandom::shuffle(order.as_mut_slice(), &mut rng);
    let params = ParamsAdamW {
        lr: cfg.lr,
        weight_decay: 0.01,
        ..Default::default()
    };
    let mut opt = AdamW::new(varmap.all_vars(), params)?;
    for round in 0..cfg.rounds {
        let round_end = (round + 1) * cfg.steps_per_round;
        let eps: Vec<Episode> = (0..cfg.episodes_per_round)
            .map(|k| train[order[(round * cfg.episodes_per_round + k) % train.len()]].clone())
            .collect();
        let teacher_prob = if round == 0 { 1.0 } else { cfg.sample_ratio };
        let tc = std::time::Instant::now();
        let collected = rollouts(
            &planner,
            &lib,
            sensors,
            &eps,
            RsmpMode::Dagger { teacher_prob },
            cfg.success_distance,
            &format!("round {round}"),
            progress,
        )?
        .samples;
        progress.report(&format!(
            "round {round}: {} decision steps from {} episodes (teacher p = {teacher_prob}) in {:.0} s",
            collected.len(),
            eps.len(),
            tc.elapsed().as_secs_f64()
        ));
        buffer.extend(collected);
        if round == 0 {
            let dict_path = out.join(PlannerFiles::DICTS);
            let dicts = match &views_for_dicts {
                Some((feats, rooms)) => {
                    let d = dicts::build_dictionaries(
                        &planner, &rcfg, feats, rooms, &buffer, cfg.seed,
                    )?;
                    save_dictionaries(&dict_path, &d)?;
                    d
                }
                None => clash_rsmp::checkpoint::load_dictionaries(&dict_path, &rcfg)?,
            };
            // Same network (its variables are shared), now with the dictionaries.
            planner = Arc::new(Planner {
                config: planner_cfg.clone(),
                rsmp: planner.rsmp.clone(),
                cnn: planner.cnn.clone(),
                dicts,
                text: TextEncoder::load(&text_dir, 80)?,
                dir: out.to_path_buf(),
            });
        }
        if state.step >= round_end {
            continue;
        }
        let run = RoundRun {
            planner: &planner,
            varmap: &varmap,
            planner_cfg: &planner_cfg,
            lib: &lib,
            val: &val,
            out,
            t0,
        };
        let steps_before = state.step;
        let tt = std::time::Instant::now();
        train_round(
            &run, cfg, round, &buffer, &mut opt, &mut rng, &mut state, progress,
        )?;
        progress.report(&format!(
            "round {round}: {} optimiser steps in {:.0} s (buffer {} steps)",
            state.step - steps_before,
            tt.elapsed().as_secs_f64(),
            buffer.len()
        ));
    }
    let mut final_cfg = planner_cfg.clone();
    final_cfg.provenance["history"] =
        serde_json::to_value(&state.history).map_err(|source| TrainError::Json {
            path: out.join(PlannerFiles::CONFIG),
            source,
        })?;
    final_cfg.provenance["seconds"] = serde_json::json!(t0.elapsed().as_secs_f64());
    write_config(out, &final_cfg)?;
    // The written checkpoint must load as the agent will load it.
    Planner::load(out)?;
    progress.report(&format!(
        "checkpoint written to {} ({:.0} s)",
        out.display(),
        t0.elapsed().as_secs_f64()
    ));
    Ok(state)
}

/// What one round's optimisation works on.
pub struct RoundRun<'a> {
    pub planner: &'a Arc<Planner>,
    pub varmap: &'a VarMap,
    pub planner_cfg: &'a PlannerConfig,
    pub lib: &'a Arc<SceneLibrary>,
    pub val: &'a [Episode],
    pub out: &'a Path,
    pub t0: std::time::Instant,
}

/// One DAgger round's optimisation: AdamW steps on batches sampled from `buffer` (cross
/// entropy of the fused logits against the teacher's slot) until `state.step` reaches the
/// round's end, with checkpoints and the periodic val_unseen success rate.
#[allow(clippy::too_many_arguments)]
pub fn train_round(
    run: &RoundRun,
    cfg: &RsmpTrainConfig,
    round: usize,
    buffer: &[DecisionSample],
    opt: &mut AdamW,
    rng: &mut ChaCha8Rng,
    state: &mut TrainState,
    progress: &dyn Progress,
) -> Result<(), TrainError> {
    let dev = Device::Cpu;
    let planner = run.planner;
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
    let mut ema: Option<f32> = None;
    while state.step < round_end {
        let idx: Vec<&DecisionSample> = (0..cfg.batch)
            .map(|_| &buffer[rng.gen_range(0..buffer.len())])
            .collect();
        let labels: Vec<u32> = idx.iter().map(|s| s.label.unwrap_or(0)).collect();
        let batch = planner.batch(&idx)?;
        let out = planner.rsmp.forward(&batch, &planner.dicts, true)?;
        let labels = Tensor::from_vec(labels, cfg.batch, &dev)?;
        let loss = clash_rsmp::model::cross_entropy(&out.fused, &labels)?;
        opt.backward_step(&loss)?;
        let l = loss.to_scalar::<f32>()?;
        let e = ema.map_or(l, |e| 0.98 * e + 0.02 * l);
        ema = Some(e);
        state.step += 1;
        progress.advance(1);
        if state.step.is_multiple_of(10) {
            progress.status(&format!("loss {e:.3}"));
        }
        if state.step.is_multiple_of(250) {
            tracing::info!("step {}: loss {e:.3} (uniform {uniform:.3})", state.step);
        }
        if state.step.is_multiple_of(cfg.checkpoint_every) || state.step == total_steps {
            save(run.out, run.varmap, run.planner_cfg, state)?;
        }
        if state.step.is_multiple_of(cfg.eval_every) || state.step == total_steps {
            let sr = val_success(
                planner,
                run.lib,
                SensorConfig::default(),
                run.val,
                cfg.eval_episodes,
                cfg.success_distance,
            )?;
            let secs = run.t0.elapsed().as_secs_f64();
            progress.report(&format!(
                "step {}/{total_steps}: loss {e:.3}, val_unseen SR {sr:.3} ({} episodes), {secs:.0} s",
                state.step,
                cfg.eval_episodes.min(run.val.len()),
            ));
            state.history.push(serde_json::json!({"step": state.step, "loss": e, "val_unseen_sr": sr, "seconds": secs}));
            save(run.out, run.varmap, run.planner_cfg, state)?;
        }
    }
    progress.end();
    Ok(())
}

fn save(
    out: &Path,
    varmap: &VarMap,
    cfg: &PlannerConfig,
    state: &TrainState,
) -> Result<(), TrainError> {
    varmap.save(out.join(PlannerFiles::RSMP))?;
    write_config(out, cfg)?;
    let path = out.join("state.json");
    let text = serde_json::to_string_pretty(state).map_err(|source| TrainError::Json {
        path: path.clone(),
        source,
    })?;
    std::fs::write(&path, text).map_err(TrainError::io(&path))?;
    Ok(())
}
