//! Analytic ray casting against primitives, for the synthetic depth-camera and LiDAR
//! scanners of `lahnet_rs.data.synthetic`.
//!
//! Every primitive is a unit shape (cube `[-1, 1]³`, capped cylinder `x² + y² ≤ 1, |z| ≤ 1`,
//! or sphere) under an affine map `p = A·u + c` (rotation times per-axis half-extents, so
//! tilted boxes, elliptic cylinders and ellipsoids are all one shape each). A ray is mapped
//! into the unit frame with `A⁻¹`; the ray parameter `t` is unchanged by an affine map, so
//! hits compare directly across shapes. A bounding sphere rejects most rays first.

use crate::error::{invalid, Result};
use rayon::prelude::*;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Cube,
    Cylinder,
    Sphere,
}

impl Kind {
    pub fn from_code(code: u8) -> Result<Self> {
        match code {
            0 => Ok(Kind::Cube),
            1 => Ok(Kind::Cylinder),
            2 => Ok(Kind::Sphere),
            _ => invalid(format!(
                "shape kind must be 0 (cube), 1 (cylinder) or 2 (sphere), got {code}"
            )),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shape {
    pub kind: Kind,
    pub centre: [f64; 3],
    /// `A⁻¹`, row-major: world offsets to unit-shape coordinates.
    pub inv: [[f64; 3]; 3],
    /// Radius of a sphere around `centre` containing the shape.
    pub bound: f64,
}

fn mul(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

fn det(m: &[[f64; 3]; 3]) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

fn inverse(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let d = det(m);
    if !(d.is_finite() && d.abs() > 1e-300) {
        return None;
    }
    let c =
        |r0: usize, c0: usize, r1: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    Some([
        [c(1, 1, 2, 2) / d, -c(0, 1, 2, 2) / d, c(0, 1, 1, 2) / d],
        [-c(1, 0, 2, 2) / d, c(0, 0, 2, 2) / d, -c(0, 0, 1, 2) / d],
        [c(1, 0, 2, 1) / d, -c(0, 0, 2, 1) / d, c(0, 0, 1, 1) / d],
    ])
}

impl Shape {
    /// A shape from its affine map `A` (row-major; columns are the unit shape's axes in
    /// world coordinates) and centre.
    pub fn new(kind: Kind, a: [[f64; 3]; 3], centre: [f64; 3]) -> Result<Self> {
        if a.iter().flatten().chain(&centre).any(|v| !v.is_finite()) {
            return invalid("shape parameters must be finite");
        }
        let Some(inv) = inverse(&a) else {
            return invalid("a shape's matrix must be invertible (non-zero extents)");
        };
        // The unit shape fits in the sphere of radius sqrt(3); its image in the sphere of
        // radius sqrt(3) · (largest column norm · sqrt 3) is loose; use the Frobenius norm.
        let frob = a.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
        let bound = match kind {
            Kind::Sphere => frob,
            _ => frob * 3f64.sqrt(),
        };
        Ok(Self {
            kind,
            centre,
            inv,
            bound,
        })
    }

    /// The smallest `t > t_min` where `o + t·d` enters the shape, if any.
    fn hit(&self, o: [f64; 3], d: [f64; 3], t_min: f64) -> Option<f64> {
        let w = [
            o[0] - self.centre[0],
            o[1] - self.centre[1],
            o[2] - self.centre[2],
        ];
        // Bounding sphere: |w + t d|² = r² has a real root beyond t_min?
        let dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let wd = w[0] * d[0] + w[1] * d[1] + w[2] * d[2];
        let ww = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
        let disc = wd * wd - dd * (ww - self.bound * self.bound);
        if disc < 0.0 || (-wd + disc.sqrt()) / dd <= t_min {
            return None;
        }
        let lo = mul(&self.inv, w);
        let ld = mul(&self.inv, d);
        let (t0, t1) = match self.kind {
            Kind::Cube => slab(lo, ld, 0..3)?,
            Kind::Sphere => quadric(lo, ld, 3)?,
            Kind::Cylinder => {
                let (a0, a1) = quadric(lo, ld, 2)?;
                let (b0, b1) = slab(lo, ld, 2..3)?;
                let (t0, t1) = (a0.max(b0), a1.min(b1));
                if t0 > t1 {
                    return None;
                }
                (t0, t1)
            }
        };
        // Entry point, or the exit point when the ray starts inside (a camera in a room).
        if t0 > t_min {
            Some(t0)
        } else if t1 > t_min {
            Some(t1)
        } else {
            None
        }
    }
}

/// The interval where `o + t d` lies within `[-1, 1]` on the given axes.
fn slab(o: [f64; 3], d: [f64; 3], axes: std::ops::Range<usize>) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in axes {
        if d[k] == 0.0 {
            if o[k].abs() > 1.0 {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[k];
        let (a, b) = ((-1.0 - o[k]) * inv, (1.0 - o[k]) * inv);
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        t0 = t0.max(a);
        t1 = t1.min(b);
        if t0 > t1 {
            return None;
        }
    }
    Some((t0, t1))
}

/// The interval where the first `dims` coordinates of `o + t d` lie in the unit ball.
fn quadric(o: [f64; 3], d: [f64; 3], dims: usize) -> Option<(f64, f64)> {
    let (mut a, mut b, mut c) = (0.0, 0.0, -1.0);
    for k in 0..dims {
        a += d[k] * d[k];
        b += o[k] * d[k];
        c += o[k] * o[k];
    }
    if a == 0.0 {
        return (c <= 0.0).then_some((f64::NEG_INFINITY, f64::INFINITY));
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    Some(((-b - s) / a, (-b + s) / a))
}

/// For every ray `origin + t·dirs[k]`, the nearest hit `t` in `(t_min, t_max]` over all
/// shapes (`f32::INFINITY` where none), and the index of the shape hit (`u32::MAX` where
/// none). Directions need not be unit: `t` is in units of each direction's length.
pub fn cast(
    shapes: &[Shape],
    origin: [f64; 3],
    dirs: &[[f32; 3]],
    t_min: f64,
    t_max: f64,
) -> Result<(Vec<f32>, Vec<u32>)> {
    if origin.iter().any(|v| !v.is_finite()) || dirs.iter().flatten().any(|v| !v.is_finite()) {
        return invalid("ray origin and directions must be finite");
    }
    if !(t_min >= 0.0 && t_max > t_min) {
        return invalid(format!(
            "need 0 <= t_min < t_max, got t_min {t_min}, t_max {t_max}"
        ));
    }
    Ok(dirs
        .par_iter()
        .map(|d| {
            let d = [d[0] as f64, d[1] as f64, d[2] as f64];
            let mut best = (t_max, u32::MAX);
            for (i, s) in shapes.iter().enumerate() {
                if let Some(t) = s.hit(origin, d, t_min) {
                    if t <= best.0 {
                        best = (t, i as u32);
                    }
                }
            }
            if best.1 == u32::MAX {
                (f32::INFINITY, u32::MAX)
            } else {
                (best.0 as f32, best.1)
            }
        })
        .unzip())
}

#[cfg(test)]
mod tests {
    use super::*;

    const I: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

    fn scaled(s: f64) -> [[f64; 3]; 3] {
        [[s, 0.0, 0.0], [0.0, s, 0.0], [0.0, 0.0, s]]
    }

    #[test]
    fn hits_each_kind_at_the_expected_distance() {
        let shapes = [
            Shape::new(Kind::Sphere, scaled(0.5), [0.0, 0.0, 5.0]).unwrap(),
            Shape::new(Kind::Cube, scaled(0.5), [3.0, 0.0, 5.0]).unwrap(),
            Shape::new(Kind::Cylinder, scaled(0.5), [-3.0, 0.0, 5.0]).unwrap(),
        ];
        let dirs = [
            [0.0, 0.0, 1.0],
            [0.6, 0.0, 1.0],
            [-0.6, 0.0, 1.0],
            [0.0, 1.0, 0.0],
        ];
        let (t, id) = cast(&shapes, [0.0; 3], &dirs, 0.0, 100.0).unwrap();
        assert!((t[0] - 4.5).abs() < 1e-6 && id[0] == 0);
        // The cube's near face z = 4.5 at x = 0.6 * 4.5 = 2.7 lies within [2.5, 3.5].
        assert!((t[1] - 4.5).abs() < 1e-6 && id[1] == 1);
        // The cylinder (axis z) is entered through its side: x = -2.5 - ... solve |x+3| = 0.5
        // along x = -0.6 t, z = t: first at t = 2.5 / 0.6 = 4.1667 (z = 4.17, outside the cap
        // range [4.5, 5.5]), so the entry is the cap z = 4.5 at x = -2.7: inside the disc.
        assert!((t[2] - 4.5).abs() < 1e-6 && id[2] == 2, "{}", t[2]);
        assert!(t[3].is_infinite() && id[3] == u32::MAX);
    }

    #[test]
    fn a_camera_inside_a_box_sees_its_walls() {
        let room = Shape::new(Kind::Cube, scaled(2.0), [0.0; 3]).unwrap();
        let (t, _) = cast(&[room], [0.5, 0.0, 0.0], &[[1.0, 0.0, 0.0]], 0.0, 10.0).unwrap();
        assert!((t[0] - 1.5).abs() < 1e-6);
    }

    #[test]
    fn nearest_shape_wins_and_range_limits_apply() {
        let near = Shape::new(Kind::Sphere, I, [0.0, 0.0, 3.0]).unwrap();
        let far = Shape::new(Kind::Sphere, I, [0.0, 0.0, 6.0]).unwrap();
        let (t, id) = cast(&[far, near], [0.0; 3], &[[0.0, 0.0, 1.0]], 0.0, 10.0).unwrap();
        assert!((t[0] - 2.0).abs() < 1e-6 && id[0] == 1);
        let (t, _) = cast(&[far, near], [0.0; 3], &[[0.0, 0.0, 1.0]], 0.0, 1.5).unwrap();
        assert!(t[0].is_infinite());
    }

    #[test]
    fn rotated_box_matches_its_rotation() {
        // A cube rotated 45 degrees about z: the ray along x meets the edge at sqrt(2)/2.
        let (c, s) = (
            std::f64::consts::FRAC_1_SQRT_2,
            std::f64::consts::FRAC_1_SQRT_2,
        );
        let a = [
            [c * 0.5, -s * 0.5, 0.0],
            [s * 0.5, c * 0.5, 0.0],
            [0.0, 0.0, 0.5],
        ];
        let b = Shape::new(Kind::Cube, a, [5.0, 0.0, 0.0]).unwrap();
        let (t, _) = cast(&[b], [0.0; 3], &[[1.0, 0.0, 0.0]], 0.0, 100.0).unwrap();
        assert!((t[0] as f64 - (5.0 - 0.5 * 2f64.sqrt())).abs() < 1e-5);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(Shape::new(Kind::Cube, [[0.0; 3]; 3], [0.0; 3]).is_err());
        assert!(Shape::new(Kind::Cube, I, [f64::NAN, 0.0, 0.0]).is_err());
        assert!(Kind::from_code(7).is_err());
        let s = Shape::new(Kind::Cube, I, [0.0; 3]).unwrap();
        assert!(cast(&[s], [0.0; 3], &[[f32::NAN, 0.0, 0.0]], 0.0, 1.0).is_err());
        assert!(cast(&[s], [0.0; 3], &[[1.0, 0.0, 0.0]], 1.0, 1.0).is_err());
    }
}
