//! The frozen BERT-family text encoder's forward pass (all-MiniLM-L6-v2 by default), on
//! clash's layers: [`clash_nn::Linear`] takes the few-rows kernel (`clash_nn::rows_gemm`) for
//! the 20–80 tokens of one instruction, and [`clash_nn::LayerNorm`] and
//! [`clash_nn::softmax_last_dim`] candle's one-pass kernels, since nothing here tracks a
//! gradient. candle-transformers' `BertModel`, which this replaces, runs candle-nn's
//! `Linear` through the packed `gemm` crate: on one instruction the packing and its
//! micro-kernel took 56 % of the encoding under `perf`, and the encoding was 1.1× PyTorch's
//! time (`clash bench rsmp`).
//!
//! The same computation as Hugging Face's `BertModel` (post-LN layers, absolute position
//! embeddings, token type 0, `(1 − mask)·f32::MIN` on the attention logits):
//! <https://github.com/huggingface/transformers/blob/6eedfa6dd15dc1e22a55ae036f681914e5a0d9a1/src/transformers/models/bert/modeling_bert.py>,
//! and parameter names as candle-transformers' `bert.rs` reads them, so the same
//! `model.safetensors` loads. The sums run in another order than `gemm`'s: the token states
//! agree with candle-transformers' to float rounding (tested), not bit for bit.

use candle_core::{Result, Tensor};
use candle_nn::{Embedding, Module, VarBuilder};
use candle_transformers::models::bert::{Config, HiddenAct};
use clash_nn::{layer_norm, linear, LayerNorm, Linear};

/// Word + position + token-type embeddings, then a layer norm.
struct Embeddings {
    word: Embedding,
    position: Embedding,
    token_type: Embedding,
    norm: LayerNorm,
}

impl Embeddings {
    fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        let h = cfg.hidden_size;
        Ok(Self {
            word: candle_nn::embedding(cfg.vocab_size, h, vb.pp("word_embeddings"))?,
            position: candle_nn::embedding(
                cfg.max_position_embeddings,
                h,
                vb.pp("position_embeddings"),
            )?,
            token_type: candle_nn::embedding(
                cfg.type_vocab_size,
                h,
                vb.pp("token_type_embeddings"),
            )?,
            norm: layer_norm(h, cfg.layer_norm_eps, vb.pp("LayerNorm"))?,
        })
    }

    /// `ids`: `[B, L]` → `[B, L, H]`, every token of type 0.
    fn forward(&self, ids: &Tensor) -> Result<Tensor> {
        let (_, len) = ids.dims2()?;
        let positions = Tensor::arange(0u32, len as u32, ids.device())?;
        let types = Tensor::zeros(len, candle_core::DType::U32, ids.device())?;
        let per_position =
            (self.position.forward(&positions)? + self.token_type.forward(&types)?)?;
        self.norm
            .forward(&self.word.forward(ids)?.broadcast_add(&per_position)?)
    }
}

/// Multi-head self-attention with its output projection, residual and layer norm.
struct Attention {
    query: Linear,
    key: Linear,
    value: Linear,
    out: Linear,
    norm: LayerNorm,
    heads: usize,
}

impl Attention {
    fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        let h = cfg.hidden_size;
        let own = vb.pp("self");
        Ok(Self {
            query: linear(h, h, own.pp("query"))?,
            key: linear(h, h, own.pp("key"))?,
            value: linear(h, h, own.pp("value"))?,
            out: linear(h, h, vb.pp("output").pp("dense"))?,
            norm: layer_norm(h, cfg.layer_norm_eps, vb.pp("output").pp("LayerNorm"))?,
            heads: cfg.num_attention_heads,
        })
    }

    fn heads_of(&self, t: Tensor) -> Result<Tensor> {
        let (b, l, h) = t.dims3()?;
        t.reshape((b, l, self.heads, h / self.heads))?
            .transpose(1, 2)?
            .contiguous()
    }

    /// `x`: `[B, L, H]`; `bias`: `[B, 1, 1, L]`.
    fn forward(&self, x: &Tensor, bias: &Tensor) -> Result<Tensor> {
        let (b, l, h) = x.dims3()?;
        let q = self.heads_of(self.query.forward(x)?)?;
        let k = self.heads_of(self.key.forward(x)?)?;
        let v = self.heads_of(self.value.forward(x)?)?;
        let scale = 1.0 / ((h / self.heads) as f64).sqrt();
        let logits = (q.matmul(&k.t()?)? * scale)?.broadcast_add(bias)?;
        let att = clash_nn::softmax_last_dim(&logits)?;
        let ctx = att.matmul(&v)?.transpose(1, 2)?.reshape((b, l, h))?;
        self.norm.forward(&(self.out.forward(&ctx)? + x)?)
    }
}

/// The feed-forward block: up-projection, activation, down-projection, residual, layer norm.
struct FeedForward {
    up: Linear,
    act: HiddenAct,
    down: Linear,
    norm: LayerNorm,
}

impl FeedForward {
    fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        let (h, i) = (cfg.hidden_size, cfg.intermediate_size);
        Ok(Self {
            up: linear(h, i, vb.pp("intermediate").pp("dense"))?,
            act: cfg.hidden_act,
            down: linear(i, h, vb.pp("output").pp("dense"))?,
            norm: layer_norm(h, cfg.layer_norm_eps, vb.pp("output").pp("LayerNorm"))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let up = match self.act {
            // The exact (erf) GELU, as BERT; `forward_gelu` is the tanh approximation.
            HiddenAct::Gelu => self.up.forward_gelu_erf(x)?,
            HiddenAct::GeluApproximate => self.up.forward_gelu(x)?,
            HiddenAct::Relu => self.up.forward(x)?.relu()?,
        };
        self.norm.forward(&(self.down.forward(&up)? + x)?)
    }
}

struct Layer {
    attention: Attention,
    ffn: FeedForward,
}

impl Layer {
    fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        Ok(Self {
            attention: Attention::new(vb.pp("attention"), cfg)?,
            ffn: FeedForward::new(vb.clone(), cfg)?,
        })
    }

    fn forward(&self, x: &Tensor, bias: &Tensor) -> Result<Tensor> {
        self.ffn.forward(&self.attention.forward(x, bias)?)
    }
}

/// A BERT encoder without its pooler: token ids and mask in, last hidden states out.
pub struct Bert {
    embeddings: Embeddings,
    layers: Vec<Layer>,
}

impl Bert {
    /// Parameters under `embeddings.*` and `encoder.layer.N.*`, or the same under `bert.`
    /// (Hugging Face's names).
    pub fn new(vb: VarBuilder, cfg: &Config) -> Result<Self> {
        if cfg.num_attention_heads == 0 || !cfg.hidden_size.is_multiple_of(cfg.num_attention_heads)
        {
            candle_core::bail!(
                "hidden_size {} is not a multiple of num_attention_heads {}",
                cfg.hidden_size,
                cfg.num_attention_heads
            );
        }
        let vb = if vb.contains_tensor("bert.embeddings.word_embeddings.weight") {
            vb.pp("bert")
        } else {
            vb
        };
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| Layer::new(vb.pp(format!("encoder.layer.{i}")), cfg))
            .collect::<Result<_>>()?;
        Ok(Self {
            embeddings: Embeddings::new(vb.pp("embeddings"), cfg)?,
            layers,
        })
    }

    /// `ids`: `[B, L]` (u32), `mask`: `[B, L]` (f32, 1 token, 0 padding) → `[B, L, H]`.
    pub fn forward(&self, ids: &Tensor, mask: &Tensor) -> Result<Tensor> {
        // torch.finfo(f32).min on padded keys, as Hugging Face's extended attention mask.
        let bias = (mask.ones_like()? - mask)?
            .affine(f32::MIN as f64, 0.0)?
            .unsqueeze(1)?
            .unsqueeze(1)?;
        let mut x = self.embeddings.forward(ids)?;
        for layer in &self.layers {
            x = layer.forward(&x, &bias)?;
        }
        Ok(x)
    }
}
