//! The register-tile kernels of [`super`], written once for every vector width: the
//! `avx2` and `avx512` modules instantiate them with their intrinsics.
//!
//! `register_tiles!(feature, lanes, vector type, load, splat, fma, store)` defines in the
//! calling module:
//! - `offset::<V, P>`: the convolution of one offset's pairs, `P` pairs by `V` vectors of
//!   output columns in registers, each weight vector loaded once for the `P` pairs. Every
//!   output sums its terms as the portable loop does (input channels ascending, one fused
//!   multiply-add each), so the results are bit for bit the same.
//! - `grad_offset::<V, R>`: the weight gradient of one offset's pairs, chunks of
//!   [`super::TILE_CHUNK`] pairs gathered, then every `R x V`-vector tile of `gw` in
//!   registers over the chunk. Sums in a fixed order (chunks in pair order, pairs in order
//!   within a chunk), independent of the thread count.

macro_rules! register_tiles {
    ($feature:literal, $lanes:literal, $vec:ty, $load:ident, $splat:ident, $fma:ident, $store:ident) => {
        /// `out[rows[q] - r0] += x[cols[q]] · wk` for the pairs of one offset (rows
        /// sorted), `x` (n_cols, c_in), `wk` (c_in, c_out), `out` the block's rows
        /// (.., c_out); c_out a multiple of `lanes · V`.
        ///
        /// # Safety
        /// The CPU must have the module's features; every row and column must lie inside
        /// `out` and `x`.
        #[target_feature(enable = $feature)]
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
            debug_assert!(wk.len() == c_in * c_out && c_out.is_multiple_of($lanes * V));
            let (xp, op) = (x.as_ptr(), out.as_mut_ptr());
            for t in (0..c_out).step_by($lanes * V) {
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

        /// `P` output tiles of `lanes · V` columns (distinct rows `dst`) += their input
        /// rows (starting at `xs`) times the weight columns at `w` (row stride `c_out`).
        #[inline]
        #[target_feature(enable = $feature)]
        unsafe fn tile<const V: usize, const P: usize>(
            x: *const f32,
            xs: [usize; P],
            c_in: usize,
            w: *const f32,
            c_out: usize,
            dst: [*mut f32; P],
        ) {
            let mut acc: [[$vec; V]; P] =
                std::array::from_fn(|i| std::array::from_fn(|v| $load(dst[i].add($lanes * v))));
            for c in 0..c_in {
                let wr = w.add(c * c_out);
                let wv: [$vec; V] = std::array::from_fn(|v| $load(wr.add($lanes * v)));
                for i in 0..P {
                    let a = $splat(*x.add(xs[i] + c));
                    for v in 0..V {
                        acc[i][v] = $fma(wv[v], a, acc[i][v]);
                    }
                }
            }
            for i in 0..P {
                for v in 0..V {
                    $store(dst[i].add($lanes * v), acc[i][v]);
                }
            }
        }

        /// `gw += Σ_q x[cols[q]]ᵀ · g[rows[q]]` over one offset's pairs, `gw` (c_in, c_out).
        ///
        /// # Safety
        /// The CPU must have the module's features; every row and column must lie inside
        /// `g` and `x`; `c_out` a multiple of `lanes · V`.
        #[target_feature(enable = $feature)]
        #[allow(clippy::too_many_arguments)]
        pub(super) unsafe fn grad_offset<const V: usize, const R: usize>(
            x: &[f32],
            c_in: usize,
            g: &[f32],
            c_out: usize,
            cols: &[u32],
            rows: &[u32],
            gw: &mut [f32],
            scratch: &mut super::Scratch,
        ) {
            debug_assert!(gw.len() == c_in * c_out && c_out.is_multiple_of($lanes * V));
            let out = gw.as_mut_ptr();
            let chunk = super::TILE_CHUNK;
            for (cc, rc) in cols.chunks(chunk).zip(rows.chunks(chunk)) {
                let (xp, gp) = scratch.gather(x, c_in, g, c_out, cc, rc);
                let m = cc.len();
                for t in (0..c_out).step_by($lanes * V) {
                    let mut i = 0;
                    while i + R <= c_in {
                        let dst = out.add(i * c_out + t);
                        grad_tile::<V, R>(xp, c_in, gp.add(t), c_out, m, i, dst);
                        i += R;
                    }
                    for i in i..c_in {
                        let dst = out.add(i * c_out + t);
                        grad_tile::<V, 1>(xp, c_in, gp.add(t), c_out, m, i, dst);
                    }
                }
            }
        }

        /// Rows `i..i + R` by `lanes · V` columns of `gw` (at `dst`, row stride `c_out`)
        /// += the chunk's `m` pairs (gradient columns from `g`, row stride `c_out`).
        #[inline]
        #[target_feature(enable = $feature)]
        unsafe fn grad_tile<const V: usize, const R: usize>(
            xb: *const f32,
            c_in: usize,
            g: *const f32,
            c_out: usize,
            m: usize,
            i: usize,
            dst: *mut f32,
        ) {
            let mut acc: [[$vec; V]; R] = std::array::from_fn(|r| {
                std::array::from_fn(|v| $load(dst.add(r * c_out + $lanes * v)))
            });
            for j in 0..m {
                let gr = g.add(j * c_out);
                let gv: [$vec; V] = std::array::from_fn(|v| $load(gr.add($lanes * v)));
                let xr = xb.add(j * c_in + i);
                for r in 0..R {
                    let a = $splat(*xr.add(r));
                    for v in 0..V {
                        acc[r][v] = $fma(gv[v], a, acc[r][v]);
                    }
                }
            }
            for r in 0..R {
                for v in 0..V {
                    $store(dst.add(r * c_out + $lanes * v), acc[r][v]);
                }
            }
        }
    };
}
