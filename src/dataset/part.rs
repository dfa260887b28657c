//! Parts: one input (bag) = one unit of work = one Parquet file
//! `CACHE/parts/<input-sha256[..16]>-<config-hash[..16]>.parquet` (the dataset's cache,
//! [`super::cache`]), holding that input's episode in the stage's full schema (numbering
//! columns still episode-local) and, in its key-value metadata, the task, the input and the
//! provenance. A re-run finds the part and skips the input; a crash loses only the part being
//! written (it is atomic).

use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use arrow::datatypes::SchemaRef;

use super::cache::Cache;
use super::error::{DatasetError, Result};
use super::frames::{EpisodeRecord, ingest_batch};
use super::layout::part_file_name;
use super::pq;
use super::provenance::{
    KEY_CONFIG_HASH, KEY_INPUTS, KEY_STAGE, KEY_TASK, Provenance, SourceInfo, find_key,
};
use super::schema::{IngestShape, check_numbered_columns};

/// The identity of a part: the input's content hash and the config hash.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct PartKey {
    input_sha256: String,
    config_hash: String,
}

impl PartKey {
    /// Both hashes lowercase hex, at least 16 digits.
    pub fn new(input_sha256: &str, config_hash: &str) -> Result<PartKey> {
        part_file_name(input_sha256, config_hash)?;
        Ok(PartKey {
            input_sha256: input_sha256.to_string(),
            config_hash: config_hash.to_string(),
        })
    }

    /// The part of `source` under `prov`'s config.
    pub fn of(source: &SourceInfo, prov: &Provenance) -> Result<PartKey> {
        PartKey::new(&source.sha256, &prov.config_hash())
    }

    pub fn input_sha256(&self) -> &str {
        &self.input_sha256
    }

    pub fn config_hash(&self) -> &str {
        &self.config_hash
    }

    /// `<input[..16]>-<config[..16]>.parquet`.
    pub fn file_name(&self) -> String {
        // Checked in `new`.
        part_file_name(&self.input_sha256, &self.config_hash).unwrap_or_default()
    }

    /// The part's path in `cache`.
    pub fn path(&self, cache: &Cache) -> PathBuf {
        cache.parts_dir().join(self.file_name())
    }
}

/// Whether the part is already on disk (complete: parts only appear by atomic rename).
pub fn part_exists(cache: &Cache, key: &PartKey) -> Result<bool> {
    let p = key.path(cache);
    p.try_exists().map_err(|e| DatasetError::io(&p, e))
}

/// Writes one input's episode (any stage's schema with the numbered columns) as its part.
pub fn write_part(
    cache: &Cache,
    prov: &Provenance,
    task: &str,
    source: &SourceInfo,
    batch: &RecordBatch,
) -> Result<PathBuf> {
    let key = PartKey::of(source, prov)?;
    let path = key.path(cache);
    let context = path.display().to_string();
    check_numbered_columns(&context, &batch.schema())?;
    if batch.num_rows() == 0 {
        return Err(DatasetError::schema(
            context,
            format!("the episode of `{}` has no frames", source.path),
        ));
    }
    let mut kv = prov.key_values(std::slice::from_ref(source))?;
    kv.push(parquet::file::metadata::KeyValue::new(
        KEY_TASK.to_string(),
        task.to_string(),
    ));
    pq::write_file(&path, batch.schema(), std::slice::from_ref(batch), kv)
}

/// Writes an ingest episode as its part.
pub fn write_ingest_part(
    cache: &Cache,
    prov: &Provenance,
    shape: &IngestShape,
    rate_hz: f64,
    episode: &EpisodeRecord,
) -> Result<PathBuf> {
    let batch = ingest_batch(shape, rate_hz, &episode.frames)?;
    write_part(cache, prov, &episode.task, &episode.source, &batch)
}

/// What finalize needs to know about a part without reading its rows.
#[derive(Debug, Clone)]
pub struct PartInfo {
    pub path: PathBuf,
    pub source: SourceInfo,
    pub task: String,
    pub stage: String,
    pub config_hash: String,
    pub schema: SchemaRef,
    pub num_rows: u64,
    pub file_size: u64,
}

/// Reads a part's footer: its metadata, schema and row count.
pub fn read_part_info(path: &Path) -> Result<PartInfo> {
    let (meta, schema) = pq::read_metadata(path)?;
    let kv = meta.file_metadata().key_value_metadata();
    let get = |key: &str| {
        find_key(kv, key)
            .map(str::to_string)
            .ok_or_else(|| DatasetError::metadata(path, key, "missing"))
    };
    let inputs: Vec<SourceInfo> = serde_json::from_str(&get(KEY_INPUTS)?)
        .map_err(|e| DatasetError::metadata(path, KEY_INPUTS, e.to_string()))?;
    let source = match <[SourceInfo; 1]>::try_from(inputs) {
        Ok([s]) => s,
        Err(v) => {
            return Err(DatasetError::metadata(
                path,
                KEY_INPUTS,
                format!("a part has one input, this one {}", v.len()),
            ));
        }
    };
    let num_rows = u64::try_from(meta.file_metadata().num_rows())
        .map_err(|_| DatasetError::metadata(path, "num_rows", "negative"))?;
    let file_size = std::fs::metadata(path)
        .map_err(|e| DatasetError::io(path, e))?
        .len();
    Ok(PartInfo {
        path: path.to_path_buf(),
        source,
        task: get(KEY_TASK)?,
        stage: get(KEY_STAGE)?,
        config_hash: get(KEY_CONFIG_HASH)?,
        schema,
        num_rows,
        file_size,
    })
}

/// Reads a part's episode.
pub fn read_part_batch(info: &PartInfo) -> Result<RecordBatch> {
    let batch = pq::read_batch(&info.path, None)?;
    if batch.num_rows() as u64 != info.num_rows {
        return Err(DatasetError::schema(
            info.path.display().to_string(),
            format!(
                "{} rows read, footer says {}",
                batch.num_rows(),
                info.num_rows
            ),
        ));
    }
    Ok(batch)
}
