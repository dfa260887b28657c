//! Why a bag could not be ingested: every variant names the file, and where it applies the
//! topic and the message index ("message K of topic T": see `crate::bag::MessageAt`). Texts do
//! not repeat their `#[source]` (callers print the chain; see `crate::error_text`).

use std::path::PathBuf;

use crate::bag::message_of_topic;

#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error(transparent)]
    Bag(#[from] Box<crate::bag::BagError>),
    #[error("{path}: topic {topic}: {message}")]
    Topic {
        path: PathBuf,
        topic: String,
        message: String,
    },
    #[error("{path}: {}", message_of_topic(*.index, .topic))]
    Message {
        path: PathBuf,
        topic: String,
        index: u64,
        #[source]
        source: Box<crate::msg::MsgError>,
    },
    #[error("{path}: {}: {message}", message_of_topic(*.index, .topic))]
    Value {
        path: PathBuf,
        topic: String,
        index: u64,
        message: String,
    },
    #[error("{path}: {}", message_of_topic(*.index, .topic))]
    Cloud {
        path: PathBuf,
        topic: String,
        index: u64,
        #[source]
        source: Box<crate::cloud::CloudError>,
    },
    /// A pipeline value the ingest plan cannot use (`Pipeline::load` rejects these first; this
    /// is reached by a config built in code).
    #[error("pipeline `{key}`: {message}")]
    Config { key: String, message: String },
    /// The `[ingest]` section could not be written as TOML (its text keys every part).
    #[error("cannot write the [ingest] section as TOML for the config hash")]
    ConfigText {
        #[source]
        source: toml::ser::Error,
    },
    /// `--input-root`: an input outside the root has no name relative to it.
    #[error("{path}: not inside the input root {root}: inputs are named relative to it")]
    OutsideRoot { path: PathBuf, root: PathBuf },
    #[error("{path}: no frame survived ({detail})")]
    NoFrames { path: PathBuf, detail: String },
    #[error(transparent)]
    Dataset(#[from] Box<crate::dataset::DatasetError>),
    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Converting this bag panicked (a bug in canopy or a library it uses): the bag fails, the
    /// batch goes on.
    #[error("{path}: converting it panicked (a bug; please report it): {message}")]
    Panicked { path: PathBuf, message: String },
    /// A worker thread stopped outside a bag's conversion (a panicking progress callback).
    #[error("an ingest worker thread panicked: {message}")]
    Worker { message: String },
}

impl From<crate::bag::BagError> for IngestError {
    fn from(e: crate::bag::BagError) -> Self {
        IngestError::Bag(Box::new(e))
    }
}

impl From<crate::dataset::DatasetError> for IngestError {
    fn from(e: crate::dataset::DatasetError) -> Self {
        IngestError::Dataset(Box::new(e))
    }
}

/// The text of a panic payload (`panic!` with a literal or a formatted message).
pub(crate) fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(no message)".to_string()
    }
}
