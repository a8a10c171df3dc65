//! 3D neighbour search on point clouds: k nearest, radius pairs, overlap.
//!
//! A kd-tree written for 3D clouds: median splits on the widest axis (so equal
//! coordinates, which voxelised clouds are full of, never unbalance it), points reordered
//! leaf by leaf for locality, and every node carrying the tight bounding box of its points:
//! searches visit the nearer box first and prune by the exact query-to-box distance, which
//! keeps queries far from the cloud (another scan's points) cheap. Ties go to the lowest
//! index and results are sorted by `(distance, index)`, so answers do not depend on the
//! traversal or on the thread count.

use crate::error::{invalid, Error, Result};
use crate::points::{bounds, check_finite, check_len, Point};
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A rigid transform, row-major 4x4 in `f64` (`y = R x + t`).
pub type Transform = [[f64; 4]; 4];

/// Points per leaf.
const LEAF: usize = 12;
/// Below this many points a subtree is built on the current thread.
const PARALLEL_BUILD: usize = 1 << 15;

#[derive(Debug, Clone, Copy)]
enum Kind {
    /// Points `start..end` of the reordered arrays.
    Leaf {
        start: u32,
        end: u32,
    },
    Split {
        left: u32,
        right: u32,
    },
}

/// A node and the tight bounding box of its points.
#[derive(Debug, Clone, Copy)]
struct Node {
    lo: Point,
    hi: Point,
    kind: Kind,
}

impl Node {
    /// Squared distance from `q` to the box (0 inside).
    #[inline(always)]
    fn dist2(&self, q: &Point) -> f32 {
        let mut d = 0.0;
        for ((&lo, &hi), &x) in self.lo.iter().zip(&self.hi).zip(q) {
            let e = (lo - x).max(0.0).max(x - hi);
            d += e * e;
        }
        d
    }
}

/// A kd-tree over a cloud.
pub struct Tree {
    nodes: Vec<Node>,
    points: Vec<Point>,
    index: Vec<u32>,
}

/// The `k` best `(squared distance, index)` found so far, sorted.
struct Best {
    k: usize,
    items: Vec<(f32, u32)>,
}

impl Best {
    fn new(k: usize) -> Self {
        Self {
            k,
            items: Vec::with_capacity(k + 1),
        }
    }

    /// Squared distance a candidate must not exceed to matter.
    #[inline]
    fn bound(&self) -> f32 {
        if self.items.len() < self.k {
            f32::INFINITY
        } else {
            self.items[self.k - 1].0
        }
    }

    #[inline]
    fn offer(&mut self, d: f32, i: u32) {
        if self.items.len() == self.k {
            let last = self.items[self.k - 1];
            if (d, i) >= last {
                return;
            }
            self.items.pop();
        }
        let at = self.items.partition_point(|&(e, j)| (e, j) < (d, i));
        self.items.insert(at, (d, i));
    }
}

#[inline]
fn dist2(a: &Point, b: &Point) -> f32 {
    let (x, y, z) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    x * x + y * y + z * z
}

impl Tree {
    pub fn new(points: &[Point]) -> Result<Self> {
        check_len(points)?;
        check_finite(points)?;
        check_magnitude(points)?;
        // Points travel with their indices, so the build reads memory in order.
        let mut items: Vec<(Point, u32)> = points
            .par_iter()
            .enumerate()
            .map(|(i, p)| (*p, i as u32))
            .collect();
        let mut nodes = Vec::new();
        if !items.is_empty() {
            build(&mut items, 0, bounds(points), &mut nodes);
        }
        let (points, index) = items.into_iter().unzip();
        Ok(Self {
            nodes,
            points,
            index,
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The nearest point of `q` as `(squared distance, index)` (the tree must not be empty).
    pub fn nearest_one(&self, q: &Point) -> (f32, u32) {
        let mut best = Best::new(1);
        self.search(0, q, &mut best);
        best.items[0]
    }

    /// The nearest point of `q` within squared distance `max_sq` (inclusive), or `None`:
    /// what [`Tree::nearest_one`] gives whenever that lies within the bound. The bound
    /// prunes the search from the start, and so does `hint` (a point and its index, such
    /// as ICP's previous nearest point after a small move) when it is nearer; every point
    /// within the bound is still offered, so ties still go to the lowest index.
    pub fn nearest_one_within(
        &self,
        q: &Point,
        max_sq: f32,
        hint: Option<(&Point, u32)>,
    ) -> Option<(f32, u32)> {
        let mut best = Best::new(1);
        best.offer(max_sq, u32::MAX); // a sentinel: indices are below u32::MAX
        if let Some((p, i)) = hint {
            best.offer(dist2(p, q), i);
        }
        self.search(0, q, &mut best);
        Some(best.items[0]).filter(|b| b.1 != u32::MAX)
    }

    /// The `k` nearest points of `q` as `(squared distance, index)`, sorted.
    pub fn nearest(&self, q: &Point, k: usize) -> Vec<(f32, u32)> {
        let k = k.min(self.len());
        if k == 0 {
            return vec![];
        }
        let mut best = Best::new(k);
        self.search(0, q, &mut best);
        best.items
    }

    fn search(&self, node: usize, q: &Point, best: &mut Best) {
        match self.nodes[node].kind {
            Kind::Leaf { start, end } => {
                for k in start as usize..end as usize {
                    let d = dist2(&self.points[k], q);
                    if d <= best.bound() {
                        best.offer(d, self.index[k]);
                    }
                }
            }
            Kind::Split { left, right } => {
                // The nearer box first, then the other if it can still hold something closer.
                let (l, r) = (&self.nodes[left as usize], &self.nodes[right as usize]);
                let (dl, dr) = (l.dist2(q), r.dist2(q));
                let ((near, dn), (far, df)) = if dl <= dr {
                    ((left, dl), (right, dr))
                } else {
                    ((right, dr), (left, dl))
                };
                if dn <= best.bound() {
                    self.search(near as usize, q, best);
                }
                if df <= best.bound() {
                    self.search(far as usize, q, best);
                }
            }
        }
    }

    /// Every point within `r` of `q` (inclusive), as indices sorted ascending.
    pub fn within(&self, q: &Point, r: f32) -> Vec<u32> {
        let mut out = Vec::new();
        if !self.is_empty() {
            self.collect_within(0, q, r * r, &mut out);
        }
        out.sort_unstable();
        out
    }

    fn collect_within(&self, node: usize, q: &Point, r2: f32, out: &mut Vec<u32>) {
        let n = &self.nodes[node];
        if n.dist2(q) > r2 {
            return;
        }
        match n.kind {
            Kind::Leaf { start, end } => {
                for k in start as usize..end as usize {
                    if dist2(&self.points[k], q) <= r2 {
                        out.push(self.index[k]);
                    }
                }
            }
            Kind::Split { left, right } => {
                self.collect_within(left as usize, q, r2, out);
                self.collect_within(right as usize, q, r2, out);
            }
        }
    }
}

/// Builds the subtree of `items` (starting at `base` in the final order) inside the cell
/// `cell` and returns its node index. The split axis is the cell's widest; node boxes are
/// tight, computed at the leaves and merged upwards (one pass over the points in all).
/// Subtrees are built into their own node lists and appended, so the layout (and every
/// answer) is the same whether the halves were built in parallel or not.
fn build(
    items: &mut [(Point, u32)],
    base: usize,
    cell: (Point, Point),
    nodes: &mut Vec<Node>,
) -> u32 {
    let here = nodes.len() as u32;
    if items.len() <= LEAF {
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for (p, _) in items.iter() {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
        }
        let kind = Kind::Leaf {
            start: base as u32,
            end: (base + items.len()) as u32,
        };
        nodes.push(Node { lo, hi, kind });
        return here;
    }
    let (clo, chi) = cell;
    let axis = (0..3)
        .max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b])))
        .unwrap_or(0);
    let mid = items.len() / 2;
    items.select_nth_unstable_by(mid, |x, y| x.0[axis].total_cmp(&y.0[axis]));
    let value = items[mid].0[axis];
    let (mut left_cell, mut right_cell) = (cell, cell);
    left_cell.1[axis] = value;
    right_cell.0[axis] = value;
    nodes.push(Node {
        lo: clo,
        hi: chi,
        kind: Kind::Split { left: 0, right: 0 },
    });
    let (left_half, right_half) = items.split_at_mut(mid);
    let (mut left_nodes, mut right_nodes) = (Vec::new(), Vec::new());
    if left_half.len() >= PARALLEL_BUILD {
        rayon::join(
            || build(left_half, base, left_cell, &mut left_nodes),
            || build(right_half, base + mid, right_cell, &mut right_nodes),
        );
    } else {
        build(left_half, base, left_cell, &mut left_nodes);
        build(right_half, base + mid, right_cell, &mut right_nodes);
    }
    let (l, r) = (left_nodes[0], right_nodes[0]);
    let left = nodes.len() as u32;
    append_shifted(nodes, left_nodes, left);
    let right = nodes.len() as u32;
    append_shifted(nodes, right_nodes, right);
    nodes[here as usize] = Node {
        lo: std::array::from_fn(|a| l.lo[a].min(r.lo[a])),
        hi: std::array::from_fn(|a| l.hi[a].max(r.hi[a])),
        kind: Kind::Split { left, right },
    };
    here
}

/// Appends a subtree built with local node indices, rebasing its child links.
fn append_shifted(nodes: &mut Vec<Node>, sub: Vec<Node>, shift: u32) {
    nodes.extend(sub.into_iter().map(|mut n| {
        if let Kind::Split { left, right } = n.kind {
            n.kind = Kind::Split {
                left: left + shift,
                right: right + shift,
            };
        }
        n
    }));
}

/// `transform` applied to a point, in `f64`, rounded to `f32`.
#[inline]
pub fn apply(t: &Transform, p: &Point) -> Point {
    let x = [p[0] as f64, p[1] as f64, p[2] as f64];
    std::array::from_fn(|i| (t[i][0] * x[0] + t[i][1] * x[1] + t[i][2] * x[2] + t[i][3]) as f32)
}

pub(crate) fn check_transform(t: &Transform) -> Result<()> {
    if t.iter().flatten().any(|v| !v.is_finite()) {
        return invalid("transform must be finite");
    }
    if t[3] != [0.0, 0.0, 0.0, 1.0] {
        return invalid("transform must be a 4x4 rigid transform with last row [0, 0, 0, 1]");
    }
    crate::se3::check_rotation(&std::array::from_fn(|i| [t[i][0], t[i][1], t[i][2]]))
}

/// Largest coordinate magnitude of searched points: squared float32 distances of points
/// within it stay finite (beyond ~1e19 they overflow to inf and the nearest is wrong).
pub const MAX_COORDINATE: f32 = 1e18;

fn check_magnitude(points: &[Point]) -> Result<()> {
    let bad = points
        .par_iter()
        .position_first(|p| p.iter().any(|v| v.abs() > MAX_COORDINATE));
    match bad {
        Some(row) => invalid(format!(
            "coordinates must lie within ±{MAX_COORDINATE:e}: row {row} is beyond (squared \
             distances would overflow)"
        )),
        None => Ok(()),
    }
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
    check_magnitude(queries)?;
    let tree = Tree::new(points)?;
    let mut dist = vec![0f32; queries.len() * k];
    let mut index = vec![0u32; queries.len() * k];
    dist.par_chunks_mut(k)
        .zip(index.par_chunks_mut(k))
        .zip(queries.par_iter())
        .for_each(|((d, i), q)| {
            if k == 1 {
                let (d2, j) = tree.nearest_one(q);
                (d[0], i[0]) = (d2.sqrt(), j);
            } else {
                for (slot, (d2, j)) in d.iter_mut().zip(i.iter_mut()).zip(tree.nearest(q, k)) {
                    (*slot.0, *slot.1) = (d2.sqrt(), j);
                }
            }
        });
    Ok((dist, index))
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
    // The output size follows from the radius, not from any count the caller gave: a huge
    // radius on large clouds would ask for N*M pairs, so the search stops at a limit.
    let total = AtomicUsize::new(0);
    let rows: Vec<Vec<[u32; 2]>> = src
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            if total.load(Ordering::Relaxed) > MAX_PAIRS {
                return Vec::new();
            }
            let q = transform.map_or(*p, |t| apply(t, p));
            let row: Vec<[u32; 2]> = tree
                .within(&q, r as f32)
                .into_iter()
                .map(|j| [i as u32, j])
                .collect();
            total.fetch_add(row.len(), Ordering::Relaxed);
            row
        })
        .collect();
    if total.load(Ordering::Relaxed) > MAX_PAIRS {
        return Err(Error::TooLarge(format!(
            "more than {MAX_PAIRS} pairs lie within r = {r}: use a smaller radius"
        )));
    }
    Ok(rows.into_iter().flatten().collect())
}

/// Most pairs [`radius_pairs`] returns (2 GiB of indices).
pub const MAX_PAIRS: usize = 1 << 28;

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

    /// `n` points on the integer lattice 0..12 in each coordinate (ties everywhere).
    fn lattice(rng: &mut SplitMix64, n: usize) -> Vec<Point> {
        (0..n)
            .map(|_| [0, 1, 2].map(|_| (rng.next_u64() % 12) as f32))
            .collect()
    }

    fn d2(a: &Point, b: &Point) -> f32 {
        (0..3).map(|i| (a[i] - b[i]) * (a[i] - b[i])).sum()
    }

    #[test]
    fn knn_matches_brute_force_on_a_voxel_grid() {
        // Integer lattice: many equal coordinates and equal distances.
        let mut rng = SplitMix64::new(1);
        let pts = lattice(&mut rng, 3000);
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
    fn a_bound_and_a_hint_change_no_nearest_point() {
        // A lattice (ties) and random points; hints near, far, tied and exact.
        let mut rng = SplitMix64::new(4);
        let grid = lattice(&mut rng, 3000);
        let random: Vec<Point> = (0..3000)
            .map(|_| [0, 1, 2].map(|_| rng.uniform() as f32 * 3.0))
            .collect();
        for pts in [grid, random] {
            let tree = Tree::new(&pts).unwrap();
            for _ in 0..400 {
                let q = [0, 1, 2].map(|_| rng.uniform() as f32 * 14.0 - 1.0);
                let all = tree.nearest_one(&q);
                let h = (rng.next_u64() % pts.len() as u64) as u32;
                for max_sq in [0.0, 0.25, 1.0, all.0, 4.0, f32::INFINITY] {
                    let want = Some(all).filter(|a| a.0 <= max_sq);
                    let (j, far) = (all.1, &pts[h as usize]);
                    assert_eq!(tree.nearest_one_within(&q, max_sq, None), want);
                    assert_eq!(tree.nearest_one_within(&q, max_sq, Some((far, h))), want);
                    let near = Some((&pts[j as usize], j));
                    assert_eq!(tree.nearest_one_within(&q, max_sq, near), want);
                }
            }
        }
        // Every point the same: the hint's index does not win over a lower one.
        let same = vec![[1.0f32, 2.0, 3.0]; 100];
        let tree = Tree::new(&same).unwrap();
        let hint = Some((&same[57], 57));
        assert_eq!(
            tree.nearest_one_within(&[0.0; 3], 100.0, hint),
            Some((14.0, 0))
        );
        assert_eq!(tree.nearest_one_within(&[0.0; 3], 13.0, hint), None);
    }

    #[test]
    fn identical_points_tie_to_the_lowest_index() {
        let pts = vec![[1.0f32, 2.0, 3.0]; 1000];
        let tree = Tree::new(&pts).unwrap();
        assert_eq!(tree.nearest_one(&[0.0, 0.0, 0.0]).1, 0);
        let near: Vec<u32> = tree
            .nearest(&[1.0, 2.0, 3.0], 5)
            .iter()
            .map(|x| x.1)
            .collect();
        assert_eq!(near, vec![0, 1, 2, 3, 4]);
        assert_eq!(tree.within(&[1.0, 2.0, 3.5], 0.6).len(), 1000);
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
