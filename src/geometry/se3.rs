//! Rigid transforms `p' = R p + t`, as (R, t) or a 4x4 homogeneous matrix `[[R, t], [0, 1]]`.

use super::error::GeometryError;
use super::mat::{
    Mat3, Vec3, det3, identity, mat3_mul, mat3_mul_vec, mat3_transpose, orthogonality_error,
    vec3_add, vec3_scale,
};
use super::quat::Quat;

/// How far from orthonormal (max |R^T R - I|, |det - 1|) a rotation read from a 4x4 matrix may be.
/// Loose enough for f32-rounded files and messages (~1e-7), tight enough to catch a scale or a shear.
pub const SE3_ROTATION_TOL: f64 = 1e-5;

/// A rigid transform mapping `p` to `rotation * p + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Se3 {
    pub rotation: Mat3,
    pub translation: Vec3,
}

impl Default for Se3 {
    fn default() -> Self {
        Se3::identity()
    }
}

impl Se3 {
    pub const fn new(rotation: Mat3, translation: Vec3) -> Se3 {
        Se3 {
            rotation,
            translation,
        }
    }

    pub const fn identity() -> Se3 {
        Se3::new(identity(), [0.0; 3])
    }

    /// From a unit (or any non-zero) quaternion and a translation.
    pub fn from_quat_translation(q: &Quat, translation: Vec3) -> Se3 {
        Se3::new(q.to_matrix(), translation)
    }

    /// The rotation as a canonical unit quaternion.
    pub fn quat(&self) -> Quat {
        Quat::from_matrix(&self.rotation)
    }

    /// From a homogeneous matrix: last row (0, 0, 0, 1) and a rotation block, each within
    /// [`SE3_ROTATION_TOL`]; the block is kept as given (not re-orthonormalized).
    pub fn from_matrix4(m: &[[f64; 4]; 4]) -> Result<Se3, GeometryError> {
        const WHAT: &str = "4x4 transform";
        if !m.iter().flatten().all(|v| v.is_finite()) {
            return Err(GeometryError::NonFinite { what: WHAT });
        }
        let row = m[3];
        let bottom_dev =
            (row[0].abs().max(row[1].abs()).max(row[2].abs())).max((row[3] - 1.0).abs());
        if bottom_dev > SE3_ROTATION_TOL {
            return Err(GeometryError::NotHomogeneous { what: WHAT, row });
        }
        let rotation = [
            [m[0][0], m[0][1], m[0][2]],
            [m[1][0], m[1][1], m[1][2]],
            [m[2][0], m[2][1], m[2][2]],
        ];
        let orthogonality = orthogonality_error(&rotation);
        let det = det3(&rotation);
        if orthogonality > SE3_ROTATION_TOL || (det - 1.0).abs() > SE3_ROTATION_TOL {
            return Err(GeometryError::NotRotation {
                what: WHAT,
                orthogonality,
                det,
            });
        }
        Ok(Se3::new(rotation, [m[0][3], m[1][3], m[2][3]]))
    }

    /// The homogeneous matrix `[[R, t], [0, 0, 0, 1]]`.
    pub fn to_matrix4(&self) -> [[f64; 4]; 4] {
        let (r, t) = (&self.rotation, &self.translation);
        [
            [r[0][0], r[0][1], r[0][2], t[0]],
            [r[1][0], r[1][1], r[1][2], t[1]],
            [r[2][0], r[2][1], r[2][2], t[2]],
            [0.0, 0.0, 0.0, 1.0],
        ]
    }

    /// `(R^T, -R^T t)`.
    pub fn inverse(&self) -> Se3 {
        let rt = mat3_transpose(&self.rotation);
        let t = mat3_mul_vec(&rt, &self.translation);
        Se3::new(rt, [-t[0], -t[1], -t[2]])
    }

    /// `self * other`: apply `other` first, then `self`.
    pub fn compose(&self, other: &Se3) -> Se3 {
        Se3::new(
            mat3_mul(&self.rotation, &other.rotation),
            vec3_add(
                &mat3_mul_vec(&self.rotation, &other.translation),
                &self.translation,
            ),
        )
    }

    /// `R p + t`.
    pub fn apply_point(&self, p: &Vec3) -> Vec3 {
        vec3_add(&mat3_mul_vec(&self.rotation, p), &self.translation)
    }

    /// `R v`: directions and velocities ignore the translation.
    pub fn apply_vector(&self, v: &Vec3) -> Vec3 {
        mat3_mul_vec(&self.rotation, v)
    }

    /// Pose interpolation: translation by lerp, rotation by shortest-path slerp; `alpha = 0` gives
    /// `a`, `alpha = 1` gives `b` (up to rounding).
    pub fn interpolate(a: &Se3, b: &Se3, alpha: f64) -> Se3 {
        let t = vec3_add(
            &vec3_scale(&a.translation, 1.0 - alpha),
            &vec3_scale(&b.translation, alpha),
        );
        let q = Quat::slerp(&a.quat(), &b.quat(), alpha);
        Se3::new(q.to_matrix(), t)
    }
}
