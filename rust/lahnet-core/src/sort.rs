//! Parallel sort of point indices by a `u64` key with an exact-coordinate tie-break.
//!
//! One parallel scatter pass buckets the items by the top bits of their key (an MSD radix
//! step), then the buckets, each small enough for cache, are sorted independently with the
//! full comparator. The order is a total one, `(key, coordinates, index)`, so the result
//! does not depend on the bucketing or on the thread count.

use crate::points::Point;
use crate::windows::coord_cmp;
use rayon::prelude::*;
use std::cmp::Ordering;

type Item = (u64, u32);

/// Below this many items a plain parallel comparison sort is as fast.
const SMALL: usize = 1 << 14;
/// Aim for this many items per bucket.
const PER_BUCKET: usize = 256;
/// Scatter chunks: enough to keep every thread busy, few enough for cheap histograms.
const CHUNKS: usize = 64;

#[inline]
fn cmp(points: &[Point], a: &Item, b: &Item) -> Ordering {
    a.0.cmp(&b.0)
        .then_with(|| coord_cmp(&points[a.1 as usize], &points[b.1 as usize]))
        .then(a.1.cmp(&b.1))
}

/// Indices `0..keys.len()` sorted by `(keys[i], points[i], i)`.
pub fn sort_indices(points: &[Point], keys: &[u64]) -> Vec<u32> {
    debug_assert_eq!(points.len(), keys.len());
    let mut items: Vec<Item> = keys
        .par_iter()
        .enumerate()
        .map(|(i, &k)| (k, i as u32))
        .collect();
    if items.len() < SMALL {
        items.par_sort_unstable_by(|a, b| cmp(points, a, b));
    } else {
        items = bucket_sort(points, items);
    }
    items.into_par_iter().map(|(_, i)| i).collect()
}

fn bucket_sort(points: &[Point], items: Vec<Item>) -> Vec<Item> {
    let n = items.len();
    let (lo, hi) = items
        .par_iter()
        .fold(|| (u64::MAX, 0), |(l, h), it| (l.min(it.0), h.max(it.0)))
        .reduce(|| (u64::MAX, 0), |(l, h), (l2, h2)| (l.min(l2), h.max(h2)));
    let range_bits = u64::BITS - (hi - lo).leading_zeros();
    let bucket_bits = (n / PER_BUCKET)
        .max(2)
        .ilog2()
        .clamp(1, 16)
        .min(range_bits.max(1));
    let shift = range_bits.saturating_sub(bucket_bits);
    let buckets = 1usize << bucket_bits;
    let bucket = |k: u64| ((k - lo) >> shift) as usize;

    // Histogram of every chunk, then each chunk's start offset inside every bucket.
    let chunk = n.div_ceil(CHUNKS);
    let hists: Vec<Vec<u32>> = items
        .par_chunks(chunk)
        .map(|c| {
            let mut h = vec![0u32; buckets];
            for it in c {
                h[bucket(it.0)] += 1;
            }
            h
        })
        .collect();
    let mut starts = vec![vec![0usize; buckets]; hists.len()];
    let mut bounds = vec![0usize; buckets + 1];
    let mut at = 0usize;
    for b in 0..buckets {
        bounds[b] = at;
        for (c, h) in hists.iter().enumerate() {
            starts[c][b] = at;
            at += h[b] as usize;
        }
    }
    bounds[buckets] = n;

    let mut out: Vec<Item> = Vec::with_capacity(n);
    let dst = SyncPtr(out.as_mut_ptr());
    items
        .par_chunks(chunk)
        .zip(starts.into_par_iter())
        .for_each(|(c, mut next)| {
            for it in c {
                let b = bucket(it.0);
                // SAFETY: the (chunk, bucket) ranges computed above are disjoint and cover
                // exactly 0..n, so every slot is written once and by one thread only.
                unsafe { dst.at(next[b]).write(*it) };
                next[b] += 1;
            }
        });
    // SAFETY: all n slots were initialised by the scatter.
    unsafe { out.set_len(n) };

    let mut slices = Vec::with_capacity(buckets);
    let mut rest = out.as_mut_slice();
    for b in 0..buckets {
        let (head, tail) = rest.split_at_mut(bounds[b + 1] - bounds[b]);
        slices.push(head);
        rest = tail;
    }
    let big = n / rayon::current_num_threads().max(1) / 4;
    slices.into_par_iter().for_each(|s| {
        if s.len() > big {
            s.par_sort_unstable_by(|a, b| cmp(points, a, b));
        } else {
            s.sort_unstable_by(|a, b| cmp(points, a, b));
        }
    });
    out
}

#[derive(Clone, Copy)]
struct SyncPtr(*mut Item);

impl SyncPtr {
    /// A method (not field access) so that closures capture the `Sync` wrapper.
    #[inline]
    unsafe fn at(self, i: usize) -> *mut Item {
        unsafe { self.0.add(i) }
    }
}
// SAFETY: used only for the disjoint writes of the scatter above.
unsafe impl Send for SyncPtr {}
unsafe impl Sync for SyncPtr {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn reference(points: &[Point], keys: &[u64]) -> Vec<u32> {
        let mut idx: Vec<u32> = (0..keys.len() as u32).collect();
        idx.sort_by(|&a, &b| cmp(points, &(keys[a as usize], a), &(keys[b as usize], b)));
        idx
    }

    #[test]
    fn matches_a_plain_sort_on_skewed_keys() {
        let mut rng = SplitMix64::new(1);
        for &(n, modulus) in &[
            (100_000usize, u64::MAX),
            (70_000, 1000),
            (50_000, 1),
            (40_000, 1 << 40),
        ] {
            let points: Vec<Point> = (0..n)
                .map(|_| [(rng.next_u64() % 7) as f32, 0.5, 1.0])
                .collect();
            let keys: Vec<u64> = (0..n).map(|_| rng.next_u64() % modulus).collect();
            assert_eq!(
                sort_indices(&points, &keys),
                reference(&points, &keys),
                "n {n} mod {modulus}"
            );
        }
    }

    #[test]
    fn small_inputs() {
        assert!(sort_indices(&[], &[]).is_empty());
        let p = [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        assert_eq!(sort_indices(&p, &[5, 5, 5]), vec![1, 2, 0]);
    }
}
