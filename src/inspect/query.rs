//! The dataset through polars: its frames as one `LazyFrame` over every data file, per-column
//! statistics and the canonical flags count computed by polars (an independent reader of the
//! files canopy's arrow writer wrote), and SQL over the tables `frames`, `episodes` and
//! `tasks` (`polars::sql::SQLContext`; quote dotted names: `"observation.state"`).
//!
//! polars reports bad queries and damaged files as errors; the few places where it panics
//! instead run under `catch_unwind`, so every failure here is an [`InspectError`] naming the
//! dataset (and the query). A caught panic is still reported by the process's panic hook on
//! stderr: replacing that hook would be process-wide, so it is left alone.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;

use polars::prelude::*;
use polars::sql::SQLContext;
use serde_json::Number;

use super::{InspectError, Result};
use crate::canon::columns::COL_FLAGS;
use crate::canon::flags;
use crate::dataset::Dataset;
use crate::dataset::schema::COL_EPISODE_INDEX;

/// The SQL table of the data files' rows.
pub const FRAMES_TABLE: &str = "frames";
/// The SQL table of every `meta/episodes/chunk-*/file-*.parquet`.
pub const EPISODES_TABLE: &str = "episodes";
/// The SQL table of `meta/tasks.parquet`.
pub const TASKS_TABLE: &str = "tasks";

/// Runs a polars computation; its error or panic becomes the error's message.
fn guarded<T>(f: impl FnOnce() -> PolarsResult<T>) -> std::result::Result<T, String> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(e.to_string()),
        Err(payload) => {
            let text = payload
                .downcast_ref::<&str>()
                .map(|s| (*s).to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "(no message)".into());
            Err(format!("polars panicked: {text}"))
        }
    }
}

/// `guarded`, with the error naming the dataset and what was being computed.
fn run<T>(ds: &Dataset, what: &str, f: impl FnOnce() -> PolarsResult<T>) -> Result<T> {
    guarded(f).map_err(|message| InspectError::Polars {
        root: ds.root().to_path_buf(),
        what: what.to_string(),
        message,
    })
}

/// A lazy scan of these parquet files (paths as given: no globbing, so a `[` or `*` in a
/// directory name is just a character).
fn scan(paths: &[PathBuf]) -> PolarsResult<LazyFrame> {
    let paths: Vec<PlRefPath> = paths
        .iter()
        .map(|p| PlRefPath::try_from_path(p))
        .collect::<PolarsResult<_>>()?;
    let args = ScanArgsParquet {
        glob: false,
        ..Default::default()
    };
    LazyFrame::scan_parquet_files(paths.into(), args)
}

/// Every frame of the dataset: a lazy scan of all its data files, in order.
pub fn frames(ds: &Dataset) -> Result<LazyFrame> {
    let files = ds.data_files()?;
    if files.is_empty() {
        return Err(InspectError::Polars {
            root: ds.root().to_path_buf(),
            what: "frames".into(),
            message: "the dataset has no data files".into(),
        });
    }
    run(ds, "frames", || scan(&files))
}

/// The episodes table: every `meta/episodes/chunk-*/file-*.parquet`, in (chunk, file) order
/// (the files the reader read, [`Dataset::episodes_files`]).
pub fn episodes(ds: &Dataset) -> Result<LazyFrame> {
    let files = ds.episodes_files().to_vec();
    run(ds, "episodes", || scan(&files))
}

/// The tasks table (`meta/tasks.parquet`: `task_index`, `task`).
pub fn tasks(ds: &Dataset) -> Result<LazyFrame> {
    let path = ds.root().join("meta/tasks.parquet");
    run(ds, "tasks", || scan(&[path]))
}

/// One column's statistics per last-axis dimension, computed by polars: `observation.state`
/// [8] has 8 dimensions, `observation.points` [N, 3] has 3 (x, y, z over every point of every
/// frame), a scalar column 1. Integer columns keep exact integer `min` / `max`.
#[derive(Debug, Clone, PartialEq)]
pub struct ColumnStatistics {
    pub name: String,
    pub min: Vec<Number>,
    pub mean: Vec<f64>,
    pub max: Vec<Number>,
    /// Non-null values per dimension (frames x the product of the other axes).
    pub count: Vec<u64>,
}

/// A numeric leaf (integers and floats; booleans and strings get no statistics, as in
/// `meta/stats.json`).
fn is_numeric(dt: &DataType) -> bool {
    dt.is_primitive_numeric()
}

/// The statistics of every numeric column (scalars and fixed-size arrays of them, nested to
/// any depth), in schema order. A column with no values gets none.
pub fn column_stats(ds: &Dataset) -> Result<Vec<ColumnStatistics>> {
    let lf = frames(ds)?;
    let schema = run(ds, "schema", || lf.clone().collect_schema())?;
    let mut out = Vec::new();
    for (name, dtype) in schema.iter() {
        if let Some(stats) = one_column(ds, &lf, name.as_str(), dtype)? {
            out.push(stats);
        }
    }
    Ok(out)
}

/// The name of the flattened value column inside a column's query.
const VALUE: &str = "value";

fn one_column(
    ds: &Dataset,
    frames: &LazyFrame,
    name: &str,
    dtype: &DataType,
) -> Result<Option<ColumnStatistics>> {
    // Outer axes of an [N, W] (or deeper) column become rows: explode while the element is
    // itself an array, leaving a scalar or an array of W scalars per row.
    let mut lf = frames.clone().select([col(name).alias(VALUE)]);
    let mut dt = dtype;
    while let DataType::Array(inner, _) = dt
        && matches!(**inner, DataType::Array(..))
    {
        let opts = ExplodeOptions {
            empty_as_null: false,
            keep_nulls: false,
        };
        lf = lf.select([col(VALUE).arr().explode(opts)]);
        dt = inner.as_ref();
    }
    let dims: Vec<Expr> = match dt {
        d if is_numeric(d) => vec![col(VALUE).alias("0")],
        DataType::Array(inner, width) if is_numeric(inner) => (0..*width)
            .map(|d| {
                let at = i64::try_from(d).unwrap_or(i64::MAX);
                col(VALUE).arr().get(lit(at), false).alias(d.to_string())
            })
            .collect(),
        _ => return Ok(None),
    };
    let n = dims.len();
    if n == 0 {
        return Ok(None);
    }
    let mut aggs = Vec::with_capacity(4 * n);
    for d in 0..n {
        let c = || col(d.to_string());
        aggs.push(c().min().alias(format!("{d}/min")));
        aggs.push(
            c().cast(DataType::Float64)
                .mean()
                .alias(format!("{d}/mean")),
        );
        aggs.push(c().max().alias(format!("{d}/max")));
        aggs.push(
            c().is_not_null()
                .cast(DataType::UInt64)
                .sum()
                .alias(format!("{d}/count")),
        );
    }
    let what = format!("statistics of column `{name}`");
    let df = run(ds, &what, || lf.select(dims).select(aggs).collect())?;
    let bad = |dim: usize, reason: String| InspectError::Stats {
        root: ds.root().to_path_buf(),
        column: name.to_string(),
        dim,
        reason,
    };
    let mut stats = ColumnStatistics {
        name: name.to_string(),
        min: Vec::with_capacity(n),
        mean: Vec::with_capacity(n),
        max: Vec::with_capacity(n),
        count: Vec::with_capacity(n),
    };
    for d in 0..n {
        let get = |stat: &str| -> Result<AnyValue<'static>> {
            run(ds, &what, || {
                Ok(df.column(&format!("{d}/{stat}"))?.get(0)?.into_static())
            })
        };
        let count = get("count")?;
        let count = int_of(&count)
            .and_then(|c| u64::try_from(c).ok())
            .ok_or_else(|| bad(d, format!("count {count} is not a count")))?;
        if count == 0 {
            // No values (no rows, or all null): nothing to summarize.
            return Ok(None);
        }
        let number = |stat: &str| -> Result<Number> {
            let v = get(stat)?;
            number_of(&v).ok_or_else(|| bad(d, format!("{stat} {v} is not a finite number")))
        };
        stats.min.push(number("min")?);
        stats.max.push(number("max")?);
        let mean = number("mean")?
            .as_f64()
            .ok_or_else(|| bad(d, "mean is not a float".into()))?;
        stats.mean.push(mean);
        stats.count.push(count);
    }
    Ok(Some(stats))
}

/// An integer value of any width.
fn int_of(v: &AnyValue) -> Option<i128> {
    Some(match v {
        AnyValue::Int8(x) => i128::from(*x),
        AnyValue::Int16(x) => i128::from(*x),
        AnyValue::Int32(x) => i128::from(*x),
        AnyValue::Int64(x) => i128::from(*x),
        AnyValue::Int128(x) => *x,
        AnyValue::UInt8(x) => i128::from(*x),
        AnyValue::UInt16(x) => i128::from(*x),
        AnyValue::UInt32(x) => i128::from(*x),
        AnyValue::UInt64(x) => i128::from(*x),
        AnyValue::UInt128(x) => i128::try_from(*x).ok()?,
        _ => return None,
    })
}

/// A JSON number: integers exactly (when they fit 64 bits), finite floats as f64.
fn number_of(v: &AnyValue) -> Option<Number> {
    match v {
        AnyValue::Float16(x) => Number::from_f64(f64::from(*x)),
        AnyValue::Float32(x) => Number::from_f64(f64::from(*x)),
        AnyValue::Float64(x) => Number::from_f64(*x),
        other => {
            let i = int_of(other)?;
            i64::try_from(i)
                .map(Number::from)
                .ok()
                .or_else(|| u64::try_from(i).ok().map(Number::from))
        }
    }
}

/// Flagged frames (`canonical.flags != 0`) per episode, and frames with the DEGENERATE bit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FlagCounts {
    pub per_episode: Vec<u64>,
    pub degenerate: u64,
}

impl FlagCounts {
    pub fn flagged(&self) -> u64 {
        self.per_episode.iter().sum()
    }
}

/// Counts the canonical flags with polars (a group-by over `episode_index`).
pub fn flag_counts(ds: &Dataset) -> Result<FlagCounts> {
    let lf = frames(ds)?;
    let what = format!("counting `{COL_FLAGS}`");
    let flagged = col(COL_FLAGS).neq(lit(0u8));
    let degenerate = col(COL_FLAGS).and(lit(flags::DEGENERATE)).neq(lit(0u8));
    let df = run(ds, &what, || {
        lf.group_by([col(COL_EPISODE_INDEX)])
            .agg([
                flagged.cast(DataType::UInt64).sum().alias("flagged"),
                degenerate.cast(DataType::UInt64).sum().alias("degenerate"),
            ])
            .collect()
    })?;
    let total = ds.episodes().len();
    let mut counts = FlagCounts {
        per_episode: vec![0; total],
        degenerate: 0,
    };
    let bad = |reason: String| InspectError::Polars {
        root: ds.root().to_path_buf(),
        what: what.clone(),
        message: reason,
    };
    for row in 0..df.height() {
        let value = |name: &str| -> Result<i128> {
            let v = run(ds, &what, || Ok(df.column(name)?.get(row)?.into_static()))?;
            int_of(&v).ok_or_else(|| bad(format!("`{name}` {v} is not an integer")))
        };
        let episode = value(COL_EPISODE_INDEX)?;
        let slot = usize::try_from(episode)
            .ok()
            .and_then(|e| counts.per_episode.get_mut(e))
            .ok_or_else(|| bad(format!("episode {episode} outside 0..{total}")))?;
        let count = |name: &str| -> Result<u64> {
            let v = value(name)?;
            u64::try_from(v).map_err(|_| bad(format!("`{name}` count {v}")))
        };
        *slot = slot.saturating_add(count("flagged")?);
        counts.degenerate = counts.degenerate.saturating_add(count("degenerate")?);
    }
    Ok(counts)
}

/// An array type with every fixed-size level made a list (`array[f32, (256, 3)]` ->
/// `list[list[f32]]`); other types as they are.
fn as_list(dt: &DataType) -> DataType {
    match dt {
        DataType::Array(inner, _) => DataType::List(Box::new(as_list(inner))),
        other => other.clone(),
    }
}

/// The frames with their fixed-size array columns as lists: polars SQL's subscripts and array
/// functions (`"observation.state"[1]`, `ARRAY_LENGTH`, `UNNEST`) work on lists only. The cast
/// is lazy, so a query pays for it only on the columns it reads.
fn sql_frames(ds: &Dataset) -> Result<LazyFrame> {
    let lf = frames(ds)?;
    let schema = run(ds, "schema", || lf.clone().collect_schema())?;
    let casts: Vec<Expr> = schema
        .iter()
        .filter(|(_, dt)| matches!(dt, DataType::Array(..)))
        .map(|(name, dt)| col(name.clone()).cast(as_list(dt)))
        .collect();
    Ok(if casts.is_empty() {
        lf
    } else {
        lf.with_columns(casts)
    })
}

/// Runs a SQL query over the tables `frames` (fixed-size array columns as lists), `episodes`
/// and `tasks`.
pub fn sql(ds: &Dataset, query: &str) -> Result<DataFrame> {
    let failed = |message: String| InspectError::Sql {
        root: ds.root().to_path_buf(),
        query: query.to_string(),
        message,
    };
    // A table that cannot be opened fails the query too, and says which table.
    let table = |name: &str, open: fn(&Dataset) -> Result<LazyFrame>| {
        open(ds).map_err(|e| match e {
            InspectError::Polars { message, .. } => failed(format!("table `{name}`: {message}")),
            other => other,
        })
    };
    let frames = table(FRAMES_TABLE, sql_frames)?;
    let episodes = table(EPISODES_TABLE, episodes)?;
    let tasks = table(TASKS_TABLE, tasks)?;
    guarded(|| {
        let mut ctx = SQLContext::new();
        ctx.register(FRAMES_TABLE, frames);
        ctx.register(EPISODES_TABLE, episodes);
        ctx.register(TASKS_TABLE, tasks);
        ctx.execute(query)?.collect()
    })
    .map_err(failed)
}

/// A result table as text: a header of column names and types, at most `max_rows` rows
/// (numbers right-aligned, every column shown; a cell longer than [`MAX_CELL`] characters and
/// an array of more than [`LIST_HEAD`] + 1 items are shortened with `…`, an array's length
/// is given), then a line with the table's size that says when rows were left out.
pub fn render_table(df: &DataFrame, max_rows: usize) -> Result<String> {
    let shown = df.height().min(max_rows);
    let mut table: Vec<Vec<String>> = Vec::with_capacity(shown + 2);
    table.push(df.columns().iter().map(|c| c.name().to_string()).collect());
    table.push(df.columns().iter().map(|c| c.dtype().to_string()).collect());
    let right: Vec<bool> = df
        .columns()
        .iter()
        .map(|c| c.dtype().is_primitive_numeric())
        .collect();
    for row in 0..shown {
        let cells = table_guarded(|| {
            df.columns()
                .iter()
                .map(|c| Ok(shorten(&cell_text(&c.get(row)?)?, MAX_CELL)))
                .collect::<PolarsResult<Vec<_>>>()
        })?;
        table.push(cells);
    }
    let widths: Vec<usize> = (0..df.width())
        .map(|i| {
            table
                .iter()
                .map(|r| r.get(i).map_or(0, |s| s.chars().count()))
                .max()
                .unwrap_or(0)
        })
        .collect();
    let mut out = String::new();
    for (r, cells) in table.iter().enumerate() {
        let line: Vec<String> = cells
            .iter()
            .zip(&widths)
            .zip(&right)
            .map(|((cell, w), right)| {
                // Names and types left-aligned; numbers right-aligned.
                if *right && r >= 2 {
                    format!("{cell:>w$}")
                } else {
                    format!("{cell:<w$}")
                }
            })
            .collect();
        out.push_str(line.join("  ").trim_end());
        out.push('\n');
        if r == 1 {
            let rule: Vec<String> = widths.iter().map(|w| "-".repeat(*w)).collect();
            out.push_str(&rule.join("  "));
            out.push('\n');
        }
    }
    let (rows, cols) = df.shape();
    let plural = |n: usize, what: &str| format!("{n} {what}{}", if n == 1 { "" } else { "s" });
    let size = format!("{}, {}", plural(rows, "row"), plural(cols, "column"));
    if shown < rows {
        out.push_str(&format!(
            "({size}; showing the first {shown}, {} left out)\n",
            rows - shown
        ));
    } else {
        out.push_str(&format!("({size})\n"));
    }
    Ok(out)
}

/// Widest cell of [`render_table`], in characters.
pub const MAX_CELL: usize = 60;
/// Array items [`render_table`] shows before `…` and the last item.
pub const LIST_HEAD: usize = 3;

fn table_guarded<T>(f: impl FnOnce() -> PolarsResult<T>) -> Result<T> {
    guarded(f).map_err(|message| InspectError::Table { message })
}

fn shorten(s: &str, max: usize) -> String {
    if s.chars().count() <= max {
        return s.to_string();
    }
    let mut out: String = s.chars().take(max.saturating_sub(1)).collect();
    out.push('…');
    out
}

/// One cell as text: integers exactly, floats in their shortest round-trip form, strings as
/// they are, arrays as `[a, b, c, …, z] (n)`.
fn cell_text(v: &AnyValue) -> PolarsResult<String> {
    Ok(match v {
        AnyValue::Null => "null".into(),
        AnyValue::String(s) => (*s).to_string(),
        AnyValue::StringOwned(s) => s.to_string(),
        // Debug: the shortest round-trip form, with `.0` on whole numbers.
        AnyValue::Float32(x) => format!("{x:?}"),
        AnyValue::Float64(x) => format!("{x:?}"),
        AnyValue::List(s) | AnyValue::Array(s, _) => list_text(s)?,
        other => match int_of(other) {
            Some(i) => i.to_string(),
            None => other.to_string(),
        },
    })
}

fn list_text(s: &Series) -> PolarsResult<String> {
    let n = s.len();
    let item = |i: usize| cell_text(&s.get(i)?);
    let items: Vec<String> = if n <= LIST_HEAD + 1 {
        (0..n).map(item).collect::<PolarsResult<_>>()?
    } else {
        let mut v: Vec<String> = (0..LIST_HEAD).map(item).collect::<PolarsResult<_>>()?;
        v.push("…".into());
        v.push(item(n - 1)?);
        v
    };
    Ok(format!("[{}] ({n})", items.join(", ")))
}

/// The table as a JSON array of objects, one per row, keys in column order (written here:
/// `serde_json::Map` would sort them); arrays and lists become JSON arrays, f32 values their
/// shortest decimal form, non-finite floats `null`, integers past 64 bits and other values
/// strings.
pub fn rows_json(df: &DataFrame) -> Result<String> {
    let mut out = String::from("[");
    for row in 0..df.height() {
        out.push_str(if row == 0 { "\n  {" } else { ",\n  {" });
        for (i, c) in df.columns().iter().enumerate() {
            let v = table_guarded(|| json_of(&c.get(row)?))?;
            if i > 0 {
                out.push_str(", ");
            }
            out.push_str(&serde_json::Value::from(c.name().as_str()).to_string());
            out.push_str(": ");
            out.push_str(&v.to_string());
        }
        out.push('}');
    }
    out.push_str(if df.height() == 0 { "]\n" } else { "\n]\n" });
    Ok(out)
}

fn json_of(v: &AnyValue) -> PolarsResult<serde_json::Value> {
    use serde_json::Value;
    Ok(match v {
        AnyValue::Null => Value::Null,
        AnyValue::Boolean(b) => Value::Bool(*b),
        AnyValue::String(s) => Value::String((*s).to_string()),
        AnyValue::StringOwned(s) => Value::String(s.to_string()),
        // An f32 as its shortest decimal form (0.1, not 0.10000000149011612): the JSON
        // number reads back to the same f32.
        AnyValue::Float32(x) => x
            .to_string()
            .parse::<f64>()
            .ok()
            .and_then(Number::from_f64)
            .map_or(Value::Null, Value::Number),
        AnyValue::Float16(_) | AnyValue::Float64(_) => {
            number_of(v).map_or(Value::Null, Value::Number)
        }
        AnyValue::List(s) | AnyValue::Array(s, _) => Value::Array(
            (0..s.len())
                .map(|i| json_of(&s.get(i)?))
                .collect::<PolarsResult<_>>()?,
        ),
        other => match number_of(other) {
            Some(n) => Value::Number(n),
            None => Value::String(other.to_string()),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three rows: an integer, a float with a NaN, a string and a 5-wide float32 array.
    fn table() -> DataFrame {
        let vecs: Vec<Series> = (0..3)
            .map(|r| {
                let v: Vec<f32> = (0..5).map(|i| (r * 10 + i) as f32 + 0.5).collect();
                Series::new("".into(), v)
            })
            .collect();
        let arr = Series::new("v".into(), vecs)
            .cast(&DataType::Array(Box::new(DataType::Float32), 5))
            .unwrap();
        let mut df = polars::df!(
            "episode_index" => [0i64, 1, 12345],
            "x" => [0.25f64, f64::NAN, -3.0],
            "task" => ["push", "a much longer task name", "t"],
        )
        .unwrap();
        df.with_column(arr.into_column()).unwrap();
        df
    }

    #[test]
    fn tables_align_shorten_and_count_their_rows() {
        let df = table();
        let text = render_table(&df, 2).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 6, "{text}");
        assert_eq!(
            lines[0].split_whitespace().collect::<Vec<_>>(),
            ["episode_index", "x", "task", "v"]
        );
        assert!(lines[1].starts_with("i64"), "{text}");
        assert!(lines[2].starts_with("-------------  "), "{text}");
        // Numbers right-aligned under their header, the array as head, …, last and length.
        assert!(lines[3].starts_with("            0  0.25  push"), "{text}");
        assert!(lines[3].ends_with("[0.5, 1.5, 2.5, …, 4.5] (5)"), "{text}");
        assert!(
            lines[4].starts_with("            1   NaN  a much longer task name"),
            "{text}"
        );
        assert_eq!(
            lines[5],
            "(3 rows, 4 columns; showing the first 2, 1 left out)"
        );
        let all = render_table(&df, 10).unwrap();
        assert!(all.ends_with("(3 rows, 4 columns)\n"), "{all}");
        assert!(all.contains("        12345  -3.0  t  "), "{all}");
        assert_eq!(shorten("abcdef", 4), "abc…");
        assert_eq!(shorten("abcd", 4), "abcd");
    }

    #[test]
    fn rows_become_json_objects_in_column_order() {
        let text = rows_json(&table()).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let rows = v.as_array().unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[2]["episode_index"], 12345);
        assert_eq!(rows[0]["x"], 0.25);
        assert!(rows[1]["x"].is_null(), "NaN has no JSON form");
        assert_eq!(rows[1]["task"], "a much longer task name");
        assert_eq!(
            rows[1]["v"],
            serde_json::json!([10.5, 11.5, 12.5, 13.5, 14.5])
        );
        // Keys in column order, not sorted.
        let first = text.lines().nth(1).unwrap();
        assert!(
            first
                .trim_start()
                .starts_with("{\"episode_index\": 0, \"x\""),
            "{first}"
        );
        assert_eq!(rows_json(&table().head(Some(0))).unwrap(), "[]\n");
    }

    #[test]
    fn numbers_keep_integers_exact() {
        assert_eq!(
            number_of(&AnyValue::UInt64(u64::MAX)),
            Some(Number::from(u64::MAX))
        );
        assert_eq!(number_of(&AnyValue::Int8(-3)), Some(Number::from(-3)));
        assert_eq!(
            number_of(&AnyValue::Int64(1_700_000_000_123_456_789)),
            Some(Number::from(1_700_000_000_123_456_789i64))
        );
        assert_eq!(number_of(&AnyValue::Float32(f32::INFINITY)), None);
        assert_eq!(number_of(&AnyValue::Int128(i128::MAX)), None);
        assert_eq!(number_of(&AnyValue::Null), None);
        assert_eq!(int_of(&AnyValue::UInt8(200)), Some(200));
    }

    #[test]
    fn a_panic_becomes_an_error() {
        let err = guarded::<()>(|| panic!("boom")).unwrap_err();
        assert_eq!(err, "polars panicked: boom");
        let err = guarded::<()>(|| Err(polars_err!(ComputeError: "bad"))).unwrap_err();
        assert!(err.contains("bad"), "{err}");
    }
}
