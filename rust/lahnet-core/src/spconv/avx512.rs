//! The f32 register tiles of [`super`] in AVX-512 registers ([`super::tiles`] with
//! 16-lane vectors): the convolution's direct loop and the weight gradient.
//!
//! Under AVX2 the compiler vectorises the portable loop well, but the same loop compiled
//! for 512-bit registers does not keep its tiles in registers. Here `P x V` accumulators
//! take 16 of the 32 registers.

// Register tiles are indexed as arrays of vectors: the loops over them stay explicit.
#![allow(clippy::needless_range_loop)]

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

register_tiles!(
    "avx512f",
    16,
    __m512,
    _mm512_loadu_ps,
    _mm512_set1_ps,
    _mm512_fmadd_ps,
    _mm512_storeu_ps
);
