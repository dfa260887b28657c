//! The evaluation's one error type. Texts do not repeat their `#[source]` (callers print the
//! chain; see `crate::error_text`); callers add the run, dataset, episode and window they know.

use crate::action::ActionKind;
use crate::geometry::GeometryError;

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
}
