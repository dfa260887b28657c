//! One episode's canon outputs from its flat input columns: frames (batched through the
//! estimator), canonical points, state and action in each row's own frame, and kNN.
//!
//! Rows are split into contiguous ranges over worker threads and joined in order, so the
//! result does not depend on the thread count.

use super::canonicalize::{canonical_action, canonical_points_into, canonical_state};
use super::error::CanonError;
use super::estimator::{CanonicalFrame, FrameEstimator};
use super::knn::knn;
use crate::action::{ActionKind, STATE_DIM};

/// What the rows of an episode hold (flat, row-major, as the Parquet columns' leaves).
#[derive(Debug, Clone, Copy)]
pub struct EpisodeInput<'a> {
    /// Names the episode in errors (its source path).
    pub name: &'a str,
    pub n_points: usize,
    pub action: ActionKind,
    /// rows x N x 3.
    pub points: &'a [f32],
    /// rows x 8.
    pub state: &'a [f32],
    /// rows x A.
    pub actions: &'a [f32],
}

/// The canon columns of an episode, flat.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeOutput {
    /// rows x 9, row-major R.
    pub rotation: Vec<f32>,
    /// rows x 3.
    pub translation: Vec<f32>,
    /// rows x N x 3.
    pub points: Vec<f32>,
    /// rows x 8.
    pub state: Vec<f32>,
    /// rows x A.
    pub action: Vec<f32>,
    /// rows x N x q.
    pub neighbors: Vec<u16>,
    pub flags: Vec<u8>,
    /// Frames as computed (f64), for callers that check them.
    pub frames: Vec<CanonicalFrame>,
}

impl EpisodeOutput {
    fn append(&mut self, mut o: EpisodeOutput) {
        self.rotation.append(&mut o.rotation);
        self.translation.append(&mut o.translation);
        self.points.append(&mut o.points);
        self.state.append(&mut o.state);
        self.action.append(&mut o.action);
        self.neighbors.append(&mut o.neighbors);
        self.flags.append(&mut o.flags);
        self.frames.append(&mut o.frames);
    }
}

/// How the rows are processed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeOptions {
    /// Neighbours per point (the point itself included).
    pub knn: usize,
    /// Clouds per estimator call (a network estimator runs one forward pass per call).
    pub batch_frames: usize,
    /// Worker threads (1: this thread only).
    pub threads: usize,
}

impl<'a> EpisodeInput<'a> {
    /// The number of rows, after checking that the columns agree.
    pub fn rows(&self) -> Result<usize, CanonError> {
        let n3 = self.n_points.checked_mul(3).filter(|v| *v > 0);
        let a = self.action.dim();
        let bad = |reason: String| CanonError::Input {
            path: self.name.into(),
            reason,
        };
        let n3 = n3.ok_or_else(|| bad(format!("{} points per frame", self.n_points)))?;
        if !self.points.len().is_multiple_of(n3) {
            return Err(bad(format!(
                "{} point values is not a whole number of {}-point frames",
                self.points.len(),
                self.n_points
            )));
        }
        let rows = self.points.len() / n3;
        if self.state.len() != rows * STATE_DIM || self.actions.len() != rows * a {
            return Err(bad(format!(
                "{rows} frames of points but {} state and {} action values",
                self.state.len(),
                self.actions.len()
            )));
        }
        Ok(rows)
    }

    fn cloud(&self, row: usize) -> Vec<[f32; 3]> {
        let n3 = self.n_points * 3;
        self.points
            .get(row * n3..(row + 1) * n3)
            .unwrap_or_default()
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect()
    }
}

/// The canon outputs of every row.
pub fn canonicalize_episode(
    estimator: &dyn FrameEstimator,
    input: &EpisodeInput<'_>,
    opts: &EpisodeOptions,
) -> Result<EpisodeOutput, CanonError> {
    canonicalize_rows(estimator, input, opts, 0)
}

/// The canon outputs of rows `first_row..` of an episode (`input` holds just those rows: the
/// stage feeds an episode a row group at a time, issue 12 item 5); errors name rows by their
/// index in the episode. Every row's outputs depend on that row alone.
pub fn canonicalize_rows(
    estimator: &dyn FrameEstimator,
    input: &EpisodeInput<'_>,
    opts: &EpisodeOptions,
    first_row: usize,
) -> Result<EpisodeOutput, CanonError> {
    let rows = input.rows()?;
    let threads = opts.threads.clamp(1, rows.max(1));
    if threads == 1 {
        return rows_range(estimator, input, opts, first_row, 0, rows);
    }
    let per = rows.div_ceil(threads);
    let results: Vec<Result<EpisodeOutput, CanonError>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let (lo, hi) = ((t * per).min(rows), ((t + 1) * per).min(rows));
                s.spawn(move || rows_range(estimator, input, opts, first_row, lo, hi))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join().unwrap_or_else(|_| {
                    Err(CanonError::Input {
                        path: input.name.into(),
                        reason: "a canon worker thread panicked".into(),
                    })
                })
            })
            .collect()
    });
    let mut out = EpisodeOutput::default();
    for r in results {
        out.append(r?);
    }
    Ok(out)
}

fn rows_range(
    estimator: &dyn FrameEstimator,
    input: &EpisodeInput<'_>,
    opts: &EpisodeOptions,
    first_row: usize,
    lo: usize,
    hi: usize,
) -> Result<EpisodeOutput, CanonError> {
    let n = input.n_points;
    let a = input.action.dim();
    let count = hi.saturating_sub(lo);
    let mut out = EpisodeOutput {
        rotation: Vec::with_capacity(count * 9),
        translation: Vec::with_capacity(count * 3),
        points: Vec::with_capacity(count * n * 3),
        state: Vec::with_capacity(count * STATE_DIM),
        action: Vec::with_capacity(count * a),
        neighbors: Vec::with_capacity(count * n * opts.knn),
        flags: Vec::with_capacity(count),
        frames: Vec::with_capacity(count),
    };
    let batch = opts.batch_frames.max(1);
    let mut start = lo;
    let mut canon: Vec<[f32; 3]> = Vec::with_capacity(n);
    while start < hi {
        let end = (start + batch).min(hi);
        let clouds: Vec<Vec<[f32; 3]>> = (start..end).map(|r| input.cloud(r)).collect();
        let refs: Vec<&[[f32; 3]]> = clouds.iter().map(Vec::as_slice).collect();
        let frames = match estimator.estimate(&refs) {
            Ok(f) => f,
            Err(source) => {
                // The trait reports no frame index: find the first cloud that fails alone.
                let bad = refs
                    .iter()
                    .position(|c| estimator.estimate_one(c).is_err())
                    .unwrap_or(0);
                return Err(CanonError::Estimate {
                    episode: input.name.to_string(),
                    frame: first_row + start + bad,
                    source,
                });
            }
        };
        if frames.len() != refs.len() {
            return Err(CanonError::FrameCount {
                episode: input.name.to_string(),
                estimator: estimator.name().to_string(),
                got: frames.len(),
                expected: refs.len(),
            });
        }
        for ((row, cloud), frame) in (start..end).zip(&clouds).zip(frames) {
            let pose_err = |column: &'static str| {
                move |source| CanonError::Pose {
                    episode: input.name.to_string(),
                    frame: first_row + row,
                    column,
                    source,
                }
            };
            let (r9, t3) = frame.to_stored();
            out.rotation.extend(r9);
            out.translation.extend(t3);
            canon.clear();
            canonical_points_into(&frame, cloud, &mut canon);
            out.points.extend(canon.iter().flatten());
            let s = input
                .state
                .get(row * STATE_DIM..(row + 1) * STATE_DIM)
                .unwrap_or_default();
            out.state
                .extend(canonical_state(&frame, s).map_err(pose_err("observation.state"))?);
            let act = input
                .actions
                .get(row * a..(row + 1) * a)
                .unwrap_or_default();
            out.action
                .extend(canonical_action(&frame, input.action, act).map_err(pose_err("action"))?);
            let nn = knn(&canon, opts.knn).map_err(|source| CanonError::Knn {
                episode: input.name.to_string(),
                frame: first_row + row,
                source,
            })?;
            out.neighbors.extend(nn);
            out.flags.push(frame.flags);
            out.frames.push(frame);
        }
        start = end;
    }
    Ok(out)
}
