//! Space-filling curves on a quantised cube: Morton (z-order) and Hilbert keys.
//!
//! Both map a cell `(x, y, z)` with `bits` bits per axis to a `3 * bits`-bit key; close
//! keys are close cells, which is what makes "sort by key, cut into chunks" give compact
//! windows. Hilbert is the more compact of the two: consecutive keys are always
//! face-adjacent cells, whereas z-order jumps at every octant boundary.

/// Largest number of bits per axis that fits three axes in a `u64` key.
pub const MAX_BITS: u32 = 21;

/// A cube `[origin, origin + side)^3` cut into `2^bits` cells per axis.
#[derive(Debug, Clone, Copy)]
pub struct Grid {
    pub origin: [f64; 3],
    pub side: f64,
    pub bits: u32,
}

impl Grid {
    /// The cell of a point; points outside the cube are clamped onto its faces.
    ///
    /// Written as `floor((x - origin) / side * 2^bits)`, in this order, so that the numpy
    /// reference reproduces it bit for bit.
    #[inline]
    pub fn cell(&self, p: [f64; 3]) -> [u32; 3] {
        let scale = (1u64 << self.bits) as f64;
        let top = (1u64 << self.bits) - 1;
        let mut c = [0u32; 3];
        if self.side > 0.0 {
            for a in 0..3 {
                let q = ((p[a] - self.origin[a]) / self.side * scale).floor();
                c[a] = q.clamp(0.0, top as f64) as u32;
            }
        }
        c
    }
}

/// Spreads the low 21 bits of `v` so that bit `i` lands on bit `3 i`.
#[inline]
fn spread3(v: u32) -> u64 {
    let mut x = (v as u64) & 0x1f_ffff;
    x = (x | (x << 32)) & 0x001f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x001f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// Bit interleave with x the most significant axis of every triple.
#[inline]
pub fn morton(c: [u32; 3]) -> u64 {
    (spread3(c[0]) << 2) | (spread3(c[1]) << 1) | spread3(c[2])
}

/// Hilbert index of a cell (Skilling, "Programming the Hilbert curve", AIP Conf. Proc.
/// 707, 2004: axes to transpose, then the transpose interleaved like a Morton key).
#[inline]
pub fn hilbert(c: [u32; 3], bits: u32) -> u64 {
    debug_assert!((1..=MAX_BITS).contains(&bits));
    let mut x = c;
    let m = 1u32 << (bits - 1);
    // Inverse undo, branch-free: the bit tested is random for real clouds, and a
    // mispredicted branch per level and axis would dominate the cost.
    let mut q = m;
    while q > 1 {
        let p = q - 1;
        for i in 0..3 {
            let set = 0u32.wrapping_sub((x[i] & q != 0) as u32); // all ones if the bit is set
            let t = (x[0] ^ x[i]) & p & !set;
            x[0] ^= (p & set) | t;
            x[i] ^= t;
        }
        q >>= 1;
    }
    // Gray encode.
    x[1] ^= x[0];
    x[2] ^= x[1];
    let mut t = 0;
    let mut q = m;
    while q > 1 {
        t ^= (q - 1) & 0u32.wrapping_sub((x[2] & q != 0) as u32);
        q >>= 1;
    }
    for v in &mut x {
        *v ^= t;
    }
    morton(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_cells(bits: u32) -> Vec<[u32; 3]> {
        let n = 1u32 << bits;
        let mut v = Vec::new();
        for x in 0..n {
            for y in 0..n {
                for z in 0..n {
                    v.push([x, y, z]);
                }
            }
        }
        v
    }

    #[test]
    fn morton_interleaves_bits() {
        assert_eq!(morton([1, 0, 0]), 0b100);
        assert_eq!(morton([0, 1, 0]), 0b010);
        assert_eq!(morton([0, 0, 1]), 0b001);
        assert_eq!(morton([2, 0, 1]), 0b100_001);
        let top = (1u32 << 21) - 1;
        assert_eq!(morton([top, top, top]), (1u64 << 63) - 1);
    }

    #[test]
    fn hilbert_is_a_bijection_with_unit_steps() {
        for bits in 1..=4 {
            let mut cells = all_cells(bits);
            cells.sort_by_key(|&c| hilbert(c, bits));
            let keys: Vec<u64> = cells.iter().map(|&c| hilbert(c, bits)).collect();
            let expect: Vec<u64> = (0..keys.len() as u64).collect();
            assert_eq!(keys, expect, "bits {bits}: keys are not 0..8^bits");
            for w in cells.windows(2) {
                let d: u32 = (0..3).map(|a| w[0][a].abs_diff(w[1][a])).sum();
                assert_eq!(
                    d, 1,
                    "bits {bits}: {:?} -> {:?} is not a unit step",
                    w[0], w[1]
                );
            }
        }
    }

    #[test]
    fn grid_cells_clamp_and_handle_flat_input() {
        let g = Grid {
            origin: [0.0; 3],
            side: 1.0,
            bits: 2,
        };
        assert_eq!(g.cell([0.0, 0.49, 1.0]), [0, 1, 3]);
        assert_eq!(g.cell([-5.0, 0.99, 7.0]), [0, 3, 3]);
        let flat = Grid {
            origin: [0.0; 3],
            side: 0.0,
            bits: 21,
        };
        assert_eq!(flat.cell([3.0, 3.0, 3.0]), [0, 0, 0]);
    }
}
