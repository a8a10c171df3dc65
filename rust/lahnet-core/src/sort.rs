//! Parallel sort of indices by a `u64` key with a tie-break between equal keys.
//!
//! One parallel scatter pass buckets the items by the top bits of their key (an MSD radix
//! step), then the buckets, each small enough for cache, are sorted independently: by key,
//! then runs of equal keys by the tie-break. With a total tie-break (ending in the index)
//! the result does not depend on the bucketing or on the thread count.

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

/// Indices `0..keys.len()` sorted by `(keys[i], points[i], i)`: the window order.
pub fn sort_indices(points: &[Point], keys: &[u64]) -> Vec<u32> {
    debug_assert_eq!(points.len(), keys.len());
    let tie = |a: u32, b: u32| coord_cmp(&points[a as usize], &points[b as usize]).then(a.cmp(&b));
    sort_by_key_then(keys, tie)
        .into_par_iter()
        .map(|(_, i)| i)
        .collect()
}

/// `(key, index)` pairs sorted by key, equal keys by `tie(index_a, index_b)`.
pub fn sort_by_key_then<F>(keys: &[u64], tie: F) -> Vec<(u64, u32)>
where
    F: Fn(u32, u32) -> Ordering + Sync,
{
    let cmp = |a: &Item, b: &Item| a.0.cmp(&b.0).then_with(|| tie(a.1, b.1));
    if keys.len() < SMALL {
        let mut items: Vec<Item> = keys
            .iter()
            .enumerate()
            .map(|(i, &k)| (k, i as u32))
            .collect();
        items.par_sort_unstable_by(cmp);
        items
    } else {
        bucket_sort(keys, &tie)
    }
}

fn bucket_sort<F>(keys: &[u64], tie: &F) -> Vec<Item>
where
    F: Fn(u32, u32) -> Ordering + Sync,
{
    let n = keys.len();
    let (lo, hi) = keys
        .par_iter()
        .fold(|| (u64::MAX, 0), |(l, h), &k| (l.min(k), h.max(k)))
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
    let hists: Vec<Vec<u32>> = keys
        .par_chunks(chunk)
        .map(|c| {
            let mut h = vec![0u32; buckets];
            for &k in c {
                h[bucket(k)] += 1;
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
    keys.par_chunks(chunk)
        .zip(starts.into_par_iter())
        .enumerate()
        .for_each(|(ci, (c, mut next))| {
            for (j, &k) in c.iter().enumerate() {
                let b = bucket(k);
                // SAFETY: the (chunk, bucket) ranges computed above are disjoint and cover
                // exactly 0..n, so every slot is written once and by one thread only.
                unsafe { dst.at(next[b]).write((k, (ci * chunk + j) as u32)) };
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
            s.par_sort_unstable_by(|a, b| a.0.cmp(&b.0).then_with(|| tie(a.1, b.1)));
        } else {
            sort_small(s, tie);
        }
    });
    out
}

/// Sorts by key alone (a cheap comparison), then the runs of equal keys by `tie`.
fn sort_small<F: Fn(u32, u32) -> Ordering>(s: &mut [Item], tie: &F) {
    s.sort_unstable_by_key(|it| it.0);
    let mut i = 0;
    while i < s.len() {
        let mut j = i + 1;
        while j < s.len() && s[j].0 == s[i].0 {
            j += 1;
        }
        if j - i > 1 {
            s[i..j].sort_unstable_by(|a, b| tie(a.1, b.1));
        }
        i = j;
    }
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
        idx.sort_by(|&a, &b| {
            let (i, j) = (a as usize, b as usize);
            keys[i]
                .cmp(&keys[j])
                .then(coord_cmp(&points[i], &points[j]))
                .then(a.cmp(&b))
        });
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
