//! Voxel-grid downsampling: one point per occupied voxel, the first input point that falls
//! in it (FCGF's `sparse_quantize` keeps the same one), in input order.

use crate::error::{invalid, Error, Result};
use crate::points::{check_finite, check_len, Point};
use crate::rng::{finalize, GOLDEN};
use crate::sort::sort_by_key_then;
use rayon::prelude::*;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// Voxel coordinates beyond ±2^31 mean a voxel size far too small for the cloud.
const COORD_LIMIT: f64 = 2_147_483_647.0;

/// The occupied voxels of a cloud.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct VoxelGrid {
    /// Input index of the point kept for each voxel, ascending.
    pub indices: Vec<u32>,
    /// Integer voxel coordinates `floor(p / voxel_size)` of each kept point.
    pub coords: Vec<[i32; 3]>,
}

/// The voxel of every point: `floor(p / voxel_size)` in `f64`.
pub fn voxel_coords(points: &[Point], voxel_size: f64) -> Result<Vec<[i32; 3]>> {
    check_voxel_size(voxel_size)?;
    check_len(points)?;
    // One pass: a row out of range (or not finite) becomes `OUT`, looked for afterwards.
    let coords: Vec<[i32; 3]> = points
        .par_iter()
        .with_min_len(4096)
        .map(|p| voxel_of(p, voxel_size).unwrap_or(OUT))
        .collect();
    if let Some(row) = coords.par_iter().position_first(|c| *c == OUT) {
        check_finite(points)?;
        return Err(Error::TooLarge(format!(
            "voxel_size {voxel_size} is too small for the coordinates of row {row}: \
             voxel indices would exceed 2^31"
        )));
    }
    Ok(coords)
}

/// No voxel: [`voxel_of`] keeps every coordinate above `-COORD_LIMIT - 1 = i32::MIN`.
const OUT: [i32; 3] = [i32::MIN; 3];

/// `floor(p / v)` per axis, or `None` beyond the `i32` range. The floor is written out
/// (truncate, then step down for negative fractions) because the baseline x86-64 target
/// has no rounding instruction and would call libm for every coordinate.
#[inline]
fn voxel_of(p: &Point, v: f64) -> Option<[i32; 3]> {
    let mut c = [0i32; 3];
    for (out, &x) in c.iter_mut().zip(p) {
        let q = x as f64 / v;
        if q.is_nan() || q.abs() > COORD_LIMIT {
            return None; // beyond the range, or not finite
        }
        let t = q as i64;
        *out = (if (t as f64) > q { t - 1 } else { t }) as i32;
    }
    Some(c)
}

pub fn check_voxel_size(voxel_size: f64) -> Result<()> {
    if !(voxel_size.is_finite() && voxel_size > 0.0) {
        return invalid(format!(
            "voxel_size must be a positive finite number, got {voxel_size}"
        ));
    }
    Ok(())
}

/// Downsamples `points` on a grid of cubes of side `voxel_size` (metres).
pub fn voxel_downsample(points: &[Point], voxel_size: f64) -> Result<VoxelGrid> {
    let coords = voxel_coords(points, voxel_size)?;
    if coords.is_empty() {
        return Ok(VoxelGrid::default());
    }
    let packer = Packer::new(&coords);
    let first = if packer.total_bits() <= 64 {
        let keys: Vec<u64> = coords.par_iter().map(|c| packer.pack(c) as u64).collect();
        match first_by_hash(&keys) {
            Some(first) => first,
            None => run_heads(&sort_by_key_then(&keys, |a, b| a.cmp(&b))),
        }
    } else {
        let mut items: Vec<(u128, u32)> = coords
            .par_iter()
            .enumerate()
            .map(|(i, c)| (packer.pack(c), i as u32))
            .collect();
        items.par_sort_unstable();
        run_heads(&items)
    };
    // Kept points in input order: mark the first point of every voxel, then scan.
    let mut keep = vec![false; coords.len()];
    for i in first {
        keep[i as usize] = true;
    }
    let indices: Vec<u32> = (0..coords.len() as u32)
        .into_par_iter()
        .filter(|&i| keep[i as usize])
        .collect();
    let kept = indices.par_iter().map(|&i| coords[i as usize]).collect();
    Ok(VoxelGrid {
        indices,
        coords: kept,
    })
}

/// Points per hash-map task of [`first_by_hash`].
const HASH_CHUNK: usize = 1 << 15;

/// The first index of every distinct key, by per-chunk hash maps merged by the smaller
/// index (so the thread count does not matter). Many points share a voxel in a raw scan;
/// when a chunk has more than a quarter distinct keys, the sort is the better tool and
/// this returns None.
fn first_by_hash(keys: &[u64]) -> Option<Vec<u32>> {
    let head = &keys[..keys.len().min(HASH_CHUNK)];
    let mut probe = FirstIndex::default();
    probe.reserve(head.len() / 4);
    for (i, &k) in head.iter().enumerate() {
        probe.entry(k).or_insert(i as u32);
        if probe.len() > head.len() / 4 {
            return None;
        }
    }
    let merged = keys
        .par_chunks(HASH_CHUNK)
        .enumerate()
        .skip(1)
        .map(|(c, chunk)| {
            let mut m = FirstIndex::default();
            for (i, &k) in chunk.iter().enumerate() {
                m.entry(k).or_insert((c * HASH_CHUNK + i) as u32);
            }
            m
        })
        .reduce(FirstIndex::default, |a, b| {
            if a.len() >= b.len() {
                keep_first(a, b)
            } else {
                keep_first(b, a)
            }
        });
    let mut first: Vec<u32> = keep_first(probe, merged).into_values().collect();
    first.par_sort_unstable();
    Some(first)
}

/// `into` with `from`'s keys added, each at the smaller of its two indices.
fn keep_first(mut into: FirstIndex, from: FirstIndex) -> FirstIndex {
    for (k, i) in from {
        into.entry(k).and_modify(|x| *x = (*x).min(i)).or_insert(i);
    }
    into
}

/// Key -> first index, hashed by splitmix64's finaliser (packed voxel keys are small,
/// structured integers; SipHash would cost more than the rest of the pass).
type FirstIndex = HashMap<u64, u32, BuildHasherDefault<Mix>>;

#[derive(Default)]
struct Mix(u64);

impl Hasher for Mix {
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(self.0 ^ b as u64);
        }
    }

    fn write_u64(&mut self, k: u64) {
        self.0 = finalize(k.wrapping_add(GOLDEN));
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

/// The index of the first item of every run of equal keys in a sorted slice.
fn run_heads<K: PartialEq + Sync>(items: &[(K, u32)]) -> Vec<u32> {
    (0..items.len())
        .into_par_iter()
        .filter(|&k| k == 0 || items[k].0 != items[k - 1].0)
        .map(|k| items[k].1)
        .collect()
}

/// Packs voxel coordinates, offset by their minimum, into one integer key.
struct Packer {
    min: [i64; 3],
    bits: [u32; 3],
}

impl Packer {
    fn new(coords: &[[i32; 3]]) -> Self {
        let init = || ([i32::MAX; 3], [i32::MIN; 3]);
        let (lo, hi) = coords
            .par_iter()
            .fold(init, |(l, h), c| {
                (
                    std::array::from_fn(|a| l[a].min(c[a])),
                    std::array::from_fn(|a| h[a].max(c[a])),
                )
            })
            .reduce(init, |(l, h), (l2, h2)| {
                (
                    std::array::from_fn(|a| l[a].min(l2[a])),
                    std::array::from_fn(|a| h[a].max(h2[a])),
                )
            });
        let bits = std::array::from_fn(|a| {
            let span = (hi[a] as i64 - lo[a] as i64) as u64;
            u64::BITS - span.leading_zeros()
        });
        Self {
            min: lo.map(i64::from),
            bits,
        }
    }

    fn total_bits(&self) -> u32 {
        self.bits.iter().sum()
    }

    #[inline]
    fn pack(&self, c: &[i32; 3]) -> u128 {
        let mut key = 0u128;
        for ((&v, &min), &bits) in c.iter().zip(&self.min).zip(&self.bits) {
            key = (key << bits) | (v as i64 - min) as u128;
        }
        key
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_first_point_of_each_voxel_in_input_order() {
        let pts = vec![
            [0.05, 0.05, 0.05],
            [1.05, 0.0, 0.0],
            [0.01, 0.09, 0.02], // same voxel as row 0
            [-0.05, 0.0, 0.0],
            [1.01, 0.0, 0.0], // same voxel as row 1
        ];
        let g = voxel_downsample(&pts, 0.1).unwrap();
        assert_eq!(g.indices, vec![0, 1, 3]);
        assert_eq!(g.coords, vec![[0, 0, 0], [10, 0, 0], [-1, 0, 0]]);
    }

    #[test]
    #[ignore]
    fn hash_against_sort_times() {
        let mut rng = crate::rng::SplitMix64::new(5);
        let pts: Vec<Point> = (0..258_000)
            .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 * 0.85))
            .collect();
        let coords = voxel_coords(&pts, 0.05).unwrap();
        let packer = Packer::new(&coords);
        let keys: Vec<u64> = coords.iter().map(|c| packer.pack(c) as u64).collect();
        for _ in 0..5 {
            let t = std::time::Instant::now();
            let a = run_heads(&sort_by_key_then(&keys, |a, b| a.cmp(&b)));
            let ts = t.elapsed();
            let t = std::time::Instant::now();
            let b = first_by_hash(&keys).unwrap();
            let th = t.elapsed();
            let mut a = a;
            a.sort_unstable();
            assert_eq!(a, b);
            eprintln!("sort {ts:?} hash {th:?} voxels {}", b.len());
        }
    }

    #[test]
    fn wide_grids_use_wide_keys() {
        // 2^40 voxels across: needs more than 64 key bits.
        let pts = vec![
            [-1.0e3, 0.0, 5.0],
            [1.0e3, -1.0e3, 1.0e3],
            [-1.0e3, 0.0, 5.0],
        ];
        let g = voxel_downsample(&pts, 1e-6).unwrap();
        assert_eq!(g.indices, vec![0, 1]);
    }

    #[test]
    fn rejects_bad_voxel_sizes_and_overflow() {
        let pts = vec![[1.0, 2.0, 3.0]];
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(matches!(
                voxel_downsample(&pts, v),
                Err(Error::InvalidArgument(_))
            ));
        }
        assert!(matches!(
            voxel_downsample(&[[1e30, 0.0, 0.0]], 1e-3),
            Err(Error::TooLarge(_))
        ));
        assert!(voxel_downsample(&[], 0.1).unwrap().indices.is_empty());
    }
}
