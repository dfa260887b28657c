//! `RUN/metrics.csv` (issue 10 "Training"): one row per logged step, written and flushed as it
//! comes; a resume cuts the file back to the checkpoint's step, so a resumed run's file equals an
//! uninterrupted run's (timing columns aside).
//!
//! Header `step,lr,train_loss,val_loss,steps_per_s,elapsed_s`; `val_loss` is empty where it was
//! not computed; floats in Rust's shortest round-trip form (timings to 1e-3).

use std::fs::{self, File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::TrainError;

/// The metrics file, under the run.
pub const METRICS: &str = "metrics.csv";
/// Its header line.
pub const HEADER: &str = "step,lr,train_loss,val_loss,steps_per_s,elapsed_s";

/// One row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricsRow {
    pub step: u64,
    pub lr: f64,
    /// `None` on the untrained network's validation row (step 0).
    pub train_loss: Option<f64>,
    pub val_loss: Option<f64>,
    pub steps_per_s: f64,
    pub elapsed_s: f64,
}

impl MetricsRow {
    /// The row as a CSV line (without the newline).
    pub fn to_line(&self) -> String {
        let opt = |v: Option<f64>| v.map(|v| v.to_string()).unwrap_or_default();
        format!(
            "{},{},{},{},{:.3},{:.3}",
            self.step,
            self.lr,
            opt(self.train_loss),
            opt(self.val_loss),
            self.steps_per_s,
            self.elapsed_s
        )
    }

    /// Parses a CSV line; `None` if it is not a row.
    pub fn parse(line: &str) -> Option<MetricsRow> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 6 {
            return None;
        }
        Some(MetricsRow {
            step: f[0].parse().ok()?,
            lr: f[1].parse().ok()?,
            train_loss: optional(f[2])?,
            val_loss: optional(f[3])?,
            steps_per_s: f[4].parse().ok()?,
            elapsed_s: f[5].parse().ok()?,
        })
    }
}

/// An empty field as `None`, a number as `Some`; anything else is not a row.
fn optional(field: &str) -> Option<Option<f64>> {
    if field.is_empty() {
        Some(None)
    } else {
        field.parse().ok().map(Some)
    }
}

/// `metrics.csv` open for appending.
#[derive(Debug)]
pub struct Metrics {
    path: PathBuf,
    file: File,
}

impl Metrics {
    /// A new file with only the header (an existing one is replaced).
    pub fn create(run: &Path) -> Result<Metrics, TrainError> {
        let path = run.join(METRICS);
        let mut file = File::create(&path).map_err(|e| io(&path, e))?;
        writeln!(file, "{HEADER}")
            .and_then(|()| file.flush())
            .map_err(|e| io(&path, e))?;
        Ok(Metrics { path, file })
    }

    /// The file of a run resumed at `step`: the rows up to and including `step` kept, the rest
    /// (rows of steps after the checkpoint, a line cut by a kill) removed. A missing file is
    /// created; a file with another header is refused.
    pub fn resume(run: &Path, step: u64) -> Result<Metrics, TrainError> {
        let path = run.join(METRICS);
        let text = match fs::read_to_string(&path) {
            Ok(text) => text,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Metrics::create(run),
            Err(e) => return Err(io(&path, e)),
        };
        let keep = kept_len(&text, step).ok_or_else(|| {
            TrainError::Refused(format!(
                "{}: not a metrics file (its first line is not {HEADER:?})",
                path.display()
            ))
        })?;
        let file = OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(|e| io(&path, e))?;
        file.set_len(keep as u64).map_err(|e| io(&path, e))?;
        drop(file);
        let file = OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(|e| io(&path, e))?;
        Ok(Metrics { path, file })
    }

    /// Appends a row and flushes it.
    pub fn append(&mut self, row: &MetricsRow) -> Result<(), TrainError> {
        writeln!(self.file, "{}", row.to_line())
            .and_then(|()| self.file.flush())
            .map_err(|e| io(&self.path, e))
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// The byte length of `text`'s header and complete rows with step ≤ `step` (stopping at the
/// first other line); `None` without the header.
fn kept_len(text: &str, step: u64) -> Option<usize> {
    let header = format!("{HEADER}\n");
    if !text.starts_with(&header) {
        return None;
    }
    let mut keep = header.len();
    for line in text[keep..].split_inclusive('\n') {
        let Some(row) = line.strip_suffix('\n').and_then(MetricsRow::parse) else {
            break;
        };
        if row.step > step {
            break;
        }
        keep += line.len();
    }
    Some(keep)
}

/// The rows of `RUN/metrics.csv` (refusing a line that is not a row).
pub fn read(run: &Path) -> Result<Vec<MetricsRow>, TrainError> {
    let path = run.join(METRICS);
    let text = fs::read_to_string(&path).map_err(|e| io(&path, e))?;
    let mut lines = text.lines();
    if lines.next() != Some(HEADER) {
        return Err(TrainError::Refused(format!(
            "{}: not a metrics file (its first line is not {HEADER:?})",
            path.display()
        )));
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            MetricsRow::parse(line).ok_or_else(|| {
                TrainError::Refused(format!(
                    "{}: line {} is not a row: {line:?}",
                    path.display(),
                    i + 2
                ))
            })
        })
        .collect()
}

fn io(path: &Path, source: std::io::Error) -> TrainError {
    TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}
