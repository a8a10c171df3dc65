//! Normals of planar neighbourhoods: the principal-component fit of each point's `k`
//! nearest points (itself included), kept where the patch is flat. The up estimate and
//! the wall yaw prior of the rotation search read them (Python's `lahnet_rs.up`).

use crate::error::{invalid, Result};
use crate::knn::knn;
use crate::points::Point;
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// Unit normals (eigenvector of the smallest eigenvalue of the neighbourhood's scatter
/// matrix), in point order, of the points whose smallest eigenvalue is at most
/// `flatness` times the scatter's trace: only planar patches give a normal. The sign of
/// a normal is not defined (callers fold it). Needs `1 <= k <= points.len()`.
pub fn planar_normals(points: &[Point], k: usize, flatness: f64) -> Result<Vec<[f64; 3]>> {
    if !(flatness.is_finite() && flatness >= 0.0) {
        return invalid(format!(
            "flatness must be a finite number >= 0, got {flatness}"
        ));
    }
    let (_, index) = knn(points, points, k)?;
    let fits: Vec<Option<[f64; 3]>> = index
        .par_chunks(k)
        .map(|nb| planar_fit(points, nb, flatness))
        .collect();
    Ok(fits.into_iter().flatten().collect())
}

/// The normal of the points `nb` of `points` when their patch is flat enough.
fn planar_fit(points: &[Point], nb: &[u32], flatness: f64) -> Option<[f64; 3]> {
    let at = |i: &u32| {
        let p = points[*i as usize];
        Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
    };
    let mean = nb.iter().map(at).sum::<Vector3<f64>>() / nb.len() as f64;
    let mut scatter = Matrix3::zeros();
    for d in nb.iter().map(|i| at(i) - mean) {
        scatter += d * d.transpose();
    }
    let eig = scatter.symmetric_eigen();
    let (low, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .fold(
            (0, f64::INFINITY),
            |m, (i, &w)| if w < m.1 { (i, w) } else { m },
        );
    let trace = scatter.trace().max(1e-30);
    if eig.eigenvalues[low] > flatness * trace {
        return None;
    }
    let n = eig.eigenvectors.column(low).normalize();
    Some([n[0], n[1], n[2]])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// A noisy horizontal plane (normal ±z) beside a noisy ball (not planar).
    fn plane_and_ball() -> (Vec<Point>, usize) {
        let mut rng = SplitMix64::new(5);
        let mut pts = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                let z = 0.001 * (rng.uniform() - 0.5);
                pts.push([i as f32 * 0.02, j as f32 * 0.02, z as f32]);
            }
        }
        let plane = pts.len();
        for _ in 0..400 {
            let v: Vec<f32> = (0..3).map(|_| (rng.uniform() - 0.5) as f32).collect();
            pts.push([5.0 + v[0], 5.0 + v[1], 5.0 + v[2]]);
        }
        (pts, plane)
    }

    #[test]
    fn a_plane_gives_its_normal_and_a_ball_few() {
        let (pts, plane) = plane_and_ball();
        let n = planar_normals(&pts, 16, 0.05).unwrap();
        // every plane point, in order, and few of the ball's (a random patch of it can be flat)
        assert!(n.len() >= plane && n.len() < plane + 40, "{}", n.len());
        for v in &n[..plane] {
            assert!(v[2].abs() > 0.999, "{v:?}");
            let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            assert!((norm - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn the_same_whatever_the_threads() {
        let (pts, _) = plane_and_ball();
        let run = |t| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap();
            pool.install(|| planar_normals(&pts, 16, 0.05).unwrap())
        };
        assert_eq!(run(1), run(3));
    }

    #[test]
    fn bad_input_is_an_error() {
        let (pts, _) = plane_and_ball();
        assert!(planar_normals(&pts, 0, 0.05).is_err());
        assert!(planar_normals(&pts[..10], 16, 0.05).is_err());
        assert!(planar_normals(&pts, 16, f64::NAN).is_err());
        assert!(planar_normals(&pts, 16, -1.0).is_err());
        assert!(planar_normals(&[[f32::NAN, 0.0, 0.0]; 20], 16, 0.05).is_err());
    }
}
