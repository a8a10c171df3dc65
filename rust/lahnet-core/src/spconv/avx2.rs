//! The f32 kernels of [`super`] in AVX2 registers: the convolution's direct loop and the
//! weight gradient of layers up to 64 output columns.
//!
//! Both run as the AVX-512 tiles do, with 8-lane vectors: the convolution `P = 6` pairs of
//! one offset by `V = 2` vectors of output columns, the weight gradient `R = 6` input
//! channels by `V = 2` vectors (12 input channels by one vector for widths that are not a
//! multiple of 16). That is 12 accumulators, `V` loads and one broadcast: 15 of the 16
//! registers. Tiles of 3 x 4 vectors spill the 17th and ran 1.5-2x slower than the
//! portable code. The convolution sums every output in the plain loop's order (bit for bit
//! the plain loop's result); it replaces the compiler-vectorised loop of the narrow layers
//! and the gathered GEMM of the wide ones. The weight gradient sums in its own fixed order
//! (chunks in pair order, pairs in order within a chunk), independent of the thread count;
//! wider layers keep `matrixmultiply`, which was as fast or faster there.

// Register tiles are indexed as arrays of vectors: the loops over them stay explicit.
#![allow(clippy::needless_range_loop)]

use super::Scratch;
use std::arch::x86_64::*;

/// 8-lane vectors per weight-gradient tile for `c_out` output columns, or `None` where
/// `matrixmultiply` stays (wider layers, widths not a multiple of 8).
pub(super) fn vectors(c_out: usize) -> Option<usize> {
    match c_out {
        c if c > 64 => None,
        c if c.is_multiple_of(16) => Some(2),
        c if c.is_multiple_of(8) => Some(1),
        _ => None,
    }
}

/// `out[rows[q] - r0] += x[cols[q]] · wk` for the pairs of one offset (rows sorted), `x`
/// (n_cols, c_in), `wk` (c_in, c_out), `out` the block's rows (.., c_out); c_out a
/// multiple of `8 V`.
///
/// # Safety
/// The CPU must have AVX2 and FMA; every row and column must lie inside `out` and `x`.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn offset<const V: usize, const P: usize>(
    x: &[f32],
    c_in: usize,
    wk: &[f32],
    c_out: usize,
    rows: &[u32],
    cols: &[u32],
    r0: usize,
    out: &mut [f32],
) {
    debug_assert!(wk.len() == c_in * c_out && c_out.is_multiple_of(8 * V));
    let (xp, op) = (x.as_ptr(), out.as_mut_ptr());
    for t in (0..c_out).step_by(8 * V) {
        let w = wk.as_ptr().add(t);
        let mut q = 0;
        while q + P <= rows.len() {
            let r: [usize; P] = std::array::from_fn(|i| rows[q + i] as usize - r0);
            // rows are sorted within an offset: a repeated row would be adjacent
            if (1..P).any(|i| r[i] == r[i - 1]) {
                let c = cols[q] as usize * c_in;
                tile::<V, 1>(xp, [c], c_in, w, c_out, [op.add(r[0] * c_out + t)]);
                q += 1;
                continue;
            }
            let c: [usize; P] = std::array::from_fn(|i| cols[q + i] as usize * c_in);
            let dst: [*mut f32; P] = std::array::from_fn(|i| op.add(r[i] * c_out + t));
            tile::<V, P>(xp, c, c_in, w, c_out, dst);
            q += P;
        }
        for q in q..rows.len() {
            let (r, c) = (rows[q] as usize - r0, cols[q] as usize * c_in);
            tile::<V, 1>(xp, [c], c_in, w, c_out, [op.add(r * c_out + t)]);
        }
    }
}

/// `P` output tiles of `8 V` columns (distinct rows `dst`) += their input rows (starting at
/// `xs`) times the weight columns at `w` (row stride `c_out`).
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile<const V: usize, const P: usize>(
    x: *const f32,
    xs: [usize; P],
    c_in: usize,
    w: *const f32,
    c_out: usize,
    dst: [*mut f32; P],
) {
    let mut acc: [[__m256; V]; P] =
        std::array::from_fn(|i| std::array::from_fn(|v| _mm256_loadu_ps(dst[i].add(8 * v))));
    for c in 0..c_in {
        let wr = w.add(c * c_out);
        let wv: [__m256; V] = std::array::from_fn(|v| _mm256_loadu_ps(wr.add(8 * v)));
        for i in 0..P {
            let a = _mm256_broadcast_ss(&*x.add(xs[i] + c));
            for v in 0..V {
                acc[i][v] = _mm256_fmadd_ps(wv[v], a, acc[i][v]);
            }
        }
    }
    for i in 0..P {
        for v in 0..V {
            _mm256_storeu_ps(dst[i].add(8 * v), acc[i][v]);
        }
    }
}

/// `gw += Σ_q x[cols[q]]ᵀ · g[rows[q]]` over one offset's pairs, `gw` (c_in, c_out).
///
/// # Safety
/// The CPU must have AVX2 and FMA; every row and column must lie inside `g` and `x`;
/// `c_out` a multiple of `8 V`.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn grad_offset<const V: usize, const R: usize>(
    x: &[f32],
    c_in: usize,
    g: &[f32],
    c_out: usize,
    cols: &[u32],
    rows: &[u32],
    gw: &mut [f32],
    scratch: &mut Scratch,
) {
    debug_assert!(gw.len() == c_in * c_out && c_out.is_multiple_of(8 * V));
    let out = gw.as_mut_ptr();
    for (cc, rc) in cols
        .chunks(super::TILE_CHUNK)
        .zip(rows.chunks(super::TILE_CHUNK))
    {
        let (xp, gp) = scratch.gather(x, c_in, g, c_out, cc, rc);
        let m = cc.len();
        for t in (0..c_out).step_by(8 * V) {
            let mut i = 0;
            while i + R <= c_in {
                grad_tile::<V, R>(xp, c_in, gp.add(t), c_out, m, i, out.add(i * c_out + t));
                i += R;
            }
            for i in i..c_in {
                grad_tile::<V, 1>(xp, c_in, gp.add(t), c_out, m, i, out.add(i * c_out + t));
            }
        }
    }
}

/// Rows `i..i + R` by `8 V` columns of `gw` (at `dst`, row stride `c_out`) += the chunk's
/// `m` pairs (gradient columns from `g`, row stride `c_out`).
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn grad_tile<const V: usize, const R: usize>(
    xb: *const f32,
    c_in: usize,
    g: *const f32,
    c_out: usize,
    m: usize,
    i: usize,
    dst: *mut f32,
) {
    let mut acc: [[__m256; V]; R] = std::array::from_fn(|r| {
        std::array::from_fn(|v| _mm256_loadu_ps(dst.add(r * c_out + 8 * v)))
    });
    for j in 0..m {
        let gr = g.add(j * c_out);
        let gv: [__m256; V] = std::array::from_fn(|v| _mm256_loadu_ps(gr.add(8 * v)));
        let xr = xb.add(j * c_in + i);
        for r in 0..R {
            let a = _mm256_broadcast_ss(&*xr.add(r));
            for v in 0..V {
                acc[r][v] = _mm256_fmadd_ps(gv[v], a, acc[r][v]);
            }
        }
    }
    for r in 0..R {
        for v in 0..V {
            _mm256_storeu_ps(dst.add(r * c_out + 8 * v), acc[r][v]);
        }
    }
}
