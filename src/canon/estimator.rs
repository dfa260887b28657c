//! The canonical-frame estimator trait (DESIGN.md "Canonicalization"): a cloud in, a frame
//! T = (R, mean) out, with T mapping canonical -> base coordinates.

use crate::geometry::{Mat3, Vec3};

/// Per-frame flags stored in `canonical.flags` (bit set).
pub mod flags {
    /// The estimator could not fix the rotation reliably (near-equal eigenvalues, near-zero
    /// third moment, near-parallel VN outputs): the frame is exempt from equivariance checks.
    pub const DEGENERATE: u8 = 1;
}

/// One frame's canonical pose: p_base = rotation · p_canonical + translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanonicalFrame {
    pub rotation: Mat3,
    pub translation: Vec3,
    pub flags: u8,
}

/// Why an estimate failed (not degenerate - impossible: empty or non-finite cloud, bad weights).
#[derive(Debug, thiserror::Error)]
pub enum EstimateError {
    #[error("empty point cloud")]
    Empty,
    #[error("non-finite point at index {0}")]
    NonFinite(usize),
    #[error("{0}")]
    Model(String),
}

/// A rotation estimator Φ + mean, behind one trait so the canon stage picks it from the
/// pipeline file (`none`, `translation`, `pca`, `vn`) and group (`so3`, `so2`).
pub trait FrameEstimator: Send + Sync {
    /// Name recorded in the dataset metadata.
    fn name(&self) -> &str;
    /// Frames of a batch of clouds (each N x 3, metres, base frame). Batched so that network
    /// estimators run one forward pass; the default loops `estimate_one`.
    fn estimate(&self, clouds: &[&[[f32; 3]]]) -> Result<Vec<CanonicalFrame>, EstimateError> {
        clouds.iter().map(|c| self.estimate_one(c)).collect()
    }
    fn estimate_one(&self, cloud: &[[f32; 3]]) -> Result<CanonicalFrame, EstimateError>;
}
