//! The trainer's one error type: every variant names the dataset, run, file or key.
//! Texts do not repeat their `#[source]` (callers print the chain; see `crate::error_text`).

use std::path::PathBuf;

use crate::canon::canonicalize::PoseError;
use crate::dataset::DatasetError;
use crate::model::ModelError;

/// Why training (or loading a run) failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: json")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("dataset {path}")]
    Dataset {
        path: PathBuf,
        #[source]
        source: DatasetError,
    },
    /// A stored frame, state or action the canon stage's maps refuse.
    #[error("dataset {path}: episode {episode}, row {row}")]
    Row {
        path: PathBuf,
        episode: usize,
        row: usize,
        #[source]
        source: PoseError,
    },
    #[error("model")]
    Model(#[from] ModelError),
    /// A run file written through `dataset::atomic` (the source names it).
    #[error("run file")]
    RunFile(#[source] DatasetError),
    #[error("{path}: plot: {message}")]
    Plot { path: PathBuf, message: String },
    /// Datasets that cannot be trained on together, a run that does not match its data, and
    /// other refusals; the text names both sides.
    #[error("{0}")]
    Refused(String),
}
