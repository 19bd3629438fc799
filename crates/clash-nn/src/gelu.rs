//! GELU, tanh approximation, vectorised, with its derivative; the exact (erf) GELU at
//! inference; and the exponential they use.
//!
//! candle 0.11 computes `0.5·x·(1 + tanh(√(2/π)·x·(1 + 0.044715·x²)))` one element at a
//! time through libm's `tanhf`: 8 % of a `base` planner step under `perf` once the linear
//! layers were fast. Here the same function is written as `x / (1 + e^(−2u))` (the identity
//! `½(1 + tanh u) = 1/(1 + e^(−2u))`), with `e^t` by Cephes' `expf` (range reduction by
//! ln 2 in two parts, a degree-5 polynomial, the exponent set from the bits) on SIMD
//! lanes chosen at run time. It agrees with candle's `gelu` to a few float roundings
//! (tested to 2e-6 relative over ±10).

/// A function of SIMD lanes, applied in place to a slice by [`map_in_place`]. A trait with a
/// generic method, not a closure: a closure inside `with_simd` is compiled without the
/// target's features and calls each intrinsic out of line (seen under perf).
trait Lanes {
    fn lanes<S: pulp::Simd>(simd: S, v: S::f32s) -> S::f32s;
}

/// Replaces each value `v` of `values` by `F::lanes(v)`, a vector at a time, the tail with a
/// partial load and store.
fn map_in_place<F: Lanes>(values: &mut [f32]) {
    struct Map<'a, F>(&'a mut [f32], std::marker::PhantomData<F>);
    impl<F: Lanes> pulp::WithSimd for Map<'_, F> {
        type Output = ();

        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, simd: S) {
            let (head, tail) = S::as_mut_simd_f32s(self.0);
            for v in head {
                *v = F::lanes(simd, *v);
            }
            if !tail.is_empty() {
                let v = F::lanes(simd, simd.partial_load_f32s(tail));
                simd.partial_store_f32s(tail, v);
            }
        }
    }
    pulp::Arch::new().dispatch(Map::<F>(values, std::marker::PhantomData));
}

/// Replaces each `v` by GELU(`v`), tanh approximation (as `candle_core::Tensor::gelu`).
pub fn gelu_tanh_in_place(values: &mut [f32]) {
    struct GeluTanh;
    impl Lanes for GeluTanh {
        #[inline(always)]
        fn lanes<S: pulp::Simd>(simd: S, v: S::f32s) -> S::f32s {
            gelu_lanes(simd, v)
        }
    }
    map_in_place::<GeluTanh>(values);
}

const SQRT_2_OVER_PI: f32 = 0.797_884_6;

/// Replaces each `v` by the exact GELU `½·v·(1 + erf(v/√2))` (BERT's `gelu`, candle's
/// `gelu_erf`), with erf as PyTorch's vectorised CPU kernel computes it (`Vectorized<float>
/// ::erf`, Abramowitz–Stegun 7.1.26: `1 − t·P(t)·e^(−z²)`, `t = 1/(1 + 0.3275911·|z|)`,
/// absolute error below 1.5e-7). candle's `gelu_erf` calls libm's `erff` one element at a
/// time: 10 % of encoding one instruction with MiniLM under `perf`.
pub fn gelu_erf_in_place(values: &mut [f32]) {
    struct GeluErf;
    impl Lanes for GeluErf {
        #[inline(always)]
        fn lanes<S: pulp::Simd>(simd: S, v: S::f32s) -> S::f32s {
            gelu_erf_lanes(simd, v)
        }
    }
    map_in_place::<GeluErf>(values);
}

#[inline(always)]
fn gelu_erf_lanes<S: pulp::Simd>(simd: S, x: S::f32s) -> S::f32s {
    const A: [f32; 5] = [
        0.254_829_6,
        -0.284_496_74,
        1.421_413_7,
        -1.453_152,
        1.061_405_4,
    ];
    let one = simd.splat_f32s(1.0);
    let z = simd.mul_f32s(x, simd.splat_f32s(std::f32::consts::FRAC_1_SQRT_2));
    let az = simd.abs_f32s(z);
    let t = simd.div_f32s(
        one,
        simd.mul_add_e_f32s(simd.splat_f32s(0.327_591_1), az, one),
    );
    let mut p = simd.splat_f32s(A[4]);
    for a in [A[3], A[2], A[1], A[0]] {
        p = simd.mul_add_e_f32s(p, t, simd.splat_f32s(a));
    }
    let e = exp_flushed_lanes(simd, simd.neg_f32s(simd.mul_f32s(az, az)));
    // erfc(|z|) = t·P(t)·e^(−z²), so 1 + erf(z) is erfc(|z|) for z < 0 (no cancellation
    // in the negative tail) and 2 − erfc(|z|) otherwise.
    let erfc = simd.mul_f32s(simd.mul_f32s(t, p), e);
    let one_plus_erf = simd.select_f32s(
        simd.less_than_f32s(z, simd.splat_f32s(0.0)),
        erfc,
        simd.sub_f32s(simd.splat_f32s(2.0), erfc),
    );
    simd.mul_f32s(simd.mul_f32s(simd.splat_f32s(0.5), x), one_plus_erf)
}

/// The derivative of [`gelu_tanh_in_place`]'s function times `grad`, into `out` (the
/// backward pass of the training graph's GELU, [`crate::fused::gelu`]): with
/// `s = ½(1 + tanh u) = 1/(1 + e^(−2u))`, `d/dx [x·s] = s + 2x·s·(1 − s)·u′(x)`,
/// `u′ = √(2/π)·(1 + 3·0.044715·x²)`. All three slices have one length.
pub fn gelu_tanh_backward(x: &[f32], grad: &[f32], out: &mut [f32]) {
    assert!(
        x.len() == grad.len() && x.len() == out.len(),
        "gelu_tanh_backward: slices of {}, {} and {}",
        x.len(),
        grad.len(),
        out.len()
    );
    pulp::Arch::new().dispatch(GeluBackward { x, grad, out });
}

struct GeluBackward<'a> {
    x: &'a [f32],
    grad: &'a [f32],
    out: &'a mut [f32],
}

impl pulp::WithSimd for GeluBackward<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let (xh, xt) = S::as_simd_f32s(self.x);
        let (gh, gt) = S::as_simd_f32s(self.grad);
        let (oh, ot) = S::as_mut_simd_f32s(self.out);
        for ((x, g), o) in xh.iter().zip(gh).zip(oh.iter_mut()) {
            *o = simd.mul_f32s(gelu_derivative_lanes(simd, *x), *g);
        }
        if !xt.is_empty() {
            let x = simd.partial_load_f32s(xt);
            let g = simd.partial_load_f32s(gt);
            simd.partial_store_f32s(ot, simd.mul_f32s(gelu_derivative_lanes(simd, x), g));
        }
    }
}

#[inline(always)]
fn gelu_derivative_lanes<S: pulp::Simd>(simd: S, x: S::f32s) -> S::f32s {
    let one = simd.splat_f32s(1.0);
    let x2 = simd.mul_f32s(x, x);
    let inner = simd.mul_add_e_f32s(simd.splat_f32s(0.044715), x2, one);
    let u = simd.mul_f32s(simd.mul_f32s(simd.splat_f32s(SQRT_2_OVER_PI), x), inner);
    let du = simd.mul_f32s(
        simd.splat_f32s(SQRT_2_OVER_PI),
        simd.mul_add_e_f32s(simd.splat_f32s(3.0 * 0.044715), x2, one),
    );
    let t = simd.mul_f32s(simd.splat_f32s(-2.0), u);
    let s = simd.div_f32s(one, simd.add_f32s(one, exp_lanes(simd, t)));
    // s + 2x·s(1 − s)·u′
    let ds = simd.mul_f32s(
        simd.mul_f32s(simd.splat_f32s(2.0), x),
        simd.mul_f32s(simd.mul_f32s(s, simd.sub_f32s(one, s)), du),
    );
    let d = simd.add_f32s(s, ds);
    // Far in the negative tail (as in the forward) the derivative is below 1e-36: zero.
    simd.select_f32s(
        simd.less_than_f32s(t, simd.splat_f32s(88.0)),
        d,
        simd.splat_f32s(0.0),
    )
}

/// Replaces each `v` by `e^v` (Cephes `expf` on SIMD lanes); values below −87.3, where
/// `e^v` leaves the normal floats, become exactly 0 (the softmax of a masked key), values
/// above 88 are clamped there.
pub fn exp_in_place(values: &mut [f32]) {
    struct Exp;
    impl Lanes for Exp {
        #[inline(always)]
        fn lanes<S: pulp::Simd>(simd: S, v: S::f32s) -> S::f32s {
            exp_flushed_lanes(simd, v)
        }
    }
    map_in_place::<Exp>(values);
}

// A function, not a closure: a closure inside `with_simd` is compiled without the target's
// features and calls each intrinsic out of line (seen under perf).
#[inline(always)]
fn exp_flushed_lanes<S: pulp::Simd>(simd: S, v: S::f32s) -> S::f32s {
    simd.select_f32s(
        simd.less_than_f32s(v, simd.splat_f32s(-87.3)),
        simd.splat_f32s(0.0),
        exp_lanes(simd, v),
    )
}

#[inline(always)]
fn gelu_lanes<S: pulp::Simd>(simd: S, x: S::f32s) -> S::f32s {
    let x2 = simd.mul_f32s(x, x);
    let inner = simd.mul_add_e_f32s(simd.splat_f32s(0.044715), x2, simd.splat_f32s(1.0));
    let u = simd.mul_f32s(simd.mul_f32s(simd.splat_f32s(SQRT_2_OVER_PI), x), inner);
    let t = simd.mul_f32s(simd.splat_f32s(-2.0), u);
    let e = exp_lanes(simd, t);
    let y = simd.div_f32s(x, simd.add_f32s(simd.splat_f32s(1.0), e));
    // Past e^88 (x below about −9.4) the true value is below 1e-36 in magnitude, where the
    // clamped exponential would leave x·e^(−88): zero, as candle's formula gives there.
    simd.select_f32s(
        simd.less_than_f32s(t, simd.splat_f32s(88.0)),
        y,
        simd.splat_f32s(0.0),
    )
}

/// `e^t` (Cephes `expf`), `t` clamped to ±88 so that the result stays finite and positive.
#[inline(always)]
fn exp_lanes<S: pulp::Simd>(simd: S, t: S::f32s) -> S::f32s {
    let t = simd.min_f32s(
        simd.max_f32s(t, simd.splat_f32s(-88.0)),
        simd.splat_f32s(88.0),
    );
    // Round t·log2(e) to the nearest integer n by the 1.5·2²³ trick (|t·log2 e| < 128).
    const MAGIC: f32 = 12_582_912.0;
    let shifted = simd.mul_add_e_f32s(
        t,
        simd.splat_f32s(std::f32::consts::LOG2_E),
        simd.splat_f32s(MAGIC),
    );
    let n = simd.sub_f32s(shifted, simd.splat_f32s(MAGIC));
    let r = simd.negate_mul_add_e_f32s(n, simd.splat_f32s(0.693_359_4), t);
    let r = simd.negate_mul_add_e_f32s(n, simd.splat_f32s(-2.121_944_4e-4), r);
    let mut p = simd.splat_f32s(1.987_569_1e-4);
    for c in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        0.166_666_65,
        0.5,
    ] {
        p = simd.mul_add_e_f32s(p, r, simd.splat_f32s(c));
    }
    let r2 = simd.mul_f32s(r, r);
    let y = simd.add_f32s(simd.mul_add_e_f32s(p, r2, r), simd.splat_f32s(1.0));
    // 2ⁿ from the bits: the integer n sits in the low bits of `shifted`.
    let n_int = simd.sub_u32s(
        simd.transmute_u32s_f32s(shifted),
        simd.transmute_u32s_f32s(simd.splat_f32s(MAGIC)),
    );
    let bits = simd.wrapping_dyn_shl_u32s(
        simd.add_u32s(n_int, simd.splat_u32s(127)),
        simd.splat_u32s(23),
    );
    simd.mul_f32s(y, simd.transmute_f32s_u32s(bits))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `½·v·(1 + tanh u)` as `v / (1 + e^(−2u))` in f64, which keeps the far negative tail
    /// that f64's tanh rounds to −1.
    fn reference(v: f32) -> f64 {
        let v = v as f64;
        v / (1.0 + (-2.0 * reference_u(v as f32)).exp())
    }

    fn reference_u(v: f32) -> f64 {
        let v = v as f64;
        (2.0 / std::f64::consts::PI).sqrt() * v * (1.0 + 0.044715 * v * v)
    }

    #[test]
    fn matches_the_tanh_formula_in_double_precision() {
        // Every length up to two vectors and past (tails), values over ±10 and the extremes.
        let mut values: Vec<f32> = (0..4001).map(|i| (i as f32 - 2000.0) * 0.005).collect();
        values.extend([-1e30, -100.0, -30.0, 30.0, 100.0, 1e30, 0.0, -0.0, 1e-30]);
        for len in [1, 5, 16, 17, 33, values.len()] {
            let mut got = values[..len].to_vec();
            gelu_tanh_in_place(&mut got);
            for (v, g) in values.iter().zip(&got) {
                let want = reference(*v);
                assert!(g.is_finite(), "gelu({v}) = {g}");
                // In the negative tail the value is e^(−2u): an f32 rounding of u (relative
                // 6e-8, as in candle's formula) becomes a relative error of |2u|·6e-8.
                let t = (2.0 * reference_u(*v)).abs().min(200.0);
                assert!(
                    (*g as f64 - want).abs() <= (2e-6 + 1.2e-7 * t) * want.abs() + 1e-36,
                    "gelu({v}) = {g}, want {want}"
                );
            }
        }
    }

    #[test]
    fn the_erf_gelu_matches_the_formula_in_double_precision() {
        let mut values: Vec<f32> = (0..4001).map(|i| (i as f32 - 2000.0) * 0.005).collect();
        values.extend([-1e30, -100.0, -30.0, 30.0, 100.0, 1e30, 0.0, -0.0, 1e-30]);
        for len in [1, 5, 16, 17, 33, values.len()] {
            let mut got = values[..len].to_vec();
            gelu_erf_in_place(&mut got);
            for (v, g) in values.iter().zip(&got) {
                let x = *v as f64;
                let want = 0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2));
                assert!(g.is_finite(), "gelu_erf({v}) = {g}");
                // erf to 1.5e-7 absolute (Abramowitz–Stegun 7.1.26) and 2 − erfc rounded
                // to f32 (1.2e-7), both times ½|x|; then the products' rounding.
                let tol = 0.5 * x.abs() * 2.7e-7 + 4e-7 * want.abs() + 1e-30;
                assert!(
                    (*g as f64 - want).abs() <= tol,
                    "gelu_erf({v}) = {g}, want {want}"
                );
            }
        }
    }

    #[test]
    fn agrees_with_candle() -> candle_core::Result<()> {
        let values: Vec<f32> = (0..1000).map(|i| (i as f32 - 500.0) * 0.013).collect();
        let candle = candle_core::Tensor::new(values.as_slice(), &candle_core::Device::Cpu)?
            .gelu()?
            .to_vec1::<f32>()?;
        let mut ours = values.clone();
        gelu_tanh_in_place(&mut ours);
        for (a, b) in ours.iter().zip(&candle) {
            assert!((a - b).abs() <= 2e-6 * b.abs() + 1e-7, "{a} vs {b}");
        }
        Ok(())
    }
}
