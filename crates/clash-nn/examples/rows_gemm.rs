//! `x·Wᵀ` at a planner step's shapes: candle's matmul against `clash_nn::rows_gemm`, same
//! inputs, same thread count (`RAYON_NUM_THREADS`). Medians of 200 calls, in µs.
//!
//! `cargo run --release -p clash-nn --example rows_gemm`

use candle_core::{Device, Tensor};
use std::time::Instant;

fn median_us(mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..200)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn main() -> candle_core::Result<()> {
    let d = Device::Cpu;
    println!("| rows × in × out | candle (µs) | rows_gemm (µs) | speed-up |\n|---|---:|---:|---:|");
    for &(m, k, n) in &[
        (12usize, 768usize, 768usize),
        (27, 768, 768),
        (27, 768, 3072),
        (27, 3072, 768),
        (60, 768, 768),
        (9, 128, 128),
        (34, 128, 128),
        (34, 128, 256),
        (60, 384, 128),
        (128, 128, 128),
        (256, 128, 128),
    ] {
        let x = Tensor::randn(0f32, 1., (m, k), &d)?;
        let w = Tensor::randn(0f32, 1., (n, k), &d)?;
        let (xv, wv) = (
            x.flatten_all()?.to_vec1::<f32>()?,
            w.flatten_all()?.to_vec1::<f32>()?,
        );
        let wt = w.t()?;
        let candle = median_us(|| {
            let _ = x.matmul(&wt);
        });
        let mut out = vec![0f32; m * n];
        let ours = median_us(|| {
            clash_nn::rows_gemm::rows_times_weight_t(&xv, m, k, &wv, n, None, &mut out)
        });
        println!(
            "| {m} × {k} × {n} | {candle:.0} | {ours:.0} | {:.2}× |",
            candle / ours
        );
    }
    Ok(())
}
