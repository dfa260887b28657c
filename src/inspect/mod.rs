//! Looking at a dataset (ARCHITECTURE.md "Users and their jobs" 2): a text / JSON summary
//! ([`stats`], its numbers computed by polars in [`query`]), SQL over the dataset's tables
//! ([`query::sql`]) and a picture of one episode's clouds, raw beside canonical, in top and side
//! views ([`figure`], drawn by the tiny rasterizer in [`render`]).
//!
//! The figure reads through the [`crate::dataset`] reader (one episode in memory at a time);
//! statistics, flags and SQL read the data files with polars (each statistic reads only its
//! column). Nothing here prints.

pub mod figure;
pub mod query;
pub mod render;
pub mod stats;

use std::path::PathBuf;

use crate::dataset::DatasetError;

pub use figure::{
    ColorMode, EpisodeClouds, Figure, FigureOptions, default_frames, episode_figure,
    write_png_atomic,
};
pub use query::{ColumnStatistics, FlagCounts, render_table, rows_json, sql};
pub use render::{Image, Projection, View};
pub use stats::{ColumnSummary, DatasetSummary, summarize};

/// Everything inspecting a dataset can fail with; each names the dataset, episode, frame or
/// file it is about.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{root}: no episode {episode} (the dataset has {total}, numbered from 0)")]
    NoSuchEpisode {
        root: PathBuf,
        episode: usize,
        total: usize,
    },
    #[error("{root}: episode {episode} has no frames")]
    EmptyEpisode { root: PathBuf, episode: usize },
    #[error("episode {episode}: frame {frame} is out of range (the episode has {length} frames)")]
    NoSuchFrame {
        episode: usize,
        frame: usize,
        length: usize,
    },
    #[error("episode {episode}: {reason}")]
    Episode { episode: usize, reason: String },
    #[error("option `{key}`: {reason}")]
    Option { key: &'static str, reason: String },
    #[error("{path}: png")]
    Png {
        path: PathBuf,
        #[source]
        source: png::EncodingError,
    },
    /// polars failed (or panicked) computing `what` over the dataset's files.
    #[error("{root}: {what}: polars: {message}")]
    Polars {
        root: PathBuf,
        what: String,
        message: String,
    },
    #[error("{root}: SQL query `{query}`: {message}")]
    Sql {
        root: PathBuf,
        query: String,
        message: String,
    },
    #[error("{root}: column `{column}` dimension {dim}: {reason}")]
    Stats {
        root: PathBuf,
        column: String,
        dim: usize,
        reason: String,
    },
    /// A result table could not be written out.
    #[error("result table: {message}")]
    Table { message: String },
    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

pub type Result<T, E = InspectError> = std::result::Result<T, E>;
