//! The train / validation split by episode (issue 10 "Build" 1), seeded, stored in the run as
//! `split.json` with the datasets' paths and content hashes so "val" means the same episodes
//! on every resume; a resume whose datasets' bytes changed is refused.

use std::path::Path;

use rand::seq::SliceRandom;
use serde::{Deserialize, Serialize};

use super::data::TrainData;
use super::error::TrainError;
use super::run_info::{read_json, write_json};
use super::seeds::{TAG_SPLIT, stream};

/// One episode of the loaded datasets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct EpisodeRef {
    /// Index into `TrainData::datasets`.
    pub dataset: usize,
    /// Episode number inside that dataset.
    pub episode: usize,
}

/// A dataset as the split saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitDataset {
    pub path: String,
    pub hash: String,
    pub episodes: usize,
}

/// The split (`split.json`); both lists in (dataset, episode) order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Split {
    pub seed: u64,
    pub val_fraction: f64,
    pub datasets: Vec<SplitDataset>,
    pub train: Vec<EpisodeRef>,
    pub val: Vec<EpisodeRef>,
}

/// Number of validation episodes of `n`: round(val_fraction * n), at least 1 when
/// val_fraction > 0 and n >= 2, and never all of them.
pub fn val_count(n: usize, val_fraction: f64) -> usize {
    if n < 2 || val_fraction.is_nan() || val_fraction <= 0.0 {
        return 0;
    }
    let k = (val_fraction * n as f64).round();
    let k = if k >= n as f64 { n - 1 } else { k as usize };
    k.clamp(1, n - 1)
}

/// A seeded permutation (`stream(seed, TAG_SPLIT, 0)`) of every episode; the first
/// [`val_count`] are validation, the rest training.
pub fn split_episodes(data: &TrainData, val_fraction: f64, seed: u64) -> Split {
    let mut all: Vec<EpisodeRef> = data
        .episodes
        .iter()
        .map(|e| EpisodeRef {
            dataset: e.dataset,
            episode: e.episode,
        })
        .collect();
    all.shuffle(&mut stream(seed, TAG_SPLIT, 0));
    let k = val_count(all.len(), val_fraction);
    let mut train = all.split_off(k);
    let mut val = all;
    train.sort();
    val.sort();
    Split {
        seed,
        val_fraction,
        datasets: data
            .datasets
            .iter()
            .map(|d| SplitDataset {
                path: d.path.to_string_lossy().into_owned(),
                hash: d.hash.clone(),
                episodes: d.episodes,
            })
            .collect(),
        train,
        val,
    }
}

impl Split {
    /// Refuses `data` unless it is the same datasets (count, order, content hashes) the split
    /// was made on. Paths may differ (a moved dataset with the same bytes is the same data).
    pub fn check(&self, data: &TrainData) -> Result<(), TrainError> {
        if self.datasets.len() != data.datasets.len() {
            return Err(TrainError::Refused(format!(
                "the run was split over {} datasets, {} given",
                self.datasets.len(),
                data.datasets.len()
            )));
        }
        for (s, d) in self.datasets.iter().zip(&data.datasets) {
            if s.hash != d.hash {
                return Err(TrainError::Refused(format!(
                    "dataset {} (content {}) is not the run's dataset {} (content {}): its \
                     split would not mean the same episodes",
                    d.path.display(),
                    d.hash,
                    s.path,
                    s.hash
                )));
            }
        }
        Ok(())
    }

    /// Writes it as pretty JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        write_json(path, self)
    }

    pub fn load(path: &Path) -> Result<Split, TrainError> {
        read_json(path)
    }
}
