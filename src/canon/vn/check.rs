//! How SO(3)-equivariant a `vn` estimator is on the canon stage's own input, f32 clouds:
//! for clouds x and random rigid motions (Q, b), max |R(f32(Q x + b)) − Q R(x)| over the
//! frame's nine entries. The network is equivariant as a function (1e-12 in f64,
//! `tests/it/vn.rs`); what this measures is how much it amplifies the f32 rounding of a moved
//! cloud, which depends on the weights (issue 10: an exported VN, ≤ 1e-5 at p99).

use rand::Rng;

use super::VnFrameEstimator;
use crate::canon::canonicalize::points_to_base;
use crate::canon::{CanonicalFrame, EstimateError, FrameEstimator};
use crate::geometry::sample::random_se3;
use crate::geometry::{mat3_max_abs_diff, mat3_mul};

/// The distribution of the frame error over the checked (cloud, motion) cases.
#[derive(Debug, Clone, PartialEq)]
pub struct Equivariance {
    /// Cases compared (neither frame flagged).
    pub checked: usize,
    /// Cases skipped because the cloud's or the moved cloud's frame carries a flag (degenerate
    /// or a kNN near-tie: the canon stage flags those frames, so they are not its output).
    pub flagged: usize,
    pub median: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
}

/// Translation half-width of the motions (m): the size of a workspace, so the moved clouds'
/// coordinates, and with them their f32 rounding, are those of real scenes.
pub const MAX_TRANSLATION_M: f64 = 1.0;

/// [`Equivariance`] of `est` over `motions` random rigid motions of each cloud, drawn from
/// `rng` (rotation uniform on SO(3), translation uniform in ±[`MAX_TRANSLATION_M`]).
pub fn so3_equivariance(
    est: &VnFrameEstimator,
    clouds: &[Vec<[f32; 3]>],
    motions: usize,
    rng: &mut impl Rng,
) -> Result<Equivariance, EstimateError> {
    let mut errors = Vec::with_capacity(clouds.len() * motions);
    let mut flagged = 0;
    for cloud in clouds {
        let frame = est.estimate_one(cloud)?;
        for _ in 0..motions {
            // Drawn for a flagged cloud too, so the motions of the others do not depend on it.
            let g = random_se3(rng, MAX_TRANSLATION_M);
            if frame.flags != 0 {
                flagged += 1;
                continue;
            }
            let motion = CanonicalFrame {
                rotation: g.rotation,
                translation: g.translation,
                flags: 0,
            };
            let moved = est.estimate_one(&points_to_base(&motion, cloud))?;
            if moved.flags != 0 {
                flagged += 1;
                continue;
            }
            let want = mat3_mul(&g.rotation, &frame.rotation);
            errors.push(mat3_max_abs_diff(&moved.rotation, &want));
        }
    }
    errors.sort_by(f64::total_cmp);
    let at = |q: f64| -> f64 {
        if errors.is_empty() {
            return f64::NAN;
        }
        errors[((errors.len() - 1) as f64 * q).round() as usize]
    };
    Ok(Equivariance {
        checked: errors.len(),
        flagged,
        median: at(0.5),
        p90: at(0.9),
        p99: at(0.99),
        max: at(1.0),
    })
}
