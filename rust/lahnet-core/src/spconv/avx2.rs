//! The f32 register tiles of [`super`] in AVX2 registers ([`super::tiles`] with 8-lane
//! vectors): the convolution for widths that are multiples of 16, the weight gradient of
//! layers up to 64 output columns.
//!
//! The convolution runs `P = 6` pairs by `V = 2` vectors, the weight gradient `R = 6`
//! input channels by `V = 2` vectors (12 channels by one vector for widths that are not a
//! multiple of 16): 12 accumulators, `V` loads and one broadcast, 15 of the 16 registers.
//! Tiles of 3 x 4 vectors spill the 17th and ran about 1.5x slower than the portable code.
//! The convolution replaces both the compiler-vectorised loop of the narrow layers and the
//! gathered GEMM of the wide ones. Wider weight gradients keep `matrixmultiply`: there the
//! tiles won on some layers and lost on others.

// Register tiles are indexed as arrays of vectors: the loops over them stay explicit.
#![allow(clippy::needless_range_loop)]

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

register_tiles!(
    "avx2,fma",
    8,
    __m256,
    _mm256_loadu_ps,
    _mm256_set1_ps,
    _mm256_fmadd_ps,
    _mm256_storeu_ps
);
