use candle_core::{Device, Tensor};
use std::time::Instant;
fn med(mut f: impl FnMut()) -> f64 {
    f();
    let mut t = vec![];
    for _ in 0..200 {
        let s = Instant::now();
        f();
        t.push(s.elapsed().as_secs_f64() * 1e6);
    }
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}
fn main() -> candle_core::Result<()> {
    let d = Device::Cpu;
    for &(m, k, n) in &[
        (12usize, 768usize, 768usize),
        (27, 768, 768),
        (27, 768, 3072),
        (27, 3072, 768),
        (60, 768, 768),
        (34, 128, 128),
        (34, 128, 256),
        (9, 128, 128),
        (256, 128, 128),
        (768, 48, 32),
        (60, 384, 128),
    ] {
        let x = Tensor::randn(0f32, 1., (m, k), &d)?;
        let w = Tensor::randn(0f32, 1., (n, k), &d)?;
        let xv = x.flatten_all()?.to_vec1::<f32>()?;
        let wv = w.flatten_all()?.to_vec1::<f32>()?;
        let a = med(|| {
            let _ = x.matmul(&w.t().unwrap()).unwrap();
        });
        let mut out = vec![0f32; m * n];
        let b = med(|| {
            clash_nn::rows_gemm::rows_times_weight_t(&xv, m, k, &wv, n, None, &mut out);
        });
        println!(
            "m{m} k{k} n{n}: candle {a:.0} µs | rows {b:.0} µs  ({:.2}x)",
            a / b
        );
    }
    Ok(())
}
