//! Parts: one input (bag) = one unit of work = one Parquet file
//! `CACHE/parts/<input-sha256[..16]>-<config-hash[..16]>.parquet` (the dataset's cache,
//! [`super::cache`]), holding that input's episode in the stage's full schema (numbering
//! columns still episode-local) and, in its key-value metadata, the task, the input and the
//! provenance. A re-run finds the part and skips the input; a crash loses only the part being
//! written (it is atomic). A part is written and read one row group of [`rows_per_group`] rows
//! at a time, so an hour-long episode never sits in memory whole (issue 12 item 5).

use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use arrow::datatypes::{DataType, Schema, SchemaRef};

use super::cache::Cache;
use super::error::{DatasetError, Result};
use super::frames::{EpisodeRecord, FrameRecord, ingest_rows};
use super::layout::part_file_name;
use super::pq::{self, ParquetFile, RowGroups};
use super::provenance::{
    KEY_CONFIG_HASH, KEY_INPUTS, KEY_STAGE, KEY_TASK, Provenance, SourceInfo, find_key,
};
use super::schema::{IngestShape, check_numbered_columns, ingest_schema};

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

/// Bytes (uncompressed, as Arrow holds them) a row group of a part aims at: K rows of a
/// schema whose rows take B bytes make a row group of K = this / B rows (ARCHITECTURE.md
/// "Long episodes"). 4 MiB: 271 frames of 1024 coloured points, 1,060 of the sample's 256.
pub const ROW_GROUP_BYTES: usize = 4 << 20;

/// Rows per row group for `schema` (at least 1): [`ROW_GROUP_BYTES`] over a row's bytes,
/// counting a variable-width value (a string) as 16 bytes.
pub fn rows_per_group(schema: &Schema) -> usize {
    let row: usize = schema
        .fields()
        .iter()
        .map(|f| {
            let mut t = f.data_type();
            let mut n = 1usize;
            while let DataType::FixedSizeList(item, k) = t {
                n = n.saturating_mul(usize::try_from(*k).unwrap_or(0));
                t = item.data_type();
            }
            n.saturating_mul(t.primitive_width().unwrap_or(16))
        })
        .sum();
    (ROW_GROUP_BYTES / row.max(1)).max(1)
}

/// A part being written, one row group at a time (issue 12 item 5): an episode is never held
/// whole. Atomic: dropped unfinished, it leaves nothing.
pub struct PartWriter {
    file: ParquetFile,
    context: String,
    source_path: String,
}

impl PartWriter {
    /// The part of `source` under `prov` in `cache`, of `schema` (any stage's, with the
    /// numbered columns).
    pub fn create(
        cache: &Cache,
        prov: &Provenance,
        task: &str,
        source: &SourceInfo,
        schema: SchemaRef,
    ) -> Result<PartWriter> {
        let key = PartKey::of(source, prov)?;
        let path = key.path(cache);
        let context = path.display().to_string();
        check_numbered_columns(&context, &schema)?;
        let mut kv = prov.key_values(std::slice::from_ref(source))?;
        kv.push(parquet::file::metadata::KeyValue::new(
            KEY_TASK.to_string(),
            task.to_string(),
        ));
        Ok(PartWriter {
            file: ParquetFile::create(&path, schema, kv)?,
            context,
            source_path: source.path.clone(),
        })
    }

    /// Appends `batch` as one row group.
    pub fn write_group(&mut self, batch: &RecordBatch) -> Result<()> {
        self.file.write(batch)?;
        self.file.end_row_group()
    }

    pub fn rows(&self) -> u64 {
        self.file.rows()
    }

    /// Completes the part (it must have rows) and renames it into place.
    pub fn finish(self) -> Result<PathBuf> {
        if self.file.rows() == 0 {
            return Err(DatasetError::schema(
                self.context,
                format!("the episode of `{}` has no frames", self.source_path),
            ));
        }
        self.file.finish()
    }
}

/// Writes one input's episode (any stage's schema with the numbered columns) as its part, in
/// one row group.
pub fn write_part(
    cache: &Cache,
    prov: &Provenance,
    task: &str,
    source: &SourceInfo,
    batch: &RecordBatch,
) -> Result<PathBuf> {
    let key = PartKey::of(source, prov)?;
    let context = key.path(cache).display().to_string();
    check_numbered_columns(&context, &batch.schema())?;
    if batch.num_rows() == 0 {
        return Err(DatasetError::schema(
            context,
            format!("the episode of `{}` has no frames", source.path),
        ));
    }
    let mut w = PartWriter::create(cache, prov, task, source, batch.schema())?;
    w.write_group(batch)?;
    w.finish()
}

/// An ingest part fed frame by frame: every [`rows_per_group`] frames become a row group.
pub struct IngestPartWriter {
    part: PartWriter,
    shape: IngestShape,
    rate_hz: f64,
    group: usize,
    buffer: Vec<FrameRecord>,
    /// The tick of the last frame written (ticks must increase across row groups too).
    last_tick: Option<u64>,
}

impl IngestPartWriter {
    pub fn create(
        cache: &Cache,
        prov: &Provenance,
        shape: &IngestShape,
        rate_hz: f64,
        task: &str,
        source: &SourceInfo,
    ) -> Result<IngestPartWriter> {
        super::frames::check_rate(rate_hz)?;
        let schema = ingest_schema(shape)?;
        let group = rows_per_group(&schema);
        Ok(IngestPartWriter {
            part: PartWriter::create(cache, prov, task, source, schema)?,
            shape: *shape,
            rate_hz,
            group,
            buffer: Vec::with_capacity(group),
            last_tick: None,
        })
    }

    /// The next frame (in frame order).
    pub fn push(&mut self, frame: FrameRecord) -> Result<()> {
        self.buffer.push(frame);
        if self.buffer.len() >= self.group {
            self.flush()?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let first = self.part.rows();
        let batch = ingest_rows(
            &self.shape,
            self.rate_hz,
            first,
            self.last_tick,
            &self.buffer,
        )?;
        self.part.write_group(&batch)?;
        self.last_tick = self.buffer.last().map(|f| f.tick);
        self.buffer.clear();
        Ok(())
    }

    /// Frames pushed so far.
    pub fn frames(&self) -> u64 {
        self.part.rows() + self.buffer.len() as u64
    }

    /// Writes the last row group and renames the part into place.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.flush()?;
        self.part.finish()
    }
}

/// Writes an ingest episode as its part.
pub fn write_ingest_part(
    cache: &Cache,
    prov: &Provenance,
    shape: &IngestShape,
    rate_hz: f64,
    episode: &EpisodeRecord,
) -> Result<PathBuf> {
    let mut w =
        IngestPartWriter::create(cache, prov, shape, rate_hz, &episode.task, &episode.source)?;
    for f in &episode.frames {
        w.push(f.clone())?;
    }
    w.finish()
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

/// A part's rows, one row group at a time (of the root columns `columns`, all when `None`).
pub fn part_row_groups(info: &PartInfo, columns: Option<&[String]>) -> Result<RowGroups> {
    RowGroups::open(&info.path, columns)
}
