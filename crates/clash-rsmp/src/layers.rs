//! Transformer building blocks (post-LN, as BERT and DUET): multi-head attention with an
//! additive bias, a self-attention layer, DUET's cross-modal layer, and the causal
//! adjustment modules of paper Eq. 1–2.

use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;
use clash_nn::{linear, Linear};

/// Additive attention bias from a key mask `[B, L]` (1 keep, 0 drop): `[B, 1, 1, L]`.
pub fn key_bias(mask: &Tensor) -> Result<Tensor> {
    ((mask - 1.0)? * 1e9)?.unsqueeze(1)?.unsqueeze(1)
}

pub use clash_nn::LayerNorm;

pub fn ln(dim: usize, vb: VarBuilder) -> Result<LayerNorm> {
    clash_nn::layer_norm(dim, 1e-12, vb)
}

fn maybe_dropout(x: &Tensor, p: f64, train: bool) -> Result<Tensor> {
    if train && p > 0.0 {
        crate::dropout::dropout(x, p as f32)
    } else {
        Ok(x.clone())
    }
}

/// Multi-head attention. `bias` broadcasts to `[B, heads, Lq, Lk]`.
#[derive(Debug, Clone)]
pub struct Attention {
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    heads: usize,
}

impl Attention {
    pub fn new(hidden: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        if heads == 0 || !hidden.is_multiple_of(heads) {
            candle_core::bail!("hidden {hidden} is not a multiple of heads {heads}");
        }
        Ok(Self {
            q: linear(hidden, hidden, vb.pp("q"))?,
            k: linear(hidden, hidden, vb.pp("k"))?,
            v: linear(hidden, hidden, vb.pp("v"))?,
            o: linear(hidden, hidden, vb.pp("o"))?,
            heads,
        })
    }

    fn split(&self, t: Tensor) -> Result<Tensor> {
        let (b, l, h) = t.dims3()?;
        t.reshape((b, l, self.heads, h / self.heads))?
            .transpose(1, 2)?
            .contiguous()
    }

    /// Keys and values of `kv` (`[B, L, H]`), split into heads: `[B, heads, L, H/heads]`
    /// each. A cross-attention layer over the instruction computes them once per episode.
    pub fn project_kv(&self, kv: &Tensor) -> Result<KeysValues> {
        Ok(KeysValues {
            k: self.split(self.k.forward(kv)?)?,
            v: self.split(self.v.forward(kv)?)?,
        })
    }

    pub fn forward(&self, x: &Tensor, kv: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        self.forward_kv(x, &self.project_kv(kv)?, bias)
    }

    /// Attention of `x` over keys and values projected before ([`Attention::project_kv`]).
    pub fn forward_kv(&self, x: &Tensor, kv: &KeysValues, bias: Option<&Tensor>) -> Result<Tensor> {
        let (b, lq, h) = x.dims3()?;
        let dh = h / self.heads;
        let q = self.split(self.q.forward(x)?)?;
        let att = (q.matmul(&kv.k.t()?)? * (1.0 / (dh as f64).sqrt()))?;
        let att = match bias {
            Some(bias) => att.broadcast_add(bias)?,
            None => att,
        };
        // Differentiable: candle-nn's fused `softmax_last_dim` has no backward pass.
        let att = clash_nn::softmax_last_dim(&att)?;
        let out = att.matmul(&kv.v)?.transpose(1, 2)?.reshape((b, lq, h))?;
        self.o.forward(&out)
    }
}

/// One attention layer's keys and values, split into heads.
#[derive(Debug, Clone)]
pub struct KeysValues {
    pub k: Tensor,
    pub v: Tensor,
}

#[derive(Debug, Clone)]
struct FeedForward {
    up: Linear,
    down: Linear,
}

impl FeedForward {
    fn new(hidden: usize, inter: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            up: linear(hidden, inter, vb.pp("up"))?,
            down: linear(inter, hidden, vb.pp("down"))?,
        })
    }
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.down.forward(&self.up.forward_gelu(x)?)
    }
}

/// Self-attention + feed-forward, post-LN.
#[derive(Debug, Clone)]
pub struct SelfLayer {
    attn: Attention,
    ln1: LayerNorm,
    ffn: FeedForward,
    ln2: LayerNorm,
    dropout: f64,
}

impl SelfLayer {
    pub fn new(
        hidden: usize,
        heads: usize,
        inter: usize,
        dropout: f64,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            attn: Attention::new(hidden, heads, vb.pp("attn"))?,
            ln1: ln(hidden, vb.pp("ln1"))?,
            ffn: FeedForward::new(hidden, inter, vb.pp("ffn"))?,
            ln2: ln(hidden, vb.pp("ln2"))?,
            dropout,
        })
    }
    pub fn forward(&self, x: &Tensor, bias: Option<&Tensor>, train: bool) -> Result<Tensor> {
        let a = maybe_dropout(&self.attn.forward(x, x, bias)?, self.dropout, train)?;
        let x = self.ln1.forward(&(x + a)?)?;
        let f = maybe_dropout(&self.ffn.forward(&x)?, self.dropout, train)?;
        self.ln2.forward(&(x + f)?)
    }
}

/// DUET's cross-modal layer: cross-attention to the text, then (graph-aware) self-attention,
/// then feed-forward; each post-LN with a residual.
#[derive(Debug, Clone)]
pub struct CrossLayer {
    cross: Attention,
    ln_c: LayerNorm,
    inner: SelfLayer,
    dropout: f64,
}

impl CrossLayer {
    pub fn new(
        hidden: usize,
        heads: usize,
        inter: usize,
        dropout: f64,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            cross: Attention::new(hidden, heads, vb.pp("cross"))?,
            ln_c: ln(hidden, vb.pp("ln_c"))?,
            inner: SelfLayer::new(hidden, heads, inter, dropout, vb.pp("self"))?,
            dropout,
        })
    }
    /// The instruction's keys and values for this layer's cross-attention.
    pub fn text_kv(&self, text: &Tensor) -> Result<KeysValues> {
        self.cross.project_kv(text)
    }

    pub fn forward(
        &self,
        x: &Tensor,
        text_kv: &KeysValues,
        text_bias: &Tensor,
        self_bias: &Tensor,
        train: bool,
    ) -> Result<Tensor> {
        let c = maybe_dropout(
            &self.cross.forward_kv(x, text_kv, Some(text_bias))?,
            self.dropout,
            train,
        )?;
        let x = self.ln_c.forward(&(x + c)?)?;
        self.inner.forward(&x, Some(self_bias), train)
    }
}

fn expand_dict(dict: &Tensor, b: usize) -> Result<Tensor> {
    let (k, h) = dict.dims2()?;
    dict.unsqueeze(0)?.broadcast_as((b, k, h))?.contiguous()
}

/// Back-door adjustment (paper Eq. 1): `BA(x, z) = f_x(x) + E_z[f_z(z)]`, the expectation over
/// the confounder dictionary taken with attention weights from `x` (as GOAT), then
/// `LN(ψ(·))` (paper: `G_s = LN[ψ_s(BA(Q_s, Z_k))]`).
#[derive(Debug, Clone)]
pub struct BackDoor {
    fx: Linear,
    fz: Linear,
    attn: Attention,
    psi: Linear,
    norm: LayerNorm,
}

impl BackDoor {
    pub fn new(hidden: usize, dict_dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fx: linear(hidden, hidden, vb.pp("fx"))?,
            fz: linear(dict_dim, hidden, vb.pp("fz"))?,
            attn: Attention::new(hidden, heads, vb.pp("attn"))?,
            psi: linear(hidden, hidden, vb.pp("psi"))?,
            norm: ln(hidden, vb.pp("ln"))?,
        })
    }
    /// `x`: `[B, L, H]`; `dict`: `[K, dict_dim]`; `log_prior`: `log P(z)` of the entries as
    /// an additive bias on the attention logits (`[1, 1, 1, K]`; `None`: uniform).
    pub fn forward(&self, x: &Tensor, dict: &Tensor, log_prior: Option<&Tensor>) -> Result<Tensor> {
        self.forward_prior(x, &self.dict_kv(dict, x.dim(0)?)?, log_prior)
    }

    /// The dictionary's keys and values for a batch of `b` (constants of the network: the
    /// agent computes them once per episode).
    pub fn dict_kv(&self, dict: &Tensor, b: usize) -> Result<KeysValues> {
        self.attn
            .project_kv(&expand_dict(&self.fz.forward(dict)?, b)?)
    }

    /// [`BackDoor::forward`] on keys and values from [`BackDoor::dict_kv`].
    pub fn forward_kv(&self, x: &Tensor, dict_kv: &KeysValues) -> Result<Tensor> {
        self.forward_prior(x, dict_kv, None)
    }

    /// [`BackDoor::forward_kv`] with the entries' `log P(z)` on the attention logits.
    pub fn forward_prior(
        &self,
        x: &Tensor,
        dict_kv: &KeysValues,
        log_prior: Option<&Tensor>,
    ) -> Result<Tensor> {
        let hx = self.fx.forward(x)?;
        let ez = self.attn.forward_kv(&hx, dict_kv, log_prior)?;
        let out = (x + self.psi.forward(&(hx + ez)?)?)?;
        self.norm.forward(&out)
    }
}

/// CLASH's visual back-door (the released [`vilmodel_scalevln.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/models/etp/vilmodel_scalevln.py), `ImageEmbeddings`, the
/// type-1 intervention it runs): on every view's embedding `e`, before the panorama encoder,
/// `LN[W_e·e + W_z·Σ_z P(z)·LN(W_b·z)]` over the room-type dictionary `z` with its prior —
/// the back-door expectation over the confounder, one vector for every view.
#[derive(Debug, Clone)]
pub struct ViewBackDoor {
    before: Linear,
    before_ln: LayerNorm,
    after_z: Linear,
    after_e: Linear,
    norm: LayerNorm,
}

impl ViewBackDoor {
    pub fn new(hidden: usize, dict_dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            before: linear(dict_dim, hidden, vb.pp("before"))?,
            before_ln: ln(hidden, vb.pp("before_ln"))?,
            after_z: linear(hidden, hidden, vb.pp("after_z"))?,
            after_e: linear(hidden, hidden, vb.pp("after_e"))?,
            norm: ln(hidden, vb.pp("ln"))?,
        })
    }

    /// `e`: `[B, V, H]`; `dict`: `[K, dict_dim]`; `prior`: `[K]`, summing to 1.
    pub fn forward(&self, e: &Tensor, dict: &Tensor, prior: &Tensor) -> Result<Tensor> {
        self.apply(e, &self.adjustment(dict, prior)?)
    }

    /// `W_z·Σ_z P(z)·LN(W_b·z)` as `[1, 1, H]`: a constant of the network, computed once per
    /// episode with the instruction's memory.
    pub fn adjustment(&self, dict: &Tensor, prior: &Tensor) -> Result<Tensor> {
        let z = self.before_ln.forward(&self.before.forward(dict)?)?;
        let expected = prior.unsqueeze(0)?.matmul(&z)?;
        self.after_z.forward(&expected)?.unsqueeze(0)
    }

    /// [`ViewBackDoor::forward`] with the adjustment from [`ViewBackDoor::adjustment`].
    pub fn apply(&self, e: &Tensor, adjustment: &Tensor) -> Result<Tensor> {
        self.norm
            .forward(&self.after_e.forward(e)?.broadcast_add(adjustment)?)
    }
}

/// Front-door adjustment (paper Eq. 2): `FA(x, x') = E_x'[x'] + E_m|x[m]`, cross-sampling the
/// global K-means dictionary with cross-attention and in-sampling the current input with
/// self-attention.
#[derive(Debug, Clone)]
pub struct FrontDoor {
    fz: Linear,
    cross: Attention,
    inner: Attention,
    norm: LayerNorm,
}

impl FrontDoor {
    pub fn new(hidden: usize, dict_dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fz: linear(dict_dim, hidden, vb.pp("fz"))?,
            cross: Attention::new(hidden, heads, vb.pp("cross"))?,
            inner: Attention::new(hidden, heads, vb.pp("self"))?,
            norm: ln(hidden, vb.pp("ln"))?,
        })
    }
    pub fn forward(&self, x: &Tensor, dict: &Tensor, bias: Option<&Tensor>) -> Result<Tensor> {
        self.forward_kv(x, &self.dict_kv(dict, x.dim(0)?)?, bias)
    }

    /// The dictionary's keys and values for a batch of `b` (constants of the network).
    pub fn dict_kv(&self, dict: &Tensor, b: usize) -> Result<KeysValues> {
        self.cross
            .project_kv(&expand_dict(&self.fz.forward(dict)?, b)?)
    }

    /// [`FrontDoor::forward`] on keys and values from [`FrontDoor::dict_kv`].
    pub fn forward_kv(
        &self,
        x: &Tensor,
        dict_kv: &KeysValues,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        let ex = self.cross.forward_kv(x, dict_kv, None)?;
        let em = self.inner.forward(x, x, bias)?;
        self.norm.forward(&((x + ex)? + em)?)
    }
}

/// CLASH's gate on a causal module's output ([`vlnbert_init.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/models/etp/vlnbert_init.py) / [`vilmodel_scalevln.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/models/etp/vilmodel_scalevln.py),
/// the text, visual and front-door "doors"): per channel `g = σ(W·[x; a] + b)` and
/// `x + g ⊙ (a − x)`, a learned blend of the input `x` with its adjustment `a`. At `g = 0`
/// the input passes unchanged, so a module that does not help can switch itself off.
#[derive(Debug, Clone)]
pub struct Gate {
    w: Linear,
}

impl Gate {
    pub fn new(hidden: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            w: linear(2 * hidden, hidden, vb)?,
        })
    }

    /// `x`, `adjusted`: `[B, L, H]`.
    pub fn forward(&self, x: &Tensor, adjusted: &Tensor) -> Result<Tensor> {
        let g =
            candle_nn::ops::sigmoid(&self.w.forward(&Tensor::cat(&[x, adjusted], D::Minus1)?)?)?;
        x + g.mul(&(adjusted - x)?)?
    }
}

/// DUET's prediction head: Linear → ReLU → LN → Linear(1).
#[derive(Debug, Clone)]
pub struct ScoreHead {
    a: Linear,
    norm: LayerNorm,
    b: Linear,
}

impl ScoreHead {
    pub fn new(hidden: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            a: linear(hidden, hidden, vb.pp("a"))?,
            norm: ln(hidden, vb.pp("ln"))?,
            b: linear(hidden, 1, vb.pp("b"))?,
        })
    }
    /// `[B, L, H]` → `[B, L]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = self.norm.forward(&self.a.forward(x)?.relu()?)?;
        self.b.forward(&h)?.squeeze(D::Minus1)
    }
}
