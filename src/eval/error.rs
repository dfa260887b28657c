//! The evaluation's one error type. Texts do not repeat their `#[source]` (callers print the
//! chain; see `crate::error_text`); callers add the run, dataset, episode and window they know.

use std::path::PathBuf;

use crate::action::ActionKind;
use crate::canon::canonicalize::PoseError;
use crate::geometry::GeometryError;
use crate::train::TrainError;

/// Why a chunk could not be scored.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A row whose length is not the action kind's.
    #[error("{what} row {row}: {got} values, {kind:?} actions have {expected}")]
    RowLength {
        what: &'static str,
        row: usize,
        got: usize,
        expected: usize,
        kind: ActionKind,
    },
    /// A NaN or an infinity in a row or in the observed state.
    #[error("{what} row {row}: non-finite value")]
    NonFinite { what: &'static str, row: usize },
    /// A row (or the observed state, row 0) that does not decode to a pose: a degenerate 6D
    /// rotation or a zero quaternion.
    #[error("{what} row {row}: not a pose")]
    Pose {
        what: &'static str,
        row: usize,
        #[source]
        source: GeometryError,
    },
    /// A window that could not be scored (the window's frame t).
    #[error("{} episode {episode} frame {frame}", path.display())]
    Window {
        path: PathBuf,
        episode: usize,
        frame: usize,
        #[source]
        source: Box<EvalError>,
    },
    /// The policy refused a window's observations (boxed: the trainer's error is large).
    #[error("{} episode {episode} frame {frame}: predict", path.display())]
    Predict {
        path: PathBuf,
        episode: usize,
        frame: usize,
        #[source]
        source: Box<TrainError>,
    },
    /// A raw row the transform cannot move (a non-finite value, a degenerate 6D rotation; boxed
    /// to keep the error small).
    #[error("{} episode {episode} row {row}: {what}", path.display())]
    Row {
        path: PathBuf,
        episode: usize,
        row: usize,
        what: &'static str,
        #[source]
        source: Box<PoseError>,
    },
    /// Inputs that cannot be evaluated together (the text says which and why).
    #[error("{0}")]
    Refused(String),
}
