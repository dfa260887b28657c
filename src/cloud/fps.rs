//! Exact farthest point sampling: the definition ([`fps_reference`]) and the fast version
//! ([`fps`], see `fps_tree`) that gives the same picks.
//!
//! Definition: the first pick is `start`; each further pick is the not-yet-selected point with
//! the largest squared distance to the selected set (its nearest selected point), ties to the
//! lowest index; output in selection order. The squared distance of f32 points a, b is computed
//! in f64 as `((ax - bx)^2 + (ay - by)^2) + (az - bz)^2` of the f64 values (no fused multiply-add:
//! Rust never contracts), exactly the arithmetic of Open3D's `FarthestPointDownSample` on the same
//! points. Picks are distinct; where every remaining point coincides with a selected one (only
//! with duplicate points) the lowest such index is next, while Open3D would repeat its last pick.

use super::error::CloudError;
use super::fps_tree::SoaPoints;
use crate::geometry::dist2;

/// Work counters of one FPS run (to compare the pruning with the reference).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FpsStats {
    /// Point distance evaluations (min-distance updates).
    pub point_updates: u64,
    /// Tree nodes whose box was tested against a new pick.
    pub nodes_visited: u64,
    /// Nodes skipped because no point in them could get closer to the selection.
    pub nodes_skipped: u64,
}

/// Checks the arguments shared by both versions: `n >= 1`, a non-empty cloud of at most u32::MAX
/// finite points, `start` in range, `n <= points.len()`.
pub(crate) fn check_args(points: &[[f32; 3]], n: usize, start: usize) -> Result<(), CloudError> {
    check_counts(points.len(), n, start)?;
    if !all_finite(points.as_flattened())
        && let Some(index) = points.iter().position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(CloudError::NonFinitePoint { index });
    }
    Ok(())
}

/// The counts of [`check_args`]: `n >= 1`, `1 <= len <= u32::MAX`, `start < len`, `n <= len`.
fn check_counts(len: usize, n: usize, start: usize) -> Result<(), CloudError> {
    if n == 0 {
        return Err(CloudError::ZeroSamples);
    }
    if len == 0 {
        return Err(CloudError::EmptyCloud);
    }
    if u32::try_from(len).is_err() {
        return Err(CloudError::TooManyPoints { len });
    }
    if start >= len {
        return Err(CloudError::StartOutOfRange { start, len });
    }
    if n > len {
        return Err(CloudError::TooFewPoints {
            valid: len,
            needed: n,
        });
    }
    Ok(())
}

/// Every value is finite: a branch-free pass that vectorizes (the point is looked for only when
/// one is not).
fn all_finite(values: &[f32]) -> bool {
    values.iter().fold(true, |ok, v| ok & v.is_finite())
}

/// The textbook O(N n) loop: the definition, kept as the reference for tests and benches.
pub fn fps_reference(points: &[[f32; 3]], n: usize, start: usize) -> Result<Vec<u32>, CloudError> {
    fps_reference_with_stats(points, n, start).map(|(picks, _)| picks)
}

/// [`fps_reference`] with its work count (`point_updates = (n - 1) * N`).
pub fn fps_reference_with_stats(
    points: &[[f32; 3]],
    n: usize,
    start: usize,
) -> Result<(Vec<u32>, FpsStats), CloudError> {
    check_args(points, n, start)?;
    let mut stats = FpsStats::default();
    // min squared distance to the selection; -1 marks a selected point (every distance is >= 0,
    // so min() keeps the mark and the arg-max never returns it).
    let mut min_d = vec![f64::INFINITY; points.len()];
    let mut picks = Vec::with_capacity(n);
    let mut cur = start;
    loop {
        // cur < points.len() (start is checked; later picks come from the loop below).
        picks.push(cur as u32);
        min_d[cur] = -1.0;
        if picks.len() == n {
            break;
        }
        let p = points[cur];
        let mut best = -0.5;
        let mut best_i = None;
        for (j, (m, &q)) in min_d.iter_mut().zip(points).enumerate() {
            let d = dist2(&q, &p);
            if d < *m {
                *m = d;
            }
            if *m > best {
                best = *m;
                best_i = Some(j);
            }
        }
        stats.point_updates += points.len() as u64;
        match best_i {
            Some(j) => cur = j,
            // Unreachable while n <= points.len(): an unselected point always remains.
            None => break,
        }
    }
    Ok((picks, stats))
}

/// Exact FPS, fast: identical picks to [`fps_reference`] (see `fps_tree` for why).
pub fn fps(points: &[[f32; 3]], n: usize, start: usize) -> Result<Vec<u32>, CloudError> {
    fps_with_stats(points, n, start).map(|(picks, _)| picks)
}

/// [`fps`] with its work counters.
pub fn fps_with_stats(
    points: &[[f32; 3]],
    n: usize,
    start: usize,
) -> Result<(Vec<u32>, FpsStats), CloudError> {
    check_args(points, n, start)?;
    Ok(super::fps_tree::run(points, n, start))
}

/// [`fps_with_stats`] on points already in the tree's order (`fps_tree::run_ordered`): `start` is
/// an index of `points.idx`, the picks are positions in `points`. The same checks, with the
/// index of a non-finite point given as its `idx`.
pub(crate) fn fps_ordered(
    points: &SoaPoints,
    n: usize,
    start: usize,
) -> Result<(Vec<u32>, FpsStats), CloudError> {
    check_counts(points.len(), n, start)?;
    if !(all_finite(&points.xs) && all_finite(&points.ys) && all_finite(&points.zs))
        && let Some(k) =
            (0..points.len()).position(|k| !points.point(k).iter().all(|c| c.is_finite()))
    {
        return Err(CloudError::NonFinitePoint {
            index: points.idx[k] as usize,
        });
    }
    Ok(super::fps_tree::run_ordered(points, n, start))
}
