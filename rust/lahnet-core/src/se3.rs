//! Rigid transforms and the least-squares fit between point sets (Kabsch / Umeyama
//! without scale, nalgebra's SVD, reflection fixed).

use nalgebra::{Matrix3, Vector3};

/// `y = r x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

impl Rigid {
    pub fn identity() -> Self {
        Self {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
    }

    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.r * p + self.t
    }

    /// From a row-major 4x4 (its last row ignored).
    pub fn from_matrix(m: &[[f64; 4]; 4]) -> Self {
        Self {
            r: Matrix3::from_fn(|i, j| m[i][j]),
            t: Vector3::new(m[0][3], m[1][3], m[2][3]),
        }
    }

    /// Row-major 4x4.
    pub fn to_matrix(&self) -> [[f64; 4]; 4] {
        std::array::from_fn(|i| {
            std::array::from_fn(|j| match (i, j) {
                (3, 3) => 1.0,
                (3, _) => 0.0,
                (_, 3) => self.t[i],
                _ => self.r[(i, j)],
            })
        })
    }
}

/// The rotation and translation that best map `p[i]` onto `q[i]` in least squares, or
/// `None` when the points do not fix one (fewer than three, or all collinear).
pub fn kabsch(p: &[Vector3<f64>], q: &[Vector3<f64>]) -> Option<Rigid> {
    if p.len() != q.len() || p.len() < 3 {
        return None;
    }
    let n = p.len() as f64;
    let cp = p.iter().sum::<Vector3<f64>>() / n;
    let cq = q.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (a, b) in p.iter().zip(q) {
        h += (a - cp) * (b - cq).transpose();
    }
    let r = rotation_from_covariance(&h)?;
    Some(Rigid { r, t: cq - r * cp })
}

/// Weighted least squares: minimises `sum w_i |R p_i + t - q_i|^2` (weights >= 0, not all
/// zero). `None` when the weighted points do not fix a rotation.
pub fn kabsch_weighted(p: &[Vector3<f64>], q: &[Vector3<f64>], w: &[f64]) -> Option<Rigid> {
    if p.len() != q.len() || p.len() != w.len() || p.len() < 3 {
        return None;
    }
    let total: f64 = w.iter().sum();
    if !(total > 0.0 && total.is_finite()) || w.iter().any(|&x| x < 0.0) {
        return None;
    }
    let mut cp = Vector3::zeros();
    let mut cq = Vector3::zeros();
    for ((a, b), &x) in p.iter().zip(q).zip(w) {
        cp += a * x;
        cq += b * x;
    }
    cp /= total;
    cq /= total;
    let mut h = Matrix3::zeros();
    for ((a, b), &x) in p.iter().zip(q).zip(w) {
        h += (a - cp) * (b - cq).transpose() * x;
    }
    rotation_from_covariance(&h).map(|r| Rigid { r, t: cq - r * cp })
}

/// The proper rotation `R` maximising `tr(R H)` for a cross-covariance `H`, or `None` when
/// `H` has rank below 2 (collinear or coincident points: the rotation is not determined);
/// a reflection is fixed by flipping the axis of the smallest singular value.
fn rotation_from_covariance(h: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = h.try_svd(true, true, 1e-12, 200)?;
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    let (mut smin, mut imin, smax) = (f64::INFINITY, 0, s.max());
    for i in 0..3 {
        if s[i] < smin {
            smin = s[i];
            imin = i;
        }
    }
    let middle = s.sum() - smin - smax;
    if smax <= 0.0 || smax.is_nan() || middle <= 1e-9 * smax {
        return None;
    }
    let mut v = v_t.transpose();
    if (v * u.transpose()).determinant() < 0.0 {
        v.column_mut(imin).neg_mut();
    }
    Some(v * u.transpose())
}

/// Largest deviation of `RᵀR` from the identity accepted as a rotation (float32 inputs and
/// printed ground truth carry ~1e-6; a scale or shear is far beyond).
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Rejects matrices that are not rotations (scale, shear, reflection): functions that
/// assume a rigid motion would otherwise return a silent wrong answer.
pub fn check_rotation(r: &[[f64; 3]; 3]) -> crate::Result<()> {
    let m = Matrix3::from_fn(|i, j| r[i][j]);
    let err = (m.transpose() * m - Matrix3::identity()).abs().max();
    if err.is_nan() || err > ROTATION_TOLERANCE {
        return Err(crate::Error::InvalidArgument(format!(
            "transform must be rigid: its rotation part is not orthonormal (|RᵀR - I| = {err:.2e})"
        )));
    }
    if m.determinant() <= 0.0 {
        return Err(crate::Error::InvalidArgument(
            "transform must be rigid: its rotation part is a reflection (det < 0)".into(),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    #[test]
    fn recovers_a_known_transform() {
        let r = Rotation3::from_euler_angles(0.3, -1.1, 2.0).into_inner();
        let t = Vector3::new(0.5, -2.0, 3.0);
        let p: Vec<Vector3<f64>> = (0..10)
            .map(|i| Vector3::new(i as f64, (i * i) as f64 * 0.1, (i as f64).sin()))
            .collect();
        let q: Vec<Vector3<f64>> = p.iter().map(|x| r * x + t).collect();
        let fit = kabsch(&p, &q).unwrap();
        assert!((fit.r - r).norm() < 1e-9 && (fit.t - t).norm() < 1e-9);
        assert!((fit.r.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn weighted_fit_ignores_zero_weight_outliers() {
        let r = Rotation3::from_euler_angles(0.2, 0.5, -0.9).into_inner();
        let t = Vector3::new(1.0, 0.0, -1.0);
        let p: Vec<Vector3<f64>> = (0..8)
            .map(|i| Vector3::new(i as f64, (i % 3) as f64, (i * i % 5) as f64))
            .collect();
        let mut q: Vec<Vector3<f64>> = p.iter().map(|x| r * x + t).collect();
        q[7] += Vector3::new(5.0, -3.0, 2.0);
        let mut w = vec![0.5; 8];
        w[7] = 0.0;
        let fit = kabsch_weighted(&p, &q, &w).unwrap();
        assert!((fit.r - r).norm() < 1e-9 && (fit.t - t).norm() < 1e-9);
        let plain = kabsch(&p[..7], &q[..7]).unwrap();
        assert!((plain.r - fit.r).norm() < 1e-9);
        assert!(kabsch_weighted(&p, &q, &[0.0; 8]).is_none());
    }

    #[test]
    fn degenerate_sets_are_none() {
        let line: Vec<Vector3<f64>> = (0..5)
            .map(|i| Vector3::new(i as f64, 2.0 * i as f64, 0.0))
            .collect();
        assert!(kabsch(&line, &line).is_none());
        assert!(kabsch(&line[..2], &line[..2]).is_none());
        let same = vec![Vector3::new(1.0, 1.0, 1.0); 4];
        assert!(kabsch(&same, &same).is_none());
    }

    #[test]
    fn planar_points_give_a_proper_rotation() {
        // Three points: H has rank 2, the reflection fix must pick det +1.
        let p = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
        ];
        let r = Rotation3::from_euler_angles(0.0, 0.0, 0.7).into_inner();
        let q: Vec<_> = p.iter().map(|x| r * x).collect();
        let fit = kabsch(&p, &q).unwrap();
        assert!((fit.r - r).norm() < 1e-9);
    }
}
