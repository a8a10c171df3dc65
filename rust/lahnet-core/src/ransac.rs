//! RANSAC over putative correspondences: 3-point hypotheses, an edge-length pre-check,
//! adaptive termination, a least-squares refit on the inliers.
//!
//! Determinism: hypothesis `k` draws its sample from its own generator, seeded by
//! `(seed, k)`, and hypotheses are scored in fixed-size batches; the best is chosen by
//! `(inlier count, lowest k)` and the stopping rule is checked between batches. So the
//! result for a seed does not depend on the number of threads.

use crate::error::{invalid, Result};
use crate::points::Point;
use crate::rng::SplitMix64;
use crate::se3::{kabsch, kabsch_weighted, Rigid};
use nalgebra::Vector3;
use rayon::prelude::*;

/// Hypotheses per batch: the granularity of parallel work and of the stopping rule.
pub const BATCH: usize = 256;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacParams {
    /// Inlier threshold on the residual `|R p + t - q|` (metres).
    pub distance: f64,
    pub max_iterations: usize,
    /// Stop once a hypothesis better than the best is this unlikely to exist.
    pub confidence: f64,
    pub seed: u64,
    /// Edge-length consistency of a sample (Open3D's `CorrespondenceCheckerBasedOnEdgeLength`).
    pub edge_ratio: f64,
    /// Rounds of "inliers, then refit" after the search.
    pub refine_rounds: usize,
}

impl Default for RansacParams {
    fn default() -> Self {
        Self {
            distance: 0.05,
            max_iterations: 50_000,
            confidence: 0.999,
            seed: 0,
            edge_ratio: 0.9,
            refine_rounds: 3,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RansacResult {
    /// Source to target, row-major 4x4 (identity when `success` is false).
    pub transform: [[f64; 4]; 4],
    pub inliers: Vec<bool>,
    /// RMS residual of the inliers.
    pub inlier_rmse: f64,
    /// Inliers / correspondences.
    pub fitness: f64,
    /// Hypotheses drawn.
    pub iterations: usize,
    /// False when no non-degenerate hypothesis was found (e.g. all points collinear).
    pub success: bool,
}

/// Correspondence coordinates, single precision structure-of-arrays for scoring.
pub(crate) struct Pairs {
    pub(crate) p: Vec<Vector3<f64>>,
    pub(crate) q: Vec<Vector3<f64>>,
    pub(crate) soa: [Vec<f32>; 6],
}

impl Pairs {
    pub(crate) fn new(src: &[Point], tgt: &[Point], corr: &[[u32; 2]]) -> Self {
        let v = |x: &Point| Vector3::new(x[0] as f64, x[1] as f64, x[2] as f64);
        let p: Vec<_> = corr.iter().map(|c| v(&src[c[0] as usize])).collect();
        let q: Vec<_> = corr.iter().map(|c| v(&tgt[c[1] as usize])).collect();
        let soa = std::array::from_fn(|a| {
            let side = if a < 3 { &p } else { &q };
            side.iter().map(|x| x[a % 3] as f32).collect()
        });
        Self { p, q, soa }
    }

    pub(crate) fn len(&self) -> usize {
        self.p.len()
    }

    /// Number of pairs with squared residual below `d2` (vectorisable single precision).
    pub(crate) fn count(&self, h: &Rigid, d2: f32) -> usize {
        let r: [f32; 9] = std::array::from_fn(|k| h.r[(k / 3, k % 3)] as f32);
        let t: [f32; 3] = std::array::from_fn(|k| h.t[k] as f32);
        let [px, py, pz, qx, qy, qz] = &self.soa;
        let mut n = 0usize;
        for i in 0..self.len() {
            let ex = r[0] * px[i] + r[1] * py[i] + r[2] * pz[i] + t[0] - qx[i];
            let ey = r[3] * px[i] + r[4] * py[i] + r[5] * pz[i] + t[1] - qy[i];
            let ez = r[6] * px[i] + r[7] * py[i] + r[8] * pz[i] + t[2] - qz[i];
            n += (ex * ex + ey * ey + ez * ez < d2) as usize;
        }
        n
    }

    pub(crate) fn inliers(&self, h: &Rigid, d: f64) -> Vec<bool> {
        self.p
            .iter()
            .zip(&self.q)
            .map(|(p, q)| (h.apply(p) - q).norm() < d)
            .collect()
    }
}

/// Three distinct indices for hypothesis `k`.
fn sample(seed: u64, k: usize, n: usize) -> [usize; 3] {
    let mut rng = SplitMix64::new(seed ^ (k as u64).wrapping_mul(0xD134_2543_DE82_EF95));
    let mut pick = || (rng.next_u64() % n as u64) as usize;
    let a = pick();
    let mut b = pick();
    while b == a {
        b = pick();
    }
    let mut c = pick();
    while c == a || c == b {
        c = pick();
    }
    [a, b, c]
}

/// Open3D's edge-length check: every side of the source triangle within `ratio` of the
/// matching side of the target triangle.
fn edges_agree(pairs: &Pairs, s: [usize; 3], ratio: f64) -> bool {
    [(0, 1), (1, 2), (0, 2)].iter().all(|&(a, b)| {
        let ds = (pairs.p[s[a]] - pairs.p[s[b]]).norm();
        let dt = (pairs.q[s[a]] - pairs.q[s[b]]).norm();
        ds >= dt * ratio && dt >= ds * ratio
    })
}

fn hypothesis(pairs: &Pairs, seed: u64, k: usize, ratio: f64) -> Option<Rigid> {
    let s = sample(seed, k, pairs.len());
    if !edges_agree(pairs, s, ratio) {
        return None;
    }
    kabsch(&s.map(|i| pairs.p[i]), &s.map(|i| pairs.q[i]))
}

/// Hypotheses needed to draw an all-inlier sample with probability `confidence`.
fn needed(inlier_ratio: f64, confidence: f64) -> f64 {
    let w3 = inlier_ratio.powi(3);
    if w3 >= 1.0 {
        return 1.0;
    }
    if w3 <= 0.0 {
        return f64::INFINITY;
    }
    ((1.0 - confidence).ln() / (1.0 - w3).ln()).ceil()
}

/// Checks shared by the estimators: enough correspondences, indices in range, finite points.
pub(crate) fn check_correspondences(
    src: &[Point],
    tgt: &[Point],
    corr: &[[u32; 2]],
    what: &str,
) -> Result<()> {
    if corr.len() < 3 {
        return invalid(format!(
            "{what} needs at least 3 correspondences, got {}",
            corr.len()
        ));
    }
    if let Some(c) = corr
        .iter()
        .find(|c| c[0] as usize >= src.len() || c[1] as usize >= tgt.len())
    {
        return invalid(format!(
            "correspondence ({}, {}) is out of range for {} source and {} target points",
            c[0],
            c[1],
            src.len(),
            tgt.len()
        ));
    }
    crate::points::check_finite(src)?;
    crate::points::check_finite(tgt)
}

/// Bounds of the loop counts: beyond them a call would run for hours (each refinement round
/// scans every correspondence), which is a hang to the user.
pub const MAX_ITERATIONS: usize = 100_000_000;
pub const MAX_REFINE_ROUNDS: usize = 1000;

fn check(src: &[Point], tgt: &[Point], corr: &[[u32; 2]], prm: &RansacParams) -> Result<()> {
    check_correspondences(src, tgt, corr, "RANSAC")?;
    if !(prm.distance.is_finite() && prm.distance > 0.0) {
        return invalid(format!(
            "distance must be a positive finite number, got {}",
            prm.distance
        ));
    }
    if !(prm.confidence > 0.0 && prm.confidence < 1.0) {
        return invalid(format!(
            "confidence must be in (0, 1), got {}",
            prm.confidence
        ));
    }
    if prm.max_iterations == 0 || prm.max_iterations > MAX_ITERATIONS {
        return invalid(format!(
            "max_iterations must be in 1..={MAX_ITERATIONS}, got {}",
            prm.max_iterations
        ));
    }
    if prm.refine_rounds > MAX_REFINE_ROUNDS {
        return invalid(format!(
            "refine_rounds must be at most {MAX_REFINE_ROUNDS}, got {}",
            prm.refine_rounds
        ));
    }
    if !(prm.edge_ratio > 0.0 && prm.edge_ratio <= 1.0) {
        return invalid(format!(
            "edge_ratio must be in (0, 1], got {}",
            prm.edge_ratio
        ));
    }
    Ok(())
}

/// Estimates the source-to-target transform from correspondences `(source, target)`.
pub fn ransac(
    src: &[Point],
    tgt: &[Point],
    corr: &[[u32; 2]],
    prm: &RansacParams,
) -> Result<RansacResult> {
    check(src, tgt, corr, prm)?;
    let pairs = Pairs::new(src, tgt, corr);
    let n = pairs.len();
    let d2 = (prm.distance * prm.distance) as f32;
    let mut best: Option<(usize, usize, Rigid)> = None; // (count, k, hypothesis)
    let mut drawn = 0;
    while drawn < prm.max_iterations {
        let end = (drawn + BATCH).min(prm.max_iterations);
        let batch_best = (drawn..end)
            .into_par_iter()
            .filter_map(|k| {
                hypothesis(&pairs, prm.seed, k, prm.edge_ratio).map(|h| (pairs.count(&h, d2), k, h))
            })
            .reduce_with(|a, b| {
                if (b.0, std::cmp::Reverse(b.1)) > (a.0, std::cmp::Reverse(a.1)) {
                    b
                } else {
                    a
                }
            });
        drawn = end;
        if let Some(b) = batch_best {
            if best.as_ref().is_none_or(|a| b.0 > a.0) {
                best = Some(b);
            }
        }
        if let Some((count, _, _)) = best {
            if drawn as f64 >= needed(count as f64 / n as f64, prm.confidence) {
                break;
            }
        }
    }
    let Some((_, _, h)) = best else {
        return Ok(failure(n, drawn));
    };
    Ok(finish(
        &pairs,
        h,
        prm.distance,
        prm.refine_rounds,
        drawn,
        Refit::Plain,
    ))
}

/// The result of an estimator that found no hypothesis.
pub(crate) fn failure(n: usize, iterations: usize) -> RansacResult {
    RansacResult {
        transform: Rigid::identity().to_matrix(),
        inliers: vec![false; n],
        inlier_rmse: 0.0,
        fitness: 0.0,
        iterations,
        success: false,
    }
}

/// How the winning hypothesis is refit on its inliers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refit {
    /// `refine_rounds` least-squares refits on the inliers (Open3D's and FCGF's RANSAC).
    Plain,
    /// SC²-PCR's post refinement: up to `refine_rounds` refits, each inlier weighted by
    /// `1 / (1 + (r / distance)^2)` of its residual, until the inlier count stops changing.
    Weighted,
}

/// `refine_rounds` of "inliers of `h`, refit" (see [`Refit`]), then the result of the best.
pub(crate) fn finish(
    pairs: &Pairs,
    mut h: Rigid,
    distance: f64,
    refine_rounds: usize,
    iterations: usize,
    refit: Refit,
) -> RansacResult {
    let n = pairs.len();
    let mut inliers = pairs.inliers(&h, distance);
    let rounds = match refit {
        Refit::Plain => refine_rounds + 1,
        Refit::Weighted => refine_rounds,
    };
    for _ in 0..rounds {
        let (mut p, mut q, mut w) = (Vec::new(), Vec::new(), Vec::new());
        for ((a, b), _) in pairs
            .p
            .iter()
            .zip(&pairs.q)
            .zip(&inliers)
            .filter(|(_, &k)| k)
        {
            p.push(*a);
            q.push(*b);
            if refit == Refit::Weighted {
                let r = (h.apply(a) - b).norm() / distance;
                w.push(1.0 / (1.0 + r * r));
            }
        }
        let fit = match refit {
            Refit::Plain => kabsch(&p, &q),
            Refit::Weighted => kabsch_weighted(&p, &q, &w),
        };
        let Some(fit) = fit else { break };
        let next = pairs.inliers(&fit, distance);
        let count = next.iter().filter(|&&x| x).count();
        if count < 3 {
            break;
        }
        let settled = refit == Refit::Weighted && count == p.len();
        h = fit;
        inliers = next;
        if settled {
            break;
        }
    }
    let residuals: Vec<f64> = pairs
        .p
        .iter()
        .zip(&pairs.q)
        .zip(&inliers)
        .filter(|(_, &keep)| keep)
        .map(|((p, q), _)| (h.apply(p) - q).norm_squared())
        .collect();
    let count = residuals.len();
    RansacResult {
        transform: h.to_matrix(),
        inliers,
        inlier_rmse: if count > 0 {
            (residuals.iter().sum::<f64>() / count as f64).sqrt()
        } else {
            0.0
        },
        fitness: count as f64 / n as f64,
        iterations,
        success: true,
    }
}

/// Test data shared by the estimators' tests: `n` uniform source points in a 3 m cube, their
/// images under a fixed rigid motion, a share `outliers` of them replaced by random points.
#[cfg(test)]
pub(crate) mod test_scene {
    use crate::points::Point;
    use crate::rng::SplitMix64;
    use crate::se3::Rigid;
    use nalgebra::{Rotation3, Vector3};

    pub(crate) fn scene(
        n: usize,
        outliers: f64,
        seed: u64,
    ) -> (Vec<Point>, Vec<Point>, Vec<[u32; 2]>, Rigid) {
        let mut rng = SplitMix64::new(seed);
        let r = Rotation3::from_euler_angles(0.4, -0.2, 1.3).into_inner();
        let truth = Rigid {
            r,
            t: Vector3::new(0.3, -0.5, 1.2),
        };
        let src: Vec<Point> = (0..n)
            .map(|_| [0, 1, 2].map(|_| (rng.uniform() * 3.0) as f32))
            .collect();
        let mut tgt: Vec<Point> = src
            .iter()
            .map(|p| {
                let y = truth.apply(&Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64));
                [y[0] as f32, y[1] as f32, y[2] as f32]
            })
            .collect();
        for q in tgt.iter_mut() {
            if rng.uniform() < outliers {
                *q = [0, 1, 2].map(|_| (rng.uniform() * 3.0) as f32);
            }
        }
        let corr = (0..n as u32).map(|i| [i, i]).collect();
        (src, tgt, corr, truth)
    }
}

#[cfg(test)]
mod tests {
    use super::test_scene::scene;
    use super::*;

    #[test]
    fn recovers_the_transform_and_is_thread_independent() {
        let (src, tgt, corr, truth) = scene(2000, 0.9, 1);
        let prm = RansacParams {
            seed: 4,
            ..Default::default()
        };
        let res = ransac(&src, &tgt, &corr, &prm).unwrap();
        assert!(res.success);
        let expect = truth.to_matrix();
        for (row, want) in res.transform.iter().zip(&expect) {
            for (v, w) in row.iter().zip(want) {
                assert!((v - w).abs() < 1e-3, "{row:?} vs {want:?}");
            }
        }
        assert!((res.fitness - 0.1).abs() < 0.03, "{}", res.fitness);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| ransac(&src, &tgt, &corr, &prm).unwrap());
        assert_eq!(one, res);
    }

    #[test]
    fn collinear_input_fails_cleanly() {
        let pts: Vec<Point> = (0..50).map(|i| [i as f32 * 0.1, 0.0, 0.0]).collect();
        let corr: Vec<[u32; 2]> = (0..50).map(|i| [i, i]).collect();
        let res = ransac(
            &pts,
            &pts,
            &corr,
            &RansacParams {
                max_iterations: 1000,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(!res.success);
        assert_eq!(res.transform, Rigid::identity().to_matrix());
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = vec![[0.0f32; 3]; 5];
        assert!(ransac(&pts, &pts, &[[0, 0], [1, 1]], &RansacParams::default()).is_err());
        assert!(ransac(
            &pts,
            &pts,
            &[[0, 0], [1, 1], [9, 2]],
            &RansacParams::default()
        )
        .is_err());
        let bad = RansacParams {
            distance: -1.0,
            ..Default::default()
        };
        assert!(ransac(&pts, &pts, &[[0, 0], [1, 1], [2, 2]], &bad).is_err());
    }

    #[test]
    fn needed_iterations() {
        assert_eq!(needed(1.0, 0.999), 1.0);
        assert!(needed(0.0, 0.999).is_infinite());
        assert_eq!(needed(0.5, 0.99), 35.0);
    }
}
