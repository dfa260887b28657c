//! Errors of the model layer.

/// Why a model call failed. Shapes are checked before any tensor operation, so a bad input is
/// an error, never a panic inside the backend.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("{what}: expected shape {expected}, got {got:?}")]
    Shape {
        what: &'static str,
        expected: String,
        got: Vec<usize>,
    },
    #[error("invalid model config: {0}")]
    Config(String),
    #[error(
        "neighbour index {index} of cloud {cloud}, point {point}, slot {slot} is out of range for {points} points"
    )]
    NeighborIndex {
        cloud: usize,
        point: usize,
        slot: usize,
        index: u16,
        points: usize,
    },
    #[error("weights {path}: {message}")]
    Weights { path: String, message: String },
    #[error("reading a tensor back: {0}")]
    Data(String),
}
