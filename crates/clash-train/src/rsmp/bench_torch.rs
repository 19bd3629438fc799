//! `clash bench train`'s PyTorch row: the trainer's optimiser step against the same step in
//! PyTorch (`benches/train_torch.py`: the network of `benches/duet_torch.py` with autograd,
//! clash's losses, torch's AdamW with candle-nn's defaults) on the same weights and the same
//! two half-batches, dropout off on both sides so the first step's losses can be compared;
//! they must agree before a ratio is reported.

use super::bench::{max_rel_diff, snapshot, trainable_planner};
use super::step::{optimiser_step, Optimiser};
use super::RsmpTrainConfig;
use crate::{Progress, TrainError};
use candle_core::{DType, Tensor};
use candle_nn::{ParamsAdamW, VarBuilder};
use clash_rsmp::{DecisionSample, Rsmp};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

/// The PyTorch comparison of one optimiser step.
#[derive(Debug, Clone, Serialize)]
pub struct TorchStep {
    pub torch_version: String,
    /// PyTorch's intra-op threads (clash runs its two half-batches one per core).
    pub torch_threads: usize,
    /// clash's step on the same two half-batches, dropout off (median and p99, ms).
    pub median_ms: f64,
    pub p99_ms: f64,
    pub torch_median_ms: f64,
    pub torch_p99_ms: f64,
    /// clash's median over PyTorch's (below 1: clash is faster).
    pub ratio: f64,
    /// The first step's fused, global and local losses of each.
    pub first_losses: [f32; 3],
    pub torch_first_losses: [f32; 3],
    pub first_step_loss_rel_diff: f64,
}

/// What `benches/train_torch.py` prints.
#[derive(Debug, Deserialize)]
struct Report {
    torch_version: String,
    threads: usize,
    first_losses: [f32; 3],
    median_ms: f64,
    p99_ms: f64,
}

fn median_p99(mut v: Vec<f64>) -> (f64, f64) {
    use super::bench_infer::percentile;
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        (percentile(&v, 0.5), percentile(&v, 0.99))
    }
}

/// Write the planner's weights and the first batch of `buffer` (drawn as the benchmark's
/// first, from `seed`), halved as the trainer halves it, for the script in `dir`.
fn write_inputs(
    dir: &Path,
    planner: &clash_rsmp::Planner,
    weights: &HashMap<String, Tensor>,
    halves: &[&[&DecisionSample]],
) -> Result<(), TrainError> {
    candle_core::safetensors::save(weights, dir.join("weights.safetensors"))?;
    for (i, part) in halves.iter().enumerate() {
        let b = planner.batch(part)?;
        let t = clash_rsmp::sample::targets(part)?;
        let mut m: HashMap<String, Tensor> = HashMap::new();
        for (k, v) in b.named_tensors() {
            m.insert(k.to_string(), v.to_dtype(DType::F32)?);
        }
        for (k, v) in [
            ("slot", &t.slot),
            ("local", &t.local),
            ("local_valid", &t.local_valid),
            ("weight", &t.weight),
        ] {
            m.insert(format!("target.{k}"), v.to_dtype(DType::F32)?);
        }
        for (k, v) in planner.dicts.to_map() {
            m.insert(format!("dict.{k}"), v);
        }
        candle_core::safetensors::save(&m, dir.join(format!("half{i}.safetensors")))?;
    }
    Ok(())
}

/// How to run the PyTorch side: an empty folder for its inputs, and the runner of
/// `benches/train_torch.py` on it (`None` from it: no Python with torch, and no row).
pub struct TorchRun<'a> {
    pub dir: &'a Path,
    pub run_script: &'a dyn Fn(&Path) -> Option<Vec<u8>>,
}

/// Time `warmup + steps` optimiser steps on the same batch of `buffer` with clash (dropout
/// off) and with `benches/train_torch.py`. The weights are the planner's at each start; the
/// first step's losses must agree to 1e-3 (relative).
#[allow(clippy::too_many_arguments)]
pub fn torch_training_step(
    planner_dir: &Path,
    buffer: &[DecisionSample],
    batch: usize,
    warmup: usize,
    steps: usize,
    seed: u64,
    torch: &TorchRun,
    progress: &dyn Progress,
) -> Result<Option<TorchStep>, TrainError> {
    let (mut planner, varmap) = trainable_planner(planner_dir)?;
    let mut rcfg = planner.config.rsmp.clone();
    rcfg.dropout = 0.0;
    rcfg.feature_dropout = 0.0;
    // The same variables under a network that draws no dropout.
    planner.rsmp = Rsmp::new(
        &rcfg,
        VarBuilder::from_varmap(&varmap, DType::F32, &candle_core::Device::Cpu),
    )?;
    planner.config.rsmp = rcfg.clone();
    let weights = snapshot(&varmap)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let idx: Vec<&DecisionSample> = (0..batch)
        .map(|_| &buffer[rng.gen_range(0..buffer.len())])
        .collect();
    let halves: Vec<&[&DecisionSample]> = idx.chunks(idx.len().div_ceil(2)).collect();
    let cfg = RsmpTrainConfig {
        batch,
        seed,
        ..RsmpTrainConfig::DEFAULT
    };
    let params = ParamsAdamW {
        lr: cfg.lr,
        weight_decay: 0.01,
        ..Default::default()
    };
    let dir = torch.dir;
    write_inputs(dir, &planner, &weights, &halves)?;
    let spec = serde_json::json!({
        "config": rcfg,
        "steps": steps,
        "warmup": warmup,
        "lr": params.lr,
        "weight_decay": params.weight_decay,
        "threads": rayon::current_num_threads(),
    });
    let spec_path = dir.join("spec.json");
    std::fs::write(&spec_path, spec.to_string()).map_err(TrainError::io(&spec_path))?;

    let planner = Arc::new(planner);
    let mut opt = Optimiser::fused(varmap.all_vars(), params)?;
    let mut first = None;
    let mut times = Vec::with_capacity(steps);
    progress.begin("clash, same batch, no dropout", 1 + warmup + steps);
    for step in 0..1 + warmup + steps {
        let clock = std::time::Instant::now();
        let done = optimiser_step(
            &planner,
            &planner.dicts,
            &varmap,
            &cfg,
            &idx,
            step,
            &mut opt,
        )?;
        if step > warmup {
            times.push(1e3 * clock.elapsed().as_secs_f64());
        }
        first.get_or_insert([done.losses[0], done.losses[1], done.losses[2]]);
        progress.advance(1);
    }
    progress.end();
    let Some(out) = (torch.run_script)(dir) else {
        return Ok(None);
    };
    let r: Report = serde_json::from_slice(&out).map_err(|e| {
        TrainError::Setting(format!("benches/train_torch.py printed no report: {e}"))
    })?;
    let ours = first.unwrap_or([f32::NAN; 3]);
    let rel = max_rel_diff(ours, r.first_losses);
    if rel.is_nan() || rel > 1e-3 {
        return Err(TrainError::Setting(format!(
            "PyTorch's first-step losses {:?} differ from clash's {ours:?} (relative {rel:.2e}) on the same weights and batch: benches/train_torch.py is not the same computation, and no ratio is reported",
            r.first_losses
        )));
    }
    let (median_ms, p99_ms) = median_p99(times);
    Ok(Some(TorchStep {
        torch_version: r.torch_version,
        torch_threads: r.threads,
        median_ms,
        p99_ms,
        torch_median_ms: r.median_ms,
        torch_p99_ms: r.p99_ms,
        ratio: median_ms / r.median_ms,
        first_losses: ours,
        torch_first_losses: r.first_losses,
        first_step_loss_rel_diff: rel,
    }))
}
