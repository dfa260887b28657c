//! SO(2) mode: frames that rotate about z only (paper, second proposition).
//!
//! [`So2`] wraps any SO(3) estimator: θ = atan2(R[1][0], R[0][0]) (the azimuth of u1), R = Rz(θ).
//! If y = Rz(φ) x + b then u1_y = Rz(φ) u1_x, so θ_y = θ_x + φ and the canonical clouds agree.
//! θ is ill-conditioned when u1 is near vertical: an error e in u1 moves θ by about e / |u1_xy|,
//! so the frame is flagged [`flags::DEGENERATE`] when `|u1_xy| <` [`So2::min_horizontal`].
//!
//! For `pca` the SO(2) frame is estimated in the xy plane directly ([`PlanarPcaEstimator`]),
//! not by wrapping the 3D PCA. Decision and why: the SO(2) mode exists because z is already
//! fixed (gravity); what must be found is one horizontal direction. The 3D principal axis of a
//! scene is often vertical or steep (a tall object, a scene seen across its height), and then
//! the wrapped θ is noise; and the 3D estimate needs two eigen-gaps and two third moments where
//! one horizontal direction needs one of each. The planar version takes the 2x2 scatter of the
//! decentred (x, y), its principal eigenvector v (analytic: angle ½·atan2(2 s_xy, s_xx - s_yy)),
//! signed so that `sum (x_de,xy . v)^3 > 0`, θ = atan2(v_y, v_x). For y = Rz(φ) x + b the
//! decentred xy rotate by φ and z is ignored, so θ_y = θ_x + φ: exactly SO(2)-equivariant,
//! and well defined whenever the horizontal footprint is anisotropic and skewed. Flags: the
//! relative gap (l1 - l2) / l1 of the 2x2 scatter or the standardized third moment below the
//! same thresholds as the 3D PCA.

use super::estimator::{CanonicalFrame, Description, EstimateError, FrameEstimator, flags};
use super::moments::mean;
use super::pca::{DEFAULT_MIN_RELATIVE_GAP, DEFAULT_MIN_SKEWNESS, standardized};
use crate::geometry::{rz, yaw_of};

/// Default [`So2::min_horizontal`]: u1 at least ~3 degrees from vertical (θ's error at most 20x
/// that of u1).
pub const DEFAULT_MIN_HORIZONTAL: f64 = 0.05;

/// The SO(2) frame of any estimator's SO(3) frame: R = Rz(yaw_of(R)).
pub struct So2 {
    pub inner: Box<dyn FrameEstimator>,
    pub min_horizontal: f64,
    name: String,
}

impl So2 {
    pub fn new(inner: Box<dyn FrameEstimator>) -> So2 {
        let name = format!("{}+so2", inner.name());
        So2 {
            inner,
            min_horizontal: DEFAULT_MIN_HORIZONTAL,
            name,
        }
    }

    /// The SO(2) version of one SO(3) frame (translation and flags kept).
    pub fn project(&self, f: CanonicalFrame) -> CanonicalFrame {
        let r = &f.rotation;
        let horizontal = r[0][0].hypot(r[1][0]);
        let mut fl = f.flags;
        if horizontal.is_nan() || horizontal < self.min_horizontal {
            fl |= flags::DEGENERATE;
        }
        let theta = yaw_of(r);
        CanonicalFrame {
            rotation: rz(if theta.is_finite() { theta } else { 0.0 }),
            translation: f.translation,
            flags: fl,
        }
    }
}

impl FrameEstimator for So2 {
    fn name(&self) -> &str {
        &self.name
    }

    fn describe(&self) -> Description {
        Description::new(self.name())
            .with("min_horizontal", self.min_horizontal)
            .wrapping(self.inner.describe())
    }

    fn estimate(&self, clouds: &[&[[f32; 3]]]) -> Result<Vec<CanonicalFrame>, EstimateError> {
        Ok(self
            .inner
            .estimate(clouds)?
            .into_iter()
            .map(|f| self.project(f))
            .collect())
    }

    fn estimate_one(&self, cloud: &[[f32; 3]]) -> Result<CanonicalFrame, EstimateError> {
        Ok(self.project(self.inner.estimate_one(cloud)?))
    }
}

/// What the planar PCA computed about one cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarAnalysis {
    pub mean: [f64; 3],
    /// l1 >= l2 of the 2x2 scatter of the decentred (x, y).
    pub values: [f64; 2],
    /// θ of the signed principal direction.
    pub theta: f64,
    /// (l1 - l2) / l1 (0 where l1 = 0).
    pub relative_gap: f64,
    /// Standardized third moment along the signed direction (>= 0).
    pub skewness: f64,
}

/// `pca` in SO(2) mode: the principal direction of the horizontal footprint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarPcaEstimator {
    pub min_relative_gap: f64,
    pub min_skewness: f64,
}

impl Default for PlanarPcaEstimator {
    fn default() -> Self {
        PlanarPcaEstimator {
            min_relative_gap: DEFAULT_MIN_RELATIVE_GAP,
            min_skewness: DEFAULT_MIN_SKEWNESS,
        }
    }
}

impl PlanarPcaEstimator {
    pub fn analyse(&self, cloud: &[[f32; 3]]) -> Result<PlanarAnalysis, EstimateError> {
        let m = mean(cloud)?;
        let (mut sxx, mut sxy, mut syy) = (0f64, 0f64, 0f64);
        for p in cloud {
            let x = f64::from(p[0]) - m[0];
            let y = f64::from(p[1]) - m[1];
            sxx += x * x;
            sxy += x * y;
            syy += y * y;
        }
        let half_diff = 0.5 * (sxx - syy);
        let radius = half_diff.hypot(sxy);
        let centre = 0.5 * (sxx + syy);
        let values = [centre + radius, (centre - radius).max(0.0)];
        // The principal direction's angle, stable for every (sxx, syy, sxy).
        let phi = 0.5 * sxy.atan2(half_diff);
        let (s, c) = phi.sin_cos();
        let mut m3 = 0f64;
        for p in cloud {
            let t = (f64::from(p[0]) - m[0]) * c + (f64::from(p[1]) - m[1]) * s;
            m3 += t * t * t;
        }
        let theta = if m3 < 0.0 {
            // The opposite direction, kept in (-pi, pi].
            (-s).atan2(-c)
        } else {
            s.atan2(c)
        };
        let relative_gap = if values[0] > 0.0 {
            (values[0] - values[1]) / values[0]
        } else {
            0.0
        };
        Ok(PlanarAnalysis {
            mean: m,
            values,
            theta,
            relative_gap,
            skewness: standardized(m3, values[0], cloud.len() as f64),
        })
    }

    pub fn is_degenerate(&self, a: &PlanarAnalysis) -> bool {
        !(a.relative_gap >= self.min_relative_gap && a.skewness >= self.min_skewness)
    }

    pub fn frame_of(&self, a: &PlanarAnalysis) -> CanonicalFrame {
        CanonicalFrame {
            rotation: rz(a.theta),
            translation: a.mean,
            flags: if self.is_degenerate(a) {
                flags::DEGENERATE
            } else {
                0
            },
        }
    }
}

impl FrameEstimator for PlanarPcaEstimator {
    fn name(&self) -> &str {
        "pca-xy"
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
    use crate::canon::pca::PcaEstimator;

    #[test]
    fn planar_direction_by_hand() {
        // Along the diagonal x = y with the long tail towards (+1, +1); z is ignored.
        let c: Vec<[f32; 3]> = (0..30)
            .map(|i| {
                let t = (i as f32 / 29.0).powi(2);
                [t, t, 5.0 * (i % 3) as f32]
            })
            .collect();
        let p = PlanarPcaEstimator::default();
        let a = p.analyse(&c).unwrap();
        assert!(
            (a.theta - std::f64::consts::FRAC_PI_4).abs() < 1e-12,
            "{}",
            a.theta
        );
        assert!(a.values[1] < 1e-12 * a.values[0]);
        assert_eq!(p.frame_of(&a).flags, 0);
    }

    #[test]
    fn wrapper_flags_a_vertical_axis() {
        // A tall thin column: the 3D principal axis is vertical, so its yaw means nothing.
        let c: Vec<[f32; 3]> = (0..50)
            .map(|i| {
                let t = i as f32 / 49.0;
                [0.01 * t * t, 0.003 * t, 2.0 * t * t * t]
            })
            .collect();
        let so2 = So2::new(Box::new(PcaEstimator::default()));
        assert_eq!(so2.name(), "pca+so2");
        let f = so2.estimate_one(&c).unwrap();
        assert_eq!(f.flags & flags::DEGENERATE, flags::DEGENERATE);
        assert_eq!(f.rotation[2], [0.0, 0.0, 1.0]);
    }
}
