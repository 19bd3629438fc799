//! The policy network: habitat-lab's `PointNavResNetNet` shape at CPU size.
//!
//! Reference: habitat-lab [`habitat_baselines/rl/ddppo/policy/resnet_policy.py`](https://github.com/facebookresearch/habitat-lab/blob/eb39df342b3aef334467c8c6f8a1ca7186bab072/habitat-baselines/habitat_baselines/rl/ddppo/policy/resnet_policy.py)
//! (`PointNavResNetNet`: visual encoder → fc, point goal as (ρ, cos φ, sin φ) through a
//! linear embedding, previous action through an embedding, concatenated into the recurrent
//! state encoder; `CategoricalNet` actor and linear critic on its output). Here: three
//! convolutions on one depth view, a linear layer to `visual`, a linear point-goal embedding,
//! a linear embedding of the one-hot previous action (index 4 = none, at the start), a GRU
//! cell, and the two heads.
//!
//! The convolutions have kernel = stride (4, 2, 2: non-overlapping patches, as a ViT's patch
//! embedding), computed as reshape + matmul on channels-last tensors. candle 0.11's CPU
//! `conv2d` took 200 ms forward and 600 ms backward for one PPO minibatch (512 images of
//! 32×32, 3×3 stride-2 kernels; its input gradient is a direct-loop transposed convolution),
//! four fifths of an update; the matmul form does the same minibatch in a fraction of that
//! (`cargo run --release -p clash-ddppo --example timing`).

use candle_core::{DType, Device, Tensor, D};
use candle_nn::VarBuilder;
use clash_nn::{linear, Linear, PatchConv};
use serde::{Deserialize, Serialize};

/// Index of "no previous action" in the one-hot previous-action input.
pub const NO_ACTION: usize = 4;
/// STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT (habitat's ids, [`clash_core::Action::id`]).
pub const ACTIONS: usize = 4;

/// Sizes and the sensor the policy reads.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DdppoConfig {
    /// Side of the square front depth view the policy reads, pixels (a multiple of 16).
    pub depth_px: usize,
    /// Depths are divided by this and clipped to [0, 1] (habitat's normalised depth).
    pub depth_max_m: f64,
    /// Channels of the three convolutions (kernels 4, 2, 2 with equal strides).
    pub channels: [usize; 3],
    /// Width of the visual feature.
    pub visual: usize,
    /// Width of the point-goal embedding.
    pub goal_embed: usize,
    /// Width of the previous-action embedding.
    pub action_embed: usize,
    /// GRU state width.
    pub hidden: usize,
    /// Initial bias of the STOP logit (the other actions start at 0).
    pub stop_bias_init: f64,
}

impl DdppoConfig {
    /// The shipped size: ~0.2 M parameters, trains on 2 CPU cores.
    pub fn tiny() -> Self {
        Self {
            depth_px: 32,
            depth_max_m: 10.0,
            channels: [32, 64, 64],
            visual: 128,
            goal_embed: 32,
            action_embed: 16,
            hidden: 128,
            stop_bias_init: -2.0,
        }
    }

    /// Ranges and cross-checks, at load.
    pub fn validate(&self) -> Result<(), String> {
        if self.depth_px == 0 || !self.depth_px.is_multiple_of(16) {
            return Err(format!(
                "depth_px {} must be a positive multiple of 16 (convolution strides 4, 2, 2)",
                self.depth_px
            ));
        }
        for (name, v) in [
            ("channels[0]", self.channels[0]),
            ("channels[1]", self.channels[1]),
            ("channels[2]", self.channels[2]),
            ("visual", self.visual),
            ("goal_embed", self.goal_embed),
            ("action_embed", self.action_embed),
            ("hidden", self.hidden),
        ] {
            if v == 0 {
                return Err(format!("{name} must be positive"));
            }
        }
        if !(self.depth_max_m.is_finite() && self.depth_max_m > 0.0) {
            return Err(format!(
                "depth_max_m {} must be a positive distance",
                self.depth_max_m
            ));
        }
        if !self.stop_bias_init.is_finite() {
            return Err("stop_bias_init must be finite".into());
        }
        Ok(())
    }

    fn flat(&self) -> usize {
        let s = self.depth_px / 16;
        self.channels[2] * s * s
    }

    /// Width of the recurrent core's input.
    pub fn core_input(&self) -> usize {
        self.visual + self.goal_embed + self.action_embed
    }
}

/// One batch of observations.
#[derive(Debug, Clone)]
pub struct PolicyInput {
    /// Normalised depth `[B, 1, P, P]`.
    pub depth: Tensor,
    /// Point goal `[B, 3]`: distance (m), cos φ, sin φ (φ counter-clockwise from the heading).
    pub goal: Tensor,
    /// One-hot previous action `[B, 5]` ([`NO_ACTION`] at the start).
    pub prev_action: Tensor,
}

impl PolicyInput {
    /// Build from host vectors: `depth` `B·P·P` normalised values, `goal` `B·3`, `prev` `B`
    /// action indices (0–4).
    pub fn from_host(
        depth: Vec<f32>,
        goal: Vec<f32>,
        prev: &[usize],
        depth_px: usize,
        dev: &Device,
    ) -> candle_core::Result<Self> {
        let b = prev.len();
        let mut onehot = vec![0f32; b * (ACTIONS + 1)];
        for (i, &a) in prev.iter().enumerate() {
            onehot[i * (ACTIONS + 1) + a.min(NO_ACTION)] = 1.0;
        }
        Ok(Self {
            depth: Tensor::from_vec(depth, (b, 1, depth_px, depth_px), dev)?,
            goal: Tensor::from_vec(goal, (b, 3), dev)?,
            prev_action: Tensor::from_vec(onehot, (b, ACTIONS + 1), dev)?,
        })
    }
}

/// A GRU cell (PyTorch's `nn.GRUCell` equations; weights `x` `[3H, in]`, `h` `[3H, H]` in the
/// order reset, update, new).
#[derive(Debug, Clone)]
pub struct GruCell {
    x: Linear,
    h: Linear,
    hidden: usize,
}

fn sigmoid(x: &Tensor) -> candle_core::Result<Tensor> {
    // Written with differentiable primitives (1 / (1 + e^−x)).
    (x.neg()?.exp()? + 1.0)?.recip()
}

impl GruCell {
    pub fn new(input: usize, hidden: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(Self {
            x: linear(input, 3 * hidden, vb.pp("x"))?,
            h: linear(hidden, 3 * hidden, vb.pp("h"))?,
            hidden,
        })
    }
    /// The input projection (`[N, 3H]`), separable so a sequence projects all steps at once.
    pub fn project(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.x.forward(x)
    }
    /// One step from a projected input `[B, 3H]` and state `[B, H]`.
    pub fn step(&self, xp: &Tensor, h: &Tensor) -> candle_core::Result<Tensor> {
        let hp = self.h.forward(h)?;
        let hd = self.hidden;
        let r = sigmoid(&(xp.narrow(1, 0, hd)? + hp.narrow(1, 0, hd)?)?)?;
        let z = sigmoid(&(xp.narrow(1, hd, hd)? + hp.narrow(1, hd, hd)?)?)?;
        let n = (xp.narrow(1, 2 * hd, hd)? + (r * hp.narrow(1, 2 * hd, hd)?)?)?.tanh()?;
        // h' = (1 − z)·n + z·h = n + z·(h − n)
        &n + (z * (h - &n)?)?
    }
}

/// The policy network. Reference:
/// <https://github.com/facebookresearch/habitat-lab/blob/eb39df342b3aef334467c8c6f8a1ca7186bab072/habitat-baselines/habitat_baselines/rl/ddppo/policy/resnet_policy.py>
#[derive(Debug, Clone)]
pub struct DdppoNet {
    pub config: DdppoConfig,
    c1: PatchConv,
    c2: PatchConv,
    c3: PatchConv,
    visual_fc: Linear,
    goal_fc: Linear,
    action_fc: Linear,
    gru: GruCell,
    actor: Linear,
    critic: Linear,
}

/// Outputs of one step or a sequence.
#[derive(Debug, Clone)]
pub struct PolicyOutput {
    /// Action logits `[N, 4]`.
    pub logits: Tensor,
    /// State values `[N]`.
    pub values: Tensor,
    /// The GRU state after the last step `[B, H]`.
    pub hidden: Tensor,
}

impl DdppoNet {
    pub fn new(config: DdppoConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        config.validate().map_err(candle_core::Error::msg)?;
        let [a, b, c] = config.channels;
        let h = config.hidden;
        Ok(Self {
            config,
            c1: PatchConv::new(1, a, 4, vb.pp("c1"))?,
            c2: PatchConv::new(a, b, 2, vb.pp("c2"))?,
            c3: PatchConv::new(b, c, 2, vb.pp("c3"))?,
            visual_fc: linear(config.flat(), config.visual, vb.pp("visual_fc"))?,
            goal_fc: linear(3, config.goal_embed, vb.pp("goal_fc"))?,
            action_fc: linear(ACTIONS + 1, config.action_embed, vb.pp("action_fc"))?,
            gru: GruCell::new(config.core_input(), h, vb.pp("gru"))?,
            // A fresh network's values come from `initialise` (the actor near uniform, STOP
            // lowered); candle's initialisers here only give the shapes.
            actor: linear(h, ACTIONS, vb.pp("actor"))?,
            critic: linear(h, 1, vb.pp("critic"))?,
        })
    }

    /// Draw a fresh network's parameters from a seeded stream (candle's initialisers use an
    /// unseeded generator, so two runs of the same training would differ): weights normal
    /// with Kaiming's ReLU scale √(2/fan_in), the actor's with σ 0.01 (habitat: orthogonal,
    /// gain 0.01), biases 0 except the STOP logit's `stop_bias_init`. `varmap` is the one
    /// `new` drew its variables from.
    pub fn initialise(&self, varmap: &mut candle_nn::VarMap, seed: u64) -> candle_core::Result<()> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut names: Vec<(String, Vec<usize>)> = {
            let data = varmap
                .data()
                .lock()
                .map_err(|_| candle_core::Error::msg("variable map poisoned"))?;
            data.iter()
                .map(|(k, v)| (k.clone(), v.as_tensor().dims().to_vec()))
                .collect()
        };
        names.sort();
        for (name, dims) in names {
            let n: usize = dims.iter().product();
            let values: Vec<f32> = if name.ends_with("weight") {
                let fan_in = dims.get(1).copied().unwrap_or(1).max(1) as f64;
                let std = if name == "actor.weight" {
                    0.01
                } else {
                    (2.0 / fan_in).sqrt()
                };
                // Box–Muller.
                (0..n)
                    .map(|_| {
                        let u1: f64 = rng.gen_range(f64::EPSILON..1.0);
                        let u2: f64 = rng.gen();
                        let z = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                        (z * std) as f32
                    })
                    .collect()
            } else {
                let mut b = vec![0f32; n];
                if name == "actor.bias" {
                    b[0] = self.config.stop_bias_init as f32;
                }
                b
            };
            varmap.set_one(
                &name,
                Tensor::from_vec(values, dims.as_slice(), &Device::Cpu)?,
            )?;
        }
        Ok(())
    }

    /// The per-step features fed to the GRU, `[N, core_input]`.
    pub fn encode(&self, input: &PolicyInput) -> candle_core::Result<Tensor> {
        let n = input.depth.dim(0)?;
        let p = self.config.depth_px;
        // [N, 1, P, P] is already channels-last with one channel.
        let v = self.c1.forward(&input.depth.reshape((n, p, p, 1))?)?;
        let v = self.c2.forward(&v)?;
        let v = self.c3.forward(&v)?;
        let v = self
            .visual_fc
            .forward(&v.reshape((n, self.config.flat()))?)?
            .relu()?;
        let g = self.goal_fc.forward(&input.goal)?.relu()?;
        let a = self.action_fc.forward(&input.prev_action)?.relu()?;
        Tensor::cat(&[v, g, a], 1)
    }

    fn heads(&self, h: &Tensor) -> candle_core::Result<(Tensor, Tensor)> {
        let logits = self.actor.forward(h)?;
        let values = self.critic.forward(h)?.squeeze(1)?;
        Ok((logits, values))
    }

    /// One step for a batch of `B` environments: `hidden` `[B, H]`, `mask` `[B, 1]` (0 where
    /// an episode starts, which clears the state).
    pub fn forward(
        &self,
        input: &PolicyInput,
        hidden: &Tensor,
        mask: &Tensor,
    ) -> candle_core::Result<PolicyOutput> {
        let x = self.gru.project(&self.encode(input)?)?;
        let h = self.gru.step(&x, &hidden.broadcast_mul(mask)?)?;
        let (logits, values) = self.heads(&h)?;
        Ok(PolicyOutput {
            logits,
            values,
            hidden: h,
        })
    }

    /// A sequence of `T` steps of `B` environments, time-major (`input` has `T·B` rows, row
    /// `t·B + b`), from the state `hidden0` `[B, H]`; `masks` `[T, B]` clears the state where
    /// an episode starts. Outputs have `T·B` rows in the same order.
    pub fn forward_sequence(
        &self,
        input: &PolicyInput,
        hidden0: &Tensor,
        masks: &Tensor,
    ) -> candle_core::Result<PolicyOutput> {
        let (t_len, b) = masks.dims2()?;
        let x = self.gru.project(&self.encode(input)?)?;
        let mut h = hidden0.clone();
        let mut hs = Vec::with_capacity(t_len);
        for t in 0..t_len {
            let m = masks.get(t)?.reshape((b, 1))?;
            h = self
                .gru
                .step(&x.narrow(0, t * b, b)?, &h.broadcast_mul(&m)?)?;
            hs.push(h.clone());
        }
        let all = Tensor::cat(&hs, 0)?;
        let (logits, values) = self.heads(&all)?;
        Ok(PolicyOutput {
            logits,
            values,
            hidden: h,
        })
    }

    /// A zero GRU state for `b` environments.
    pub fn zero_hidden(&self, b: usize, dev: &Device) -> candle_core::Result<Tensor> {
        Tensor::zeros((b, self.config.hidden), DType::F32, dev)
    }
}

/// Log-probabilities over the last dimension (differentiable: logits − logsumexp).
pub fn log_softmax(logits: &Tensor) -> candle_core::Result<Tensor> {
    let max = logits.max_keepdim(D::Minus1)?.detach();
    let shifted = logits.broadcast_sub(&max)?;
    let lse = shifted.exp()?.sum_keepdim(D::Minus1)?.log()?;
    shifted.broadcast_sub(&lse)
}
