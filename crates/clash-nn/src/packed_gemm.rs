//! `y = x·Wᵀ + b` for few rows with the weight repacked once into column panels (inference
//! only; the weight must not change after packing, so only weights that are not a training
//! `Var` are packed, see `Linear`).
//!
//! [`rows_gemm`](crate::rows_gemm) takes each output as a dot product of an input row with a
//! weight row; its tiles load 3 input and 4 weight vectors for 12 multiply-adds and end with
//! a horizontal sum per output, about half the FMA peak at the instruction memory's 60 × 768
//! × 768 (docs/rsmp.md). Here, as in BLIS and PyTorch's oneDNN, the weight is stored `k`-major
//! in panels of two vectors' width of output columns: per `k` a tile of 6 rows loads those two
//! vectors and broadcasts six input scalars for 12 multiply-adds into 12 accumulators that
//! are the outputs themselves (no horizontal sums). A panel (`k` × 16 floats, 48 KB at k = 768)
//! stays in L2 while every tile of input rows passes it.
//!
//! Each output is summed in `k` order, one fused multiply-add after another, so results
//! agree with `rows_gemm` and candle's matmul to float rounding, not bit for bit.

use std::ops::Range;
use std::sync::atomic::{AtomicBool, Ordering};

static ENABLED: AtomicBool = AtomicBool::new(true);

/// Turns the packed path of `Linear` on or off for the whole process (`clash bench rsmp`
/// times the previous kernel, `rows_gemm`, beside it); on by default.
pub fn set_enabled(on: bool) {
    ENABLED.store(on, Ordering::Relaxed);
}

/// Whether [`set_enabled`] left the packed path on.
pub fn enabled() -> bool {
    ENABLED.load(Ordering::Relaxed)
}

/// Rows per tile: 6 rows × 2 vectors = 12 accumulators, plus 2 weight vectors and one
/// broadcast, in 16 vector registers (AVX2, NEON).
const MR: usize = 6;

/// A `[n, k]` row-major weight as column panels: panel `p` holds columns `p·w..(p+1)·w`
/// (`w` = two SIMD vectors of f32, chosen when packing), `k`-major, the columns past `n`
/// zero.
#[derive(Debug, Clone)]
pub struct PackedWeight {
    n: usize,
    k: usize,
    width: usize,
    data: Vec<f32>,
}

impl PackedWeight {
    /// Packs `w` (`n × k`, row-major). Panics if `w` is shorter (a caller bug).
    pub fn new(w: &[f32], n: usize, k: usize) -> Self {
        assert!(w.len() >= n * k);
        let width = 2 * pulp::Arch::new().dispatch(Lanes);
        let panels = n.div_ceil(width);
        let mut data = vec![0f32; panels * width * k];
        for (p, panel) in data.chunks_exact_mut(width * k).enumerate() {
            for c in 0..width.min(n - p * width) {
                let row = &w[(p * width + c) * k..(p * width + c + 1) * k];
                for (kk, &v) in row.iter().enumerate() {
                    panel[kk * width + c] = v;
                }
            }
        }
        Self { n, k, width, data }
    }

    /// Output columns.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Input columns.
    pub fn k(&self) -> usize {
        self.k
    }

    /// `out = x·Wᵀ + bias` for `x` of `m × k` (row-major), `out` `m × n`. The panels are split
    /// between candle's pool threads as [`rows_gemm`](crate::rows_gemm) splits its columns.
    /// Panics if the slices are shorter than the shapes say.
    pub fn matmul_t(&self, x: &[f32], m: usize, bias: Option<&[f32]>, out: &mut [f32]) {
        let (n, k) = (self.n, self.k);
        assert!(x.len() >= m * k && out.len() >= m * n);
        if let Some(b) = bias {
            assert!(b.len() >= n);
        }
        crate::rows_gemm::split_columns(m, k, n, self.width, out, |cols, part| {
            pulp::Arch::new().dispatch(Panels {
                w: self,
                x,
                m,
                cols,
                bias,
                out: part,
            })
        });
    }
}

struct Lanes;

impl pulp::WithSimd for Lanes {
    type Output = usize;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> usize {
        std::mem::size_of::<S::f32s>() / std::mem::size_of::<f32>()
    }
}

/// The columns `cols` (whole panels but for the last) written to `out` (`m × cols.len()`).
struct Panels<'a> {
    w: &'a PackedWeight,
    x: &'a [f32],
    m: usize,
    cols: Range<usize>,
    bias: Option<&'a [f32]>,
    out: &'a mut [f32],
}

impl pulp::WithSimd for Panels<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        let lanes = std::mem::size_of::<S::f32s>() / std::mem::size_of::<f32>();
        // Packed under another dispatch than this one (cannot happen on one machine): the
        // panels would not be two of these vectors wide.
        assert_eq!(self.w.width, 2 * lanes, "panel width");
        let (k, width, m) = (self.w.k, self.w.width, self.m);
        let mut j = self.cols.start;
        while j < self.cols.end {
            let p = j / width;
            let t = Tile {
                x: self.x,
                k,
                panel: &self.w.data[p * width * k..(p + 1) * width * k],
                out: Out {
                    col: j - self.cols.start,
                    ncols: self.cols.len(),
                    c: (self.cols.end - j).min(width),
                    bias: self.bias.map(|b| &b[j..]),
                },
            };
            let mut i = 0;
            while i < m {
                // The tile's height as a constant: a short last tile does no wasted work.
                let r = (m - i).min(MR);
                match r {
                    6 => t.run::<S, 6>(simd, i, self.out),
                    5 => t.run::<S, 5>(simd, i, self.out),
                    4 => t.run::<S, 4>(simd, i, self.out),
                    3 => t.run::<S, 3>(simd, i, self.out),
                    2 => t.run::<S, 2>(simd, i, self.out),
                    _ => t.run::<S, 1>(simd, i, self.out),
                }
                i += r;
            }
            j += width;
        }
    }
}

/// One panel against tiles of rows of `x`.
struct Tile<'a> {
    x: &'a [f32],
    k: usize,
    panel: &'a [f32],
    out: Out<'a>,
}

/// Where a panel's sums go: columns `col..col + c` of an output `ncols` wide.
struct Out<'a> {
    col: usize,
    ncols: usize,
    c: usize,
    bias: Option<&'a [f32]>,
}

impl Tile<'_> {
    /// Rows `i..i + R`: their two accumulators each, summed over all of `k`, then written
    /// with the bias.
    #[inline(always)]
    fn run<S: pulp::Simd, const R: usize>(&self, simd: S, i: usize, out: &mut [f32]) {
        let k = self.k;
        let mut xs: [&[f32]; R] = [&[]; R];
        for (r, s) in xs.iter_mut().enumerate() {
            *s = &self.x[(i + r) * k..(i + r + 1) * k];
        }
        let (wv, _) = S::as_simd_f32s(self.panel);
        let mut acc = [[simd.splat_f32s(0.0); 2]; R];
        // Plain loops, as in rows_gemm: closures lose the SIMD target features.
        for (kk, w) in wv.chunks_exact(2).take(k).enumerate() {
            let (w0, w1) = (w[0], w[1]);
            for r in 0..R {
                let a = simd.splat_f32s(xs[r][kk]);
                acc[r][0] = simd.mul_add_e_f32s(a, w0, acc[r][0]);
                acc[r][1] = simd.mul_add_e_f32s(a, w1, acc[r][1]);
            }
        }
        let o = &self.out;
        let lanes = std::mem::size_of::<S::f32s>() / std::mem::size_of::<f32>();
        let mut row = [0f32; 64];
        for (r, a) in acc.iter().enumerate() {
            let (v, _) = S::as_mut_simd_f32s(&mut row[..2 * lanes]);
            v[0] = a[0];
            v[1] = a[1];
            let at = (i + r) * o.ncols + o.col;
            let dst = &mut out[at..at + o.c];
            dst.copy_from_slice(&row[..o.c]);
            if let Some(b) = o.bias {
                for (d, bv) in dst.iter_mut().zip(b) {
                    *d += bv;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows not a multiple of the tile (every short tile height), columns not a multiple of
    /// the panel, the threaded split, against an f64 reference.
    #[test]
    fn matches_a_double_precision_reference_on_every_edge_shape() {
        crate::rows_gemm::reference::check_shapes(
            &[
                (1, 1, 1),
                (1, 7, 3),
                (2, 16, 17),
                (3, 16, 5),
                (4, 17, 33),
                (5, 33, 9),
                (7, 64, 16),
                (12, 128, 256),
                (27, 768, 768),
                (60, 384, 130),
                (128, 128, 200),
            ],
            &|x, m, k, w, n, bias, out| PackedWeight::new(w, n, k).matmul_t(x, m, bias, out),
        );
    }
}
