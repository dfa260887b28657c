//! Time series of samples and as-of / interpolated reads.

use crate::geometry::Se3;
use thiserror::Error;

/// Why a sample could not be had at time t.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum Miss {
    /// Nothing at or before t.
    #[error("no sample at or before the frame")]
    NoSample,
    /// The newest sample at or before t is `age_ns` older than t, more than `max_age`.
    #[error("newest sample is {} ms older than the frame", *age_ns as f64 / 1e6)]
    Stale { age_ns: i64 },
}

/// One sample: (stamp in ns, value).
pub type Sample<T> = (i64, T);

/// A time series of values, sorted by stamp; at most one sample per stamp (the last one given).
#[derive(Debug, Clone, PartialEq)]
pub struct Track<T> {
    samples: Vec<(i64, T)>,
}

impl<T> Default for Track<T> {
    fn default() -> Self {
        Track {
            samples: Vec::new(),
        }
    }
}

/// `a - b` without overflow, clamped to the i64 range.
fn diff_ns(a: i64, b: i64) -> i64 {
    let d = i128::from(a) - i128::from(b);
    d.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64
}

impl<T: Clone> Track<T> {
    /// Sorts by stamp (stable); of samples with equal stamps the last one given is kept (a
    /// re-published value replaces the earlier one).
    pub fn new(mut samples: Vec<(i64, T)>) -> Self {
        samples.sort_by_key(|s| s.0);
        // Keep the last of each run of equal stamps: walk from the back, keep first-seen.
        samples.reverse();
        samples.dedup_by_key(|s| s.0);
        samples.reverse();
        Track { samples }
    }

    /// Inserts one sample at its place (O(1) when stamps arrive in order); a sample with the same
    /// stamp as an existing one replaces it.
    pub fn insert(&mut self, stamp_ns: i64, value: T) {
        match self.samples.last() {
            Some(last) if last.0 < stamp_ns => self.samples.push((stamp_ns, value)),
            None => self.samples.push((stamp_ns, value)),
            Some(_) => match self.samples.binary_search_by_key(&stamp_ns, |s| s.0) {
                Ok(i) => {
                    if let Some(slot) = self.samples.get_mut(i) {
                        slot.1 = value;
                    }
                }
                Err(i) => self.samples.insert(i, (stamp_ns, value)),
            },
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The samples, sorted by stamp.
    pub fn samples(&self) -> &[(i64, T)] {
        &self.samples
    }

    /// The newest sample with stamp <= t, and the oldest with stamp > t.
    pub fn bracket(&self, t: i64) -> (Option<&Sample<T>>, Option<&Sample<T>>) {
        let i = self.samples.partition_point(|s| s.0 <= t);
        let before = i.checked_sub(1).and_then(|j| self.samples.get(j));
        (before, self.samples.get(i))
    }

    /// As-of: the newest sample with stamp <= t, if `t - stamp <= max_age_ns`.
    pub fn as_of(&self, t: i64, max_age_ns: i64) -> Result<T, Miss> {
        match self.bracket(t).0 {
            None => Err(Miss::NoSample),
            Some((stamp, v)) => {
                let age_ns = diff_ns(t, *stamp);
                if age_ns <= max_age_ns {
                    Ok(v.clone())
                } else {
                    Err(Miss::Stale { age_ns })
                }
            }
        }
    }
}

/// A pose stream (EE pose, target pose, a dynamic TF edge).
pub type PoseTrack = Track<Se3>;

/// How streams are joined to the tick's depth stamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncParams {
    /// Ticks per second (10 in the paper).
    pub rate_hz: f64,
    /// The oldest a sample may be relative to the depth stamp (and, when interpolating, the
    /// farthest the next sample may be after it).
    pub max_age_ns: i64,
    /// Interpolate poses between the samples around the stamp (lerp + slerp).
    pub interpolate_poses: bool,
}

impl SyncParams {
    /// From the pipeline file's milliseconds (rounded to the nearest ns; saturating).
    pub fn from_ms(rate_hz: f64, max_age_ms: f64, interpolate_poses: bool) -> SyncParams {
        SyncParams {
            rate_hz,
            max_age_ns: (max_age_ms * 1e6).round() as i64,
            interpolate_poses,
        }
    }
}

/// The pose at t. With `interpolate_poses`, when samples s0 <= t < s1 exist and both are within
/// `max_age_ns` of t, the pose is `Se3::interpolate(s0, s1, (t - s0) / (s1 - s0))` (lerp of the
/// translation, shortest-path slerp of the rotation). A sample exactly at t, no sample after t,
/// or an s1 too far after t (a pause in the stream) fall back to as-of, so a pose is never
/// extrapolated and never interpolated across a gap longer than the as-of rule would bridge.
pub fn pose_at(track: &PoseTrack, t: i64, params: &SyncParams) -> Result<Se3, Miss> {
    if params.interpolate_poses
        && let (Some((s0, p0)), Some((s1, p1))) = track.bracket(t)
    {
        let (age0, lead1) = (diff_ns(t, *s0), diff_ns(*s1, t));
        if age0 > 0 && age0 <= params.max_age_ns && lead1 <= params.max_age_ns {
            // s0 < t < s1; the i128 differences are exact, their f64 quotient is exact enough
            // for any realistic span (< 2^53 ns = 104 days).
            let span = i128::from(*s1) - i128::from(*s0);
            let alpha = (i128::from(t) - i128::from(*s0)) as f64 / span as f64;
            return Ok(Se3::interpolate(p0, p1, alpha));
        }
    }
    track.as_of(t, params.max_age_ns)
}
