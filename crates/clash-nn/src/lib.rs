//! Candle building blocks shared by clash's models.
//!
//! candle-nn 0.11's `LayerNorm` takes a fused kernel for contiguous inputs, and
//! `ops::softmax_last_dim` is a fused kernel too; neither has a backward pass, so gradients
//! silently stop at them (the parameters before them never train). These versions are
//! written with differentiable tensor ops; the forward results are the same.

use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;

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
        xn.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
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
