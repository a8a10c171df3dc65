//! The f32 kernels of [`super`] in AVX-512 registers: the convolution's direct loop and
//! the weight gradient.
//!
//! Under AVX2 the compiler vectorises the portable loop well, but the same loop compiled
//! for 512-bit registers does not keep its tiles in registers. Here the tiles are written
//! out: `P` pairs of one offset by `V` 16-lane vectors of output columns, `P x V`
//! accumulators (16 of the 32 registers), each weight vector loaded once for the `P` pairs.
//! Every output sums its terms as the portable loop does (offsets ascending, input
//! channels ascending, one fused multiply-add each), so the results are bit for bit the
//! same. The weight gradient gathers chunks of pairs as the AVX2 tiles do, then keeps
//! tiles of `gw` in registers over each chunk (its own fixed order: not bit for bit
//! matrixmultiply's, but independent of the thread count).

// Register tiles are indexed as arrays of vectors: the loops over them stay explicit.
#![allow(clippy::needless_range_loop)]

use super::Scratch;
use std::arch::x86_64::*;

/// 16-lane vectors per tile of `c_out` output columns (both kernels), or `None` where the
/// portable code stays. The convolution groups 8 pairs of 1 or 2 vectors and 4 pairs of 4;
/// the weight gradient 16, 8 or 4 input channels: 16 accumulators either way.
pub(super) fn vectors(c_out: usize) -> Option<usize> {
    match c_out {
        16 => Some(1),
        32 => Some(2),
        c if c.is_multiple_of(64) => Some(4),
        _ => None,
    }
}

/// `out[rows[q] - r0] += x[cols[q]] · wk` for the pairs of one offset (rows sorted), `x`
/// (n_cols, c_in), `wk` (c_in, c_out), `out` the block's rows (.., c_out); c_out a
/// multiple of `16 V`.
///
/// # Safety
/// The CPU must have AVX-512F; every row and column must lie inside `out` and `x`.
#[target_feature(enable = "avx512f")]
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
    debug_assert!(wk.len() == c_in * c_out && c_out.is_multiple_of(16 * V));
    let (xp, op) = (x.as_ptr(), out.as_mut_ptr());
    for t in (0..c_out).step_by(16 * V) {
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

/// `P` output tiles of `16 V` columns (distinct rows `dst`) += their input rows (starting
/// at `xs`) times the weight columns at `w` (row stride `c_out`).
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn tile<const V: usize, const P: usize>(
    x: *const f32,
    xs: [usize; P],
    c_in: usize,
    w: *const f32,
    c_out: usize,
    dst: [*mut f32; P],
) {
    let mut acc: [[__m512; V]; P] =
        std::array::from_fn(|i| std::array::from_fn(|v| _mm512_loadu_ps(dst[i].add(16 * v))));
    for c in 0..c_in {
        let wr = w.add(c * c_out);
        let wv: [__m512; V] = std::array::from_fn(|v| _mm512_loadu_ps(wr.add(16 * v)));
        for i in 0..P {
            let a = _mm512_set1_ps(*x.add(xs[i] + c));
            for v in 0..V {
                acc[i][v] = _mm512_fmadd_ps(wv[v], a, acc[i][v]);
            }
        }
    }
    for i in 0..P {
        for v in 0..V {
            _mm512_storeu_ps(dst[i].add(16 * v), acc[i][v]);
        }
    }
}

/// `gw += Σ_q x[cols[q]]ᵀ · g[rows[q]]` over one offset's pairs, `gw` (c_in, c_out):
/// chunks of [`super::TILE_CHUNK`] pairs gathered, then every `R x 16 V` tile of `gw` in
/// registers over the chunk. Sums in a fixed order (chunks in pair order, pairs in order
/// within a chunk).
///
/// # Safety
/// The CPU must have AVX-512F; every row and column must lie inside `g` and `x`.
#[target_feature(enable = "avx512f")]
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
    debug_assert!(gw.len() == c_in * c_out && c_out.is_multiple_of(16 * V));
    let out = gw.as_mut_ptr();
    for (cc, rc) in cols
        .chunks(super::TILE_CHUNK)
        .zip(rows.chunks(super::TILE_CHUNK))
    {
        let (xp, gp) = scratch.gather(x, c_in, g, c_out, cc, rc);
        let m = cc.len();
        for t in (0..c_out).step_by(16 * V) {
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

/// Rows `i..i + R` by columns of `g` (from `g`, row stride `c_out`) of `gw` (at `dst`,
/// row stride `c_out`) += the chunk's `m` pairs.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn grad_tile<const V: usize, const R: usize>(
    xb: *const f32,
    c_in: usize,
    g: *const f32,
    c_out: usize,
    m: usize,
    i: usize,
    dst: *mut f32,
) {
    let mut acc: [[__m512; V]; R] = std::array::from_fn(|r| {
        std::array::from_fn(|v| _mm512_loadu_ps(dst.add(r * c_out + 16 * v)))
    });
    for j in 0..m {
        let gr = g.add(j * c_out);
        let gv: [__m512; V] = std::array::from_fn(|v| _mm512_loadu_ps(gr.add(16 * v)));
        let xr = xb.add(j * c_in + i);
        for r in 0..R {
            let a = _mm512_set1_ps(*xr.add(r));
            for v in 0..V {
                acc[r][v] = _mm512_fmadd_ps(gv[v], a, acc[r][v]);
            }
        }
    }
    for r in 0..R {
        for v in 0..V {
            _mm512_storeu_ps(dst.add(r * c_out + 16 * v), acc[r][v]);
        }
    }
}
