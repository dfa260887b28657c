//! 3-vectors and row-major 3x3 matrices as plain arrays (`m[row][col]`), with the few free
//! functions the rest of the crate needs. No generic linear-algebra crate: these are tiny and
//! fixed-size, and plain arrays serialize and convert to f32 trivially.

/// A 3-vector (metres for points, unitless for directions).
pub type Vec3 = [f64; 3];
/// A 3x3 matrix, row-major: `m[row][col]`.
pub type Mat3 = [[f64; 3]; 3];

/// The identity matrix.
pub const fn identity() -> Mat3 {
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
}

/// Matrix product `a * b`.
pub fn mat3_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = [[0.0; 3]; 3];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

/// Transpose.
pub fn mat3_transpose(m: &Mat3) -> Mat3 {
    [
        [m[0][0], m[1][0], m[2][0]],
        [m[0][1], m[1][1], m[2][1]],
        [m[0][2], m[1][2], m[2][2]],
    ]
}

/// Matrix-vector product `m * v`.
pub fn mat3_mul_vec(m: &Mat3, v: &Vec3) -> Vec3 {
    [dot(&m[0], v), dot(&m[1], v), dot(&m[2], v)]
}

/// Matrix sum `a + b`.
pub fn mat3_add(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = *a;
    for (row, brow) in out.iter_mut().zip(b) {
        for (v, bv) in row.iter_mut().zip(brow) {
            *v += bv;
        }
    }
    out
}

/// `s * m`.
pub fn mat3_scale(m: &Mat3, s: f64) -> Mat3 {
    m.map(|row| row.map(|v| v * s))
}

/// Determinant.
pub fn det3(m: &Mat3) -> f64 {
    dot(&m[0], &cross(&m[1], &m[2]))
}

/// Column `j` of `m` (0, 1 or 2; anything else is clamped to 2).
pub fn mat3_column(m: &Mat3, j: usize) -> Vec3 {
    let j = j.min(2);
    [m[0][j], m[1][j], m[2][j]]
}

/// The matrix whose columns are `c0, c1, c2`.
pub fn mat3_from_columns(c0: &Vec3, c1: &Vec3, c2: &Vec3) -> Mat3 {
    [
        [c0[0], c1[0], c2[0]],
        [c0[1], c1[1], c2[1]],
        [c0[2], c1[2], c2[2]],
    ]
}

/// The skew-symmetric matrix `[v]x` with `[v]x w = v x w`.
pub fn skew(v: &Vec3) -> Mat3 {
    [[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]]
}

/// Cross product `a x b`.
pub fn cross(a: &Vec3, b: &Vec3) -> Vec3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Dot product.
pub fn dot(a: &Vec3, b: &Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Euclidean norm, without overflow or underflow for extreme components.
pub fn norm(v: &Vec3) -> f64 {
    v[0].hypot(v[1]).hypot(v[2])
}

/// `a + b`.
pub fn vec3_add(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a - b`.
pub fn vec3_sub(a: &Vec3, b: &Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `s * v`.
pub fn vec3_scale(v: &Vec3, s: f64) -> Vec3 {
    [v[0] * s, v[1] * s, v[2] * s]
}

/// Largest absolute entry of `a - b`: the comparison the tests and tolerance checks use.
pub fn mat3_max_abs_diff(a: &Mat3, b: &Mat3) -> f64 {
    let mut m = 0.0_f64;
    for (ra, rb) in a.iter().zip(b) {
        m = m.max(vec3_max_abs_diff(ra, rb));
    }
    m
}

/// Largest absolute entry of `a - b` (NaN-propagating: a NaN gives NaN).
pub fn vec3_max_abs_diff(a: &Vec3, b: &Vec3) -> f64 {
    let mut m = 0.0_f64;
    for (x, y) in a.iter().zip(b) {
        let d = (x - y).abs();
        // f64::max ignores NaN; keep it, so a NaN input can never look "close".
        m = if d.is_nan() { f64::NAN } else { m.max(d) };
        if m.is_nan() {
            return m;
        }
    }
    m
}

/// Largest absolute entry of `m^T m - I`: 0 for an exactly orthogonal matrix.
pub fn orthogonality_error(m: &Mat3) -> f64 {
    mat3_max_abs_diff(&mat3_mul(&mat3_transpose(m), m), &identity())
}

/// True when `m` is finite, orthonormal and has determinant +1, each within `tol`.
pub fn is_rotation(m: &Mat3, tol: f64) -> bool {
    m.iter().flatten().all(|v| v.is_finite())
        && orthogonality_error(m) <= tol
        && (det3(m) - 1.0).abs() <= tol
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_by_hand() {
        let a = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 10.0]];
        let b = [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 2.0]];
        assert_eq!(
            mat3_mul(&a, &b),
            [[-2.0, 1.0, 6.0], [-5.0, 4.0, 12.0], [-8.0, 7.0, 20.0]]
        );
        assert_eq!(det3(&a), -3.0);
        assert_eq!(mat3_mul_vec(&a, &[1.0, 0.0, -1.0]), [-2.0, -2.0, -3.0]);
        assert_eq!(cross(&[1.0, 0.0, 0.0], &[0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
        assert_eq!(
            mat3_mul_vec(&skew(&[1.0, 2.0, 3.0]), &[4.0, 5.0, 6.0]),
            cross(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0])
        );
        assert_eq!(mat3_transpose(&a)[0], [1.0, 4.0, 7.0]);
        assert_eq!(mat3_column(&a, 1), [2.0, 5.0, 8.0]);
        assert_eq!(norm(&[3.0, 4.0, 12.0]), 13.0);
    }

    #[test]
    fn rotation_check() {
        assert!(is_rotation(&identity(), 0.0));
        // A reflection is orthogonal but has det -1.
        assert!(!is_rotation(
            &[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],
            1e-9
        ));
        assert!(!is_rotation(
            &[[1.0, 1e-6, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            1e-9
        ));
        assert!(!is_rotation(
            &[[f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            1.0
        ));
        assert!(vec3_max_abs_diff(&[f64::NAN, 0.0, 0.0], &[0.0; 3]).is_nan());
    }
}
