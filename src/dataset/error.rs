//! The dataset layer's one error type: every variant names the file, column, episode or key.
//! Texts do not repeat their `#[source]` (callers print the chain; see `crate::error_text`).

use std::path::PathBuf;

use arrow::error::ArrowError;
use parquet::errors::ParquetError;

/// Result alias of the dataset layer.
pub type Result<T, E = DatasetError> = std::result::Result<T, E>;

/// Everything that can go wrong while writing or reading a dataset.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: parquet")]
    Parquet {
        path: PathBuf,
        #[source]
        source: ParquetError,
    },
    #[error("{context}: arrow")]
    Arrow {
        context: String,
        #[source]
        source: ArrowError,
    },
    #[error("{path}: json")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// An ingest frame record that does not fit the declared shape.
    #[error("frame {frame}: {reason}")]
    Frame { frame: usize, reason: String },
    /// A record batch or file whose columns are not what the caller or the dataset declares.
    #[error("{context}: schema: {reason}")]
    Schema { context: String, reason: String },
    /// A column whose values break a rule of the layout (nulls, non-finite values, order).
    #[error("{context}: column `{column}`: {reason}")]
    Column {
        context: String,
        column: String,
        reason: String,
    },
    /// A bad option value given by the caller.
    #[error("option `{key}`: {reason}")]
    Option { key: &'static str, reason: String },
    /// A part or data file lacks a key-value metadata entry that canopy writes.
    #[error("{path}: key-value metadata `{key}`: {reason}")]
    Metadata {
        path: PathBuf,
        key: String,
        reason: String,
    },
    /// A JSON file (`meta/info.json`) whose value at `key` breaks a rule canopy relies on.
    #[error("{path}: `{key}`: {reason}")]
    JsonKey {
        path: PathBuf,
        key: String,
        reason: String,
    },
    /// Two parts of the same config come from the same input path.
    #[error("input `{source_path}` has two parts of this config: {first} and {second}")]
    DuplicateSource {
        source_path: String,
        first: PathBuf,
        second: PathBuf,
    },
    /// A part the caller asked for is not on disk.
    #[error("{path}: part missing")]
    MissingPart { path: PathBuf },
    /// Finalize found nothing to write.
    #[error("{dir}: no parts of config {config_hash}")]
    NoParts { dir: PathBuf, config_hash: String },
    /// A dataset directory that is not (or not yet) a complete dataset.
    #[error("{path}: not a complete dataset: {reason}")]
    NotADataset { path: PathBuf, reason: String },
    /// Another process holds the cache's join lock (`--join`, [`super::lock`]).
    #[error(
        "{path}: held by another join ({holder}); one join at a time per cache: wait for it to finish, then re-run"
    )]
    Locked { path: PathBuf, holder: String },
    /// A sharded run's manifests do not add up to one complete run ([`super::shards`]).
    #[error("{dir}: {reason}")]
    Shards { dir: PathBuf, reason: String },
    /// An episode index outside the dataset.
    #[error("episode {episode} is out of range (the dataset has {total})")]
    EpisodeOutOfRange { episode: usize, total: usize },
}

impl DatasetError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn parquet(path: impl Into<PathBuf>, source: ParquetError) -> Self {
        Self::Parquet {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn arrow(context: impl Into<String>, source: ArrowError) -> Self {
        Self::Arrow {
            context: context.into(),
            source,
        }
    }

    pub(crate) fn json(path: impl Into<PathBuf>, source: serde_json::Error) -> Self {
        Self::Json {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn schema(context: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Schema {
            context: context.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn column(
        context: impl Into<String>,
        column: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self::Column {
            context: context.into(),
            column: column.into(),
            reason: reason.into(),
        }
    }

    pub(crate) fn metadata(
        path: impl Into<PathBuf>,
        key: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self::Metadata {
            path: path.into(),
            key: key.into(),
            reason: reason.into(),
        }
    }
}
