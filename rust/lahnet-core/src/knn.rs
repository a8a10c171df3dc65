//! 3D neighbour search on point clouds: k nearest, radius pairs, overlap.
//!
//! Built on kiddo's `ImmutableKdTree`, which stays balanced on the many equal coordinates
//! of voxelised clouds (the mutable tree panics there, kiddo#475). Results are sorted by
//! `(distance, index)`, so ties are reported the same way on every run and thread count.

use crate::error::{invalid, Result};
use crate::points::{check_finite, check_len, Point};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::num::NonZero;

/// A rigid transform, row-major 4x4 in `f64` (`y = R x + t`).
pub type Transform = [[f64; 4]; 4];

/// A kd-tree over a cloud.
pub struct Tree {
    tree: ImmutableKdTree<f32, 3>,
    len: usize,
}

impl Tree {
    pub fn new(points: &[Point]) -> Result<Self> {
        check_len(points)?;
        check_finite(points)?;
        Ok(Self {
            tree: ImmutableKdTree::new_from_slice(points),
            len: points.len(),
        })
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The `k` nearest points of `q` as `(squared distance, index)`, sorted.
    pub fn nearest(&self, q: &Point, k: usize) -> Vec<(f32, u32)> {
        let Some(k) = NonZero::new(k.min(self.len)) else {
            return vec![];
        };
        let mut out: Vec<(f32, u32)> = self
            .tree
            .nearest_n::<SquaredEuclidean>(q, k)
            .into_iter()
            .map(|nn| (nn.distance, nn.item as u32))
            .collect();
        out.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out
    }

    /// Every point within `r` of `q` (inclusive), as indices sorted ascending.
    pub fn within(&self, q: &Point, r: f32) -> Vec<u32> {
        if self.len == 0 {
            return vec![];
        }
        let mut out: Vec<u32> = self
            .tree
            .within_unsorted::<SquaredEuclidean>(q, r * r)
            .into_iter()
            .map(|nn| nn.item as u32)
            .collect();
        out.sort_unstable();
        out
    }
}

/// `transform` applied to a point, in `f64`, rounded to `f32`.
#[inline]
pub fn apply(t: &Transform, p: &Point) -> Point {
    let x = [p[0] as f64, p[1] as f64, p[2] as f64];
    std::array::from_fn(|i| (t[i][0] * x[0] + t[i][1] * x[1] + t[i][2] * x[2] + t[i][3]) as f32)
}

fn check_transform(t: &Transform) -> Result<()> {
    if t.iter().flatten().any(|v| !v.is_finite()) {
        return invalid("transform must be finite");
    }
    if t[3] != [0.0, 0.0, 0.0, 1.0] {
        return invalid("transform must be a 4x4 rigid transform with last row [0, 0, 0, 1]");
    }
    Ok(())
}

fn check_radius(r: f64) -> Result<()> {
    if !(r.is_finite() && r > 0.0) {
        return invalid(format!("radius must be a positive finite number, got {r}"));
    }
    Ok(())
}

/// For every query, its `k` nearest points: row-major `(distances, indices)` of
/// `queries.len() * k` entries, Euclidean distances, sorted per row by `(distance, index)`.
pub fn knn(points: &[Point], queries: &[Point], k: usize) -> Result<(Vec<f32>, Vec<u32>)> {
    if k == 0 {
        return invalid("k must be >= 1");
    }
    if k > points.len() {
        return invalid(format!(
            "k = {k} exceeds the number of points ({})",
            points.len()
        ));
    }
    check_finite(queries)?;
    let tree = Tree::new(points)?;
    let rows: Vec<Vec<(f32, u32)>> = queries.par_iter().map(|q| tree.nearest(q, k)).collect();
    Ok(rows
        .into_iter()
        .flatten()
        .map(|(d, i)| (d.sqrt(), i))
        .unzip())
}

/// All pairs `(i, j)` with `|T src_i - tgt_j| <= r`, sorted; `transform` defaults to identity.
pub fn radius_pairs(
    src: &[Point],
    tgt: &[Point],
    r: f64,
    transform: Option<&Transform>,
) -> Result<Vec<[u32; 2]>> {
    check_radius(r)?;
    check_finite(src)?;
    check_len(src)?;
    if let Some(t) = transform {
        check_transform(t)?;
    }
    let tree = Tree::new(tgt)?;
    let rows: Vec<Vec<[u32; 2]>> = src
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let q = transform.map_or(*p, |t| apply(t, p));
            tree.within(&q, r as f32)
                .into_iter()
                .map(|j| [i as u32, j])
                .collect()
        })
        .collect();
    Ok(rows.into_iter().flatten().collect())
}

/// Share of source points that, moved by `transform`, have a target point within `r`.
pub fn overlap_ratio(src: &[Point], tgt: &[Point], transform: &Transform, r: f64) -> Result<f64> {
    check_radius(r)?;
    check_finite(src)?;
    check_transform(transform)?;
    if src.is_empty() {
        return Ok(0.0);
    }
    let tree = Tree::new(tgt)?;
    if tree.is_empty() {
        return Ok(0.0);
    }
    let r2 = (r * r) as f32;
    let hits = src
        .par_iter()
        .filter(|p| {
            tree.nearest(&apply(transform, p), 1)
                .first()
                .is_some_and(|&(d, _)| d <= r2)
        })
        .count();
    Ok(hits as f64 / src.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    const ID: Transform = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];

    fn d2(a: &Point, b: &Point) -> f32 {
        (0..3).map(|i| (a[i] - b[i]) * (a[i] - b[i])).sum()
    }

    #[test]
    fn knn_matches_brute_force_on_a_voxel_grid() {
        // Integer lattice: many equal coordinates and equal distances.
        let mut rng = SplitMix64::new(1);
        let pts: Vec<Point> = (0..3000)
            .map(|_| [0, 1, 2].map(|_| (rng.next_u64() % 12) as f32))
            .collect();
        let qs: Vec<Point> = (0..200)
            .map(|_| [0, 1, 2].map(|_| (rng.next_u64() % 12) as f32 + 0.5))
            .collect();
        let (dist, _) = knn(&pts, &qs, 5).unwrap();
        for (qi, q) in qs.iter().enumerate() {
            let mut all: Vec<f32> = pts.iter().map(|p| d2(p, q)).collect();
            all.sort_by(f32::total_cmp);
            for k in 0..5 {
                assert!((dist[qi * 5 + k] - all[k].sqrt()).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn radius_pairs_and_overlap() {
        let mut rng = SplitMix64::new(2);
        let src: Vec<Point> = (0..500)
            .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32))
            .collect();
        let tgt: Vec<Point> = (0..400)
            .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32))
            .collect();
        let pairs = radius_pairs(&src, &tgt, 0.1, None).unwrap();
        let mut brute = vec![];
        for (i, p) in src.iter().enumerate() {
            for (j, q) in tgt.iter().enumerate() {
                if d2(p, q) <= 0.01 {
                    brute.push([i as u32, j as u32]);
                }
            }
        }
        assert_eq!(pairs, brute);
        let shifted: Vec<Point> = src.iter().map(|p| [p[0] + 10.0, p[1], p[2]]).collect();
        let mut back = ID;
        back[0][3] = -10.0;
        assert_eq!(overlap_ratio(&shifted, &src, &back, 1e-4).unwrap(), 1.0);
        assert_eq!(overlap_ratio(&shifted, &src, &ID, 0.5).unwrap(), 0.0);
    }

    #[test]
    fn bad_arguments() {
        let p = vec![[0.0f32; 3]; 4];
        assert!(knn(&p, &p, 0).is_err());
        assert!(knn(&p, &p, 5).is_err());
        assert!(radius_pairs(&p, &p, 0.0, None).is_err());
        let mut t = ID;
        t[3][0] = 1.0;
        assert!(overlap_ratio(&p, &p, &t, 0.1).is_err());
    }
}
