//! The command line's side of the library: what the binaries in `src/bin/` share, so that each
//! stage's binary and `canopy run` call the same functions and cannot drift apart.
//!
//! - [`stages`]: the typed [`Stage`]s in pipeline order, where each writes, and running one.
//! - [`ingest`], [`canon`], [`train`], [`eval`]: one stage with progress bars, returning its summary.
//!
//! Printing: summaries come back as values and as text ([`ingest::report`], [`canon::report`])
//! and the binaries print them, so the library still writes nothing to stdout and the lines can
//! be tested. The one exception is progress, which has to be drawn while a stage runs, from its
//! callbacks: bars on stderr (indicatif; hidden with `--quiet` or when stderr is not a terminal),
//! and a failed bag's line above them as it happens (the report lists it again).

pub mod canon;
pub mod eval;
pub mod ingest;
pub mod stages;
pub mod train;

pub use stages::{Outcome, Stage};

use crate::canon::CanonError;
use crate::config::ConfigError;
use crate::dataset::DatasetError;
use crate::eval::EvalError;
use crate::ingest::IngestError;
use crate::model::ModelError;
use crate::train::TrainError;

/// A stage's progress bar on stderr (hidden with `quiet`) in the given indicatif template.
pub fn progress_bar(quiet: bool, template: &str) -> indicatif::ProgressBar {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    let target = if quiet {
        ProgressDrawTarget::hidden()
    } else {
        ProgressDrawTarget::stderr()
    };
    let bar = ProgressBar::with_draw_target(None, target);
    bar.set_style(
        ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

/// Why a stage could not run. The causes keep their own text (the binaries print the chain).
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Ingest(#[from] IngestError),
    #[error(transparent)]
    Canon(#[from] CanonError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Train(#[from] TrainError),
    /// Boxed: the evaluation's errors carry a path and a row beside their cause.
    #[error(transparent)]
    Eval(Box<EvalError>),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// A command-line argument or the inputs it names.
    #[error("{0}")]
    Usage(String),
}

impl From<EvalError> for CliError {
    fn from(e: EvalError) -> Self {
        CliError::Eval(Box::new(e))
    }
}
