//! One-pass CPU kernels, with their backward passes, for the training graph's layer norm,
//! softmax, GELU and bias add.
//!
//! Written with candle's differentiable tensor ops (the crate docs say why), a layer norm is
//! about twelve graph nodes forward and more backward, a softmax five, candle's GELU one
//! forward and a dozen backward (`powf`, `tanh` and their products, one element at a time),
//! and every node allocates its output and walks it. In a training step of the small planner
//! those nodes, not the matmuls, were most of the time. Here each is one candle custom op
//! whose forward and backward are single passes over the rows: the layer norm's backward is
//! the usual `dx = (ĝ − mean ĝ − x̂·mean(ĝ·x̂))/σ` with `ĝ = g·w`, `dw = Σ g·x̂`, `db = Σ g`;
//! the softmax's `dx = y·(g − Σ g·y)`; GELU's `d/dx [x·s] = s + 2x·s(1 − s)·u′` with
//! `s = ½(1 + tanh u)` (the form [`crate::gelu`] computes).
//!
//! The kernels run on one thread: the trainers already run one half-batch per core. They
//! apply to contiguous `f32` CPU tensors; anything else (another device or type) takes the
//! composed ops, as does every call while [`set_enabled`]`(false)` is in force — the
//! baseline of `clash bench train` and of the tests that compare the two.
//!
//! The results agree with the composed ops to float rounding (tested on values and on
//! every gradient), not bit for bit: sums run in another order.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};
use std::sync::atomic::{AtomicBool, Ordering};

static ENABLED: AtomicBool = AtomicBool::new(true);

/// Whether the training graph uses these kernels (default) or candle's composed ops, for the
/// whole process. The composed ops exist as the benchmark's baseline and the tests'
/// reference; nothing else turns the kernels off.
pub fn set_enabled(on: bool) {
    ENABLED.store(on, Ordering::Relaxed);
}

/// Whether [`set_enabled`] left the kernels on.
pub fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

/// Whether the kernels here can take `ts`: all on the CPU, all `f32`, and switched on.
pub(crate) fn applies(ts: &[&Tensor]) -> bool {
    enabled()
        && ts
            .iter()
            .all(|t| t.device().is_cpu() && t.dtype() == candle_core::DType::F32)
}

/// The contiguous `f32` values of a CPU storage under `layout`.
fn f32s<'a>(s: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{op}: expects f32 values");
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("{op}: expects a contiguous input");
    };
    v.get(start..end)
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: layout outside its storage")))
}

/// `f` on the values of a tensor made contiguous (a copy only when it is not).
fn with_values<R>(t: &Tensor, op: &str, f: impl FnOnce(&[f32]) -> Result<R>) -> Result<R> {
    crate::with_cpu_f32(&t.contiguous()?, f)
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: expects an f32 CPU tensor")))?
}

/// The gradient of an elementwise-shaped op: `f(a, grad, dx)` on the values of `a` (its
/// input or output) and of `grad`, into a tensor of `a`'s shape.
fn backward_from(
    a: &Tensor,
    grad: &Tensor,
    op: &str,
    f: impl FnOnce(&[f32], &[f32], &mut [f32]),
) -> Result<Option<Tensor>> {
    let dx = with_values(a, op, |xs| {
        with_values(grad, op, |gs| {
            let mut dx = vec![0f32; xs.len()];
            f(xs, gs, &mut dx);
            Ok(dx)
        })
    })?;
    Tensor::from_vec(dx, a.shape(), a.device()).map(Some)
}

fn last_dim(shape: &Shape, op: &str) -> Result<usize> {
    match shape.dims().last() {
        Some(&h) if h > 0 => Ok(h),
        _ => candle_core::bail!("{op}: needs a non-empty last dimension, got {shape:?}"),
    }
}

// ---------------------------------------------------------------------------------------
// Layer norm

struct LayerNormOp {
    eps: f32,
}

/// Per row: the mean and `1/σ` (`σ = √(var + eps)`, the biased variance, as the composed op).
fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let h = row.len() as f32;
    let mean = row.iter().sum::<f32>() / h;
    let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / h;
    (mean, 1.0 / (var + eps).sqrt())
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "clash-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (x, w, b) = (
            f32s(s1, l1, self.name())?,
            f32s(s2, l2, self.name())?,
            f32s(s3, l3, self.name())?,
        );
        let h = last_dim(l1.shape(), self.name())?;
        if w.len() != h || b.len() != h {
            candle_core::bail!("layer norm: weight/bias of {} for rows of {h}", w.len());
        }
        let mut y = vec![0f32; x.len()];
        for (xr, yr) in x.chunks_exact(h).zip(y.chunks_exact_mut(h)) {
            let (mean, inv) = row_stats(xr, self.eps);
            for i in 0..h {
                yr[i] = (xr[i] - mean) * inv * w[i] + b[i];
            }
        }
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let h = last_dim(x.shape(), self.name())?;
        let (dx, dw, db) = with_values(x, self.name(), |xs| {
            with_values(w, self.name(), |ws| {
                with_values(grad, self.name(), |gs| {
                    let mut dx = vec![0f32; xs.len()];
                    let (mut dw, mut db) = (vec![0f32; h], vec![0f32; h]);
                    let mut xhat = vec![0f32; h];
                    for ((xr, gr), dxr) in xs
                        .chunks_exact(h)
                        .zip(gs.chunks_exact(h))
                        .zip(dx.chunks_exact_mut(h))
                    {
                        let (mean, inv) = row_stats(xr, self.eps);
                        let (mut s_g, mut s_gx) = (0f32, 0f32);
                        for i in 0..h {
                            xhat[i] = (xr[i] - mean) * inv;
                            let gh = gr[i] * ws[i];
                            s_g += gh;
                            s_gx += gh * xhat[i];
                            dw[i] += gr[i] * xhat[i];
                            db[i] += gr[i];
                        }
                        let (m_g, m_gx) = (s_g / h as f32, s_gx / h as f32);
                        for i in 0..h {
                            dxr[i] = (gr[i] * ws[i] - m_g - xhat[i] * m_gx) * inv;
                        }
                    }
                    Ok((dx, dw, db))
                })
            })
        })?;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, x.shape(), dev)?),
            Some(Tensor::from_vec(dw, h, dev)?),
            Some(Tensor::from_vec(db, h, dev)?),
        ))
    }
}

/// Layer normalisation of `x` over its last dimension with `weight` and `bias` (`[H]`), one
/// custom op with its backward pass.
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        LayerNormOp { eps: eps as f32 },
    )
}

// ---------------------------------------------------------------------------------------
// Softmax over the last dimension

struct SoftmaxOp;

impl CustomOp1 for SoftmaxOp {
    fn name(&self) -> &'static str {
        "clash-softmax-last-dim"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s, l, self.name())?;
        let h = last_dim(l.shape(), self.name())?;
        let mut y = x.to_vec();
        for row in y.chunks_exact_mut(h) {
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            for v in row.iter_mut() {
                *v -= max;
            }
            crate::gelu::exp_in_place(row);
            let inv = 1.0 / row.iter().sum::<f32>();
            for v in row.iter_mut() {
                *v *= inv;
            }
        }
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let h = last_dim(res.shape(), self.name())?;
        backward_from(res, grad, self.name(), |ys, gs, dx| {
            for ((yr, gr), dr) in ys
                .chunks_exact(h)
                .zip(gs.chunks_exact(h))
                .zip(dx.chunks_exact_mut(h))
            {
                let dot: f32 = yr.iter().zip(gr).map(|(y, g)| y * g).sum();
                for i in 0..h {
                    dr[i] = yr[i] * (gr[i] - dot);
                }
            }
        })
    }
}

/// Softmax over the last dimension, one custom op with its backward pass. A value more than
/// 87 below its row's maximum (a masked key's −1e9 bias) gets exactly 0.
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(SoftmaxOp)
}

// ---------------------------------------------------------------------------------------
// GELU (tanh approximation)

struct GeluOp;

impl CustomOp1 for GeluOp {
    fn name(&self) -> &'static str {
        "clash-gelu-tanh"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let mut y = f32s(s, l, self.name())?.to_vec();
        crate::gelu::gelu_tanh_in_place(&mut y);
        Ok((CpuStorage::F32(y), l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        backward_from(arg, grad, self.name(), crate::gelu::gelu_tanh_backward)
    }
}

/// GELU, tanh approximation (candle's `gelu`), one custom op with its backward pass.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op1(GeluOp)
}

// ---------------------------------------------------------------------------------------
// Bias add

struct AddBiasOp;

impl CustomOp2 for AddBiasOp {
    fn name(&self) -> &'static str {
        "clash-add-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (y, b) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        let h = last_dim(l1.shape(), self.name())?;
        if b.len() != h {
            candle_core::bail!("bias add: a bias of {} for rows of {h}", b.len());
        }
        let mut out = y.to_vec();
        for row in out.chunks_exact_mut(h) {
            for (v, bi) in row.iter_mut().zip(b) {
                *v += bi;
            }
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _y: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let h = b.elem_count();
        let db = with_values(grad, self.name(), |gs| {
            let mut db = vec![0f32; h];
            for row in gs.chunks_exact(h) {
                for (d, g) in db.iter_mut().zip(row) {
                    *d += g;
                }
            }
            Ok(db)
        })?;
        Ok((
            Some(grad.clone()),
            Some(Tensor::from_vec(db, b.shape(), b.device())?),
        ))
    }
}

/// `y + bias` with `bias` (`[H]`) added to every row of `y` (`[…, H]`), one custom op whose
/// backward sums the rows for the bias.
pub fn add_bias(y: &Tensor, bias: &Tensor) -> Result<Tensor> {
    y.contiguous()?.apply_op2(&bias.contiguous()?, AddBiasOp)
}

// ---------------------------------------------------------------------------------------
// x·Wᵀ

struct MatmulWeightTOp;

impl CustomOp2 for MatmulWeightTOp {
    fn name(&self) -> &'static str {
        "clash-matmul-weight-t"
    }

    /// candle's own CPU matmul on `x` and the transposed layout of `W`: the same call, so the
    /// same values, as `x.matmul(&w.t())`.
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        use candle_core::backend::BackendStorage;
        let (n, k) = l1.shape().dims2()?;
        let (out, k2) = l2.shape().dims2()?;
        if k != k2 {
            candle_core::bail!("x·Wᵀ: rows of {k} against a weight [{out}, {k2}]");
        }
        let y = s1.matmul(s2, (1, n, out, k), l1, &l2.transpose(0, 1)?)?;
        Ok((y, Shape::from((n, out))))
    }

    /// `dx = g·W`, `dW = gᵀ·x`, each only for an input that tracks a gradient: `dW` comes out
    /// `[out, in]` and contiguous, where `x.matmul(&w.t())` differentiates into `[in, out]`
    /// and then a strided add through the transpose node (two zeroed weight-sized buffers
    /// and a strided pass, per weight and step).
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let dx = x.track_op().then(|| grad.matmul(w)).transpose()?;
        let dw = w.track_op().then(|| grad.t()?.matmul(x)).transpose()?;
        Ok((dx, dw))
    }
}

/// `x·Wᵀ` for `x` `[n, in]` and a weight `[out, in]`, one custom op whose backward gives the
/// weight's gradient in the weight's own layout.
pub fn matmul_weight_t(x: &Tensor, w: &Tensor) -> Result<Tensor> {
    x.apply_op2(w, MatmulWeightTOp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var, D};

    fn close(a: &Tensor, b: &Tensor, tol: f32, what: &str) -> Result<()> {
        assert_eq!(a.dims(), b.dims(), "{what}: shapes");
        let scale = b.abs()?.max_all()?.to_scalar::<f32>()?.max(1.0);
        let d = (a - b)?.abs()?.max_all()?.to_scalar::<f32>()?;
        assert!(d <= tol * scale, "{what}: differs by {d} (scale {scale})");
        Ok(())
    }

    /// Values spread over about ±3, no two alike, of the given shape.
    fn input(shape: &[usize], phase: f32) -> Result<Var> {
        let n: usize = shape.iter().product();
        let t = (Tensor::arange(0f32, n as f32, &Device::Cpu)? * 0.37)?;
        let t = ((t + phase as f64)?.sin()? * 3.0)?;
        Var::from_tensor(&t.reshape(shape)?)
    }

    /// `Σ out·c` with fixed, uneven weights `c`: its gradient is `c` through the op.
    fn weighted_sum(out: &Tensor) -> Result<Tensor> {
        let c = (Tensor::arange(0f32, out.elem_count() as f32, out.device())? * 0.11)?
            .cos()?
            .reshape(out.dims())?;
        (out * c)?.sum_all()
    }

    #[test]
    fn layer_norm_matches_the_composed_ops_in_values_and_gradients() -> Result<()> {
        let x = input(&[3, 4, 9], 0.3)?;
        let w = input(&[9], 1.1)?;
        let b = input(&[9], 2.0)?;
        // A transposed (non-contiguous) input too.
        for xin in [x.as_tensor().clone(), x.as_tensor().transpose(0, 1)?] {
            let ours = layer_norm(&xin, &w, &b, 1e-5)?;
            let mean = xin.mean_keepdim(D::Minus1)?;
            let xc = xin.broadcast_sub(&mean)?;
            let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
            let theirs = xc
                .broadcast_div(&(var + 1e-5)?.sqrt()?)?
                .broadcast_mul(&w)?
                .broadcast_add(&b)?;
            close(&ours, &theirs, 1e-5, "layer norm")?;
            let (go, gt) = (
                weighted_sum(&ours)?.backward()?,
                weighted_sum(&theirs)?.backward()?,
            );
            for (v, name) in [(&x, "dx"), (&w, "dw"), (&b, "db")] {
                let (a, c) = (go.get(v).expect("grad"), gt.get(v).expect("grad"));
                close(a, c, 1e-4, name)?;
            }
        }
        Ok(())
    }

    #[test]
    fn softmax_matches_the_composed_ops_and_gives_masked_keys_zero() -> Result<()> {
        let x = input(&[2, 3, 11], 0.7)?;
        // A −1e9 bias on the last three keys, as the planner masks padding.
        let mask = Tensor::from_vec(
            (0..11)
                .map(|i| if i >= 8 { -1e9f32 } else { 0.0 })
                .collect(),
            11,
            &Device::Cpu,
        )?;
        let biased = x.as_tensor().broadcast_add(&mask)?;
        for xin in [biased.clone(), biased.transpose(0, 1)?] {
            let ours = softmax_last_dim(&xin)?;
            let theirs = candle_nn::ops::softmax(&xin, D::Minus1)?;
            close(&ours, &theirs, 2e-6, "softmax")?;
            let masked = ours.narrow(2, 8, 3)?.abs()?.max_all()?.to_scalar::<f32>()?;
            assert_eq!(masked, 0.0, "a masked key keeps weight");
            let sums = ours.sum(D::Minus1)?.flatten_all()?.to_vec1::<f32>()?;
            assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-6), "{sums:?}");
            let (go, gt) = (
                weighted_sum(&ours)?.backward()?,
                weighted_sum(&theirs)?.backward()?,
            );
            close(
                go.get(&x).expect("grad"),
                gt.get(&x).expect("grad"),
                1e-5,
                "dx",
            )?;
        }
        Ok(())
    }

    #[test]
    fn gelu_gradient_matches_candles_and_finite_differences() -> Result<()> {
        // Every length up to two vectors and beyond, values over ±12.
        for n in [1usize, 7, 16, 17, 40, 301] {
            let xs: Vec<f32> = (0..n)
                .map(|i| -12.0 + 24.0 * i as f32 / (n.max(2) - 1) as f32)
                .collect();
            let x = Var::from_tensor(&Tensor::new(xs.as_slice(), &Device::Cpu)?)?;
            let ours = gelu(&x)?;
            let theirs = x.as_tensor().gelu()?;
            close(&ours, &theirs, 2e-6, "gelu")?;
            let (go, gt) = (
                weighted_sum(&ours)?.backward()?,
                weighted_sum(&theirs)?.backward()?,
            );
            close(
                go.get(&x).expect("grad"),
                gt.get(&x).expect("grad"),
                1e-5,
                "dgelu",
            )?;
        }
        // Against a central difference of the f64 formula, independent of both.
        let f = |v: f64| {
            let u = (2.0 / std::f64::consts::PI).sqrt() * v * (1.0 + 0.044715 * v * v);
            0.5 * v * (1.0 + u.tanh())
        };
        let xs: Vec<f32> = (0..200).map(|i| -6.0 + 0.061 * i as f32).collect();
        let mut d = vec![0f32; xs.len()];
        crate::gelu::gelu_tanh_backward(&xs, &vec![1.0; xs.len()], &mut d);
        for (x, d) in xs.iter().zip(&d) {
            let h = 1e-4;
            let want = (f(*x as f64 + h) - f(*x as f64 - h)) / (2.0 * h);
            assert!(
                (*d as f64 - want).abs() < 2e-6,
                "gelu'({x}) = {d}, want {want}"
            );
        }
        Ok(())
    }

    #[test]
    fn bias_add_matches_the_broadcast_in_values_and_gradients() -> Result<()> {
        let y = input(&[5, 6], 0.1)?;
        let b = input(&[6], 0.9)?;
        let ours = add_bias(&y, &b)?;
        let theirs = y.as_tensor().broadcast_add(&b)?;
        close(&ours, &theirs, 0.0, "bias add")?;
        let (go, gt) = (
            weighted_sum(&ours)?.backward()?,
            weighted_sum(&theirs)?.backward()?,
        );
        close(
            go.get(&y).expect("grad"),
            gt.get(&y).expect("grad"),
            0.0,
            "dy",
        )?;
        close(
            go.get(&b).expect("grad"),
            gt.get(&b).expect("grad"),
            1e-6,
            "db",
        )?;
        Ok(())
    }
}
