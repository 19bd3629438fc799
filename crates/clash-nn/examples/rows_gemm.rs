//! `x·Wᵀ` at a planner step's shapes: candle's matmul, `clash_nn::rows_gemm` and
//! `clash_nn::packed_gemm` (the weight packed once beforehand), same inputs, same thread
//! count. Medians of 200 calls, in µs; the three are interleaved call by call, so a busy host
//! slows them alike.
//!
//! `cargo run --release -p clash-nn --example rows_gemm`

use candle_core::{Device, Tensor};
use std::time::Instant;

/// Medians (µs) of `fs`, called in turn 200 times after one warm-up call each.
fn medians_us<const N: usize>(fs: &mut [&mut dyn FnMut(); N]) -> [f64; N] {
    for f in fs.iter_mut() {
        f();
    }
    let mut t = [(); N].map(|_| Vec::with_capacity(200));
    for _ in 0..200 {
        for (f, t) in fs.iter_mut().zip(t.iter_mut()) {
            let s = Instant::now();
            f();
            t.push(s.elapsed().as_secs_f64() * 1e6);
        }
    }
    t.map(|mut t| {
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    })
}

fn main() -> candle_core::Result<()> {
    let d = Device::Cpu;
    println!(
        "| rows × in × out | candle (µs) | rows_gemm (µs) | packed (µs) | packed ÷ rows_gemm |\n|---|---:|---:|---:|---:|"
    );
    for &(m, k, n) in &[
        (1usize, 768usize, 768usize),
        (12, 768, 768),
        (27, 768, 768),
        (27, 768, 3072),
        (27, 3072, 768),
        (60, 768, 768),
        (9, 128, 128),
        (34, 128, 128),
        (34, 128, 256),
        (60, 384, 128),
        (128, 128, 128),
        (128, 768, 768),
    ] {
        let x = Tensor::randn(0f32, 1., (m, k), &d)?;
        let w = Tensor::randn(0f32, 1., (n, k), &d)?;
        let (xv, wv) = (
            x.flatten_all()?.to_vec1::<f32>()?,
            w.flatten_all()?.to_vec1::<f32>()?,
        );
        let wt = w.t()?;
        let packed = clash_nn::packed_gemm::PackedWeight::new(&wv, n, k);
        let (mut o1, mut o2) = (vec![0f32; m * n], vec![0f32; m * n]);
        let [candle, rows, pack] = medians_us(&mut [
            &mut || {
                let _ = x.matmul(&wt);
            },
            &mut || clash_nn::rows_gemm::rows_times_weight_t(&xv, m, k, &wv, n, None, &mut o1),
            &mut || packed.matmul_t(&xv, m, None, &mut o2),
        ]);
        println!(
            "| {m} × {k} × {n} | {candle:.0} | {rows:.0} | {pack:.0} | {:.2} |",
            pack / rows
        );
    }
    Ok(())
}
