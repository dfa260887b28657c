//! Eigen-decomposition of a symmetric 3x3 matrix in f64 (cyclic Jacobi).
//!
//! Jacobi rotations are backward stable: the computed eigenvalues are those of a matrix within a
//! few ulps of `‖A‖` of the input, and each eigenvector is accurate to ~1e-16 ‖A‖ / gap. They
//! converge quadratically; a 3x3 matrix needs 4-6 sweeps to reach rounding level.

use crate::geometry::{Mat3, Vec3};

/// Sweeps before giving up (never reached in practice: 6 suffice for any finite input).
const MAX_SWEEPS: usize = 32;

/// Eigenvalues in decreasing order and their unit eigenvectors (`vectors[k]` belongs to
/// `values[k]`; each vector's sign is arbitrary).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SymEigen3 {
    pub values: [f64; 3],
    pub vectors: [Vec3; 3],
}

/// The eigen-decomposition of the symmetric matrix `a` (only its upper triangle is read).
/// Non-finite input gives non-finite output (callers check their inputs first).
pub fn sym_eigen3(a: &Mat3) -> SymEigen3 {
    let mut m = [
        [a[0][0], a[0][1], a[0][2]],
        [a[0][1], a[1][1], a[1][2]],
        [a[0][2], a[1][2], a[2][2]],
    ];
    // Columns of v are the eigenvectors.
    let mut v = crate::geometry::identity();
    for _ in 0..MAX_SWEEPS {
        let off = m[0][1].abs() + m[0][2].abs() + m[1][2].abs();
        let diag = m[0][0].abs() + m[1][1].abs() + m[2][2].abs();
        // Converged when the off-diagonal part is rounding relative to the diagonal (or zero).
        if off == 0.0 || off <= f64::EPSILON * 1e-3 * diag {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            rotate(&mut m, &mut v, p, q);
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| m[j][j].total_cmp(&m[i][i]));
    let values = order.map(|k| m[k][k]);
    let vectors = order.map(|k| [v[0][k], v[1][k], v[2][k]]);
    SymEigen3 { values, vectors }
}

/// One Jacobi rotation zeroing m[p][q] (Golub & Van Loan, Algorithm 8.5.1; the smaller root of
/// the tangent equation keeps the rotation angle below pi/4).
fn rotate(m: &mut Mat3, v: &mut Mat3, p: usize, q: usize) {
    let apq = m[p][q];
    if apq == 0.0 {
        return;
    }
    let tau = (m[q][q] - m[p][p]) / (2.0 * apq);
    let t = if tau >= 0.0 {
        1.0 / (tau + (1.0 + tau * tau).sqrt())
    } else {
        -1.0 / (-tau + (1.0 + tau * tau).sqrt())
    };
    // (Where tau^2 overflows, t = 0: the true |t| < 1e-154 is below rounding of the diagonal.)
    let c = 1.0 / (1.0 + t * t).sqrt();
    let s = t * c;
    // m <- J^T m J with J the rotation in the (p, q) plane: columns p, q, then rows p, q.
    for row in m.iter_mut() {
        let (mkp, mkq) = (row[p], row[q]);
        row[p] = c * mkp - s * mkq;
        row[q] = s * mkp + c * mkq;
    }
    let (rp, rq) = (m[p], m[q]);
    m[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
    m[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
    m[p][q] = 0.0;
    m[q][p] = 0.0;
    for row in v.iter_mut() {
        let (vp, vq) = (row[p], row[q]);
        row[p] = c * vp - s * vq;
        row[q] = s * vp + c * vq;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{dot, mat3_mul_vec, norm};

    fn residual(a: &Mat3, e: &SymEigen3) -> f64 {
        let mut worst = 0f64;
        for (v, l) in e.vectors.iter().zip(e.values) {
            let av = mat3_mul_vec(a, v);
            for (x, y) in av.iter().zip(v) {
                worst = worst.max((x - l * y).abs());
            }
        }
        worst
    }

    #[test]
    fn diagonal_and_known_matrices() {
        let d = sym_eigen3(&[[1.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 2.0]]);
        assert_eq!(d.values, [3.0, 2.0, 1.0]);
        assert_eq!(d.vectors[0].map(f64::abs), [0.0, 1.0, 0.0]);
        // [[2, 1, 0], [1, 2, 0], [0, 0, 5]]: eigenvalues 5, 3, 1.
        let a = [[2.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 5.0]];
        let e = sym_eigen3(&a);
        for (got, want) in e.values.iter().zip([5.0, 3.0, 1.0]) {
            assert!((got - want).abs() < 1e-15, "{got} vs {want}");
        }
        assert!(residual(&a, &e) < 1e-15);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((dot(&e.vectors[1], &[s, s, 0.0]).abs() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn random_matrices_are_decomposed_to_rounding() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let mut a = [[0.0; 3]; 3];
            let scale = 10f64.powi(rng.random_range(-6..4));
            for (i, j) in [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)] {
                let x = scale * (rng.random::<f64>() - 0.5);
                a[i][j] = x;
                a[j][i] = x;
            }
            let e = sym_eigen3(&a);
            assert!(e.values[0] >= e.values[1] && e.values[1] >= e.values[2]);
            let an = a.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max);
            assert!(residual(&a, &e) <= 1e-14 * an, "{a:?}");
            for i in 0..3 {
                assert!((norm(&e.vectors[i]) - 1.0).abs() < 1e-15);
                for j in 0..i {
                    assert!(dot(&e.vectors[i], &e.vectors[j]).abs() < 1e-15);
                }
            }
        }
    }
}
