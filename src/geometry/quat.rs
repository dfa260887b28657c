//! Unit quaternions in ROS order (x, y, z, w), Hamilton convention: `q * p` rotates by `p`, then `q`
//! (so `to_matrix(q * p) = to_matrix(q) * to_matrix(p)`).

use super::error::GeometryError;
use super::mat::Mat3;

/// A quaternion `w + x i + y j + z k`. Rotations use unit quaternions; `q` and `-q` are the same
/// rotation, and [`Quat::canonical`] picks the stored one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quat {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Quat {
    /// The identity rotation (0, 0, 0, 1).
    pub const IDENTITY: Quat = Quat {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };

    pub const fn new(x: f64, y: f64, z: f64, w: f64) -> Quat {
        Quat { x, y, z, w }
    }

    /// From `[x, y, z, w]` (ROS order), as given: not normalized.
    pub const fn from_array_xyzw(a: [f64; 4]) -> Quat {
        Quat::new(a[0], a[1], a[2], a[3])
    }

    /// `[x, y, z, w]` (ROS order).
    pub const fn to_array_xyzw(&self) -> [f64; 4] {
        [self.x, self.y, self.z, self.w]
    }

    /// Euclidean norm of the 4-vector.
    pub fn norm(&self) -> f64 {
        self.x.hypot(self.y).hypot(self.z.hypot(self.w))
    }

    /// Dot product of the 4-vectors.
    pub fn dot(&self, o: &Quat) -> f64 {
        self.x * o.x + self.y * o.y + self.z * o.z + self.w * o.w
    }

    /// The unit quaternion in the same direction; an error for a zero or non-finite input
    /// (e.g. an uninitialized pose message).
    pub fn normalized(&self) -> Result<Quat, GeometryError> {
        const WHAT: &str = "quaternion";
        if !self.to_array_xyzw().iter().all(|v| v.is_finite()) {
            return Err(GeometryError::NonFinite { what: WHAT });
        }
        let n = self.norm();
        if n <= f64::MIN_POSITIVE {
            return Err(GeometryError::ZeroVector {
                what: WHAT,
                norm: n,
            });
        }
        Ok(self.divided(n))
    }

    /// Each component divided by `d` (division, not multiplication by 1/d: one rounding each).
    fn divided(&self, d: f64) -> Quat {
        Quat::new(self.x / d, self.y / d, self.z / d, self.w / d)
    }

    fn scaled(&self, s: f64) -> Quat {
        Quat::new(self.x * s, self.y * s, self.z * s, self.w * s)
    }

    /// `-q`: the same rotation.
    pub fn negated(&self) -> Quat {
        self.scaled(-1.0)
    }

    /// The stored sign: `w >= 0`, and at `w == 0` the first non-zero of x, y, z positive.
    /// Negative zeros become +0, so equal rotations give equal bytes on disk.
    pub fn canonical(&self) -> Quat {
        let first_nonzero = [self.w, self.x, self.y, self.z]
            .into_iter()
            .find(|v| *v != 0.0)
            .unwrap_or(0.0);
        let q = if first_nonzero < 0.0 {
            self.negated()
        } else {
            *self
        };
        // -0.0 + 0.0 == +0.0 (round-to-nearest), every other value is unchanged.
        Quat::new(q.x + 0.0, q.y + 0.0, q.z + 0.0, q.w + 0.0)
    }

    /// Hamilton product `self * o`.
    pub fn mul(&self, o: &Quat) -> Quat {
        let (a, b) = (self, o);
        Quat::new(
            a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
            a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
            a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
            a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
        )
    }

    /// `(-x, -y, -z, w)`: the inverse rotation of a unit quaternion.
    pub fn conjugate(&self) -> Quat {
        Quat::new(-self.x, -self.y, -self.z, self.w)
    }

    /// The rotation matrix. Valid for any non-zero quaternion: the formula divides by |q|^2, so a
    /// slightly denormalized input still gives an orthonormal matrix.
    pub fn to_matrix(&self) -> Mat3 {
        let Quat { x, y, z, w } = *self;
        let s = 2.0 / (x * x + y * y + z * z + w * w);
        let (xx, yy, zz) = (s * x * x, s * y * y, s * z * z);
        let (xy, xz, yz) = (s * x * y, s * x * z, s * y * z);
        let (wx, wy, wz) = (s * w * x, s * w * y, s * w * z);
        [
            [1.0 - yy - zz, xy - wz, xz + wy],
            [xy + wz, 1.0 - xx - zz, yz - wx],
            [xz - wy, yz + wx, 1.0 - xx - yy],
        ]
    }

    /// The unit quaternion of a rotation matrix, canonical sign.
    ///
    /// Shepperd's method: take the square root only for the largest of |w|, |x|, |y|, |z| (at least
    /// 1/2) and get the other three from sums/differences of off-diagonal entries divided by it.
    /// The "all square roots" formula instead takes sqrt(1 + t) etc. for every component, which for a
    /// near-180 degree rotation turns f32 noise (~6e-8) in the entries into ~2e-4 errors in the small
    /// components. The input is assumed to be a rotation up to noise; the result is normalized.
    pub fn from_matrix(m: &Mat3) -> Quat {
        let t = m[0][0] + m[1][1] + m[2][2];
        let q = if t >= m[0][0] && t >= m[1][1] && t >= m[2][2] {
            let s = 2.0 * (1.0 + t).sqrt(); // 4w
            Quat::new(
                (m[2][1] - m[1][2]) / s,
                (m[0][2] - m[2][0]) / s,
                (m[1][0] - m[0][1]) / s,
                0.25 * s,
            )
        } else if m[0][0] >= m[1][1] && m[0][0] >= m[2][2] {
            let s = 2.0 * (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt(); // 4x
            Quat::new(
                0.25 * s,
                (m[0][1] + m[1][0]) / s,
                (m[0][2] + m[2][0]) / s,
                (m[2][1] - m[1][2]) / s,
            )
        } else if m[1][1] >= m[2][2] {
            let s = 2.0 * (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt(); // 4y
            Quat::new(
                (m[0][1] + m[1][0]) / s,
                0.25 * s,
                (m[1][2] + m[2][1]) / s,
                (m[0][2] - m[2][0]) / s,
            )
        } else {
            let s = 2.0 * (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt(); // 4z
            Quat::new(
                (m[0][2] + m[2][0]) / s,
                (m[1][2] + m[2][1]) / s,
                0.25 * s,
                (m[1][0] - m[0][1]) / s,
            )
        };
        // The branch's component is >= 1/2 for a rotation, so the norm is far from 0; a
        // non-rotation input just yields NaN or a nearby unit quaternion, never a panic.
        q.divided(q.norm()).canonical()
    }

    /// The unit quaternion of a rotation by `|v|` radians about `v / |v|`.
    pub fn from_axis_angle(v: &[f64; 3]) -> Quat {
        let theta = v[0].hypot(v[1]).hypot(v[2]);
        let half = 0.5 * theta;
        // sin(theta/2)/theta, with its Taylor series near 0 (next term theta^4/3840 < 3e-20).
        let k = if theta < 1e-4 {
            0.5 - theta * theta / 48.0
        } else {
            half.sin() / theta
        };
        Quat::new(v[0] * k, v[1] * k, v[2] * k, half.cos())
    }

    /// Spherical linear interpolation between unit quaternions along the shortest path (`b` is
    /// flipped to `a`'s hemisphere first): `alpha = 0` gives `a`, `alpha = 1` gives `b` (or `-b`).
    pub fn slerp(a: &Quat, b: &Quat, alpha: f64) -> Quat {
        let b = if a.dot(b) < 0.0 { b.negated() } else { *b };
        // The angle between the 4-vectors from atan2 of |a - b| and |a + b|: accurate at every
        // angle, unlike acos(dot) near 0.
        let diff = Quat::new(a.x - b.x, a.y - b.y, a.z - b.z, a.w - b.w).norm();
        let sum = Quat::new(a.x + b.x, a.y + b.y, a.z + b.z, a.w + b.w).norm();
        let omega = 2.0 * diff.atan2(sum);
        let (ka, kb) = if omega < 1e-9 {
            // sin(k omega)/sin(omega) = k up to O(omega^2) = 1e-18.
            (1.0 - alpha, alpha)
        } else {
            let s = omega.sin();
            (((1.0 - alpha) * omega).sin() / s, (alpha * omega).sin() / s)
        };
        let q = Quat::new(
            ka * a.x + kb * b.x,
            ka * a.y + kb * b.y,
            ka * a.z + kb * b.z,
            ka * a.w + kb * b.w,
        );
        q.divided(q.norm())
    }

    /// The angle (radians, in [0, pi]) of the rotation taking `a` to `b`, ignoring the signs of the
    /// quaternions. Scale-invariant, accurate near 0 and near pi.
    pub fn angle_between(a: &Quat, b: &Quat) -> f64 {
        let r = a.conjugate().mul(b);
        let v = r.x.hypot(r.y).hypot(r.z);
        2.0 * v.atan2(r.w.abs())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_sign_rule_by_hand() {
        let c = |x, y, z, w| Quat::new(x, y, z, w).canonical().to_array_xyzw();
        assert_eq!(c(0.1, 0.2, 0.3, -0.9), [-0.1, -0.2, -0.3, 0.9]);
        assert_eq!(c(-0.6, 0.8, 0.0, 0.0), [0.6, -0.8, 0.0, 0.0]);
        assert_eq!(c(0.0, -0.6, 0.8, 0.0), [0.0, 0.6, -0.8, 0.0]);
        assert_eq!(c(0.0, 0.0, -1.0, -0.0), [0.0, 0.0, 1.0, 0.0]);
        let q = Quat::new(-0.0, 0.0, -1.0, 0.0).canonical();
        assert!(q.x.is_sign_positive() && q.w.is_sign_positive());
    }

    #[test]
    fn normalized_rejects_zero_and_nan() {
        assert!(matches!(
            Quat::new(0.0, 0.0, 0.0, 0.0).normalized(),
            Err(GeometryError::ZeroVector { .. })
        ));
        assert!(matches!(
            Quat::new(f64::NAN, 0.0, 0.0, 1.0).normalized(),
            Err(GeometryError::NonFinite { .. })
        ));
        assert_eq!(
            Quat::new(0.0, 0.0, 3.0, 4.0).normalized(),
            Ok(Quat::new(0.0, 0.0, 0.6, 0.8))
        );
    }
}
