//! `pca` (SO(3)): the principal axes of the decentred cloud, signed by third moments.
//!
//! C = sum x_de x_de^T (f64) with eigenvalues l1 >= l2 >= l3 and unit eigenvectors v1, v2, v3.
//! Each of v1, v2 is signed so that `sum (x_de . v)^3 > 0`, then `R = [u1, u2, u1 x u2]` by
//! Gram–Schmidt on (v1, v2) (v3's sign never matters). For y = Q x + b, C_y = Q C_x Q^T, so the
//! eigenvectors are Q v up to sign and the sign rule removes the sign: R_y = Q R_x, exactly
//! SO(3)-equivariant wherever the construction is well defined.
//!
//! It is not where l1 = l2 or l2 = l3 (the axes are not unique) or where a third moment is 0
//! (the sign is not fixed: e.g. a cloud symmetric about a plane through its mean). Near those
//! sets the frame is as unstable as the input is noisy, so the frame is flagged
//! [`flags::DEGENERATE`] when a relative eigen-gap `(l1 - l2) / l1`, `(l2 - l3) / l1` falls below
//! [`PcaEstimator::min_relative_gap`] or a standardized third moment
//! `|sum (x_de . v)^3| / (N sigma^3)`, `sigma^2 = l / N`, below [`PcaEstimator::min_skewness`].
//! A flagged frame is still a rotation (the same construction, or the identity where there are
//! no axes at all: every point equal).

use super::eigen::sym_eigen3;
use super::estimator::{CanonicalFrame, Description, EstimateError, FrameEstimator, flags};
use super::moments::{mean, scatter, third_moments};
use crate::geometry::{Mat3, Vec3, gram_schmidt_columns, identity, vec3_scale};

/// Default [`PcaEstimator::min_relative_gap`].
///
/// Why 1e-3: f32 rounding of points (2^-24 of ~1 m coordinates) perturbs C by ~1e-8 of l1 for a
/// 256-point cloud of 0.1 m spread; an eigenvector then turns by ~1e-8 / gap, i.e. <= 1e-5 rad
/// at this bound (1e-5 of the cloud's size on the canonical points). Any gap below it is one
/// that a 0.1 % change of the scene could close.
pub const DEFAULT_MIN_RELATIVE_GAP: f64 = 1e-3;
/// Default [`PcaEstimator::min_skewness`]: the same 0.1 % margin for the sign rule (the third
/// moment moves by ~3x the axis' turn, relative, under noise).
pub const DEFAULT_MIN_SKEWNESS: f64 = 1e-3;

/// Everything PCA computed about one cloud (for the flags, tests and `inspect`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PcaAnalysis {
    pub mean: Vec3,
    /// l1 >= l2 >= l3 of the scatter matrix (sum, not divided by N).
    pub values: [f64; 3],
    /// v1, v2 after the sign rule, and v3 = v1 x v2.
    pub axes: [Vec3; 3],
    /// Standardized third moments of the projections on v1, v2 (>= 0 after the sign rule).
    pub skewness: [f64; 2],
    /// (l1 - l2) / l1 and (l2 - l3) / l1 (0 where l1 = 0).
    pub relative_gaps: [f64; 2],
}

/// The principal-axes estimator with its degeneracy thresholds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PcaEstimator {
    pub min_relative_gap: f64,
    pub min_skewness: f64,
}

impl Default for PcaEstimator {
    fn default() -> Self {
        PcaEstimator {
            min_relative_gap: DEFAULT_MIN_RELATIVE_GAP,
            min_skewness: DEFAULT_MIN_SKEWNESS,
        }
    }
}

/// `|m3| / (N sigma^3)` with `sigma^2 = l / N`; 0 where `l <= 0`.
pub(crate) fn standardized(m3: f64, l: f64, n: f64) -> f64 {
    if l > 0.0 {
        let sigma = (l / n).sqrt();
        m3.abs() / (n * sigma * sigma * sigma)
    } else {
        0.0
    }
}

/// `v` turned so that `m3 >= 0` (returns the signed vector and |m3|).
pub(crate) fn signed(v: Vec3, m3: f64) -> (Vec3, f64) {
    if m3 < 0.0 {
        (vec3_scale(&v, -1.0), -m3)
    } else {
        (v, m3)
    }
}

impl PcaEstimator {
    /// The principal axes and the numbers the flags are made of.
    pub fn analyse(&self, cloud: &[[f32; 3]]) -> Result<PcaAnalysis, EstimateError> {
        let m = mean(cloud)?;
        let c = scatter(cloud, &m);
        let e = sym_eigen3(&c);
        let [m1, m2] = third_moments(cloud, &m, &[e.vectors[0], e.vectors[1]]);
        let (v1, m1) = signed(e.vectors[0], m1);
        let (v2, m2) = signed(e.vectors[1], m2);
        let n = cloud.len() as f64;
        let [l1, l2, l3] = e.values;
        let relative_gaps = if l1 > 0.0 {
            [(l1 - l2) / l1, (l2 - l3) / l1]
        } else {
            [0.0, 0.0]
        };
        Ok(PcaAnalysis {
            mean: m,
            values: e.values,
            axes: [v1, v2, crate::geometry::cross(&v1, &v2)],
            skewness: [standardized(m1, l1, n), standardized(m2, l2, n)],
            relative_gaps,
        })
    }

    /// Whether an analysis is degenerate under this estimator's thresholds.
    pub fn is_degenerate(&self, a: &PcaAnalysis) -> bool {
        // `!(x >= t)` also catches NaN.
        !(a.relative_gaps[0] >= self.min_relative_gap
            && a.relative_gaps[1] >= self.min_relative_gap
            && a.skewness[0] >= self.min_skewness
            && a.skewness[1] >= self.min_skewness)
    }

    /// The frame of an analysis: `R = GS(v1, v2)`, T = (R, mean).
    pub fn frame_of(&self, a: &PcaAnalysis) -> CanonicalFrame {
        let mut f = if self.is_degenerate(a) {
            flags::DEGENERATE
        } else {
            0
        };
        let rotation: Mat3 = match gram_schmidt_columns(a.axes[0], a.axes[1]) {
            Ok(r) => r,
            Err(_) => {
                f |= flags::DEGENERATE;
                identity()
            }
        };
        CanonicalFrame {
            rotation,
            translation: a.mean,
            flags: f,
        }
    }
}

impl FrameEstimator for PcaEstimator {
    fn name(&self) -> &str {
        "pca"
    }

    fn describe(&self) -> Description {
        Description::new(self.name())
            .with("min_relative_gap", self.min_relative_gap)
            .with("min_skewness", self.min_skewness)
    }

    fn estimate_one(&self, cloud: &[[f32; 3]]) -> Result<CanonicalFrame, EstimateError> {
        Ok(self.frame_of(&self.analyse(cloud)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{is_rotation, mat3_column};

    #[test]
    fn axes_and_signs_of_a_skewed_box() {
        // Points along x with a long positive tail, along y a short one, z a thin slab.
        let mut c: Vec<[f32; 3]> = Vec::new();
        for i in 0..40 {
            let t = i as f32 / 39.0;
            c.push([3.0 * t * t, 0.0, 0.0]);
            c.push([0.0, -(t * t), 0.01 * t]);
        }
        let pca = PcaEstimator::default();
        let a = pca.analyse(&c).unwrap();
        assert!(a.values[0] > a.values[1] && a.values[1] > a.values[2]);
        let f = pca.frame_of(&a);
        assert!(is_rotation(&f.rotation, 1e-12));
        // u1 ~ +x with the skew to +x; the skew along the second axis points to -y.
        let u1 = mat3_column(&f.rotation, 0);
        assert!(u1[0] > 0.9, "{u1:?}");
        let u2 = mat3_column(&f.rotation, 1);
        assert!(u2[1] < -0.9, "{u2:?}");
        assert_eq!(f.flags, 0);
    }

    #[test]
    fn single_point_is_degenerate_identity() {
        let pca = PcaEstimator::default();
        let f = pca.estimate_one(&[[1.0, 2.0, 3.0]; 5]).unwrap();
        assert_eq!(f.flags, flags::DEGENERATE);
        assert_eq!(f.rotation, identity());
        assert_eq!(f.translation, [1.0, 2.0, 3.0]);
    }
}
