//! Per-feature statistics in LeRobot's `stats.json` format: per dimension `min`, `max`,
//! `mean`, `std` (population, as numpy's default) and `count` (frames).
//!
//! A feature's dimensions are its last axis: `observation.state` [8] has 8, the cloud
//! `observation.points` [N, 3] has 3 (x, y, z over every point of every frame), a scalar column
//! has 1. Each episode is summed in two passes (exact integer sums, f64 deviations); episodes
//! are merged with Chan's parallel formula, so the dataset's stats do not depend on how
//! episodes fall into files. Strings and booleans get no stats; a null or a non-finite float
//! is an error naming the column and episode (it would poison normalization silently).

use arrow::array::{Array, ArrayRef, AsArray, FixedSizeListArray, RecordBatch};
use arrow::datatypes::{
    DataType, Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, UInt8Type,
    UInt16Type, UInt32Type, UInt64Type,
};
use serde::Serialize;
use serde_json::{Value, json};

use super::error::{DatasetError, Result};
use super::ordered::OrderedMap;
use super::schema::leaf_and_shape;

/// Exact per-dimension extremes: integers as integers, floats as f64.
#[derive(Debug, Clone, PartialEq)]
pub enum Extremes {
    Int { min: Vec<i128>, max: Vec<i128> },
    Float { min: Vec<f64>, max: Vec<f64> },
}

/// Statistics of one feature.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    pub extremes: Extremes,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Frames (rows), LeRobot's `count`.
    pub count: u64,
    /// Values per dimension (rows x the product of the other axes).
    pub values_per_dim: u64,
    /// Sum of squared deviations per dimension (kept for merging).
    m2: Vec<f64>,
}

impl FeatureStats {
    pub fn dims(&self) -> usize {
        self.mean.len()
    }

    /// Merges another part of the same feature (Chan et al.).
    pub fn merge(&mut self, other: &FeatureStats, column: &str) -> Result<()> {
        if other.dims() != self.dims() {
            return Err(DatasetError::column(
                "stats",
                column,
                format!("{} dimensions vs {}", other.dims(), self.dims()),
            ));
        }
        let na = self.values_per_dim as f64;
        let nb = other.values_per_dim as f64;
        let n = na + nb;
        if nb == 0.0 {
            return Ok(());
        }
        for d in 0..self.dims() {
            let (ma, mb) = (self.mean[d], other.mean[d]);
            let delta = mb - ma;
            self.mean[d] = ma + delta * (nb / n);
            self.m2[d] += other.m2[d] + delta * delta * (na * nb / n);
            self.std[d] = (self.m2[d] / n).max(0.0).sqrt();
        }
        match (&mut self.extremes, &other.extremes) {
            (
                Extremes::Int { min, max },
                Extremes::Int {
                    min: omin,
                    max: omax,
                },
            ) => {
                min.iter_mut()
                    .zip(omin)
                    .for_each(|(a, b)| *a = (*a).min(*b));
                max.iter_mut()
                    .zip(omax)
                    .for_each(|(a, b)| *a = (*a).max(*b));
            }
            (
                Extremes::Float { min, max },
                Extremes::Float {
                    min: omin,
                    max: omax,
                },
            ) => {
                min.iter_mut().zip(omin).for_each(|(a, b)| *a = a.min(*b));
                max.iter_mut().zip(omax).for_each(|(a, b)| *a = a.max(*b));
            }
            _ => {
                return Err(DatasetError::column(
                    "stats",
                    column,
                    "integer and float stats cannot merge",
                ));
            }
        }
        self.count = self.count.saturating_add(other.count);
        self.values_per_dim = self.values_per_dim.saturating_add(other.values_per_dim);
        Ok(())
    }

    /// LeRobot's JSON form: `{"min": [..], "max": [..], "mean": [..], "std": [..], "count": [n]}`.
    pub fn to_json(&self) -> Value {
        let (min, max): (Vec<Value>, Vec<Value>) = match &self.extremes {
            Extremes::Int { min, max } => (
                min.iter().map(|v| int_json(*v)).collect(),
                max.iter().map(|v| int_json(*v)).collect(),
            ),
            Extremes::Float { min, max } => (
                min.iter().map(|v| json!(v)).collect(),
                max.iter().map(|v| json!(v)).collect(),
            ),
        };
        json!({
            "min": min,
            "max": max,
            "mean": self.mean,
            "std": self.std,
            "count": [self.count],
        })
    }

    /// Extremes as f64 (for tables that store them as doubles).
    pub fn min_f64(&self) -> Vec<f64> {
        match &self.extremes {
            Extremes::Int { min, .. } => min.iter().map(|v| *v as f64).collect(),
            Extremes::Float { min, .. } => min.clone(),
        }
    }

    pub fn max_f64(&self) -> Vec<f64> {
        match &self.extremes {
            Extremes::Int { max, .. } => max.iter().map(|v| *v as f64).collect(),
            Extremes::Float { max, .. } => max.clone(),
        }
    }
}

fn int_json(v: i128) -> Value {
    if let Ok(i) = i64::try_from(v) {
        json!(i)
    } else if let Ok(u) = u64::try_from(v) {
        json!(u)
    } else {
        json!(v as f64)
    }
}

/// Stats of every numeric feature, in column order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DatasetStats {
    pub features: Vec<(String, FeatureStats)>,
}

impl DatasetStats {
    /// Stats of one episode's batch. `context` names the episode in errors.
    pub fn of_batch(batch: &RecordBatch, context: &str) -> Result<DatasetStats> {
        if batch.num_rows() == 0 {
            return Err(DatasetError::schema(context, "no rows to compute stats of"));
        }
        let schema = batch.schema();
        let mut features = Vec::new();
        for (field, col) in schema.fields().iter().zip(batch.columns()) {
            if let Some(s) = column_stats(col, field.name(), context)? {
                features.push((field.name().clone(), s));
            }
        }
        Ok(DatasetStats { features })
    }

    pub fn get(&self, name: &str) -> Option<&FeatureStats> {
        self.features
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, s)| s)
    }

    /// Merges another episode's stats (same features, same order).
    pub fn merge(&mut self, other: &DatasetStats) -> Result<()> {
        if self.features.is_empty() {
            self.features = other.features.clone();
            return Ok(());
        }
        if self.features.len() != other.features.len() {
            return Err(DatasetError::schema(
                "stats",
                "episodes with different numeric columns",
            ));
        }
        for ((name, a), (oname, b)) in self.features.iter_mut().zip(&other.features) {
            if name != oname {
                return Err(DatasetError::schema(
                    "stats",
                    format!("column `{oname}` where `{name}` was"),
                ));
            }
            a.merge(b, name)?;
        }
        Ok(())
    }

    /// The `stats.json` document.
    pub fn to_json(&self) -> OrderedMap<Value> {
        OrderedMap(
            self.features
                .iter()
                .map(|(n, s)| (n.clone(), s.to_json()))
                .collect(),
        )
    }
}

impl Serialize for DatasetStats {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        self.to_json().serialize(s)
    }
}

/// Stats of one column; `None` for columns without numeric stats.
pub fn column_stats(col: &ArrayRef, name: &str, context: &str) -> Result<Option<FeatureStats>> {
    let Some((leaf_type, shape)) = leaf_and_shape(col.data_type()) else {
        return Ok(None);
    };
    let dims = shape.last().copied().unwrap_or(1).max(1);
    let rows = col.len();
    let mut a: &ArrayRef = col;
    loop {
        if a.null_count() > 0 {
            return Err(DatasetError::column(context, name, "has nulls"));
        }
        match a.data_type() {
            DataType::FixedSizeList(..) => {
                let l: &FixedSizeListArray = a.as_fixed_size_list();
                a = l.values();
            }
            _ => break,
        }
    }
    let leaf = a;
    let s = match leaf_type {
        DataType::Float32 => float_stats(
            leaf.as_primitive::<Float32Type>()
                .values()
                .iter()
                .map(|v| f64::from(*v)),
            dims,
            rows,
            name,
            context,
        )?,
        DataType::Float64 => float_stats(
            leaf.as_primitive::<Float64Type>().values().iter().copied(),
            dims,
            rows,
            name,
            context,
        )?,
        DataType::Int8 => int_stats(leaf.as_primitive::<Int8Type>().values(), dims, rows),
        DataType::Int16 => int_stats(leaf.as_primitive::<Int16Type>().values(), dims, rows),
        DataType::Int32 => int_stats(leaf.as_primitive::<Int32Type>().values(), dims, rows),
        DataType::Int64 => int_stats(leaf.as_primitive::<Int64Type>().values(), dims, rows),
        DataType::UInt8 => int_stats(leaf.as_primitive::<UInt8Type>().values(), dims, rows),
        DataType::UInt16 => int_stats(leaf.as_primitive::<UInt16Type>().values(), dims, rows),
        DataType::UInt32 => int_stats(leaf.as_primitive::<UInt32Type>().values(), dims, rows),
        DataType::UInt64 => int_stats(leaf.as_primitive::<UInt64Type>().values(), dims, rows),
        _ => return Ok(None),
    };
    Ok(Some(s))
}

fn float_stats(
    values: impl Iterator<Item = f64> + Clone,
    dims: usize,
    rows: usize,
    name: &str,
    context: &str,
) -> Result<FeatureStats> {
    let mut sum = vec![0f64; dims];
    let mut min = vec![f64::INFINITY; dims];
    let mut max = vec![f64::NEG_INFINITY; dims];
    let mut n: usize = 0;
    for (i, v) in values.clone().enumerate() {
        if !v.is_finite() {
            return Err(DatasetError::column(
                context,
                name,
                format!("non-finite value {v} (value {i} of the column)"),
            ));
        }
        let d = i % dims;
        sum[d] += v;
        min[d] = min[d].min(v);
        max[d] = max[d].max(v);
        n += 1;
    }
    let per_dim = (n / dims) as u64;
    let mean: Vec<f64> = sum.iter().map(|s| s / per_dim.max(1) as f64).collect();
    let mut m2 = vec![0f64; dims];
    for (i, v) in values.enumerate() {
        let d = i % dims;
        let e = v - mean[d];
        m2[d] += e * e;
    }
    Ok(finish(
        Extremes::Float { min, max },
        mean,
        m2,
        rows,
        per_dim,
    ))
}

fn int_stats<T: Copy + Into<i128>>(values: &[T], dims: usize, rows: usize) -> FeatureStats {
    let mut sum = vec![0i128; dims];
    let mut min = vec![i128::MAX; dims];
    let mut max = vec![i128::MIN; dims];
    for (i, v) in values.iter().enumerate() {
        let v: i128 = (*v).into();
        let d = i % dims;
        sum[d] = sum[d].saturating_add(v);
        min[d] = min[d].min(v);
        max[d] = max[d].max(v);
    }
    let per_dim = (values.len() / dims) as u64;
    let n = i128::from(per_dim.max(1));
    // mean = whole + frac with whole an exact integer, so a deviation (v - whole) is exact
    // even for nanosecond stamps near 1.7e18, which f64 cannot hold to the unit.
    let whole: Vec<i128> = sum.iter().map(|s| s.div_euclid(n)).collect();
    let frac: Vec<f64> = sum
        .iter()
        .map(|s| s.rem_euclid(n) as f64 / n as f64)
        .collect();
    let mean: Vec<f64> = whole
        .iter()
        .zip(&frac)
        .map(|(w, f)| *w as f64 + f)
        .collect();
    let mut m2 = vec![0f64; dims];
    for (i, v) in values.iter().enumerate() {
        let v: i128 = (*v).into();
        let d = i % dims;
        let e = (v - whole[d]) as f64 - frac[d];
        m2[d] += e * e;
    }
    finish(Extremes::Int { min, max }, mean, m2, rows, per_dim)
}

fn finish(
    extremes: Extremes,
    mean: Vec<f64>,
    m2: Vec<f64>,
    rows: usize,
    per_dim: u64,
) -> FeatureStats {
    let n = per_dim.max(1) as f64;
    let std = m2.iter().map(|m| (m / n).max(0.0).sqrt()).collect();
    FeatureStats {
        extremes,
        mean,
        std,
        count: rows as u64,
        values_per_dim: per_dim,
        m2,
    }
}
