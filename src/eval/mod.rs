//! Offline evaluation (issue 11; ARCHITECTURE.md, "Evaluation"): the action-error metrics,
//! defined once for both control modes.

pub mod error;
pub mod metrics;
pub mod run;
pub mod transform;

pub use error::EvalError;
