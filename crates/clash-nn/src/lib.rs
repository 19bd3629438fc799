//! Candle building blocks shared by clash's models.
//!
//! candle-nn 0.11's `LayerNorm` takes a fused kernel for contiguous inputs, and
//! `ops::softmax_last_dim` is a fused kernel too; neither has a backward pass, so gradients
//! silently stop at them (the parameters before them never train). These versions are
//! written with differentiable tensor ops; the forward results are the same.
//!
//! candle 0.11 sums a broadcast operand's gradient over the leading dimensions with a loop
//! that does a divide and a modulo per element, and a bias or a layer norm's affine is such
//! an operand: in a training step of the small planner that loop took more time than every
//! matmul together. [`Linear`] and [`LayerNorm`] here repeat their vectors over the rows with
//! a rank-1 matmul instead (`ones[N,1]·v[1,H]`), whose gradient is a matmul too; forward
//! results and parameter names are candle-nn's.

use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;

/// `v` (`[H]`) repeated over `n` rows as `[n, H]`, by a matmul (see the crate docs).
/// How many entries of `t` are NaN or infinite (a checkpoint with any of them loads, and then
/// every forward pass gives NaN probabilities: loaders refuse it, naming the tensor).
pub fn non_finite_count(t: &Tensor) -> Result<usize> {
    let v = t
        .to_dtype(candle_core::DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    Ok(v.iter().filter(|x| !x.is_finite()).count())
}

pub fn repeat_rows(v: &Tensor, n: usize) -> Result<Tensor> {
    let h = v.dim(0)?;
    let ones = Tensor::ones((n, 1), v.dtype(), v.device())?;
    ones.matmul(&v.reshape((1, h))?)
}

/// A linear layer `y = x·Wᵀ + b` over the last dimension of any input, with the parameters
/// of candle-nn's `Linear` (`weight` `[out, in]`, `bias` `[out]`) and its initialisation.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    pub fn new(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self { weight, bias }
    }

    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let Some((&k, lead)) = dims.split_last() else {
            candle_core::bail!("linear: scalar input");
        };
        let n: usize = lead.iter().product();
        let x2 = x.contiguous()?.reshape((n, k))?;
        let mut y = x2.matmul(&self.weight.t()?)?;
        if let Some(b) = &self.bias {
            y = (y + repeat_rows(b, n)?)?;
        }
        let out = self.weight.dim(0)?;
        let mut shape = lead.to_vec();
        shape.push(out);
        y.reshape(shape)
    }
}

impl candle_core::Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Linear::forward(self, x)
    }
}

/// candle-nn's `linear`: Kaiming-normal weight, bias uniform in ±1/√in.
pub fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let w = vb.get_with_hints(
        (out_dim, in_dim),
        "weight",
        candle_nn::init::DEFAULT_KAIMING_NORMAL,
    )?;
    let bound = 1. / (in_dim as f64).sqrt();
    let b = vb.get_with_hints(
        out_dim,
        "bias",
        candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
    )?;
    Ok(Linear::new(w, Some(b)))
}

/// Layer normalisation over the last dimension, differentiable. Parameters `weight` and
/// `bias`, as candle-nn's (checkpoints are interchangeable).
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub fn new(weight: Tensor, bias: Tensor, eps: f64) -> Self {
        Self { weight, bias, eps }
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = x.dim(D::Minus1)? as f64;
        let mean = (x.sum_keepdim(D::Minus1)? / h)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = (xc.sqr()?.sum_keepdim(D::Minus1)? / h)?;
        let xn = xc.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        let dims = xn.dims().to_vec();
        let n: usize = dims[..dims.len() - 1].iter().product();
        let w = repeat_rows(&self.weight, n)?.reshape(dims.as_slice())?;
        let b = repeat_rows(&self.bias, n)?.reshape(dims.as_slice())?;
        (xn * w)? + b
    }
}

impl candle_core::Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        LayerNorm::forward(self, x)
    }
}

/// A layer norm of width `dim` from `vb` (`weight` initialised to 1, `bias` to 0).
pub fn layer_norm(dim: usize, eps: f64, vb: VarBuilder) -> Result<LayerNorm> {
    Ok(LayerNorm {
        weight: vb.get_with_hints(dim, "weight", candle_nn::Init::Const(1.0))?,
        bias: vb.get_with_hints(dim, "bias", candle_nn::Init::Const(0.0))?,
        eps,
    })
}

/// Softmax over the last dimension, differentiable.
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    candle_nn::ops::softmax(x, D::Minus1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    #[test]
    fn linear_matches_candle_nn_in_values_and_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_tensor(
            &Tensor::arange(0f32, 30.0, &dev)?
                .reshape((2, 3, 5))?
                .cos()?,
        )?;
        let w = Var::from_tensor(&Tensor::arange(0f32, 20.0, &dev)?.reshape((4, 5))?.sin()?)?;
        let b = Var::from_tensor(&Tensor::new(&[0.1f32, -0.3, 0.2, 0.5], &dev)?)?;
        let ours = Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()));
        let theirs = candle_nn::Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()));
        // A non-contiguous input too (a narrowed view).
        for input in [x.as_tensor().clone(), x.as_tensor().narrow(1, 1, 2)?] {
            let a = ours.forward(&input)?;
            let c = candle_core::Module::forward(&theirs, &input)?;
            assert_eq!(a.dims(), c.dims());
            let diff = (&a - &c)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert!(diff < 1e-5, "{diff}");
            let weights = Tensor::arange(0f32, 4.0, &dev)?;
            let ga = a.broadcast_mul(&weights)?.sum_all()?.backward()?;
            let gc = c.broadcast_mul(&weights)?.sum_all()?.backward()?;
            for v in [&x, &w, &b] {
                let (p, q) = (
                    ga.get(v.as_tensor()).expect("grad"),
                    gc.get(v.as_tensor()).expect("grad"),
                );
                let d = (p - q)?.abs()?.max_all()?.to_scalar::<f32>()?;
                assert!(d < 1e-4, "{d}");
            }
        }
        Ok(())
    }

    #[test]
    fn matches_candle_forward_and_has_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_tensor(
            &Tensor::arange(0f32, 24.0, &dev)?
                .reshape((2, 3, 4))?
                .sin()?,
        )?;
        let w = Var::from_tensor(&Tensor::new(&[1.0f32, 2.0, 0.5, -1.0], &dev)?)?;
        let b = Var::from_tensor(&Tensor::new(&[0.1f32, 0.0, -0.2, 0.3], &dev)?)?;
        let ours = LayerNorm::new(w.as_tensor().clone(), b.as_tensor().clone(), 1e-5);
        let theirs = candle_nn::LayerNorm::new(w.as_tensor().clone(), b.as_tensor().clone(), 1e-5);
        let a = ours.forward(x.as_tensor())?;
        let c = candle_core::Module::forward(&theirs, x.as_tensor())?;
        let diff = (a.clone() - c)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(diff < 1e-5, "{diff}");
        let s = softmax_last_dim(&a)?;
        let fused = candle_nn::ops::softmax_last_dim(&a)?;
        let d2 = (s.clone() - fused)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(d2 < 1e-6, "{d2}");
        // Gradients reach the input and both parameters through the norm and the softmax.
        let loss = s
            .broadcast_mul(&Tensor::arange(0f32, 4.0, &dev)?)?
            .sum_all()?;
        let g = loss.backward()?;
        for (name, v) in [("x", &x), ("weight", &w), ("bias", &b)] {
            let n = g
                .get(v.as_tensor())
                .map(|t| t.abs()?.sum_all()?.to_scalar::<f32>())
                .transpose()?
                .unwrap_or(0.0);
            assert!(n > 0.0, "no gradient for {name}");
        }
        Ok(())
    }
}

/// A convolution whose kernel equals its stride (no overlap, no padding) on a channels-last
/// input `[N, H, W, C]`: each `k × k × C` patch through one linear layer, then ReLU. All of
/// it is one reshape and one matmul, so it trains at gemm speed where candle 0.11's CPU
/// `conv2d` backward ran a dot product per output element (the DD-PPO policy's and the
/// planner's view CNN's layers).
#[derive(Debug, Clone)]
pub struct PatchConv {
    lin: Linear,
    k: usize,
}

impl PatchConv {
    pub fn new(c_in: usize, c_out: usize, k: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            lin: linear(k * k * c_in, c_out, vb)?,
            k,
        })
    }
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (n, h, w, c) = x.dims4()?;
        let k = self.k;
        let (ho, wo) = (h / k, w / k);
        let patches = x
            .reshape((n, ho, k, wo, k * c))?
            .transpose(2, 3)?
            .contiguous()?
            .reshape((n * ho * wo, k * k * c))?;
        self.lin.forward(&patches)?.relu()?.reshape((n, ho, wo, ()))
    }
}
