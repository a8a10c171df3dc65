//! Locality-sensitive hashes of 3D points.
//!
//! * [`CrossPolytope`]: the paper's hash (eqs. 2–3), `argmax(cat(P S_r, -P S_r))` over
//!   `m` bins for each of `l` rounds, then a vote.
//! * [`RandomFrame`]: a seeded random rotation and shift, the p-stable LSH family
//!   (Datar et al. 2004) with three orthogonal projections; quantising the rotated
//!   coordinates and ordering the cells along a Hilbert curve gives compact windows.

use crate::error::{invalid, Result};
use crate::rng::SplitMix64;

/// Most bins a cross-polytope hash may use (the voted bin must fit a sort key with a
/// coordinate tie-break).
pub const MAX_BINS: usize = 1 << 16;

/// Most rounds a cross-polytope hash may vote over (the paper uses 1 to 6).
pub const MAX_ROUNDS: usize = 64;

/// The paper's cross-polytope LSH with `rounds` independent Gaussian projections.
#[derive(Debug, Clone)]
pub struct CrossPolytope {
    rounds: usize,
    half: usize,
    /// `S` in the paper's layout `(3, l, m/2)`, row-major. Single precision: a hash only
    /// needs the argmax, and eight lanes of f32 fit a vector register.
    s: Vec<f32>,
}

/// Points hashed together, one per SIMD lane (the AVX2 width).
pub const LANES: usize = 8;

impl CrossPolytope {
    /// Draws `S ~ N(0, 1)^(3 x rounds x bins/2)` from `seed`.
    pub fn new(bins: usize, rounds: usize, seed: u64) -> Result<Self> {
        check_bins_rounds(bins, rounds)?;
        let half = bins / 2;
        let s = SplitMix64::new(seed)
            .normals(3 * rounds * half)
            .into_iter()
            .map(|v| v as f32)
            .collect();
        Ok(Self { rounds, half, s })
    }

    pub fn bins(&self) -> usize {
        2 * self.half
    }

    pub fn rounds(&self) -> usize {
        self.rounds
    }

    /// `S` as `(3, rounds, bins/2)` row-major.
    pub fn projections(&self) -> &[f32] {
        &self.s
    }

    #[inline(always)]
    fn row(&self, axis: usize, round: usize) -> &[f32] {
        let start = (axis * self.rounds + round) * self.half;
        &self.s[start..start + self.half]
    }

    /// Bin of a centred point in one round: the first index of the maximum of
    /// `cat(v, -v)` with `v = c S_r` (numpy's `argmax` convention). The first index of
    /// the maximum of `-v` is the first index of the minimum of `v`.
    pub fn hash_round(&self, c: [f32; 3], round: usize) -> u32 {
        let lanes = self.hash_round_lanes(&[[c[0]; LANES], [c[1]; LANES], [c[2]; LANES]], round);
        lanes[0]
    }

    /// [`Self::hash_round`] for `LANES` points at once (`c[axis][lane]`), written as
    /// selects over fixed-size arrays so that the compiler vectorises across points.
    #[inline(always)]
    pub fn hash_round_lanes<const L: usize>(&self, c: &[[f32; L]; 3], round: usize) -> [u32; L] {
        let (sx, sy, sz) = (self.row(0, round), self.row(1, round), self.row(2, round));
        let mut max_v = [f32::NEG_INFINITY; L];
        let mut min_v = [f32::INFINITY; L];
        let mut arg_max = [0u32; L];
        let mut arg_min = [0u32; L];
        for j in 0..self.half {
            let (a, b, d) = (sx[j], sy[j], sz[j]);
            for k in 0..L {
                let v = c[0][k] * a + c[1][k] * b + c[2][k] * d;
                let up = v > max_v[k];
                max_v[k] = if up { v } else { max_v[k] };
                arg_max[k] = if up { j as u32 } else { arg_max[k] };
                let down = v < min_v[k];
                min_v[k] = if down { v } else { min_v[k] };
                arg_min[k] = if down { j as u32 } else { arg_min[k] };
            }
        }
        // The positive half comes first in cat(v, -v), so it wins ties.
        std::array::from_fn(|k| {
            if max_v[k] >= -min_v[k] {
                arg_max[k]
            } else {
                self.half as u32 + arg_min[k]
            }
        })
    }

    /// Voted bins of `LANES` centred points over all rounds (see [`vote`]).
    #[inline(always)]
    pub fn hash_lanes<const L: usize>(&self, c: &[[f32; L]; 3]) -> [u32; L] {
        let mut per_round = [[0u32; L]; MAX_ROUNDS];
        for (r, slot) in per_round.iter_mut().enumerate().take(self.rounds) {
            *slot = self.hash_round_lanes(c, r);
        }
        let mut h = [0u32; MAX_ROUNDS];
        std::array::from_fn(|k| {
            for r in 0..self.rounds {
                h[r] = per_round[r][k];
            }
            vote(&mut h[..self.rounds])
        })
    }

    /// Voted bins of centred points `c`, written to `out`; uses AVX2 when the CPU has it
    /// (the arithmetic is the same IEEE single precision on every path, so are the bins).
    /// An AVX-512 path with 16 lanes measured slower here.
    pub fn hash_centred(&self, c: &[[f32; 3]], out: &mut [u32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { self.hash_centred_avx2(c, out) };
            }
        }
        self.hash_centred_portable::<LANES>(c, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn hash_centred_avx2(&self, c: &[[f32; 3]], out: &mut [u32]) {
        self.hash_centred_portable::<LANES>(c, out)
    }

    #[inline(always)]
    fn hash_centred_portable<const L: usize>(&self, c: &[[f32; 3]], out: &mut [u32]) {
        for (pts, out) in c.chunks(L).zip(out.chunks_mut(L)) {
            let lanes: [[f32; L]; 3] =
                std::array::from_fn(|a| std::array::from_fn(|k| pts.get(k).map_or(0.0, |p| p[a])));
            let h = self.hash_lanes(&lanes);
            out.copy_from_slice(&h[..out.len()]);
        }
    }

    /// [`Self::hash_centred`] on the portable path only (for tests of the dispatch).
    pub fn hash_centred_scalar(&self, c: &[[f32; 3]], out: &mut [u32]) {
        self.hash_centred_portable::<1>(c, out)
    }
}

/// Mode of the per-round bins; a tie between equally frequent bins goes to the smallest
/// bin index (the convention of `scipy.stats.mode`). Reorders `h`.
pub fn vote(h: &mut [u32]) -> u32 {
    h.sort_unstable();
    let (mut best, mut best_count) = (h[0], 0);
    let mut i = 0;
    while i < h.len() {
        let mut j = i;
        while j < h.len() && h[j] == h[i] {
            j += 1;
        }
        if j - i > best_count {
            best = h[i];
            best_count = j - i;
        }
        i = j;
    }
    best
}

pub(crate) fn check_bins_rounds(bins: usize, rounds: usize) -> Result<()> {
    if bins < 2 || !bins.is_multiple_of(2) {
        return invalid(format!("bins must be even and >= 2, got {bins}"));
    }
    if bins > MAX_BINS {
        return invalid(format!("bins must be at most {MAX_BINS}, got {bins}"));
    }
    if !(1..=MAX_ROUNDS).contains(&rounds) {
        return invalid(format!("rounds must be in [1, {MAX_ROUNDS}], got {rounds}"));
    }
    Ok(())
}

/// A seeded rigid frame: rotation `r` (rows orthonormal, det +1) and a shift in `[0, 1)^3`
/// (in units of the cloud's extent) that moves the curve's cell boundaries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomFrame {
    pub rotation: [[f64; 3]; 3],
    pub shift: [f64; 3],
}

impl RandomFrame {
    /// Gram–Schmidt on two Gaussian vectors, the third row their cross product.
    pub fn new(seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let g = rng.normals(6);
        let a = normalise([g[0], g[1], g[2]]);
        let b = [g[3], g[4], g[5]];
        let d = dot(a, b);
        let b = normalise([b[0] - d * a[0], b[1] - d * a[1], b[2] - d * a[2]]);
        let c = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        let shift = [rng.uniform(), rng.uniform(), rng.uniform()];
        Self {
            rotation: [a, b, c],
            shift,
        }
    }

    /// `R p`, summed left to right (the numpy reference does the same).
    #[inline]
    pub fn rotate(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2],
        ]
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalise(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vote_takes_mode_and_smallest_on_ties() {
        assert_eq!(vote(&mut [5, 3, 5, 1]), 5);
        assert_eq!(vote(&mut [9, 3, 7, 4]), 3);
        assert_eq!(vote(&mut [2, 8, 8, 2]), 2);
        assert_eq!(vote(&mut [6]), 6);
    }

    #[test]
    fn hash_round_matches_explicit_argmax() {
        let cp = CrossPolytope::new(8, 3, 11).unwrap();
        let mut rng = SplitMix64::new(3);
        for _ in 0..500 {
            let c = [0, 1, 2].map(|_| (rng.uniform() - 0.5) as f32);
            for r in 0..3 {
                let s = cp.projections();
                let proj: Vec<f32> = (0..4)
                    .map(|j| {
                        c[0] * s[r * 4 + j] + c[1] * s[12 + r * 4 + j] + c[2] * s[24 + r * 4 + j]
                    })
                    .collect();
                let full: Vec<f32> = proj
                    .iter()
                    .copied()
                    .chain(proj.iter().map(|x| -x))
                    .collect();
                let arg = (0..8).fold(0, |b, j| if full[j] > full[b] { j } else { b });
                assert_eq!(cp.hash_round(c, r), arg as u32);
            }
        }
    }

    #[test]
    fn lanes_match_single_points() {
        let cp = CrossPolytope::new(64, 4, 2).unwrap();
        let mut rng = SplitMix64::new(9);
        let c: [[f32; LANES]; 3] =
            std::array::from_fn(|_| std::array::from_fn(|_| rng.uniform() as f32 - 0.5));
        let voted = cp.hash_lanes(&c);
        for k in 0..LANES {
            let mut h: Vec<u32> = (0..4)
                .map(|r| cp.hash_round([c[0][k], c[1][k], c[2][k]], r))
                .collect();
            assert_eq!(voted[k], vote(&mut h));
        }
    }

    #[test]
    fn every_simd_path_gives_the_same_bins() {
        let cp = CrossPolytope::new(64, 4, 5).unwrap();
        let mut rng = SplitMix64::new(4);
        let c: Vec<[f32; 3]> = (0..1001)
            .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 - 0.5))
            .collect();
        let (mut fast, mut slow) = (vec![0; c.len()], vec![0; c.len()]);
        cp.hash_centred(&c, &mut fast);
        cp.hash_centred_scalar(&c, &mut slow);
        assert_eq!(fast, slow);
    }

    #[test]
    fn parameters_are_validated() {
        assert!(CrossPolytope::new(7, 4, 0).is_err());
        assert!(CrossPolytope::new(0, 4, 0).is_err());
        assert!(CrossPolytope::new(64, 0, 0).is_err());
        assert!(CrossPolytope::new(64, 65, 0).is_err());
        assert!(CrossPolytope::new(1 << 17, 1, 0).is_err());
    }

    #[test]
    fn random_frame_is_a_rotation() {
        for seed in 0..20 {
            let f = RandomFrame::new(seed);
            let r = f.rotation;
            for i in 0..3 {
                for j in 0..3 {
                    let expect = if i == j { 1.0 } else { 0.0 };
                    assert!((dot(r[i], r[j]) - expect).abs() < 1e-12);
                }
            }
            let det = dot(
                r[0],
                [
                    r[1][1] * r[2][2] - r[1][2] * r[2][1],
                    r[1][2] * r[2][0] - r[1][0] * r[2][2],
                    r[1][0] * r[2][1] - r[1][1] * r[2][0],
                ],
            );
            assert!((det - 1.0).abs() < 1e-12);
            assert!(f.shift.iter().all(|s| (0.0..1.0).contains(s)));
        }
    }
}
