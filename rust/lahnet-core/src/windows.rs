//! Window partition (paper §3.2, eq. 3): hash every point, sort by hash, cut the sorted
//! order into windows of `M` points; only the last window is padded.
//!
//! Points with equal hashes are ordered by a coordinate-derived key, then by their exact
//! coordinates, and only exact duplicates fall back to input order. So the windows, as
//! sets of points, do not depend on the input order, and because every per-point step is
//! pure and the sort key is total, not on the thread count either.

use crate::error::{invalid, Error, Result};
use crate::lsh::{check_bins_rounds, CrossPolytope, RandomFrame};
use crate::points::{bounds, check_finite, check_len, exact_mean, Point};
use crate::sfc::{morton, Grid, HilbertCurve, MAX_BITS};
use crate::sort::sort_indices;
use rayon::prelude::*;
use std::cmp::Ordering;
use std::fmt;
use std::str::FromStr;

/// How points are hashed before the sort.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scheme {
    /// The paper's eqs. 2–3: cross-polytope LSH over `bins`, voted over `rounds`; equal
    /// bins ordered along a Hilbert curve.
    Paper,
    /// Z-order of the cloud's bounding cube (octree order, as OctFormer).
    Morton,
    /// Hilbert order of the cloud's bounding cube.
    Hilbert,
    /// Hilbert order in a seeded random frame (rotation + shift): p-stable LSH with three
    /// orthogonal projections; each seed gives a different, equally compact partition.
    LshHilbert,
}

impl Scheme {
    pub const ALL: [Scheme; 4] = [
        Scheme::Paper,
        Scheme::Morton,
        Scheme::Hilbert,
        Scheme::LshHilbert,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Scheme::Paper => "paper",
            Scheme::Morton => "morton",
            Scheme::Hilbert => "hilbert",
            Scheme::LshHilbert => "lsh-hilbert",
        }
    }

    /// Whether `seed` changes the result.
    pub fn is_seeded(self) -> bool {
        matches!(self, Scheme::Paper | Scheme::LshHilbert)
    }
}

impl fmt::Display for Scheme {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Scheme {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Scheme::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Scheme::ALL.iter().map(|k| k.name()).collect();
                Error::InvalidArgument(format!("unknown scheme {s:?}; expected one of {names:?}"))
            })
    }
}

/// The default scheme, chosen by window compactness on real 3DMatch fragments
/// (docs/windows.md has the table).
pub const DEFAULT_SCHEME: Scheme = Scheme::Hilbert;

/// Parameters of [`partition`]; `bins` and `rounds` only matter to [`Scheme::Paper`] but
/// are validated for every scheme.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PartitionParams {
    pub bins: usize,
    pub rounds: usize,
    pub scheme: Scheme,
    pub seed: u64,
}

impl Default for PartitionParams {
    fn default() -> Self {
        Self {
            bins: 64,
            rounds: 4,
            scheme: DEFAULT_SCHEME,
            seed: 0,
        }
    }
}

/// Result of [`partition`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Partition {
    /// Input indices in window order: `order[k]` is the `k`-th point of the sorted cloud.
    pub order: Vec<u32>,
    /// The hash of every input point (`hashes[order]` is non-decreasing).
    pub hashes: Vec<u64>,
}

impl Partition {
    pub fn num_windows(&self, window_size: usize) -> usize {
        self.order.len().div_ceil(window_size.max(1))
    }

    /// `order` cut into rows of `window_size`, row-major, the last row padded with -1.
    pub fn windows(&self, window_size: usize) -> Result<Vec<i64>> {
        check_window_size(window_size)?;
        let mut out = vec![-1i64; self.num_windows(window_size) * window_size];
        out.par_iter_mut()
            .zip(self.order.par_iter())
            .for_each(|(slot, &i)| *slot = i as i64);
        Ok(out)
    }
}

/// Largest window: the padded index is allocated before any point is placed, so an absurd
/// size must fail here rather than abort the process in the allocator.
pub const MAX_WINDOW_SIZE: usize = 1 << 20;

pub fn check_window_size(window_size: usize) -> Result<()> {
    if window_size == 0 || window_size > MAX_WINDOW_SIZE {
        return invalid(format!(
            "window_size must be in [1, {MAX_WINDOW_SIZE}], got {window_size}"
        ));
    }
    Ok(())
}

/// Hashes and sorts the points; see the module docs for the ordering guarantees.
pub fn partition(points: &[Point], params: &PartitionParams) -> Result<Partition> {
    let (keys, hashes) = keys_and_hashes(points, params)?;
    let order = sort_indices(points, &keys);
    Ok(Partition {
        order,
        hashes: hashes.unwrap_or(keys),
    })
}

/// `(sort key, reported hash)` of every point: the first half of [`partition`].
pub fn partition_keys(points: &[Point], params: &PartitionParams) -> Result<(Vec<u64>, Vec<u64>)> {
    let (keys, hashes) = keys_and_hashes(points, params)?;
    let hashes = hashes.unwrap_or_else(|| keys.clone());
    Ok((keys, hashes))
}

/// Sort keys, and the reported hashes where they differ from the keys (`None` for the
/// curve schemes, whose key is the hash: no copy of it is made).
fn keys_and_hashes(
    points: &[Point],
    params: &PartitionParams,
) -> Result<(Vec<u64>, Option<Vec<u64>>)> {
    check_bins_rounds(params.bins, params.rounds)?;
    check_len(points)?;
    check_finite(points)?;
    Ok(match params.scheme {
        Scheme::Paper => {
            let (keys, bins) = paper_keys(points, params)?;
            (keys, Some(bins))
        }
        Scheme::Morton => (curve_keys(points, morton), None),
        Scheme::Hilbert => {
            let curve = HilbertCurve::new(MAX_BITS);
            (curve_keys(points, |c| curve.index(c)), None)
        }
        Scheme::LshHilbert => (lsh_hilbert_keys(points, params.seed), None),
    })
}

/// The bounding cube of the cloud (side = its largest extent) at `bits` bits per axis.
pub fn bounding_grid(points: &[Point], bits: u32) -> Grid {
    let (lo, hi) = bounds(points);
    let side = (0..3)
        .map(|a| hi[a] as f64 - lo[a] as f64)
        .fold(0.0, f64::max);
    Grid {
        origin: lo.map(f64::from),
        side,
        bits,
    }
}

#[inline]
fn to_f64(p: &Point) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, p[2] as f64]
}

/// The curve index of every point: sort key and reported hash at once.
fn curve_keys(points: &[Point], key: impl Fn([u32; 3]) -> u64 + Sync) -> Vec<u64> {
    let grid = bounding_grid(points, MAX_BITS);
    let scale = grid.scale();
    let keys: Vec<u64> = points
        .par_iter()
        .map(|p| key(grid.cell_scaled(to_f64(p), scale)))
        .collect();
    keys
}

/// Bits to hold every bin index `0..bins`.
pub fn bin_bits(bins: usize) -> u32 {
    usize::BITS - (bins - 1).leading_zeros()
}

/// Bits per axis of the Hilbert tie-break that fit beside the bin in a `u64`.
pub fn tie_bits(bins: usize) -> u32 {
    ((64 - bin_bits(bins)) / 3).min(MAX_BITS)
}

/// Points per parallel task of the paper scheme.
const BLOCK: usize = 4096;

fn paper_keys(points: &[Point], params: &PartitionParams) -> Result<(Vec<u64>, Vec<u64>)> {
    let cp = CrossPolytope::new(params.bins, params.rounds, params.seed)?;
    let mean = exact_mean(points);
    let tb = tie_bits(params.bins);
    let grid = bounding_grid(points, tb);
    let curve = HilbertCurve::new(tb);
    let scale = grid.scale();
    let mut keys = vec![0u64; points.len()];
    let mut bins = vec![0u64; points.len()];
    points
        .par_chunks(BLOCK)
        .zip(keys.par_chunks_mut(BLOCK))
        .zip(bins.par_chunks_mut(BLOCK))
        .for_each(|((pts, keys), bins)| {
            // Centred in f64, then rounded once to the f32 the hash works in.
            let centred: Vec<[f32; 3]> = pts
                .iter()
                .map(|p| std::array::from_fn(|a| (p[a] as f64 - mean[a]) as f32))
                .collect();
            let mut h = vec![0u32; pts.len()];
            cp.hash_centred(&centred, &mut h);
            for (k, p) in pts.iter().enumerate() {
                bins[k] = h[k] as u64;
                keys[k] = (bins[k] << (3 * tb)) | curve.index(grid.cell_scaled(to_f64(p), scale));
            }
        });
    Ok((keys, bins))
}

fn lsh_hilbert_keys(points: &[Point], seed: u64) -> Vec<u64> {
    let frame = RandomFrame::new(seed);
    let (lo, hi) = bounds(points);
    let centre: [f64; 3] = std::array::from_fn(|a| (lo[a] as f64 + hi[a] as f64) * 0.5);
    let rotated = |p: &Point| {
        let x = to_f64(p);
        frame.rotate([x[0] - centre[0], x[1] - centre[1], x[2] - centre[2]])
    };
    let init = || ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let (rlo, rhi) = points
        .par_iter()
        .fold(init, |(mut l, mut h), p| {
            let y = rotated(p);
            for a in 0..3 {
                l[a] = l[a].min(y[a]);
                h[a] = h[a].max(y[a]);
            }
            (l, h)
        })
        .reduce(init, |(l, h), (l2, h2)| {
            (
                std::array::from_fn(|a| l[a].min(l2[a])),
                std::array::from_fn(|a| h[a].max(h2[a])),
            )
        });
    let extent = if points.is_empty() {
        0.0
    } else {
        (0..3).map(|a| rhi[a] - rlo[a]).fold(0.0, f64::max)
    };
    // A cube twice the extent, its origin shifted back by up to one extent.
    let grid = Grid {
        origin: std::array::from_fn(|a| rlo[a] - frame.shift[a] * extent),
        side: 2.0 * extent,
        bits: MAX_BITS,
    };
    let curve = HilbertCurve::new(MAX_BITS);
    let scale = grid.scale();
    let keys: Vec<u64> = points
        .par_iter()
        .map(|p| curve.index(grid.cell_scaled(rotated(p), scale)))
        .collect();
    keys
}

/// Total order of exact coordinates (IEEE total order, x then y then z).
#[inline]
pub fn coord_cmp(a: &Point, b: &Point) -> Ordering {
    a[0].total_cmp(&b[0])
        .then_with(|| a[1].total_cmp(&b[1]))
        .then_with(|| a[2].total_cmp(&b[2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scheme_names_round_trip() {
        for s in Scheme::ALL {
            assert_eq!(s.name().parse::<Scheme>().unwrap(), s);
        }
        let err = "octree".parse::<Scheme>().unwrap_err().to_string();
        assert!(err.contains("octree") && err.contains("hilbert"), "{err}");
    }

    #[test]
    fn bits_fit_in_a_key() {
        assert_eq!(bin_bits(2), 1);
        assert_eq!(bin_bits(64), 6);
        assert_eq!(bin_bits(66), 7);
        assert_eq!(tie_bits(64), 19);
        assert_eq!(tie_bits(2), 21);
        for bins in [2, 4, 64, 1000, 1 << 16] {
            assert!(bin_bits(bins) + 3 * tie_bits(bins) <= 64);
            assert!((bins - 1) >> bin_bits(bins) == 0);
        }
    }

    #[test]
    fn windows_pad_only_the_last_row() {
        let p = Partition {
            order: vec![4, 2, 0, 1, 3],
            hashes: vec![0; 5],
        };
        assert_eq!(p.windows(2).unwrap(), vec![4, 2, 0, 1, 3, -1]);
        assert_eq!(p.windows(8).unwrap(), vec![4, 2, 0, 1, 3, -1, -1, -1]);
        assert!(p.windows(0).is_err());
        let empty = Partition {
            order: vec![],
            hashes: vec![],
        };
        assert!(empty.windows(4).unwrap().is_empty());
    }
}
