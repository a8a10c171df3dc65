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

mod avx2;
use std::sync::atomic::{AtomicI32, Ordering::Relaxed};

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

/// Both sides of a search: equal dimensions, and indices that fit the `u32` outputs.
fn check_sides(src: &Features, tgt: &Features) -> Result<()> {
    if src.dim != tgt.dim {
        return invalid(format!(
            "feature dimensions differ: {} vs {}",
            src.dim, tgt.dim
        ));
    }
    if src.len() > u32::MAX as usize || tgt.len() > u32::MAX as usize {
        return invalid("at most 2^32 - 1 features per side are supported");
    }
    Ok(())
}

/// Exact nearest neighbours in both directions, by the direct sum on every pair (the
/// reference the fast path is tested against, and its fallback).
pub fn nearest_both_direct(src: &Features, tgt: &Features) -> Result<NearestBoth> {
    check_sides(src, tgt)?;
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

// ---------------------------------------------------------------------------------------
// The fast path: a dot-product filter, then the exact distance on the few candidates.
//
// `approx(i, j) = |a_i|^2 + |b_j|^2 - 2 a_i . b_j` costs one fused multiply-add per
// dimension (the direct sum costs three operations) but rounds differently. Its error
// against the exact sum is at most `EPS = (8 D + 32) u (max |a|^2 + max |b|^2)` (a
// generous bound on both roundings, u = 2^-24), so the exact nearest neighbour of a row,
// and every exact tie, lies among the targets within `2 EPS` of the row's approximate
// minimum; the same for columns. Candidates are kept while scanning (a running minimum
// only falls, so nothing within the final window is missed) and re-scored exactly.
// ---------------------------------------------------------------------------------------

/// Lane groups per block of the filter: independent accumulator chains hide FMA latency.
const FILTER_GROUPS: usize = 8;
/// Targets per block.
const BLOCK: usize = LANES * FILTER_GROUPS;

struct Filter {
    /// Targets in blocks of `BLOCK`, each stored dimension-major (`[block][k][target]`),
    /// padded to whole blocks with zeros.
    groups: Vec<f32>,
    /// `|b_j|^2`, padded with NaN: every comparison with a padding lane is false, so it
    /// never passes a threshold (+inf would pass against an +inf threshold).
    norms: Vec<f32>,
    dim: usize,
    eps2: f32,
}

fn sq_norm(x: &[f32]) -> f32 {
    x.iter().fold(0.0, |s, v| s + v * v)
}

/// The exact distance of the brute-force loop.
#[inline]
fn exact(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0.0, |s, (x, y)| {
        let d = x - y;
        s + d * d
    })
}

impl Filter {
    /// `None` when a squared norm overflows (the filter bound would be meaningless).
    fn new(src: &Features, tgt: &Features) -> Option<Self> {
        let (dim, m) = (tgt.dim, tgt.len());
        let na = (0..src.len())
            .map(|i| sq_norm(src.row(i)))
            .fold(0.0f32, f32::max);
        let nb_all: Vec<f32> = (0..m).map(|j| sq_norm(tgt.row(j))).collect();
        let nb = nb_all.iter().copied().fold(0.0f32, f32::max);
        let eps = (8 * dim + 32) as f32 * (f32::EPSILON / 2.0) * (na + nb);
        if !eps.is_finite() {
            return None;
        }
        let padded = m.div_ceil(BLOCK) * BLOCK;
        let mut groups = vec![0.0f32; padded * dim];
        for j in 0..m {
            let (blk, t) = (j / BLOCK, j % BLOCK);
            for (k, &v) in tgt.row(j).iter().enumerate() {
                groups[(blk * dim + k) * BLOCK + t] = v;
            }
        }
        let mut norms = vec![f32::NAN; padded];
        norms[..m].copy_from_slice(&nb_all);
        Some(Self {
            groups,
            norms,
            dim,
            eps2: 2.0 * eps,
        })
    }

    fn blocks(&self) -> usize {
        self.norms.len() / BLOCK
    }
}

/// Running approximate column minima, shared by all tasks so that each column's minimum
/// falls as fast as anywhere (a task starting from its own bound would record a column
/// again for every task). Stored as integers that order like IEEE total order.
struct SharedMin(Vec<AtomicI32>);

#[inline(always)]
fn order_key(x: f32) -> i32 {
    let b = x.to_bits() as i32;
    b ^ ((((b >> 31) as u32) >> 1) as i32)
}

impl SharedMin {
    fn new(bound: &[f32]) -> Self {
        Self(
            bound
                .iter()
                .map(|&b| AtomicI32::new(order_key(b)))
                .collect(),
        )
    }

    #[inline(always)]
    fn get(&self, j: usize) -> f32 {
        let k = self.0[j].load(Relaxed);
        f32::from_bits((k ^ ((((k >> 31) as u32) >> 1) as i32)) as u32) // the key is an involution
    }

    #[inline(always)]
    fn lower(&self, j: usize, d: f32) {
        self.0[j].fetch_min(order_key(d), Relaxed);
    }
}

/// `(column, row, approximate distance)` of the column candidates a task recorded.
type Seen = Vec<(u32, u32, f32)>;

/// Dot products of `R` rows with a block of targets (`[k][target]`), each summed over
/// `k` in order; every target vector loaded serves all `R` rows, and fixed-size chunks keep
/// the loop free of bounds checks. The block is done in halves to bound register use.
#[inline(always)]
fn dot_rows<const R: usize>(a: [&[f32]; R], block: &[f32]) -> [[[f32; LANES]; FILTER_GROUPS]; R] {
    let mut acc = [[[0.0f32; LANES]; FILTER_GROUPS]; R];
    let dim = a[0].len();
    for half in 0..2 {
        let groups = half * FILTER_GROUPS / 2..(half + 1) * FILTER_GROUPS / 2;
        for (k, bk) in block.chunks_exact(BLOCK).enumerate().take(dim) {
            let x: [f32; R] = std::array::from_fn(|r| a[r][k]);
            for q in groups.clone() {
                for l in 0..LANES {
                    let b = bk[q * LANES + l];
                    for r in 0..R {
                        acc[r][q][l] += x[r] * b;
                    }
                }
            }
        }
    }
    acc
}

/// The state of one slab's scan: its rows, their norms and running minima, and a plain
/// copy of the shared column minima for the tile in hand (read with vector loads; it may
/// lag behind the shared values, which only admits extra candidates).
struct SlabScan<'a> {
    f: &'a Filter,
    /// The shared column minima; `None`: rows alone (no column is tested or recorded).
    mins: Option<&'a SharedMin>,
    seen: &'a mut Seen,
    rows: Vec<usize>,
    norms: Vec<f32>,
    row_min: Vec<f32>,
    local_min: Vec<f32>,
}

impl<'a> SlabScan<'a> {
    fn new(
        src: &Features,
        f: &'a Filter,
        rows: Range<usize>,
        mins: Option<&'a SharedMin>,
        seen: &'a mut Seen,
    ) -> Self {
        let rows: Vec<usize> = rows.collect();
        let norms = rows.iter().map(|&i| sq_norm(src.row(i))).collect();
        let row_min = vec![f32::INFINITY; rows.len()];
        Self {
            f,
            mins,
            seen,
            rows,
            norms,
            row_min,
            local_min: vec![f32::INFINITY; f.norms.len()],
        }
    }

    /// `(first, end)` block ranges of tiles that fit L1.
    fn tiles(&self) -> Vec<(usize, usize)> {
        let tile = (TILE_BYTES / (BLOCK * self.f.dim * 4)).max(1);
        let blocks = self.f.blocks();
        (0..blocks)
            .step_by(tile)
            .map(|t| (t, (t + tile).min(blocks)))
            .collect()
    }

    fn refresh(&mut self, t0: usize, t1: usize) {
        if let Some(mins) = self.mins {
            for j in t0 * BLOCK..t1 * BLOCK {
                self.local_min[j] = mins.get(j);
            }
        }
    }

    /// `R` slab rows from `first` (a short last group repeats its last row) and how many
    /// of them are distinct.
    fn group<const R: usize>(&self, first: usize) -> ([usize; R], usize) {
        let last = self.rows.len() - 1;
        (
            std::array::from_fn(|r| (first + r).min(last)),
            (self.rows.len() - first).min(R),
        )
    }

    /// Records the candidates among approximate distances `d` of slab row `r` to the
    /// targets from `j0` on: within the window of the row's or the column's running minimum.
    fn record(&mut self, r: usize, j0: usize, d: &[f32], cands: &mut Vec<(f32, u32)>) {
        let eps2 = self.f.eps2;
        for (t, &dt) in d.iter().enumerate() {
            let j = j0 + t;
            if dt <= self.row_min[r] + eps2 {
                cands.push((dt, j as u32));
                self.row_min[r] = self.row_min[r].min(dt);
            }
            if let Some(mins) = self.mins.filter(|_| dt <= self.local_min[j] + eps2) {
                self.seen.push((j as u32, self.rows[r] as u32, dt));
                self.local_min[j] = self.local_min[j].min(dt);
                mins.lower(j, dt);
            }
        }
    }

    /// Drops the row candidates that fell out of the final window.
    fn finish(self, out: &mut [Vec<(f32, u32)>]) {
        for (cands, &m) in out.iter_mut().zip(&self.row_min) {
            cands.retain(|c| c.0 <= m + self.f.eps2);
        }
    }
}

/// Bytes of target features kept hot while a slab of rows passes over them (about L1).
const TILE_BYTES: usize = 32 * 1024;

/// The filter over a slab of rows. Targets are visited in tiles small enough for L1, and
/// every pair of rows of the slab passes over a tile before the next one is loaded: the
/// dot products are then bound by FMA throughput, not by streaming targets from L2.
#[inline(always)]
fn filter_rows<const R: usize>(
    src: &Features,
    f: &Filter,
    rows: Range<usize>,
    mins: &SharedMin,
    seen: &mut Seen,
    out: &mut [Vec<(f32, u32)>],
) {
    let mut scan = SlabScan::new(src, f, rows, Some(mins), seen);
    let dim = f.dim;
    for (t0, t1) in scan.tiles() {
        scan.refresh(t0, t1);
        for first in (0..scan.rows.len()).step_by(R) {
            let (group, distinct) = scan.group::<R>(first);
            for blk in t0..t1 {
                let block = &f.groups[blk * dim * BLOCK..(blk + 1) * dim * BLOCK];
                let accs = dot_rows::<R>(group.map(|r| src.row(scan.rows[r])), block);
                for (&r, acc) in group.iter().zip(&accs).take(distinct) {
                    for (q, acc_q) in acc.iter().enumerate() {
                        let j0 = (blk * FILTER_GROUPS + q) * LANES;
                        let nb = &f.norms[j0..j0 + LANES];
                        let na = scan.norms[r];
                        let d: [f32; LANES] = std::array::from_fn(|l| na + nb[l] - 2.0 * acc_q[l]);
                        // A branch-free test of all lanes first: almost every group fails it.
                        let (row_thr, cm) =
                            (scan.row_min[r] + f.eps2, &scan.local_min[j0..j0 + LANES]);
                        let mut hit = false;
                        for l in 0..LANES {
                            hit |= (d[l] <= row_thr) | (d[l] <= cm[l] + f.eps2);
                        }
                        if hit {
                            scan.record(r, j0, &d, &mut out[r]);
                        }
                    }
                }
            }
        }
    }
    scan.finish(out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn filter_rows_avx512(
    src: &Features,
    f: &Filter,
    rows: Range<usize>,
    mins: &SharedMin,
    seen: &mut Seen,
    out: &mut [Vec<(f32, u32)>],
) {
    // The same filter as `filter_rows`, written with AVX-512 intrinsics: four rows by one
    // block of 64 targets per step (16 accumulators, every target vector loaded once for
    // four rows), then a masked test of each row's 64 distances.
    use std::arch::x86_64::*;
    const R: usize = 4;
    let mut scan = SlabScan::new(src, f, rows, Some(mins), seen);
    let dim = f.dim;
    let eps2 = _mm512_set1_ps(f.eps2);
    let mut d = [0.0f32; BLOCK];
    for (t0, t1) in scan.tiles() {
        scan.refresh(t0, t1);
        for first in (0..scan.rows.len()).step_by(R) {
            let (group, distinct) = scan.group::<R>(first);
            let a: [&[f32]; R] = group.map(|r| src.row(scan.rows[r]));
            for blk in t0..t1 {
                let block = &f.groups[blk * dim * BLOCK..(blk + 1) * dim * BLOCK];
                let mut acc = [[_mm512_setzero_ps(); 4]; R];
                for (k, bk) in block.chunks_exact(BLOCK).enumerate() {
                    let p = bk.as_ptr();
                    // SAFETY: `bk` holds BLOCK = 64 floats, four unaligned 16-lane loads.
                    let b = unsafe {
                        [
                            _mm512_loadu_ps(p),
                            _mm512_loadu_ps(p.add(16)),
                            _mm512_loadu_ps(p.add(32)),
                            _mm512_loadu_ps(p.add(48)),
                        ]
                    };
                    for r in 0..R {
                        let x = _mm512_set1_ps(a[r][k]);
                        for q in 0..4 {
                            acc[r][q] = _mm512_fmadd_ps(x, b[q], acc[r][q]);
                        }
                    }
                }
                let j0 = blk * BLOCK;
                for (&row, acc_r) in group.iter().zip(&acc).take(distinct) {
                    let na = _mm512_set1_ps(scan.norms[row]);
                    let thr = _mm512_set1_ps(scan.row_min[row] + f.eps2);
                    let mut hit: u16 = 0;
                    let mut dv = [_mm512_setzero_ps(); 4];
                    for q in 0..4 {
                        // SAFETY: norms and local_min hold whole blocks (padded lengths).
                        let (nb, cm) = unsafe {
                            (
                                _mm512_loadu_ps(f.norms.as_ptr().add(j0 + 16 * q)),
                                _mm512_loadu_ps(scan.local_min.as_ptr().add(j0 + 16 * q)),
                            )
                        };
                        // (na + nb) - 2 acc, as the portable path.
                        dv[q] =
                            _mm512_sub_ps(_mm512_add_ps(na, nb), _mm512_add_ps(acc_r[q], acc_r[q]));
                        hit |= _mm512_cmp_ps_mask::<_CMP_LE_OQ>(dv[q], thr)
                            | _mm512_cmp_ps_mask::<_CMP_LE_OQ>(dv[q], _mm512_add_ps(cm, eps2));
                    }
                    if hit != 0 {
                        for (q, v) in dv.iter().enumerate() {
                            // SAFETY: 16 floats into the 64-float buffer at 16 q.
                            unsafe { _mm512_storeu_ps(d.as_mut_ptr().add(16 * q), *v) };
                        }
                        scan.record(row, j0, &d, &mut out[row]);
                    }
                }
            }
        }
    }
    scan.finish(out);
}

/// The filter's instruction-set paths; every one keeps the same candidates' guarantee.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    Portable,
    Avx2Fma,
    Avx512,
}

impl Path {
    /// Source rows per parallel task: whole register tiles, several per L1 tile of targets.
    fn slab(self) -> usize {
        match self {
            Path::Avx2Fma => avx2::SLAB,
            _ => SLAB,
        }
    }

    /// The paths this CPU can run, fastest last.
    fn available() -> Vec<Path> {
        let mut out = vec![Path::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            let fma = std::arch::is_x86_feature_detected!("fma");
            if avx2::available() {
                out.push(Path::Avx2Fma);
            }
            if fma && std::arch::is_x86_feature_detected!("avx512f") {
                out.push(Path::Avx512);
            }
        }
        out
    }
}

fn run_filter(
    path: Path,
    src: &Features,
    f: &Filter,
    rows: Range<usize>,
    mins: &SharedMin,
    seen: &mut Seen,
    out: &mut [Vec<(f32, u32)>],
) {
    match path {
        // SAFETY: `Path::available` offered these paths only where the CPU has the
        // features. Only the filter uses fused operations; the error bound covers every
        // path and the final distances are the exact sums either way.
        #[cfg(target_arch = "x86_64")]
        Path::Avx512 => unsafe { filter_rows_avx512(src, f, rows, mins, seen, out) },
        #[cfg(target_arch = "x86_64")]
        Path::Avx2Fma => unsafe { avx2::filter_tiles(src, f, rows, Some(mins), seen, out) },
        _ => filter_rows::<2>(src, f, rows, mins, seen, out),
    }
}

/// Per column, the approximate distance to the nearest of a few sample rows (the same
/// formula as the filter, so within its error bound of a real distance): a valid starting
/// minimum, since a running minimum that only falls stays above the final one minus the
/// bound, and candidates within the window are still all kept.
fn column_bounds(src: &Features, tgt: &Features, f: &Filter) -> Vec<f32> {
    let n = src.len();
    let samples: Vec<usize> = (0..8.min(n)).map(|s| s * n / 8.min(n)).collect();
    let mut bound = vec![f32::INFINITY; f.norms.len()];
    bound
        .par_iter_mut()
        .enumerate()
        .take(tgt.len())
        .for_each(|(j, b)| {
            let bj = tgt.row(j);
            for &i in &samples {
                let a = src.row(i);
                let dot = a.iter().zip(bj).fold(0.0f32, |s, (x, y)| s + x * y);
                *b = b.min(sq_norm(a) + f.norms[j] - 2.0 * dot);
            }
        });
    bound
}

/// The exact nearest of `candidates` for row `a` of `side`, lowest index on ties.
fn best_exact(a: &[f32], side: &Features, candidates: impl Iterator<Item = u32>) -> (f32, u32) {
    candidates.fold((f32::INFINITY, u32::MAX), |best, j| {
        let d = exact(a, side.row(j as usize));
        if better((d, j), best) {
            (d, j)
        } else {
            best
        }
    })
}

/// The exact nearest of every row's filter candidates `(approximate distance, target)`.
fn rescore_rows(src: &Features, tgt: &Features, cands: &[Vec<(f32, u32)>]) -> Vec<(f32, u32)> {
    cands
        .par_iter()
        .enumerate()
        .map(|(i, c)| best_exact(src.row(i), tgt, c.iter().map(|&(_, j)| j)))
        .collect()
}

/// Exact nearest neighbours in both directions through the filter; `None` when the
/// features are too large for its error bound.
fn nearest_both_filtered(src: &Features, tgt: &Features) -> Option<NearestBoth> {
    let fastest = *Path::available().last().expect("the portable path");
    nearest_both_filtered_on(fastest, src, tgt)
}

fn nearest_both_filtered_on(path: Path, src: &Features, tgt: &Features) -> Option<NearestBoth> {
    let f = Filter::new(src, tgt)?;
    let (n, m) = (src.len(), tgt.len());
    let mut row_cands: Vec<Vec<(f32, u32)>> = vec![Vec::new(); n];
    let mins = SharedMin::new(&column_bounds(src, tgt, &f));
    let slab = path.slab();
    let seen = row_cands
        .par_chunks_mut(slab)
        .enumerate()
        .fold(Seen::new, |mut seen, (s, out)| {
            let start = s * slab;
            run_filter(
                path,
                src,
                &f,
                start..start + out.len(),
                &mins,
                &mut seen,
                out,
            );
            seen
        })
        .reduce(Seen::new, |mut a, b| {
            a.extend(b);
            a
        });
    let rows = rescore_rows(src, tgt, &row_cands);
    let mut seen: Vec<(u32, u32)> = seen
        .into_par_iter()
        .filter(|&(j, _, d)| d <= mins.get(j as usize) + f.eps2)
        .map(|(j, i, _)| (j, i))
        .collect();
    seen.par_sort_unstable();
    let starts: Vec<usize> = (0..=m)
        .map(|j| seen.partition_point(|&(c, _)| (c as usize) < j))
        .collect();
    let col_best: Vec<(f32, u32)> = (0..m)
        .into_par_iter()
        .map(|j| {
            best_exact(
                tgt.row(j),
                src,
                seen[starts[j]..starts[j + 1]].iter().map(|&(_, i)| i),
            )
        })
        .collect();
    let (src_dist, src_to_tgt) = rows.into_iter().map(|(d, j)| (d, index_or_zero(j))).unzip();
    let (tgt_dist, tgt_to_src) = col_best
        .into_iter()
        .map(|(d, i)| (d, index_or_zero(i)))
        .unzip();
    Some(NearestBoth {
        src_to_tgt,
        src_dist,
        tgt_to_src,
        tgt_dist,
    })
}

/// Exact nearest neighbours in both directions.
pub fn nearest_both(src: &Features, tgt: &Features) -> Result<NearestBoth> {
    if src.dim != tgt.dim || src.is_empty() || tgt.is_empty() {
        return nearest_both_direct(src, tgt);
    }
    match nearest_both_filtered(src, tgt) {
        Some(nn) => Ok(nn),
        None => nearest_both_direct(src, tgt),
    }
}

/// `(source, target)` pairs: every source row with its nearest target, or with
/// `mutual` only the pairs that are each other's nearest neighbour.
pub fn matches(src: &Features, tgt: &Features, mutual: bool) -> Result<Vec<[u32; 2]>> {
    if !mutual && src.dim == tgt.dim && !src.is_empty() && !tgt.is_empty() {
        check_sides(src, tgt)?;
        // One direction only: no column minima to keep.
        if let Some(rows) = avx2::nearest_rows(src, tgt) {
            return Ok(rows
                .iter()
                .enumerate()
                .map(|(i, &(j, _))| [i as u32, j])
                .collect());
        }
    }
    let nn = nearest_both(src, tgt)?;
    Ok(nn
        .src_to_tgt
        .iter()
        .enumerate()
        .filter(|&(i, &j)| !mutual || nn.tgt_to_src[j as usize] == i as u32)
        .map(|(i, &j)| [i as u32, j])
        .collect())
}

/// The `k` nearest targets of every source row as `(source, target)` pairs, row by row,
/// nearest first; ties go to the lowest target index (the brute-force order, exact as
/// [`nearest_both_direct`]). Rows get `min(k, targets)` pairs. Direct sums on every pair:
/// O(N M D) time, O(M) memory per task.
pub fn nearest_k(src: &Features, tgt: &Features, k: usize) -> Result<Vec<[u32; 2]>> {
    check_sides(src, tgt)?;
    if k == 0 {
        return invalid("k must be at least 1");
    }
    let (n, m) = (src.len(), tgt.len());
    let k = k.min(m);
    if n == 0 || k == 0 {
        return Ok(vec![]);
    }
    let tgt_t = Transposed::new(tgt);
    let mut out = vec![[0u32; 2]; n * k];
    out.par_chunks_mut(SLAB * k)
        .enumerate()
        .for_each(|(s, chunk)| k_slab(src, &tgt_t, m, s * SLAB, k, chunk));
    Ok(out)
}

/// `k` nearest targets of the rows from `first` on, written into `out` (`k` per row).
fn k_slab(
    src: &Features,
    tgt: &Transposed,
    m: usize,
    first: usize,
    k: usize,
    out: &mut [[u32; 2]],
) {
    let padded = tgt.groups.len() / (tgt.dim * LANES);
    let mut dist = vec![0.0f32; padded * LANES];
    let mut best: Vec<(f32, u32)> = Vec::with_capacity(k + 1);
    for (r, slot) in out.chunks_mut(k).enumerate() {
        let i = first + r;
        let a = src.row(i);
        for g0 in (0..padded).step_by(GROUPS) {
            let d = group_dist(a, tgt.groups_from(g0), tgt.dim);
            for (q, dq) in d.iter().enumerate() {
                dist[(g0 + q) * LANES..(g0 + q + 1) * LANES].copy_from_slice(dq);
            }
        }
        best.clear();
        for (j, &d) in dist[..m].iter().enumerate() {
            // Ascending j: a later target displaces an entry only when strictly closer.
            if best.len() < k || d < best[k - 1].0 {
                let at = best.partition_point(|&(b, _)| b <= d);
                best.insert(at, (d, j as u32));
                best.truncate(k);
            }
        }
        // NaN-free inputs give k finite-or-inf entries; an all-inf row keeps the first k.
        for (o, &(_, j)) in slot.iter_mut().zip(&best) {
            *o = [i as u32, j];
        }
    }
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
    fn nearest_k_equals_a_sorted_brute_force() {
        let mut rng = SplitMix64::new(7);
        for &(n, m, dim, k) in &[
            (37, 53, 32, 3),
            (100, 9, 3, 4),
            (5, 2, 1, 3),
            (70, 200, 7, 1),
        ] {
            // A coarse grid makes equal distances common: ties must go to the lowest index.
            let a: Vec<f32> = (0..n * dim).map(|_| (rng.next_u64() % 5) as f32).collect();
            let b: Vec<f32> = (0..m * dim).map(|_| (rng.next_u64() % 5) as f32).collect();
            let (fa, fb) = (
                Features::new(&a, dim).unwrap(),
                Features::new(&b, dim).unwrap(),
            );
            let got = nearest_k(&fa, &fb, k).unwrap();
            let kk = k.min(m);
            assert_eq!(got.len(), n * kk);
            for i in 0..n {
                let mut all: Vec<(f32, u32)> = (0..m)
                    .map(|j| (exact(fa.row(i), fb.row(j)), j as u32))
                    .collect();
                all.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
                let want: Vec<[u32; 2]> = all[..kk].iter().map(|&(_, j)| [i as u32, j]).collect();
                assert_eq!(&got[i * kk..(i + 1) * kk], &want[..], "n={n} m={m} row {i}");
            }
            // The first of every row is the nearest neighbour of `matches`.
            let nn = matches(&fa, &fb, false).unwrap();
            for i in 0..n {
                assert_eq!(got[i * kk], nn[i]);
            }
        }
        let a = [0.0f32; 4];
        let f = Features::new(&a, 2).unwrap();
        assert!(nearest_k(&f, &f, 0).is_err());
        let g = Features::new(&a, 1).unwrap();
        assert!(nearest_k(&f, &g, 1).is_err());
        assert!(nearest_k(&f, &Features::new(&[], 2).unwrap(), 2)
            .unwrap()
            .is_empty());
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
            assert_eq!(nn, nearest_both_direct(&fa, &fb).unwrap());
            assert_eq!(nn.src_to_tgt, brute(&a, &b, dim));
            assert_eq!(nn.tgt_to_src, brute(&b, &a, dim));
            let mutual = matches(&fa, &fb, true).unwrap();
            assert!(mutual.iter().all(|&[i, j]| nn.tgt_to_src[j as usize] == i));
        }
    }

    /// `len` values on a coarse grid (equal distances are common) or uniform in ±0.5.
    fn draw(rng: &mut SplitMix64, len: usize, grid: bool) -> Vec<f32> {
        (0..len)
            .map(|_| {
                if grid {
                    (rng.next_u64() % 3) as f32
                } else {
                    rng.uniform() as f32 - 0.5
                }
            })
            .collect()
    }

    #[test]
    fn filter_path_equals_direct_on_large_inputs() {
        // Many slabs (an odd last one), several tiles and blocks, ties and unit vectors.
        let mut rng = SplitMix64::new(6);
        for &(n, m, dim, grid) in &[
            (1001, 3000, 32, true),
            (777, 2100, 5, false),
            (257, 64, 32, false),
        ] {
            let (a, b) = (draw(&mut rng, n * dim, grid), draw(&mut rng, m * dim, grid));
            let (fa, fb) = (
                Features::new(&a, dim).unwrap(),
                Features::new(&b, dim).unwrap(),
            );
            let direct = nearest_both_direct(&fa, &fb).unwrap();
            // Every instruction-set path this CPU has (portable, AVX2 tiles, AVX-512).
            for path in Path::available() {
                let fast = nearest_both_filtered_on(path, &fa, &fb).expect("finite norms");
                assert_eq!(fast, direct, "{path:?}: {n} x {m} x {dim}");
            }
        }
    }

    #[test]
    fn one_sided_tiles_equal_the_direct_sum() {
        // Odd row counts (a short last tile and slab), targets not a whole block, ties.
        let mut rng = SplitMix64::new(11);
        for &(n, m, dim, grid) in &[
            (1001, 3000, 32, true),
            (97, 2100, 5, false),
            (7, 64, 32, false),
            (200, 17, 1, true),
            (13, 130, 64, false),
        ] {
            let (a, b) = (draw(&mut rng, n * dim, grid), draw(&mut rng, m * dim, grid));
            let (fa, fb) = (
                Features::new(&a, dim).unwrap(),
                Features::new(&b, dim).unwrap(),
            );
            let direct = nearest_both_direct(&fa, &fb).unwrap();
            if let Some(rows) = avx2::nearest_rows(&fa, &fb) {
                let (j, d): (Vec<u32>, Vec<f32>) = rows.into_iter().unzip();
                assert_eq!(j, direct.src_to_tgt, "{n} x {m} x {dim}");
                assert_eq!(d, direct.src_dist, "{n} x {m} x {dim}");
            }
            let want: Vec<[u32; 2]> = direct
                .src_to_tgt
                .iter()
                .enumerate()
                .map(|(i, &j)| [i as u32, j])
                .collect();
            assert_eq!(matches(&fa, &fb, false).unwrap(), want);
        }
        // Squared norms too large for the filter's bound: the two-direction fallback.
        let a = [1e30f32, 0.0, 0.0, 1e30];
        let fa = Features::new(&a, 2).unwrap();
        assert!(avx2::nearest_rows(&fa, &fa).is_none());
        assert_eq!(matches(&fa, &fa, false).unwrap(), vec![[0, 0], [1, 1]]);
    }

    #[test]
    fn huge_values_fall_back_to_the_direct_sum() {
        let a = [1e30f32, 0.0, 0.0, 1e30];
        let fa = Features::new(&a, 2).unwrap();
        assert!(nearest_both_filtered(&fa, &fa).is_none());
        assert_eq!(nearest_both(&fa, &fa).unwrap().src_to_tgt, vec![0, 1]);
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
