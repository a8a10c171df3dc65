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
    /// Cells per metre, `2^bits / side` (0 for a degenerate cube).
    #[inline]
    pub fn scale(&self) -> f64 {
        if self.side > 0.0 {
            (1u64 << self.bits) as f64 / self.side
        } else {
            0.0
        }
    }

    /// The cell of a point; points outside the cube are clamped onto its faces.
    ///
    /// Written as `floor((x - origin) * scale)`, in this order, so that the numpy
    /// reference reproduces it bit for bit.
    #[inline]
    pub fn cell(&self, p: [f64; 3]) -> [u32; 3] {
        self.cell_scaled(p, self.scale())
    }

    /// [`Self::cell`] with `scale` computed once by the caller.
    #[inline]
    pub fn cell_scaled(&self, p: [f64; 3], scale: f64) -> [u32; 3] {
        let top = (1i64 << self.bits) - 1;
        // `as i64` truncates toward zero (and saturates); after the clamp that equals
        // floor-then-clamp for every finite value, without a libm `floor` call.
        std::array::from_fn(|a| (((p[a] - self.origin[a]) * scale) as i64).clamp(0, top) as u32)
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

/// Hilbert index of a cell: the curve of Skilling, "Programming the Hilbert curve" (AIP
/// Conf. Proc. 707, 2004), evaluated with a state machine (see [`HilbertCurve`]).
#[inline]
pub fn hilbert(c: [u32; 3], bits: u32) -> u64 {
    HilbertCurve::new(bits).index(c)
}

/// Skilling's bitwise algorithm (axes to transpose, then the transpose interleaved like a
/// Morton key): the definition of the curve, from which the state tables are derived.
fn hilbert_skilling(c: [u32; 3], bits: u32) -> u64 {
    let mut x = c;
    let m = 1u32 << (bits - 1);
    let mut q = m;
    while q > 1 {
        let p = q - 1;
        for i in 0..3 {
            if x[i] & q != 0 {
                x[0] ^= p;
            } else {
                let t = (x[0] ^ x[i]) & p;
                x[0] ^= t;
                x[i] ^= t;
            }
        }
        q >>= 1;
    }
    x[1] ^= x[0];
    x[2] ^= x[1];
    let mut t = 0;
    let mut q = m;
    while q > 1 {
        if x[2] & q != 0 {
            t ^= q - 1;
        }
        q >>= 1;
    }
    morton(x.map(|v| v ^ t))
}

/// The Hilbert curve at `bits` bits per axis as a finite-state machine.
///
/// The curve is self-similar: inside octant `o` of a curve in orientation `T` (one of the
/// 48 symmetries of the cube) runs the same curve in orientation `T_{T o} ∘ T`. So one
/// table lookup per level (3 bits of the Morton key in, 3 bits of the Hilbert key and
/// the next orientation out) replaces Skilling's ~20 bit operations per level. The tables
/// are derived from [`hilbert_skilling`] once, and tests check both agree exactly.
#[derive(Clone, Copy)]
pub struct HilbertCurve {
    bits: u32,
    start: u8,
    tables: &'static Tables,
}

struct Tables {
    /// `step[state][octant] = next_state << 3 | digit`.
    step: [[u16; 8]; 48],
    /// Two levels at once: `step2[state][octant pair] = next_state << 6 | two digits`
    /// (halves the chain of dependent lookups).
    step2: [[u16; 64]; 48],
    /// Orientation of the top level for each number of bits.
    start: [u8; MAX_BITS as usize + 1],
}

impl HilbertCurve {
    pub fn new(bits: u32) -> Self {
        assert!(
            (1..=MAX_BITS).contains(&bits),
            "Hilbert curve bits must be in 1..=21"
        );
        let tables = tables();
        Self {
            bits,
            start: tables.start[bits as usize],
            tables,
        }
    }

    #[inline]
    pub fn index(&self, c: [u32; 3]) -> u64 {
        let m = morton(c);
        let mut state = self.start as usize;
        let mut out = 0u64;
        let mut level = self.bits;
        if level % 2 == 1 {
            level -= 1;
            let e = self.tables.step[state][((m >> (3 * level)) & 7) as usize];
            out = (e & 7) as u64;
            state = (e >> 3) as usize;
        }
        while level > 0 {
            level -= 2;
            let e = self.tables.step2[state][((m >> (3 * level)) & 63) as usize];
            out = (out << 6) | (e & 63) as u64;
            state = (e >> 6) as usize;
        }
        out
    }
}

/// The 48 cube symmetries acting on octants (bit 2 = x, 1 = y, 0 = z): `act[t][o]`.
fn symmetries() -> Vec<[u8; 8]> {
    const PERMS: [[usize; 3]; 6] = [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ];
    let mut out = Vec::with_capacity(48);
    for perm in PERMS {
        for flip in 0..8u8 {
            out.push(std::array::from_fn(|o| {
                let bit = |axis: usize| (o as u8 >> (2 - axis)) & 1;
                (0..3).fold(0, |acc, a| {
                    acc | ((bit(perm[a]) ^ ((flip >> (2 - a)) & 1)) << (2 - a))
                })
            }));
        }
    }
    out
}

fn octant_cell(o: usize) -> [u32; 3] {
    [(o >> 2) as u32 & 1, (o >> 1) as u32 & 1, o as u32 & 1]
}

fn tables() -> &'static Tables {
    static TABLES: std::sync::OnceLock<Tables> = std::sync::OnceLock::new();
    TABLES.get_or_init(derive_tables)
}

fn derive_tables() -> Tables {
    let act = symmetries();
    let find = |map: &dyn Fn(usize) -> u8| -> usize {
        (0..48)
            .find(|&t| (0..8).all(|o| act[t][o] == map(o)))
            .expect("a cube symmetry")
    };
    let compose = |a: usize, b: usize| find(&|o| act[a][act[b][o] as usize]); // b, then a
    let inverse = |a: usize| (0..48).find(|&b| compose(a, b) == 0).expect("an inverse");
    let base: [u8; 8] = std::array::from_fn(|o| hilbert_skilling(octant_cell(o), 1) as u8);
    // The orientation T with base[T o] == f(o) for every octant.
    let orientation = |f: &dyn Fn(usize) -> u8| -> usize {
        (0..48)
            .find(|&t| (0..8).all(|o| base[act[t][o] as usize] == f(o)))
            .expect("an orientation")
    };
    let top = |bits: u32| {
        orientation(&|o| {
            let c = octant_cell(o).map(|v| v << (bits - 1));
            (hilbert_skilling(c, bits) >> (3 * (bits - 1))) as u8
        })
    };
    // Sub-curve orientations from the 2-bit curve: U_o = T_{T0 o} ∘ T0.
    let t0 = top(2);
    let t0_inv = inverse(t0);
    let mut sub = [0usize; 8]; // T_{o'} indexed by the oriented octant o'
    for o in 0..8 {
        let oc = octant_cell(o);
        let u = orientation(&|s| {
            let sc = octant_cell(s);
            (hilbert_skilling(std::array::from_fn(|a| oc[a] * 2 + sc[a]), 2) & 7) as u8
        });
        sub[act[t0][o] as usize] = compose(u, t0_inv);
    }
    let mut step = [[0u16; 8]; 48];
    for (t, row) in step.iter_mut().enumerate() {
        for (o, e) in row.iter_mut().enumerate() {
            let local = act[t][o] as usize;
            *e = ((compose(sub[local], t) as u16) << 3) | base[local] as u16;
        }
    }
    let mut step2 = [[0u16; 64]; 48];
    for (t, row) in step2.iter_mut().enumerate() {
        for (o, e) in row.iter_mut().enumerate() {
            let first = step[t][o >> 3];
            let second = step[(first >> 3) as usize][o & 7];
            *e = ((second >> 3) << 6) | ((first & 7) << 3) | (second & 7);
        }
    }
    let mut start = [0u8; MAX_BITS as usize + 1];
    for bits in 1..=MAX_BITS {
        start[bits as usize] = top(bits) as u8;
    }
    Tables { step, step2, start }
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
    fn state_machine_equals_skilling() {
        for bits in 1..=5 {
            for c in all_cells(bits) {
                assert_eq!(
                    hilbert(c, bits),
                    hilbert_skilling(c, bits),
                    "{c:?} at {bits} bits"
                );
            }
        }
        let mut rng = crate::rng::SplitMix64::new(5);
        for bits in 6..=MAX_BITS {
            for _ in 0..2000 {
                let c = [0, 1, 2].map(|_| (rng.next_u64() as u32) & ((1 << bits) - 1));
                assert_eq!(
                    hilbert(c, bits),
                    hilbert_skilling(c, bits),
                    "{c:?} at {bits} bits"
                );
            }
        }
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
