//! The 6D rotation representation as pytorch3d's `matrix_to_rotation_6d` stores it (and so
//! Diffusion Policy / DP3): the first two ROWS `[R00, R01, R02, R10, R11, R12]`, decoded by
//! Gram–Schmidt into rows `b1, b2, b1 x b2`.

use super::error::GeometryError;
use super::gram_schmidt::orthonormal_triad;
use super::mat::Mat3;

/// `[R00, R01, R02, R10, R11, R12]`: the first two rows.
pub fn rot6d_from_matrix(m: &Mat3) -> [f64; 6] {
    [m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2]]
}

/// The rotation with rows `b1, b2, b1 x b2`, where `b1` normalizes the first three numbers and `b2`
/// is the unit part of the last three orthogonal to `b1` (pytorch3d `rotation_6d_to_matrix`).
/// Any non-degenerate 6-vector (e.g. a network's noisy output) decodes to a rotation; zero,
/// parallel or non-finite halves are an error.
pub fn matrix_from_rot6d(r: &[f64; 6]) -> Result<Mat3, GeometryError> {
    let a1 = [r[0], r[1], r[2]];
    let a2 = [r[3], r[4], r[5]];
    orthonormal_triad(&a1, &a2, "6D rotation")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_by_hand() {
        // Rows scaled and skewed: b1 = x, b2 = y, b3 = z.
        let m = matrix_from_rot6d(&[3.0, 0.0, 0.0, 5.0, 2.0, 0.0]).unwrap();
        assert_eq!(m, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!(matrix_from_rot6d(&[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]).is_err());
        assert!(matrix_from_rot6d(&[1.0, 1.0, 0.0, 2.0, 2.0, 0.0]).is_err());
        assert!(matrix_from_rot6d(&[1.0, f64::NAN, 0.0, 0.0, 1.0, 0.0]).is_err());
    }
}
