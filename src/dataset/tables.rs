//! The two metadata tables: `meta/tasks.parquet` and the episodes table, split over
//! `meta/episodes/chunk-CCC/file-FFF.parquet` files as the data is (see [`super::finalize`]).

use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, AsArray, Float64Array, Int64Array, ListArray, RecordBatch, StringArray,
};
use arrow::buffer::OffsetBuffer;
use arrow::datatypes::{DataType, Field, Int64Type, Schema};

use super::error::{DatasetError, Result};
use super::frames::column;
use super::layout::FileId;
use super::pq;
use super::provenance::{CANOPY_VERSION, SourceInfo};
use super::schema::{COL_EPISODE_INDEX, COL_TASK_INDEX, item_field};
use super::stats::{DatasetStats, Extremes, FeatureStats, QUANTILES};

pub const COL_TASK: &str = "task";
pub const COL_TASKS: &str = "tasks";
pub const COL_LENGTH: &str = "length";
pub const COL_DATA_CHUNK: &str = "data/chunk_index";
pub const COL_DATA_FILE: &str = "data/file_index";
pub const COL_FROM: &str = "dataset_from_index";
pub const COL_TO: &str = "dataset_to_index";
pub const COL_META_CHUNK: &str = "meta/episodes/chunk_index";
pub const COL_META_FILE: &str = "meta/episodes/file_index";
pub const COL_SOURCE_PATH: &str = "canopy/source_path";
pub const COL_SOURCE_SHA256: &str = "canopy/source_sha256";
pub const COL_SOURCE_SIZE: &str = "canopy/source_size_bytes";

/// One row of the episodes table.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    pub episode_index: u64,
    pub tasks: Vec<String>,
    pub length: u64,
    pub data_file: FileId,
    /// Global `index` of the first frame.
    pub dataset_from_index: u64,
    /// One past the global `index` of the last frame.
    pub dataset_to_index: u64,
    pub source: SourceInfo,
}

fn i64_of(v: u64, what: &str) -> Result<i64> {
    i64::try_from(v)
        .map_err(|_| DatasetError::schema("episodes table", format!("{what} {v} exceeds int64")))
}

fn list_of(values: ArrayRef, lengths: impl IntoIterator<Item = usize>) -> Result<ArrayRef> {
    let item = item_field(values.data_type().clone());
    let offsets = OffsetBuffer::<i32>::from_lengths(lengths);
    Ok(Arc::new(
        ListArray::try_new(item, offsets, values, None)
            .map_err(|e| DatasetError::arrow("list column", e))?,
    ))
}

fn list_type(dt: DataType) -> DataType {
    DataType::List(item_field(dt))
}

/// Writes `meta/tasks.parquet`: `task_index` int64, `task` string, with the pandas metadata
/// that makes `pandas.read_parquet` index the table by `task` (as LeRobot's `load_tasks` wants).
pub fn write_tasks(path: &Path, tasks: &[String]) -> Result<()> {
    let idx: Vec<i64> = (0..tasks.len() as i64).collect();
    let pandas = serde_json::json!({
        "index_columns": [COL_TASK],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": COL_TASK_INDEX, "field_name": COL_TASK_INDEX, "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": COL_TASK, "field_name": COL_TASK, "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null},
        ],
        "creator": {"library": "canopy", "version": CANOPY_VERSION},
        "pandas_version": "2.2.0",
    });
    // pyarrow takes the pandas metadata from the embedded Arrow schema (`ARROW:schema`), so it
    // goes into the schema's metadata, not only the file's key-value list.
    let schema = Arc::new(
        Schema::new(vec![
            Field::new(COL_TASK_INDEX, DataType::Int64, false),
            Field::new(COL_TASK, DataType::Utf8, false),
        ])
        .with_metadata(std::collections::HashMap::from([(
            "pandas".to_string(),
            pandas.to_string(),
        )])),
    );
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(Int64Array::from(idx)),
            Arc::new(StringArray::from_iter_values(tasks)),
        ],
    )
    .map_err(|e| DatasetError::arrow("tasks table", e))?;
    pq::write_file(path, schema, &[batch], vec![])?;
    Ok(())
}

/// Reads `meta/tasks.parquet` into the task list (position = `task_index`).
pub fn read_tasks(path: &Path) -> Result<Vec<String>> {
    let batch = pq::read_batch(path, None)?;
    let ctx = path.display().to_string();
    let idx = column(&batch, COL_TASK_INDEX, &ctx)?
        .as_primitive_opt::<Int64Type>()
        .ok_or_else(|| DatasetError::column(&ctx, COL_TASK_INDEX, "not int64"))?;
    let task = column(&batch, COL_TASK, &ctx)?
        .as_string_opt::<i32>()
        .ok_or_else(|| DatasetError::column(&ctx, COL_TASK, "not a string column"))?;
    let mut out = vec![None; batch.num_rows()];
    for r in 0..batch.num_rows() {
        let i = usize::try_from(idx.value(r))
            .ok()
            .filter(|i| *i < out.len())
            .ok_or_else(|| {
                DatasetError::column(
                    &ctx,
                    COL_TASK_INDEX,
                    format!("row {r}: {} is out of range", idx.value(r)),
                )
            })?;
        if let Some(slot) = out.get_mut(i) {
            *slot = Some(task.value(r).to_string());
        }
    }
    out.into_iter()
        .enumerate()
        .map(|(i, t)| {
            t.ok_or_else(|| {
                DatasetError::column(&ctx, COL_TASK_INDEX, format!("index {i} missing"))
            })
        })
        .collect()
}

/// Bytes one row of the episodes table takes before compression: its numbers (8 bytes each,
/// the stats lists included) and strings. Finalize plans the episodes files with it, as it
/// plans data files with the parts' sizes.
pub fn episode_row_bytes(episode: &EpisodeMeta, stats: &DatasetStats) -> u64 {
    // episode_index .. meta/episodes/file_index, canopy/source_size_bytes.
    let ints = 9 + 1;
    let text = episode.tasks.iter().map(String::len).sum::<usize>()
        + episode.source.path.len()
        + episode.source.sha256.len();
    // min, max, mean, std and the quantiles per dimension; count once.
    let per_dim = 4 + QUANTILES.len();
    let numbers: usize = stats
        .features
        .iter()
        .map(|(_, f)| per_dim * f.dims() + 1)
        .sum();
    ((ints + numbers) * 8 + text) as u64
}

/// Writes one file of the episodes table (the rows of the episodes in `file`): LeRobot's
/// columns, canopy's source columns, and per-episode stats as LeRobot flattens them
/// (`stats/<feature>/<min|max|mean|std|count|q01|q10|q50|q90|q99>`).
pub fn write_episodes(
    path: &Path,
    file: FileId,
    episodes: &[EpisodeMeta],
    stats: &[DatasetStats],
) -> Result<()> {
    if stats.len() != episodes.len() {
        return Err(DatasetError::schema(
            "episodes table",
            "one stats entry per episode",
        ));
    }
    let ints = |f: &dyn Fn(&EpisodeMeta) -> u64, what: &str| -> Result<ArrayRef> {
        let v: Result<Vec<i64>> = episodes.iter().map(|e| i64_of(f(e), what)).collect();
        Ok(Arc::new(Int64Array::from(v?)))
    };
    let task_values = StringArray::from_iter_values(episodes.iter().flat_map(|e| e.tasks.iter()));
    let mut fields = vec![
        Field::new(COL_EPISODE_INDEX, DataType::Int64, false),
        Field::new(COL_TASKS, list_type(DataType::Utf8), false),
        Field::new(COL_LENGTH, DataType::Int64, false),
        Field::new(COL_DATA_CHUNK, DataType::Int64, false),
        Field::new(COL_DATA_FILE, DataType::Int64, false),
        Field::new(COL_FROM, DataType::Int64, false),
        Field::new(COL_TO, DataType::Int64, false),
        Field::new(COL_META_CHUNK, DataType::Int64, false),
        Field::new(COL_META_FILE, DataType::Int64, false),
        Field::new(COL_SOURCE_PATH, DataType::Utf8, false),
        Field::new(COL_SOURCE_SHA256, DataType::Utf8, false),
        Field::new(COL_SOURCE_SIZE, DataType::Int64, false),
    ];
    let mut columns: Vec<ArrayRef> = vec![
        ints(&|e| e.episode_index, COL_EPISODE_INDEX)?,
        list_of(
            Arc::new(task_values),
            episodes.iter().map(|e| e.tasks.len()),
        )?,
        ints(&|e| e.length, COL_LENGTH)?,
        ints(&|e| e.data_file.chunk, COL_DATA_CHUNK)?,
        ints(&|e| e.data_file.file, COL_DATA_FILE)?,
        ints(&|e| e.dataset_from_index, COL_FROM)?,
        ints(&|e| e.dataset_to_index, COL_TO)?,
        ints(&|_| file.chunk, COL_META_CHUNK)?,
        ints(&|_| file.file, COL_META_FILE)?,
        Arc::new(StringArray::from_iter_values(
            episodes.iter().map(|e| &e.source.path),
        )),
        Arc::new(StringArray::from_iter_values(
            episodes.iter().map(|e| &e.source.sha256),
        )),
        ints(&|e| e.source.size_bytes, COL_SOURCE_SIZE)?,
    ];
    if let Some(first) = stats.first() {
        for (name, s0) in &first.features {
            let per_ep: Vec<_> = stats
                .iter()
                .map(|s| {
                    s.get(name).ok_or_else(|| {
                        DatasetError::schema(
                            "episodes table",
                            format!("an episode lacks stats of `{name}`"),
                        )
                    })
                })
                .collect::<Result<_>>()?;
            let dims = s0.dims();
            let lens = || std::iter::repeat_n(dims, per_ep.len());
            let is_int = matches!(s0.extremes, Extremes::Int { .. });
            for (stat, which) in [("min", 0), ("max", 1)] {
                let values: ArrayRef = if is_int {
                    let mut v = Vec::with_capacity(dims * per_ep.len());
                    for s in &per_ep {
                        let (min, max) = match &s.extremes {
                            Extremes::Int { min, max } => (min, max),
                            Extremes::Float { .. } => {
                                return Err(DatasetError::schema(
                                    "episodes table",
                                    format!("`{name}` mixes types"),
                                ));
                            }
                        };
                        for x in if which == 0 { min } else { max } {
                            v.push(i64::try_from(*x).map_err(|_| {
                                DatasetError::column(
                                    "episodes table",
                                    name,
                                    format!("{stat} {x} exceeds int64"),
                                )
                            })?);
                        }
                    }
                    Arc::new(Int64Array::from(v))
                } else {
                    let v: Vec<f64> = per_ep
                        .iter()
                        .flat_map(|s| if which == 0 { s.min_f64() } else { s.max_f64() })
                        .collect();
                    Arc::new(Float64Array::from(v))
                };
                let dt = values.data_type().clone();
                fields.push(Field::new(
                    format!("stats/{name}/{stat}"),
                    list_type(dt),
                    false,
                ));
                columns.push(list_of(values, lens())?);
            }
            // One list<double> column of `dims` values per episode.
            let doubles = |fields: &mut Vec<Field>,
                           columns: &mut Vec<ArrayRef>,
                           stat: &str,
                           v: Vec<f64>|
             -> Result<()> {
                fields.push(Field::new(
                    format!("stats/{name}/{stat}"),
                    list_type(DataType::Float64),
                    false,
                ));
                columns.push(list_of(Arc::new(Float64Array::from(v)), lens())?);
                Ok(())
            };
            let flat = |get: fn(&FeatureStats) -> &[f64]| -> Vec<f64> {
                per_ep.iter().flat_map(|s| get(s).iter().copied()).collect()
            };
            doubles(&mut fields, &mut columns, "mean", flat(|s| &s.mean))?;
            doubles(&mut fields, &mut columns, "std", flat(|s| &s.std))?;
            let counts: Result<Vec<i64>> =
                per_ep.iter().map(|s| i64_of(s.count, "count")).collect();
            fields.push(Field::new(
                format!("stats/{name}/count"),
                list_type(DataType::Int64),
                false,
            ));
            columns.push(list_of(
                Arc::new(Int64Array::from(counts?)),
                std::iter::repeat_n(1, per_ep.len()),
            )?);
            for (k, (stat, _)) in QUANTILES.iter().enumerate() {
                let v: Vec<f64> = per_ep
                    .iter()
                    .flat_map(|s| s.quantiles[k].iter().copied())
                    .collect();
                doubles(&mut fields, &mut columns, stat, v)?;
            }
        }
    }
    let schema = Arc::new(Schema::new(fields));
    let batch = RecordBatch::try_new(schema.clone(), columns)
        .map_err(|e| DatasetError::arrow("episodes table", e))?;
    pq::write_file(path, schema, &[batch], vec![])?;
    Ok(())
}

/// Reads one file of the episodes table, the one numbered `file` (LeRobot's columns and
/// canopy's source columns; stats columns are left to `stats.json` readers). Rows whose
/// `meta/episodes/chunk_index` / `file_index` name another file are an error.
pub fn read_episodes(path: &Path, file: FileId) -> Result<Vec<EpisodeMeta>> {
    let batch = pq::read_batch(path, None)?;
    let ctx = path.display().to_string();
    let int = |name: &str| -> Result<&Int64Array> {
        let c = column(&batch, name, &ctx)?;
        if c.null_count() > 0 {
            return Err(DatasetError::column(&ctx, name, "has nulls"));
        }
        c.as_primitive_opt::<Int64Type>()
            .ok_or_else(|| DatasetError::column(&ctx, name, "not int64"))
    };
    let string = |name: &str| -> Result<&StringArray> {
        column(&batch, name, &ctx)?
            .as_string_opt::<i32>()
            .ok_or_else(|| DatasetError::column(&ctx, name, "not a string column"))
    };
    let u = |a: &Int64Array, name: &str, r: usize| -> Result<u64> {
        u64::try_from(a.value(r))
            .map_err(|_| DatasetError::column(&ctx, name, format!("row {r}: negative")))
    };
    let (ep, len, dc, df, from, to) = (
        int(COL_EPISODE_INDEX)?,
        int(COL_LENGTH)?,
        int(COL_DATA_CHUNK)?,
        int(COL_DATA_FILE)?,
        int(COL_FROM)?,
        int(COL_TO)?,
    );
    // Where each row says it lives (LeRobot writes both columns; older converters may not).
    if batch.column_by_name(COL_META_CHUNK).is_some() {
        let (mc, mf) = (int(COL_META_CHUNK)?, int(COL_META_FILE)?);
        for r in 0..batch.num_rows() {
            let here = (mc.value(r), mf.value(r));
            if u64::try_from(here.0) != Ok(file.chunk) || u64::try_from(here.1) != Ok(file.file) {
                return Err(DatasetError::column(
                    &ctx,
                    COL_META_FILE,
                    format!(
                        "row {r}: says chunk {} file {}, but is in chunk {} file {}",
                        here.0, here.1, file.chunk, file.file
                    ),
                ));
            }
        }
    }
    // canopy's source columns; datasets LeRobot wrote have none (sources left empty).
    let has_source = batch.column_by_name(COL_SOURCE_PATH).is_some();
    let (spath, ssha, size) = if has_source {
        (
            Some(string(COL_SOURCE_PATH)?),
            Some(string(COL_SOURCE_SHA256)?),
            Some(int(COL_SOURCE_SIZE)?),
        )
    } else {
        (None, None, None)
    };
    let tasks = column(&batch, COL_TASKS, &ctx)?
        .as_list_opt::<i32>()
        .ok_or_else(|| DatasetError::column(&ctx, COL_TASKS, "not a list column"))?;
    let mut out = Vec::with_capacity(batch.num_rows());
    for r in 0..batch.num_rows() {
        let t = tasks.value(r);
        let t = t
            .as_string_opt::<i32>()
            .ok_or_else(|| DatasetError::column(&ctx, COL_TASKS, "items are not strings"))?;
        let meta = EpisodeMeta {
            episode_index: u(ep, COL_EPISODE_INDEX, r)?,
            tasks: t
                .iter()
                .map(|s| s.unwrap_or_default().to_string())
                .collect(),
            length: u(len, COL_LENGTH, r)?,
            data_file: FileId {
                chunk: u(dc, COL_DATA_CHUNK, r)?,
                file: u(df, COL_DATA_FILE, r)?,
            },
            dataset_from_index: u(from, COL_FROM, r)?,
            dataset_to_index: u(to, COL_TO, r)?,
            source: SourceInfo {
                path: spath.map(|a| a.value(r).to_string()).unwrap_or_default(),
                sha256: ssha.map(|a| a.value(r).to_string()).unwrap_or_default(),
                size_bytes: match size {
                    Some(a) => u(a, COL_SOURCE_SIZE, r)?,
                    None => 0,
                },
            },
        };
        if meta.dataset_to_index.checked_sub(meta.dataset_from_index) != Some(meta.length) {
            return Err(DatasetError::column(
                &ctx,
                COL_LENGTH,
                format!(
                    "row {r}: length {} does not match [{}, {})",
                    meta.length, meta.dataset_from_index, meta.dataset_to_index
                ),
            ));
        }
        out.push(meta);
    }
    Ok(out)
}
