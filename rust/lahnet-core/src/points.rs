//! Point-cloud primitives shared by the geometry modules: validation, bounds, exact centroid.

use crate::error::{Error, Result};
use rayon::prelude::*;

/// A point in metres, as stored by every reader of the project.
pub type Point = [f32; 3];

/// Points are indexed with `u32` internally (half the memory of `usize` in sort keys).
pub(crate) fn check_len(points: &[Point]) -> Result<()> {
    if points.len() > u32::MAX as usize {
        return Err(Error::TooLarge(format!(
            "at most {} points are supported, got {}",
            u32::MAX,
            points.len()
        )));
    }
    Ok(())
}

/// Rejects NaN and Inf, naming the first offending row (deterministic whatever the threads).
pub fn check_finite(points: &[Point]) -> Result<()> {
    let bad = points
        .par_iter()
        .position_first(|p| !p.iter().all(|v| v.is_finite()));
    match bad {
        Some(row) => Err(Error::NonFinite { row }),
        None => Ok(()),
    }
}

/// Axis-aligned bounds `(lo, hi)`; min and max are exact, so the result is order independent.
/// Empty input gives `([0;3], [0;3])`.
pub fn bounds(points: &[Point]) -> (Point, Point) {
    if points.is_empty() {
        return ([0.0; 3], [0.0; 3]);
    }
    let init = || ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    points
        .par_iter()
        .fold(init, |(mut lo, mut hi), p| {
            for a in 0..3 {
                lo[a] = lo[a].min(p[a]);
                hi[a] = hi[a].max(p[a]);
            }
            (lo, hi)
        })
        .reduce(init, |(mut lo, mut hi), (l2, h2)| {
            for a in 0..3 {
                lo[a] = lo[a].min(l2[a]);
                hi[a] = hi[a].max(h2[a]);
            }
            (lo, hi)
        })
}

/// `frexp` exponent: the `e` with `2^(e-1) <= |x| < 2^e` for finite non-zero `x`.
fn frexp_exponent(x: f64) -> i32 {
    let biased = ((x.abs().to_bits() >> 52) & 0x7ff) as i32;
    biased - 1022
}

/// `2^k` built from its bits: exact, unlike a libm `powi`.
pub(crate) fn pow2(k: i32) -> f64 {
    f64::from_bits(((1023 + k) as u64) << 52)
}

/// Mean of the points, independent of their order and of the thread count.
///
/// A floating-point sum depends on the order of its terms, and the partition must not
/// (a flipped argmax near a bin boundary would move a point to another window). Each
/// coordinate is rounded onto a fixed-point grid of 2^-k (k chosen so that every value
/// is below 2^30 in magnitude, i.e. a resolution of ~1e-9 of the extent) and summed
/// exactly in `i64`; only the final division rounds.
pub fn exact_mean(points: &[Point]) -> [f64; 3] {
    if points.is_empty() {
        return [0.0; 3];
    }
    let (lo, hi) = bounds(points);
    let max_abs = (0..3)
        .map(|a| lo[a].abs().max(hi[a].abs()) as f64)
        .fold(0.0, f64::max);
    if max_abs == 0.0 {
        return [0.0; 3];
    }
    let k = 30 - frexp_exponent(max_abs);
    let scale = pow2(k);
    let sums = points
        .par_iter()
        .fold(
            || [0i64; 3],
            |mut s, p| {
                for a in 0..3 {
                    s[a] += (p[a] as f64 * scale).round_ties_even() as i64;
                }
                s
            },
        )
        .reduce(|| [0i64; 3], |x, y| [x[0] + y[0], x[1] + y[1], x[2] + y[2]]);
    let n = points.len() as f64;
    let inv = pow2(-k);
    [
        sums[0] as f64 / n * inv,
        sums[1] as f64 / n * inv,
        sums[2] as f64 / n * inv,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frexp_matches_definition() {
        for &x in &[1.0, 0.5, 0.75, 3.0, 1e-30, 123456.0] {
            let e = frexp_exponent(x);
            assert!(pow2(e - 1) <= x && x < pow2(e), "{x} {e}");
        }
    }

    #[test]
    fn mean_is_order_independent_and_close() {
        let pts: Vec<Point> = (0..1000)
            .map(|i| {
                let t = i as f32 * 0.37;
                [t.sin() * 3.0, t.cos() * 0.1 + 7.0, (t * 0.1).fract() - 2.0]
            })
            .collect();
        let mut rev = pts.clone();
        rev.reverse();
        let m = exact_mean(&pts);
        assert_eq!(m, exact_mean(&rev));
        for a in 0..3 {
            let naive: f64 = pts.iter().map(|p| p[a] as f64).sum::<f64>() / 1000.0;
            assert!((naive - m[a]).abs() < 1e-6, "{naive} {}", m[a]);
        }
    }

    #[test]
    fn finite_check_names_first_row() {
        let pts = vec![
            [0.0, 0.0, 0.0],
            [f32::NAN, 0.0, 0.0],
            [0.0, f32::INFINITY, 0.0],
        ];
        assert_eq!(check_finite(&pts), Err(Error::NonFinite { row: 1 }));
        assert_eq!(check_finite(&pts[..1]), Ok(()));
    }
}
