//! The PPO math (Schulman et al. 2017) as habitat-lab's `PPO` and `RolloutStorage` compute it
//! ([`habitat_baselines/rl/ppo/ppo.py`](https://github.com/facebookresearch/habitat-lab/blob/661933066725913fdac2003ef2329802c81bc060/habitat-baselines/habitat_baselines/rl/ppo/ppo.py), [`common/rollout_storage.py`](https://github.com/facebookresearch/habitat-lab/blob/029503fe9cc5569946c330ec171cb216976cc07b/habitat-baselines/habitat_baselines/common/rollout_storage.py)).

use crate::model::{log_softmax, ACTIONS};
use candle_core::{Tensor, D};

/// Generalised advantage estimation over one environment's rollout of `T` steps.
/// `dones[t]` says the episode ended with step `t` (the value after it is not bootstrapped);
/// `last_value` is the critic's value of the state after the last step.
/// Returns (advantages, returns = advantages + values).
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_value: f32,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let t_len = rewards.len();
    let mut adv = vec![0f32; t_len];
    let mut next_adv = 0f32;
    let mut next_value = last_value;
    for t in (0..t_len).rev() {
        let live = if dones[t] { 0.0 } else { 1.0 };
        let delta = rewards[t] + gamma * next_value * live - values[t];
        next_adv = delta + gamma * lambda * live * next_adv;
        adv[t] = next_adv;
        next_value = values[t];
    }
    let ret = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// Advantages shifted to mean 0 and scaled to standard deviation 1 (habitat divides by
/// `std + 1e-5`).
pub fn normalize_advantages(adv: &[f32]) -> Vec<f32> {
    let n = adv.len().max(1) as f64;
    let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / n;
    let var = adv.iter().map(|&a| (a as f64 - mean).powi(2)).sum::<f64>() / n;
    let std = var.sqrt();
    adv.iter()
        .map(|&a| ((a as f64 - mean) / (std + 1e-5)) as f32)
        .collect()
}

/// Log-probabilities of the taken actions (`onehot` `[N, 4]`) and the policy's entropy per
/// row, from logits `[N, 4]`.
pub fn action_log_probs_and_entropy(
    logits: &Tensor,
    onehot: &Tensor,
) -> candle_core::Result<(Tensor, Tensor)> {
    debug_assert_eq!(logits.dim(D::Minus1).ok(), Some(ACTIONS));
    let logp = log_softmax(logits)?;
    let taken = (&logp * onehot)?.sum(D::Minus1)?;
    let entropy = (logp.exp()? * &logp)?.sum(D::Minus1)?.neg()?;
    Ok((taken, entropy))
}

/// The clipped surrogate loss `−mean(min(r·A, clip(r, 1 ± ε)·A))`, `r = exp(new − old)`.
pub fn clipped_surrogate(
    new_logp: &Tensor,
    old_logp: &Tensor,
    advantages: &Tensor,
    clip: f64,
) -> candle_core::Result<Tensor> {
    let ratio = (new_logp - old_logp)?.exp()?;
    let s1 = (&ratio * advantages)?;
    let s2 = (ratio.clamp(1.0 - clip, 1.0 + clip)? * advantages)?;
    s1.minimum(&s2)?.mean_all()?.neg()
}

/// habitat's clipped value loss `½·mean(max((v − R)², (v_old + clip(v − v_old, ±ε) − R)²))`.
pub fn clipped_value_loss(
    values: &Tensor,
    old_values: &Tensor,
    returns: &Tensor,
    clip: f64,
) -> candle_core::Result<Tensor> {
    let clipped = (old_values + (values - old_values)?.clamp(-clip, clip)?)?;
    let a = (values - returns)?.sqr()?;
    let b = (clipped - returns)?.sqr()?;
    a.maximum(&b)?.mean_all()? * 0.5
}

/// Scale `grads` of `vars` so that their joint L2 norm is at most `max_norm` (PyTorch's
/// `clip_grad_norm_`); returns the norm before clipping.
pub fn clip_grad_norm(
    grads: &mut candle_core::backprop::GradStore,
    vars: &[candle_core::Var],
    max_norm: f64,
) -> candle_core::Result<f64> {
    let mut sq = 0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
        }
    }
    let norm = sq.sqrt();
    if norm > max_norm && norm.is_finite() {
        let scale = max_norm / (norm + 1e-6);
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * scale)?);
            }
        }
    }
    Ok(norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn gae_matches_a_hand_computed_rollout() {
        // γ = 0.9, λ = 0.8; three steps, the episode ends with step 1.
        // δ2 = 1 + 0.9·4 − 3 = 1.6            A2 = 1.6
        // δ1 = 0 + 0 − 2 = −2 (done)          A1 = −2
        // δ0 = 2 + 0.9·2 − 1 = 2.8            A0 = 2.8 + 0.72·(−2) = 1.36
        let (adv, ret) = gae(
            &[2.0, 0.0, 1.0],
            &[1.0, 2.0, 3.0],
            &[false, true, false],
            4.0,
            0.9,
            0.8,
        );
        let want = [1.36f32, -2.0, 1.6];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-5, "{adv:?}");
        }
        let want_ret = [2.36f32, 0.0, 4.6];
        for (r, w) in ret.iter().zip(want_ret) {
            assert!((r - w).abs() < 1e-5, "{ret:?}");
        }
    }

    #[test]
    fn advantages_normalise_to_zero_mean_unit_std() {
        let n = normalize_advantages(&[1.0, 2.0, 3.0, 6.0]);
        let mean: f32 = n.iter().sum::<f32>() / 4.0;
        let var: f32 = n.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / 4.0;
        assert!(mean.abs() < 1e-6);
        assert!((var.sqrt() - 1.0).abs() < 1e-4);
        // (1 − 3) / √3.5
        assert!((n[0] - (-2.0 / 3.5f32.sqrt())).abs() < 1e-4);
    }

    #[test]
    fn the_surrogate_clips_the_ratio_on_the_side_the_advantage_favours() {
        let dev = Device::Cpu;
        // Ratios e^0.5 ≈ 1.65 (A = +1: clipped to 1.2) and e^−0.5 ≈ 0.61 (A = −1: clipped
        // to 0.8, so min(−0.61, −0.8) = −0.8), and e^0.1 with A = −2 (unclipped: −2.21).
        let new = Tensor::new(&[0.5f32, -0.5, 0.1], &dev).expect("ok");
        let old = Tensor::new(&[0.0f32, 0.0, 0.0], &dev).expect("ok");
        let adv = Tensor::new(&[1.0f32, -1.0, -2.0], &dev).expect("ok");
        let l = clipped_surrogate(&new, &old, &adv, 0.2)
            .expect("ok")
            .to_scalar::<f32>()
            .expect("ok");
        let want = -(1.2 + -0.8 + -2.0 * 0.1f32.exp()) / 3.0;
        assert!((l - want).abs() < 1e-5, "{l} vs {want}");
        // No gradient flows through a clipped term.
        let v = candle_core::Var::new(&[0.5f32], &dev).expect("ok");
        let l = clipped_surrogate(
            v.as_tensor(),
            &Tensor::new(&[0.0f32], &dev).expect("ok"),
            &Tensor::new(&[1.0f32], &dev).expect("ok"),
            0.2,
        )
        .expect("ok");
        let g = l.backward().expect("ok");
        let gv = g
            .get(v.as_tensor())
            .expect("ok")
            .to_vec1::<f32>()
            .expect("ok")[0];
        assert_eq!(gv, 0.0);
    }

    #[test]
    fn the_value_loss_takes_the_larger_of_clipped_and_unclipped() {
        let dev = Device::Cpu;
        // v = 2, v_old = 0, R = 3, ε = 0.5: unclipped (2−3)² = 1, clipped (0.5−3)² = 6.25.
        let l = clipped_value_loss(
            &Tensor::new(&[2.0f32], &dev).expect("ok"),
            &Tensor::new(&[0.0f32], &dev).expect("ok"),
            &Tensor::new(&[3.0f32], &dev).expect("ok"),
            0.5,
        )
        .expect("ok")
        .to_scalar::<f32>()
        .expect("ok");
        assert!((l - 3.125).abs() < 1e-6);
    }

    #[test]
    fn entropy_and_log_probs_of_a_known_distribution() {
        let dev = Device::Cpu;
        let p = [0.1f32, 0.2, 0.3, 0.4];
        let logits = Tensor::new(&[p.map(f32::ln)], &dev).expect("ok");
        let onehot = Tensor::new(&[[0f32, 0.0, 1.0, 0.0]], &dev).expect("ok");
        let (lp, ent) = action_log_probs_and_entropy(&logits, &onehot).expect("ok");
        let lp = lp.to_vec1::<f32>().expect("ok")[0];
        let ent = ent.to_vec1::<f32>().expect("ok")[0];
        assert!((lp - 0.3f32.ln()).abs() < 1e-5);
        let want: f32 = -p.iter().map(|x| x * x.ln()).sum::<f32>();
        assert!((ent - want).abs() < 1e-5);
    }

    #[test]
    fn gradients_are_scaled_to_the_max_norm() {
        let dev = Device::Cpu;
        let v = candle_core::Var::new(&[3.0f32, 4.0], &dev).expect("ok");
        // d/dv of v·v summed = 2v = (6, 8), norm 10.
        let l = (v.as_tensor() * v.as_tensor())
            .expect("ok")
            .sum_all()
            .expect("ok");
        let mut g = l.backward().expect("ok");
        let n = clip_grad_norm(&mut g, std::slice::from_ref(&v), 1.0).expect("ok");
        assert!((n - 10.0).abs() < 1e-5);
        let gv = g
            .get(v.as_tensor())
            .expect("ok")
            .to_vec1::<f32>()
            .expect("ok");
        assert!((gv[0] - 0.6).abs() < 1e-4 && (gv[1] - 0.8).abs() < 1e-4);
    }
}
