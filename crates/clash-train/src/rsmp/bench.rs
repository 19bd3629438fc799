//! `clash bench train`: the trainer's optimiser step timed with the one-pass kernels
//! ([`clash_nn::fused`], [`clash_nn::adamw`]) and with the baseline they replaced — candle's
//! composed ops and candle-nn's AdamW after a tensor-op gradient sum — on the same planner,
//! the same buffer, the same batches and dropout masks, in one process. The first step's
//! losses of the two must agree (float rounding) before a ratio is reported.

use super::step::{optimiser_step, Optimiser};
use super::{revert, training_sensors, RsmpTrainConfig};
use crate::rollouts::rollouts_reverted;
use crate::{Progress, TrainError};
use candle_core::{DType, Device, Tensor};
use candle_nn::{ParamsAdamW, VarBuilder, VarMap};
use clash_agent::rsmp::RsmpMode;
use clash_data::Dataset;
use clash_rsmp::checkpoint::PlannerFiles;
use clash_rsmp::{DecisionSample, Planner, Rsmp};
use clash_world::SceneLibrary;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// One implementation's timings, milliseconds per optimiser step.
#[derive(Debug, Clone, Serialize)]
pub struct ModeTimes {
    /// The whole step (both halves, then the update).
    pub step_ms: Vec<f64>,
    /// Forward + backward of a half-batch (the mean of the two, which run at once).
    pub forward_backward_ms: Vec<f64>,
    /// Gradient mean and parameter update.
    pub optimiser_ms: Vec<f64>,
    /// Fused, global and local losses of every step.
    pub losses: Vec<[f32; 3]>,
}

/// What `clash bench train` measured.
#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    pub planner: String,
    pub episodes: usize,
    /// Decision steps in the buffer the batches are drawn from.
    pub buffer: usize,
    pub batch: usize,
    pub warmup_steps: usize,
    pub steps: usize,
    /// The process's `CANDLE_NUM_THREADS` (clash sets 1 unless it is given).
    pub candle_num_threads: String,
    pub composed: ModeTimes,
    pub fused: ModeTimes,
    /// Largest relative difference of the first step's three losses between the two.
    pub first_step_loss_rel_diff: f64,
    /// The same step in PyTorch, when asked for and torch is there.
    pub torch: Option<super::bench_torch::TorchStep>,
}

/// The largest relative difference of three losses (`b` against `a`), NaN if any is NaN
/// (`f64::max` would drop a NaN loss).
pub(crate) fn max_rel_diff(a: [f32; 3], b: [f32; 3]) -> f64 {
    (0..3)
        .map(|i| ((a[i] - b[i]).abs() / a[i].abs().max(1e-6)) as f64)
        .fold(0f64, |m, r| {
            if m.is_nan() || r.is_nan() {
                f64::NAN
            } else {
                m.max(r)
            }
        })
}

/// A trainable copy of the planner in `dir`: its network's weights in a `VarMap`.
pub fn trainable_planner(dir: &Path) -> Result<(Planner, VarMap), TrainError> {
    let mut planner = Planner::load(dir)?;
    let varmap = VarMap::new();
    let rsmp = Rsmp::new(
        &planner.config.rsmp,
        VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
    )?;
    let mut vm = varmap.clone();
    vm.load(dir.join(PlannerFiles::RSMP))?;
    planner.rsmp = rsmp;
    Ok((planner, varmap))
}

/// Write into `out` a planner of DUET's sizes (`RsmpConfig::base`: hidden 768, 12 heads,
/// 3072 intermediate, 2 panorama and 4 cross-modal layers) with fresh random weights, on the
/// planner in `from`'s features, dictionaries, text encoder and every other choice: the
/// `base` network of `clash bench train`, which nobody ships.
pub fn base_sized_copy(from: &Path, out: &Path) -> Result<(), TrainError> {
    let mut cfg = clash_rsmp::checkpoint::read_config(from)?;
    cfg.rsmp = cfg.rsmp.with_base_sizes();
    cfg.provenance = clash_rsmp::checkpoint::Provenance {
        made_by: Some(
            "clash bench train --size base: random weights, not a trained planner".into(),
        ),
        from: Some(from.display().to_string()),
        ..Default::default()
    };
    let text_out = out.join(PlannerFiles::TEXT);
    std::fs::create_dir_all(&text_out).map_err(TrainError::io(&text_out))?;
    for name in [PlannerFiles::CNN, PlannerFiles::DICTS] {
        copy_file(&from.join(name), &out.join(name))?;
    }
    for entry in std::fs::read_dir(from.join(PlannerFiles::TEXT))
        .map_err(TrainError::io(from.join(PlannerFiles::TEXT)))?
    {
        let entry = entry.map_err(TrainError::io(from.join(PlannerFiles::TEXT)))?;
        copy_file(&entry.path(), &text_out.join(entry.file_name()))?;
    }
    clash_rsmp::checkpoint::write_config(out, &cfg)?;
    let vm = VarMap::new();
    Rsmp::new(
        &cfg.rsmp,
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )?;
    vm.save(out.join(PlannerFiles::RSMP))?;
    Ok(())
}

fn copy_file(from: &Path, to: &Path) -> Result<(), TrainError> {
    std::fs::copy(from, to)
        .map(drop)
        .map_err(TrainError::io(from))
}

pub(crate) fn snapshot(vm: &VarMap) -> Result<HashMap<String, Tensor>, TrainError> {
    let vars = vm
        .data()
        .lock()
        .map_err(|_| TrainError::Setting("the VarMap's lock is poisoned".into()))?;
    vars.iter()
        .map(|(k, v)| Ok((k.clone(), v.as_tensor().copy()?)))
        .collect()
}

fn restore(vm: &VarMap, from: &HashMap<String, Tensor>) -> Result<(), TrainError> {
    let vars = vm
        .data()
        .lock()
        .map_err(|_| TrainError::Setting("the VarMap's lock is poisoned".into()))?;
    for (k, v) in vars.iter() {
        let Some(t) = from.get(k) else {
            return Err(TrainError::Setting(format!("no snapshot of `{k}`")));
        };
        v.set(t)?;
    }
    Ok(())
}

/// The teacher's decision steps on the first `episodes` train episodes of `data`, and how
/// many episodes there were.
fn teacher_buffer(
    planner: &Arc<Planner>,
    data: &Path,
    episodes: usize,
    cfg: &RsmpTrainConfig,
    progress: &dyn Progress,
) -> Result<(usize, Vec<DecisionSample>), TrainError> {
    let eps: Vec<_> = Dataset::new(data)
        .split("train")?
        .episodes
        .into_iter()
        .take(episodes)
        .collect();
    let lib = Arc::new(SceneLibrary::new(data.join("scenes"), Default::default()));
    let buffer = rollouts_reverted(
        planner,
        &lib,
        training_sensors(cfg),
        &eps,
        RsmpMode::Dagger { teacher_prob: 1.0 },
        (cfg.teacher_stop(), revert::Revert::teacher(&[])),
        0.0,
        cfg.max_decisions,
        "teacher rollouts",
        progress,
    )?
    .samples;
    if buffer.is_empty() {
        return Err(TrainError::NothingCollected);
    }
    Ok((eps.len(), buffer))
}

/// What each implementation's timed steps start from and run on.
struct Timed<'a> {
    planner: &'a Arc<Planner>,
    varmap: &'a VarMap,
    cfg: &'a RsmpTrainConfig,
    buffer: &'a [DecisionSample],
    start: &'a HashMap<String, Tensor>,
    warmup: usize,
    steps: usize,
}

impl Timed<'_> {
    /// `warmup + steps` optimiser steps from the planner's own weights, with the one-pass
    /// kernels (`fused`) or candle's composed ops; the steps after the warm-up are timed.
    fn run(&self, fused: bool, progress: &dyn Progress) -> Result<ModeTimes, TrainError> {
        let (cfg, varmap) = (self.cfg, self.varmap);
        clash_nn::fused::set_enabled(fused);
        restore(varmap, self.start)?;
        let params = ParamsAdamW {
            lr: cfg.lr,
            weight_decay: 0.01,
            ..Default::default()
        };
        let mut opt = if fused {
            Optimiser::fused(varmap.all_vars(), params)?
        } else {
            Optimiser::candle(varmap.all_vars(), params)?
        };
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let mut t = ModeTimes {
            step_ms: vec![],
            forward_backward_ms: vec![],
            optimiser_ms: vec![],
            losses: vec![],
        };
        let label = if fused {
            "one-pass kernels"
        } else {
            "composed ops"
        };
        progress.begin(label, self.warmup + self.steps);
        for step in 0..self.warmup + self.steps {
            let idx: Vec<&DecisionSample> = (0..cfg.batch)
                .map(|_| &self.buffer[rng.gen_range(0..self.buffer.len())])
                .collect();
            let clock = std::time::Instant::now();
            let planner = self.planner;
            let done = optimiser_step(planner, &planner.dicts, varmap, cfg, &idx, step, &mut opt)?;
            let whole = clock.elapsed().as_secs_f64();
            t.losses
                .push([done.losses[0], done.losses[1], done.losses[2]]);
            if step >= self.warmup {
                t.step_ms.push(1e3 * whole);
                t.forward_backward_ms.push(1e3 * done.forward_backward_s);
                t.optimiser_ms.push(1e3 * done.optimiser_s);
            }
            progress.advance(1);
        }
        progress.end();
        Ok(t)
    }
}

/// Roll out the teacher on the first `episodes` train episodes of `data`, then time
/// `warmup + steps` optimiser steps of batch `batch` with each implementation, each from
/// the planner's own weights.
#[allow(clippy::too_many_arguments)]
pub fn bench_training_steps(
    planner_dir: &Path,
    data: &Path,
    episodes: usize,
    batch: usize,
    warmup: usize,
    steps: usize,
    torch: Option<&super::bench_torch::TorchRun>,
    progress: &dyn Progress,
) -> Result<TrainBench, TrainError> {
    let (planner, varmap) = trainable_planner(planner_dir)?;
    let planner = Arc::new(planner);
    let cfg = RsmpTrainConfig {
        batch,
        ..Default::default()
    };
    let (n_episodes, buffer) = teacher_buffer(&planner, data, episodes, &cfg, progress)?;
    let start = snapshot(&varmap)?;
    let timed = Timed {
        planner: &planner,
        varmap: &varmap,
        cfg: &cfg,
        buffer: &buffer,
        start: &start,
        warmup,
        steps,
    };
    let run = |fused: bool| timed.run(fused, progress);
    let composed = run(false);
    let fused = run(true);
    // Whatever happened, the process goes on with the kernels on, as it started.
    clash_nn::fused::set_enabled(true);
    restore(&varmap, &start)?;
    let (composed, fused) = (composed?, fused?);
    let (a, b) = (composed.losses[0], fused.losses[0]);
    let rel = max_rel_diff(a, b);
    if rel.is_nan() || rel > 1e-3 {
        return Err(TrainError::Setting(format!(
            "the one-pass kernels' first-step losses {b:?} differ from the composed ops' {a:?} (relative {rel:.2e}): no timing is reported for a step that computes something else"
        )));
    }
    let torch = match torch {
        Some(t) => super::bench_torch::torch_training_step(
            planner_dir,
            &buffer,
            batch,
            warmup,
            steps,
            cfg.seed,
            t,
            progress,
        )?,
        None => None,
    };
    Ok(TrainBench {
        torch,
        planner: planner_dir.display().to_string(),
        episodes: n_episodes,
        buffer: buffer.len(),
        batch,
        warmup_steps: warmup,
        steps,
        candle_num_threads: std::env::var("CANDLE_NUM_THREADS").unwrap_or_default(),
        composed,
        fused,
        first_step_loss_rel_diff: rel,
    })
}
