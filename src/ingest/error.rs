//! Why a bag could not be ingested: every variant names the file, and where it applies the
//! topic and the message index.

use std::path::PathBuf;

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
    #[error("{path}: topic {topic}, message {index}: {source}")]
    Message {
        path: PathBuf,
        topic: String,
        index: u64,
        #[source]
        source: Box<crate::msg::MsgError>,
    },
    #[error("{path}: topic {topic}, message {index}: {message}")]
    Value {
        path: PathBuf,
        topic: String,
        index: u64,
        message: String,
    },
    #[error("{path}: topic {topic}, message {index}: {source}")]
    Cloud {
        path: PathBuf,
        topic: String,
        index: u64,
        #[source]
        source: Box<crate::cloud::CloudError>,
    },
    #[error("{path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error("{path}: no frame survived ({detail})")]
    NoFrames { path: PathBuf, detail: String },
    #[error(transparent)]
    Dataset(#[from] Box<crate::dataset::DatasetError>),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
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
