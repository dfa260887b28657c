//! Parquet files written atomically (zstd, key-value metadata) and read back whole or by
//! row groups ([`RowGroups`]).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::RecordBatch;
use arrow::datatypes::{Schema, SchemaRef};
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::arrow::{ArrowSchemaConverter, ArrowWriter, ProjectionMask};
use parquet::basic::{Compression, Encoding, Type as PhysicalType, ZstdLevel};
use parquet::file::metadata::{KeyValue, ParquetMetaData};
use parquet::file::properties::WriterProperties;

use super::atomic::AtomicFile;
use super::error::{DatasetError, Result};

/// zstd level of every file canopy writes (zstd's own default).
const ZSTD_LEVEL: i32 = 3;

/// Writer properties: zstd, the given key-value metadata, no dictionaries, and float columns
/// byte-stream-split. Measured on 1024-point clouds (24 episodes x 150 frames): dictionary
/// pages cost 19% more bytes than plain on point coordinates (they never repeat) and make the
/// writer 1.6x slower; splitting float bytes saves another 7% under zstd, more on real,
/// smoother clouds. pyarrow, polars and duckdb read both encodings.
pub fn writer_properties(kv: Vec<KeyValue>, schema: &Schema) -> Result<WriterProperties> {
    let level =
        ZstdLevel::try_new(ZSTD_LEVEL).map_err(|e| DatasetError::parquet("zstd level", e))?;
    let mut b = WriterProperties::builder()
        .set_compression(Compression::ZSTD(level))
        .set_key_value_metadata(Some(kv))
        .set_dictionary_enabled(false);
    let descr = ArrowSchemaConverter::new()
        .convert(schema)
        .map_err(|e| DatasetError::parquet("arrow schema", e))?;
    for c in descr.columns() {
        if matches!(
            c.physical_type(),
            PhysicalType::FLOAT | PhysicalType::DOUBLE
        ) {
            b = b.set_column_encoding(c.path().clone(), Encoding::BYTE_STREAM_SPLIT);
        }
    }
    Ok(b.build())
}

/// A Parquet file being written under a temporary name.
pub struct ParquetFile {
    atomic: AtomicFile,
    writer: ArrowWriter<File>,
    rows: u64,
}

impl ParquetFile {
    pub fn create(target: &Path, schema: SchemaRef, kv: Vec<KeyValue>) -> Result<ParquetFile> {
        let mut atomic = AtomicFile::create(target)?;
        let temp = atomic.temp_path().to_path_buf();
        // The writer owns a second handle of the temporary file; `finish` fsyncs and renames
        // through the first.
        let handle = atomic
            .file_mut()?
            .try_clone()
            .map_err(|e| DatasetError::io(&temp, e))?;
        let props = writer_properties(kv, &schema)?;
        let writer = ArrowWriter::try_new(handle, schema, Some(props))
            .map_err(|e| DatasetError::parquet(&temp, e))?;
        Ok(ParquetFile {
            atomic,
            writer,
            rows: 0,
        })
    }

    /// Appends a batch (buffered into the current row group).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        self.writer
            .write(batch)
            .map_err(|e| DatasetError::parquet(self.atomic.temp_path(), e))?;
        self.rows = self.rows.saturating_add(batch.num_rows() as u64);
        Ok(())
    }

    /// Closes the current row group (canopy ends one after every episode, so an episode can be
    /// read back by its row groups alone).
    pub fn end_row_group(&mut self) -> Result<()> {
        self.writer
            .flush()
            .map_err(|e| DatasetError::parquet(self.atomic.temp_path(), e))
    }

    /// Bytes written so far (exact after [`ParquetFile::end_row_group`]).
    pub fn bytes_written(&self) -> u64 {
        self.writer.bytes_written() as u64
    }

    pub fn rows(&self) -> u64 {
        self.rows
    }

    pub fn target(&self) -> &Path {
        self.atomic.target()
    }

    /// Writes the footer, fsyncs and renames into place.
    pub fn finish(self) -> Result<PathBuf> {
        let ParquetFile { atomic, writer, .. } = self;
        writer
            .close()
            .map_err(|e| DatasetError::parquet(atomic.temp_path(), e))?;
        atomic.commit()
    }
}

/// Writes `batches` as one Parquet file, one row group per batch.
pub fn write_file(
    target: &Path,
    schema: SchemaRef,
    batches: &[RecordBatch],
    kv: Vec<KeyValue>,
) -> Result<PathBuf> {
    let mut f = ParquetFile::create(target, schema, kv)?;
    for b in batches {
        f.write(b)?;
        f.end_row_group()?;
    }
    f.finish()
}

/// Opens a Parquet file for reading.
pub fn open(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| DatasetError::parquet(path, e))
}

/// The footer metadata and Arrow schema of a Parquet file.
pub fn read_metadata(path: &Path) -> Result<(Arc<ParquetMetaData>, SchemaRef)> {
    let b = open(path)?;
    Ok((b.metadata().clone(), b.schema().clone()))
}

/// Reads the given row groups (all when `None`) into one batch.
pub fn read_batch(path: &Path, row_groups: Option<Vec<usize>>) -> Result<RecordBatch> {
    let b = open(path)?;
    let schema = b.schema().clone();
    let meta = b.metadata().clone();
    let groups = row_groups.unwrap_or_else(|| (0..meta.num_row_groups()).collect());
    if let Some(&g) = groups.iter().find(|&&g| g >= meta.num_row_groups()) {
        return Err(DatasetError::schema(
            path.display().to_string(),
            format!("row group {g} of {}", meta.num_row_groups()),
        ));
    }
    let rows: i64 = groups
        .iter()
        .filter_map(|&g| meta.row_groups().get(g).map(|rg| rg.num_rows()))
        .sum();
    let batch_size = usize::try_from(rows).unwrap_or(1).max(1);
    let reader = b
        .with_row_groups(groups)
        .with_batch_size(batch_size)
        .build()
        .map_err(|e| DatasetError::parquet(path, e))?;
    let mut batches = Vec::new();
    for batch in reader {
        batches.push(batch.map_err(|e| DatasetError::arrow(path.display().to_string(), e))?);
    }
    arrow::compute::concat_batches(&schema, &batches)
        .map_err(|e| DatasetError::arrow(path.display().to_string(), e))
}

/// A Parquet file read one row group at a time (issue 12 item 5: a part or an episode is never
/// held whole): each item is one row group's rows, of the chosen root columns.
pub struct RowGroups {
    path: PathBuf,
    file: File,
    meta: ArrowReaderMetadata,
    mask: ProjectionMask,
    next: usize,
}

impl RowGroups {
    /// Every row group of `path`, of the root columns named `columns` (all when `None`; by
    /// root index, since `ProjectionMask::columns` splits names at '.', which canopy's have).
    pub fn open(path: &Path, columns: Option<&[String]>) -> Result<RowGroups> {
        let file = File::open(path).map_err(|e| DatasetError::io(path, e))?;
        let meta = ArrowReaderMetadata::load(&file, ArrowReaderOptions::new())
            .map_err(|e| DatasetError::parquet(path, e))?;
        let mask = match columns {
            None => ProjectionMask::all(),
            Some(names) => {
                let schema = meta.schema();
                let roots = names
                    .iter()
                    .map(|n| {
                        schema.index_of(n).map_err(|_| {
                            DatasetError::schema(
                                path.display().to_string(),
                                format!("no column `{n}`"),
                            )
                        })
                    })
                    .collect::<Result<Vec<usize>>>()?;
                ProjectionMask::roots(meta.parquet_schema(), roots)
            }
        };
        Ok(RowGroups {
            path: path.to_path_buf(),
            file,
            meta,
            mask,
            next: 0,
        })
    }

    /// The file's footer.
    pub fn metadata(&self) -> &Arc<ParquetMetaData> {
        self.meta.metadata()
    }

    fn read_group(&self, g: usize) -> Result<RecordBatch> {
        let rows = self
            .meta
            .metadata()
            .row_groups()
            .get(g)
            .map_or(0, |rg| rg.num_rows());
        let handle = self
            .file
            .try_clone()
            .map_err(|e| DatasetError::io(&self.path, e))?;
        let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(handle, self.meta.clone())
            .with_row_groups(vec![g])
            .with_projection(self.mask.clone())
            .with_batch_size(usize::try_from(rows).unwrap_or(1).max(1))
            .build()
            .map_err(|e| DatasetError::parquet(&self.path, e))?;
        let ctx = self.path.display().to_string();
        let mut batches = Vec::new();
        for b in reader {
            batches.push(b.map_err(|e| DatasetError::arrow(&ctx, e))?);
        }
        match batches.len() {
            1 => batches
                .pop()
                .ok_or_else(|| DatasetError::schema(&ctx, "no batch")),
            _ => {
                let schema = match batches.first() {
                    Some(b) => b.schema(),
                    None => Arc::new(Schema::empty()),
                };
                arrow::compute::concat_batches(&schema, &batches)
                    .map_err(|e| DatasetError::arrow(&ctx, e))
            }
        }
    }
}

impl Iterator for RowGroups {
    type Item = Result<RecordBatch>;

    fn next(&mut self) -> Option<Result<RecordBatch>> {
        if self.next >= self.meta.metadata().num_row_groups() {
            return None;
        }
        let g = self.next;
        self.next += 1;
        Some(self.read_group(g))
    }
}
