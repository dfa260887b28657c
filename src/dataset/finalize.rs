//! Finalize: the parts of one config -> a LeRobot v3.0 dataset.
//!
//! Episodes are numbered 0..E in the order of their input paths; `index` runs over the whole
//! dataset; `task_index` comes from the task table (tasks in first-seen order of the sorted
//! episodes). Whole episodes go into data files, a new file when the next episode would take
//! the current one past `data_files_size_in_mb` (sizes estimated from the part files, which
//! hold the same columns with the same compression), a new chunk every `chunks_size` files.
//! The episodes table is split the same way, as LeRobot splits it: a new
//! `meta/episodes/chunk-CCC/file-FFF.parquet` when the next row would take the file past the
//! limit (rows estimated by their uncompressed bytes, [`super::tables::episode_row_bytes`]).
//!
//! The new dataset is built in the cache's `finalize.tmp/` and swapped in: the old `meta/` is
//! moved away first and the new `meta/` moved in last, so at every instant `OUT` holds either a
//! complete dataset or no `meta/info.json` at all (never a mix); re-running finalize after a
//! crash rebuilds it from the parts. One finalize at a time per output directory. A stage's
//! own `meta/` files ([`FinalizeOptions::extra_meta`], canon's `meta/canon.json`) are staged
//! with the rest, so they never lag behind `info.json`. Every step of the swap is a crash point
//! ([`super::fault`]).
//!
//! Parts are copied row group by row group (issue 12 item 5): an episode's row groups in its
//! part become its row groups in its data file, renumbered, and its stats are computed in
//! passes over them ([`EpisodeStats`]), so memory does not grow with the episode's length.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Int64Array, RecordBatch};
use arrow::datatypes::{Schema, SchemaRef};

use super::atomic::{
    create_dir_all, remove_dir_all_if_exists, rename_if_exists, sync_dir, write_atomic,
};
use super::cache::Cache;
use super::error::{DatasetError, Result};
use super::fault;
use super::layout::{
    CANOPY_META_PATH, CODEBASE_VERSION, DATA_DIR, DATA_PATH_TEMPLATE, DEFAULT_CHUNKS_SIZE,
    DEFAULT_DATA_FILES_SIZE_IN_MB, DEFAULT_VIDEO_FILES_SIZE_IN_MB, FileId, INFO_PATH, META_DIR,
    STATS_PATH, TASKS_PATH, hash_prefix, is_part_of_config,
};
use super::meta::{CanopyMeta, Info, features_of};
use super::part::{PartInfo, PartKey, part_row_groups, read_part_info};
use super::pq::ParquetFile;
use super::provenance::{CANOPY_VERSION, Provenance, SourceInfo};
use super::schema::{COL_EPISODE_INDEX, COL_INDEX, COL_TASK_INDEX, check_numbered_columns};
use super::stats::{DatasetStats, EpisodeStats};
use super::tables::{EpisodeMeta, episode_row_bytes, write_episodes, write_tasks};

/// Which parts go into the dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PartSelection {
    /// Every part of the config found in the cache.
    AllOfConfig,
    /// Exactly these (the inputs of this run; a missing one is an error). Use this when inputs
    /// may have changed: the part of an input's older content stays on disk as a cache entry.
    Only(Vec<PartKey>),
}

/// What finalize writes besides the rows.
#[derive(Debug, Clone)]
pub struct FinalizeOptions {
    pub provenance: Provenance,
    /// The frame rate (`rate_hz`), `info.json` `fps`.
    pub fps: f64,
    pub robot_type: Option<String>,
    pub chunks_size: u64,
    pub data_files_size_in_mb: u64,
    pub video_files_size_in_mb: u64,
    /// canopy's finer file-size limit in bytes for data and episodes files, in place of
    /// `data_files_size_in_mb` MiB (`info.json` still records `data_files_size_in_mb`, the
    /// limit a LeRobot writer appending to the dataset uses). For small test datasets that
    /// span several files of each kind; `None` in normal use.
    pub file_size_limit_bytes: Option<u64>,
    /// Per-column `names` for `info.json` (others are null).
    pub names: BTreeMap<String, Vec<String>>,
    pub parts: PartSelection,
    /// A stage's own files in `meta/` (path relative to the dataset root, e.g.
    /// `meta/canon.json`, and content): written into the staging `meta/` before `info.json`, so
    /// they appear with the dataset or not at all.
    pub extra_meta: Vec<(PathBuf, Vec<u8>)>,
}

impl FinalizeOptions {
    /// LeRobot's defaults for sizes, every part of the config.
    pub fn new(provenance: Provenance, fps: f64) -> FinalizeOptions {
        FinalizeOptions {
            provenance,
            fps,
            robot_type: None,
            chunks_size: DEFAULT_CHUNKS_SIZE,
            data_files_size_in_mb: DEFAULT_DATA_FILES_SIZE_IN_MB,
            video_files_size_in_mb: DEFAULT_VIDEO_FILES_SIZE_IN_MB,
            file_size_limit_bytes: None,
            names: BTreeMap::new(),
            parts: PartSelection::AllOfConfig,
            extra_meta: Vec::new(),
        }
    }

    fn check(&self) -> Result<()> {
        super::frames::check_rate(self.fps)?;
        for (key, v) in [
            ("chunks_size", self.chunks_size),
            ("data_files_size_in_mb", self.data_files_size_in_mb),
            ("video_files_size_in_mb", self.video_files_size_in_mb),
        ] {
            if v == 0 {
                return Err(DatasetError::Option {
                    key,
                    reason: "must be at least 1".into(),
                });
            }
        }
        let own = [INFO_PATH, STATS_PATH, TASKS_PATH, CANOPY_META_PATH];
        for (rel, _) in &self.extra_meta {
            let ok = rel.is_relative()
                && rel.starts_with(META_DIR)
                && rel.components().count() == 2
                && !own.iter().any(|p| rel == Path::new(p));
            if !ok {
                return Err(DatasetError::Option {
                    key: "extra_meta",
                    reason: format!(
                        "{}: a stage's own file must be directly in `{META_DIR}/` and not one \
                         finalize writes",
                        rel.display()
                    ),
                });
            }
        }
        if self.file_size_limit_bytes == Some(0) {
            return Err(DatasetError::Option {
                key: "file_size_limit_bytes",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }

    /// The size past which a data or episodes file is not grown, in bytes.
    fn limit_bytes(&self) -> Result<u64> {
        match self.file_size_limit_bytes {
            Some(b) => Ok(b),
            None => self
                .data_files_size_in_mb
                .checked_mul(1024 * 1024)
                .ok_or_else(|| DatasetError::Option {
                    key: "data_files_size_in_mb",
                    reason: "too large".into(),
                }),
        }
    }
}

/// What finalize wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct FinalizeSummary {
    pub episodes: u64,
    pub frames: u64,
    pub tasks: u64,
    /// Data files, relative to the dataset root, in order.
    pub data_files: Vec<PathBuf>,
    /// Episodes files, relative to the dataset root, in order.
    pub episodes_files: Vec<PathBuf>,
}

/// Assigns whole episodes (estimated sizes in bytes) to data files: a new file when adding an
/// episode would take a non-empty file past `limit_bytes`.
pub fn plan_files(sizes: &[u64], limit_bytes: u64, chunks_size: u64) -> Result<Vec<FileId>> {
    let mut out = Vec::with_capacity(sizes.len());
    let mut id = FileId::FIRST;
    let mut current: u64 = 0;
    for (i, &s) in sizes.iter().enumerate() {
        if i > 0 && current.saturating_add(s) > limit_bytes {
            id = id.next(chunks_size)?;
            current = 0;
        }
        current = current.saturating_add(s);
        out.push(id);
    }
    Ok(out)
}

/// Builds the dataset in `out` from its parts in `cache`.
pub fn finalize(out: &Path, cache: &Cache, opts: &FinalizeOptions) -> Result<FinalizeSummary> {
    opts.check()?;
    let parts = select_parts(cache, opts)?;
    let schema = common_schema(&parts)?;

    // Task table in first-seen order of the sorted episodes.
    let mut tasks: Vec<String> = Vec::new();
    let mut task_of = Vec::with_capacity(parts.len());
    for p in &parts {
        let t = match tasks.iter().position(|t| *t == p.task) {
            Some(t) => t,
            None => {
                tasks.push(p.task.clone());
                tasks.len() - 1
            }
        };
        task_of.push(t);
    }

    let limit = opts.limit_bytes()?;
    let sizes: Vec<u64> = parts.iter().map(|p| p.file_size).collect();
    let plan = plan_files(&sizes, limit, opts.chunks_size)?;

    let staging = cache.staging_dir();
    remove_dir_all_if_exists(&staging)?;
    create_dir_all(&staging)?;

    let mut episodes: Vec<EpisodeMeta> = Vec::with_capacity(parts.len());
    let mut ep_stats: Vec<DatasetStats> = Vec::with_capacity(parts.len());
    let mut total = DatasetStats::default();
    let mut data_files: Vec<PathBuf> = Vec::new();
    let mut writer: Option<(FileId, ParquetFile)> = None;
    let mut next_index: u64 = 0;

    for (e, (part, (&file_id, &task))) in parts.iter().zip(plan.iter().zip(&task_of)).enumerate() {
        let e64 = e as u64;
        if writer.as_ref().map(|(id, _)| *id) != Some(file_id) {
            if let Some((_, w)) = writer.take() {
                w.finish()?;
            }
            let inputs: Vec<SourceInfo> = parts
                .iter()
                .zip(&plan)
                .filter(|(_, id)| **id == file_id)
                .map(|(p, _)| p.source.clone())
                .collect();
            let rel = file_id.data_path();
            let kv = opts.provenance.key_values(&inputs)?;
            writer = Some((
                file_id,
                ParquetFile::create(&staging.join(&rel), schema.clone(), kv)?,
            ));
            data_files.push(rel);
        }
        let length = part.num_rows;
        let to = next_index
            .checked_add(length)
            .ok_or_else(|| DatasetError::schema("finalize", "global frame index overflows"))?;
        let context = format!("episode {e} ({})", part.source.path);
        let numbering = Numbering {
            first_index: next_index,
            episode: e64,
            task: task as u64,
        };
        // Row group by row group (issue 12 item 5): each goes to the data file as it is read
        // and into the stats' first pass; later passes re-read only the columns they need.
        let mut stats = EpisodeStats::new(&schema, length, &context)?;
        let mut read = 0u64;
        for batch in part_row_groups(part, None)? {
            let batch = batch?;
            let numbered = renumber(&schema, &batch, &numbering, read, part)?;
            stats.add(&numbered)?;
            if let Some((_, w)) = writer.as_mut() {
                w.write(&numbered)?;
                w.end_row_group()?;
            }
            read += batch.num_rows() as u64;
        }
        if read != length {
            return Err(DatasetError::schema(
                part.path.display().to_string(),
                format!("{read} rows read, footer says {length}"),
            ));
        }
        let mut columns = stats.end_pass()?;
        while !columns.is_empty() {
            let mut at = 0u64;
            for batch in part_row_groups(part, Some(&columns))? {
                let batch = batch?;
                let numbered = renumber(&batch.schema(), &batch, &numbering, at, part)?;
                stats.add(&numbered)?;
                at += batch.num_rows() as u64;
            }
            columns = stats.end_pass()?;
        }
        let s = stats.finish();
        total.merge(&s)?;
        ep_stats.push(s);
        episodes.push(EpisodeMeta {
            episode_index: e64,
            tasks: vec![part.task.clone()],
            length,
            data_file: file_id,
            dataset_from_index: next_index,
            dataset_to_index: to,
            source: part.source.clone(),
        });
        next_index = to;
    }
    if let Some((_, w)) = writer.take() {
        w.finish()?;
    }

    let n_episodes = episodes.len() as u64;
    let info = Info {
        codebase_version: CODEBASE_VERSION.to_string(),
        robot_type: opts.robot_type.clone(),
        total_episodes: n_episodes,
        total_frames: next_index,
        total_tasks: tasks.len() as u64,
        chunks_size: opts.chunks_size,
        data_files_size_in_mb: opts.data_files_size_in_mb,
        video_files_size_in_mb: opts.video_files_size_in_mb,
        fps: opts.fps,
        splits: BTreeMap::from([("train".to_string(), format!("0:{n_episodes}"))]),
        data_path: DATA_PATH_TEMPLATE.to_string(),
        video_path: None,
        features: features_of(&schema, &opts.names)?,
    };
    let canopy = CanopyMeta {
        canopy_version: CANOPY_VERSION.to_string(),
        stage: opts.provenance.stage.clone(),
        config_hash: opts.provenance.config_hash(),
        config: opts.provenance.config_text.clone(),
        inputs: parts.iter().map(|p| p.source.clone()).collect(),
    };
    write_tasks(&staging.join(TASKS_PATH), &tasks)?;
    let episodes_files = write_episodes_files(&staging, &episodes, &ep_stats, limit, opts)?;
    write_json(&staging.join(STATS_PATH), &total)?;
    write_json(&staging.join(CANOPY_META_PATH), &canopy)?;
    for (rel, bytes) in &opts.extra_meta {
        write_atomic(&staging.join(rel), bytes)?;
    }
    // info.json last: inside staging too, a complete meta/ is one with info.json.
    write_atomic(&staging.join(INFO_PATH), info.to_json_text()?.as_bytes())?;

    swap_in(out, &staging, &cache.trash_dir())?;
    Ok(FinalizeSummary {
        episodes: n_episodes,
        frames: next_index,
        tasks: tasks.len() as u64,
        data_files,
        episodes_files,
    })
}

/// Writes the episodes table into `staging`, split by size as the data files are.
fn write_episodes_files(
    staging: &Path,
    episodes: &[EpisodeMeta],
    stats: &[DatasetStats],
    limit: u64,
    opts: &FinalizeOptions,
) -> Result<Vec<PathBuf>> {
    let sizes: Vec<u64> = episodes
        .iter()
        .zip(stats)
        .map(|(e, s)| episode_row_bytes(e, s))
        .collect();
    let plan = plan_files(&sizes, limit, opts.chunks_size)?;
    let mut files = Vec::new();
    let mut start = 0;
    while start < episodes.len() {
        let id = plan.get(start).copied().unwrap_or_default();
        let run = plan.get(start..).unwrap_or_default();
        let end = start + run.iter().take_while(|p| **p == id).count().max(1);
        let rel = id.episodes_path();
        write_episodes(
            &staging.join(&rel),
            id,
            episodes.get(start..end).unwrap_or_default(),
            stats.get(start..end).unwrap_or_default(),
        )?;
        files.push(rel);
        start = end;
    }
    Ok(files)
}

fn write_json<T: serde::Serialize>(path: &Path, v: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(v).map_err(|e| DatasetError::json(path, e))?;
    write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// The parts of this config, sorted by input path; two parts of one path are an error.
fn select_parts(cache: &Cache, opts: &FinalizeOptions) -> Result<Vec<PartInfo>> {
    let config_hash = opts.provenance.config_hash();
    let config16 = hash_prefix("config_hash", &config_hash)?;
    let dir = cache.parts_dir();
    let mut paths: Vec<PathBuf> = Vec::new();
    match &opts.parts {
        PartSelection::AllOfConfig => {
            let rd = match std::fs::read_dir(&dir) {
                Ok(rd) => rd,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    return Err(DatasetError::NoParts { dir, config_hash });
                }
                Err(e) => return Err(DatasetError::io(&dir, e)),
            };
            for entry in rd {
                let entry = entry.map_err(|e| DatasetError::io(&dir, e))?;
                let name = entry.file_name().to_string_lossy().into_owned();
                // Temporary files (`.NAME.tmp`) and other configs' parts are not ours.
                if is_part_of_config(&name, config16) {
                    paths.push(entry.path());
                }
            }
        }
        PartSelection::Only(keys) => {
            let mut keys = keys.clone();
            keys.sort();
            keys.dedup();
            for k in keys {
                if k.config_hash() != config_hash {
                    return Err(DatasetError::Option {
                        key: "parts",
                        reason: format!("part {} is of another config", k.file_name()),
                    });
                }
                let p = k.path(cache);
                if !p.try_exists().map_err(|e| DatasetError::io(&p, e))? {
                    return Err(DatasetError::MissingPart { path: p });
                }
                paths.push(p);
            }
        }
    }
    let mut parts = Vec::with_capacity(paths.len());
    for p in paths {
        let info = read_part_info(&p)?;
        if info.config_hash != config_hash {
            return Err(DatasetError::metadata(
                &p,
                super::provenance::KEY_CONFIG_HASH,
                format!("{} is not this config's {config_hash}", info.config_hash),
            ));
        }
        if info.stage != opts.provenance.stage {
            return Err(DatasetError::metadata(
                &p,
                super::provenance::KEY_STAGE,
                format!("`{}`, finalizing `{}`", info.stage, opts.provenance.stage),
            ));
        }
        parts.push(info);
    }
    if parts.is_empty() {
        return Err(DatasetError::NoParts { dir, config_hash });
    }
    parts.sort_by(|a, b| a.source.cmp(&b.source));
    for w in parts.windows(2) {
        if let [a, b] = w
            && a.source.path == b.source.path
        {
            return Err(DatasetError::DuplicateSource {
                source_path: a.source.path.clone(),
                first: a.path.clone(),
                second: b.path.clone(),
            });
        }
    }
    Ok(parts)
}

/// The parts' common schema, without the per-file metadata the reader attaches.
fn common_schema(parts: &[PartInfo]) -> Result<SchemaRef> {
    let first = parts
        .first()
        .ok_or_else(|| DatasetError::schema("finalize", "no parts"))?;
    let schema = Arc::new(Schema::new(first.schema.fields().clone()));
    check_numbered_columns(&first.path.display().to_string(), &schema)?;
    for p in parts {
        if p.schema.fields() != schema.fields() {
            return Err(DatasetError::schema(
                p.path.display().to_string(),
                format!("columns differ from those of {}", first.path.display()),
            ));
        }
    }
    Ok(schema)
}

/// Where an episode sits in the dataset.
struct Numbering {
    first_index: u64,
    episode: u64,
    task: u64,
}

/// Rows `row..` of a part (a row group, of some or all of its columns, `schema`'s fields) with
/// the dataset's numbering.
fn renumber(
    schema: &SchemaRef,
    batch: &RecordBatch,
    numbering: &Numbering,
    row: u64,
    part: &PartInfo,
) -> Result<RecordBatch> {
    let rows = batch.num_rows();
    let as_i64 = |v: u64| {
        i64::try_from(v).map_err(|_| DatasetError::schema("finalize", "numbering exceeds int64"))
    };
    let first = as_i64(numbering.first_index.saturating_add(row))?;
    let index: Vec<i64> = (0..rows as i64).map(|i| first.saturating_add(i)).collect();
    let mut columns: Vec<ArrayRef> = Vec::with_capacity(batch.num_columns());
    for (field, col) in schema.fields().iter().zip(batch.columns()) {
        let c: ArrayRef = match field.name().as_str() {
            COL_INDEX => Arc::new(Int64Array::from(index.clone())),
            COL_EPISODE_INDEX => Arc::new(Int64Array::from(vec![as_i64(numbering.episode)?; rows])),
            COL_TASK_INDEX => Arc::new(Int64Array::from(vec![as_i64(numbering.task)?; rows])),
            _ => col.clone(),
        };
        columns.push(c);
    }
    RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| DatasetError::arrow(part.path.display().to_string(), e))
}

/// Replaces `out/data` and `out/meta` by the staged ones (see the module comment); the old
/// ones go to `trash` (in the cache, on the same filesystem) and are deleted.
fn swap_in(out: &Path, staging: &Path, trash: &Path) -> Result<()> {
    remove_dir_all_if_exists(trash)?;
    create_dir_all(trash)?;
    rename_if_exists(&out.join(META_DIR), &trash.join(META_DIR))?;
    fault::point(fault::SWAP_META_OUT);
    rename_if_exists(&out.join(DATA_DIR), &trash.join(DATA_DIR))?;
    fault::point(fault::SWAP_DATA_OUT);
    sync_dir(out)?;
    let data = staging.join(DATA_DIR);
    create_dir_all(&data)?;
    std::fs::rename(&data, out.join(DATA_DIR)).map_err(|e| DatasetError::io(&data, e))?;
    fault::point(fault::SWAP_DATA_IN);
    let meta = staging.join(META_DIR);
    std::fs::rename(&meta, out.join(META_DIR)).map_err(|e| DatasetError::io(&meta, e))?;
    fault::point(fault::SWAP_META_IN);
    sync_dir(out)?;
    remove_dir_all_if_exists(trash)?;
    fault::point(fault::SWAP_TRASH_REMOVED);
    remove_dir_all_if_exists(staging)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plan_splits_by_size_and_keeps_oversized_episodes_whole() {
        let ids = |v: &[FileId]| v.iter().map(|f| (f.chunk, f.file)).collect::<Vec<_>>();
        // limit 100: [60, 30] fit, 20 would make 110 -> new file; 150 alone; 10 after it -> new.
        let p = plan_files(&[60, 30, 20, 150, 10], 100, 1000).unwrap();
        assert_eq!(ids(&p), vec![(0, 0), (0, 0), (0, 1), (0, 2), (0, 3)]);
        // chunks of 2 files.
        let p = plan_files(&[60, 60, 60, 60, 60], 100, 2).unwrap();
        assert_eq!(ids(&p), vec![(0, 0), (0, 1), (1, 0), (1, 1), (2, 0)]);
        // exactly at the limit stays in the file.
        let p = plan_files(&[50, 50, 1], 100, 1000).unwrap();
        assert_eq!(ids(&p), vec![(0, 0), (0, 0), (0, 1)]);
        assert!(plan_files(&[], 100, 1000).unwrap().is_empty());
    }
}
