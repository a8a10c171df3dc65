//! Analytic ray casting against primitives, for the synthetic depth-camera and LiDAR
//! scanners of `lahnet_rs.data.synthetic`.
//!
//! Every primitive is a unit shape (cube `[-1, 1]³`, capped cylinder `x² + y² ≤ 1, |z| ≤ 1`,
//! or sphere) under an affine map `p = A·u + c` (rotation times per-axis half-extents, so
//! tilted boxes, elliptic cylinders and ellipsoids are all one shape each). A ray is mapped
//! into the unit frame with `A⁻¹`; the ray parameter `t` is unchanged by an affine map, so
//! hits compare directly across shapes. A bounding sphere rejects most rays first, and
//! consecutive rays are cast in blocks that test only the shapes whose bounding sphere falls
//! within the block's cone of directions (the same hits as testing every shape).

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

fn norm_sq(v: [f64; 3]) -> f64 {
    v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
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
        // A sphere around the image: the unit ball's lies within the Frobenius norm (at
        // least its largest singular value); a cube's and a cylinder's (inside the cube)
        // within the farthest image of a corner of [-1, 1]^3, the cube's exact radius, widened
        // a little so that a ray grazing a corner still reaches the exact test.
        let corner = |c: usize| [c & 1, c & 2, c & 4].map(|b| if b != 0 { 1.0 } else { -1.0 });
        let bound = match kind {
            Kind::Sphere => a.iter().flatten().map(|v| v * v).sum::<f64>().sqrt(),
            _ => {
                let far = (0..8)
                    .map(|c| norm_sq(mul(&a, corner(c))))
                    .fold(0.0, f64::max);
                far.sqrt() * (1.0 + 1e-9)
            }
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
    let cones: Vec<ShapeCone> = shapes.iter().map(|s| ShapeCone::new(s, origin)).collect();
    Ok(dirs
        .par_chunks(BLOCK)
        .flat_map_iter(|block| {
            // Only the shapes whose bounding sphere can meet a ray of this block: the same
            // shapes in the same order as testing all of them, since every other one fails
            // its bounding-sphere test anyway.
            let near: Vec<(usize, &Shape)> = match RayCone::of(block) {
                Some(cone) => (shapes.iter().enumerate())
                    .filter(|(i, _)| cone.may_meet(&cones[*i]))
                    .collect(),
                None => shapes.iter().enumerate().collect(),
            };
            block
                .iter()
                .map(move |d| nearest_hit(&near, origin, d, t_min, t_max))
        })
        .unzip())
}

/// Rays per block: consecutive rays (a camera's row, a LiDAR's sweep) point nearly the same
/// way, so a block's cone is narrow and meets few shapes' bounding spheres.
const BLOCK: usize = 64;
/// Slack (radians) on the cone tests, far above their rounding.
const CONE_SLACK: f64 = 1e-6;

fn nearest_hit(
    near: &[(usize, &Shape)],
    origin: [f64; 3],
    d: &[f32; 3],
    t_min: f64,
    t_max: f64,
) -> (f32, u32) {
    let d = [d[0] as f64, d[1] as f64, d[2] as f64];
    let mut best = (t_max, u32::MAX);
    for &(i, s) in near {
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
}

/// A shape's bounding sphere seen from the ray origin: the unit direction to its centre and
/// the cosine and sine of its angular radius (`None`: the origin is inside, every ray
/// may meet it).
struct ShapeCone(Option<([f64; 3], f64, f64)>);

impl ShapeCone {
    fn new(s: &Shape, origin: [f64; 3]) -> Self {
        let v = [
            s.centre[0] - origin[0],
            s.centre[1] - origin[1],
            s.centre[2] - origin[2],
        ];
        let dist = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if dist.is_nan() || dist <= s.bound {
            return Self(None);
        }
        let sin = s.bound / dist;
        Self(Some((
            [v[0] / dist, v[1] / dist, v[2] / dist],
            (1.0 - sin * sin).sqrt(),
            sin,
        )))
    }
}

/// The directions of a block of rays: a unit axis and the cosine and sine of the largest
/// angle between it and a ray (slack added).
struct RayCone {
    axis: [f64; 3],
    cos: f64,
    sin: f64,
}

impl RayCone {
    /// None when a direction has no length or the block spreads past a half-space.
    fn of(block: &[[f32; 3]]) -> Option<Self> {
        let mut units = Vec::with_capacity(block.len());
        let mut sum = [0.0f64; 3];
        for d in block {
            let d = [d[0] as f64, d[1] as f64, d[2] as f64];
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if n.is_nan() || n <= 0.0 {
                return None;
            }
            let u = [d[0] / n, d[1] / n, d[2] / n];
            (0..3).for_each(|k| sum[k] += u[k]);
            units.push(u);
        }
        let n = (sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2]).sqrt();
        if n.is_nan() || n <= 0.0 {
            return None;
        }
        let axis = [sum[0] / n, sum[1] / n, sum[2] / n];
        let widest = units
            .iter()
            .map(|u| {
                (u[0] * axis[0] + u[1] * axis[1] + u[2] * axis[2])
                    .clamp(-1.0, 1.0)
                    .acos()
            })
            .fold(0.0f64, f64::max)
            + CONE_SLACK;
        (widest < std::f64::consts::FRAC_PI_2).then(|| Self {
            axis,
            cos: widest.cos(),
            sin: widest.sin(),
        })
    }

    /// Whether a ray of the block can meet the shape's bounding sphere: the angle between
    /// the axis and the sphere's centre is at most the block's angle plus the sphere's
    /// angular radius (plus slack).
    fn may_meet(&self, shape: &ShapeCone) -> bool {
        let Some((dir, cos_b, sin_b)) = shape.0 else {
            return true;
        };
        // Both angles lie in [0, pi/2), so their sum is below pi, where cos decreases.
        let cos_sum = self.cos * cos_b - self.sin * sin_b;
        let cos_angle = dir[0] * self.axis[0] + dir[1] * self.axis[1] + dir[2] * self.axis[2];
        cos_angle >= cos_sum - 1e-9
    }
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

    /// Every shape for every ray: what `cast` computed before it culled by blocks.
    fn cast_all(
        shapes: &[Shape],
        origin: [f64; 3],
        dirs: &[[f32; 3]],
        t_min: f64,
        t_max: f64,
    ) -> (Vec<f32>, Vec<u32>) {
        let all: Vec<(usize, &Shape)> = shapes.iter().enumerate().collect();
        dirs.iter()
            .map(|d| nearest_hit(&all, origin, d, t_min, t_max))
            .unzip()
    }

    #[test]
    fn culling_by_blocks_changes_no_hit() {
        let mut rng = crate::rng::SplitMix64::new(7);
        let mut u = move || rng.uniform();
        let kinds = [Kind::Cube, Kind::Cylinder, Kind::Sphere];
        for scene in 0..6 {
            // a room-sized box around the cameras, then furniture-sized shapes, some tiny,
            // some behind the cameras, tilted and stretched
            let mut shapes = vec![Shape::new(Kind::Cube, scaled(4.0), [0.0; 3]).unwrap()];
            for k in 0..150 {
                let ext = if k % 10 == 0 { 0.01 } else { 0.05 + 0.6 * u() };
                let (a, b) = (u() * 6.3, u() * 6.3);
                let m = [
                    [ext * a.cos(), -ext * a.sin() * 0.5, 0.1 * ext * b.sin()],
                    [ext * a.sin(), ext * a.cos() * 0.5, 0.0],
                    [0.0, 0.2 * ext, ext * (0.3 + u())],
                ];
                let c = [6.0 * u() - 3.0, 6.0 * u() - 3.0, 6.0 * u() - 3.0];
                shapes.push(Shape::new(kinds[k % 3], m, c).unwrap());
            }
            let origin = [u() - 0.5, u() - 0.5, u() - 0.5];
            // a camera's rows (z = 1 directions), then the same rays shuffled
            let mut dirs: Vec<[f32; 3]> = Vec::new();
            for v in 0..48 {
                for x in 0..64 {
                    let (px, py) = ((x as f32 - 31.5) / 40.0, (v as f32 - 23.5) / 40.0);
                    dirs.push(match scene % 3 {
                        0 => [px, py, 1.0],
                        1 => [1.0, px, py],
                        _ => [-py, -1.0, px],
                    });
                }
            }
            let mut shuffled = dirs.clone();
            for i in (1..shuffled.len()).rev() {
                shuffled.swap(i, (u() * (i + 1) as f64) as usize);
            }
            // the test has teeth: a camera row's block skips most shapes
            let cone = RayCone::of(&dirs[..BLOCK]).expect("a narrow block");
            let kept = shapes
                .iter()
                .filter(|s| cone.may_meet(&ShapeCone::new(s, origin)))
                .count();
            assert!(
                kept < shapes.len() / 2,
                "scene {scene}: {kept} of {}",
                shapes.len()
            );
            dirs.extend(shuffled);
            dirs.push([0.0, 0.0, 0.0]); // no length: its block tests every shape
            for (t_min, t_max) in [(0.0, 4.0), (0.0, 100.0), (0.7, 3.0)] {
                let got = cast(&shapes, origin, &dirs, t_min, t_max).unwrap();
                let want = cast_all(&shapes, origin, &dirs, t_min, t_max);
                assert!(got.1 == want.1, "scene {scene}: shape ids differ");
                let same = got
                    .0
                    .iter()
                    .zip(&want.0)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "scene {scene}: depths differ");
                assert!(
                    got.1.iter().any(|&i| i > 0),
                    "scene {scene}: only the room was hit"
                );
            }
        }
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
