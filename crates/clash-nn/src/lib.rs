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
//!
//! At inference nothing needs a gradient: when neither the input nor the parameters track
//! one ([`Tensor::track_op`]: a checkpoint loaded from a file, not a `VarMap` being trained),
//! [`Linear`] adds its bias with a broadcast and [`LayerNorm`] and [`softmax_last_dim`] run
//! candle's fused kernels, which make one pass over the data where the differentiable
//! versions make eight. Their results agree to float rounding (tested).
//!
//! In training on the CPU the differentiable versions are not the composed ops either:
//! [`fused`] makes the layer norm, the softmax, the GELU and the bias add one custom op each,
//! forward and backward one pass over the rows, and [`adamw`] updates each parameter in one
//! pass. Together with candle's elementwise thread pool off (the `clash` binary's `main`),
//! a training step of the small planner takes half the time (`clash bench train`).

use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;

pub mod adamw;
pub mod fused;
pub mod gelu;
pub mod packed_gemm;
pub mod rows_gemm;

/// How many entries of `t` are NaN or infinite (a checkpoint with any of them loads, and then
/// every forward pass gives NaN probabilities: loaders refuse it, naming the tensor).
pub fn non_finite_count(t: &Tensor) -> Result<usize> {
    let v = t
        .to_dtype(candle_core::DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    Ok(v.iter().filter(|x| !x.is_finite()).count())
}

/// The values of a `VarMap` as plain tensors (no gradient tracking), keyed by name: what a
/// loaded checkpoint holds, so a model built from them takes the inference paths.
pub fn plain_tensors(vm: &candle_nn::VarMap) -> Result<std::collections::HashMap<String, Tensor>> {
    let vars = vm
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("the VarMap's lock is poisoned".into()))?;
    Ok(vars
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect())
}

/// Whether any of `ts` records a gradient graph (training); `false` takes the fused kernels.
fn tracks_grad(ts: &[&Tensor]) -> bool {
    ts.iter().any(|t| t.track_op())
}

/// `v` (`[H]`) repeated over `n` rows as `[n, H]`, by a matmul (see the crate docs).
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
    /// The weight as [`packed_gemm`] panels, made on the first few-rows inference call of a
    /// weight that is not a training `Var` (a `Var` changes in place, its panels would not);
    /// `None` inside once such a call found it one. Shared by clones.
    packed: std::sync::Arc<std::sync::OnceLock<Option<packed_gemm::PackedWeight>>>,
}

impl Linear {
    pub fn new(weight: Tensor, bias: Option<Tensor>) -> Self {
        Self {
            weight,
            bias,
            packed: Default::default(),
        }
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
        let out = self.weight.dim(0)?;
        let mut shape = lead.to_vec();
        shape.push(out);
        let x2 = x.contiguous()?.reshape((n, k))?;
        if n <= rows_gemm::MAX_ROWS && !tracks_grad(&[&x2, &self.weight]) {
            if let Some(y) = self.forward_rows(&x2, n, k, out, None)? {
                return y.reshape(shape);
            }
        }
        let mut y = if self.weight.track_op() && fused::applies(&[&x2, &self.weight]) {
            fused::matmul_weight_t(&x2, &self.weight)?
        } else {
            x2.matmul(&self.weight.t()?)?
        };
        if let Some(b) = &self.bias {
            y = if tracks_grad(&[&y, b]) {
                if fused::applies(&[&y, b]) {
                    fused::add_bias(&y, b)?
                } else {
                    (y + repeat_rows(b, n)?)?
                }
            } else {
                y.broadcast_add(b)?
            };
        }
        y.reshape(shape)
    }
}

impl Linear {
    /// `gelu(forward(x))`, tanh approximation (candle's `gelu`); at inference on the
    /// few-rows path the activation runs vectorised on the output ([`gelu`]).
    pub fn forward_gelu(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_then(x, Activation::GeluTanh)
    }

    /// `gelu_erf(forward(x))`, the exact GELU (BERT's), inference only: vectorised on the
    /// output ([`gelu::gelu_erf_in_place`]); with a gradient graph, candle's `gelu_erf`.
    pub fn forward_gelu_erf(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_then(x, Activation::GeluErf)
    }

    fn forward_then(&self, x: &Tensor, act: Activation) -> Result<Tensor> {
        // Few rows at inference: the activation on the kernel's output buffer, before it
        // becomes a tensor (no second copy).
        let dims = x.dims();
        if let Some((&k, lead)) = dims.split_last() {
            let n: usize = lead.iter().product();
            if n <= rows_gemm::MAX_ROWS && !tracks_grad(&[x, &self.weight]) {
                let x2 = x.contiguous()?.reshape((n, k))?;
                if let Some(y) = self.forward_rows(&x2, n, k, self.weight.dim(0)?, Some(act))? {
                    let mut shape = lead.to_vec();
                    shape.push(self.weight.dim(0)?);
                    return y.reshape(shape);
                }
            }
        }
        let y = self.forward(x)?;
        if y.track_op() {
            return match act {
                Activation::GeluTanh if fused::applies(&[&y]) => fused::gelu(&y),
                Activation::GeluTanh => y.gelu(),
                Activation::GeluErf => y.gelu_erf(),
            };
        }
        let shape = y.shape().clone();
        let mut v = y.flatten_all()?.to_vec1::<f32>()?;
        act.in_place(&mut v);
        Tensor::from_vec(v, shape, y.device())
    }

    /// The inference path for few rows ([`rows_gemm`]), bias (and with `gelu` the activation)
    /// fused; `None` where it does not apply (not f32 on the CPU, a bias that tracks a
    /// gradient), and candle's matmul runs.
    fn forward_rows(
        &self,
        x: &Tensor,
        n: usize,
        k: usize,
        out: usize,
        act: Option<Activation>,
    ) -> Result<Option<Tensor>> {
        if self.bias.as_ref().is_some_and(|b| b.track_op()) {
            return Ok(None);
        }
        let mut y = vec![0f32; n * out];
        let done = match self.packed_weight(k, out) {
            Some(p) => with_cpu_f32(x, |xs| match &self.bias {
                Some(b) => with_cpu_f32(b, |bs| p.matmul_t(xs, n, Some(bs), &mut y)).is_some(),
                None => {
                    p.matmul_t(xs, n, None, &mut y);
                    true
                }
            })
            .map(Some),
            None => with_cpu_f32(x, |xs| {
                with_cpu_f32(&self.weight, |ws| match &self.bias {
                    Some(b) => with_cpu_f32(b, |bs| {
                        rows_gemm::rows_times_weight_t(xs, n, k, ws, out, Some(bs), &mut y)
                    })
                    .is_some(),
                    None => {
                        rows_gemm::rows_times_weight_t(xs, n, k, ws, out, None, &mut y);
                        true
                    }
                })
            }),
        };
        if done != Some(Some(true)) {
            return Ok(None);
        }
        if let Some(act) = act {
            act.in_place(&mut y);
        }
        Tensor::from_vec(y, (n, out), x.device()).map(Some)
    }
}

impl Linear {
    /// The packed panels of a `[out, k]` weight that is not a `Var` (see `packed`), made
    /// once; `None` for a `Var`, or a weight not in f32 on the CPU.
    fn packed_weight(&self, k: usize, out: usize) -> Option<&packed_gemm::PackedWeight> {
        if !packed_gemm::enabled() {
            return None;
        }
        self.packed
            .get_or_init(|| {
                if self.weight.is_variable() {
                    return None;
                }
                with_cpu_f32(&self.weight, |ws| {
                    packed_gemm::PackedWeight::new(ws, out, k)
                })
            })
            .as_ref()
            .filter(|p| p.n() == out && p.k() == k)
    }
}

/// The activation a [`Linear`] applies to its output.
#[derive(Debug, Clone, Copy)]
enum Activation {
    GeluTanh,
    GeluErf,
}

impl Activation {
    fn in_place(self, v: &mut [f32]) {
        match self {
            Self::GeluTanh => gelu::gelu_tanh_in_place(v),
            Self::GeluErf => gelu::gelu_erf_in_place(v),
        }
    }
}

/// `f` on the contiguous f32 values of a CPU tensor; `None` for any other tensor.
pub(crate) fn with_cpu_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> Option<R> {
    let (storage, layout) = t.storage_and_layout();
    let candle_core::Storage::Cpu(candle_core::CpuStorage::F32(v)) = &*storage else {
        return None;
    };
    let (start, end) = layout.contiguous_offsets()?;
    Some(f(v.get(start..end)?))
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
        if !tracks_grad(&[x, &self.weight, &self.bias]) {
            return candle_nn::ops::layer_norm(
                &x.contiguous()?,
                &self.weight,
                &self.bias,
                self.eps as f32,
            );
        }
        if fused::applies(&[x, &self.weight, &self.bias]) {
            return fused::layer_norm(x, &self.weight, &self.bias, self.eps);
        }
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

/// Softmax over the last dimension, differentiable (candle's fused kernel at inference).
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if !x.track_op() {
        return candle_nn::ops::softmax_last_dim(&x.contiguous()?);
    }
    if fused::applies(&[x]) {
        return fused::softmax_last_dim(x);
    }
    candle_nn::ops::softmax(x, D::Minus1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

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

    /// The fused inference path (plain tensors) gives the differentiable path's values.
    #[test]
    fn inference_path_matches_training_path() -> Result<()> {
        let dev = Device::Cpu;
        let x = Tensor::arange(0f32, 96.0, &dev)?
            .reshape((2, 3, 16))?
            .sin()?;
        let w = Tensor::arange(0f32, 16.0, &dev)?.cos()?;
        let b = Tensor::arange(0f32, 16.0, &dev)?.affine(0.1, -0.5)?;
        let wl = Tensor::arange(0f32, 16.0 * 8.0, &dev)?
            .reshape((8, 16))?
            .sin()?;
        let bl = Tensor::arange(0f32, 8.0, &dev)?.affine(0.2, -0.3)?;
        let (xv, wv, bv, wlv, blv) = (
            Var::from_tensor(&x)?,
            Var::from_tensor(&w)?,
            Var::from_tensor(&b)?,
            Var::from_tensor(&wl)?,
            Var::from_tensor(&bl)?,
        );
        assert!(!x.track_op() && xv.as_tensor().track_op());
        let max_diff = |a: &Tensor, c: &Tensor| -> Result<f32> {
            (a - c)?.abs()?.max_all()?.to_scalar::<f32>()
        };
        let fast = LayerNorm::new(w, b, 1e-12).forward(&x)?;
        let slow = LayerNorm::new(wv.as_tensor().clone(), bv.as_tensor().clone(), 1e-12)
            .forward(xv.as_tensor())?;
        assert!(max_diff(&fast, &slow)? < 1e-5);
        // A transposed (non-contiguous) input takes the fused kernel too.
        let xt = x.transpose(1, 2)?.transpose(1, 2)?.narrow(2, 0, 16)?;
        assert!(
            max_diff(
                &LayerNorm::new(
                    Tensor::ones(16, DType::F32, &dev)?,
                    Tensor::zeros(16, DType::F32, &dev)?,
                    1e-12
                )
                .forward(&xt)?,
                &candle_nn::ops::layer_norm_slow(
                    &xt,
                    &Tensor::ones(16, DType::F32, &dev)?,
                    &Tensor::zeros(16, DType::F32, &dev)?,
                    1e-12
                )?
            )? < 1e-5
        );
        let fast = Linear::new(wl, Some(bl)).forward(&x)?;
        let slow = Linear::new(wlv.as_tensor().clone(), Some(blv.as_tensor().clone()))
            .forward(xv.as_tensor())?;
        assert!(max_diff(&fast, &slow)? < 1e-5);
        let fast = softmax_last_dim(&x.transpose(1, 2)?)?;
        let slow = softmax_last_dim(&xv.as_tensor().transpose(1, 2)?)?;
        assert!(max_diff(&fast, &slow)? < 1e-6);
        Ok(())
    }

    /// The few-rows kernel (plain tensors, up to `MAX_ROWS` rows) and candle's matmul above
    /// it give the training path's values, fused GELU included, on either side of the limit.
    #[test]
    fn inference_linear_matches_the_training_path_at_every_row_count() -> Result<()> {
        let dev = Device::Cpu;
        let (k, out) = (40, 24);
        let w = Tensor::arange(0f32, (out * k) as f32, &dev)?
            .reshape((out, k))?
            .affine(0.37, 0.0)?
            .sin()?;
        let b = Tensor::arange(0f32, out as f32, &dev)?.affine(0.1, -1.0)?;
        let (wv, bv) = (Var::from_tensor(&w)?, Var::from_tensor(&b)?);
        let plain = Linear::new(w, Some(b));
        let tracked = Linear::new(wv.as_tensor().clone(), Some(bv.as_tensor().clone()));
        for rows in [1, 5, rows_gemm::MAX_ROWS, rows_gemm::MAX_ROWS + 1] {
            let x = Tensor::arange(0f32, (rows * k) as f32, &dev)?
                .reshape((1, rows, k))?
                .affine(0.11, 0.0)?
                .cos()?;
            let xv = Var::from_tensor(&x)?;
            for (fast, slow) in [
                (plain.forward(&x)?, tracked.forward(xv.as_tensor())?),
                (
                    plain.forward_gelu(&x)?,
                    tracked.forward_gelu(xv.as_tensor())?,
                ),
            ] {
                assert_eq!(fast.dims(), &[1, rows, out]);
                let d = (&fast - &slow)?.abs()?.max_all()?.to_scalar::<f32>()?;
                assert!(d < 1e-5, "{rows} rows: {d}");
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
