//! The filter of the parent module in AVX2 register tiles, for both directions and for the
//! nearest target of every source row alone (`matches(.., mutual = false)`, what sc2
//! scores match with; no column minima to keep).
//!
//! A tile is 6 source rows × 16 targets: 12 accumulators, each target vector loaded once
//! for six rows (the portable kernel loads one per two rows). Every accumulator sums `k`
//! in order with fused multiply-adds, so the approximate distances are the numbers the
//! parent's error bound covers, and candidates are recorded and re-scored with the exact
//! sum as on every other path: the results are the brute-force nearest neighbours, ties to
//! the lowest index.

use super::{index_or_zero, rescore_rows, Features, Filter, Seen, SharedMin, SlabScan, BLOCK};
use rayon::prelude::*;

/// Source rows per register tile.
const ROWS: usize = 6;
/// Targets per register tile (two AVX2 vectors).
const WIDTH: usize = 16;
/// Source rows per parallel task: 16 tiles pass over each L1 tile of targets.
pub(super) const SLAB: usize = 16 * ROWS;

/// Whether this CPU runs the tiles.
pub(super) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `(nearest target, exact distance)` of every source row, or `None` where this path does
/// not apply (no AVX2 + FMA, or squared norms too large for the filter's bound).
pub(super) fn nearest_rows(src: &Features, tgt: &Features) -> Option<Vec<(u32, f32)>> {
    if !available() {
        return None;
    }
    let f = Filter::new(src, tgt)?;
    let mut cands: Vec<Vec<(f32, u32)>> = vec![Vec::new(); src.len()];
    cands.par_chunks_mut(SLAB).enumerate().for_each(|(s, out)| {
        let start = s * SLAB;
        let mut unused = Seen::new();
        // SAFETY: `available` checked AVX2 and FMA.
        unsafe { filter_tiles(src, &f, start..start + out.len(), None, &mut unused, out) }
    });
    let rows = rescore_rows(src, tgt, &cands);
    Some(
        rows.into_iter()
            .map(|(d, j)| (index_or_zero(j), d))
            .collect(),
    )
}

/// The filter over a slab of rows (`mins`: the shared column minima, or `None` for rows
/// alone), as `filter_rows` of the parent. Caller: the CPU has AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn filter_tiles(
    src: &Features,
    f: &Filter,
    rows: std::ops::Range<usize>,
    mins: Option<&SharedMin>,
    seen: &mut Seen,
    out: &mut [Vec<(f32, u32)>],
) {
    use std::arch::x86_64::*;
    let cols = mins.is_some();
    let mut scan = SlabScan::new(src, f, rows, mins, seen);
    let dim = f.dim;
    let eps2 = _mm256_set1_ps(f.eps2);
    let mut d = [0.0f32; WIDTH];
    for (t0, t1) in scan.tiles() {
        scan.refresh(t0, t1);
        for first in (0..scan.rows.len()).step_by(ROWS) {
            // A short last tile repeats its last row; only `distinct` rows are recorded.
            let (group, distinct) = scan.group::<ROWS>(first);
            let a: [*const f32; ROWS] = group.map(|r| src.row(scan.rows[r]).as_ptr());
            for blk in t0..t1 {
                let block = f.groups.as_ptr().add(blk * dim * BLOCK);
                for sub in (0..BLOCK).step_by(WIDTH) {
                    let mut acc = [[_mm256_setzero_ps(); 2]; ROWS];
                    for k in 0..dim {
                        // SAFETY: a block holds `dim` rows of BLOCK floats, a source row
                        // `dim` floats.
                        let p = block.add(k * BLOCK + sub);
                        let b = [_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))];
                        for r in 0..ROWS {
                            let x = _mm256_broadcast_ss(&*a[r].add(k));
                            acc[r][0] = _mm256_fmadd_ps(x, b[0], acc[r][0]);
                            acc[r][1] = _mm256_fmadd_ps(x, b[1], acc[r][1]);
                        }
                    }
                    let j0 = blk * BLOCK + sub;
                    // SAFETY: norms and the column minima hold whole blocks (norms padded
                    // with NaN, which never passes a threshold).
                    let nb = [
                        _mm256_loadu_ps(f.norms.as_ptr().add(j0)),
                        _mm256_loadu_ps(f.norms.as_ptr().add(j0 + 8)),
                    ];
                    // The column thresholds as they stand before this tile's rows: a lag
                    // only admits extra candidates (`record` tests again).
                    let cm = [0, 8].map(|h| {
                        let m = _mm256_loadu_ps(scan.local_min.as_ptr().add(j0 + h));
                        _mm256_add_ps(m, eps2)
                    });
                    for (&row, acc_r) in group.iter().zip(&acc).take(distinct) {
                        let na = _mm256_set1_ps(scan.norms[row]);
                        let thr = _mm256_set1_ps(scan.row_min[row] + f.eps2);
                        // (na + nb) - 2 acc, as the portable path.
                        let dv = [0, 1].map(|h| {
                            _mm256_sub_ps(
                                _mm256_add_ps(na, nb[h]),
                                _mm256_add_ps(acc_r[h], acc_r[h]),
                            )
                        });
                        let mut hit = _mm256_or_ps(
                            _mm256_cmp_ps::<_CMP_LE_OQ>(dv[0], thr),
                            _mm256_cmp_ps::<_CMP_LE_OQ>(dv[1], thr),
                        );
                        if cols {
                            hit = _mm256_or_ps(hit, _mm256_cmp_ps::<_CMP_LE_OQ>(dv[0], cm[0]));
                            hit = _mm256_or_ps(hit, _mm256_cmp_ps::<_CMP_LE_OQ>(dv[1], cm[1]));
                        }
                        if _mm256_movemask_ps(hit) != 0 {
                            _mm256_storeu_ps(d.as_mut_ptr(), dv[0]);
                            _mm256_storeu_ps(d.as_mut_ptr().add(8), dv[1]);
                            scan.record(row, j0, &d, &mut out[row]);
                        }
                    }
                }
            }
        }
    }
    scan.finish(out);
}

/// Not reached: `available` is false off x86_64.
#[cfg(not(target_arch = "x86_64"))]
pub(super) unsafe fn filter_tiles(
    _: &Features,
    _: &Filter,
    _: std::ops::Range<usize>,
    _: Option<&SharedMin>,
    _: &mut Seen,
    _: &mut [Vec<(f32, u32)>],
) {
    unreachable!("the AVX2 tiles run on x86_64 only")
}
