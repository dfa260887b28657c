//! The one error type of the container layer. Every variant names the file it is about and,
//! where it applies, the topic and the message's index in the bag's stream (0-based).

use std::path::PathBuf;

/// Where in a bag's message stream an error happened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageAt {
    /// Index of the message in the bag's stream (0-based, over all files).
    pub index: u64,
    /// Topic name, when known.
    pub topic: Option<String>,
}

impl std::fmt::Display for MessageAt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.topic {
            Some(topic) => write!(f, "message {} on topic '{}'", self.index, topic),
            None => write!(f, "message {}", self.index),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not a bag: {reason}")]
    NotABag { path: PathBuf, reason: String },
    #[error("{path}: bag file listed in metadata.yaml is missing: '{listed}'")]
    MissingFile { path: PathBuf, listed: String },
    #[error("{path}: unsupported compression (format '{format}', mode '{mode}')")]
    UnsupportedCompression {
        path: PathBuf,
        format: String,
        mode: String,
    },
    #[error("{path}: sqlite: {source}")]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("{path}: {at}: sqlite: {source}")]
    SqliteRead {
        path: PathBuf,
        at: MessageAt,
        #[source]
        source: rusqlite::Error,
    },
    #[error("{path}: not a rosbag2 sqlite3 file: {reason}")]
    SqliteSchema { path: PathBuf, reason: String },
    #[error("{path}: mcap{}: {source}", at_suffix(.at))]
    Mcap {
        path: PathBuf,
        at: Option<MessageAt>,
        #[source]
        source: mcap::McapError,
    },
    #[error("{path}: {at}: cannot decompress zstd data: {source}")]
    Decompress {
        path: PathBuf,
        at: MessageAt,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot decompress zstd file: {source}")]
    DecompressFile {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {at}: {reason}")]
    Corrupt {
        path: PathBuf,
        at: MessageAt,
        reason: String,
    },
    #[error("{path}: cannot write bag: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("{path}: metadata.yaml: {reason}")]
    Metadata { path: PathBuf, reason: String },
}

fn at_suffix(at: &Option<MessageAt>) -> String {
    match at {
        Some(at) => format!(" ({at})"),
        None => String::new(),
    }
}

impl BagError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        BagError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn sqlite(path: impl Into<PathBuf>, source: rusqlite::Error) -> Self {
        BagError::Sqlite {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn write(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        BagError::Write {
            path: path.into(),
            reason: reason.into(),
        }
    }
}
