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
//! the episode's values of that dimension, in f64, found without holding them: by exact radix
//! selection over passes of the episode's row groups ([`super::rank`], [`EpisodeStats`]; issue
//! 12 item 5), bit for bit the values a sort gives. The dataset's quantiles merge them as
//! LeRobot's `aggregate_feature_stats` does since its fix of the count-weighted mean (which
//! has no quantile meaning): the minimum over episodes for `q01 q10 q50`, the maximum for
//! `q90 q99` — a conservative envelope, not the quantile of all frames.

use arrow::array::{Array, ArrayRef, AsArray, FixedSizeListArray, RecordBatch};
use arrow::datatypes::{
    DataType, Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, Schema,
    UInt8Type, UInt16Type, UInt32Type, UInt64Type,
};
use serde::Serialize;
use serde_json::{Value, json};

use super::error::{DatasetError, Result};
use super::ordered::OrderedMap;
use super::rank::{RankSelect, float_key, float_of_key, int_key};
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
        let mut s = EpisodeStats::new(&batch.schema(), batch.num_rows() as u64, context)?;
        loop {
            s.add(batch)?;
            if s.end_pass()?.is_empty() {
                return Ok(s.finish());
            }
        }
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
    let Some(mut acc) = ColumnAcc::new(name, col.data_type(), col.len() as u64, context) else {
        return Ok(None);
    };
    loop {
        acc.feed(col);
        acc.end_pass()?;
        if !acc.needs_pass() {
            break;
        }
    }
    Ok(acc.finish())
}

/// The leaf types that get stats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Leaf {
    F32,
    F64,
    I8,
    I16,
    I32,
    I64,
    U8,
    U16,
    U32,
    U64,
}

impl Leaf {
    fn of(dt: &DataType) -> Option<Leaf> {
        Some(match dt {
            DataType::Float32 => Leaf::F32,
            DataType::Float64 => Leaf::F64,
            DataType::Int8 => Leaf::I8,
            DataType::Int16 => Leaf::I16,
            DataType::Int32 => Leaf::I32,
            DataType::Int64 => Leaf::I64,
            DataType::UInt8 => Leaf::U8,
            DataType::UInt16 => Leaf::U16,
            DataType::UInt32 => Leaf::U32,
            DataType::UInt64 => Leaf::U64,
            _ => return None,
        })
    }

    /// Key bits ([`super::rank`]).
    fn bits(self) -> u32 {
        match self {
            Leaf::I8 | Leaf::U8 => 8,
            Leaf::I16 | Leaf::U16 => 16,
            Leaf::F32 | Leaf::I32 | Leaf::U32 => 32,
            Leaf::F64 | Leaf::I64 | Leaf::U64 => 64,
        }
    }

    fn int_min(self) -> i128 {
        match self {
            Leaf::I8 => i128::from(i8::MIN),
            Leaf::I16 => i128::from(i16::MIN),
            Leaf::I32 => i128::from(i32::MIN),
            Leaf::I64 => i128::from(i64::MIN),
            _ => 0,
        }
    }
}

/// Running sums of one column.
#[derive(Debug, Clone)]
enum Sums {
    Float {
        sum: Vec<f64>,
        min: Vec<f64>,
        max: Vec<f64>,
    },
    Int {
        sum: Vec<i128>,
        min: Vec<i128>,
        max: Vec<i128>,
        /// The exact integer part of the mean (after pass 0), see [`ColumnAcc::end_pass`].
        whole: Vec<i128>,
        frac: Vec<f64>,
    },
}

/// One column's stats, computed over passes of its values in row order (issue 12 item 5: an
/// episode is read by row groups, never held whole). Pass 0 sums (exactly as one loop over the
/// whole column would, in the same order) and checks; pass 1 sums squared deviations from the
/// mean; every pass narrows the exact quantiles ([`RankSelect`]). The results are bit for bit
/// those of sorting the whole column.
#[derive(Debug, Clone)]
struct ColumnAcc {
    name: String,
    context: String,
    /// `None`: checked for nulls only (booleans, half floats, ...).
    leaf: Option<Leaf>,
    dims: usize,
    rows: u64,
    per_dim: u64,
    pass: u32,
    /// Leaf values seen in this pass.
    seen: u64,
    null_error: Option<String>,
    value_error: Option<String>,
    sums: Sums,
    mean: Vec<f64>,
    m2: Vec<f64>,
    /// Per dimension: the ranks of [`QUANTILES`]' two neighbours each.
    select: Vec<RankSelect>,
}

impl ColumnAcc {
    /// `None` for a column without stats or null checks (strings).
    fn new(name: &str, dt: &DataType, rows: u64, context: &str) -> Option<ColumnAcc> {
        let (leaf_type, shape) = leaf_and_shape(dt)?;
        let leaf = Leaf::of(&leaf_type);
        let dims = shape.last().copied().unwrap_or(1).max(1);
        let values: u64 = shape.iter().map(|s| *s as u64).product();
        let per_dim = rows.saturating_mul(values / dims as u64);
        let ranks: Vec<u64> = QUANTILES
            .iter()
            .flat_map(|(_, q)| match quantile_position(per_dim as usize, *q) {
                Some((lo, hi, _)) => [lo as u64, hi as u64],
                None => [0, 0],
            })
            .collect();
        let bits = leaf.map_or(8, Leaf::bits);
        let sums = match leaf {
            Some(Leaf::F32 | Leaf::F64) => Sums::Float {
                sum: vec![0.0; dims],
                min: vec![f64::INFINITY; dims],
                max: vec![f64::NEG_INFINITY; dims],
            },
            _ => Sums::Int {
                sum: vec![0; dims],
                min: vec![i128::MAX; dims],
                max: vec![i128::MIN; dims],
                whole: Vec::new(),
                frac: Vec::new(),
            },
        };
        Some(ColumnAcc {
            name: name.to_string(),
            context: context.to_string(),
            leaf,
            dims,
            rows,
            per_dim,
            pass: 0,
            seen: 0,
            null_error: None,
            value_error: None,
            sums,
            mean: vec![0.0; dims],
            m2: vec![0.0; dims],
            select: (0..dims)
                .map(|_| RankSelect::new(bits, per_dim, &ranks))
                .collect(),
        })
    }

    fn needs_pass(&self) -> bool {
        self.leaf.is_some() && (self.pass < 2 || self.select.iter().any(RankSelect::pending))
    }

    /// The next rows of this pass.
    fn feed(&mut self, col: &ArrayRef) {
        if self.null_error.is_some() || self.value_error.is_some() {
            return;
        }
        let mut a: &ArrayRef = col;
        loop {
            if a.null_count() > 0 {
                self.null_error = Some("has nulls".into());
                return;
            }
            match a.data_type() {
                DataType::FixedSizeList(..) => {
                    let l: &FixedSizeListArray = a.as_fixed_size_list();
                    a = l.values();
                }
                _ => break,
            }
        }
        let Some(leaf) = self.leaf else { return };
        match leaf {
            Leaf::F32 => self.floats(a.as_primitive::<Float32Type>().values(), f64::from, |v| {
                float_key(u64::from(v.to_bits()), 32)
            }),
            Leaf::F64 => self.floats(
                a.as_primitive::<Float64Type>().values(),
                |v| v,
                |v| float_key(v.to_bits(), 64),
            ),
            Leaf::I8 => self.ints(a.as_primitive::<Int8Type>().values()),
            Leaf::I16 => self.ints(a.as_primitive::<Int16Type>().values()),
            Leaf::I32 => self.ints(a.as_primitive::<Int32Type>().values()),
            Leaf::I64 => self.ints(a.as_primitive::<Int64Type>().values()),
            Leaf::U8 => self.ints(a.as_primitive::<UInt8Type>().values()),
            Leaf::U16 => self.ints(a.as_primitive::<UInt16Type>().values()),
            Leaf::U32 => self.ints(a.as_primitive::<UInt32Type>().values()),
            Leaf::U64 => self.ints(a.as_primitive::<UInt64Type>().values()),
        }
    }

    fn floats<T: Copy>(&mut self, values: &[T], to_f64: impl Fn(T) -> f64, key: impl Fn(T) -> u64) {
        let dims = self.dims;
        let mut d = (self.seen % dims as u64) as usize;
        let pass = self.pass;
        let Sums::Float { sum, min, max } = &mut self.sums else {
            return;
        };
        for (i, &raw) in values.iter().enumerate() {
            let v = to_f64(raw);
            match pass {
                0 => {
                    if !v.is_finite() {
                        let at = self.seen + i as u64;
                        self.value_error =
                            Some(format!("non-finite value {v} (value {at} of the column)"));
                        return;
                    }
                    sum[d] += v;
                    min[d] = min[d].min(v);
                    max[d] = max[d].max(v);
                }
                1 => {
                    let e = v - self.mean[d];
                    self.m2[d] += e * e;
                }
                _ => {}
            }
            if let Some(s) = self.select.get_mut(d) {
                s.feed(key(raw));
            }
            d += 1;
            if d == dims {
                d = 0;
            }
        }
        self.seen += values.len() as u64;
    }

    fn ints<T: Copy + Into<i128>>(&mut self, values: &[T]) {
        let dims = self.dims;
        let type_min = self.leaf.map_or(0, Leaf::int_min);
        let mut d = (self.seen % dims as u64) as usize;
        let pass = self.pass;
        let Sums::Int {
            sum,
            min,
            max,
            whole,
            frac,
        } = &mut self.sums
        else {
            return;
        };
        for &raw in values {
            let v: i128 = raw.into();
            match pass {
                0 => {
                    sum[d] = sum[d].saturating_add(v);
                    min[d] = min[d].min(v);
                    max[d] = max[d].max(v);
                }
                1 => {
                    let e = (v - whole[d]) as f64 - frac[d];
                    self.m2[d] += e * e;
                }
                _ => {}
            }
            if let Some(s) = self.select.get_mut(d) {
                s.feed(int_key(v, type_min));
            }
            d += 1;
            if d == dims {
                d = 0;
            }
        }
        self.seen += values.len() as u64;
    }

    /// Ends a pass: its error (pass 0), the mean (after pass 0), the next quantile probes.
    fn end_pass(&mut self) -> Result<()> {
        if let Some(e) = self.null_error.take().or_else(|| self.value_error.take()) {
            return Err(DatasetError::column(&self.context, &self.name, e));
        }
        if self.pass == 0 {
            let n = self.per_dim.max(1);
            match &mut self.sums {
                Sums::Float { sum, .. } => {
                    self.mean = sum.iter().map(|s| s / n as f64).collect();
                }
                // mean = whole + frac with whole an exact integer, so a deviation (v - whole)
                // is exact even for nanosecond stamps near 1.7e18, which f64 cannot hold to
                // the unit.
                Sums::Int {
                    sum, whole, frac, ..
                } => {
                    let n = i128::from(n);
                    *whole = sum.iter().map(|s| s.div_euclid(n)).collect();
                    *frac = sum
                        .iter()
                        .map(|s| s.rem_euclid(n) as f64 / n as f64)
                        .collect();
                    self.mean = whole
                        .iter()
                        .zip(frac.iter())
                        .map(|(w, f)| *w as f64 + f)
                        .collect();
                }
            }
        }
        self.select.iter_mut().for_each(RankSelect::end_pass);
        self.pass += 1;
        self.seen = 0;
        Ok(())
    }

    /// The stats (after the last pass); `None` for a column without stats.
    fn finish(self) -> Option<FeatureStats> {
        let leaf = self.leaf?;
        let n = usize::try_from(self.per_dim).unwrap_or(usize::MAX);
        let mut quantiles: [Vec<f64>; QUANTILE_COUNT] = Default::default();
        for s in &self.select {
            let keys = s.keys();
            for (k, (_, q)) in QUANTILES.iter().enumerate() {
                let v = match quantile_position(n, *q) {
                    None => f64::NAN,
                    Some((_, _, t)) => {
                        let (ka, kb) = (keys[2 * k], keys[2 * k + 1]);
                        match leaf {
                            Leaf::F32 => {
                                let f =
                                    |key| f64::from(f32::from_bits(float_of_key(key, 32) as u32));
                                let (a, b) = (f(ka), f(kb));
                                lerp(a, b - a, b, t)
                            }
                            Leaf::F64 => {
                                let f = |key| f64::from_bits(float_of_key(key, 64));
                                let (a, b) = (f(ka), f(kb));
                                lerp(a, b - a, b, t)
                            }
                            _ => {
                                let base = leaf.int_min();
                                let (a, b) = (base + i128::from(ka), base + i128::from(kb));
                                lerp(a as f64, b.saturating_sub(a) as f64, b as f64, t)
                            }
                        }
                    }
                };
                quantiles[k].push(v);
            }
        }
        let extremes = match self.sums {
            Sums::Float { min, max, .. } => Extremes::Float { min, max },
            Sums::Int { min, max, .. } => Extremes::Int { min, max },
        };
        Some(finish(
            extremes,
            self.mean,
            self.m2,
            quantiles,
            usize::try_from(self.rows).unwrap_or(usize::MAX),
            self.per_dim,
        ))
    }
}

/// One episode's stats fed row group by row group, in passes: feed every batch of the
/// episode in row order ([`EpisodeStats::add`]), end the pass; repeat with the columns
/// [`EpisodeStats::end_pass`] names until it names none. A float or integer column needs 2
/// or 3 passes; memory does not grow with the episode.
#[derive(Debug, Clone)]
pub struct EpisodeStats {
    columns: Vec<ColumnAcc>,
}

impl EpisodeStats {
    /// For an episode of `rows` rows of `schema`; `context` names it in errors.
    pub fn new(schema: &Schema, rows: u64, context: &str) -> Result<EpisodeStats> {
        if rows == 0 {
            return Err(DatasetError::schema(context, "no rows to compute stats of"));
        }
        Ok(EpisodeStats {
            columns: schema
                .fields()
                .iter()
                .filter_map(|f| ColumnAcc::new(f.name(), f.data_type(), rows, context))
                .collect(),
        })
    }

    /// The next rows of this pass (a batch with at least the columns the pass needs).
    pub fn add(&mut self, batch: &RecordBatch) -> Result<()> {
        for c in &mut self.columns {
            if c.pass > 0 && !c.needs_pass() {
                continue;
            }
            let col = batch.column_by_name(&c.name).ok_or_else(|| {
                DatasetError::schema(&c.context, format!("no column `{}`", c.name))
            })?;
            c.feed(col);
        }
        Ok(())
    }

    /// Ends a pass; the columns the next pass needs, in column order (none: done). The first
    /// pass's error is the first column's (nulls, a non-finite float).
    pub fn end_pass(&mut self) -> Result<Vec<String>> {
        for c in &mut self.columns {
            if c.pass == 0 || c.needs_pass() {
                c.end_pass()?;
            }
        }
        Ok(self
            .columns
            .iter()
            .filter(|c| c.needs_pass())
            .map(|c| c.name.clone())
            .collect())
    }

    /// The stats, after the last pass.
    pub fn finish(self) -> DatasetStats {
        DatasetStats {
            features: self
                .columns
                .into_iter()
                .filter_map(|c| {
                    let name = c.name.clone();
                    c.finish().map(|s| (name, s))
                })
                .collect(),
        }
    }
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

    /// Stats fed row group by row group equal those of the whole batch, and the quantiles are
    /// those of a sort, past the collect limit, with ties, signed zeros and 1.7e18 stamps.
    #[test]
    fn streamed_stats_equal_whole_batch_stats_and_sorted_quantiles() {
        use arrow::array::UInt8Array;
        use arrow::datatypes::{Field, Schema};
        let rows = 30_000usize;
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut rnd = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        // 3 dims of 3 points a row: 90,000 values per dimension (past the collect limit).
        let pts: Vec<f32> = (0..rows * 9)
            .map(|i| match rnd() % 7 {
                0 => 0.0,
                1 => -0.0,
                2 => (i % 5) as f32,
                _ => (rnd() % 2_000_001) as f32 / 1e6 - 1.0,
            })
            .collect();
        let stamps: Vec<i64> = (0..rows)
            .map(|_| 1_700_000_000_000_000_000 + (rnd() % 1_000_000_000) as i64)
            .collect();
        let bytes: Vec<u8> = (0..rows).map(|_| (rnd() % 256) as u8).collect();
        let item = Arc::new(Field::new("item", DataType::Float32, false));
        let inner =
            FixedSizeListArray::new(item, 3, Arc::new(Float32Array::from(pts.clone())), None);
        let inner_field = Arc::new(Field::new("item", inner.data_type().clone(), false));
        let points = FixedSizeListArray::new(inner_field, 3, Arc::new(inner), None);
        let schema = Arc::new(Schema::new(vec![
            Field::new("p", points.data_type().clone(), false),
            Field::new("t", DataType::Int64, false),
            Field::new("b", DataType::UInt8, false),
        ]));
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(points),
                Arc::new(Int64Array::from(stamps.clone())),
                Arc::new(UInt8Array::from(bytes)),
            ],
        )
        .unwrap();
        let whole = DatasetStats::of_batch(&batch, "test").unwrap();
        let mut s = EpisodeStats::new(&schema, rows as u64, "test").unwrap();
        let mut passes = 0;
        loop {
            for at in (0..rows).step_by(7_001) {
                s.add(&batch.slice(at, 7_001.min(rows - at))).unwrap();
            }
            passes += 1;
            if s.end_pass().unwrap().is_empty() {
                break;
            }
        }
        assert!(passes <= 5, "{passes} passes");
        let streamed = s.finish();
        assert_eq!(format!("{streamed:?}"), format!("{whole:?}"));
        // Against a sort of each dimension (bit for bit, signed zeros included).
        let p = whole.get("p").unwrap();
        for d in 0..3 {
            let mut v: Vec<f64> = pts
                .iter()
                .skip(d)
                .step_by(3)
                .map(|v| f64::from(*v))
                .collect();
            v.sort_unstable_by(f64::total_cmp);
            for (k, (_, q)) in QUANTILES.iter().enumerate() {
                let want = quantile_linear(&v, *q).unwrap();
                assert_eq!(p.quantiles[k][d].to_bits(), want.to_bits(), "dim {d} q{q}");
            }
        }
        let mut t: Vec<i128> = stamps.iter().map(|v| i128::from(*v)).collect();
        t.sort_unstable();
        for (k, (_, q)) in QUANTILES.iter().enumerate() {
            let want = quantile_linear_int(&t, *q).unwrap();
            assert_eq!(whole.get("t").unwrap().quantiles[k][0], want);
        }
        // A non-finite value is an error naming the column, wherever it falls.
        let mut bad = pts;
        bad[8 * 9 + 4] = f32::NAN;
        let item = Arc::new(Field::new("item", DataType::Float32, false));
        let col: ArrayRef = Arc::new(FixedSizeListArray::new(
            item,
            9,
            Arc::new(Float32Array::from(bad)),
            None,
        ));
        let e = column_stats(&col, "p", "ep").unwrap_err().to_string();
        assert!(
            e.contains("non-finite value NaN (value 76 of the column)"),
            "{e}"
        );
    }
}
