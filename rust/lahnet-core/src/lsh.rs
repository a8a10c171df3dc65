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

/// The paper's cross-polytope LSH with `rounds` independent Gaussian projections.
#[derive(Debug, Clone)]
pub struct CrossPolytope {
    rounds: usize,
    half: usize,
    /// `S` in the paper's layout `(3, l, m/2)`, row-major.
    s: Vec<f64>,
}

impl CrossPolytope {
    /// Draws `S ~ N(0, 1)^(3 x rounds x bins/2)` from `seed`.
    pub fn new(bins: usize, rounds: usize, seed: u64) -> Result<Self> {
        check_bins_rounds(bins, rounds)?;
        let half = bins / 2;
        let s = SplitMix64::new(seed).normals(3 * rounds * half);
        Ok(Self { rounds, half, s })
    }

    pub fn bins(&self) -> usize {
        2 * self.half
    }

    pub fn rounds(&self) -> usize {
        self.rounds
    }

    /// `S` as `(3, rounds, bins/2)` row-major.
    pub fn projections(&self) -> &[f64] {
        &self.s
    }

    #[inline]
    fn row(&self, axis: usize, round: usize) -> &[f64] {
        let start = (axis * self.rounds + round) * self.half;
        &self.s[start..start + self.half]
    }

    /// Bin of a centred point in one round: the first index of the maximum of
    /// `cat(v, -v)` with `v = c S_r` (numpy's `argmax` convention).
    pub fn hash_round(&self, c: [f64; 3], round: usize, v: &mut [f64]) -> u32 {
        let (sx, sy, sz) = (self.row(0, round), self.row(1, round), self.row(2, round));
        for j in 0..self.half {
            v[j] = c[0] * sx[j] + c[1] * sy[j] + c[2] * sz[j];
        }
        let (mut best_pos, mut arg_pos) = (f64::NEG_INFINITY, 0);
        let (mut best_neg, mut arg_neg) = (f64::NEG_INFINITY, 0);
        for (j, &x) in v[..self.half].iter().enumerate() {
            if x > best_pos {
                best_pos = x;
                arg_pos = j;
            }
            if -x > best_neg {
                best_neg = -x;
                arg_neg = j;
            }
        }
        // The positive half comes first in cat(v, -v), so it wins ties.
        if best_pos >= best_neg {
            arg_pos as u32
        } else {
            (self.half + arg_neg) as u32
        }
    }

    /// Voted bin over all rounds (see [`vote`]); `v` and `h` are scratch buffers of
    /// lengths `bins/2` and `rounds`.
    pub fn hash(&self, c: [f64; 3], v: &mut [f64], h: &mut [u32]) -> u32 {
        for (r, slot) in h.iter_mut().enumerate().take(self.rounds) {
            *slot = self.hash_round(c, r, v);
        }
        vote(&mut h[..self.rounds])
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
    if bins < 2 || bins % 2 != 0 {
        return invalid(format!("bins must be even and >= 2, got {bins}"));
    }
    if bins > MAX_BINS {
        return invalid(format!("bins must be at most {MAX_BINS}, got {bins}"));
    }
    if rounds < 1 {
        return invalid(format!("rounds must be >= 1, got {rounds}"));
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
        let mut v = vec![0.0; 4];
        let mut rng = SplitMix64::new(3);
        for _ in 0..500 {
            let c = [
                rng.uniform() - 0.5,
                rng.uniform() - 0.5,
                rng.uniform() - 0.5,
            ];
            for r in 0..3 {
                let s = cp.projections();
                let proj: Vec<f64> = (0..4)
                    .map(|j| {
                        c[0] * s[r * 4 + j] + c[1] * s[12 + r * 4 + j] + c[2] * s[24 + r * 4 + j]
                    })
                    .collect();
                let full: Vec<f64> = proj
                    .iter()
                    .copied()
                    .chain(proj.iter().map(|x| -x))
                    .collect();
                let arg = (0..8).fold(0, |b, j| if full[j] > full[b] { j } else { b });
                assert_eq!(cp.hash_round(c, r, &mut v), arg as u32);
            }
        }
    }

    #[test]
    fn parameters_are_validated() {
        assert!(CrossPolytope::new(7, 4, 0).is_err());
        assert!(CrossPolytope::new(0, 4, 0).is_err());
        assert!(CrossPolytope::new(64, 0, 0).is_err());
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
