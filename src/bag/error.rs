//! The one error type of the container layer. Every variant names the file it is about and,
//! where it applies, the topic and the message's index among that topic's messages (0-based).
//! Texts do not repeat their `#[source]` (callers print the chain; see `crate::error_text`).

use std::path::PathBuf;

/// Where in a bag's message stream an error happened.
///
/// "message K of topic T" means one thing everywhere in canopy: the K-th message of topic T
/// (0-based), counting T's messages in bag order (files in metadata order, then each file's
/// order: log-time order for rosbag2's and canopy's writers). See the README, "Errors".
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageAt {
    /// Topic name, when known.
    pub topic: Option<String>,
    /// Index of the message among its topic's messages (0-based, bag order), when the topic
    /// is one of the bag's topics.
    pub index: Option<u64>,
    /// Messages this stream delivered before it (every topic read, 0-based position).
    pub read: u64,
}

impl std::fmt::Display for MessageAt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (&self.topic, self.index) {
            (Some(topic), Some(index)) => write!(f, "{}", message_of_topic(index, topic)),
            (Some(topic), None) => write!(
                f,
                "a message on topic {topic} (not in the bag's topic list), after {} messages read",
                self.read
            ),
            (None, _) => write!(f, "after {} messages read", self.read),
        }
    }
}

/// The one wording of a message's place: `message 17 of topic /camera/depth (0-based, in bag
/// order)`.
pub fn message_of_topic(index: u64, topic: &str) -> String {
    format!("message {index} of topic {topic} (0-based, in bag order)")
}

#[derive(Debug, thiserror::Error)]
pub enum BagError {
    #[error("{path}")]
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
    #[error("{path}: sqlite")]
    Sqlite {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("{path}: {at}: sqlite")]
    SqliteRead {
        path: PathBuf,
        at: Box<MessageAt>,
        #[source]
        source: rusqlite::Error,
    },
    #[error("{path}: not a rosbag2 sqlite3 file: {reason}")]
    SqliteSchema { path: PathBuf, reason: String },
    #[error("{path}: mcap{}", at_suffix(.at))]
    Mcap {
        path: PathBuf,
        at: Option<Box<MessageAt>>,
        #[source]
        source: mcap::McapError,
    },
    #[error("{path}: {at}: cannot decompress zstd data")]
    Decompress {
        path: PathBuf,
        at: Box<MessageAt>,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot decompress zstd file")]
    DecompressFile {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {at}: {reason}")]
    Corrupt {
        path: PathBuf,
        at: Box<MessageAt>,
        reason: String,
    },
    #[error("{path}: cannot write bag: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error("{path}: metadata.yaml: {reason}")]
    Metadata { path: PathBuf, reason: String },
}

fn at_suffix(at: &Option<Box<MessageAt>>) -> String {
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
