//! The dataset summary: format, stage, counts, tasks, episodes, data files and sizes, the
//! schema, per-column min / mean / max per dimension, and for a canonical dataset the
//! estimator and the number of flagged frames (`canonical.flags != 0`). The statistics and the
//! flags are computed over the data by polars ([`super::query`]); `meta/stats.json` stays what
//! the writer wrote (the tests check that the two agree).

use std::fmt;

use serde::Serialize;
use serde_json::{Number, Value};

use super::Result;
use super::query::{self, ColumnStatistics};
use crate::canon::columns::COL_FLAGS;
use crate::dataset::layout::CANON_META_PATH;
use crate::dataset::schema::{leaf_and_shape, render_type};
use crate::dataset::{Dataset, DatasetError};

/// Everything `canopy-inspect DATASET` shows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DatasetSummary {
    pub path: String,
    pub codebase_version: String,
    pub robot_type: Option<String>,
    /// `ingest` or `canon` (from `meta/canopy.json`; `None` for a dataset canopy did not write).
    pub stage: Option<String>,
    pub canopy_version: Option<String>,
    pub config_hash: Option<String>,
    pub episodes: u64,
    pub frames: u64,
    pub fps: f64,
    pub tasks: Vec<String>,
    pub episode_list: Vec<EpisodeLine>,
    pub data_files: Vec<DataFile>,
    pub data_bytes: u64,
    /// The episodes table's files (`meta/episodes/chunk-*/file-*.parquet`), relative, in order.
    pub episodes_files: Vec<String>,
    pub columns: Vec<ColumnSummary>,
    pub canon: Option<CanonInfo>,
}

/// One row of the episodes table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeLine {
    pub index: u64,
    pub length: u64,
    pub task: String,
    pub source: String,
}

/// One data file, its path relative to the dataset root.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DataFile {
    pub path: String,
    pub bytes: u64,
}

/// One column: its type in the grammar of `schemas/*.json`, shape, per-dimension names when
/// `info.json` gives them, and its statistics (numeric columns with values).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ColumnSummary {
    pub name: String,
    #[serde(rename = "type")]
    pub dtype: String,
    pub shape: Vec<usize>,
    pub names: Option<Vec<String>>,
    pub stats: Option<ColumnStats>,
}

/// Per-dimension statistics, in `stats.json`'s form (integers stay exact).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ColumnStats {
    pub min: Vec<Number>,
    pub mean: Vec<Number>,
    pub max: Vec<Number>,
}

/// The canon stage's record and the flags count.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CanonInfo {
    pub estimator: Option<String>,
    pub group: Option<String>,
    pub knn: Option<u64>,
    pub weights_sha256: Option<String>,
    /// Frames with `canonical.flags != 0`, over the data.
    pub flagged_frames: u64,
    /// Frames with the DEGENERATE bit.
    pub degenerate_frames: u64,
    /// Flagged frames per episode.
    pub flagged_per_episode: Vec<u64>,
}

/// Summarizes the dataset.
pub fn summarize(ds: &Dataset) -> Result<DatasetSummary> {
    let info = ds.info();
    let canopy = ds.canopy();
    let mut data_files = Vec::new();
    let mut data_bytes = 0u64;
    for path in ds.data_files()? {
        let bytes = std::fs::metadata(&path)
            .map_err(|e| DatasetError::Io {
                path: path.clone(),
                source: e,
            })?
            .len();
        data_bytes = data_bytes.saturating_add(bytes);
        let rel = path.strip_prefix(ds.root()).unwrap_or(&path);
        data_files.push(DataFile {
            path: rel.display().to_string(),
            bytes,
        });
    }
    let mut stats = query::column_stats(ds)?;
    let schema = ds.schema()?;
    let columns = schema
        .fields()
        .iter()
        .map(|f| {
            let dt = f.data_type();
            let names = info
                .features
                .get(f.name())
                .and_then(|fi| dim_names(&fi.names, &fi.shape));
            ColumnSummary {
                name: f.name().clone(),
                dtype: render_type(dt).unwrap_or_else(|| dt.to_string()),
                shape: leaf_and_shape(dt).map(|(_, s)| s).unwrap_or_default(),
                names,
                stats: stats
                    .iter()
                    .position(|s| s.name == *f.name())
                    .map(|i| column_stats(stats.swap_remove(i))),
            }
        })
        .collect();
    let canon = if schema.index_of(COL_FLAGS).is_ok() {
        Some(canon_info(ds)?)
    } else {
        None
    };
    Ok(DatasetSummary {
        path: ds.root().display().to_string(),
        codebase_version: info.codebase_version.clone(),
        robot_type: info.robot_type.clone(),
        stage: canopy.map(|c| c.stage.clone()),
        canopy_version: canopy.map(|c| c.canopy_version.clone()),
        config_hash: canopy.map(|c| c.config_hash.clone()),
        episodes: info.total_episodes,
        frames: info.total_frames,
        fps: info.fps,
        tasks: ds.tasks().to_vec(),
        episode_list: ds
            .episodes()
            .iter()
            .map(|e| EpisodeLine {
                index: e.episode_index,
                length: e.length,
                task: e.tasks.join("; "),
                source: e.source.path.clone(),
            })
            .collect(),
        data_files,
        data_bytes,
        episodes_files: ds
            .episodes_files()
            .iter()
            .map(|p| p.strip_prefix(ds.root()).unwrap_or(p).display().to_string())
            .collect(),
        columns,
        canon,
    })
}

/// Names of a feature's last-axis dimensions: a vector's `names` list, or for a 2-D feature
/// whose axis names end in one letter per dimension (`["points", "xyz"]`) those letters.
fn dim_names(v: &Value, shape: &[usize]) -> Option<Vec<String>> {
    let a = v.as_array()?;
    let names: Vec<String> = a
        .iter()
        .map(|x| x.as_str().map(str::to_string))
        .collect::<Option<_>>()?;
    let last = *shape.last()?;
    match (shape.len(), names.as_slice()) {
        (1, _) if names.len() == last => Some(names),
        (2, [_, axis]) if axis.chars().count() == last => {
            Some(axis.chars().map(String::from).collect())
        }
        _ => None,
    }
}

fn column_stats(s: ColumnStatistics) -> ColumnStats {
    ColumnStats {
        min: s.min,
        // `query` checked that every mean is finite.
        mean: s.mean.into_iter().filter_map(Number::from_f64).collect(),
        max: s.max,
    }
}

fn canon_info(ds: &Dataset) -> Result<CanonInfo> {
    let meta: Option<Value> = {
        let p = ds.root().join(CANON_META_PATH);
        match std::fs::read_to_string(&p) {
            Ok(text) => Some(
                serde_json::from_str(&text)
                    .map_err(|e| DatasetError::Json { path: p, source: e })?,
            ),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(DatasetError::Io { path: p, source: e }.into()),
        }
    };
    let text = |k: &str| {
        meta.as_ref()
            .and_then(|m| m.get(k))
            .and_then(Value::as_str)
            .map(str::to_string)
    };
    let counts = query::flag_counts(ds)?;
    Ok(CanonInfo {
        estimator: text("estimator"),
        group: text("group"),
        knn: meta
            .as_ref()
            .and_then(|m| m.get("knn"))
            .and_then(Value::as_u64),
        weights_sha256: text("weights_sha256"),
        flagged_frames: counts.flagged(),
        degenerate_frames: counts.degenerate,
        flagged_per_episode: counts.per_episode,
    })
}

/// A number for the text summary: integers exactly, floats with 4 decimals (scientific when
/// large or tiny).
fn num(n: &Number) -> String {
    if let Some(i) = n.as_i64() {
        return i.to_string();
    }
    if let Some(u) = n.as_u64() {
        return u.to_string();
    }
    let f = n.as_f64().unwrap_or(f64::NAN);
    if f != 0.0 && (f.abs() >= 1e6 || f.abs() < 1e-3) {
        format!("{f:.4e}")
    } else {
        format!("{f:.4}")
    }
}

fn bytes(b: u64) -> String {
    if b >= 1 << 20 {
        format!("{:.2} MiB", b as f64 / f64::from(1u32 << 20))
    } else if b >= 1 << 10 {
        format!("{:.1} KiB", b as f64 / 1024.0)
    } else {
        format!("{b} B")
    }
}

impl fmt::Display for DatasetSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let stage = match (&self.stage, &self.canopy_version) {
            (Some(s), Some(v)) => format!("{s} (canopy {v})"),
            (Some(s), None) => s.clone(),
            _ => "unknown (no meta/canopy.json)".into(),
        };
        writeln!(f, "Dataset:           {}", self.path)?;
        writeln!(f, "Format:            LeRobot {}", self.codebase_version)?;
        writeln!(f, "Stage:             {stage}")?;
        if let Some(h) = &self.config_hash {
            writeln!(f, "Config hash:       {}", h.get(..16).unwrap_or(h))?;
        }
        if let Some(r) = &self.robot_type {
            writeln!(f, "Robot:             {r}")?;
        }
        writeln!(f, "Episodes:          {}", self.episodes)?;
        writeln!(f, "Frames:            {}", self.frames)?;
        writeln!(f, "FPS:               {}", self.fps)?;
        writeln!(f, "Tasks:             {}", self.tasks.len())?;
        for (i, t) in self.tasks.iter().enumerate() {
            writeln!(f, "  {i:>3}  {t}")?;
        }
        if let Some(c) = &self.canon {
            let opt = |v: &Option<String>| v.clone().unwrap_or_else(|| "?".into());
            let knn = c.knn.map_or("?".into(), |k| k.to_string());
            writeln!(
                f,
                "Canonicalization:  estimator {} ({}), knn {knn}",
                opt(&c.estimator),
                opt(&c.group)
            )?;
            writeln!(
                f,
                "Flagged frames:    {} of {} ({} degenerate)",
                c.flagged_frames, self.frames, c.degenerate_frames
            )?;
        }
        writeln!(
            f,
            "Data files:        {} ({})",
            self.data_files.len(),
            bytes(self.data_bytes)
        )?;
        for d in &self.data_files {
            writeln!(f, "  {}  {}", d.path, bytes(d.bytes))?;
        }
        writeln!(
            f,
            "Episodes table:    {} file{}",
            self.episodes_files.len(),
            if self.episodes_files.len() == 1 {
                ""
            } else {
                "s"
            }
        )?;
        writeln!(
            f,
            "  {:>5}  {:>6}  {:>7}  source",
            "index", "frames", "flagged"
        )?;
        for e in &self.episode_list {
            let flagged = self
                .canon
                .as_ref()
                .and_then(|c| {
                    usize::try_from(e.index)
                        .ok()
                        .and_then(|i| c.flagged_per_episode.get(i))
                })
                .map_or("-".into(), |n| n.to_string());
            writeln!(
                f,
                "  {:>5}  {:>6}  {:>7}  {}",
                e.index, e.length, flagged, e.source
            )?;
        }
        writeln!(f, "Columns:           {}", self.columns.len())?;
        let w = self.columns.iter().map(|c| c.name.len()).max().unwrap_or(0);
        for c in &self.columns {
            let stats = c.stats.as_ref();
            let dims = stats.map_or(0, |s| s.min.len());
            let line = |d: usize| {
                let cell = |v: &[Number]| v.get(d).map_or("?".into(), num);
                stats.map_or(String::new(), |s| {
                    format!(
                        "min {:>12}  mean {:>12}  max {:>12}",
                        cell(&s.min),
                        cell(&s.mean),
                        cell(&s.max)
                    )
                })
            };
            if dims <= 1 {
                // A scalar: type and stats on one line.
                writeln!(f, "  {:<w$}  {:<9} {}", c.name, c.dtype, line(0))?;
                continue;
            }
            writeln!(f, "  {:<w$}  {}", c.name, c.dtype)?;
            for d in 0..dims {
                let name = match &c.names {
                    Some(n) if n.len() == dims => n.get(d).cloned().unwrap_or_default(),
                    _ => format!("[{d}]"),
                };
                writeln!(f, "  {:>w$}  {name:<9} {}", "", line(d))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_print_exactly_or_to_four_places() {
        let n = |v: Value| v.as_number().cloned().unwrap();
        assert_eq!(
            num(&n(serde_json::json!(1700000000123456789u64))),
            "1700000000123456789"
        );
        assert_eq!(num(&n(serde_json::json!(-3))), "-3");
        assert_eq!(num(&n(serde_json::json!(0.5))), "0.5000");
        assert_eq!(num(&n(serde_json::json!(2.5e7))), "2.5000e7");
        assert_eq!(bytes(512), "512 B");
        assert_eq!(bytes(3 << 20), "3.00 MiB");
    }

    #[test]
    fn dimension_names_come_from_info_json() {
        let j = |v| serde_json::json!(v);
        assert_eq!(
            dim_names(&j(["x", "y"]), &[2]),
            Some(vec!["x".into(), "y".into()])
        );
        assert_eq!(dim_names(&j(["x", "y"]), &[3]), None);
        assert_eq!(
            dim_names(&j(["points", "xyz"]), &[256, 3]),
            Some(vec!["x".into(), "y".into(), "z".into()])
        );
        assert_eq!(dim_names(&j(["points", "neighbors"]), &[256, 10]), None);
        assert_eq!(dim_names(&serde_json::json!(null), &[1]), None);
    }
}
