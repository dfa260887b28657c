//! The canon stage: clouds dataset(s) -> canonical dataset (ARCHITECTURE.md "Datasets on disk").
//!
//! Every input episode (one bag) becomes one part holding its ingest columns plus the canon
//! columns ([`super::columns`], `schemas/canonical.json`). A part is named by the episode's source
//! SHA-256 and the *canon config hash*: the SHA-256 of [`canon_descriptor`], a TOML text holding
//! what determines the canonical rows: the estimator actually used, as it describes itself
//! ([`FrameEstimator::describe`]: its name and every setting it reads, thresholds, weights'
//! SHA-256, architecture, precision), the kNN's q, the canon format and the input dataset's
//! config hash. So a changed threshold, checkpoint, ingest config or q recomputes, while an edit
//! of `[train]` or of a setting the estimator does not read (`vn_seed` under `pca`) does not.
//! That text is the provenance `canopy.config` of every file and `meta/canopy.json`;
//! `meta/canon.json` adds the pipeline text as given, the inputs and the flag counts (staged
//! with the rest of `meta/`, [`FinalizeOptions::extra_meta`]). Parts
//! already on disk are skipped; then `finalize` numbers the episodes by source path and writes
//! the dataset. An episode is read, canonicalized and written one row group of
//! [`rows_per_group`] rows at a time (issue 12 item 5).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, RecordBatch, UInt8Array};
use arrow::datatypes::{DataType, Float32Type, Schema, UInt16Type};
use parquet::arrow::ProjectionMask;
use serde::Serialize;

use super::columns::{COL_FLAGS, canon_feature_names, canonical_schema, is_canon_column};
use super::episode::{EpisodeInput, EpisodeOptions, canonicalize_rows};
use super::error::CanonError;
use super::estimator::{Description, FrameEstimator, flags};
use super::select::estimator_for;
use crate::action::{ActionKind, STATE_DIM};
use crate::config::{CanonConfig, Group};
use crate::dataset::frames::{column, flat_values, nested};
use crate::dataset::layout::CANON_META_PATH;
use crate::dataset::schema::{COL_ACTION, COL_POINTS, COL_STATE};
use crate::dataset::{
    Cache, Dataset, DatasetError, FinalizeOptions, FinalizeSummary, PartKey, PartSelection,
    PartWriter, Provenance, PruneSummary, SourceInfo, finalize, part_exists, rows_per_group,
};

/// The stage name written into every file's metadata.
pub const STAGE: &str = "canon";
/// Version of the canon outputs' definition (bumped when the computation changes).
pub const CANON_FORMAT: u32 = 2;

/// Which part of the work a run does (issue 12 item 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CanonMode {
    /// Every episode's part, then finalize.
    #[default]
    All,
    /// Only the parts of shard `index` of `n` (episodes balanced by frame count,
    /// [`crate::dataset::shards::assign_shards`]); no finalize.
    Shard { index: usize, n: usize },
    /// Finalize from the parts on disk (under the cache's join lock): a missing part is an
    /// error, nothing is computed. The input datasets' episode tables say which parts.
    Join,
}

/// Options besides the config.
pub struct CanonOptions<'a> {
    /// An estimator built by the caller (e.g. `vn` with its weights); `None`: [`estimator_for`].
    /// Its [`FrameEstimator::describe`] keys the parts (the weights' hash included).
    pub estimator: Option<&'a dyn FrameEstimator>,
    /// Clouds per estimator call.
    pub batch_frames: usize,
    /// Worker threads per episode.
    pub threads: usize,
    /// The output's cache directory (parts, finalize's scratch); `None`: `OUT.cache` beside it.
    pub cache_dir: Option<PathBuf>,
    /// After finalizing, drop the cached parts no episode of this run refers to.
    pub prune: bool,
    pub mode: CanonMode,
}

impl Default for CanonOptions<'_> {
    fn default() -> Self {
        CanonOptions {
            estimator: None,
            batch_frames: 256,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cache_dir: None,
            prune: false,
            mode: CanonMode::All,
        }
    }
}

/// What the caller hears while the stage runs (a CLI draws progress bars from it).
#[derive(Debug, Clone, PartialEq)]
pub enum CanonEvent<'a> {
    /// Before the first episode: the inputs' totals.
    Planned { episodes: usize, frames: u64 },
    /// One episode done (computed, or skipped because its part exists).
    Episode {
        source: &'a SourceInfo,
        frames: u64,
        degenerate: u64,
        skipped: bool,
    },
    /// Every part is on disk; the dataset files are being written.
    Finalizing,
}

/// What the stage did.
#[derive(Debug, Clone, PartialEq)]
pub struct CanonSummary {
    /// The resolved estimator's name (e.g. `pca`, `pca-xy`).
    pub estimator: String,
    pub group: Group,
    /// The canon config hash (the SHA-256 of [`canon_descriptor`]).
    pub config_hash: String,
    pub episodes: usize,
    /// Episodes computed in this run.
    pub computed: usize,
    /// Episodes whose part was already on disk.
    pub skipped: usize,
    pub frames: u64,
    /// Frames flagged [`flags::DEGENERATE`] (all episodes, skipped ones included).
    pub degenerate_frames: u64,
    pub finalize: FinalizeSummary,
    /// The cache directory used.
    pub cache_dir: PathBuf,
    /// What `prune` removed (`None` without it).
    pub pruned: Option<PruneSummary>,
    /// The run's mode (a shard's summary has no finalize: zeros there).
    pub mode: CanonMode,
}

/// One input dataset, checked.
struct Input {
    path: PathBuf,
    ds: Dataset,
    config_hash: String,
    n_points: usize,
    action: ActionKind,
}

/// Everything the canonical rows of an input episode depend on (besides its rows).
#[derive(Serialize)]
struct Descriptor<'a> {
    canon_format: u32,
    input_config_hash: &'a str,
    /// Neighbours per point (`[canon] knn`).
    knn: usize,
    estimator: &'a Description,
}

/// The canon config text: what determines the canonical rows of an input episode, i.e. the
/// estimator as it describes itself, q, the canon format and the input's config hash. Settings
/// of `[canon]` that the estimator does not read (`vn_seed` under `pca`) are not in it.
pub fn canon_descriptor(
    estimator: &Description,
    knn: usize,
    input_config_hash: &str,
) -> Result<String, CanonError> {
    let d = Descriptor {
        canon_format: CANON_FORMAT,
        input_config_hash,
        knn,
        estimator,
    };
    let body = toml::to_string(&d).map_err(|e| CanonError::Estimator {
        key: "canon",
        message: format!("cannot write the canon config text: {e}"),
    })?;
    Ok(format!(
        "# canopy canon stage: the settings that determine the canonical rows.\n\
         # Its SHA-256 is the config hash in every part's name.\n{body}"
    ))
}

/// `meta/canon.json`.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct CanonMeta {
    pub stage: String,
    pub estimator: String,
    pub group: Group,
    pub knn: usize,
    pub weights_sha256: Option<String>,
    pub config_hash: String,
    pub inputs: Vec<CanonInputMeta>,
    pub episodes: usize,
    pub frames: u64,
    pub degenerate_frames: u64,
    /// The pipeline text the stage was run with, as given.
    pub pipeline: String,
}

/// One input dataset in `meta/canon.json`.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct CanonInputMeta {
    pub path: String,
    pub config_hash: String,
}

fn input_err(path: &Path, reason: impl Into<String>) -> CanonError {
    CanonError::Input {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// N of `fixed_size_list<fixed_size_list<float32, 3>, N>`, or the list length of a vector column.
fn list_len(schema: &Schema, name: &str, path: &Path) -> Result<usize, CanonError> {
    let f = schema
        .field_with_name(name)
        .map_err(|_| input_err(path, format!("no column `{name}`")))?;
    match f.data_type() {
        DataType::FixedSizeList(_, n) => {
            usize::try_from(*n).map_err(|_| input_err(path, format!("`{name}`: list size {n}")))
        }
        other => Err(input_err(path, format!("`{name}` has type {other}"))),
    }
}

fn open_input(path: &Path) -> Result<Input, CanonError> {
    let ds = Dataset::open(path)?;
    let meta = ds
        .canopy()
        .ok_or_else(|| input_err(path, "no meta/canopy.json: not a canopy clouds dataset"))?;
    if meta.stage != "ingest" {
        return Err(input_err(
            path,
            format!(
                "made by stage `{}`; canon takes ingest datasets",
                meta.stage
            ),
        ));
    }
    let config_hash = meta.config_hash.clone();
    let schema = ds.schema()?;
    if let Some(f) = schema.fields().iter().find(|f| is_canon_column(f.name())) {
        return Err(input_err(
            path,
            format!("already has canon column `{}`", f.name()),
        ));
    }
    let n_points = list_len(&schema, COL_POINTS, path)?;
    let a = list_len(&schema, COL_ACTION, path)?;
    let action = ActionKind::from_dim(a).ok_or_else(|| {
        input_err(
            path,
            format!(
                "action length {a} ({} absolute or {} relative)",
                ActionKind::Absolute.dim(),
                ActionKind::Relative.dim()
            ),
        )
    })?;
    if list_len(&schema, COL_STATE, path)? != STATE_DIM {
        return Err(input_err(path, format!("state length is not {STATE_DIM}")));
    }
    Ok(Input {
        path: path.to_path_buf(),
        ds,
        config_hash,
        n_points,
        action,
    })
}

/// Canonicalizes one clouds dataset into `out` (see [`canonicalize_datasets`]).
pub fn canonicalize_dataset(
    input: &Path,
    out: &Path,
    cfg: &CanonConfig,
    config_text: &str,
    opts: &CanonOptions<'_>,
    progress: &mut dyn FnMut(CanonEvent<'_>),
) -> Result<CanonSummary, CanonError> {
    canonicalize_datasets(&[input], out, cfg, config_text, opts, progress)
}

/// Canonicalizes clouds datasets (made with one ingest config) into the canonical dataset `out`:
/// parts for every episode not already done, then finalize over exactly these inputs' parts.
pub fn canonicalize_datasets(
    inputs: &[&Path],
    out: &Path,
    cfg: &CanonConfig,
    config_text: &str,
    opts: &CanonOptions<'_>,
    progress: &mut dyn FnMut(CanonEvent<'_>),
) -> Result<CanonSummary, CanonError> {
    let datasets = open_inputs(inputs, out)?;
    let first = datasets
        .first()
        .ok_or_else(|| input_err(out, "no input datasets"))?;
    check_knn(cfg.knn, first.n_points)?;

    let built;
    let estimator: &dyn FrameEstimator = match opts.estimator {
        Some(e) => e,
        None => {
            built = estimator_for(cfg)?;
            built.as_ref()
        }
    };
    let description = estimator.describe();
    let descriptor = canon_descriptor(&description, cfg.knn, &first.config_hash)?;
    let prov = Provenance::new(STAGE, descriptor);
    let config_hash = prov.config_hash();

    let total_frames: u64 = datasets.iter().map(|d| d.ds.info().total_frames).sum();
    let total_episodes: usize = datasets.iter().map(|d| d.ds.episodes().len()).sum();
    progress(CanonEvent::Planned {
        episodes: total_episodes,
        frames: total_frames,
    });
    let ep_opts = EpisodeOptions {
        knn: cfg.knn,
        batch_frames: opts.batch_frames.max(1),
        threads: opts.threads.max(1),
    };
    if opts.prune && matches!(opts.mode, CanonMode::Shard { .. }) {
        return Err(input_err(
            out,
            "--prune needs every episode: run it with --join or without a shard",
        ));
    }
    let cache = Cache::open(out, opts.cache_dir.as_deref())?;
    let _lock = match opts.mode {
        CanonMode::Join => Some(crate::dataset::lock::lock_join(&cache)?),
        _ => None,
    };
    let parts = canon_parts(
        estimator, &datasets, &cache, &prov, &ep_opts, opts.mode, progress,
    )?;
    if matches!(opts.mode, CanonMode::Shard { .. }) {
        // The parts are the shard's whole output; a join finalizes.
        return Ok(CanonSummary {
            estimator: estimator.name().to_string(),
            group: cfg.group,
            config_hash,
            episodes: parts.keys.len(),
            computed: parts.computed,
            skipped: parts.skipped,
            frames: 0,
            degenerate_frames: parts.degenerate,
            finalize: FinalizeSummary {
                episodes: 0,
                frames: 0,
                tasks: 0,
                data_files: Vec::new(),
                episodes_files: Vec::new(),
            },
            cache_dir: cache.root().to_path_buf(),
            pruned: None,
            mode: opts.mode,
        });
    }

    // `meta/canon.json` is staged with the dataset (issue 12 item 2: written after the swap, a
    // kill between left an `info.json` without it). Its frame count is that of the parts, one
    // per input episode with that episode's rows.
    let frames: u64 = datasets
        .iter()
        .flat_map(|d| d.ds.episodes())
        .map(|e| e.length)
        .sum();
    let meta = CanonMeta {
        stage: STAGE.to_string(),
        estimator: estimator.name().to_string(),
        group: cfg.group,
        knn: cfg.knn,
        weights_sha256: description.weights_sha256().map(str::to_string),
        config_hash: config_hash.clone(),
        inputs: datasets
            .iter()
            .map(|d| CanonInputMeta {
                path: d.path.to_string_lossy().into_owned(),
                config_hash: d.config_hash.clone(),
            })
            .collect(),
        episodes: total_episodes,
        frames,
        degenerate_frames: parts.degenerate,
        pipeline: config_text.to_string(),
    };
    let mut fo = finalize_options(first, &prov, parts.keys.clone())?;
    fo.extra_meta
        .push((PathBuf::from(CANON_META_PATH), canon_meta_json(out, &meta)?));

    progress(CanonEvent::Finalizing);
    let fin = finalize(out, &cache, &fo)?;
    let pruned = if opts.prune {
        Some(cache.prune(&parts.keys)?)
    } else {
        None
    };

    Ok(CanonSummary {
        estimator: estimator.name().to_string(),
        group: cfg.group,
        config_hash,
        episodes: total_episodes,
        computed: parts.computed,
        skipped: parts.skipped,
        frames: fin.frames,
        degenerate_frames: parts.degenerate,
        finalize: fin,
        cache_dir: cache.root().to_path_buf(),
        pruned,
        mode: opts.mode,
    })
}

/// Opens every input; they must share one ingest config (one canon config hash covers them).
fn open_inputs(inputs: &[&Path], out: &Path) -> Result<Vec<Input>, CanonError> {
    let datasets = inputs
        .iter()
        .map(|p| open_input(p))
        .collect::<Result<Vec<_>, _>>()?;
    let first = datasets
        .first()
        .ok_or_else(|| input_err(out, "no input datasets"))?;
    for d in &datasets {
        if d.config_hash != first.config_hash {
            return Err(input_err(
                &d.path,
                format!(
                    "ingest config {} differs from that of {} ({}): canonicalize them separately",
                    d.config_hash,
                    first.path.display(),
                    first.config_hash
                ),
            ));
        }
    }
    Ok(datasets)
}

/// `[canon] knn` = q against the inputs' N points per cloud.
fn check_knn(q: usize, n_points: usize) -> Result<(), CanonError> {
    if q == 0 || q > n_points || n_points > super::knn::MAX_POINTS {
        return Err(CanonError::Estimator {
            key: "canon.knn",
            message: format!(
                "{q} neighbours of {n_points}-point clouds (1..=N, N <= {})",
                super::knn::MAX_POINTS
            ),
        });
    }
    Ok(())
}

/// What [`canon_parts`] did.
struct Parts {
    /// Every input episode's part, in input order.
    keys: Vec<PartKey>,
    computed: usize,
    skipped: usize,
    degenerate: u64,
}

/// Whether each input episode (datasets in order, episodes in order) is this run's to do.
fn episodes_of_run(datasets: &[Input], mode: CanonMode) -> Vec<bool> {
    let all = datasets.iter().flat_map(|d| d.ds.episodes());
    match mode {
        CanonMode::All | CanonMode::Join => all.map(|_| true).collect(),
        CanonMode::Shard { index, n } => {
            let items: Vec<(&str, u64)> = all.map(|e| (e.source.path.as_str(), e.length)).collect();
            crate::dataset::shards::assign_shards(&items, n)
                .into_iter()
                .map(|s| s == index)
                .collect()
        }
    }
}

/// The part of every input episode of this run: reused when on disk, computed and written
/// otherwise (in a join: an error).
fn canon_parts(
    estimator: &dyn FrameEstimator,
    datasets: &[Input],
    cache: &Cache,
    prov: &Provenance,
    opts: &EpisodeOptions,
    mode: CanonMode,
    progress: &mut dyn FnMut(CanonEvent<'_>),
) -> Result<Parts, CanonError> {
    let mine = episodes_of_run(datasets, mode);
    let mut flat = 0usize;
    let mut parts = Parts {
        keys: Vec::new(),
        computed: 0,
        skipped: 0,
        degenerate: 0,
    };
    let mut failed: Vec<CanonError> = Vec::new();
    let episodes: usize = datasets.iter().map(|d| d.ds.episodes().len()).sum();
    for d in datasets {
        for (i, ep) in d.ds.episodes().iter().enumerate() {
            flat += 1;
            if !mine.get(flat - 1).copied().unwrap_or(false) {
                continue;
            }
            let key = PartKey::of(&ep.source, prov)?;
            // A part on disk is reused only if it reads back with the canon columns; a part
            // that does not (truncated by hand, or from an older canon format under the same
            // hash) is recomputed and atomically replaced rather than trusted.
            let reused = if part_exists(cache, &key)? {
                count_degenerate(&key.path(cache)).ok()
            } else {
                None
            };
            let (deg, was_skipped) = match reused {
                Some(deg) => (deg, true),
                None if mode == CanonMode::Join => {
                    return Err(DatasetError::MissingPart {
                        path: key.path(cache),
                    }
                    .into());
                }
                None => {
                    let computed = canon_part(estimator, d, i, cache, prov, opts);
                    match computed {
                        Ok(deg) => (deg, false),
                        // The other episodes still get their parts (a re-run after the input
                        // is mended computes only this one); no dataset without it.
                        Err(e) => {
                            failed.push(e);
                            continue;
                        }
                    }
                }
            };
            if was_skipped {
                parts.skipped += 1;
            } else {
                parts.computed += 1;
            }
            parts.degenerate += deg;
            progress(CanonEvent::Episode {
                source: &ep.source,
                frames: ep.length,
                degenerate: deg,
                skipped: was_skipped,
            });
            parts.keys.push(key);
        }
    }
    let count = failed.len();
    match failed.into_iter().next() {
        None => Ok(parts),
        // One episode of one: its own error says it all.
        Some(first) if episodes == 1 => Err(first),
        Some(first) => Err(CanonError::Episodes {
            failed: count,
            episodes,
            first: Box::new(first),
        }),
    }
}

/// Finalize's options: the first input's dataset settings and feature names, the canon
/// columns' names, and exactly the parts `keys`.
fn finalize_options(
    first: &Input,
    prov: &Provenance,
    keys: Vec<PartKey>,
) -> Result<FinalizeOptions, CanonError> {
    let info = first.ds.info();
    let mut fo = FinalizeOptions::new(prov.clone(), info.fps);
    fo.robot_type = info.robot_type.clone();
    fo.chunks_size = info.chunks_size;
    fo.data_files_size_in_mb = info.data_files_size_in_mb;
    fo.video_files_size_in_mb = info.video_files_size_in_mb;
    fo.names = info.flat_names(&first.ds.root().join(crate::dataset::layout::INFO_PATH))?;
    fo.names.extend(canon_feature_names(first.action));
    fo.parts = PartSelection::Only(keys);
    Ok(fo)
}

/// The text of `meta/canon.json` of the dataset `out`.
fn canon_meta_json(out: &Path, meta: &CanonMeta) -> Result<Vec<u8>, CanonError> {
    let meta_path = out.join(CANON_META_PATH);
    let text = serde_json::to_string_pretty(meta).map_err(|e| DatasetError::json(&meta_path, e))?;
    Ok(text.into_bytes())
}

/// Reads `meta/canon.json` of a canonical dataset.
pub fn read_canon_meta(root: &Path) -> Result<CanonMeta, CanonError> {
    let p = root.join(CANON_META_PATH);
    let text = std::fs::read_to_string(&p).map_err(|e| DatasetError::io(&p, e))?;
    Ok(serde_json::from_str(&text).map_err(|e| DatasetError::json(&p, e))?)
}

/// Computes and writes the part of input episode `episode` of `d` one row group at a time
/// (issue 12 item 5: an hour-long episode is never held whole); its count of degenerate frames.
fn canon_part(
    estimator: &dyn FrameEstimator,
    d: &Input,
    episode: usize,
    cache: &Cache,
    prov: &Provenance,
    opts: &EpisodeOptions,
) -> Result<u64, CanonError> {
    let ep =
        d.ds.episodes()
            .get(episode)
            .ok_or_else(|| input_err(&d.path, format!("no episode {episode}")))?;
    let task = ep.tasks.first().map(String::as_str).unwrap_or_default();
    let schema = canonical_schema(&*d.ds.schema()?, d.n_points, d.action.dim(), opts.knn)?;
    let rows = rows_per_group(&schema);
    let mut part = PartWriter::create(cache, prov, task, &ep.source, schema)?;
    let mut degenerate = 0;
    for batch in d.ds.episode_batches(episode, rows)? {
        let first = usize::try_from(part.rows()).unwrap_or(usize::MAX);
        let (canon, deg) = canon_batch(estimator, d, &ep.source, &batch?, first, opts)?;
        part.write_group(&canon)?;
        degenerate += deg;
    }
    part.finish()?;
    Ok(degenerate)
}

/// Rows `first..` of an episode (a batch) with the canon columns appended; and its count of
/// degenerate frames.
fn canon_batch(
    estimator: &dyn FrameEstimator,
    d: &Input,
    source: &SourceInfo,
    batch: &RecordBatch,
    first: usize,
    opts: &EpisodeOptions,
) -> Result<(RecordBatch, u64), CanonError> {
    let q = opts.knn;
    let ctx = source.path.as_str();
    let n = d.n_points;
    let a = d.action.dim();
    let points =
        flat_values::<Float32Type>(column(batch, COL_POINTS, ctx)?, COL_POINTS, &[n, 3], ctx)?;
    let state =
        flat_values::<Float32Type>(column(batch, COL_STATE, ctx)?, COL_STATE, &[STATE_DIM], ctx)?;
    let actions =
        flat_values::<Float32Type>(column(batch, COL_ACTION, ctx)?, COL_ACTION, &[a], ctx)?;
    let input = EpisodeInput {
        name: ctx,
        n_points: n,
        action: d.action,
        points,
        state,
        actions,
    };
    let o = canonicalize_rows(estimator, &input, opts, first)?;
    let degenerate = o
        .flags
        .iter()
        .filter(|f| **f & flags::DEGENERATE != 0)
        .count() as u64;
    let schema = canonical_schema(&batch.schema(), n, a, q)?;
    let mut columns: Vec<ArrayRef> = batch.columns().to_vec();
    columns.push(nested::<Float32Type>(o.rotation, &[9])?);
    columns.push(nested::<Float32Type>(o.translation, &[3])?);
    columns.push(nested::<Float32Type>(o.points, &[n, 3])?);
    columns.push(nested::<Float32Type>(o.state, &[STATE_DIM])?);
    columns.push(nested::<Float32Type>(o.action, &[a])?);
    columns.push(nested::<UInt16Type>(o.neighbors, &[n, q])?);
    columns.push(Arc::new(UInt8Array::from(o.flags)));
    let out = RecordBatch::try_new(schema, columns).map_err(|e| DatasetError::arrow(ctx, e))?;
    Ok((out, degenerate))
}

/// Degenerate frames of a part on disk (reads only `canonical.flags`).
fn count_degenerate(path: &Path) -> Result<u64, CanonError> {
    let b = crate::dataset::pq::open(path)?;
    // By root index: `ProjectionMask::columns` splits names at '.', which column names here have.
    let root = b
        .schema()
        .index_of(COL_FLAGS)
        .map_err(|_| DatasetError::column(path.display().to_string(), COL_FLAGS, "missing"))?;
    let mask = ProjectionMask::roots(b.parquet_schema(), [root]);
    let reader = b
        .with_projection(mask)
        .build()
        .map_err(|e| DatasetError::parquet(path, e))?;
    let mut count = 0u64;
    for batch in reader {
        let batch = batch.map_err(|e| DatasetError::arrow(path.display().to_string(), e))?;
        let ctx = path.display().to_string();
        let f = flat_values::<arrow::datatypes::UInt8Type>(
            column(&batch, COL_FLAGS, &ctx)?,
            COL_FLAGS,
            &[],
            &ctx,
        )?;
        count += f.iter().filter(|v| **v & flags::DEGENERATE != 0).count() as u64;
    }
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canon::pca::PcaEstimator;
    use crate::canon::planar::{PlanarPcaEstimator, So2};

    #[test]
    fn descriptor_is_toml_of_the_estimator_as_it_describes_itself() {
        let pca = PcaEstimator::default().describe();
        let text = canon_descriptor(&pca, 10, "abc123").unwrap();
        let v: toml::Value = toml::from_str(&text).unwrap();
        assert_eq!(
            v["canon_format"].as_integer(),
            Some(i64::from(CANON_FORMAT))
        );
        assert_eq!(v["input_config_hash"].as_str(), Some("abc123"));
        assert_eq!(v["knn"].as_integer(), Some(10));
        assert_eq!(v["estimator"]["name"].as_str(), Some("pca"));
        assert!(v["estimator"].get("weights_sha256").is_none());
        let settings = &v["estimator"]["settings"];
        assert_eq!(settings["min_relative_gap"].as_float(), Some(1e-3));
        assert_eq!(settings["min_skewness"].as_float(), Some(1e-3));
        assert_eq!(settings.as_table().map(|t| t.len()), Some(2));
        // No `[canon]` keys the estimator does not read (vn_seed, vn_checkpoint, group).
        assert!(!text.contains("vn_seed") && !text.contains("group"));

        // A wrapper carries what it wraps, weights' hash included.
        let vn_like = Description::new("vn")
            .with_weights("ff00")
            .with("k", 10usize);
        let so2 = Description::new("vn+so2")
            .with("min_horizontal", 0.05)
            .wrapping(vn_like);
        assert_eq!(so2.weights_sha256(), Some("ff00"));
        let w: toml::Value =
            toml::from_str(&canon_descriptor(&so2, 10, "abc123").unwrap()).unwrap();
        assert_eq!(
            w["estimator"]["inner"]["weights_sha256"].as_str(),
            Some("ff00")
        );
        assert_eq!(
            w["estimator"]["inner"]["settings"]["k"].as_integer(),
            Some(10)
        );

        // Anything that changes the rows changes the text (and so the config hash).
        let texts = [
            text.clone(),
            canon_descriptor(&pca, 10, "abc124").unwrap(),
            canon_descriptor(&pca, 9, "abc123").unwrap(),
            canon_descriptor(&PlanarPcaEstimator::default().describe(), 10, "abc123").unwrap(),
            canon_descriptor(
                &So2::new(Box::new(PcaEstimator::default())).describe(),
                10,
                "abc123",
            )
            .unwrap(),
        ];
        for (i, a) in texts.iter().enumerate() {
            for b in &texts[i + 1..] {
                assert_ne!(a, b);
            }
        }
        assert_eq!(canon_descriptor(&pca, 10, "abc123").unwrap(), text);
    }
}
