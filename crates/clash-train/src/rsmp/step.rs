//! One optimiser step of the planner: two half-batches on the two cores, their gradients
//! averaged, one AdamW update. Shared by the trainer ([`super::train_round`]) and by
//! `clash bench train`, which times it with candle's composed ops and candle-nn's AdamW as
//! the baseline ([`Optimiser::Candle`], [`clash_nn::fused::set_enabled`]).

use super::{revert, RsmpTrainConfig};
use crate::TrainError;
use candle_core::backprop::GradStore;
use candle_core::Var;
use candle_nn::{Optimizer, ParamsAdamW, VarMap};
use clash_rsmp::{DecisionSample, Dictionaries, Planner};
use std::sync::Arc;

/// The update rule's implementation.
pub enum Optimiser {
    /// `clash_nn::adamw`: one pass per parameter over the halves' mean (the trainer's).
    Fused(clash_nn::adamw::AdamW),
    /// candle-nn's `AdamW`, after summing and scaling the halves' gradients with tensor ops
    /// (the trainer's before; the benchmark's baseline).
    Candle(candle_nn::AdamW),
}

impl Optimiser {
    pub fn fused(vars: Vec<Var>, params: ParamsAdamW) -> candle_core::Result<Self> {
        clash_nn::adamw::AdamW::new(vars, params).map(Self::Fused)
    }

    pub fn candle(vars: Vec<Var>, params: ParamsAdamW) -> candle_core::Result<Self> {
        candle_nn::AdamW::new(vars, params).map(Self::Candle)
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        match self {
            Self::Fused(o) => o.set_learning_rate(lr),
            Self::Candle(o) => o.set_learning_rate(lr),
        }
    }

    /// One update on the mean of `stores`.
    fn step_mean(&mut self, varmap: &VarMap, stores: Vec<GradStore>) -> candle_core::Result<()> {
        match self {
            Self::Fused(o) => o.step_mean(&stores.iter().collect::<Vec<_>>()),
            Self::Candle(o) => {
                let k = stores.len();
                let mut it = stores.into_iter();
                let Some(mut grads) = it.next() else {
                    return Ok(());
                };
                for g in it {
                    for var in varmap.all_vars() {
                        let t = var.as_tensor();
                        if let Some(gi) = g.get(t) {
                            let sum = match grads.get(t) {
                                Some(g0) => (g0 + gi)?,
                                None => gi.clone(),
                            };
                            grads.insert(t, sum);
                        }
                    }
                }
                if k > 1 {
                    for var in varmap.all_vars() {
                        let t = var.as_tensor();
                        if let Some(g) = grads.remove(t) {
                            grads.insert(t, (g / k as f64)?);
                        }
                    }
                }
                o.step(&grads)
            }
        }
    }
}

/// What one optimiser step did and how long its parts took.
#[derive(Debug, Clone, Copy)]
pub struct StepDone {
    /// Fused, global, local and matching losses, averaged over the halves.
    pub losses: [f32; 4],
    /// The slower half's collation.
    pub collate_s: f64,
    /// Forward + backward, the mean over the halves (they run at once, one per core).
    pub forward_backward_s: f64,
    /// From both halves done to the parameters updated.
    pub optimiser_s: f64,
}

/// One step on `batch` (optimiser step number `step`: it seeds the dropout masks) with the
/// confounder dictionaries `dicts`, the two halves at once on the two cores.
#[allow(clippy::too_many_arguments)]
pub fn optimiser_step(
    planner: &Arc<Planner>,
    dicts: &Dictionaries,
    varmap: &VarMap,
    cfg: &RsmpTrainConfig,
    batch: &[&DecisionSample],
    step: usize,
    opt: &mut Optimiser,
) -> Result<StepDone, TrainError> {
    // Two half-batches on the two cores at once, their gradients averaged: candle's own
    // threading of these small ops gains little over one thread (measured in the note).
    let halves: Vec<&[&DecisionSample]> = batch.chunks(batch.len().div_ceil(2)).collect();
    let half = |which: u64,
                part: &[&DecisionSample]|
     -> Result<(f64, f64, [f32; 4], GradStore), TrainError> {
        // This half's dropout masks from the run's seed, the step and the half: the same
        // command trains the same network (candle's own masks come from entropy).
        let _masks = clash_rsmp::dropout::Seeded::new(
            cfg.seed
                ^ (step as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ which.wrapping_mul(0xD1B5_4A32_D192_ED03),
        );
        let t = std::time::Instant::now();
        let batch = planner.batch(part)?;
        let targets = clash_rsmp::sample::targets(part)?;
        let negatives = if cfg.match_weight > 0.0 {
            mismatched(part)
        } else {
            Vec::new()
        };
        let t1 = t.elapsed().as_secs_f64();
        let out = planner.rsmp.forward(&batch, dicts, true)?;
        let losses = planner.rsmp.losses(&out, &batch, &targets)?;
        // Fix 2 reverted: the fused loss alone.
        let mut total = if cfg.reverted(revert::Revert::BranchLosses) {
            losses.fused.clone()
        } else {
            losses.total.clone()
        };
        let mut match_loss = 0f32;
        if !negatives.is_empty() {
            let refs: Vec<&DecisionSample> = negatives.iter().collect();
            let neg = planner.rsmp.forward(&planner.batch(&refs)?, dicts, true)?;
            let (Some(p), Some(n)) = (&out.match_logit, &neg.match_logit) else {
                return Err(TrainError::Setting(
                    "match_weight is on but the network has no matching head".into(),
                ));
            };
            let m = clash_rsmp::model::matching_loss(p, n)?;
            match_loss = m.to_scalar::<f32>()?;
            total = (total + (m * cfg.match_weight)?)?;
        }
        let grads = total.backward()?;
        let l = [
            losses.fused.to_scalar::<f32>()?,
            losses.global.to_scalar::<f32>()?,
            losses.local.to_scalar::<f32>()?,
            match_loss,
        ];
        Ok((t1, t.elapsed().as_secs_f64() - t1, l, grads))
    };
    let t = std::time::Instant::now();
    let results: Vec<_> = match halves.as_slice() {
        [a, b] => {
            let (ra, rb) = rayon::join(|| half(0, a), || half(1, b));
            vec![ra?, rb?]
        }
        parts => parts
            .iter()
            .enumerate()
            .map(|(i, p)| half(i as u64, p))
            .collect::<Result<_, _>>()?,
    };
    let joined = t.elapsed().as_secs_f64();
    let k = results.len().max(1) as f32;
    let (mut collate_s, mut fb, mut losses) = (0f64, 0f64, [0f32; 4]);
    let mut stores = Vec::with_capacity(results.len());
    for (c, f, li, g) in results {
        collate_s = collate_s.max(c);
        fb += f;
        for i in 0..4 {
            losses[i] += li[i] / k;
        }
        stores.push(g);
    }
    opt.step_mean(varmap, stores)?;
    Ok(StepDone {
        losses,
        collate_s,
        forward_backward_s: fb / k as f64,
        optimiser_s: t.elapsed().as_secs_f64() - joined,
    })
}

/// The negatives of the matching loss: the first half of `part`, each with the instruction
/// of the next sample (cyclically) whose instruction differs; none when all share one.
fn mismatched(part: &[&DecisionSample]) -> Vec<DecisionSample> {
    let n = part.len();
    (0..n.div_ceil(2))
        .filter_map(|j| {
            let other = (1..n)
                .map(|k| part[(j + k) % n])
                .find(|o| !Arc::ptr_eq(&o.text, &part[j].text) && o.text != part[j].text)?;
            Some(DecisionSample {
                text: other.text.clone(),
                ..part[j].clone()
            })
        })
        .collect()
}
