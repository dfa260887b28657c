//! Looking at a dataset (DESIGN.md "Users and their jobs" 2): a text / JSON summary
//! ([`stats`]) and a picture of one episode's clouds, raw beside canonical, in top and side
//! views ([`figure`], drawn by the tiny rasterizer in [`render`]).
//!
//! Everything is read with the [`crate::dataset`] reader (one episode in memory at a time;
//! the flags count reads only its two columns). Nothing here prints.

pub mod figure;
pub mod render;
pub mod stats;

use std::path::PathBuf;

use crate::dataset::DatasetError;

pub use figure::{
    ColorMode, EpisodeClouds, Figure, FigureOptions, default_frames, episode_figure,
    write_png_atomic,
};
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
    #[error("{path}: png: {source}")]
    Png {
        path: PathBuf,
        #[source]
        source: png::EncodingError,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

pub type Result<T, E = InspectError> = std::result::Result<T, E>;
