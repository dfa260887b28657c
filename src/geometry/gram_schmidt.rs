//! Gram–Schmidt: an orthonormal right-handed frame from two vectors.

use super::error::GeometryError;
use super::mat::{Mat3, Vec3, cross, dot, mat3_from_columns, norm, vec3_scale, vec3_sub};

/// Below this norm a vector counts as zero.
const MIN_NORM: f64 = 1e-12;
/// Below this sine of their angle two vectors count as parallel: the second direction would be
/// dominated by rounding (relative error ~1e-16 / sine).
const MIN_SINE: f64 = 1e-9;

/// `(u1, u2, u1 x u2)` with `u1 = a / |a|` and `u2` the unit part of `b` orthogonal to `u1`.
/// `what` names the input in errors.
pub(crate) fn orthonormal_triad(
    a: &Vec3,
    b: &Vec3,
    what: &'static str,
) -> Result<[Vec3; 3], GeometryError> {
    if !a.iter().chain(b).all(|v| v.is_finite()) {
        return Err(GeometryError::NonFinite { what });
    }
    let na = norm(a);
    if na <= MIN_NORM {
        return Err(GeometryError::ZeroVector { what, norm: na });
    }
    let nb = norm(b);
    if nb <= MIN_NORM {
        return Err(GeometryError::ZeroVector { what, norm: nb });
    }
    let u1 = vec3_scale(a, 1.0 / na);
    let mut r = vec3_sub(b, &vec3_scale(&u1, dot(&u1, b)));
    let sine = norm(&r) / nb;
    if sine <= MIN_SINE {
        return Err(GeometryError::Parallel { what, sine });
    }
    // A second projection ("twice is enough") removes the u1 component left by rounding, which
    // grows as 1/sine for nearly parallel inputs.
    r = vec3_sub(&r, &vec3_scale(&u1, dot(&u1, &r)));
    let u2 = vec3_scale(&r, 1.0 / norm(&r));
    let u3 = cross(&u1, &u2);
    Ok([u1, u2, u3])
}

/// The canonical rotation from two equivariant vectors (the paper's frame):
/// `R = [u1, u2, u1 x u2]` as COLUMNS, `u1 = r1 / |r1|`, `u2` = the unit part of `r2` orthogonal to `u1`.
/// Equivariant: `gram_schmidt_columns(Q r1, Q r2) = Q gram_schmidt_columns(r1, r2)` for rotations `Q`.
/// Errors on non-finite, zero or parallel input.
pub fn gram_schmidt_columns(r1: Vec3, r2: Vec3) -> Result<Mat3, GeometryError> {
    let [u1, u2, u3] = orthonormal_triad(&r1, &r2, "Gram-Schmidt vectors")?;
    Ok(mat3_from_columns(&u1, &u2, &u3))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn degenerate_inputs() {
        let gs = gram_schmidt_columns;
        assert!(matches!(
            gs([0.0; 3], [1.0, 0.0, 0.0]),
            Err(GeometryError::ZeroVector { .. })
        ));
        assert!(matches!(
            gs([1.0, 0.0, 0.0], [0.0; 3]),
            Err(GeometryError::ZeroVector { .. })
        ));
        assert!(matches!(
            gs([1.0, 2.0, 3.0], [-2.0, -4.0, -6.0]),
            Err(GeometryError::Parallel { .. })
        ));
        assert!(matches!(
            gs([1.0, f64::INFINITY, 3.0], [0.0, 1.0, 0.0]),
            Err(GeometryError::NonFinite { .. })
        ));
        // Nearly but not numerically parallel: still a rotation.
        let r = gs([1.0, 0.0, 0.0], [1.0, 1e-7, 0.0]).unwrap();
        assert!(super::super::mat::is_rotation(&r, 1e-15));
    }
}
