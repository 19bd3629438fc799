//! One training linear layer, forward + backward, with `fused::matmul_weight_t` against
//! candle's `x.matmul(&w.t())`, interleaved call by call; medians in ms.
use candle_core::{Device, Tensor, Var};
use std::time::Instant;
fn main() -> candle_core::Result<()> {
    let d = Device::Cpu;
    for &(m, k, n) in &[
        (300usize, 768usize, 768usize),
        (300, 768, 3072),
        (300, 3072, 768),
    ] {
        let x = Var::from_tensor(&Tensor::randn(0f32, 1., (m, k), &d)?)?;
        let w = Var::from_tensor(&Tensor::randn(0f32, 0.02, (n, k), &d)?)?;
        let mut t = [Vec::new(), Vec::new()];
        for it in 0..22 {
            for (i, fused) in [true, false].into_iter().enumerate() {
                let s = Instant::now();
                let y = if fused {
                    clash_nn::fused::matmul_weight_t(x.as_tensor(), w.as_tensor())?
                } else {
                    x.as_tensor().matmul(&w.as_tensor().t()?)?
                };
                let g = y.sum_all()?.backward()?;
                let _ = g.get(w.as_tensor()).map(|t| t.dims().to_vec());
                if it >= 2 {
                    t[i].push(s.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (a, b) = (med(&mut t[0].clone()), med(&mut t[1].clone()));
        println!(
            "{m}x{k}x{n}: custom op {a:.2} ms, candle {b:.2} ms, ratio {:.2}",
            a / b
        );
    }
    Ok(())
}
