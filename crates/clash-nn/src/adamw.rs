//! AdamW in one pass per parameter, over the mean of several gradient stores.
//!
//! candle-nn's `AdamW::step` makes about a dozen tensor ops per parameter (each allocating
//! its output) and the trainers first averaged the two half-batches' gradients with two more
//! per parameter: for the small planner's 252 parameters that was 20 ms of every optimiser
//! step, 8 % of it. This is the same update — decoupled weight decay, bias-corrected moments,
//! `θ ← θ·(1 − lr·λ) − lr·m̂/(√v̂ + ε)` (Loshchilov & Hutter; candle-nn's `AdamW`, whose
//! `ParamsAdamW` it takes) — on plain slices, with the gradients' mean taken on the way:
//! one write of each parameter. Tested against candle-nn's over several steps.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use candle_nn::ParamsAdamW;

/// One parameter and its two moments.
struct Slot {
    var: Var,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// AdamW over `f32` CPU parameters (see the module docs).
pub struct AdamW {
    slots: Vec<Slot>,
    params: ParamsAdamW,
    step_t: i32,
}

impl AdamW {
    /// Zero moments for every `f32` parameter among `vars` (others are refused: this runs on
    /// plain `f32` slices).
    pub fn new(vars: Vec<Var>, params: ParamsAdamW) -> Result<Self> {
        let slots = vars
            .into_iter()
            .map(|var| {
                if var.dtype() != candle_core::DType::F32 || !var.device().is_cpu() {
                    candle_core::bail!(
                        "AdamW takes f32 CPU parameters, got {:?} on {:?}",
                        var.dtype(),
                        var.device()
                    );
                }
                let n = var.elem_count();
                Ok(Slot {
                    var,
                    m: vec![0.0; n],
                    v: vec![0.0; n],
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            slots,
            params,
            step_t: 0,
        })
    }

    pub fn learning_rate(&self) -> f64 {
        self.params.lr
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    /// One step on the mean of the gradients in `grads` (a parameter absent from a store
    /// counts as a zero gradient there; one absent from all is left alone, as candle-nn's).
    pub fn step_mean(&mut self, grads: &[&GradStore]) -> Result<()> {
        if grads.is_empty() {
            return Ok(());
        }
        self.step_t += 1;
        let p = &self.params;
        let (b1, b2) = (p.beta1 as f32, p.beta2 as f32);
        let scale_m = (1.0 / (1.0 - p.beta1.powi(self.step_t))) as f32;
        let scale_v = (1.0 / (1.0 - p.beta2.powi(self.step_t))) as f32;
        let decay = (1.0 - p.lr * p.weight_decay) as f32;
        let (lr, eps) = (p.lr as f32, p.eps as f32);
        let c = Coefficients {
            inv_k: 1.0 / grads.len() as f32,
            b1,
            b2,
            scale_m,
            scale_v,
            decay,
            lr,
            eps,
        };
        // Parameters are independent: the rayon pool's threads take them in turn (a `base`
        // planner's update moves over 100 M parameters, memory-bound work for both cores).
        use rayon::prelude::*;
        self.slots
            .par_iter_mut()
            .try_for_each_init(Vec::new, |g, slot| slot.update(grads, c, g))
    }
}

impl Slot {
    /// This parameter's update from the mean of its gradients in `grads`; `g` is scratch.
    fn update(&mut self, grads: &[&GradStore], c: Coefficients, g: &mut Vec<f32>) -> Result<()> {
        let n = self.m.len();
        let mut seen = false;
        g.clear();
        g.resize(n, 0f32);
        for store in grads {
            let Some(t) = store.get(self.var.as_tensor()) else {
                continue;
            };
            seen = true;
            if t.elem_count() != n {
                candle_core::bail!(
                    "AdamW: a gradient of {} values for a parameter of {n}",
                    t.elem_count()
                );
            }
            let add = |g: &mut [f32], values: &[f32]| {
                for (a, b) in g.iter_mut().zip(values) {
                    *a += b;
                }
            };
            // In place where the gradient is a contiguous f32 CPU tensor (always, from
            // candle's backward); a copy otherwise.
            if crate::with_cpu_f32(t, |values| add(g, values)).is_none() {
                add(g, &t.flatten_all()?.to_vec1::<f32>()?);
            }
        }
        if !seen {
            return Ok(());
        }
        let mut next = self.var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
        pulp::Arch::new().dispatch(Update {
            theta: &mut next,
            m: &mut self.m,
            v: &mut self.v,
            grad_sum: g,
            c,
        });
        let shape = self.var.shape().clone();
        self.var
            .set(&Tensor::from_vec(next, shape, self.var.device())?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;
    use candle_nn::Optimizer;

    #[test]
    fn matches_candle_nn_adamw_on_the_mean_of_two_gradient_stores() -> Result<()> {
        let dev = Device::Cpu;
        let start = (Tensor::arange(0f32, 12.0, &dev)?.reshape((3, 4))? * 0.3)?.sin()?;
        let (ours_w, theirs_w) = (Var::from_tensor(&start)?, Var::from_tensor(&start)?);
        let params = ParamsAdamW {
            lr: 0.01,
            weight_decay: 0.01,
            ..Default::default()
        };
        let mut ours = AdamW::new(vec![ours_w.clone()], params.clone())?;
        let mut theirs = candle_nn::AdamW::new(vec![theirs_w.clone()], params)?;
        let target = Tensor::arange(0f32, 12.0, &dev)?.reshape((3, 4))?.cos()?;
        for step in 0..6 {
            // Two "half-batches": two different losses of the same parameter.
            let loss = |w: &Var, k: f64| -> Result<GradStore> {
                ((w.as_tensor() * k)? - &target)?
                    .sqr()?
                    .sum_all()?
                    .backward()
            };
            let (a, b) = (loss(&ours_w, 1.0)?, loss(&ours_w, 2.5)?);
            ours.step_mean(&[&a, &b])?;
            let (c, d) = (loss(&theirs_w, 1.0)?, loss(&theirs_w, 2.5)?);
            let mean =
                ((c.get(&theirs_w).expect("grad") + d.get(&theirs_w).expect("grad"))? / 2.0)?;
            let mut store = c;
            store.insert(&theirs_w, mean);
            theirs.step(&store)?;
            let diff = (ours_w.as_tensor() - theirs_w.as_tensor())?
                .abs()?
                .max_all()?
                .to_scalar::<f32>()?;
            assert!(diff < 1e-6, "step {step}: parameters differ by {diff}");
            let moved = (ours_w.as_tensor() - &start)?
                .abs()?
                .max_all()?
                .to_scalar::<f32>()?;
            assert!(moved > 0.0, "step {step}: nothing moved");
        }
        Ok(())
    }
}

/// The update's scalars for one step.
#[derive(Clone, Copy)]
struct Coefficients {
    inv_k: f32,
    b1: f32,
    b2: f32,
    scale_m: f32,
    scale_v: f32,
    decay: f32,
    lr: f32,
    eps: f32,
}

/// One parameter's update on SIMD lanes: `g = grad_sum/k`, `m ← β₁m + (1−β₁)g`,
/// `v ← β₂v + (1−β₂)g²`, `θ ← θ·decay − lr·(m·s_m)/(√(v·s_v) + ε)`.
struct Update<'a> {
    theta: &'a mut [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
    grad_sum: &'a [f32],
    c: Coefficients,
}

impl pulp::WithSimd for Update<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let c = self.c;
        let (th, tt) = S::as_mut_simd_f32s(self.theta);
        let (mh, mt) = S::as_mut_simd_f32s(self.m);
        let (vh, vt) = S::as_mut_simd_f32s(self.v);
        let (gh, gt) = S::as_simd_f32s(self.grad_sum);
        for (((t, m), v), g) in th.iter_mut().zip(mh).zip(vh).zip(gh) {
            (*t, *m, *v) = update_lanes(simd, c, *t, *m, *v, *g);
        }
        if !tt.is_empty() {
            let (t, m, v) = update_lanes(
                simd,
                c,
                simd.partial_load_f32s(tt),
                simd.partial_load_f32s(mt),
                simd.partial_load_f32s(vt),
                simd.partial_load_f32s(gt),
            );
            simd.partial_store_f32s(tt, t);
            simd.partial_store_f32s(mt, m);
            simd.partial_store_f32s(vt, v);
        }
    }
}

#[inline(always)]
fn update_lanes<S: pulp::Simd>(
    simd: S,
    c: Coefficients,
    t: S::f32s,
    m: S::f32s,
    v: S::f32s,
    g: S::f32s,
) -> (S::f32s, S::f32s, S::f32s) {
    let g = simd.mul_f32s(g, simd.splat_f32s(c.inv_k));
    let m = simd.add_f32s(
        simd.mul_f32s(simd.splat_f32s(c.b1), m),
        simd.mul_f32s(simd.splat_f32s(1.0 - c.b1), g),
    );
    let v = simd.add_f32s(
        simd.mul_f32s(simd.splat_f32s(c.b2), v),
        simd.mul_f32s(simd.splat_f32s(1.0 - c.b2), simd.mul_f32s(g, g)),
    );
    let m_hat = simd.mul_f32s(m, simd.splat_f32s(c.scale_m));
    let v_hat = simd.mul_f32s(v, simd.splat_f32s(c.scale_v));
    let step = simd.div_f32s(
        m_hat,
        simd.add_f32s(simd.sqrt_f32s(v_hat), simd.splat_f32s(c.eps)),
    );
    let t = simd.sub_f32s(
        simd.mul_f32s(t, simd.splat_f32s(c.decay)),
        simd.mul_f32s(simd.splat_f32s(c.lr), step),
    );
    (t, m, v)
}
