//! Ingest frame records <-> one episode's RecordBatch in the ingest schema.

use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, FixedSizeListArray, Float32Array, Int64Array, PrimitiveArray, RecordBatch,
};
use arrow::datatypes::{ArrowPrimitiveType, DataType, Float32Type, UInt8Type};

use super::error::{DatasetError, Result};
use super::provenance::SourceInfo;
use super::schema::{
    ActionKind, COL_ACTION, COL_COLORS, COL_POINTS, COL_STATE, COL_TIMESTAMP, COL_TIMESTAMP_NS,
    IngestShape, STATE_DIM, ingest_schema, item_field,
};

/// One synchronized frame as the ingest stage produces it.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// Tick number k since the episode's first depth stamp (t_k = t_0 + k / rate_hz).
    pub tick: u64,
    /// The depth frame's source stamp (ns).
    pub timestamp_ns: i64,
    /// Exactly N points, metres, robot base frame, in FPS selection order.
    pub points: Vec<[f32; 3]>,
    /// Exactly N RGB colours (same order as `points`) when the pipeline has colour.
    pub colors: Option<Vec<[u8; 3]>>,
    /// EE position 3, quaternion xyzw 4 (w >= 0), gripper 1.
    pub state: [f32; STATE_DIM],
    /// Absolute: position 3 + 6D rotation 6 + gripper 1; relative: ΔA translation 3 +
    /// axis-angle of ΔR 3 + gripper 1.
    pub action: Vec<f32>,
}

/// One input's episode as the ingest stage produces it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    pub task: String,
    pub source: SourceInfo,
    pub frames: Vec<FrameRecord>,
}

/// Checks that `rate_hz` can turn ticks into seconds.
pub fn check_rate(rate_hz: f64) -> Result<()> {
    if rate_hz.is_finite() && rate_hz > 0.0 {
        Ok(())
    } else {
        Err(DatasetError::Option {
            key: "rate_hz",
            reason: format!("{rate_hz} is not a positive finite rate"),
        })
    }
}

/// `timestamp` of tick k: k / rate_hz seconds from the episode start, in f64 then rounded
/// once to f32 (so a dropped tick stays visible as a gap).
pub fn tick_timestamp(tick: u64, rate_hz: f64) -> f32 {
    (tick as f64 / rate_hz) as f32
}

/// The episode's RecordBatch in the ingest schema. `index` = `frame_index`,
/// `episode_index` = `task_index` = 0 until finalize numbers the dataset.
pub fn ingest_batch(
    shape: &IngestShape,
    rate_hz: f64,
    frames: &[FrameRecord],
) -> Result<RecordBatch> {
    ingest_rows(shape, rate_hz, 0, None, frames)
}

/// Rows `first..first + frames.len()` of an episode in the ingest schema (one row group of a
/// part written frame by frame); `last_tick` is the tick of the row before `first`.
pub fn ingest_rows(
    shape: &IngestShape,
    rate_hz: f64,
    first: u64,
    last_tick: Option<u64>,
    frames: &[FrameRecord],
) -> Result<RecordBatch> {
    check_rate(rate_hz)?;
    check_frames(shape, first, last_tick, frames)?;
    let rows = frames.len();
    let n = shape.n_points;
    let schema = ingest_schema(shape)?;

    let frame_index: Vec<i64> = (0..rows as u64)
        .map(|i| i64::try_from(first + i).unwrap_or(i64::MAX))
        .collect();
    let timestamp: Vec<f32> = frames
        .iter()
        .map(|f| tick_timestamp(f.tick, rate_hz))
        .collect();
    let stamps: Vec<i64> = frames.iter().map(|f| f.timestamp_ns).collect();
    let points: Vec<f32> = frames
        .iter()
        .flat_map(|f| f.points.iter().flatten().copied())
        .collect();
    let state: Vec<f32> = frames.iter().flat_map(|f| f.state).collect();
    let action: Vec<f32> = frames
        .iter()
        .flat_map(|f| f.action.iter().copied())
        .collect();

    let mut columns: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from(frame_index.clone())),
        Arc::new(Int64Array::from(vec![0i64; rows])),
        Arc::new(Int64Array::from(frame_index)),
        Arc::new(Float32Array::from(timestamp)),
        Arc::new(Int64Array::from(vec![0i64; rows])),
        Arc::new(Int64Array::from(stamps)),
        nested::<Float32Type>(points, &[n, 3])?,
    ];
    if shape.colors {
        let colors: Vec<u8> = frames
            .iter()
            .flat_map(|f| f.colors.iter().flatten().flatten().copied())
            .collect();
        columns.push(nested::<UInt8Type>(colors, &[n, 3])?);
    }
    columns.push(nested::<Float32Type>(state, &[STATE_DIM])?);
    columns.push(nested::<Float32Type>(action, &[shape.action.dim()])?);
    RecordBatch::try_new(schema, columns).map_err(|e| DatasetError::arrow("ingest batch", e))
}

fn check_frames(
    shape: &IngestShape,
    first: u64,
    mut last: Option<u64>,
    frames: &[FrameRecord],
) -> Result<()> {
    let a = shape.action.dim();
    for (i, f) in frames.iter().enumerate() {
        let frame = usize::try_from(first)
            .unwrap_or(usize::MAX)
            .saturating_add(i);
        let bad = |reason: String| DatasetError::Frame { frame, reason };
        if f.points.len() != shape.n_points {
            return Err(bad(format!(
                "{} points, the schema has {}",
                f.points.len(),
                shape.n_points
            )));
        }
        match (&f.colors, shape.colors) {
            (Some(c), true) if c.len() != shape.n_points => {
                return Err(bad(format!(
                    "{} colours, the schema has {} points",
                    c.len(),
                    shape.n_points
                )));
            }
            (None, true) => return Err(bad("no colours, the schema has them".into())),
            (Some(_), false) => return Err(bad("colours, the schema has none".into())),
            _ => {}
        }
        if f.action.len() != a {
            return Err(bad(format!(
                "action of length {}, {:?} actions have {a}",
                f.action.len(),
                shape.action
            )));
        }
        if let Some(prev) = last
            && f.tick <= prev
        {
            return Err(bad(format!("tick {} does not follow tick {prev}", f.tick)));
        }
        last = Some(f.tick);
    }
    Ok(())
}

/// Nested non-null fixed-size lists of `dims` (outermost first) over flat `values`.
pub fn nested<T: ArrowPrimitiveType>(values: Vec<T::Native>, dims: &[usize]) -> Result<ArrayRef> {
    let mut array: ArrayRef = Arc::new(PrimitiveArray::<T>::from_iter_values(values));
    for &d in dims.iter().rev() {
        let size = i32::try_from(d).map_err(|_| DatasetError::Option {
            key: "list size",
            reason: format!("{d} does not fit i32"),
        })?;
        let item = item_field(array.data_type().clone());
        array = Arc::new(
            FixedSizeListArray::try_new(item, size, array, None)
                .map_err(|e| DatasetError::arrow("fixed-size list", e))?,
        );
    }
    Ok(array)
}

/// A column by name.
pub fn column<'a>(batch: &'a RecordBatch, name: &str, context: &str) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| DatasetError::schema(context, format!("no column `{name}`")))
}

/// The flat leaf values of a non-null column of nested fixed-size lists with exactly `dims`
/// (outermost first; empty for a primitive column).
pub fn flat_values<'a, T: ArrowPrimitiveType>(
    col: &'a ArrayRef,
    name: &str,
    dims: &[usize],
    context: &str,
) -> Result<&'a [T::Native]> {
    let rows = col.len();
    let mut a: &ArrayRef = col;
    let mut expect = rows;
    for &d in dims {
        if a.null_count() > 0 {
            return Err(DatasetError::column(context, name, "has nulls"));
        }
        let l = a
            .as_any()
            .downcast_ref::<FixedSizeListArray>()
            .ok_or_else(|| {
                DatasetError::column(
                    context,
                    name,
                    format!("{} is not a fixed-size list", a.data_type()),
                )
            })?;
        if usize::try_from(l.value_length()).ok() != Some(d) {
            return Err(DatasetError::column(
                context,
                name,
                format!("list size {}, expected {d}", l.value_length()),
            ));
        }
        expect = expect
            .checked_mul(d)
            .ok_or_else(|| DatasetError::column(context, name, "size overflows"))?;
        a = l.values();
    }
    if a.null_count() > 0 {
        return Err(DatasetError::column(context, name, "has null items"));
    }
    let leaf = a
        .as_any()
        .downcast_ref::<PrimitiveArray<T>>()
        .ok_or_else(|| {
            DatasetError::column(
                context,
                name,
                format!("leaf type {}, expected {}", a.data_type(), T::DATA_TYPE),
            )
        })?;
    let v = leaf.values();
    if v.len() != expect {
        return Err(DatasetError::column(
            context,
            name,
            format!("{} values for {rows} rows, expected {expect}", v.len()),
        ));
    }
    Ok(v)
}

/// Decodes an ingest-schema batch (one episode) back into frame records. Ticks come back
/// from `timestamp` x `rate_hz` (exact for any tick below ~8 million: `timestamp` is the f32
/// rounding of k / rate_hz).
pub fn decode_ingest_batch(batch: &RecordBatch, rate_hz: f64) -> Result<Vec<FrameRecord>> {
    check_rate(rate_hz)?;
    let ctx = "ingest batch";
    let rows = batch.num_rows();
    let points_col = column(batch, COL_POINTS, ctx)?;
    let n = match points_col.data_type() {
        DataType::FixedSizeList(_, n) => usize::try_from(*n).unwrap_or(0),
        other => {
            return Err(DatasetError::column(
                ctx,
                COL_POINTS,
                format!("type {other}"),
            ));
        }
    };
    let action_col = column(batch, COL_ACTION, ctx)?;
    let a = match action_col.data_type() {
        DataType::FixedSizeList(_, a) => usize::try_from(*a).unwrap_or(0),
        other => {
            return Err(DatasetError::column(
                ctx,
                COL_ACTION,
                format!("type {other}"),
            ));
        }
    };
    if a != ActionKind::Absolute.dim() && a != ActionKind::Relative.dim() {
        return Err(DatasetError::column(ctx, COL_ACTION, format!("length {a}")));
    }
    let ts =
        flat_values::<Float32Type>(column(batch, COL_TIMESTAMP, ctx)?, COL_TIMESTAMP, &[], ctx)?;
    let stamps = flat_values::<arrow::datatypes::Int64Type>(
        column(batch, COL_TIMESTAMP_NS, ctx)?,
        COL_TIMESTAMP_NS,
        &[],
        ctx,
    )?;
    let points = flat_values::<Float32Type>(points_col, COL_POINTS, &[n, 3], ctx)?;
    let colors = match batch.column_by_name(COL_COLORS) {
        Some(c) => Some(flat_values::<UInt8Type>(c, COL_COLORS, &[n, 3], ctx)?),
        None => None,
    };
    let state =
        flat_values::<Float32Type>(column(batch, COL_STATE, ctx)?, COL_STATE, &[STATE_DIM], ctx)?;
    let action = flat_values::<Float32Type>(action_col, COL_ACTION, &[a], ctx)?;

    let mut frames = Vec::with_capacity(rows);
    for r in 0..rows {
        let t = ts.get(r).copied().unwrap_or(f32::NAN);
        let k = f64::from(t) * rate_hz;
        let tick = k.round();
        if !(tick >= 0.0 && (k - tick).abs() < 1e-3 && tick < 9.0e15) {
            return Err(DatasetError::column(
                ctx,
                COL_TIMESTAMP,
                format!("row {r}: {t} s is not a tick of {rate_hz} Hz"),
            ));
        }
        let range = |per: usize| r * per..(r + 1) * per;
        let p = points.get(range(n * 3)).unwrap_or_default();
        let s = state.get(range(STATE_DIM)).unwrap_or_default();
        let mut st = [0f32; STATE_DIM];
        for (d, v) in st.iter_mut().zip(s) {
            *d = *v;
        }
        frames.push(FrameRecord {
            tick: tick as u64,
            timestamp_ns: stamps.get(r).copied().unwrap_or_default(),
            points: p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            colors: colors.map(|c| {
                c.get(range(n * 3))
                    .unwrap_or_default()
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect()
            }),
            state: st,
            action: action.get(range(a)).unwrap_or_default().to_vec(),
        });
    }
    Ok(frames)
}
