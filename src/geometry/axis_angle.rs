//! Axis-angle (rotation vector) `v = theta * k`, |k| = 1, theta in [0, pi]: the relative-action
//! rotation format. Conversions stay accurate near 0 (Taylor series) and near pi (axis from the
//! symmetric part of R, where the antisymmetric part vanishes).

use super::mat::{Mat3, Vec3, dot, mat3_mul, mat3_transpose, norm};

/// Below this angle the Taylor series replace sin(theta)/theta and friends (their next terms are
/// below 1e-17 there).
const TAYLOR_ANGLE: f64 = 1e-4;

/// `sin(theta) * k` from the antisymmetric part, and `cos(theta)` from the trace.
fn sin_axis_and_cos(m: &Mat3) -> (Vec3, f64) {
    let v = [
        0.5 * (m[2][1] - m[1][2]),
        0.5 * (m[0][2] - m[2][0]),
        0.5 * (m[1][0] - m[0][1]),
    ];
    let c = 0.5 * (m[0][0] + m[1][1] + m[2][2] - 1.0);
    (v, c)
}

/// The rotation angle of `m`, in [0, pi] (atan2 form: accurate at every angle, unlike acos).
pub fn rotation_angle(m: &Mat3) -> f64 {
    let (v, c) = sin_axis_and_cos(m);
    norm(&v).atan2(c)
}

/// The geodesic distance (radians, [0, pi]) between two rotations: the angle of `a^T b`.
pub fn rotation_distance(a: &Mat3, b: &Mat3) -> f64 {
    rotation_angle(&mat3_mul(&mat3_transpose(a), b))
}

/// The rotation vector of a rotation matrix, angle in [0, pi].
///
/// For angles up to pi/2 the axis comes from the antisymmetric part (`sin(theta) k`); beyond, from
/// the symmetric part `(R + R^T)/2 - cos(theta) I = (1 - cos(theta)) k k^T` using its largest diagonal
/// entry, with the sign of `k` chosen to agree with the antisymmetric part. At exactly pi both
/// `pi k` and `-pi k` are correct; which one is returned is unspecified.
pub fn axis_angle_from_matrix(m: &Mat3) -> Vec3 {
    let (v, c) = sin_axis_and_cos(m);
    let s = norm(&v);
    let theta = s.atan2(c);
    if c >= 0.0 {
        // theta / sin(theta), by its series near 0 where s may be exactly 0.
        let f = if theta < TAYLOR_ANGLE {
            1.0 + theta * theta / 6.0
        } else {
            theta / s
        };
        return [v[0] * f, v[1] * f, v[2] * f];
    }
    let d = [m[0][0], m[1][1], m[2][2]];
    let i = if d[0] >= d[1] && d[0] >= d[2] {
        0
    } else if d[1] >= d[2] {
        1
    } else {
        2
    };
    let one_minus_c = 1.0 - c; // in (1, 2] here
    let mut k = [0.0; 3];
    k[i] = ((d[i] - c) / one_minus_c).max(0.0).sqrt(); // >= 1/sqrt(3) for a rotation
    for j in 0..3 {
        if j != i {
            k[j] = 0.5 * (m[i][j] + m[j][i]) / (one_minus_c * k[i]);
        }
    }
    let nk = norm(&k);
    let sign = if dot(&k, &v) < 0.0 { -1.0 } else { 1.0 };
    let f = sign * theta / nk;
    [k[0] * f, k[1] * f, k[2] * f]
}

/// Rodrigues: `R = cos(theta) I + sin(theta) [k]x + (1 - cos(theta)) k k^T` for `v = theta k`,
/// written in `v` with sin(theta)/theta and (1 - cos(theta))/theta^2 (series near 0).
pub fn matrix_from_axis_angle(v: &Vec3) -> Mat3 {
    let theta = norm(v);
    let (a, b) = if theta < TAYLOR_ANGLE {
        let t2 = theta * theta;
        (1.0 - t2 / 6.0, 0.5 - t2 / 24.0)
    } else {
        // 1 - cos = 2 sin^2(theta/2) avoids the cancellation of 1 - cos for small theta.
        let h = (0.5 * theta).sin() / theta;
        (theta.sin() / theta, 2.0 * h * h)
    };
    let c = theta.cos();
    let [x, y, z] = *v;
    [
        [c + b * x * x, b * x * y - a * z, b * x * z + a * y],
        [b * x * y + a * z, c + b * y * y, b * y * z - a * x],
        [b * x * z - a * y, b * y * z + a * x, c + b * z * z],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn by_hand() {
        let m = matrix_from_axis_angle(&[PI, 0.0, 0.0]);
        let want = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
        assert!(super::super::mat::mat3_max_abs_diff(&m, &want) < 1e-15);
        let v = axis_angle_from_matrix(&want);
        assert!((v[0].abs() - PI).abs() < 1e-15 && v[1] == 0.0 && v[2] == 0.0);
        assert_eq!(
            axis_angle_from_matrix(&super::super::mat::identity()),
            [0.0; 3]
        );
        assert_eq!(rotation_angle(&want), PI);
    }
}
