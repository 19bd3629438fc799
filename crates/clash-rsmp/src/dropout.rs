//! Dropout whose masks come from a seeded generator, so that a training run is the same run
//! when repeated.
//!
//! `candle_nn::ops::dropout` draws its masks from candle's CPU generator, which is the
//! operating system's entropy and cannot be seeded (`Device::set_seed` is an error on CPU):
//! the same `clash train rsmp --seed 0` gave different losses from step 250 on and a
//! different first-round val_unseen SR (0.185 and 0.260, no-local ablation, same binary,
//! same 2 923 decisions). Here each thread holds an optional ChaCha8 generator; the trainer
//! seeds it from the run's seed, the optimiser step and the half-batch ([`Seeded`]), and the
//! masks of that forward pass follow from it. Without a seed (MC-dropout at inference, a
//! caller that sets none) the masks are drawn as candle draws them, from entropy.
//!
//! The mask is candle's: keep where a uniform draw in [0, 1) is at least `p`, scaled by
//! 1 / (1 − p).

use candle_core::{Result, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::cell::RefCell;

thread_local! {
    static RNG: RefCell<Option<ChaCha8Rng>> = const { RefCell::new(None) };
}

/// While alive, this thread's dropout masks come from a generator seeded with `seed`; the
/// previous state comes back when it is dropped.
#[must_use = "the seed holds only while the guard lives"]
pub struct Seeded {
    previous: Option<ChaCha8Rng>,
}

impl Seeded {
    pub fn new(seed: u64) -> Self {
        let previous = RNG.with(|r| r.replace(Some(ChaCha8Rng::seed_from_u64(seed))));
        Self { previous }
    }
}

impl Drop for Seeded {
    fn drop(&mut self) {
        let previous = self.previous.take();
        RNG.with(|r| *r.borrow_mut() = previous);
    }
}

/// Dropout with probability `p` (0 ≤ p < 1): seeded when this thread holds a [`Seeded`].
pub fn dropout(x: &Tensor, p: f32) -> Result<Tensor> {
    if !(0.0..1.0).contains(&p) {
        candle_core::bail!("dropout probability {p} is not in [0, 1)");
    }
    let draws = RNG.with(|r| {
        r.borrow_mut().as_mut().map(|rng| {
            let keep = 1.0 / (1.0 - p);
            (0..x.elem_count())
                .map(|_| if rng.gen::<f32>() >= p { keep } else { 0.0 })
                .collect::<Vec<f32>>()
        })
    });
    match draws {
        Some(mask) => {
            let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
            x * mask
        }
        None => candle_nn::ops::dropout(x, p),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn masked(seed: Option<u64>) -> Vec<f32> {
        let x = Tensor::ones((64, 33), candle_core::DType::F32, &Device::Cpu).expect("ones");
        let _g = seed.map(Seeded::new);
        dropout(&x, 0.25)
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
            .expect("dropout")
    }

    /// A seed gives the same mask twice and another seed another one; the kept share and
    /// the scale are dropout's; unseeded masks differ from call to call, as candle's do.
    #[test]
    fn seeded_masks_repeat_and_keep_three_quarters_scaled() {
        let (a, b, c) = (masked(Some(7)), masked(Some(7)), masked(Some(8)));
        assert_eq!(a, b);
        assert_ne!(a, c);
        let kept = a.iter().filter(|&&v| v > 0.0).count() as f64 / a.len() as f64;
        assert!((kept - 0.75).abs() < 0.05, "kept {kept}");
        assert!(a.iter().all(|&v| v == 0.0 || (v - 1.0 / 0.75).abs() < 1e-6));
        assert_ne!(masked(None), masked(None));
        assert!(dropout(
            &Tensor::ones(3, candle_core::DType::F32, &Device::Cpu).expect("t"),
            1.0
        )
        .is_err());
    }

    /// The guard restores what was there: nested seeds, then none.
    #[test]
    fn the_guard_restores_the_previous_generator() {
        let outer = Seeded::new(1);
        let first = masked(None);
        drop(outer);
        let _again = Seeded::new(1);
        assert_eq!(masked(None), first);
    }
}
