//! Exact nearest neighbours in feature space, both directions in one pass.
//!
//! The distance is the plain squared Euclidean distance `sum_k (a_k - b_k)^2`, summed over
//! `k` in order in single precision, and ties go to the lowest index: exactly what a
//! brute-force loop computes, so results equal it bit for bit. Work is blocked: a task
//! takes a slab of source rows against every target, eight targets per SIMD lane group, so
//! memory stays O(N + M) and the inner loop vectorises.

use crate::error::{invalid, Result};
use rayon::prelude::*;
use std::ops::Range;

/// Targets per lane group (the AVX2 width in f32).
const LANES: usize = 8;
/// Source rows per parallel task.
const SLAB: usize = 32;

/// Row-major features: `n` rows of `dim` values.
#[derive(Debug, Clone, Copy)]
pub struct Features<'a> {
    pub data: &'a [f32],
    pub dim: usize,
}

impl<'a> Features<'a> {
    pub fn new(data: &'a [f32], dim: usize) -> Result<Self> {
        if dim == 0 {
            return invalid("features must have at least one dimension");
        }
        if !data.len().is_multiple_of(dim) {
            return invalid(format!(
                "feature buffer of {} values is not a multiple of dim {dim}",
                data.len()
            ));
        }
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return invalid(format!(
                "features must be finite: row {} holds NaN or Inf",
                i / dim
            ));
        }
        Ok(Self { data, dim })
    }

    pub fn len(&self) -> usize {
        self.data.len() / self.dim
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.dim..(i + 1) * self.dim]
    }
}

/// Nearest target of every source row and nearest source of every target row.
#[derive(Debug, Clone, PartialEq)]
pub struct NearestBoth {
    pub src_to_tgt: Vec<u32>,
    pub src_dist: Vec<f32>,
    pub tgt_to_src: Vec<u32>,
    pub tgt_dist: Vec<f32>,
}

/// Targets transposed into groups of `LANES`: `groups[g][k][lane]`, padded with +inf
/// distance sentinels (a padded lane is never a minimum).
struct Transposed {
    groups: Vec<f32>,
    dim: usize,
}

impl Transposed {
    fn new(t: &Features) -> Self {
        let n = t.len();
        let g = n.div_ceil(LANES).div_ceil(GROUPS) * GROUPS;
        // Padding lanes hold +inf: their distance is +inf and never a strict minimum.
        let mut groups = vec![f32::INFINITY; g * t.dim * LANES];
        for j in 0..n {
            let (gi, lane) = (j / LANES, j % LANES);
            for (k, &v) in t.row(j).iter().enumerate() {
                groups[(gi * t.dim + k) * LANES + lane] = v;
            }
        }
        Self { groups, dim: t.dim }
    }

    /// `GROUPS` lane groups from `g` on (the buffer is padded to a multiple of `GROUPS`).
    #[inline(always)]
    fn groups_from(&self, g: usize) -> &[f32] {
        &self.groups[g * self.dim * LANES..(g + GROUPS) * self.dim * LANES]
    }
}

/// Lane groups whose distances are accumulated together: independent add chains hide the
/// latency of the sequential sum over `k`.
const GROUPS: usize = 4;

/// Squared distances of one source row to `GROUPS` consecutive lane groups, each summed
/// over `k` in order (the brute-force order).
#[inline(always)]
fn group_dist(a: &[f32], groups: &[f32], dim: usize) -> [[f32; LANES]; GROUPS] {
    let mut acc = [[0.0f32; LANES]; GROUPS];
    for (k, &ak) in a.iter().enumerate() {
        for (q, acc_q) in acc.iter_mut().enumerate() {
            let b = &groups[(q * dim + k) * LANES..(q * dim + k + 1) * LANES];
            for l in 0..LANES {
                let d = ak - b[l];
                acc_q[l] += d * d;
            }
        }
    }
    acc
}

/// Best `(dist, source row)` per target column seen by one task, in the lane layout.
struct Columns {
    dist: Vec<f32>,
    row: Vec<u32>,
}

impl Columns {
    fn new(len: usize) -> Self {
        Self {
            dist: vec![f32::INFINITY; len],
            row: vec![u32::MAX; len],
        }
    }

    /// Lexicographic `(dist, row)` minimum of two tasks' columns (exact, so any
    /// reduction order gives the same result).
    fn merge(mut self, other: Self) -> Self {
        for j in 0..self.dist.len() {
            if better((other.dist[j], other.row[j]), (self.dist[j], self.row[j])) {
                self.dist[j] = other.dist[j];
                self.row[j] = other.row[j];
            }
        }
        self
    }
}

#[inline(always)]
fn better(a: (f32, u32), b: (f32, u32)) -> bool {
    a.0 < b.0 || (a.0 == b.0 && a.1 < b.1)
}

/// Nearest targets of `rows` (into `out`) and the running nearest rows of every target
/// (in `cols`). Minima are tracked per lane with selects, so the loop stays vectorised;
/// strict `<` in ascending order keeps the lowest index among equal distances.
#[inline(always)]
fn slab_kernel(
    src: &Features,
    tgt: &Transposed,
    rows: Range<usize>,
    cols: &mut Columns,
    out: &mut [(f32, u32)],
) {
    let padded = tgt.groups.len() / (tgt.dim * LANES);
    for (slot, i) in out.iter_mut().zip(rows) {
        let a = src.row(i);
        let mut best_d = [f32::INFINITY; LANES];
        let mut best_j = [u32::MAX; LANES];
        for g0 in (0..padded).step_by(GROUPS) {
            let d = group_dist(a, tgt.groups_from(g0), tgt.dim);
            for (q, dq) in d.iter().enumerate() {
                let base = (g0 + q) * LANES;
                let cd = &mut cols.dist[base..base + LANES];
                let cr = &mut cols.row[base..base + LANES];
                for l in 0..LANES {
                    let x = dq[l];
                    let up = x < best_d[l];
                    best_d[l] = if up { x } else { best_d[l] };
                    best_j[l] = if up { (base + l) as u32 } else { best_j[l] };
                    let cu = x < cd[l];
                    cd[l] = if cu { x } else { cd[l] };
                    cr[l] = if cu { i as u32 } else { cr[l] };
                }
            }
        }
        *slot = (0..LANES).fold((f32::INFINITY, u32::MAX), |b, l| {
            if better((best_d[l], best_j[l]), b) {
                (best_d[l], best_j[l])
            } else {
                b
            }
        });
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn slab_kernel_avx2(
    src: &Features,
    tgt: &Transposed,
    rows: Range<usize>,
    cols: &mut Columns,
    out: &mut [(f32, u32)],
) {
    slab_kernel(src, tgt, rows, cols, out)
}

fn run_slab(
    src: &Features,
    tgt: &Transposed,
    rows: Range<usize>,
    cols: &mut Columns,
    out: &mut [(f32, u32)],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above; the arithmetic is the same
        // IEEE single precision as on the portable path.
        return unsafe { slab_kernel_avx2(src, tgt, rows, cols, out) };
    }
    slab_kernel(src, tgt, rows, cols, out)
}

/// A neighbour never strictly closer than +inf (every distance overflowed) is index 0,
/// as in a brute-force loop.
fn index_or_zero(j: u32) -> u32 {
    if j == u32::MAX {
        0
    } else {
        j
    }
}

/// Exact nearest neighbours in both directions.
pub fn nearest_both(src: &Features, tgt: &Features) -> Result<NearestBoth> {
    if src.dim != tgt.dim {
        return invalid(format!(
            "feature dimensions differ: {} vs {}",
            src.dim, tgt.dim
        ));
    }
    if src.len() > u32::MAX as usize || tgt.len() > u32::MAX as usize {
        return invalid("at most 2^32 - 1 features per side are supported");
    }
    let (n, m) = (src.len(), tgt.len());
    if n == 0 || m == 0 {
        return Ok(NearestBoth {
            src_to_tgt: vec![],
            src_dist: vec![],
            tgt_to_src: vec![],
            tgt_dist: vec![],
        });
    }
    let tgt_t = Transposed::new(tgt);
    let mut rows = vec![(f32::INFINITY, u32::MAX); n];
    let width = tgt_t.groups.len() / tgt_t.dim;
    let cols = rows
        .par_chunks_mut(SLAB)
        .enumerate()
        .fold(
            || Columns::new(width),
            |mut cols, (s, out)| {
                let start = s * SLAB;
                run_slab(src, &tgt_t, start..start + out.len(), &mut cols, out);
                cols
            },
        )
        .reduce(|| Columns::new(width), Columns::merge);
    let (src_dist, src_to_tgt): (Vec<f32>, Vec<u32>) =
        rows.into_iter().map(|(d, j)| (d, index_or_zero(j))).unzip();
    let tgt_dist = cols.dist[..m].to_vec();
    let tgt_to_src = cols.row[..m].iter().map(|&i| index_or_zero(i)).collect();
    Ok(NearestBoth {
        src_to_tgt,
        src_dist,
        tgt_to_src,
        tgt_dist,
    })
}

/// `(source, target)` pairs: every source row with its nearest target, or with
/// `mutual` only the pairs that are each other's nearest neighbour.
pub fn matches(src: &Features, tgt: &Features, mutual: bool) -> Result<Vec<[u32; 2]>> {
    let nn = nearest_both(src, tgt)?;
    Ok(nn
        .src_to_tgt
        .iter()
        .enumerate()
        .filter(|&(i, &j)| !mutual || nn.tgt_to_src[j as usize] == i as u32)
        .map(|(i, &j)| [i as u32, j])
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn brute(a: &[f32], b: &[f32], dim: usize) -> Vec<u32> {
        let (n, m) = (a.len() / dim, b.len() / dim);
        (0..n)
            .map(|i| {
                let mut best = (f32::INFINITY, 0u32);
                for j in 0..m {
                    let mut d = 0.0f32;
                    for k in 0..dim {
                        let x = a[i * dim + k] - b[j * dim + k];
                        d += x * x;
                    }
                    if d < best.0 {
                        best = (d, j as u32);
                    }
                }
                best.1
            })
            .collect()
    }

    #[test]
    fn equals_brute_force_with_ties() {
        let mut rng = SplitMix64::new(2);
        for &(n, m, dim) in &[(37, 53, 32), (100, 9, 3), (1, 1, 1), (64, 200, 7)] {
            // Values on a coarse grid so that equal distances are common.
            let a: Vec<f32> = (0..n * dim).map(|_| (rng.next_u64() % 3) as f32).collect();
            let b: Vec<f32> = (0..m * dim).map(|_| (rng.next_u64() % 3) as f32).collect();
            let (fa, fb) = (
                Features::new(&a, dim).unwrap(),
                Features::new(&b, dim).unwrap(),
            );
            let nn = nearest_both(&fa, &fb).unwrap();
            assert_eq!(nn.src_to_tgt, brute(&a, &b, dim));
            assert_eq!(nn.tgt_to_src, brute(&b, &a, dim));
            let mutual = matches(&fa, &fb, true).unwrap();
            assert!(mutual.iter().all(|&[i, j]| nn.tgt_to_src[j as usize] == i));
        }
    }

    #[test]
    fn validates_input() {
        assert!(Features::new(&[1.0, 2.0, 3.0], 2).is_err());
        assert!(Features::new(&[1.0, f32::NAN], 2).is_err());
        assert!(Features::new(&[], 0).is_err());
        let a = [0.0f32; 4];
        let b = [0.0f32; 6];
        let r = nearest_both(
            &Features::new(&a, 2).unwrap(),
            &Features::new(&b, 3).unwrap(),
        );
        assert!(r.is_err());
    }
}
