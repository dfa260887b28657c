//! The estimator of a `[canon]` config: `estimator` x `group`.

use super::error::CanonError;
use super::estimator::FrameEstimator;
use super::none::NoneEstimator;
use super::pca::PcaEstimator;
use super::planar::{PlanarPcaEstimator, So2};
use super::translation::TranslationEstimator;
use crate::config::{CanonConfig, Estimator, Group};

/// Why `estimator_for` does not make `vn`: it needs weights, which the caller loads
/// (`canopy-canon` from `[canon] vn_checkpoint`, or the seeded init from `vn_seed`) and passes
/// as `CanonOptions::estimator` with their hash.
pub const VN_NEEDS_WEIGHTS: &str = "vn: the estimator needs its weights; build it with canon::vn::VnFrameEstimator (canopy-canon does, from [canon] vn_checkpoint or vn_seed) and pass it in CanonOptions::estimator";

/// The estimator the config names. `none` and `translation` have no rotation, so the group does
/// not change them; `pca` in `so2` is the planar PCA (see [`super::planar`]); `vn` is built by
/// its own module (its weights are loaded there).
pub fn estimator_for(cfg: &CanonConfig) -> Result<Box<dyn FrameEstimator>, CanonError> {
    Ok(match (cfg.estimator, cfg.group) {
        (Estimator::None, _) => Box::new(NoneEstimator),
        (Estimator::Translation, _) => Box::new(TranslationEstimator),
        (Estimator::Pca, Group::So3) => Box::new(PcaEstimator::default()),
        (Estimator::Pca, Group::So2) => Box::new(PlanarPcaEstimator::default()),
        (Estimator::Vn, _) => {
            return Err(CanonError::Estimator {
                key: "canon.estimator",
                message: VN_NEEDS_WEIGHTS.into(),
            });
        }
    })
}

/// `inner` in the given group: unchanged in `so3`, wrapped by [`So2`] in `so2` (for estimators
/// that only produce SO(3) frames, such as `vn`).
pub fn in_group(inner: Box<dyn FrameEstimator>, group: Group) -> Box<dyn FrameEstimator> {
    match group {
        Group::So3 => inner,
        Group::So2 => Box::new(So2::new(inner)),
    }
}
