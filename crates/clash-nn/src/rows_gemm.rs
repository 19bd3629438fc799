//! `y = x·Wᵀ + b` for the few rows a planner step has (inference only).
//!
//! A decision step pushes 8–60 tokens through linear layers whose weights are
//! `[out, in]` row-major, as PyTorch and candle store them. candle 0.11's CPU matmul (the
//! `gemm` crate) packs the activations into column panels and runs an outer-product kernel
//! whose other operand is the weight read across its rows; at so few rows the packing and
//! the strided weight reads took as long as the multiply-adds (`perf`: 31 % of a `base`
//! step in `gemm`'s scalar packing loop, 33 % in its micro-kernel), and the result was
//! 2–5× slower than PyTorch on the same shapes.
//!
//! Here each output is a dot product of an input row with a weight row, both contiguous:
//! a tile of 3 input rows × 8 weight rows (AVX-512; 3 × 4 with 16 registers) keeps one
//! vector accumulator per pair, streams the rows once with unit stride, and reduces each
//! accumulator at the end, the bias added there. Nothing is packed and nothing is copied;
//! the weight stays where the checkpoint put it. The SIMD width is chosen at run time
//! through `pulp` (AVX-512 or AVX2+FMA on x86-64, NEON on aarch64, scalar otherwise). The columns are split between the
//! threads of candle's barrier pool when there is enough work for two and the caller is not
//! itself one of several parallel workers.
//!
//! The sums run in another order than `gemm`'s, so results agree with candle's matmul to
//! float rounding (tested to 1e-5 relative), not bit for bit.

/// Up to this many rows the layers take this path; above it candle's packed GEMM is faster
/// (`cargo run --release -p clash-nn --example rows_gemm` prints both).
pub const MAX_ROWS: usize = 128;
/// The columns a thread takes come in multiples of this (the widest tile).
const COLS: usize = 8;
/// Below this many multiply-adds one thread does the whole product: waking a second one
/// costs more than it saves.
const PARALLEL_MACS: usize = 1 << 18;

/// `out[i·n + j] = Σ_k x[i·k_dim + k] · w[j·k_dim + k] + bias[j]` for `i < m`, `j < n`.
///
/// `x` is `m × k_dim`, `w` is `n × k_dim` (both row-major), `out` is `m × n`. Panics if the
/// slices are shorter than the shapes say (a caller bug, never outside data).
pub fn rows_times_weight_t(
    x: &[f32],
    m: usize,
    k_dim: usize,
    w: &[f32],
    n: usize,
    bias: Option<&[f32]>,
    out: &mut [f32],
) {
    assert!(x.len() >= m * k_dim && w.len() >= n * k_dim && out.len() >= m * n);
    if let Some(b) = bias {
        assert!(b.len() >= n);
    }
    split_columns(m, k_dim, n, COLS, out, |cols, part| {
        let width = cols.len();
        pulp::Arch::new().dispatch(Tile {
            x,
            m,
            k_dim,
            w,
            cols,
            n: width,
            bias,
            out: part,
        })
    });
}

/// Runs `compute(cols, part)` over the `n` output columns of an `m`-row product with inner
/// size `k`, `part` being `m × cols.len()`: on this thread straight into `out` (`m × n`)
/// when the product is small or the caller is already one of several parallel workers,
/// else split into ranges of whole `unit`s of columns between candle's pool threads.
pub(crate) fn split_columns(
    m: usize,
    k: usize,
    n: usize,
    unit: usize,
    out: &mut [f32],
    compute: impl Fn(std::ops::Range<usize>, &mut [f32]) + Sync,
) {
    let threads = candle_core::utils::get_num_threads();
    // Inside a rayon worker the cores are already busy with parallel work (the eval's
    // episodes, the trainer's rollouts): a second level of threads only oversubscribes them
    // (the eval took 46 s instead of 31 s for 200 episodes when it did).
    let nested = rayon::current_thread_index().is_some();
    if nested || threads < 2 || m * n * k < PARALLEL_MACS || n < 2 * unit {
        compute(0..n, out);
        return;
    }
    // Whole units of columns per work item, taken by candle's barrier pool (its workers spin
    // between ops, where rayon's park and take a wake-up per layer: on this 2-vCPU VM the
    // wake-ups cost more than the second core saved). Each item writes its own buffer,
    // copied into place after: no shared writes.
    let units = n.div_ceil(unit);
    let parts = std::sync::Mutex::new(Vec::<(usize, Vec<f32>)>::new());
    candle_core::utils::barrier_pool().execute_chunked(units, |range| {
        let cols = range.start * unit..(range.end * unit).min(n);
        let mut part = vec![0f32; m * cols.len()];
        let start = cols.start;
        compute(cols, &mut part);
        // A poisoned lock means another item panicked, which the pool re-raises anyway.
        parts
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push((start, part));
    });
    for (start, part) in parts.into_inner().unwrap_or_else(|e| e.into_inner()) {
        let width = part.len() / m.max(1);
        for (i, row) in part.chunks_exact(width.max(1)).enumerate() {
            out[i * n + start..i * n + start + width].copy_from_slice(row);
        }
    }
}

/// The columns `cols` of the product, written to `out` (`m × n`, column `j` of `cols` at
/// `j - cols.start`).
struct Tile<'a> {
    x: &'a [f32],
    m: usize,
    k_dim: usize,
    w: &'a [f32],
    cols: std::ops::Range<usize>,
    n: usize,
    bias: Option<&'a [f32]>,
    out: &'a mut [f32],
}

impl pulp::WithSimd for Tile<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        // 32 vector registers with AVX-512 (16-lane vectors): 3 × 8 accumulators, each input
        // vector used 8 times per load; 16 with AVX2 or NEON: 3 × 4.
        if std::mem::size_of::<S::f32s>() >= 64 {
            tiles::<S, 3, 8>(simd, self)
        } else {
            tiles::<S, 3, 4>(simd, self)
        }
    }
}

#[inline(always)]
fn tiles<S: pulp::Simd, const R: usize, const C: usize>(simd: S, t: Tile<'_>) {
    let Tile {
        x,
        m,
        k_dim,
        w,
        cols,
        n,
        bias,
        out,
    } = t;
    let row = |i: usize| &x[i * k_dim..(i + 1) * k_dim];
    let wrow = |j: usize| &w[j * k_dim..(j + 1) * k_dim];
    // Weight tiles outside, input rows inside: each weight row is read from memory once and
    // stays in L1 while every input row (a few KB, in L2) passes it. The other order
    // streamed the whole weight once per tile of input rows.
    let mut j = cols.start;
    while j < cols.end {
        let c = (cols.end - j).min(C);
        let mut ws: [&[f32]; C] = [&[]; C];
        for (b, s) in ws.iter_mut().enumerate() {
            *s = wrow(j + b.min(c - 1));
        }
        let mut i = 0;
        while i < m {
            let r = (m - i).min(R);
            let mut xs: [&[f32]; R] = [&[]; R];
            for (a, s) in xs.iter_mut().enumerate() {
                *s = row(i + a.min(r - 1));
            }
            let sums = dot_tile(simd, xs, ws);
            for (a, sums) in sums.iter().enumerate().take(r) {
                for (b, s) in sums.iter().enumerate().take(c) {
                    let bias = bias.map_or(0.0, |v| v[j + b]);
                    out[(i + a) * n + (j - cols.start) + b] = s + bias;
                }
            }
            i += r;
        }
        j += c;
    }
}

/// The `R × C` dot products of `xs` with `ws` (all the same length). A short edge tile
/// repeats its last row or column (computed, not stored): one code path, and the repeated
/// rows are already in cache.
#[inline(always)]
fn dot_tile<S: pulp::Simd, const R: usize, const C: usize>(
    simd: S,
    xs: [&[f32]; R],
    ws: [&[f32]; C],
) -> [[f32; C]; R] {
    // Plain loops, no `map`/`from_fn`: their closures are not compiled with the SIMD target
    // features, and the intrinsics inside them became out-of-line calls (seen in `perf`).
    let lanes = S::as_simd_f32s(xs[0]).0.len();
    let mut xh: [&[S::f32s]; R] = [&[]; R];
    let mut xt: [&[f32]; R] = [&[]; R];
    for r in 0..R {
        let (h, t) = S::as_simd_f32s(xs[r]);
        // Every slice cut to the same length, so the indexing below needs no bounds checks.
        xh[r] = &h[..lanes];
        xt[r] = t;
    }
    let mut wh: [&[S::f32s]; C] = [&[]; C];
    let mut wt: [&[f32]; C] = [&[]; C];
    for c in 0..C {
        let (h, t) = S::as_simd_f32s(ws[c]);
        wh[c] = &h[..lanes];
        wt[c] = t;
    }
    let mut acc = [[simd.splat_f32s(0.0); C]; R];
    for t in 0..lanes {
        let mut a = [simd.splat_f32s(0.0); R];
        for r in 0..R {
            a[r] = xh[r][t];
        }
        for c in 0..C {
            let b = wh[c][t];
            for r in 0..R {
                acc[r][c] = simd.mul_add_e_f32s(a[r], b, acc[r][c]);
            }
        }
    }
    if !xt[0].is_empty() {
        let mut a = [simd.splat_f32s(0.0); R];
        for r in 0..R {
            a[r] = simd.partial_load_f32s(xt[r]);
        }
        for c in 0..C {
            let b = simd.partial_load_f32s(wt[c]);
            for r in 0..R {
                acc[r][c] = simd.mul_add_e_f32s(a[r], b, acc[r][c]);
            }
        }
    }
    let mut out = [[0f32; C]; R];
    for r in 0..R {
        for c in 0..C {
            out[r][c] = simd.reduce_sum_f32s(acc[r][c]);
        }
    }
    out
}

/// `x·Wᵀ + b` in f64, and the check both few-rows kernels' tests make against it.
#[cfg(test)]
pub(crate) mod reference {
    fn naive(x: &[f32], m: usize, k: usize, w: &[f32], n: usize, b: Option<&[f32]>) -> Vec<f64> {
        let mut out = vec![0f64; m * n];
        for i in 0..m {
            for j in 0..n {
                let s: f64 = (0..k)
                    .map(|t| x[i * k + t] as f64 * w[j * k + t] as f64)
                    .sum();
                out[i * n + j] = s + b.map_or(0.0, |b| b[j] as f64);
            }
        }
        out
    }

    /// The signature of [`super::rows_times_weight_t`]: `(x, m, k, w, n, bias, out)`.
    pub(crate) type Product<'a> =
        &'a dyn Fn(&[f32], usize, usize, &[f32], usize, Option<&[f32]>, &mut [f32]);

    /// `product` on each `(m, k, n)` of `shapes`, with and without a bias, agrees with the
    /// f64 reference to float rounding.
    pub(crate) fn check_shapes(shapes: &[(usize, usize, usize)], product: Product) {
        let val = |s: usize| ((s as f32) * 0.618).sin();
        for &(m, k, n) in shapes {
            let x: Vec<f32> = (0..m * k).map(val).collect();
            let w: Vec<f32> = (0..n * k).map(|s| val(s + 7)).collect();
            let b: Vec<f32> = (0..n).map(|s| val(s + 3)).collect();
            for bias in [None, Some(b.as_slice())] {
                let mut out = vec![f32::NAN; m * n];
                product(&x, m, k, &w, n, bias, &mut out);
                let want = naive(&x, m, k, &w, n, bias);
                for (o, r) in out.iter().zip(&want) {
                    let tol = 1e-5 * (1.0 + r.abs()) * (k as f64).sqrt();
                    assert!((*o as f64 - r).abs() <= tol, "m{m} k{k} n{n}: {o} vs {r}");
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every edge case of the tiling (rows and columns not multiples of the tile, inner
    /// sizes below, at and above a vector, the threaded split) against an f64 reference.
    #[test]
    fn matches_a_double_precision_reference_on_every_edge_shape() {
        reference::check_shapes(
            &[
                (1, 1, 1),
                (1, 7, 3),
                (3, 16, 5),
                (4, 17, 4),
                (5, 33, 9),
                (12, 128, 256),
                (27, 768, 768),
                (60, 384, 130),
            ],
            &rows_times_weight_t,
        );
    }
}
