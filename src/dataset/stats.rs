//! Per-feature statistics in LeRobot's `stats.json` format: per dimension `min`, `max`,
//! `mean`, `std` (population, as numpy's default), `count` (frames) and the quantiles
//! `q01 q10 q50 q90 q99` that LeRobot >= 0.4's QUANTILES normalization reads.
//!
//! A feature's dimensions are its last axis: `observation.state` [8] has 8, the cloud
//! `observation.points` [N, 3] has 3 (x, y, z over every point of every frame), a scalar column
//! has 1. Each episode is summed in two passes (exact integer sums, f64 deviations); episodes
//! are merged with Chan's parallel formula, so the dataset's stats do not depend on how
//! episodes fall into files. Strings and booleans get no stats; a null or a non-finite float
//! is an error naming the column and episode (it would poison normalization silently).
//!
//! An episode's quantiles are exact: numpy's default `linear` method ([`quantile_linear`]) over
//! the episode's values of that dimension, in f64. The dataset's quantiles merge them as
//! LeRobot's `aggregate_feature_stats` does since its fix of the count-weighted mean (which
//! has no quantile meaning): the minimum over episodes for `q01 q10 q50`, the maximum for
//! `q90 q99` — a conservative envelope, not the quantile of all frames.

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
    /// `quantiles[k][d]`: quantile [`QUANTILES`]`[k]` of dimension `d`.
    pub quantiles: [Vec<f64>; QUANTILE_COUNT],
    /// Sum of squared deviations per dimension (kept for merging).
    m2: Vec<f64>,
}

/// How many quantiles each feature carries.
pub const QUANTILE_COUNT: usize = 5;

/// LeRobot's quantiles (`DEFAULT_QUANTILES`) and their `stats.json` keys, in LeRobot's order.
pub const QUANTILES: [(&str, f64); QUANTILE_COUNT] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// numpy's default (`method="linear"`) quantile `q` of ascending `sorted` values, computed as
/// numpy computes it: virtual index `n q + (1 - q) - 1` (= (n - 1) q), linear interpolation
/// between its floor and the next value, from the upper one when the fraction is >= 0.5.
/// `None` for no values.
pub fn quantile_linear(sorted: &[f64], q: f64) -> Option<f64> {
    let (lo, hi, t) = quantile_position(sorted.len(), q)?;
    let (a, b) = (*sorted.get(lo)?, *sorted.get(hi)?);
    Some(lerp(a, b - a, b, t))
}

/// [`quantile_linear`] of integers: the difference of the two neighbours is taken exactly
/// (as numpy does in the integer dtype) before the f64 interpolation.
pub fn quantile_linear_int(sorted: &[i128], q: f64) -> Option<f64> {
    let (lo, hi, t) = quantile_position(sorted.len(), q)?;
    let (a, b) = (*sorted.get(lo)?, *sorted.get(hi)?);
    Some(lerp(a as f64, b.saturating_sub(a) as f64, b as f64, t))
}

/// numpy's `_lerp`: a + (b - a) t, or b - (b - a)(1 - t) for t >= 0.5.
fn lerp(a: f64, diff: f64, b: f64, t: f64) -> f64 {
    if t >= 0.5 {
        b - diff * (1.0 - t)
    } else {
        a + diff * t
    }
}

/// The two indices and the fraction numpy interpolates between (alpha = beta = 1).
fn quantile_position(n: usize, q: f64) -> Option<(usize, usize, f64)> {
    if n == 0 {
        return None;
    }
    // numpy: n q + (alpha + q (1 - alpha - beta)) - 1 with alpha = beta = 1; q (1 - 1 - 1)
    // is exactly -q, so the same roundings as numpy's.
    let v = n as f64 * q + (1.0 - q) - 1.0;
    let last = n - 1;
    if v >= last as f64 {
        return Some((last, last, 0.0));
    }
    if v < 0.0 {
        return Some((0, 0, 0.0));
    }
    let lo = v.floor();
    let i = lo as usize;
    Some((i, (i + 1).min(last), v - lo))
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
        // LeRobot's envelope: lower quantiles (<= q50) take the minimum, upper the maximum.
        for (k, ((_, q), theirs)) in QUANTILES.iter().zip(&other.quantiles).enumerate() {
            let mine = &mut self.quantiles[k];
            let low = *q <= 0.5;
            for (a, b) in mine.iter_mut().zip(theirs) {
                *a = if low { a.min(*b) } else { a.max(*b) };
            }
        }
        self.count = self.count.saturating_add(other.count);
        self.values_per_dim = self.values_per_dim.saturating_add(other.values_per_dim);
        Ok(())
    }

    /// LeRobot's JSON form: `{"min": [..], "max": [..], "mean": [..], "std": [..],
    /// "count": [n], "q01": [..], .. "q99": [..]}`.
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
        let mut map = serde_json::Map::new();
        map.insert("min".into(), Value::from(min));
        map.insert("max".into(), Value::from(max));
        map.insert("mean".into(), json!(self.mean));
        map.insert("std".into(), json!(self.std));
        map.insert("count".into(), json!([self.count]));
        for ((key, _), v) in QUANTILES.iter().zip(&self.quantiles) {
            map.insert((*key).into(), json!(v));
        }
        Value::Object(map)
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
    // Each dimension's values, for its exact quantiles.
    let mut by_dim: Vec<Vec<f64>> = vec![Vec::with_capacity(rows); dims];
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
        if let Some(col) = by_dim.get_mut(d) {
            col.push(v);
        }
    }
    let per_dim = by_dim.first().map_or(0, Vec::len) as u64;
    let mean: Vec<f64> = sum.iter().map(|s| s / per_dim.max(1) as f64).collect();
    let mut m2 = vec![0f64; dims];
    for (i, v) in values.enumerate() {
        let d = i % dims;
        let e = v - mean[d];
        m2[d] += e * e;
    }
    let quantiles = per_quantile(
        &mut by_dim,
        |col| col.sort_unstable_by(f64::total_cmp),
        quantile_linear,
    );
    Ok(finish(
        Extremes::Float { min, max },
        mean,
        m2,
        quantiles,
        rows,
        per_dim,
    ))
}

fn int_stats<T: Copy + Into<i128>>(values: &[T], dims: usize, rows: usize) -> FeatureStats {
    let mut sum = vec![0i128; dims];
    let mut min = vec![i128::MAX; dims];
    let mut max = vec![i128::MIN; dims];
    let mut by_dim: Vec<Vec<i128>> = vec![Vec::with_capacity(rows); dims];
    for (i, v) in values.iter().enumerate() {
        let v: i128 = (*v).into();
        let d = i % dims;
        sum[d] = sum[d].saturating_add(v);
        min[d] = min[d].min(v);
        max[d] = max[d].max(v);
        if let Some(col) = by_dim.get_mut(d) {
            col.push(v);
        }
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
    let quantiles = per_quantile(&mut by_dim, |col| col.sort_unstable(), quantile_linear_int);
    finish(
        Extremes::Int { min, max },
        mean,
        m2,
        quantiles,
        rows,
        per_dim,
    )
}

/// Sorts every dimension's values and takes [`QUANTILES`] of each: `[quantile][dimension]`.
fn per_quantile<V>(
    by_dim: &mut [Vec<V>],
    sort: impl Fn(&mut Vec<V>),
    quantile: impl Fn(&[V], f64) -> Option<f64>,
) -> [Vec<f64>; QUANTILE_COUNT] {
    by_dim.iter_mut().for_each(&sort);
    QUANTILES.map(|(_, q)| {
        by_dim
            .iter()
            // A dimension has values whenever the column has rows (checked by the caller).
            .map(|col| quantile(col, q).unwrap_or(f64::NAN))
            .collect()
    })
}

fn finish(
    extremes: Extremes,
    mean: Vec<f64>,
    m2: Vec<f64>,
    quantiles: [Vec<f64>; QUANTILE_COUNT],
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
        quantiles,
        m2,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::array::{Float32Array, Int64Array};
    use std::sync::Arc;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs().max(1.0)
    }

    /// Values numpy gives (`np.quantile(x, q)`, numpy 2.x, default `linear`).
    #[test]
    fn quantiles_match_numpy_on_hand_values() {
        let x = [1.0, 2.0, 3.0, 4.0];
        // np.quantile([1, 2, 3, 4], [0.1, 0.5]) == [1.3, 2.5]
        assert!(close(quantile_linear(&x, 0.1).unwrap(), 1.3));
        assert!(close(quantile_linear(&x, 0.5).unwrap(), 2.5));
        // np.quantile([1, 2, 3, 4], [0.01, 0.9, 0.99]) == [1.03, 3.7, 3.97]
        assert!(close(quantile_linear(&x, 0.01).unwrap(), 1.03));
        assert!(close(quantile_linear(&x, 0.9).unwrap(), 3.7));
        assert!(close(quantile_linear(&x, 0.99).unwrap(), 3.97));
        // The ends, one value, none.
        assert_eq!(quantile_linear(&x, 0.0), Some(1.0));
        assert_eq!(quantile_linear(&x, 1.0), Some(4.0));
        assert_eq!(quantile_linear(&[7.5], 0.99), Some(7.5));
        assert_eq!(quantile_linear(&[], 0.5), None);
        // np.quantile([0, 10], 0.01) == 0.1; np.percentile(range(101), 37) == 37.0
        assert!(close(quantile_linear(&[0.0, 10.0], 0.01).unwrap(), 0.1));
        let hundred: Vec<f64> = (0..=100).map(f64::from).collect();
        assert!(close(quantile_linear(&hundred, 0.37).unwrap(), 37.0));
        // Integers: the neighbours' difference is exact even near 1.7e18 (f64 ulp 256):
        // np.quantile(np.array([1700000000000000000, 1700000000000001000]), 0.5)
        //   == 1.7000000000000005e18
        let big = [1_700_000_000_000_000_000i128, 1_700_000_000_000_001_000];
        assert_eq!(
            quantile_linear_int(&big, 0.5),
            Some(1_700_000_000_000_000_500.0)
        );
        assert!(close(quantile_linear_int(&[3, 5], 0.1).unwrap(), 3.2));
    }

    #[test]
    fn column_quantiles_are_per_dimension_and_merge_as_an_envelope() {
        // Two dimensions, rows unsorted: dim 0 = 4 3 2 1, dim 1 = 10 40 20 30.
        let v = Float32Array::from(vec![4.0, 10.0, 3.0, 40.0, 2.0, 20.0, 1.0, 30.0]);
        let field = Arc::new(arrow::datatypes::Field::new(
            "item",
            DataType::Float32,
            false,
        ));
        let col: ArrayRef = Arc::new(FixedSizeListArray::new(field, 2, Arc::new(v), None));
        let a = column_stats(&col, "v", "test").unwrap().unwrap();
        // q10 of [1 2 3 4] = 1.3, of [10 20 30 40] = 13; q90 = 3.7 and 37.
        assert!(close(a.quantiles[1][0], 1.3) && close(a.quantiles[1][1], 13.0));
        assert!(close(a.quantiles[3][0], 3.7) && close(a.quantiles[3][1], 37.0));
        assert!(close(a.quantiles[2][0], 2.5) && close(a.quantiles[2][1], 25.0));
        let ints: ArrayRef = Arc::new(Int64Array::from(vec![5, 1, 3]));
        let mut b = column_stats(&ints, "i", "test").unwrap().unwrap();
        assert_eq!(b.quantiles[2], vec![3.0]);
        let c = column_stats(
            &(Arc::new(Int64Array::from(vec![10, 20])) as ArrayRef),
            "i",
            "t",
        )
        .unwrap()
        .unwrap();
        b.merge(&c, "i").unwrap();
        // Lower quantiles: the smaller episode value; upper: the larger.
        assert_eq!(b.quantiles[2], vec![3.0]); // min(3, 15)
        assert!(close(b.quantiles[0][0], 1.04)); // min(1.04, 10.1)
        assert!(close(b.quantiles[4][0], 19.9)); // max(4.96, 19.9)
        let j = b.to_json();
        for (k, _) in QUANTILES {
            assert!(j[k].is_array(), "{k}");
        }
    }
}
