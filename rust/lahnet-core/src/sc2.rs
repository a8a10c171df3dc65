//! Spatial-compatibility estimation in the manner of SC²-PCR (Chen et al., CVPR 2022).
//!
//! Two correspondences `i, j` are compatible when a rigid motion can map both: their source
//! and target edge lengths agree, `| |p_i - p_j| - |q_i - q_j| | < compat_distance`. Inliers
//! are all compatible with each other, outliers rarely, so inliers form a dense cluster of
//! the compatibility graph. The estimator:
//! 1. the first-order compatibility `C` (a bit matrix, `K^2 / 8` bytes: 12.5 MB at K = 10^4;
//!    no dense float matrix is ever built), `C_ii = 0`;
//! 2. a spectral score: the leading eigenvector of `C` by power iteration;
//! 3. seeds: correspondences whose score is the largest within `nms_radius` (source space),
//!    best first, at most `seed_ratio * K`;
//! 4. per seed `s`, a two-stage consensus set: `s` and the `k1 - 1` correspondences with the
//!    largest second-order compatibility `SC2[s, j] = C_sj * |{m : C_sm and C_mj}|` (popcounts
//!    of bit rows), then `s` and the `k2 - 1` members with the largest second-order
//!    compatibility inside the first set;
//! 5. a weighted Kabsch fit per set (weights: leading eigenvector of the set's soft
//!    compatibility `max(0, 1 - d^2 / compat_distance^2)`), every hypothesis scored by its
//!    inlier count over all K under `distance`, the best refit on its inliers.
//!
//! Ties are broken by index everywhere and every parallel step writes per-index results, so
//! the output does not depend on the number of threads. No random choice is made.

use crate::error::{invalid, Error, Result};
use crate::points::Point;
pub use crate::ransac::Refit;
use crate::ransac::{check_correspondences, failure, finish, Pairs, RansacResult};
use crate::se3::{kabsch_weighted, Rigid};
use nalgebra::Vector3;
use rayon::prelude::*;
use std::collections::HashMap;

/// Largest K accepted: the bit matrix of 40 000 correspondences is 200 MB.
pub const MAX_CORRESPONDENCES: usize = 40_000;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sc2Params {
    /// Inlier threshold on the residual `|R p + t - q|` (metres), for scoring and refits.
    pub distance: f64,
    /// Edge-length difference below which two correspondences are compatible (metres).
    pub compat_distance: f64,
    /// Non-maximum suppression radius of the seeds, in source space (metres).
    pub nms_radius: f64,
    /// At most `ceil(seed_ratio * K)` seeds.
    pub seed_ratio: f64,
    /// First-stage consensus set size (seed included).
    pub k1: usize,
    /// Second-stage consensus set size (seed included), `3 <= k2 <= k1`.
    pub k2: usize,
    /// Power iterations of the spectral score.
    pub power_iterations: usize,
    /// Rounds of "inliers, then refit" on the best hypothesis.
    pub refine_rounds: usize,
    /// How those refits weigh the inliers.
    pub refit: Refit,
    /// Also refit up to this many runner-up hypotheses that differ from the winner and
    /// from each other (see [`DISTINCT_DEGREES`]), for a caller that judges them by other
    /// evidence (e.g. free space). 0: none.
    pub alternatives: usize,
    /// A first pass on a sample: when `0 < sample` and `K >= 2 * sample`, sc2 first runs on
    /// the `sample` correspondences `floor(i * K / sample)`; when that winner has at least
    /// `sample_inliers` inliers among them, it (and its runner-ups) is refitted on all K and
    /// returned, and the K x K compatibility is never built. Otherwise the full run follows.
    /// 0: always the full run (SC²-PCR's algorithm).
    pub sample: usize,
    /// Inliers among the sample that make its winner confident enough to stop.
    pub sample_inliers: usize,
}

/// Two hypotheses are distinct when their rotations differ by at least this angle or
/// their translations by at least twice the inlier distance.
pub const DISTINCT_DEGREES: f64 = 5.0;
/// Refits allowed per alternative asked for: bounds the work when runner-ups far from the
/// winner before their refit converge onto it (or onto each other) during it.
const REFITS_PER_ALTERNATIVE: usize = 4;

impl Default for Sc2Params {
    fn default() -> Self {
        Self {
            distance: 0.1,
            compat_distance: 0.1,
            nms_radius: 0.1,
            seed_ratio: 0.2,
            k1: 30,
            k2: 20,
            power_iterations: 10,
            refine_rounds: 20,
            refit: Refit::Weighted,
            alternatives: 0,
            sample: 0,
            sample_inliers: 0,
        }
    }
}

/// The estimate (`iterations` = hypotheses scored) and what led to it.
#[derive(Debug, Clone, PartialEq)]
pub struct Sc2Output {
    pub result: RansacResult,
    /// Seed correspondences, best score first.
    pub seeds: Vec<u32>,
    /// Per seed, its final (second-stage) consensus set, seed first.
    pub consensus: Vec<Vec<u32>>,
    /// Index into `seeds` of the hypothesis that won (None when none was valid).
    pub best: Option<usize>,
    /// Up to `alternatives` refitted runner-ups, most inliers (before the refit) first;
    /// each distinct from the winner and from those before it.
    pub alternatives: Vec<RansacResult>,
    /// Whether the sampled first pass was confident (seeds and sets then index the sample's
    /// correspondences as indices into all K, and `iterations` counts its hypotheses).
    pub sampled: bool,
}

/// The first-order compatibility bit matrix, one row of `words` u64 per correspondence.
pub(crate) struct Compatibility {
    k: usize,
    words: usize,
    bits: Vec<u64>,
}

impl Compatibility {
    fn row(&self, i: usize) -> &[u64] {
        &self.bits[i * self.words..(i + 1) * self.words]
    }

    fn get(&self, i: usize, j: usize) -> bool {
        self.bits[i * self.words + j / 64] >> (j % 64) & 1 == 1
    }
}

/// Source and target edge lengths of `(i, j)` in single precision (the order of operations
/// is fixed: `(dx*dx + dy*dy) + dz*dz`, so the numpy reference reproduces every bit).
fn edge_lengths(soa: &[Vec<f32>; 6], i: usize, j: usize) -> (f32, f32) {
    let d = |a: usize| soa[a][i] - soa[a][j];
    let (sx, sy, sz, tx, ty, tz) = (d(0), d(1), d(2), d(3), d(4), d(5));
    (
        (sx * sx + sy * sy + sz * sz).sqrt(),
        (tx * tx + ty * ty + tz * tz).sqrt(),
    )
}

/// `C_ij = | |p_i - p_j| - |q_i - q_j| | < compat_distance` for `i != j`. The matrix is
/// symmetric, so row `i` computes only the words from its own diagonal block on (64 lengths
/// at a time into a flag buffer: a loop the compiler vectorises, square roots included, with
/// AVX2 where the CPU has it), and the blocks below the diagonal are 64 x 64 bit transposes.
pub(crate) fn compatibility(pairs: &Pairs, compat_distance: f64) -> Compatibility {
    let k = pairs.len();
    let words = k.div_ceil(64);
    let thr = compat_distance as f32;
    let mut bits = vec![0u64; k * words];
    bits.par_chunks_mut(words.max(1))
        .enumerate()
        .for_each(|(i, row)| {
            compat_row(pairs, thr, i, &mut row[i / 64..]);
            row[i / 64] &= !(1u64 << (i % 64));
        });
    // Block (bj, bi) below the diagonal is the transpose of block (bi, bj) above it.
    let lower: Vec<[u64; 64]> = (0..words)
        .into_par_iter()
        .flat_map_iter(|bj| (0..bj).map(move |bi| (bi, bj)))
        .map(|(bi, bj)| {
            // bi < bj, so all 64 rows of block bi exist.
            let mut block: [u64; 64] = std::array::from_fn(|r| bits[(bi * 64 + r) * words + bj]);
            transpose64(&mut block);
            block
        })
        .collect();
    let pairs_below = (0..words).flat_map(|bj| (0..bj).map(move |bi| (bi, bj)));
    for ((bi, bj), block) in pairs_below.zip(&lower) {
        for (r, &v) in block.iter().enumerate().take(k.saturating_sub(bj * 64)) {
            bits[(bj * 64 + r) * words + bi] = v;
        }
    }
    Compatibility { k, words, bits }
}

/// Words `i / 64 ..` of row `i` (`row` starts at word `i / 64`).
fn compat_row(pairs: &Pairs, thr: f32, i: usize, row: &mut [u64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { compat_row_avx2(pairs, thr, i, row) };
        }
    }
    compat_row_generic(pairs, thr, i, row)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn compat_row_avx2(pairs: &Pairs, thr: f32, i: usize, row: &mut [u64]) {
    compat_row_generic(pairs, thr, i, row)
}

#[inline(always)]
fn compat_row_generic(pairs: &Pairs, thr: f32, i: usize, row: &mut [u64]) {
    let k = pairs.len();
    let [px, py, pz, qx, qy, qz] = &pairs.soa;
    let (ax, ay, az, bx, by, bz) = (px[i], py[i], pz[i], qx[i], qy[i], qz[i]);
    let first = i / 64;
    let mut flags = [0u8; 64];
    for (w, word) in row.iter_mut().enumerate() {
        let lo = (first + w) * 64;
        let n = 64.min(k - lo);
        let js = lo..lo + n;
        let (cx, cy, cz) = (&px[js.clone()], &py[js.clone()], &pz[js.clone()]);
        let (dx, dy, dz) = (&qx[js.clone()], &qy[js.clone()], &qz[js]);
        for b in 0..n {
            let (sx, sy, sz) = (ax - cx[b], ay - cy[b], az - cz[b]);
            let (tx, ty, tz) = (bx - dx[b], by - dy[b], bz - dz[b]);
            let ds = (sx * sx + sy * sy + sz * sz).sqrt();
            let dt = (tx * tx + ty * ty + tz * tz).sqrt();
            flags[b] = ((ds - dt).abs() < thr) as u8;
        }
        flags[n..].fill(0);
        *word = pack_flags(&flags);
    }
}

/// Bit `b` = `flags[b]` (each 0 or 1): eight flags at a time, gathered into one byte by a
/// multiply (flag `i` of the eight lands on bit `56 + i`, no two partial products meet).
#[inline(always)]
fn pack_flags(flags: &[u8; 64]) -> u64 {
    flags.chunks_exact(8).enumerate().fold(0u64, |x, (c, f)| {
        let v = u64::from_le_bytes(f.try_into().expect("8 bytes"));
        x | (v.wrapping_mul(0x0102_0408_1020_4080) >> 56) << (8 * c)
    })
}

/// In-place transpose of a 64 x 64 bit matrix (row `r` = word `r`, column `c` = bit `c`):
/// swaps of ever smaller off-diagonal sub-blocks.
fn transpose64(a: &mut [u64; 64]) {
    let mut j = 32;
    let mut m: u64 = 0x0000_0000_FFFF_FFFF;
    while j != 0 {
        let mut r = 0;
        while r < 64 {
            let t = ((a[r] >> j) ^ a[r + j]) & m;
            a[r] ^= t << j;
            a[r + j] ^= t;
            r = (r + j + 1) & !j;
        }
        j >>= 1;
        m ^= m << j;
    }
}

/// Leading eigenvector of `C` (power iteration from the all-ones vector, unit norm; at most
/// `iterations`, fewer once it has settled, see [`converged`]).
///
/// A row sum reads the row byte by byte from a table of the 256 subset sums of each byte's
/// eight entries of `v` (built per iteration, K/8 x 256 adds), so it costs K/8 lookups and
/// no branch per set bit. The adds form short independent chains (latency, not the number
/// of adds, bounded the simple loop) in an order fixed so that the numpy reference
/// reproduces every bit: within a byte left to right over its set columns; within a
/// 64-column word a pairwise tree over its 8 bytes; words `w` into partial sums by `w mod 4`,
/// left to right; then `(p0 + p1) + (p2 + p3)`.
pub(crate) fn spectral_score(c: &Compatibility, iterations: usize) -> Vec<f64> {
    let bytes = c.words * 8;
    let mut v = vec![1.0f64; c.k];
    let mut table = vec![0.0f64; bytes * 256];
    for _ in 0..iterations {
        table.par_chunks_mut(256).enumerate().for_each(|(b, t)| {
            for mask in 1..256usize {
                let top = (usize::BITS - 1 - mask.leading_zeros()) as usize;
                let col = b * 8 + top;
                let x = if col < v.len() { v[col] } else { 0.0 };
                t[mask] = t[mask & !(1 << top)] + x;
            }
        });
        // Tiles of 64 rows x 16 words: the 16 words' tables (256 KB) stay in cache while a
        // tile's rows read them; the adds per row keep their order.
        let mut w = vec![0.0f64; c.k];
        w.par_chunks_mut(64).enumerate().for_each(|(rb, out)| {
            let mut part = vec![[0.0f64; 4]; out.len()];
            for w0 in (0..c.words).step_by(16) {
                let tiles = w0..(w0 + 16).min(c.words);
                for (r, p) in part.iter_mut().enumerate() {
                    let row = c.row(rb * 64 + r);
                    for w in tiles.clone() {
                        let (word, t) = (row[w], &table[w * 2048..(w + 1) * 2048]);
                        let b = |k: usize| t[k * 256 + ((word >> (8 * k)) & 0xff) as usize];
                        p[w % 4] +=
                            ((b(0) + b(1)) + (b(2) + b(3))) + ((b(4) + b(5)) + (b(6) + b(7)));
                    }
                }
            }
            for (o, p) in out.iter_mut().zip(&part) {
                *o = (p[0] + p[1]) + (p[2] + p[3]);
            }
        });
        let norm = w.iter().fold(0.0, |acc, x| acc + x * x).sqrt();
        if norm == 0.0 {
            return vec![0.0; c.k];
        }
        let next: Vec<f64> = w.into_iter().map(|x| x / norm).collect();
        let settled = converged(&next, &v);
        v = next;
        if settled {
            break;
        }
    }
    v
}

/// SC²-PCR's stop (`torch.allclose(new, last)`): `|new - last| <= 1e-8 + 1e-5 |last|`
/// everywhere. On dense real sets the score settles in 5–7 of the 10 iterations.
fn converged(new: &[f64], last: &[f64]) -> bool {
    new.iter()
        .zip(last)
        .all(|(a, b)| (a - b).abs() <= 1e-8 + 1e-5 * b.abs())
}

/// Correspondences whose score is >= every score within `radius` of their source point,
/// sorted by (score descending, index ascending), at most `max_seeds`.
pub(crate) fn pick_seeds(pairs: &Pairs, score: &[f64], radius: f64, max_seeds: usize) -> Vec<u32> {
    let key = |p: &Vector3<f64>| (p / radius).map(|x| x.floor() as i64);
    let mut grid: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
    for (i, p) in pairs.p.iter().enumerate() {
        let c = key(p);
        grid.entry((c[0], c[1], c[2])).or_default().push(i as u32);
    }
    let r2 = radius * radius;
    let mut seeds: Vec<u32> = (0..pairs.len())
        .into_par_iter()
        .filter(|&i| {
            let c = key(&pairs.p[i]);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let Some(cell) = grid.get(&(c[0] + dx, c[1] + dy, c[2] + dz)) else {
                            continue;
                        };
                        for &j in cell {
                            let j = j as usize;
                            if (pairs.p[i] - pairs.p[j]).norm_squared() < r2 && score[j] > score[i]
                            {
                                return false;
                            }
                        }
                    }
                }
            }
            true
        })
        .map(|i| i as u32)
        .collect();
    seeds.sort_by(|&a, &b| {
        score[b as usize]
            .total_cmp(&score[a as usize])
            .then(a.cmp(&b))
    });
    seeds.truncate(max_seeds);
    seeds
}

/// `s` followed by the `k - 1` candidates of largest `value`, ties by lower index.
fn top(s: usize, mut cand: Vec<(u32, usize)>, k: usize) -> Vec<usize> {
    let by = |a: &(u32, usize), b: &(u32, usize)| b.0.cmp(&a.0).then(a.1.cmp(&b.1));
    let take = (k - 1).min(cand.len());
    if take < cand.len() && take > 0 {
        cand.select_nth_unstable_by(take - 1, by);
        cand.truncate(take);
    } else if take == 0 {
        cand.clear();
    }
    cand.sort_by(by);
    std::iter::once(s)
        .chain(cand.into_iter().map(|x| x.1))
        .collect()
}

/// Seeds whose first stage is computed together: each row `j` is read once for the group
/// (the matrix does not fit in a core's cache, the group's rows do).
const SEED_GROUP: usize = 8;

/// Per seed `s` of `group`: `(SC2[s, j], j)` for every `j` compatible with `s`, ascending `j`.
fn first_stage(c: &Compatibility, group: &[u32]) -> Vec<Vec<(u32, usize)>> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("popcnt") {
            // SAFETY: the CPU supports AVX2 and POPCNT (checked just above).
            return unsafe { first_stage_avx2(c, group) };
        }
    }
    first_stage_generic(c, group)
}

/// The same loop compiled for AVX2: the popcounts inline and vectorise.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
unsafe fn first_stage_avx2(c: &Compatibility, group: &[u32]) -> Vec<Vec<(u32, usize)>> {
    first_stage_generic(c, group)
}

#[inline(always)]
fn first_stage_generic(c: &Compatibility, group: &[u32]) -> Vec<Vec<(u32, usize)>> {
    let mut out = vec![Vec::new(); group.len()];
    for w in 0..c.words {
        let mut any = group.iter().fold(0u64, |x, &s| x | c.row(s as usize)[w]);
        while any != 0 {
            let j = w * 64 + any.trailing_zeros() as usize;
            any &= any - 1;
            let rj = c.row(j);
            for (g, &s) in group.iter().enumerate() {
                let rs = c.row(s as usize);
                if rs[w] >> (j % 64) & 1 == 1 {
                    let n: u32 = rs.iter().zip(rj).map(|(x, y)| (x & y).count_ones()).sum();
                    out[g].push((n, j));
                }
            }
        }
    }
    out
}

/// The second stage of seed `s` from its first-stage candidates.
fn second_stage(
    c: &Compatibility,
    s: usize,
    first: Vec<(u32, usize)>,
    k1: usize,
    k2: usize,
) -> Vec<usize> {
    let set1 = top(s, first, k1);
    // Inside set1 every member is compatible with s, so SC2_local[s, m] counts the other
    // members compatible with m.
    let second: Vec<(u32, usize)> = set1[1..]
        .iter()
        .map(|&m| {
            let n = set1[1..].iter().filter(|&&x| x != m && c.get(m, x)).count();
            (n as u32, m)
        })
        .collect();
    top(s, second, k2)
}

/// The two-stage consensus sets of `seeds`, in their order.
pub(crate) fn consensus_sets(
    c: &Compatibility,
    seeds: &[u32],
    k1: usize,
    k2: usize,
) -> Vec<Vec<usize>> {
    seeds
        .par_chunks(SEED_GROUP)
        .flat_map_iter(|group| {
            let firsts = first_stage(c, group);
            group
                .iter()
                .zip(firsts)
                .map(move |(&s, first)| second_stage(c, s as usize, first, k1, k2))
        })
        .collect()
}

/// Weights of a consensus set: leading eigenvector of its soft compatibility.
fn set_weights(pairs: &Pairs, set: &[usize], compat_distance: f64, iterations: usize) -> Vec<f64> {
    let n = set.len();
    let thr2 = compat_distance * compat_distance;
    let mut m = vec![0.0f64; n * n];
    for a in 0..n {
        for b in 0..n {
            if a != b {
                let (ds, dt) = edge_lengths(&pairs.soa, set[a], set[b]);
                let d = (ds - dt) as f64;
                m[a * n + b] = (1.0 - d * d / thr2).max(0.0);
            }
        }
    }
    let mut v = vec![1.0f64; n];
    for _ in 0..iterations {
        let w: Vec<f64> = (0..n)
            .map(|a| (0..n).fold(0.0, |acc, b| acc + m[a * n + b] * v[b]))
            .collect();
        let norm = w.iter().fold(0.0, |acc, x| acc + x * x).sqrt();
        if norm == 0.0 {
            return vec![1.0; n];
        }
        v = w.into_iter().map(|x| x / norm).collect();
    }
    v
}

fn check(k: usize, prm: &Sc2Params) -> Result<()> {
    if k > MAX_CORRESPONDENCES {
        return Err(Error::TooLarge(format!(
            "sc2 takes at most {MAX_CORRESPONDENCES} correspondences (a {k}^2 bit matrix), got \
             {k}: sample fewer points"
        )));
    }
    for (name, v) in [
        ("distance", prm.distance),
        ("compat_distance", prm.compat_distance),
        ("nms_radius", prm.nms_radius),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return invalid(format!("{name} must be a positive finite number, got {v}"));
        }
    }
    if !(prm.seed_ratio > 0.0 && prm.seed_ratio <= 1.0) {
        return invalid(format!(
            "seed_ratio must be in (0, 1], got {}",
            prm.seed_ratio
        ));
    }
    if prm.k2 < 3 || prm.k1 < prm.k2 || prm.k1 > 1000 {
        return invalid(format!(
            "need 3 <= k2 <= k1 <= 1000, got k1 = {}, k2 = {}",
            prm.k1, prm.k2
        ));
    }
    if prm.power_iterations == 0 || prm.power_iterations > 1000 {
        return invalid(format!(
            "power_iterations must be in 1..=1000, got {}",
            prm.power_iterations
        ));
    }
    if prm.refine_rounds > 1000 {
        return invalid(format!(
            "refine_rounds must be at most 1000, got {}",
            prm.refine_rounds
        ));
    }
    Ok(())
}

/// A consensus set's fit and its inlier count (None when the set fixes no rotation).
type Hypothesis = Option<(usize, crate::se3::Rigid)>;

/// Estimates the source-to-target transform from correspondences `(source, target)`.
pub fn sc2(src: &[Point], tgt: &[Point], corr: &[[u32; 2]], prm: &Sc2Params) -> Result<Sc2Output> {
    check_correspondences(src, tgt, corr, "sc2")?;
    check(corr.len(), prm)?;
    let pairs = Pairs::new(src, tgt, corr);
    let k = pairs.len();
    if prm.sample > 0 && k >= 2 * prm.sample {
        let picked = sample_indices(k, prm.sample);
        let sub: Vec<[u32; 2]> = picked.iter().map(|&i| corr[i as usize]).collect();
        let run = hypotheses(&Pairs::new(src, tgt, &sub), prm);
        let confident = run
            .best
            .is_some_and(|n| run.hyps[n].1.expect("valid").0 >= prm.sample_inliers);
        if confident {
            return Ok(conclude(&pairs, run, prm, Some(&picked)));
        }
    }
    Ok(conclude(&pairs, hypotheses(&pairs, prm), prm, None))
}

/// The sample of [`Sc2Params::sample`]: `m` indices `floor(i * k / m)`, ascending.
pub(crate) fn sample_indices(k: usize, m: usize) -> Vec<u32> {
    (0..m).map(|i| (i * k / m) as u32).collect()
}

/// Seeds, their consensus sets and hypotheses on `pairs`, and the index of the winner.
struct Hypotheses {
    seeds: Vec<u32>,
    hyps: Vec<(Vec<u32>, Hypothesis)>,
    best: Option<usize>,
}

fn hypotheses(pairs: &Pairs, prm: &Sc2Params) -> Hypotheses {
    let k = pairs.len();
    let c = compatibility(pairs, prm.compat_distance);
    let score = spectral_score(&c, prm.power_iterations);
    let max_seeds = ((prm.seed_ratio * k as f64).ceil() as usize).max(1);
    let seeds = pick_seeds(pairs, &score, prm.nms_radius, max_seeds);
    let d2 = (prm.distance * prm.distance) as f32;
    let sets = consensus_sets(&c, &seeds, prm.k1, prm.k2);
    let hyps: Vec<(Vec<u32>, Hypothesis)> = sets
        .into_par_iter()
        .map(|set| {
            let w = set_weights(pairs, &set, prm.compat_distance, prm.power_iterations);
            let p: Vec<_> = set.iter().map(|&i| pairs.p[i]).collect();
            let q: Vec<_> = set.iter().map(|&i| pairs.q[i]).collect();
            let h = kabsch_weighted(&p, &q, &w).map(|h| (pairs.count(&h, d2), h));
            (set.into_iter().map(|i| i as u32).collect(), h)
        })
        .collect();
    let best = hyps
        .iter()
        .enumerate()
        .filter_map(|(n, (_, h))| h.as_ref().map(|(count, _)| (*count, n)))
        .max_by(|a, b| a.0.cmp(&b.0).then(b.1.cmp(&a.1)))
        .map(|(_, n)| n);
    Hypotheses { seeds, hyps, best }
}

/// The winner of `run` and its runner-ups refitted on all of `pairs`; `picked` maps the
/// indices of a sampled run onto them.
fn conclude(pairs: &Pairs, run: Hypotheses, prm: &Sc2Params, picked: Option<&[u32]>) -> Sc2Output {
    let Hypotheses { seeds, hyps, best } = run;
    let refit = |h: Rigid| {
        finish(
            pairs,
            h,
            prm.distance,
            prm.refine_rounds,
            hyps.len(),
            prm.refit,
        )
    };
    let (result, alternatives) = match best {
        Some(n) => {
            let result = refit(hyps[n].1.expect("valid").1);
            let alts = runner_ups(&hyps, n, &result, prm, refit);
            (result, alts)
        }
        None => (failure(pairs.len(), hyps.len()), Vec::new()),
    };
    let full = |i: &u32| picked.map_or(*i, |m| m[*i as usize]);
    Sc2Output {
        result,
        seeds: seeds.iter().map(full).collect(),
        consensus: hyps
            .into_iter()
            .map(|(s, _)| s.iter().map(full).collect())
            .collect(),
        best,
        alternatives,
        sampled: picked.is_some(),
    }
}

/// The refitted runner-ups of [`Sc2Params::alternatives`]: hypotheses in order of their
/// inlier counts (ties: seed order), skipped when they lie near one already kept, before
/// and after their refit; at most `REFITS_PER_ALTERNATIVE` refits per alternative.
fn runner_ups(
    hyps: &[(Vec<u32>, Hypothesis)],
    best: usize,
    winner: &RansacResult,
    prm: &Sc2Params,
    refit: impl Fn(Rigid) -> RansacResult,
) -> Vec<RansacResult> {
    if prm.alternatives == 0 {
        return Vec::new();
    }
    let mut order: Vec<(usize, usize, Rigid)> = hyps
        .iter()
        .enumerate()
        .filter(|&(n, _)| n != best)
        .filter_map(|(n, (_, h))| h.map(|(count, h)| (count, n, h)))
        .collect();
    order.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    let shift = 2.0 * prm.distance;
    let mut kept = vec![Rigid::from_matrix(&winner.transform)];
    let mut out = Vec::new();
    let mut refits = prm.alternatives * REFITS_PER_ALTERNATIVE;
    for (_, _, h) in order {
        if kept.iter().any(|k| near(k, &h, shift)) {
            continue;
        }
        if refits == 0 {
            break;
        }
        refits -= 1;
        let r = refit(h);
        let fitted = Rigid::from_matrix(&r.transform);
        if !r.success || kept.iter().any(|k| near(k, &fitted, shift)) {
            continue;
        }
        kept.push(fitted);
        out.push(r);
        if out.len() == prm.alternatives {
            break;
        }
    }
    out
}

/// Whether `a` and `b` are within [`DISTINCT_DEGREES`] and `shift` of each other.
fn near(a: &Rigid, b: &Rigid, shift: f64) -> bool {
    let cos = (((a.r.transpose() * b.r).trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    cos.acos().to_degrees() < DISTINCT_DEGREES && (a.t - b.t).norm() < shift
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ransac::test_scene::scene;
    use crate::se3::Rigid;

    fn assert_near(transform: &[[f64; 4]; 4], truth: &Rigid) {
        for (row, want) in transform.iter().zip(&truth.to_matrix()) {
            for (v, w) in row.iter().zip(want) {
                assert!((v - w).abs() < 1e-3, "{row:?} vs {want:?}");
            }
        }
    }

    fn on_one_thread<T: Send>(f: impl FnOnce() -> T + Send) -> T {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build();
        pool.unwrap().install(f)
    }

    #[test]
    fn recovers_the_transform_at_95_percent_outliers_on_any_thread_count() {
        let (src, tgt, corr, truth) = scene(3000, 0.95, 3);
        let prm = Sc2Params::default();
        let out = sc2(&src, &tgt, &corr, &prm).unwrap();
        assert!(out.result.success);
        assert_near(&out.result.transform, &truth);
        assert_eq!(on_one_thread(|| sc2(&src, &tgt, &corr, &prm).unwrap()), out);
    }

    #[test]
    fn a_confident_sample_is_sc2_on_the_sample_refitted_on_all() {
        let (src, tgt, corr, truth) = scene(3000, 0.6, 7);
        let prm = Sc2Params {
            sample: 500,
            sample_inliers: 100,
            alternatives: 2,
            ..Sc2Params::default()
        };
        let out = sc2(&src, &tgt, &corr, &prm).unwrap();
        assert!(out.sampled);
        let picked = sample_indices(3000, 500);
        assert_eq!(picked[..3], [0, 6, 12]);
        let sub: Vec<[u32; 2]> = picked.iter().map(|&i| corr[i as usize]).collect();
        let alone = sc2(&src, &tgt, &sub, &Sc2Params { sample: 0, ..prm }).unwrap();
        let full = |v: &[u32]| v.iter().map(|&i| picked[i as usize]).collect::<Vec<_>>();
        assert_eq!(out.seeds, full(&alone.seeds));
        assert_eq!(out.best, alone.best);
        let sets: Vec<Vec<u32>> = alone.consensus.iter().map(|s| full(s)).collect();
        assert_eq!(out.consensus, sets);
        // The refit is over all 3000: about 1200 inliers, not the sample's 200.
        assert_eq!(out.result.inliers.len(), 3000);
        let n = out.result.inliers.iter().filter(|&&b| b).count();
        assert!((1100..=1300).contains(&n), "{n} inliers");
        assert_near(&out.result.transform, &truth);
        assert!(out.alternatives.iter().all(|a| a.inliers.len() == 3000));
        assert_eq!(on_one_thread(|| sc2(&src, &tgt, &corr, &prm).unwrap()), out);
    }

    #[test]
    fn an_unsure_or_small_sample_runs_the_full_estimator() {
        let (src, tgt, corr, _) = scene(2000, 0.9, 9);
        let exact = sc2(&src, &tgt, &corr, &Sc2Params::default()).unwrap();
        assert!(!exact.sampled);
        for (sample, sample_inliers) in [(500, 400), (1001, 0)] {
            let prm = Sc2Params {
                sample,
                sample_inliers,
                ..Sc2Params::default()
            };
            // 10 % inliers: about 50 of a 500 sample, short of 400; 1001 > K / 2.
            assert_eq!(sc2(&src, &tgt, &corr, &prm).unwrap(), exact);
        }
    }

    #[test]
    fn compatibility_is_symmetric_with_empty_diagonal() {
        let (src, tgt, corr, _) = scene(130, 0.5, 5);
        let pairs = Pairs::new(&src, &tgt, &corr);
        let c = compatibility(&pairs, 0.1);
        for i in 0..130 {
            assert!(!c.get(i, i));
            for j in 0..130 {
                assert_eq!(c.get(i, j), c.get(j, i));
            }
        }
        // Inliers (target = truth(source)) are pairwise compatible.
        let (_, _, _, truth) = scene(130, 0.5, 5);
        let inl: Vec<usize> = (0..130)
            .filter(|&i| (truth.apply(&pairs.p[i]) - pairs.q[i]).norm() < 1e-4)
            .collect();
        assert!(inl.len() > 30, "{}", inl.len());
        for &i in &inl {
            for &j in &inl {
                assert_eq!(c.get(i, j), i != j);
            }
        }
    }

    #[test]
    fn spectral_score_stops_once_settled() {
        // Half inliers: the score settles well inside 10 iterations, so any larger cap
        // returns the same bits (without the stop, more iterations keep moving the last bits).
        let (src, tgt, corr, _) = scene(1500, 0.5, 8);
        let c = compatibility(&Pairs::new(&src, &tgt, &corr), 0.1);
        let ten = spectral_score(&c, 10);
        assert_eq!(ten, spectral_score(&c, 1000));
        assert_ne!(ten, spectral_score(&c, 2));
    }

    #[test]
    fn transpose64_equals_the_naive_transpose() {
        let mut rng = crate::rng::SplitMix64::new(3);
        let a: [u64; 64] = std::array::from_fn(|_| rng.next_u64());
        let mut t = a;
        transpose64(&mut t);
        for (r, row) in a.iter().enumerate() {
            for (c, col) in t.iter().enumerate() {
                assert_eq!(col >> r & 1, row >> c & 1, "({r}, {c})");
            }
        }
    }

    #[test]
    fn compatibility_is_symmetric_and_equals_the_full_computation() {
        for k in [63, 64, 65, 200, 513] {
            let (src, tgt, corr, _) = scene(k, 0.5, k as u64);
            let pairs = Pairs::new(&src, &tgt, &corr);
            let c = compatibility(&pairs, 0.1);
            for i in 0..k {
                for j in 0..k {
                    let (ds, dt) = edge_lengths(&pairs.soa, i, j);
                    let want = i != j && (ds - dt).abs() < 0.1;
                    assert_eq!(c.get(i, j), want, "k {k} ({i}, {j})");
                }
            }
        }
    }

    #[test]
    fn consensus_sets_start_with_their_seed() {
        let (src, tgt, corr, _) = scene(500, 0.8, 9);
        let out = sc2(&src, &tgt, &corr, &Sc2Params::default()).unwrap();
        assert!(!out.seeds.is_empty());
        for (s, set) in out.seeds.iter().zip(&out.consensus) {
            assert_eq!(set[0], *s);
            assert!(set.len() <= 20);
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = vec![[0.0f32; 3]; 5];
        let corr = [[0, 0], [1, 1], [2, 2]];
        assert!(sc2(&pts, &pts, &corr[..2], &Sc2Params::default()).is_err());
        assert!(sc2(&pts, &pts, &[[0, 0], [1, 1], [7, 2]], &Sc2Params::default()).is_err());
        for bad in [
            Sc2Params {
                distance: f64::NAN,
                ..Default::default()
            },
            Sc2Params {
                k2: 2,
                ..Default::default()
            },
            Sc2Params {
                k1: 10,
                k2: 11,
                ..Default::default()
            },
            Sc2Params {
                seed_ratio: 0.0,
                ..Default::default()
            },
            Sc2Params {
                power_iterations: 0,
                ..Default::default()
            },
        ] {
            assert!(sc2(&pts, &pts, &corr, &bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn alternatives_are_the_distinct_runner_ups() {
        // Two rigid motions: 300 correspondences follow the first, 150 (in a region of
        // their own, so a seed lies there) the second, 150 are noise.
        let mut rng = crate::rng::SplitMix64::new(3);
        let mut u = || rng.uniform() * 2.0 - 1.0;
        let a = Rigid::from_matrix(&rot_z(0.3, [0.3, 0.3, 0.3]));
        let b = Rigid::from_matrix(&rot_z(1.5, [-0.5, -0.5, -0.5]));
        let (mut src, mut tgt) = (Vec::new(), Vec::new());
        for i in 0..600 {
            let p = Vector3::new(
                u() + if (300..450).contains(&i) { 3.0 } else { 0.0 },
                u(),
                u(),
            );
            let q = match i {
                0..300 => a.apply(&p),
                300..450 => b.apply(&p),
                _ => Vector3::new(u(), u(), u()),
            };
            src.push([p.x as f32, p.y as f32, p.z as f32]);
            tgt.push([q.x as f32, q.y as f32, q.z as f32]);
        }
        let corr: Vec<[u32; 2]> = (0..600).map(|i| [i, i]).collect();
        let prm = Sc2Params {
            distance: 0.05,
            nms_radius: 0.5,
            alternatives: 3,
            ..Default::default()
        };
        let out = sc2(&src, &tgt, &corr, &prm).unwrap();
        assert_eq!(out.result.inliers.iter().filter(|&&x| x).count(), 300);
        assert_eq!(
            out.alternatives.len(),
            1,
            "the noise gives no second distinct fit"
        );
        let alt = &out.alternatives[0];
        assert!(alt.success);
        assert_eq!(alt.inliers.iter().filter(|&&x| x).count(), 150);
        assert!(alt.inliers[300..450].iter().all(|&x| x));
        let fit = Rigid::from_matrix(&alt.transform);
        assert!(near(&fit, &b, 0.01));
        let none = sc2(
            &src,
            &tgt,
            &corr,
            &Sc2Params {
                alternatives: 0,
                ..prm
            },
        )
        .unwrap();
        assert!(none.alternatives.is_empty());
        assert_eq!(
            none.result, out.result,
            "asking for alternatives leaves the winner as it is"
        );
    }

    fn rot_z(angle: f64, t: [f64; 3]) -> [[f64; 4]; 4] {
        let (s, c) = angle.sin_cos();
        [
            [c, -s, 0.0, t[0]],
            [s, c, 0.0, t[1]],
            [0.0, 0.0, 1.0, t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    #[test]
    fn degenerate_input_fails_cleanly() {
        let pts: Vec<Point> = (0..40).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
        let corr: Vec<[u32; 2]> = (0..40).map(|i| [i, i]).collect();
        let out = sc2(&pts, &pts, &corr, &Sc2Params::default()).unwrap();
        assert!(!out.result.success);
        assert_eq!(out.result.transform, Rigid::identity().to_matrix());
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    #[test]
    #[ignore]
    fn stage_times() {
        let mut rng = crate::rng::SplitMix64::new(1);
        let k = 5000;
        let src: Vec<Point> = (0..k)
            .map(|_| [0, 1, 2].map(|_| (rng.uniform() * 2.0) as f32))
            .collect();
        let tgt: Vec<Point> = (0..k)
            .map(|i| {
                if i % 20 == 0 {
                    src[i]
                } else {
                    [0, 1, 2].map(|_| (rng.uniform() * 2.0) as f32)
                }
            })
            .collect();
        // LAHNET_SC2_DUMP: K x 6 little-endian f32 (source xyz, target xyz) of real matches.
        let (src, tgt) = match std::env::var("LAHNET_SC2_DUMP") {
            Ok(path) => {
                let b = std::fs::read(path).unwrap();
                let f: Vec<f32> = b
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect();
                let s = f.chunks_exact(6).map(|r| [r[0], r[1], r[2]]).collect();
                let t = f.chunks_exact(6).map(|r| [r[3], r[4], r[5]]).collect();
                (s, t)
            }
            Err(_) => (src, tgt),
        };
        let k = src.len();
        let corr: Vec<[u32; 2]> = (0..k as u32).map(|i| [i, i]).collect();
        let pairs = Pairs::new(&src, &tgt, &corr);
        let t = std::time::Instant::now();
        let c = compatibility(&pairs, 0.1);
        eprintln!("compat {:?}", t.elapsed());
        let nnz: usize = c.bits.iter().map(|x| x.count_ones() as usize).sum();
        eprintln!("nnz {nnz}");
        let t = std::time::Instant::now();
        let score = spectral_score(&c, 20);
        eprintln!("spectral {:?}", t.elapsed());
        let t = std::time::Instant::now();
        let seeds = pick_seeds(&pairs, &score, 0.1, 1000);
        eprintln!("seeds {:?} {}", t.elapsed(), seeds.len());
        let t = std::time::Instant::now();
        let sets = consensus_sets(&c, &seeds, 30, 20);
        eprintln!("consensus {:?} {}", t.elapsed(), sets.len());
        let t = std::time::Instant::now();
        sc2(&src, &tgt, &corr, &Sc2Params::default()).unwrap();
        eprintln!("total {:?}", t.elapsed());
    }
}
