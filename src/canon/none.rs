//! `none`: the identity frame (the DP3 baseline: points, state and action stay in the base frame).

use super::estimator::{CanonicalFrame, Description, EstimateError, FrameEstimator};
use super::moments::mean;
use crate::geometry::identity;

/// T = identity. The cloud is still checked (empty or non-finite is an error, as for every
/// estimator), so that `none` accepts exactly the inputs the others accept.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoneEstimator;

impl FrameEstimator for NoneEstimator {
    fn name(&self) -> &str {
        "none"
    }

    fn describe(&self) -> Description {
        Description::new(self.name())
    }

    fn estimate_one(&self, cloud: &[[f32; 3]]) -> Result<CanonicalFrame, EstimateError> {
        mean(cloud)?;
        Ok(CanonicalFrame {
            rotation: identity(),
            translation: [0.0; 3],
            flags: 0,
        })
    }
}
