//! Voxel-grid downsampling: one point per occupied voxel, the first input point that falls
//! in it (FCGF's `sparse_quantize` keeps the same one), in input order.

use crate::error::{invalid, Error, Result};
use crate::points::{check_finite, check_len, Point};
use rayon::prelude::*;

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

/// The voxel of a point: `floor(p / voxel_size)` in `f64`.
pub fn voxel_coords(points: &[Point], voxel_size: f64) -> Result<Vec<[i32; 3]>> {
    check_voxel_size(voxel_size)?;
    check_len(points)?;
    check_finite(points)?;
    let raw: Vec<[f64; 3]> = points
        .par_iter()
        .map(|p| p.map(|v| (v as f64 / voxel_size).floor()))
        .collect();
    if let Some(row) = raw
        .par_iter()
        .position_first(|c| c.iter().any(|v| v.abs() > COORD_LIMIT))
    {
        return Err(Error::TooLarge(format!(
            "voxel_size {voxel_size} is too small for the coordinates of row {row}: \
             voxel indices would exceed 2^31"
        )));
    }
    Ok(raw.into_par_iter().map(|c| c.map(|v| v as i32)).collect())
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
    let mut indices = if packer.total_bits() <= 64 {
        first_per_key(&coords, |c| packer.pack(c) as u64)
    } else {
        first_per_key(&coords, |c| packer.pack(c))
    };
    indices.par_sort_unstable();
    let kept = indices.par_iter().map(|&i| coords[i as usize]).collect();
    Ok(VoxelGrid {
        indices,
        coords: kept,
    })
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

/// For each distinct key, the smallest index that has it (unordered).
fn first_per_key<K, F>(coords: &[[i32; 3]], key: F) -> Vec<u32>
where
    K: Ord + Copy + Send + Sync,
    F: Fn(&[i32; 3]) -> K + Sync,
{
    let mut items: Vec<(K, u32)> = coords
        .par_iter()
        .enumerate()
        .map(|(i, c)| (key(c), i as u32))
        .collect();
    items.par_sort_unstable();
    (0..items.len())
        .into_par_iter()
        .filter(|&k| k == 0 || items[k].0 != items[k - 1].0)
        .map(|k| items[k].1)
        .collect()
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
