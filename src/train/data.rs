//! Canonical datasets loaded for training (issue 10 "Build" 1; ARCHITECTURE.md "Trainer"): every
//! frame of the selected datasets, flat, in memory, and the refusals of datasets that cannot be
//! trained on together (one control mode, point count, estimator, group, VN weights, q and task:
//! the policy has no conditioning that could tell them apart).

use std::io::Read;
use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use arrow::datatypes::{DataType, Float32Type, Schema, UInt8Type, UInt16Type};
use sha2::{Digest, Sha256};

use super::error::TrainError;
use crate::action::{ActionKind, STATE_DIM};
use crate::canon::canonicalize::PoseError;
use crate::canon::columns::{
    CANON_COLUMNS, COL_CANONICAL_ACTION, COL_CANONICAL_POINTS, COL_CANONICAL_STATE, COL_FLAGS,
    COL_NEIGHBORS, COL_ROTATION, COL_TRANSLATION,
};
use crate::canon::stage::{CanonMeta, STAGE as CANON_STAGE};
use crate::dataset::frames::{column, flat_values};
use crate::dataset::layout::{CANON_META_PATH, INFO_PATH};
use crate::dataset::schema::{COL_ACTION, COL_POINTS, COL_STATE, COL_TIMESTAMP};
use crate::dataset::{Dataset, DatasetError};

/// One loaded dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetInfo {
    pub path: PathBuf,
    /// Lowercase hex SHA-256 over `meta/info.json`, `meta/canon.json` and every data file
    /// ([`content_hash`]): a run's split names the exact bytes it was made from.
    pub hash: String,
    pub episodes: usize,
    /// Frames per second (`info.json`); timestamp gaps are measured against it.
    pub fps: f64,
    /// The one task of every episode.
    pub task: String,
}

/// Every frame of the selected datasets (`schemas/canonical.json` columns), flat, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainData {
    pub datasets: Vec<DatasetInfo>,
    pub action: ActionKind,
    /// N points per cloud.
    pub n_points: usize,
    /// Q neighbours stored per point (the encoder takes the first q <= Q).
    pub q_stored: usize,
    /// In (dataset, episode) order.
    pub episodes: Vec<EpisodeData>,
}

/// One episode's columns (`rows` frames; per-row sizes in the comments).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeData {
    /// Index into [`TrainData::datasets`].
    pub dataset: usize,
    /// Episode number inside its dataset.
    pub episode: usize,
    pub rows: usize,
    pub timestamp: Vec<f32>,
    /// 9, row-major R_t of T_t (canonical -> base).
    pub rotation: Vec<f32>,
    /// 3, m_t.
    pub translation: Vec<f32>,
    /// N * 3, base frame (`observation.points`).
    pub points: Vec<f32>,
    /// N * 3, in the row's own frame.
    pub canonical_points: Vec<f32>,
    /// 8, base frame.
    pub state: Vec<f32>,
    /// 8, in the row's own frame.
    pub canonical_state: Vec<f32>,
    /// A, base frame.
    pub action: Vec<f32>,
    /// A, in the row's own frame.
    pub canonical_action: Vec<f32>,
    /// N * Q.
    pub neighbors: Vec<u16>,
    pub flags: Vec<u8>,
}

impl TrainData {
    /// Frames over all episodes.
    pub fn total_rows(&self) -> usize {
        self.episodes.iter().map(|e| e.rows).sum()
    }

    /// The dataset an episode came from.
    pub fn dataset_of(&self, episode: &EpisodeData) -> Option<&DatasetInfo> {
        self.datasets.get(episode.dataset)
    }

    /// Episode `index` of [`TrainData::episodes`] (a window's `episode`).
    pub fn episode_at(&self, index: usize) -> Result<&EpisodeData, TrainError> {
        self.episodes
            .get(index)
            .ok_or_else(|| TrainError::Refused(format!("window of unknown episode {index}")))
    }

    /// The error of a stored row of `episode` that the canon maps refuse, naming the dataset,
    /// episode and row.
    pub fn row_error(
        &self,
        episode: &EpisodeData,
        row: usize,
    ) -> impl FnOnce(PoseError) -> TrainError {
        let path = self
            .dataset_of(episode)
            .map(|d| d.path.clone())
            .unwrap_or_default();
        let index = episode.episode;
        move |source| TrainError::Row {
            path,
            episode: index,
            row,
            source,
        }
    }
}

/// What must agree between datasets trained together, with the dataset it came from.
#[derive(Debug, Clone)]
struct Settings {
    path: PathBuf,
    action: ActionKind,
    n_points: usize,
    q: usize,
    group: String,
    /// The estimator as it describes itself (the `estimator` table of the canon config text in
    /// `meta/canopy.json`: name, every setting it reads, weights' SHA-256).
    estimator: String,
    weights: String,
    task: String,
}

impl Settings {
    /// The first setting that differs: (what, self's value, other's value).
    fn difference(&self, o: &Settings) -> Option<(&'static str, String, String)> {
        let pairs = [
            (
                "control mode",
                format!("{:?}", self.action).to_lowercase(),
                format!("{:?}", o.action).to_lowercase(),
            ),
            (
                "point count",
                self.n_points.to_string(),
                o.n_points.to_string(),
            ),
            (
                "neighbours per point (q)",
                self.q.to_string(),
                o.q.to_string(),
            ),
            ("group", self.group.clone(), o.group.clone()),
            ("estimator", self.estimator.clone(), o.estimator.clone()),
            ("VN weights", self.weights.clone(), o.weights.clone()),
            ("task", self.task.clone(), o.task.clone()),
        ];
        pairs.into_iter().find(|(_, a, b)| a != b)
    }
}

fn refused(path: &Path, why: impl std::fmt::Display) -> TrainError {
    TrainError::Refused(format!("dataset {}: {why}", path.display()))
}

fn dataset_err(path: &Path) -> impl FnOnce(DatasetError) -> TrainError + '_ {
    move |source| TrainError::Dataset {
        path: path.to_path_buf(),
        source,
    }
}

/// Loads canonical datasets (in the order given) for training. Refuses a dataset that is not
/// canonical (no canon columns or no `meta/canon.json`), that holds more than one task, and
/// datasets that differ in control mode, point count, q, group, estimator description, VN
/// weights or task (the error names both datasets and both values).
pub fn load(paths: &[PathBuf]) -> Result<TrainData, TrainError> {
    let mut settings: Vec<Settings> = Vec::new();
    let mut datasets = Vec::new();
    let mut episodes = Vec::new();
    for (index, path) in paths.iter().enumerate() {
        let ds = Dataset::open(path).map_err(dataset_err(path))?;
        let s = settings_of(&ds, path)?;
        if let Some(first) = settings.first()
            && let Some((what, a, b)) = first.difference(&s)
        {
            return Err(TrainError::Refused(format!(
                "datasets {} and {} differ in {what}: `{a}` against `{b}` (one policy has no \
                 conditioning to tell them apart: train them separately)",
                first.path.display(),
                path.display()
            )));
        }
        datasets.push(DatasetInfo {
            path: path.clone(),
            hash: content_hash(&ds)?,
            episodes: ds.episodes().len(),
            fps: ds.info().fps,
            task: s.task.clone(),
        });
        for e in 0..ds.episodes().len() {
            let batch = ds.read_episode(e).map_err(dataset_err(path))?;
            episodes.push(episode_of(&batch, &s, index, e)?);
        }
        settings.push(s);
    }
    let first = settings
        .first()
        .ok_or_else(|| TrainError::Refused("no datasets to train on".into()))?;
    Ok(TrainData {
        datasets,
        action: first.action,
        n_points: first.n_points,
        q_stored: first.q,
        episodes,
    })
}

/// Sizes of a column's nested fixed-size lists, outermost first.
fn list_dims(schema: &Schema, name: &str, path: &Path) -> Result<Vec<usize>, TrainError> {
    let f = schema
        .field_with_name(name)
        .map_err(|_| refused(path, format!("no column `{name}`")))?;
    let mut dims = Vec::new();
    let mut dt = f.data_type();
    while let DataType::FixedSizeList(item, n) = dt {
        dims.push(
            usize::try_from(*n)
                .map_err(|_| refused(path, format!("column `{name}`: list size {n}")))?,
        );
        dt = item.data_type();
    }
    if dims.is_empty() {
        return Err(refused(path, format!("column `{name}` has type {dt}")));
    }
    Ok(dims)
}

/// Size of a column's outer fixed-size list.
fn list_len(schema: &Schema, name: &str, path: &Path) -> Result<usize, TrainError> {
    Ok(list_dims(schema, name, path)?.first().copied().unwrap_or(0))
}

fn read_text(path: &Path) -> Result<Vec<u8>, TrainError> {
    std::fs::read(path).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn settings_of(ds: &Dataset, path: &Path) -> Result<Settings, TrainError> {
    let schema = ds.schema().map_err(dataset_err(path))?;
    if let Some(c) = CANON_COLUMNS
        .iter()
        .find(|c| schema.field_with_name(c).is_err())
    {
        return Err(refused(
            path,
            format!("not a canonical dataset (no column `{c}`): run the canon stage first"),
        ));
    }
    let canopy = ds
        .canopy()
        .filter(|m| m.stage == CANON_STAGE)
        .ok_or_else(|| refused(path, "meta/canopy.json is not the canon stage's"))?;
    let meta_path = path.join(CANON_META_PATH);
    if !meta_path.is_file() {
        return Err(refused(
            path,
            format!("not a canonical dataset (no {CANON_META_PATH})"),
        ));
    }
    let meta: CanonMeta =
        serde_json::from_slice(&read_text(&meta_path)?).map_err(|source| TrainError::Json {
            path: meta_path.clone(),
            source,
        })?;
    // The canon config text (`canon::stage::canon_descriptor`), a TOML with an `estimator` table.
    let estimator = toml::from_str::<toml::Table>(&canopy.config)
        .ok()
        .and_then(|t| t.get("estimator").map(|e| e.to_string()))
        .ok_or_else(|| {
            refused(
                path,
                "meta/canopy.json: the canon config has no [estimator] table",
            )
        })?;
    let n_points = list_len(&schema, COL_POINTS, path)?;
    let a = list_len(&schema, COL_ACTION, path)?;
    let action = ActionKind::from_dim(a)
        .ok_or_else(|| refused(path, format!("action length {a} is neither 10 nor 7")))?;
    let q = list_dims(&schema, COL_NEIGHBORS, path)?
        .get(1)
        .copied()
        .ok_or_else(|| refused(path, format!("column `{COL_NEIGHBORS}` is not N x Q")))?;
    if q != meta.knn {
        return Err(refused(
            path,
            format!(
                "{CANON_META_PATH} says knn {}, `neighbors` holds {q}",
                meta.knn
            ),
        ));
    }
    let task = match ds.tasks() {
        [one] => one.clone(),
        tasks => {
            return Err(refused(
                path,
                format!(
                    "{} tasks ({tasks:?}); one task per training run (there is no task \
                     conditioning)",
                    tasks.len()
                ),
            ));
        }
    };
    Ok(Settings {
        path: path.to_path_buf(),
        action,
        n_points,
        q,
        group: format!("{:?}", meta.group).to_lowercase(),
        estimator,
        weights: meta.weights_sha256.unwrap_or_else(|| "none".into()),
        task,
    })
}

/// SHA-256 over `meta/info.json`, `meta/canon.json` and the data files in order, each entered
/// as `relative path \0 byte count \0 bytes` (unambiguous), lowercase hex.
pub fn content_hash(ds: &Dataset) -> Result<String, TrainError> {
    let root = ds.root();
    let mut files = vec![root.join(INFO_PATH), root.join(CANON_META_PATH)];
    files.extend(ds.data_files().map_err(dataset_err(root))?);
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    for f in files {
        let io = |source| TrainError::Io {
            path: f.clone(),
            source,
        };
        let len = std::fs::metadata(&f).map_err(io)?.len();
        let rel = f.strip_prefix(root).unwrap_or(&f);
        h.update(rel.to_string_lossy().as_bytes());
        h.update(b"\0");
        h.update(len.to_string().as_bytes());
        h.update(b"\0");
        let mut file = std::fs::File::open(&f).map_err(io)?;
        loop {
            let n = file.read(&mut buf).map_err(io)?;
            if n == 0 {
                break;
            }
            h.update(buf.get(..n).unwrap_or_default());
        }
    }
    Ok(crate::hex::encode(&h.finalize()))
}

fn episode_of(
    batch: &RecordBatch,
    s: &Settings,
    dataset: usize,
    episode: usize,
) -> Result<EpisodeData, TrainError> {
    let ctx = format!("{} episode {episode}", s.path.display());
    let err = dataset_err(&s.path);
    let n = s.n_points;
    let a = s.action.dim();
    let f32s = |name: &str, dims: &[usize]| -> Result<Vec<f32>, DatasetError> {
        Ok(flat_values::<Float32Type>(column(batch, name, &ctx)?, name, dims, &ctx)?.to_vec())
    };
    let read = || -> Result<EpisodeData, DatasetError> {
        Ok(EpisodeData {
            dataset,
            episode,
            rows: batch.num_rows(),
            timestamp: f32s(COL_TIMESTAMP, &[])?,
            rotation: f32s(COL_ROTATION, &[9])?,
            translation: f32s(COL_TRANSLATION, &[3])?,
            points: f32s(COL_POINTS, &[n, 3])?,
            canonical_points: f32s(COL_CANONICAL_POINTS, &[n, 3])?,
            state: f32s(COL_STATE, &[STATE_DIM])?,
            canonical_state: f32s(COL_CANONICAL_STATE, &[STATE_DIM])?,
            action: f32s(COL_ACTION, &[a])?,
            canonical_action: f32s(COL_CANONICAL_ACTION, &[a])?,
            neighbors: flat_values::<UInt16Type>(
                column(batch, COL_NEIGHBORS, &ctx)?,
                COL_NEIGHBORS,
                &[n, s.q],
                &ctx,
            )?
            .to_vec(),
            flags: flat_values::<UInt8Type>(column(batch, COL_FLAGS, &ctx)?, COL_FLAGS, &[], &ctx)?
                .to_vec(),
        })
    };
    let e = read().map_err(err)?;
    if let Some(bad) = e.neighbors.iter().find(|j| usize::from(**j) >= n) {
        return Err(refused(
            &s.path,
            format!("episode {episode}: neighbour index {bad} of {n}-point clouds"),
        ));
    }
    Ok(e)
}
