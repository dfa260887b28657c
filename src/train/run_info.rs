//! `RUN/run.json`: what a run was trained from and with, so that `--resume`, `Policy::load` and
//! `canopy-eval` rebuild the same model, normalizer and canonicalization without the pipeline
//! file. Written once when a run starts (atomically); a resume checks it, never rewrites it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::TrainError;
use crate::action::ActionKind;
use crate::config::{CanonConfig, TrainConfig};
use crate::dataset::atomic::write_atomic;

/// `run.json`'s format; a reader refuses others.
pub const RUN_FORMAT: u32 = 1;
pub const RUN_INFO_FILE: &str = "run.json";
pub const SPLIT_FILE: &str = "split.json";
pub const STATS_FILE: &str = "stats.json";
pub const METRICS_FILE: &str = "metrics.csv";
pub const PLOT_FILE: &str = "loss.png";

/// One input dataset of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunDataset {
    pub path: PathBuf,
    /// Content hash (`train::data`), checked on resume.
    pub sha256: String,
}

/// `run.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    pub format: u32,
    pub canopy_version: String,
    /// The `[train]` section the run uses (every default filled in).
    pub train: TrainConfig,
    /// The `[canon]` section the datasets were canonicalized with: `Policy::predict` runs the
    /// same estimator on raw clouds.
    pub canon: CanonConfig,
    /// The pipeline text the (first) dataset was canonicalized with (`meta/canon.json`): a `vn`
    /// estimator is rebuilt from it.
    pub canon_pipeline: String,
    /// The VN weights' SHA-256 of a `vn` canon estimator (`meta/canon.json`).
    pub canon_weights_sha256: Option<String>,
    pub action: ActionKind,
    pub state_dim: usize,
    pub n_points: usize,
    /// Neighbours stored per point (Q >= the encoder's q).
    pub q_stored: usize,
    pub fps: f64,
    pub task: String,
    pub datasets: Vec<RunDataset>,
}

impl RunInfo {
    pub fn path(run: &Path) -> PathBuf {
        run.join(RUN_INFO_FILE)
    }

    pub fn load(run: &Path) -> Result<RunInfo, TrainError> {
        let path = Self::path(run);
        let info: RunInfo = read_json(&path)?;
        if info.format != RUN_FORMAT {
            return Err(TrainError::Refused(format!(
                "{}: run format {} (this canopy reads {RUN_FORMAT})",
                path.display(),
                info.format
            )));
        }
        Ok(info)
    }

    pub fn save(&self, run: &Path) -> Result<(), TrainError> {
        write_json(&Self::path(run), self)
    }
}

/// Pretty JSON written atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), TrainError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| TrainError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    write_atomic(path, text.as_bytes()).map_err(|source| TrainError::Dataset {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(())
}

/// JSON read back.
pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, TrainError> {
    let text = std::fs::read_to_string(path).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| TrainError::Json {
        path: path.to_path_buf(),
        source,
    })
}
