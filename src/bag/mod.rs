//! Containers -> one stream of raw messages: rosbag2 directories (sqlite3 or mcap storage,
//! metadata versions 4-9, split files, file- or message-level zstd) and bare `.db3` / `.mcap`
//! files, behind one [`Bag`] with topic metadata and a streaming iterator of [`RawMessage`]s.
//!
//! Why not `rosbag2-rs` (0.2.1): it failed on every real bag we tried. It panics on metadata
//! v5 (no `custom_data`) and v8/v9 (`custom_data: null`, QoS as a list), on split bags and on a
//! missing or garbled `metadata.yaml`; it refuses mcap storage and zstd compression, and it
//! prints to stdout. This module is built on `rusqlite`, `serde_yaml` and `mcap` instead, reads
//! metadata leniently and falls back to the storage files themselves when metadata is unusable.
//!
//! Order of the stream: files in their metadata order (or natural name order), and within a
//! file sqlite3 rows by (timestamp, id), MCAP messages in file order (rosbag2 and our writer
//! write them in log-time order). Nothing is ever written beside the user's bag (see
//! [`sqlite`] for WAL files); temporary files live in a private folder removed with the `Bag`.

mod compression;
mod error;
pub mod info;
mod mcap_check;
mod mcap_checked;
mod mcap_skim;
mod mcap_storage;
pub mod metadata;
mod open;
mod sqlite;
mod stream;
mod temp;
mod write_common;
mod write_mcap;
mod write_sqlite;

pub use error::{BagError, MessageAt, message_of_topic};
pub use info::{BagInfo, info};
pub use open::open;
pub use stream::{HEAD_BYTES, Keep, Messages, Selector};
pub use temp::remove_stale as remove_stale_temp_dirs;
pub use write_mcap::{McapCompression, McapWriter, McapWriterOptions};
pub use write_sqlite::{Rosbag2Sqlite3Writer, Sqlite3WriterOptions};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct TopicInfo {
    pub name: String,
    /// Normalized ROS type name: `pkg/Type` becomes `pkg/msg/Type`.
    pub type_name: String,
    pub serialization_format: String,
    /// Messages actually stored (counted in the storage files).
    pub message_count: u64,
    /// What `metadata.yaml` claims, when the bag has one that lists the topic.
    pub metadata_count: Option<u64>,
    /// The message definition (MCAP schema or db3 `message_definitions`), when stored.
    #[serde(skip)]
    pub definition: Option<String>,
}

/// One message as stored: the bytes are delivered undecoded (CDR for ROS 2).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawMessage {
    /// Index into [`Bag::topics`].
    pub topic: usize,
    /// Receive (log) time, ns.
    pub log_time_ns: i64,
    /// Publish time from MCAP; `None` for sqlite3 storage, which does not store it.
    pub publish_time_ns: Option<i64>,
    /// Decompressed message bytes: all of them, or the first ones for a [`Keep::Head`] read.
    pub data: Vec<u8>,
    /// The whole (decompressed) message's length in bytes.
    pub len: usize,
    /// Index into [`Bag::files`].
    pub file: usize,
    /// Position of the message in this stream (0-based, over the topics read).
    pub index: u64,
    /// Index of the message among its topic's messages (0-based, bag order): the K of
    /// "message K of topic T" in every error text.
    pub topic_index: u64,
}

/// Storage format of one file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StorageKind {
    Sqlite3,
    Mcap,
}

impl StorageKind {
    pub fn id(self) -> &'static str {
        match self {
            StorageKind::Sqlite3 => "sqlite3",
            StorageKind::Mcap => "mcap",
        }
    }
}

/// How the bag was given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// A directory with `metadata.yaml` (or a path to that file).
    Rosbag2,
    /// A rosbag2-like directory whose `metadata.yaml` is missing or unusable.
    Rosbag2WithoutMetadata,
    /// A single `.db3` (or `.db3.zstd`) file.
    SingleDb3,
    /// A single `.mcap` file.
    BareMcap,
}

/// One storage file of a bag, as opened.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct BagFile {
    /// The user's file (compressed, for file-level zstd).
    pub path: PathBuf,
    pub storage: StorageKind,
    pub size_bytes: u64,
    /// The file is one zstd frame, decompressed into a temporary file to be read.
    pub file_compressed: bool,
    pub message_count: u64,
    /// Earliest / latest log time, ns; `None` for an empty file.
    pub start_ns: Option<i64>,
    pub end_ns: Option<i64>,
}

pub(crate) enum Storage {
    Sqlite(sqlite::SqliteFile),
    Mcap(mcap_storage::McapFile),
}

/// A storage file with its mapping from storage topic ids (db `topics.id`, MCAP channel id)
/// to indices into [`Bag::topics`].
pub(crate) struct OpenedFile {
    pub storage: Storage,
    pub topic_map: BTreeMap<i64, usize>,
    pub zstd: sqlite::ZstdMode,
}

/// An opened bag. Cheap to hold: messages are read only when [`Bag::messages`] is iterated.
pub struct Bag {
    path: PathBuf,
    layout: Layout,
    storage_id: String,
    metadata: Option<metadata::BagMetadata>,
    metadata_path: Option<PathBuf>,
    compression: metadata::Compression,
    files: Vec<BagFile>,
    opened: Vec<OpenedFile>,
    topics: Vec<TopicInfo>,
    warnings: Vec<String>,
    ros_distro: Option<String>,
    // Decompressed files and WAL copies; removed when the bag is dropped.
    _temp: Option<temp::TempDir>,
}

impl std::fmt::Debug for Bag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bag")
            .field("path", &self.path)
            .field("layout", &self.layout)
            .field("storage_id", &self.storage_id)
            .field("files", &self.files)
            .field("topics", &self.topics)
            .field("warnings", &self.warnings)
            .finish_non_exhaustive()
    }
}

impl Bag {
    /// The path the bag was opened from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// `sqlite3` or `mcap` (metadata's `storage_identifier` when it has one).
    pub fn storage_id(&self) -> &str {
        &self.storage_id
    }

    /// The parsed `metadata.yaml`, when the bag has a usable one.
    pub fn metadata(&self) -> Option<&metadata::BagMetadata> {
        self.metadata.as_ref()
    }

    pub fn metadata_path(&self) -> Option<&Path> {
        self.metadata_path.as_deref()
    }

    pub fn compression(&self) -> metadata::Compression {
        self.compression
    }

    /// ROS distribution from metadata (v8+) or the db3's `schema` table.
    pub fn ros_distro(&self) -> Option<&str> {
        self.ros_distro.as_deref()
    }

    pub fn files(&self) -> &[BagFile] {
        &self.files
    }

    pub fn topics(&self) -> &[TopicInfo] {
        &self.topics
    }

    /// The index of the topic called `name`.
    pub fn topic_index(&self, name: &str) -> Option<usize> {
        self.topics.iter().position(|t| t.name == name)
    }

    /// What was odd about the bag (fallbacks, repaired paths, truncated files, ...).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Total messages stored.
    pub fn message_count(&self) -> u64 {
        self.topics
            .iter()
            .fold(0u64, |a, t| a.saturating_add(t.message_count))
    }

    /// Every message, streaming (see the module docs for the order).
    pub fn messages(&self) -> Messages<'_> {
        Messages::new(self, None, None, false)
    }

    /// The messages of the given topics only (indices into [`Bag::topics`]); sqlite3 storage
    /// does not even read the other rows.
    pub fn messages_of(&self, topics: &[usize]) -> Messages<'_> {
        Messages::new(self, Some(topics.iter().copied().collect()), None, false)
    }

    /// The messages of `topics`, each read as far as `select` says (see [`Keep`]): ingest's
    /// pass 2 takes only the frames it samples. Messages kept as [`Keep::Nothing`] are not
    /// yielded but keep their place: the other messages' indices are those of
    /// [`Bag::messages_of`]. An MCAP file of uncompressed chunks is read record by record, every
    /// byte and CRC checked, each kept message read once (`mcap_checked`).
    pub fn messages_selected(&self, topics: &[usize], select: Selector) -> Messages<'_> {
        Messages::new(
            self,
            Some(topics.iter().copied().collect()),
            Some(select),
            false,
        )
    }

    /// [`Bag::messages_selected`], where an MCAP file's chunks are uncompressed reading only
    /// what `select` keeps and checking no CRC (the skipped bytes are not read): ingest's pass
    /// 1, which pass 2 follows with a whole read of every file, CRCs checked. Same messages,
    /// same indices; a file the skim cannot read (compressed chunks, no summary) is read whole.
    pub fn messages_skimmed(&self, topics: &[usize], select: Selector) -> Messages<'_> {
        Messages::new(
            self,
            Some(topics.iter().copied().collect()),
            Some(select),
            true,
        )
    }
}

/// `pkg/Type` -> `pkg/msg/Type` (ROS 1 style and early rosbag2 names); anything else is
/// returned trimmed and unchanged (`pkg/msg/Type`, `pkg/srv/Type_Event`, `Type`).
pub fn normalize_type_name(type_name: &str) -> String {
    let t = type_name.trim();
    let parts: Vec<&str> = t.split('/').collect();
    match parts.as_slice() {
        [pkg, name] if !pkg.is_empty() && !name.is_empty() => format!("{pkg}/msg/{name}"),
        _ => t.to_string(),
    }
}

/// A writer of a bag, so a generator can write the same stream into either container.
pub trait BagWriter {
    /// Declares a topic and returns its handle for [`BagWriter::write`].
    fn add_topic(
        &mut self,
        name: &str,
        type_name: &str,
        definition: &str,
    ) -> Result<usize, BagError>;
    /// Appends one message (CDR bytes) with its receive time.
    fn write(&mut self, topic: usize, log_time_ns: i64, data: &[u8]) -> Result<(), BagError>;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_normalize() {
        assert_eq!(
            normalize_type_name("test_msgs/BasicTypes"),
            "test_msgs/msg/BasicTypes"
        );
        assert_eq!(
            normalize_type_name("std_msgs/msg/String"),
            "std_msgs/msg/String"
        );
        assert_eq!(
            normalize_type_name("test_msgs/srv/BasicTypes_Event"),
            "test_msgs/srv/BasicTypes_Event"
        );
        assert_eq!(normalize_type_name(" Foo "), "Foo");
        assert_eq!(normalize_type_name("/Foo"), "/Foo");
    }
}
