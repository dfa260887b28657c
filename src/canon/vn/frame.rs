//! From the VN network's two vectors to a canonical frame, with the degeneracy rules.
//!
//! The network is exactly SO(3)-equivariant as a function (measured: 3e-13 relative in f64 on
//! exactly rotated inputs), but the canon stage feeds it f32 clouds, whose rounding (up to
//! ~1e-6 of a cloud's size at metre-scale coordinates) it amplifies. Two effects decide
//! whether a frame is reproducible:
//! - a kNN near-tie: when a point's k-th and (k+1)-th neighbours are at almost the same
//!   distance, rounding can swap them, and one swapped neighbour moves a seeded network's frame
//!   by up to 4e-2 (measured). Flagged below [`KNN_TIE_GAP`], the swap allowance of
//!   ARCHITECTURE.md for the stored neighbours;
//! - a tiny or near-parallel pair (r1, r2): Gram–Schmidt divides rounding by |r1| and by
//!   sin(r1, r2).

use crate::canon::estimator::{CanonicalFrame, flags};
use crate::geometry::{Vec3, cross, gram_schmidt_columns, identity, norm};

/// Below this norm a vector counts as zero (`F.normalize`'s epsilon in the official code).
pub const MIN_NORM: f64 = 1e-12;
/// Below this norm relative to the larger of |r1|, |r2| the smaller counts as zero.
pub const MIN_RELATIVE_NORM: f64 = 1e-6;
/// Below this sine of the angle between r1 and r2 the frame is flagged.
pub const MIN_SINE: f64 = 1e-4;
/// A kNN near-tie: the (k+1)-th neighbour of some point is less than this farther (metres)
/// than its k-th.
pub const KNN_TIE_GAP: f64 = 1e-6;

/// One cloud's raw output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VnOutput {
    /// The cloud's mean (f64).
    pub mean: Vec3,
    /// r1, r2 as the network computed them.
    pub vectors: [Vec3; 2],
    /// The smallest gap, over the points, between the distances of the (k+1)-th and the k-th
    /// neighbour (metres; infinite when the cloud has only k points).
    pub knn_gap: f64,
}

/// The frame of one output: `R = gram_schmidt_columns(r1, r2)`, `t = mean`, flagged
/// [`flags::DEGENERATE`] by the rules of the module docs. A flagged frame keeps the
/// Gram–Schmidt rotation when there is one, the identity otherwise.
pub fn frame_of(output: &VnOutput) -> CanonicalFrame {
    let [r1, r2] = output.vectors;
    let (n1, n2) = (norm(&r1), norm(&r2));
    let finite = r1.iter().chain(&r2).all(|v| v.is_finite());
    let small = n1.min(n2);
    let degenerate = !finite
        || small < MIN_NORM
        || small < MIN_RELATIVE_NORM * n1.max(n2)
        || norm(&cross(&r1, &r2)) < MIN_SINE * n1 * n2
        || output.knn_gap.is_nan()
        || output.knn_gap < KNN_TIE_GAP;
    CanonicalFrame {
        rotation: gram_schmidt_columns(r1, r2).unwrap_or_else(|_| identity()),
        translation: output.mean,
        flags: if degenerate { flags::DEGENERATE } else { 0 },
    }
}
