//! The one error type of the geometry core.

use thiserror::Error;

/// What can go wrong when geometry is built from untrusted numbers (files, messages, network outputs).
///
/// `what` names the input that was rejected (e.g. "6D rotation first row"), so callers can wrap it
/// with the file / topic / message index they know about.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeometryError {
    /// A NaN or an infinity in the input.
    #[error("{what}: non-finite value")]
    NonFinite { what: &'static str },
    /// A vector (or quaternion) too short to be normalized.
    #[error("{what}: zero-length vector (norm {norm:e})")]
    ZeroVector { what: &'static str, norm: f64 },
    /// Two vectors that must span a plane are (numerically) parallel.
    #[error("{what}: vectors are parallel (sine of their angle {sine:e})")]
    Parallel { what: &'static str, sine: f64 },
    /// A matrix that should be a rotation is not orthonormal with determinant +1.
    #[error("{what}: not a rotation (max |R^T R - I| = {orthogonality:e}, det = {det})")]
    NotRotation {
        what: &'static str,
        orthogonality: f64,
        det: f64,
    },
    /// A 4x4 homogeneous matrix whose last row is not (0, 0, 0, 1).
    #[error("{what}: last row of a homogeneous transform is {row:?}, expected [0, 0, 0, 1]")]
    NotHomogeneous { what: &'static str, row: [f64; 4] },
}
