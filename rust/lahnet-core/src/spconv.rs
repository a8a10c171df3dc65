//! Sparse convolution on the CPU: blocked, output-stationary gather → GEMM → add.
//!
//! A kernel map lists (row, column) voxel pairs grouped by kernel offset: a convolution
//! computes `out[row] += x[col] · W[k]` over them. Run per offset over the whole cloud (the
//! torch path: gather, matmul, `index_add_`), the scatter dominates on a CPU. Here the
//! output rows are cut into fixed blocks; a block finds its pairs of each offset by binary
//! search (pairs are sorted by row within an offset) and accumulates them into its own
//! cache-resident output rows: a direct FMA loop for narrow layers, a gathered GEMM
//! (`matrixmultiply`) for wide ones; for f32 with AVX-512 or AVX2, the direct loop in
//! register tiles for every width they cover (`avx512`, `avx2`). No atomics, no global
//! scatter, no gathered copy of the cloud. The input gradient is the same kernel on the
//! transposed pairs with the weights transposed per offset; the weight gradient is a GEMM
//! per offset, or register tiles over gathered chunks of pairs.
//!
//! Blocks are fixed in size and each is summed by one task in a fixed order (offsets
//! ascending, pairs in order), so results do not depend on the number of threads.

use crate::error::{invalid, Result};
use crate::kernel_map::split_ranges;
use rayon::prelude::*;
#[cfg(target_arch = "x86_64")]
use std::any::TypeId;

#[cfg(target_arch = "x86_64")]
#[macro_use]
mod tiles;
#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;

/// Output rows per task.
const ROW_BLOCK: usize = 512;
/// Rows per segment of the register-tile weight gradient on large levels, and the widest
/// layer (`c_in * c_out`) it runs for: one partial gradient per segment (27 x 64 x 64
/// floats, 442 KiB, stays in L2), 25 segments at 100k voxels.
const GRAD_SEG: usize = 4096;
const GRAD_SEG_MAX: usize = 64 * 128;
/// Segments pay from 32 x 32 channels (16 x 16 ran faster without), and from four
/// segments: with two or three, one thread of two waited for the other's full segment
/// (a 64 x 64 level of 5107 rows took 6.9 ms in segments and 5.2 ms without, AVX2).
const GRAD_SEG_MIN: usize = 32 * 32;
const GRAD_SEG_ROWS: usize = 4 * GRAD_SEG;
/// Pairs per GEMM of the weight gradient.
const GRAD_CHUNK: usize = 1024;
/// Pairs per gathered chunk of the register-tile weight gradients: the chunk's input and
/// gradient rows (64 channels each) stay in a 32 KiB L1 while every tile of `gw` passes
/// over them.
#[cfg(target_arch = "x86_64")]
const TILE_CHUNK: usize = 64;
/// Layers of other widths with `c_in * c_out` up to this run the plain FMA loop; wider
/// ones a GEMM.
const DIRECT_MAX: usize = 512;
/// The register-blocked loop runs while one offset's weights (`c_in * c_out` values) stay
/// in a 32 KiB L1 cache.
const DIRECT_BYTES: usize = 32 * 1024;
/// The same for the weight gradient, whose rank-1 loop is slower than its GEMM sooner
/// (measured: 16 x 16 channels, 4x slower than the gathered GEMM).
const GRAD_DIRECT_MAX: usize = 64;

/// A kernel map's pairs grouped by offset (`ptr[k]..ptr[k+1]`), sorted by row within each
/// offset; `rows` index the output side (`n_rows`), `cols` the input side (`n_cols`).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Pairs {
    pub rows: Vec<u32>,
    pub cols: Vec<u32>,
    pub ptr: Vec<usize>,
    pub n_rows: usize,
    pub n_cols: usize,
}

impl Pairs {
    /// Checks a map and sorts each offset's pairs by row where they are not already
    /// (stable: ties keep their order).
    pub fn new(
        rows: Vec<u32>,
        cols: Vec<u32>,
        ptr: Vec<usize>,
        n_rows: usize,
        n_cols: usize,
    ) -> Result<Self> {
        let p = rows.len();
        if cols.len() != p {
            return invalid(format!(
                "kernel map sides differ in length: {p} vs {}",
                cols.len()
            ));
        }
        if ptr.len() < 2 || ptr[0] != 0 || ptr[ptr.len() - 1] != p {
            return invalid(format!(
                "kernel map ptr must rise from 0 to the number of pairs ({p})"
            ));
        }
        if ptr.windows(2).any(|w| w[0] > w[1]) {
            return invalid("kernel map ptr must not decrease");
        }
        if n_rows >= u32::MAX as usize || n_cols >= u32::MAX as usize {
            return invalid("at most 2^32 - 1 voxels per level");
        }
        if let Some(at) = rows.par_iter().position_any(|&r| r as usize >= n_rows) {
            return invalid(format!(
                "kernel map row {} at pair {at} is outside 0..{n_rows}",
                rows[at]
            ));
        }
        if let Some(at) = cols.par_iter().position_any(|&c| c as usize >= n_cols) {
            return invalid(format!(
                "kernel map column {} at pair {at} is outside 0..{n_cols}",
                cols[at]
            ));
        }
        let mut out = Self {
            rows,
            cols,
            ptr,
            n_rows,
            n_cols,
        };
        out.sort_by_row();
        Ok(out)
    }

    /// The same pairs with rows and columns swapped (the transposed convolution).
    pub fn transposed(&self) -> Self {
        let mut t = Self {
            rows: self.cols.clone(),
            cols: self.rows.clone(),
            ptr: self.ptr.clone(),
            n_rows: self.n_cols,
            n_cols: self.n_rows,
        };
        t.sort_by_row();
        t
    }

    pub fn volume(&self) -> usize {
        self.ptr.len() - 1
    }

    fn sort_by_row(&mut self) {
        let ptr = &self.ptr;
        let mut rows = split_ranges(&mut self.rows, ptr);
        let mut cols = split_ranges(&mut self.cols, ptr);
        rows.par_iter_mut()
            .zip(cols.par_iter_mut())
            .for_each(|(r, c)| {
                if r.windows(2).all(|w| w[0] <= w[1]) {
                    return;
                }
                let mut idx: Vec<u32> = (0..r.len() as u32).collect();
                idx.sort_by_key(|&i| r[i as usize]);
                let (r2, c2): (Vec<u32>, Vec<u32>) =
                    idx.iter().map(|&i| (r[i as usize], c[i as usize])).unzip();
                r.copy_from_slice(&r2);
                c.copy_from_slice(&c2);
            });
    }

    /// The pairs of offset `k` with rows in `r0..r1`.
    #[inline]
    fn span(&self, k: usize, r0: usize, r1: usize) -> (usize, usize) {
        let (s, e) = (self.ptr[k], self.ptr[k + 1]);
        let seg = &self.rows[s..e];
        let lo = seg.partition_point(|&r| (r as usize) < r0);
        let hi = lo + seg[lo..].partition_point(|&r| (r as usize) < r1);
        (s + lo, s + hi)
    }
}

/// The float types the kernels run on.
pub trait Real: Copy + Send + Sync + PartialEq + std::ops::AddAssign + 'static {
    const ZERO: Self;
    const ONE: Self;
    /// `self * a + b`, fused where the CPU has FMA.
    fn fma(self, a: Self, b: Self) -> Self;
    /// `C = A B + beta C` on strided row-major views (`matrixmultiply`).
    ///
    /// # Safety
    /// The pointers and strides must describe valid, non-overlapping matrices.
    #[allow(clippy::too_many_arguments)]
    unsafe fn gemm(
        m: usize,
        k: usize,
        n: usize,
        a: *const Self,
        rsa: isize,
        csa: isize,
        b: *const Self,
        rsb: isize,
        csb: isize,
        beta: Self,
        c: *mut Self,
        rsc: isize,
    );
}

macro_rules! real {
    ($t:ty, $gemm:path) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            #[inline(always)]
            fn fma(self, a: Self, b: Self) -> Self {
                self.mul_add(a, b)
            }
            unsafe fn gemm(
                m: usize,
                k: usize,
                n: usize,
                a: *const $t,
                rsa: isize,
                csa: isize,
                b: *const $t,
                rsb: isize,
                csb: isize,
                beta: $t,
                c: *mut $t,
                rsc: isize,
            ) {
                $gemm(m, k, n, 1.0, a, rsa, csa, b, rsb, csb, beta, c, rsc, 1)
            }
        }
    };
}

real!(f32, matrixmultiply::sgemm);
real!(f64, matrixmultiply::dgemm);

/// AVX-512F on this CPU, unless `LAHNET_AVX512=0` (read once: for CPUs whose clock drops
/// under 512-bit work, and for timing the AVX2 loop beside it).
#[cfg(target_arch = "x86_64")]
fn has_avx512() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| {
        std::env::var("LAHNET_AVX512").map_or(true, |v| v != "0")
            && std::is_x86_feature_detected!("avx512f")
    })
}

/// AVX2 and FMA on this CPU (the AVX2 kernels need both).
#[cfg(target_arch = "x86_64")]
fn has_avx2_fma() -> bool {
    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

/// Vectors per AVX-512 tile for `c_out` f32 output columns, where those kernels run (the
/// one check of CPU and width for both kernels).
#[cfg(target_arch = "x86_64")]
fn avx512_vectors(c_out: usize) -> Option<usize> {
    avx512::vectors(c_out).filter(|_| has_avx512())
}

/// `s` as f32 when `T` is f32.
#[cfg(target_arch = "x86_64")]
fn as_f32<T: 'static>(s: &[T]) -> Option<&[f32]> {
    // SAFETY: T is f32 (same type id), so the cast is the identity.
    (TypeId::of::<T>() == TypeId::of::<f32>())
        .then(|| unsafe { std::slice::from_raw_parts(s.as_ptr().cast(), s.len()) })
}

#[cfg(target_arch = "x86_64")]
fn as_f32_mut<T: 'static>(s: &mut [T]) -> Option<&mut [f32]> {
    // SAFETY: as in `as_f32`.
    (TypeId::of::<T>() == TypeId::of::<f32>())
        .then(|| unsafe { std::slice::from_raw_parts_mut(s.as_mut_ptr().cast(), s.len()) })
}

fn check_sizes(x: usize, c_in: usize, n: usize, what: &str) -> Result<()> {
    if c_in == 0 {
        return invalid("channel counts must be positive");
    }
    if x != n * c_in {
        return invalid(format!(
            "{what} hold {x} values, expected {n} rows x {c_in} channels"
        ));
    }
    Ok(())
}

/// `out[r] = Σ_{pairs (r, c) of offset k} x[c] · w[k]` for `x` (n_cols, c_in) and `w`
/// (volume, c_in, c_out), row-major; returns (n_rows, c_out).
pub fn conv<T: Real>(x: &[T], c_in: usize, w: &[T], c_out: usize, pairs: &Pairs) -> Result<Vec<T>> {
    if c_out == 0 {
        return invalid("channel counts must be positive");
    }
    check_sizes(x.len(), c_in, pairs.n_cols, "features")?;
    check_sizes(w.len(), c_in * c_out, pairs.volume(), "weights")?;
    let mut out = vec![T::ZERO; pairs.n_rows * c_out];
    let job = Conv {
        x,
        c_in,
        w,
        c_out,
        pairs,
    };
    out.par_chunks_mut(ROW_BLOCK * c_out)
        .enumerate()
        .for_each(|(b, chunk)| job.block(b * ROW_BLOCK, chunk));
    Ok(out)
}

struct Conv<'a, T> {
    x: &'a [T],
    c_in: usize,
    w: &'a [T],
    c_out: usize,
    pairs: &'a Pairs,
}

impl<T: Real> Conv<'_, T> {
    fn block(&self, r0: usize, out: &mut [T]) {
        #[cfg(target_arch = "x86_64")]
        if let (Some(v), Some(x), Some(w), Some(o)) = (
            avx512_vectors(self.c_out),
            as_f32(self.x),
            as_f32(self.w),
            as_f32_mut(&mut *out),
        ) {
            // SAFETY: `avx512_vectors` checked the CPU; the block's sizes are the caller's.
            return unsafe { self.block_avx512(v, x, w, r0, o) };
        }
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { self.block_avx2(r0, out) };
        }
        self.block_any(r0, out)
    }

    /// The f32 direct loop in AVX-512 tiles of `v` vectors, every offset.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn block_avx512(&self, v: usize, x: &[f32], w: &[f32], r0: usize, out: &mut [f32]) {
        let run: TileOffset = match v {
            1 => avx512::offset::<1, 8>,
            2 => avx512::offset::<2, 8>,
            _ => avx512::offset::<4, 4>,
        };
        self.tiled(run, x, w, r0, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn block_avx2(&self, r0: usize, out: &mut [T]) {
        if let (true, Some(x), Some(w), Some(o)) = (
            self.c_out.is_multiple_of(16),
            as_f32(self.x),
            as_f32(self.w),
            as_f32_mut(&mut *out),
        ) {
            return self.tiled(avx2::offset::<2, 6>, x, w, r0, o);
        }
        self.block_any(r0, out)
    }

    /// The block's rows `r0..` of `out` by a register-tile kernel, offset by offset.
    ///
    /// # Safety
    /// The CPU must have the features `run` was compiled for, and `c_out` must be a
    /// multiple of its tile width.
    #[cfg(target_arch = "x86_64")]
    unsafe fn tiled(&self, run: TileOffset, x: &[f32], w: &[f32], r0: usize, out: &mut [f32]) {
        let (c_in, c_out, p) = (self.c_in, self.c_out, self.pairs);
        let r1 = r0 + out.len() / c_out;
        for k in 0..p.volume() {
            let (lo, hi) = p.span(k, r0, r1);
            let wk = &w[k * c_in * c_out..(k + 1) * c_in * c_out];
            run(
                x,
                c_in,
                wk,
                c_out,
                &p.rows[lo..hi],
                &p.cols[lo..hi],
                r0,
                out,
            );
        }
    }

    #[inline(always)]
    fn block_any(&self, r0: usize, out: &mut [T]) {
        let r1 = r0 + out.len() / self.c_out;
        // P pairs at a time share each weight row and keep P x N accumulators in registers
        // (about 8 AVX2 registers' worth). Measured on the shipped model's layers: faster
        // than the gathered GEMM for every width up to 64 output channels while W[k] fits
        // in L1; wider outputs keep the GEMM.
        let wide = std::mem::size_of::<T>() > 4;
        let fits = self.c_in * self.c_out * std::mem::size_of::<T>() <= DIRECT_BYTES;
        match (self.c_out, wide) {
            (8, false) if fits => self.direct::<8, 8>(r0, r1, out),
            (8, true) if fits => self.direct::<8, 4>(r0, r1, out),
            (16, false) if fits => self.direct::<16, 4>(r0, r1, out),
            (16, true) if fits => self.direct::<16, 2>(r0, r1, out),
            (32, false) if fits => self.direct::<32, 2>(r0, r1, out),
            (32, true) if fits => self.direct::<32, 1>(r0, r1, out),
            // 64 columns as two 32-wide passes of 2 pairs: 10-20 % faster than one 64-wide
            // pass of 1 pair on the FCGF configuration's 2.5 cm layers
            (64, false) if fits => self.direct::<32, 2>(r0, r1, out),
            (64, true) if fits => self.direct::<32, 1>(r0, r1, out),
            _ if self.c_in * self.c_out <= DIRECT_MAX => self.direct_dyn(r0, r1, out),
            _ => self.gathered(r0, r1, out),
        }
    }

    /// Per group of `P` pairs of one offset (distinct output rows), per `N`-column tile of
    /// the outputs: their tiles in registers, `W[k]` hot in L1 for the whole offset and
    /// each of its rows loaded once for the `P` pairs. Every output still sums its terms in
    /// the order of the one-pair loop (offsets ascending, input channels ascending), so the
    /// result is the same.
    #[inline(always)]
    fn direct<const N: usize, const P: usize>(&self, r0: usize, r1: usize, out: &mut [T]) {
        let (c_in, c_out, p) = (self.c_in, self.c_out, self.pairs);
        for k in 0..p.volume() {
            let (lo, hi) = p.span(k, r0, r1);
            let wk = &self.w[k * c_in * c_out..(k + 1) * c_in * c_out];
            // c_out = tiles x N: each tile of N output columns is one pass over the pairs
            for t in (0..c_out).step_by(N) {
                let mut q = lo;
                while q + P <= hi {
                    let rows: [usize; P] = std::array::from_fn(|i| p.rows[q + i] as usize - r0);
                    // rows are sorted within an offset: a repeated row would be adjacent
                    if (1..P).any(|i| rows[i] == rows[i - 1]) {
                        self.direct_one::<N>(q, wk, t, r0, out);
                        q += 1;
                        continue;
                    }
                    let xs: [&[T]; P] = std::array::from_fn(|i| {
                        let j = p.cols[q + i] as usize;
                        &self.x[j * c_in..(j + 1) * c_in]
                    });
                    let at = |i: usize| rows[i] * c_out + t;
                    let mut acc: [[T; N]; P] =
                        std::array::from_fn(|i| out[at(i)..][..N].try_into().expect("N"));
                    for c in 0..c_in {
                        let wr: &[T; N] = wk[c * c_out + t..][..N].try_into().expect("N");
                        for i in 0..P {
                            let a = xs[i][c];
                            for o in 0..N {
                                acc[i][o] = wr[o].fma(a, acc[i][o]);
                            }
                        }
                    }
                    for i in 0..P {
                        out[at(i)..][..N].copy_from_slice(&acc[i]);
                    }
                    q += P;
                }
                for q in q..hi {
                    self.direct_one::<N>(q, wk, t, r0, out);
                }
            }
        }
    }

    /// Pair `q` alone: columns `t..t + N` of its output row in registers.
    #[inline(always)]
    fn direct_one<const N: usize>(&self, q: usize, wk: &[T], t: usize, r0: usize, out: &mut [T]) {
        let (c_in, c_out, p) = (self.c_in, self.c_out, self.pairs);
        let r = p.rows[q] as usize - r0;
        let j = p.cols[q] as usize;
        let xr = &self.x[j * c_in..(j + 1) * c_in];
        let dst: &mut [T; N] = (&mut out[r * c_out + t..][..N]).try_into().expect("N");
        let mut acc = *dst;
        for (c, a) in xr.iter().enumerate() {
            let wr: &[T; N] = wk[c * c_out + t..][..N].try_into().expect("N");
            for o in 0..N {
                acc[o] = wr[o].fma(*a, acc[o]);
            }
        }
        *dst = acc;
    }

    #[inline(always)]
    fn direct_dyn(&self, r0: usize, r1: usize, out: &mut [T]) {
        let (c_in, c_out, p) = (self.c_in, self.c_out, self.pairs);
        for k in 0..p.volume() {
            let (lo, hi) = p.span(k, r0, r1);
            let wk = &self.w[k * c_in * c_out..(k + 1) * c_in * c_out];
            for q in lo..hi {
                let r = p.rows[q] as usize - r0;
                let j = p.cols[q] as usize;
                let xr = &self.x[j * c_in..(j + 1) * c_in];
                let acc = &mut out[r * c_out..(r + 1) * c_out];
                for (a, wr) in xr.iter().zip(wk.chunks_exact(c_out)) {
                    for (o, wv) in acc.iter_mut().zip(wr) {
                        *o = wv.fma(*a, *o);
                    }
                }
            }
        }
    }

    /// Per offset: gather the block's input rows, one GEMM, add into the output rows.
    fn gathered(&self, r0: usize, r1: usize, out: &mut [T]) {
        let (c_in, c_out, p) = (self.c_in, self.c_out, self.pairs);
        let mut xb: Vec<T> = Vec::new();
        let mut yb: Vec<T> = Vec::new();
        for k in 0..p.volume() {
            let (lo, hi) = p.span(k, r0, r1);
            let m = hi - lo;
            if m == 0 {
                continue;
            }
            xb.clear();
            for &j in &p.cols[lo..hi] {
                xb.extend_from_slice(&self.x[j as usize * c_in..(j as usize + 1) * c_in]);
            }
            yb.clear();
            yb.resize(m * c_out, T::ZERO);
            let wk = &self.w[k * c_in * c_out..(k + 1) * c_in * c_out];
            // SAFETY: xb is m x c_in, wk c_in x c_out, yb m x c_out, all row-major and owned.
            unsafe {
                T::gemm(
                    m,
                    c_in,
                    c_out,
                    xb.as_ptr(),
                    c_in as isize,
                    1,
                    wk.as_ptr(),
                    c_out as isize,
                    1,
                    T::ZERO,
                    yb.as_mut_ptr(),
                    c_out as isize,
                )
            };
            for (y, &r) in yb.chunks_exact(c_out).zip(&p.rows[lo..hi]) {
                let r = r as usize - r0;
                for (o, v) in out[r * c_out..(r + 1) * c_out].iter_mut().zip(y) {
                    *o += *v;
                }
            }
        }
    }
}

/// The weight gradient `gw[k] = Σ_{pairs (r, c) of offset k} x[c]ᵀ · g[r]` for `x`
/// (n_cols, c_in), `g` (n_rows, c_out); returns (volume, c_in, c_out). Parallel over
/// offsets, each summed in pair order.
pub fn weight_grad<T: Real>(
    x: &[T],
    c_in: usize,
    g: &[T],
    c_out: usize,
    pairs: &Pairs,
) -> Result<Vec<T>> {
    check_sizes(x.len(), c_in, pairs.n_cols, "features")?;
    check_sizes(g.len(), c_out, pairs.n_rows, "gradients")?;
    #[cfg(target_arch = "x86_64")]
    if let (Some(run), Some(xf), Some(gf)) = (grad_tiles(c_in, c_out), as_f32(x), as_f32(g)) {
        let size = c_in * c_out;
        let job = Grad {
            x: xf,
            c_in,
            g: gf,
            c_out,
        };
        let gw = if (GRAD_SEG_MIN..=GRAD_SEG_MAX).contains(&size) && pairs.n_rows > GRAD_SEG_ROWS {
            job.segments(run, pairs)
        } else {
            job.tiles(run, pairs)
        };
        // SAFETY: T is f32 (as_f32 succeeded), so the vector is reinterpreted as itself.
        return Ok(unsafe { std::mem::transmute::<Vec<f32>, Vec<T>>(gw) });
    }
    let mut out = vec![T::ZERO; pairs.volume() * c_in * c_out];
    out.par_chunks_mut(c_in * c_out)
        .enumerate()
        .for_each(|(k, gw)| {
            let job = Grad { x, c_in, g, c_out };
            let (s, e) = (pairs.ptr[k], pairs.ptr[k + 1]);
            job.offset(&pairs.cols[s..e], &pairs.rows[s..e], gw)
        });
    Ok(out)
}

/// One offset's f32 convolution in register tiles (`avx512::offset`, `avx2::offset`): x,
/// c_in, wk, c_out, rows, cols, r0, out.
#[cfg(target_arch = "x86_64")]
type TileOffset = unsafe fn(&[f32], usize, &[f32], usize, &[u32], &[u32], usize, &mut [f32]);

/// One offset's f32 weight gradient in register tiles (`avx512::grad_offset`,
/// `avx2::grad_offset`): x, c_in, g, c_out, cols, rows, gw, scratch.
#[cfg(target_arch = "x86_64")]
type GradTiles = unsafe fn(&[f32], usize, &[f32], usize, &[u32], &[u32], &mut [f32], &mut Scratch);

/// The register-tile weight gradient for this CPU and width, where one runs: layers wider
/// than the rank-1 loop's, with whole vectors of output columns.
#[cfg(target_arch = "x86_64")]
fn grad_tiles(c_in: usize, c_out: usize) -> Option<GradTiles> {
    if c_in * c_out <= GRAD_DIRECT_MAX {
        return None;
    }
    if let Some(v) = avx512_vectors(c_out) {
        return Some(match v {
            1 => avx512::grad_offset::<1, 16>,
            2 => avx512::grad_offset::<2, 8>,
            _ => avx512::grad_offset::<4, 4>,
        });
    }
    if !has_avx2_fma() {
        return None;
    }
    match avx2::vectors(c_out)? {
        1 => Some(avx2::grad_offset::<1, 12>),
        _ => Some(avx2::grad_offset::<2, 6>),
    }
}

/// The chunk buffers of the register-tile weight gradients, one per task.
#[cfg(target_arch = "x86_64")]
#[derive(Default)]
struct Scratch {
    xb: Vec<f32>,
    gb: Vec<f32>,
}

#[cfg(target_arch = "x86_64")]
impl Scratch {
    /// Copies the chunk's input rows `x[cc]` and gradient rows `g[rc]` into the buffers;
    /// returns their starts.
    fn gather(
        &mut self,
        x: &[f32],
        c_in: usize,
        g: &[f32],
        c_out: usize,
        cc: &[u32],
        rc: &[u32],
    ) -> (*const f32, *const f32) {
        self.xb.resize(TILE_CHUNK * c_in, 0.0);
        self.gb.resize(TILE_CHUNK * c_out, 0.0);
        for (j, (&i, &o)) in cc.iter().zip(rc).enumerate() {
            let xr = &x[i as usize * c_in..(i as usize + 1) * c_in];
            let gr = &g[o as usize * c_out..(o as usize + 1) * c_out];
            self.xb[j * c_in..(j + 1) * c_in].copy_from_slice(xr);
            self.gb[j * c_out..(j + 1) * c_out].copy_from_slice(gr);
        }
        (self.xb.as_ptr(), self.gb.as_ptr())
    }
}

#[cfg(target_arch = "x86_64")]
impl Grad<'_, f32> {
    /// The weight gradient in register tiles, parallel over offsets.
    fn tiles(&self, run: GradTiles, p: &Pairs) -> Vec<f32> {
        let (x, c_in, g, c_out) = (self.x, self.c_in, self.g, self.c_out);
        let mut out = vec![0.0f32; p.volume() * c_in * c_out];
        out.par_chunks_mut(c_in * c_out).enumerate().for_each_init(
            Scratch::default,
            |scratch, (k, gw)| {
                let (s, e) = (p.ptr[k], p.ptr[k + 1]);
                // SAFETY: `grad_tiles` checked the CPU and width; pairs lie inside x and g.
                unsafe { run(x, c_in, g, c_out, &p.cols[s..e], &p.rows[s..e], gw, scratch) }
            },
        );
        out
    }

    /// The weight gradient of a large level in register tiles, by row segments: per
    /// offset over the whole cloud, the gathers stream every feature and gradient row
    /// from L3 once per offset; per segment of [`GRAD_SEG`] rows, block by block, each
    /// block's gradient rows and their neighbours' features stay in L2 for all offsets.
    /// Each segment sums into its own partial, and the partials are added in segment
    /// order, so the result does not depend on the thread count.
    fn segments(&self, run: GradTiles, p: &Pairs) -> Vec<f32> {
        let (x, c_in, g, c_out) = (self.x, self.c_in, self.g, self.c_out);
        let size = c_in * c_out;
        let parts: Vec<Vec<f32>> = (0..p.n_rows.div_ceil(GRAD_SEG))
            .into_par_iter()
            .map(|s| {
                let mut part = vec![0.0f32; p.volume() * size];
                let mut scratch = Scratch::default();
                let end = ((s + 1) * GRAD_SEG).min(p.n_rows);
                for b0 in (s * GRAD_SEG..end).step_by(ROW_BLOCK) {
                    let b1 = (b0 + ROW_BLOCK).min(end);
                    for (k, gw) in part.chunks_exact_mut(size).enumerate() {
                        let (lo, hi) = p.span(k, b0, b1);
                        if lo < hi {
                            let (cols, rows) = (&p.cols[lo..hi], &p.rows[lo..hi]);
                            // SAFETY: as in `tiles`.
                            unsafe { run(x, c_in, g, c_out, cols, rows, gw, &mut scratch) }
                        }
                    }
                }
                part
            })
            .collect();
        let mut out = vec![0.0f32; p.volume() * size];
        for part in parts {
            for (o, v) in out.iter_mut().zip(part) {
                *o += v;
            }
        }
        out
    }
}

struct Grad<'a, T> {
    x: &'a [T],
    c_in: usize,
    g: &'a [T],
    c_out: usize,
}

impl<T: Real> Grad<'_, T> {
    fn offset(&self, cols: &[u32], rows: &[u32], gw: &mut [T]) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { self.offset_avx2(cols, rows, gw) };
        }
        self.offset_any(cols, rows, gw)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn offset_avx2(&self, cols: &[u32], rows: &[u32], gw: &mut [T]) {
        self.offset_any(cols, rows, gw)
    }

    #[inline(always)]
    fn offset_any(&self, cols: &[u32], rows: &[u32], gw: &mut [T]) {
        if self.c_in * self.c_out <= GRAD_DIRECT_MAX {
            self.rank1(cols, rows, gw)
        } else {
            self.gathered(cols, rows, gw)
        }
    }

    /// Rank-1 updates: `gw` (c_in x c_out) stays in L1 for narrow layers.
    #[inline(always)]
    fn rank1(&self, cols: &[u32], rows: &[u32], gw: &mut [T]) {
        let (c_in, c_out) = (self.c_in, self.c_out);
        for (&i, &o) in cols.iter().zip(rows) {
            let xr = &self.x[i as usize * c_in..(i as usize + 1) * c_in];
            let gr = &self.g[o as usize * c_out..(o as usize + 1) * c_out];
            for (a, row) in xr.iter().zip(gw.chunks_exact_mut(c_out)) {
                for (acc, gv) in row.iter_mut().zip(gr) {
                    *acc = gv.fma(*a, *acc);
                }
            }
        }
    }

    /// Chunks of pairs gathered, `gw += Xᵀ G` by GEMM.
    fn gathered(&self, cols: &[u32], rows: &[u32], gw: &mut [T]) {
        let (c_in, c_out) = (self.c_in, self.c_out);
        let mut xb: Vec<T> = Vec::with_capacity(GRAD_CHUNK * c_in);
        let mut gb: Vec<T> = Vec::with_capacity(GRAD_CHUNK * c_out);
        for (cc, rc) in cols.chunks(GRAD_CHUNK).zip(rows.chunks(GRAD_CHUNK)) {
            xb.clear();
            gb.clear();
            for (&i, &o) in cc.iter().zip(rc) {
                xb.extend_from_slice(&self.x[i as usize * c_in..(i as usize + 1) * c_in]);
                gb.extend_from_slice(&self.g[o as usize * c_out..(o as usize + 1) * c_out]);
            }
            let m = cc.len();
            // SAFETY: xb is m x c_in (read as its transpose), gb m x c_out, gw c_in x c_out.
            unsafe {
                T::gemm(
                    c_in,
                    m,
                    c_out,
                    xb.as_ptr(),
                    1,
                    c_in as isize,
                    gb.as_ptr(),
                    c_out as isize,
                    1,
                    T::ONE,
                    gw.as_mut_ptr(),
                    c_out as isize,
                )
            };
        }
    }
}

/// Voxels per task of the occupancy kernels (also the weight-gradient partial sums).
const OCC_BLOCK: usize = 1024;

fn check_occupancy(bits: &[u64], words: usize, volume: usize) -> Result<usize> {
    if words == 0 || words != volume.div_ceil(64) || !bits.len().is_multiple_of(words) {
        return invalid(format!(
            "an occupancy mask of {volume} offsets has {} words per voxel, got {words} \
             over {} words",
            volume.div_ceil(64),
            bits.len()
        ));
    }
    let spare = words * 64 - volume;
    if spare > 0 {
        let high = !0u64 << (64 - spare);
        if bits.par_chunks(words).any(|b| b[words - 1] & high != 0) {
            return invalid(format!("occupancy bits beyond offset {volume} are set"));
        }
    }
    Ok(bits.len() / words)
}

/// The convolution of a constant all-ones input from its occupancy mask: `out[v] =
/// Σ_{k set in v} w[k]` for `w` (volume, c) — the weight already summed over input
/// channels. Returns (n, c).
pub fn occupancy_conv<T: Real>(bits: &[u64], words: usize, w: &[T], c: usize) -> Result<Vec<T>> {
    if c == 0 || !w.len().is_multiple_of(c) {
        return invalid("weights must be (volume, channels) with channels > 0");
    }
    let volume = w.len() / c;
    let n = check_occupancy(bits, words, volume)?;
    let mut out = vec![T::ZERO; n * c];
    out.par_chunks_mut(OCC_BLOCK * c)
        .zip(bits.par_chunks(OCC_BLOCK * words))
        .for_each(|(o, b)| {
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above).
                return unsafe { occ_block_avx2(o, b, words, w, c) };
            }
            occ_block(o, b, words, w, c)
        });
    Ok(out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn occ_block_avx2<T: Real>(o: &mut [T], b: &[u64], words: usize, w: &[T], c: usize) {
    occ_block(o, b, words, w, c)
}

/// One block of [`occupancy_conv`]: the usual widths with the row's sums in registers.
/// (The set bits come from an iterator: the loop bodies stay in the AVX2 caller. Passed
/// as a closure to a visiting function, the body was called per bit, 2-3x slower.)
#[inline(always)]
fn occ_block<T: Real>(o: &mut [T], b: &[u64], words: usize, w: &[T], c: usize) {
    match c {
        16 => occ_rows::<T, 16>(o, b, words, w),
        32 => occ_rows::<T, 32>(o, b, words, w),
        64 => occ_rows::<T, 64>(o, b, words, w),
        _ => {
            for (row, vb) in o.chunks_exact_mut(c).zip(b.chunks_exact(words)) {
                for k in set_bits(vb) {
                    for (acc, v) in row.iter_mut().zip(&w[k * c..(k + 1) * c]) {
                        *acc += *v;
                    }
                }
            }
        }
    }
}

/// Rows of `C` channels: each output row summed in a local array (in registers under
/// AVX2), offsets ascending, as the general loop does, so the sums are the same.
#[inline(always)]
fn occ_rows<T: Real, const C: usize>(o: &mut [T], b: &[u64], words: usize, w: &[T]) {
    for (row, vb) in o.chunks_exact_mut(C).zip(b.chunks_exact(words)) {
        let mut acc = [T::ZERO; C];
        for k in set_bits(vb) {
            let wk: &[T; C] = w[k * C..][..C].try_into().expect("C");
            for i in 0..C {
                acc[i] += wk[i];
            }
        }
        row.copy_from_slice(&acc);
    }
}

/// The gradient of [`occupancy_conv`] with respect to its (channel-summed) weight:
/// `gw[k] = Σ_{v with k set} g[v]`, (volume, c). Fixed blocks of voxels, partial sums
/// added in block order.
pub fn occupancy_grad<T: Real>(
    bits: &[u64],
    words: usize,
    g: &[T],
    c: usize,
    volume: usize,
) -> Result<Vec<T>> {
    let n = check_occupancy(bits, words, volume)?;
    if c == 0 || g.len() != n * c {
        return invalid(format!(
            "gradients must be ({n}, channels > 0), got {} values",
            g.len()
        ));
    }
    let parts: Vec<Vec<T>> = g
        .par_chunks(OCC_BLOCK * c)
        .zip(bits.par_chunks(OCC_BLOCK * words))
        .map(|(gb, b)| {
            let mut acc = vec![T::ZERO; volume * c];
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above).
                unsafe { occ_grad_block_avx2(&mut acc, gb, b, words, c) };
                return acc;
            }
            occ_grad_block(&mut acc, gb, b, words, c);
            acc
        })
        .collect();
    let mut out = vec![T::ZERO; volume * c];
    for p in parts {
        for (o, v) in out.iter_mut().zip(p) {
            *o += v;
        }
    }
    Ok(out)
}

/// The set bits of a voxel's mask words, ascending.
#[inline(always)]
fn set_bits(words: &[u64]) -> SetBits<'_> {
    SetBits {
        words,
        at: 0,
        word: words.first().copied().unwrap_or(0),
    }
}

struct SetBits<'a> {
    words: &'a [u64],
    at: usize,
    word: u64,
}

impl Iterator for SetBits<'_> {
    type Item = usize;

    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        while self.word == 0 {
            self.at += 1;
            self.word = *self.words.get(self.at)?;
        }
        let k = self.at * 64 + self.word.trailing_zeros() as usize;
        self.word &= self.word - 1;
        Some(k)
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn occ_grad_block_avx2<T: Real>(acc: &mut [T], g: &[T], b: &[u64], words: usize, c: usize) {
    occ_grad_block(acc, g, b, words, c)
}

/// One block of [`occupancy_grad`]: every voxel's gradient row added to the partial sums
/// of its set offsets.
#[inline(always)]
fn occ_grad_block<T: Real>(acc: &mut [T], g: &[T], b: &[u64], words: usize, c: usize) {
    for (row, vb) in g.chunks_exact(c).zip(b.chunks_exact(words)) {
        for k in set_bits(vb) {
            for (a, v) in acc[k * c..(k + 1) * c].iter_mut().zip(row) {
                *a += *v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// A random kernel map: `volume` offsets, pairs with unique (row, offset); rows sorted
    /// within an offset unless `shuffle`.
    fn random_pairs(
        n_cols: usize,
        n_rows: usize,
        volume: usize,
        seed: u64,
        shuffle: bool,
    ) -> Pairs {
        let mut rng = SplitMix64::new(seed);
        let (mut rows, mut cols, mut ptr) = (vec![], vec![], vec![0usize]);
        for _ in 0..volume {
            let start = rows.len();
            for o in 0..n_rows {
                if rng.next_u64().is_multiple_of(3) {
                    cols.push((rng.next_u64() % n_cols as u64) as u32);
                    rows.push(o as u32);
                }
            }
            if shuffle {
                for i in (start + 1..rows.len()).rev() {
                    let j = start + (rng.next_u64() as usize % (i - start + 1));
                    rows.swap(i, j);
                    cols.swap(i, j);
                }
            }
            ptr.push(rows.len());
        }
        Pairs::new(rows, cols, ptr, n_rows, n_cols).unwrap()
    }

    fn dense<T: Copy>(n: usize, seed: u64, f: impl Fn(f64) -> T) -> Vec<T> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|_| f((rng.next_u64() % 2001) as f64 / 1000.0 - 1.0))
            .collect()
    }

    /// The definition, pair by pair in map order (the torch path's scatter).
    fn reference(x: &[f64], c_in: usize, w: &[f64], c_out: usize, p: &Pairs) -> Vec<f64> {
        let mut out = vec![0.0; p.n_rows * c_out];
        for k in 0..p.volume() {
            for q in p.ptr[k]..p.ptr[k + 1] {
                let (r, c) = (p.rows[q] as usize, p.cols[q] as usize);
                for i in 0..c_in {
                    for o in 0..c_out {
                        out[r * c_out + o] += x[c * c_in + i] * w[(k * c_in + i) * c_out + o];
                    }
                }
            }
        }
        out
    }

    fn f32s(v: &[f64]) -> Vec<f32> {
        v.iter().map(|&x| x as f32).collect()
    }

    /// Single-precision results against a double-precision reference.
    fn close32(a: &[f32], b: &[f64], tol: f64) {
        assert_eq!(a.len(), b.len());
        for (u, v) in a.iter().zip(b) {
            assert!((*u as f64 - v).abs() < tol, "{u} vs {v}");
        }
    }

    fn close(a: &[f64], b: &[f64]) {
        assert_eq!(a.len(), b.len());
        for (u, v) in a.iter().zip(b) {
            assert!((u - v).abs() < 1e-9, "{u} vs {v}");
        }
    }

    #[test]
    fn conv_matches_the_definition_direct_and_gathered() {
        // f64: (1, 16), (4, 8), (16, 32), (40, 32), (32, 64) (two 32-wide passes) the
        // register-blocked loop, (3, 5) the plain one, (7, 100) the GEMM.
        for &(c_in, c_out) in &[
            (1, 16),
            (4, 8),
            (3, 5),
            (16, 32),
            (40, 32),
            (7, 100),
            (32, 64),
        ] {
            let p = random_pairs(700, 1300, 27, 7, false);
            let x = dense(700 * c_in, 1, |v| v);
            let w = dense(27 * c_in * c_out, 2, |v| v);
            close(
                &conv(&x, c_in, &w, c_out, &p).unwrap(),
                &reference(&x, c_in, &w, c_out, &p),
            );
            // the transposed pairs: unsorted rows within offsets, sorted by new()
            let t = p.transposed();
            let g = dense(1300 * c_in, 3, |v| v);
            close(
                &conv(&g, c_in, &w, c_out, &t).unwrap(),
                &reference(&g, c_in, &w, c_out, &t),
            );
        }
    }

    #[test]
    fn single_precision_kernels_match_the_definition() {
        // f32 widths 8, 16, 32, 64 (register-blocked: 8 / 4 / 2 / 2 pairs at a time, 64 in
        // two 32-wide passes), 128 (GEMM); offsets whose pair count is not a multiple of the
        // group size included.
        for &(c_in, c_out) in &[(3, 8), (16, 16), (32, 32), (64, 32), (16, 64), (8, 128)] {
            let p = random_pairs(500, 900, 27, 13, false);
            let x = dense(500 * c_in, 1, |v| v);
            let w = dense(27 * c_in * c_out, 2, |v| v);
            let want = reference(&x, c_in, &w, c_out, &p);
            close32(
                &conv(&f32s(&x), c_in, &f32s(&w), c_out, &p).unwrap(),
                &want,
                1e-3,
            );
        }
    }

    #[test]
    fn repeated_rows_within_an_offset_all_count() {
        // Not what a voxel map holds, but a valid map: a group of pairs sharing an output
        // row must not lose an update.
        let rows = vec![0, 0, 0, 1, 2, 2, 3, 3, 3, 3, 4];
        let cols = vec![0, 1, 2, 3, 4, 5, 0, 1, 2, 3, 4];
        let p = Pairs::new(rows, cols, vec![0, 11], 5, 6).unwrap();
        for c_out in [8, 16, 32, 64, 128] {
            let x = dense(6 * 4, 1, |v| v);
            let w = dense(4 * c_out, 2, |v| v);
            let want = reference(&x, 4, &w, c_out, &p);
            close(&conv(&x, 4, &w, c_out, &p).unwrap(), &want);
            close32(
                &conv(&f32s(&x), 4, &f32s(&w), c_out, &p).unwrap(),
                &want,
                1e-4,
            );
        }
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx512_tiles_equal_the_plain_loop_bit_for_bit() {
        if !has_avx512() {
            eprintln!("skipped: this CPU has no AVX-512F");
            return;
        }
        // 16 / 32 / multiples of 64 columns: one to four vectors per tile, groups of 8 or 4
        // pairs and their remainders; odd input widths.
        for &(c_in, c_out) in &[(3, 16), (16, 32), (33, 32), (64, 64), (40, 128), (7, 192)] {
            let (p, x, w) = tile_case(c_in, c_out);
            assert!(avx512_vectors(c_out).is_some());
            let fast = conv(&x, c_in, &w, c_out, &p).unwrap();
            assert!(
                fast == plain_loop(&x, c_in, &w, c_out, &p),
                "{c_in} x {c_out}"
            );
        }
    }

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_tiles_equal_the_plain_loop_bit_for_bit() {
        if !has_avx2_fma() {
            eprintln!("skipped: this CPU has no AVX2 and FMA");
            return;
        }
        // multiples of 16 columns: one to twelve passes, groups of 6 pairs and remainders
        for &(c_in, c_out) in &[(3, 16), (33, 48), (16, 64), (128, 128), (40, 192)] {
            let (p, x, w) = tile_case(c_in, c_out);
            let job = Conv {
                x: &x,
                c_in,
                w: &w,
                c_out,
                pairs: &p,
            };
            let mut fast = vec![0.0f32; p.n_rows * c_out];
            for (b, f) in fast.chunks_mut(ROW_BLOCK * c_out).enumerate() {
                // SAFETY: the CPU has AVX2 and FMA (checked); c_out is a multiple of 16.
                unsafe { job.tiled(avx2::offset::<2, 6>, &x, &w, b * ROW_BLOCK, f) };
            }
            assert!(
                fast == plain_loop(&x, c_in, &w, c_out, &p),
                "{c_in} x {c_out}"
            );
        }
    }

    /// A map of 1300 rows on 700 columns, 27 offsets, with f32 features and weights.
    #[cfg(target_arch = "x86_64")]
    fn tile_case(c_in: usize, c_out: usize) -> (Pairs, Vec<f32>, Vec<f32>) {
        let p = random_pairs(700, 1300, 27, 11, false);
        let x: Vec<f32> = dense(700 * c_in, 3, |v| v as f32);
        let w: Vec<f32> = dense(27 * c_in * c_out, 4, |v| v as f32);
        (p, x, w)
    }

    /// The convolution by the plain one-pair loop, block by block.
    #[cfg(target_arch = "x86_64")]
    fn plain_loop(x: &[f32], c_in: usize, w: &[f32], c_out: usize, p: &Pairs) -> Vec<f32> {
        let job = Conv {
            x,
            c_in,
            w,
            c_out,
            pairs: p,
        };
        let mut plain = vec![0.0f32; p.n_rows * c_out];
        for (b, chunk) in plain.chunks_mut(ROW_BLOCK * c_out).enumerate() {
            let r0 = b * ROW_BLOCK;
            job.direct_dyn(r0, r0 + chunk.len() / c_out, chunk);
        }
        plain
    }

    #[test]
    fn unsorted_maps_are_sorted_stably() {
        let a = random_pairs(300, 400, 9, 11, true);
        assert!(a
            .ptr
            .windows(2)
            .all(|w| a.rows[w[0]..w[1]].windows(2).all(|r| r[0] <= r[1])));
        let x = dense(300 * 3, 1, |v| v);
        let w = dense(9 * 3 * 4, 2, |v| v);
        close(
            &conv(&x, 3, &w, 4, &a).unwrap(),
            &reference(&x, 3, &w, 4, &a),
        );
    }

    #[test]
    fn weight_grad_matches_the_definition() {
        // (5, 12), (1, 16): the rank-1 loop; (32, 64), (7, 48), (20, 128): the GEMM
        for &(c_in, c_out) in &[(5, 12), (1, 16), (32, 64), (7, 48), (20, 128)] {
            let p = random_pairs(100, 2500, 27, 9, false);
            let x = dense(100 * c_in, 1, |v| v);
            let g = dense(2500 * c_out, 2, |v| v);
            let got = weight_grad(&x, c_in, &g, c_out, &p).unwrap();
            for (v, want) in got.iter().zip(grad_reference(&x, c_in, &g, c_out, &p)) {
                assert!((v - want).abs() < 1e-9, "{v} vs {want}");
            }
        }
    }

    /// `gw[k][i][o] = Σ_{pairs q of offset k} x[col_q][i] g[row_q][o]`, as written.
    fn grad_reference(x: &[f64], c_in: usize, g: &[f64], c_out: usize, p: &Pairs) -> Vec<f64> {
        let mut out = vec![0.0; p.volume() * c_in * c_out];
        for k in 0..p.volume() {
            for q in p.ptr[k]..p.ptr[k + 1] {
                let (c, r) = (p.cols[q] as usize, p.rows[q] as usize);
                for i in 0..c_in {
                    for o in 0..c_out {
                        out[(k * c_in + i) * c_out + o] += x[c * c_in + i] * g[r * c_out + o];
                    }
                }
            }
        }
        out
    }

    #[test]
    fn single_precision_weight_grad_matches_the_definition() {
        // f32: (4, 16), (3, 16) the rank-1 loop; the rest register tiles (AVX-512 or AVX2:
        // one, two or four vectors, and remainder rows), or the gathered GEMM on other
        // CPUs, and (9, 12) the GEMM everywhere; against the definition (not the f64
        // kernel, which shares the code)
        let shapes = [
            (4, 16),
            (64, 32),
            (3, 16),
            (16, 128),
            (5, 16),
            (33, 64),
            (13, 8),
        ];
        for &(c_in, c_out) in shapes.iter().chain(&[(7, 24), (9, 12), (14, 48)]) {
            let p = random_pairs(300, 700, 27, 21, false);
            let x = dense(300 * c_in, 1, |v| v);
            let g = dense(700 * c_out, 2, |v| v);
            let got = weight_grad(&f32s(&x), c_in, &f32s(&g), c_out, &p).unwrap();
            close32(&got, &grad_reference(&x, c_in, &g, c_out, &p), 1e-3);
        }
    }

    #[test]
    fn same_result_on_any_thread_count() {
        let p = random_pairs(2000, 3000, 27, 5, false);
        let run = |threads: usize, c: usize| {
            let x = dense(2000 * c, 1, |v| v as f32);
            let w = dense(27 * c * c, 2, |v| v as f32);
            let g = dense(3000 * c, 3, |v| v as f32);
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                (
                    conv(&x, c, &w, c, &p).unwrap(),
                    weight_grad(&x, c, &g, c, &p).unwrap(),
                )
            })
        };
        for c in [16, 64] {
            let one = run(1, c);
            assert_eq!(one, run(3, c));
            assert_eq!(one, run(8, c));
        }
    }

    #[test]
    fn segmented_weight_grad_matches_the_definition_on_any_thread_count() {
        // enough rows for segments (register tiles: partial sums per segment, added in
        // order)
        let (n_cols, n_rows) = (3000, GRAD_SEG_ROWS + 700);
        let p = random_pairs(n_cols, n_rows, 27, 13, false);
        for &(c_in, c_out) in &[(32, 32), (24, 64), (64, 16)] {
            let x = dense(n_cols * c_in, 1, |v| v);
            let g = dense(n_rows * c_out, 2, |v| v);
            let (xf, gf) = (f32s(&x), f32s(&g));
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                pool.install(|| weight_grad(&xf, c_in, &gf, c_out, &p).unwrap())
            };
            let one = run(1);
            close32(&one, &grad_reference(&x, c_in, &g, c_out, &p), 1e-2);
            assert_eq!(one, run(3));
        }
    }

    #[test]
    fn occupancy_conv_and_grad_match_the_definition() {
        // 16 / 32 / 64 channels: rows summed in registers; 5: the general loop
        for c in [16, 32, 64, 5] {
            occupancy_matches_the_definition(c);
        }
    }

    fn occupancy_matches_the_definition(c: usize) {
        let (n, vol): (usize, usize) = (3000, 343);
        let words = vol.div_ceil(64);
        let mut rng = SplitMix64::new(4);
        let mut bits = vec![0u64; n * words];
        for v in 0..n {
            for k in 0..vol {
                if rng.next_u64().is_multiple_of(4) {
                    bits[v * words + k / 64] |= 1 << (k % 64);
                }
            }
        }
        let w = dense(vol * c, 1, |v| v);
        let g = dense(n * c, 2, |v| v);
        let out = occupancy_conv(&bits, words, &w, c).unwrap();
        let gw = occupancy_grad(&bits, words, &g, c, vol).unwrap();
        let set = |v: usize, k: usize| bits[v * words + k / 64] >> (k % 64) & 1 == 1;
        for v in (0..n).step_by(37) {
            for o in 0..c {
                let want: f64 = (0..vol).filter(|&k| set(v, k)).map(|k| w[k * c + o]).sum();
                assert!((out[v * c + o] - want).abs() < 1e-9);
            }
        }
        for k in (0..vol).step_by(7) {
            for o in 0..c {
                let want: f64 = (0..n).filter(|&v| set(v, k)).map(|v| g[v * c + o]).sum();
                assert!((gw[k * c + o] - want).abs() < 1e-9);
            }
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        assert_eq!(
            pool.install(|| occupancy_grad(&bits, words, &g, c, vol).unwrap()),
            gw
        );
        // bits past the last offset, wrong word counts, wrong shapes
        let mut bad = bits.clone();
        bad[words - 1] |= 1 << 63;
        assert!(occupancy_conv(&bad, words, &w, c).is_err());
        assert!(occupancy_conv(&bits, words + 1, &w, c).is_err());
        assert!(occupancy_grad(&bits, words, &g[1..], c, vol).is_err());
        assert!(occupancy_conv(&bits, words, &w, 0).is_err());
    }

    #[test]
    fn bad_input_is_an_error() {
        let ok = random_pairs(10, 10, 3, 1, false);
        let (r, c, ptr) = (ok.rows.clone(), ok.cols.clone(), ok.ptr.clone());
        assert!(Pairs::new(r.clone(), c.clone(), ptr.clone(), 5, 10).is_err()); // row range
        assert!(Pairs::new(r.clone(), c.clone(), ptr.clone(), 10, 5).is_err()); // col range
        assert!(Pairs::new(r.clone(), c[1..].to_vec(), ptr.clone(), 10, 10).is_err());
        assert!(Pairs::new(r.clone(), c.clone(), vec![0, 1], 10, 10).is_err());
        let mut bad = ptr.clone();
        bad.swap(1, 2);
        assert!(Pairs::new(r, c, bad, 10, 10).is_err() || ptr[1] == ptr[2]);
        let x = vec![0.0f32; 10 * 4];
        let w = vec![0.0f32; 3 * 4 * 2];
        assert!(conv(&x, 4, &w, 2, &ok).is_ok());
        assert!(conv(&x[..36], 4, &w, 2, &ok).is_err());
        assert!(conv(&x, 4, &w[..16], 2, &ok).is_err());
        assert!(conv(&x, 0, &[], 2, &ok).is_err());
        assert!(conv(&x, 4, &[], 0, &ok).is_err());
        assert!(weight_grad(&x, 4, &x[..10], 2, &ok).is_err());
    }
}
