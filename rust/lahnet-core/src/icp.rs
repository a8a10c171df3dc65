//! Point-to-point ICP refinement of a registration (the optional last step of
//! `lr.register`): nearest neighbours in a kd-tree of the target, pairs beyond
//! `max_distance` rejected, Kabsch on the rest, until the update is below `tolerance`.

use crate::error::{invalid, Result};

/// Each ICP iteration is a nearest-neighbour pass over the source: more is a hang.
pub const MAX_ITERATIONS: usize = 100_000;
use crate::knn::{apply, check_transform, Transform, Tree};
use crate::points::{check_finite, Point};
use crate::se3::{kabsch, Rigid};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpParams {
    pub max_distance: f64,
    pub max_iterations: usize,
    /// Stop when the update moves no point of the unit ball by more than this (metres).
    pub tolerance: f64,
}

impl Default for IcpParams {
    fn default() -> Self {
        Self {
            max_distance: 0.05,
            max_iterations: 50,
            tolerance: 1e-6,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct IcpResult {
    pub transform: Transform,
    /// Share of source points with a target point within `max_distance` at the end.
    pub fitness: f64,
    /// RMS distance of those pairs.
    pub inlier_rmse: f64,
    pub iterations: usize,
}

fn to_rigid(t: &Transform) -> Rigid {
    Rigid {
        r: Matrix3::from_fn(|i, j| t[i][j]),
        t: Vector3::new(t[0][3], t[1][3], t[2][3]),
    }
}

/// The nearest target `(squared distance, index)` within `max_d` of every source point
/// moved by `t` (`None` beyond it), each search bounded by `max_d` and started from the
/// point's previous nearest target when it had one.
fn nearest(
    src: &[Point],
    tree: &Tree,
    tgt: &[Point],
    t: &Transform,
    max_d: f64,
    prev: &[Option<(f32, u32)>],
) -> Vec<Option<(f32, u32)>> {
    let max_sq = (max_d * max_d) as f32;
    src.par_iter()
        .enumerate()
        .map(|(i, p)| {
            let hint = prev
                .get(i)
                .copied()
                .flatten()
                .map(|(_, j)| (&tgt[j as usize], j));
            tree.nearest_one_within(&apply(t, p), max_sq, hint)
        })
        .collect()
}

/// Pairs (source point, its nearest target, squared distance) of the points with one.
fn pairs(src: &[Point], tgt: &[Point], nn: &[Option<(f32, u32)>]) -> Vec<(Point, Point, f64)> {
    src.iter()
        .zip(nn)
        .filter_map(|(p, n)| n.map(|(d2, j)| (*p, tgt[j as usize], d2 as f64)))
        .collect()
}

pub fn icp(
    src: &[Point],
    tgt: &[Point],
    init: &Transform,
    params: &IcpParams,
) -> Result<IcpResult> {
    check_transform(init)?;
    check_finite(src)?;
    check_finite(tgt)?;
    if src.is_empty() || tgt.is_empty() {
        return invalid("ICP needs non-empty source and target clouds");
    }
    if !(params.max_distance.is_finite() && params.max_distance > 0.0) {
        return invalid(format!(
            "max_distance must be a positive finite number, got {}",
            params.max_distance
        ));
    }
    if !(params.tolerance.is_finite() && params.tolerance >= 0.0) {
        return invalid("tolerance must be a finite number >= 0");
    }
    if params.max_iterations > MAX_ITERATIONS {
        return invalid(format!(
            "max_iterations must be at most {MAX_ITERATIONS}, got {}",
            params.max_iterations
        ));
    }
    let tree = Tree::new(tgt)?;
    let mut t = *init;
    let mut iterations = 0;
    let mut nn = Vec::new();
    for _ in 0..params.max_iterations {
        nn = nearest(src, &tree, tgt, &t, params.max_distance, &nn);
        let found = pairs(src, tgt, &nn);
        let p: Vec<Vector3<f64>> = found
            .iter()
            .map(|(a, _, _)| Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64))
            .collect();
        let q: Vec<Vector3<f64>> = found
            .iter()
            .map(|(_, b, _)| Vector3::new(b[0] as f64, b[1] as f64, b[2] as f64))
            .collect();
        let Some(fit) = kabsch(&p, &q) else { break };
        iterations += 1;
        let old = to_rigid(&t);
        let change = (fit.r - old.r).norm() + (fit.t - old.t).norm();
        t = fit.to_matrix();
        if change <= params.tolerance {
            break;
        }
    }
    nn = nearest(src, &tree, tgt, &t, params.max_distance, &nn);
    let found = pairs(src, tgt, &nn);
    let n = found.len();
    let rmse = if n > 0 {
        (found.iter().map(|f| f.2).sum::<f64>() / n as f64).sqrt()
    } else {
        0.0
    };
    Ok(IcpResult {
        transform: t,
        fitness: n as f64 / src.len() as f64,
        inlier_rmse: rmse,
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn surface(n: usize) -> Vec<Point> {
        let mut rng = SplitMix64::new(9);
        (0..n)
            .map(|_| {
                let (u, v) = (rng.uniform() * 2.0, rng.uniform() * 2.0);
                [
                    u as f32,
                    v as f32,
                    (0.3 * (3.0 * u).sin() * (2.0 * v).cos()) as f32,
                ]
            })
            .collect()
    }

    #[test]
    fn recovers_a_small_offset() {
        let tgt = surface(20_000);
        let (c, s) = (0.03f64.cos(), 0.03f64.sin());
        let truth = [
            [c, -s, 0.0, 0.02],
            [s, c, 0.0, -0.01],
            [0.0, 0.0, 1.0, 0.015],
            [0.0, 0.0, 0.0, 1.0],
        ];
        // source = truth^-1 applied to the target: ICP from the identity must find truth.
        let inv = to_rigid(&truth);
        let rt = inv.r.transpose();
        let src: Vec<Point> = tgt
            .iter()
            .map(|p| {
                let v = rt * (Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - inv.t);
                [v[0] as f32, v[1] as f32, v[2] as f32]
            })
            .collect();
        let id = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let params = IcpParams {
            max_distance: 0.1,
            max_iterations: 100,
            tolerance: 1e-9,
        };
        let r = icp(&src, &tgt, &id, &params).unwrap();
        let err = r
            .transform
            .iter()
            .flatten()
            .zip(truth.iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-3, "{:?}", r.transform);
        assert!(r.fitness > 0.99 && r.inlier_rmse < 1e-3);
    }

    #[test]
    fn bad_input_is_an_error() {
        let p = surface(10);
        let id = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let bad = IcpParams {
            max_distance: 0.0,
            ..Default::default()
        };
        assert!(icp(&p, &p, &id, &bad).is_err());
        assert!(icp(&[], &p, &id, &IcpParams::default()).is_err());
        let mut t = id;
        t[3][0] = 1.0;
        assert!(icp(&p, &p, &t, &IcpParams::default()).is_err());
    }
}
