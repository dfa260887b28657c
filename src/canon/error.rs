//! The canon stage's error type: every variant names the dataset, episode or frame it is about.
//! Texts do not repeat their `#[source]` (callers print the chain; see `crate::error_text`).

use std::path::PathBuf;

use super::canonicalize::PoseError;
use super::estimator::EstimateError;
use super::knn::KnnError;
use crate::dataset::DatasetError;

#[derive(Debug, thiserror::Error)]
pub enum CanonError {
    /// The config asks for something that cannot be built (e.g. an estimator not available).
    #[error("`{key}`: {message}")]
    Estimator { key: &'static str, message: String },
    /// An input dataset the canon stage cannot take.
    #[error("{path}: {reason}")]
    Input { path: PathBuf, reason: String },
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{episode}: frame {frame}: estimator")]
    Estimate {
        episode: String,
        frame: usize,
        #[source]
        source: EstimateError,
    },
    #[error("{episode}: frame {frame}: `{column}`")]
    Pose {
        episode: String,
        frame: usize,
        column: &'static str,
        #[source]
        source: PoseError,
    },
    #[error("{episode}: frame {frame}: neighbors")]
    Knn {
        episode: String,
        frame: usize,
        #[source]
        source: KnnError,
    },
    /// Episodes that could not be canonicalized: the others' parts are written (a re-run
    /// computes only the failed ones), no dataset is finalized without them.
    #[error("{failed} of {episodes} episodes failed (the others' parts are cached); the first")]
    Episodes {
        failed: usize,
        episodes: usize,
        #[source]
        first: Box<CanonError>,
    },
    /// The estimator returned a different number of frames than clouds it was given.
    #[error("{episode}: estimator `{estimator}` returned {got} frames for {expected} clouds")]
    FrameCount {
        episode: String,
        estimator: String,
        got: usize,
        expected: usize,
    },
}
