//! What to do with a frame that has fewer valid (cropped) points than requested.

use super::error::CloudError;
use super::fps::fps;

/// What to do with a frame that has fewer valid cropped points than `n_points`: the pipeline
/// file's `[ingest] too_few_points` (`"drop"` or `"pad"`), default `drop`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PadPolicy {
    /// Reject the frame with [`CloudError::TooFewPoints`] (ingest drops it and counts it), an
    /// empty one too.
    #[default]
    Drop,
    /// Sample all `valid` points (FPS order from `start`), then repeat that selection
    /// cyclically up to `n`: entry k is selection[k % valid]. An empty cloud is still an error.
    Pad,
}

/// FPS picks of one frame and how they were obtained.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sample {
    /// Indices into the cloud, `n` of them, in selection order (then the cyclic repeats).
    pub indices: Vec<u32>,
    /// Number of points the cloud had.
    pub valid: usize,
    /// How many entries are repeats (0 unless padded).
    pub padded: usize,
}

/// Repeats `selection` cyclically to length `n` (`selection` must be non-empty to produce any).
pub fn pad_cyclic(selection: &[u32], n: usize) -> Vec<u32> {
    selection
        .iter()
        .copied()
        .cycle()
        .take(if selection.is_empty() { 0 } else { n })
        .collect()
}

/// `n` FPS picks (fast exact version) from `start`, with `policy` for clouds smaller than `n`.
pub fn sample_indices(
    points: &[[f32; 3]],
    n: usize,
    start: usize,
    policy: PadPolicy,
) -> Result<Sample, CloudError> {
    apply_policy(points.len(), n, policy, |k| fps(points, k, start))
}

/// `policy` around an FPS of a cloud of `valid` points: `fps(k)` returns its first k picks.
pub(crate) fn apply_policy(
    valid: usize,
    n: usize,
    policy: PadPolicy,
    fps: impl FnOnce(usize) -> Result<Vec<u32>, CloudError>,
) -> Result<Sample, CloudError> {
    // Under `drop`, a frame with no valid point at all (NaN, inf or zero depth everywhere, or
    // a crop box that keeps nothing) is one more frame with too few points: dropped and
    // counted, not an error that fails the bag (issue 12 item 1).
    if n > valid && policy == PadPolicy::Drop && n > 0 {
        return Err(CloudError::TooFewPoints { valid, needed: n });
    }
    if n > valid && policy == PadPolicy::Pad && n > 0 && valid > 0 {
        let all = fps(valid)?;
        return Ok(Sample {
            indices: pad_cyclic(&all, n),
            valid,
            padded: n - valid,
        });
    }
    Ok(Sample {
        indices: fps(n)?,
        valid,
        padded: 0,
    })
}
