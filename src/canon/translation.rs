//! `translation`: decentring only, T = (I, mean(x)) (translation invariance, no rotation).

use super::estimator::{CanonicalFrame, Description, EstimateError, FrameEstimator};
use super::moments::mean;
use crate::geometry::identity;

/// T = (I, mean of the cloud).
#[derive(Debug, Clone, Copy, Default)]
pub struct TranslationEstimator;

impl FrameEstimator for TranslationEstimator {
    fn name(&self) -> &str {
        "translation"
    }

    fn describe(&self) -> Description {
        Description::new(self.name())
    }

    fn estimate_one(&self, cloud: &[[f32; 3]]) -> Result<CanonicalFrame, EstimateError> {
        Ok(CanonicalFrame {
            rotation: identity(),
            translation: mean(cloud)?,
            flags: 0,
        })
    }
}
