//! Arrow schemas: the ingest columns, and the `schemas/*.json` files that document them.
//!
//! Nullability: every column and every list item is non-null (a frame that misses a value is
//! dropped upstream, never stored as null), so Parquet stores them all as `required`.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field, FieldRef, Schema, SchemaRef};
use serde::Deserialize;

use super::error::{DatasetError, Result};

pub const COL_INDEX: &str = "index";
pub const COL_EPISODE_INDEX: &str = "episode_index";
pub const COL_FRAME_INDEX: &str = "frame_index";
pub const COL_TIMESTAMP: &str = "timestamp";
pub const COL_TASK_INDEX: &str = "task_index";
pub const COL_TIMESTAMP_NS: &str = "timestamp_ns";
pub const COL_POINTS: &str = "observation.points";
pub const COL_COLORS: &str = "observation.colors";
pub const COL_STATE: &str = "observation.state";
pub const COL_ACTION: &str = "action";

/// The three columns finalize (re)numbers; every dataset schema has them, as non-null int64.
pub const NUMBERED_COLUMNS: [&str; 3] = [COL_INDEX, COL_EPISODE_INDEX, COL_TASK_INDEX];

/// Name of the item field of every list (Arrow's and pyarrow's default).
pub const LIST_ITEM: &str = "item";

// The state and action layouts are defined once, in `crate::action`; the schema is built of
// them (re-exported here because every reader of a dataset's columns needs them).
use crate::action::STATE_NAMES;
pub use crate::action::{ActionKind, STATE_DIM};

/// Owned copies of a layout's names (as `info.json` and `FinalizeOptions::names` hold them).
pub fn owned_names(names: &[&str]) -> Vec<String> {
    names.iter().map(|s| s.to_string()).collect()
}

/// Per-dimension names of `observation.state`.
pub fn state_names() -> Vec<String> {
    owned_names(&STATE_NAMES)
}

/// What fixes the ingest schema: points per frame, colour or not, the action encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IngestShape {
    pub n_points: usize,
    pub colors: bool,
    pub action: ActionKind,
}

impl IngestShape {
    /// The parameter values that `schemas/ingest.json` refers to (`N`, `A`).
    pub fn params(&self) -> BTreeMap<String, usize> {
        BTreeMap::from([
            ("N".to_string(), self.n_points),
            ("A".to_string(), self.action.dim()),
        ])
    }

    /// The feature names (`info.json` `names`) of the ingest columns.
    pub fn feature_names(&self) -> BTreeMap<String, Vec<String>> {
        let mut m = BTreeMap::new();
        m.insert(COL_STATE.to_string(), state_names());
        m.insert(COL_ACTION.to_string(), owned_names(self.action.names()));
        m.insert(
            COL_POINTS.to_string(),
            vec!["points".to_string(), "xyz".to_string()],
        );
        if self.colors {
            m.insert(
                COL_COLORS.to_string(),
                vec!["points".to_string(), "rgb".to_string()],
            );
        }
        m
    }
}

/// A non-null list item field of type `dt`.
pub fn item_field(dt: DataType) -> FieldRef {
    Arc::new(Field::new(LIST_ITEM, dt, false))
}

/// `fixed_size_list<dt, size>` with non-null items.
pub fn fixed_list(dt: DataType, size: usize, what: &'static str) -> Result<DataType> {
    let size = i32::try_from(size)
        .ok()
        .filter(|s| *s > 0)
        .ok_or_else(|| DatasetError::Option {
            key: what,
            reason: format!("list size {size} must be in 1..=2^31-1"),
        })?;
    Ok(DataType::FixedSizeList(item_field(dt), size))
}

/// The ingest stage's Arrow schema (column order as in `schemas/ingest.json`).
pub fn ingest_schema(shape: &IngestShape) -> Result<SchemaRef> {
    let xyz = fixed_list(DataType::Float32, 3, "n_points")?;
    let mut fields = vec![
        Field::new(COL_INDEX, DataType::Int64, false),
        Field::new(COL_EPISODE_INDEX, DataType::Int64, false),
        Field::new(COL_FRAME_INDEX, DataType::Int64, false),
        Field::new(COL_TIMESTAMP, DataType::Float32, false),
        Field::new(COL_TASK_INDEX, DataType::Int64, false),
        Field::new(COL_TIMESTAMP_NS, DataType::Int64, false),
        Field::new(
            COL_POINTS,
            fixed_list(xyz, shape.n_points, "n_points")?,
            false,
        ),
    ];
    if shape.colors {
        let rgb = fixed_list(DataType::UInt8, 3, "n_points")?;
        fields.push(Field::new(
            COL_COLORS,
            fixed_list(rgb, shape.n_points, "n_points")?,
            false,
        ));
    }
    fields.push(Field::new(
        COL_STATE,
        fixed_list(DataType::Float32, STATE_DIM, "state")?,
        false,
    ));
    fields.push(Field::new(
        COL_ACTION,
        fixed_list(DataType::Float32, shape.action.dim(), "action")?,
        false,
    ));
    Ok(Arc::new(Schema::new(fields)))
}

/// Checks that `schema` has the numbered columns as non-null int64.
pub fn check_numbered_columns(context: &str, schema: &Schema) -> Result<()> {
    for name in NUMBERED_COLUMNS {
        let f = schema
            .field_with_name(name)
            .map_err(|_| DatasetError::schema(context, format!("no column `{name}`")))?;
        if f.data_type() != &DataType::Int64 || f.is_nullable() {
            return Err(DatasetError::schema(
                context,
                format!("column `{name}` must be non-null int64"),
            ));
        }
    }
    Ok(())
}

/// The leaf type and shape of a column: `int64` -> (int64, [1]) (LeRobot's scalar shape),
/// `fixed_size_list<fixed_size_list<float32, 3>, 256>` -> (float32, [256, 3]).
/// `None` for types the layout does not describe with a shape (strings, variable lists).
pub fn leaf_and_shape(dt: &DataType) -> Option<(DataType, Vec<usize>)> {
    let mut shape = Vec::new();
    let mut t = dt;
    while let DataType::FixedSizeList(item, n) = t {
        shape.push(usize::try_from(*n).ok()?);
        t = item.data_type();
    }
    if !t.is_primitive() && t != &DataType::Boolean {
        return None;
    }
    if shape.is_empty() {
        shape.push(1);
    }
    Some((t.clone(), shape))
}

/// LeRobot's dtype string (numpy names) of a leaf type.
pub fn dtype_name(dt: &DataType) -> Option<&'static str> {
    Some(match dt {
        DataType::Boolean => "bool",
        DataType::Int8 => "int8",
        DataType::Int16 => "int16",
        DataType::Int32 => "int32",
        DataType::Int64 => "int64",
        DataType::UInt8 => "uint8",
        DataType::UInt16 => "uint16",
        DataType::UInt32 => "uint32",
        DataType::UInt64 => "uint64",
        DataType::Float16 => "float16",
        DataType::Float32 => "float32",
        DataType::Float64 => "float64",
        DataType::Utf8 | DataType::LargeUtf8 => "string",
        _ => return None,
    })
}

fn leaf_from_name(s: &str) -> Option<DataType> {
    Some(match s {
        "bool" => DataType::Boolean,
        "int8" => DataType::Int8,
        "int16" => DataType::Int16,
        "int32" => DataType::Int32,
        "int64" => DataType::Int64,
        "uint8" => DataType::UInt8,
        "uint16" => DataType::UInt16,
        "uint32" => DataType::UInt32,
        "uint64" => DataType::UInt64,
        "float16" => DataType::Float16,
        "float32" => DataType::Float32,
        "float64" => DataType::Float64,
        "string" => DataType::Utf8,
        _ => return None,
    })
}

/// Renders a type in the grammar of `schemas/*.json`:
/// `LEAF | fixed_size_list<TYPE, SIZE>`, items non-null and named `item`. `None` for types
/// outside the grammar (including lists with nullable or differently named items).
pub fn render_type(dt: &DataType) -> Option<String> {
    match dt {
        DataType::FixedSizeList(item, n) => {
            if item.is_nullable() || item.name() != LIST_ITEM {
                return None;
            }
            Some(format!(
                "fixed_size_list<{}, {n}>",
                render_type(item.data_type())?
            ))
        }
        other => dtype_name(other).map(str::to_string),
    }
}

/// Parses the grammar of [`render_type`]; a SIZE may name a parameter (`N`, `A`, `Q`).
pub fn parse_type(s: &str, params: &BTreeMap<String, usize>) -> Result<DataType> {
    let s = s.trim();
    if let Some(inner) = s
        .strip_prefix("fixed_size_list<")
        .and_then(|r| r.strip_suffix('>'))
    {
        let (item, size) = inner
            .rsplit_once(',')
            .ok_or_else(|| DatasetError::schema("schema file", format!("type `{s}`: no size")))?;
        let size = size.trim();
        let n = match size.parse::<usize>() {
            Ok(n) => n,
            Err(_) => *params.get(size).ok_or_else(|| {
                DatasetError::schema("schema file", format!("type `{s}`: unknown size `{size}`"))
            })?,
        };
        return fixed_list(parse_type(item, params)?, n, "schema file list size");
    }
    leaf_from_name(s)
        .ok_or_else(|| DatasetError::schema("schema file", format!("unknown type `{s}`")))
}

/// One column of a `schemas/*.json` file.
#[derive(Debug, Clone, Deserialize)]
pub struct ColumnDoc {
    pub name: String,
    #[serde(rename = "type")]
    pub type_: String,
    pub nullable: bool,
    pub shape: Vec<serde_json::Value>,
    #[serde(default)]
    pub unit: Option<String>,
    pub meaning: String,
    /// Present only under a pipeline option (e.g. colour).
    #[serde(default)]
    pub optional: bool,
}

/// A `schemas/*.json` file: the exact column list of one stage's dataset.
#[derive(Debug, Clone, Deserialize)]
pub struct SchemaDoc {
    pub stage: String,
    pub parameters: BTreeMap<String, String>,
    pub columns: Vec<ColumnDoc>,
}

impl SchemaDoc {
    pub fn load(path: &Path) -> Result<SchemaDoc> {
        let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| DatasetError::json(path, e))
    }

    /// The Arrow schema this file describes for parameter values `params`, with the optional
    /// columns named in `present` and without the other optional ones.
    pub fn arrow_schema(
        &self,
        params: &BTreeMap<String, usize>,
        present: &[&str],
    ) -> Result<Schema> {
        let mut fields = Vec::new();
        for c in &self.columns {
            if c.optional && !present.contains(&c.name.as_str()) {
                continue;
            }
            fields.push(Field::new(
                &c.name,
                parse_type(&c.type_, params)?,
                c.nullable,
            ));
        }
        Ok(Schema::new(fields))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_and_parse_round_trip() {
        let params = BTreeMap::from([("N".to_string(), 5usize)]);
        let t = parse_type("fixed_size_list<fixed_size_list<float32, 3>, N>", &params).unwrap();
        assert_eq!(
            render_type(&t).unwrap(),
            "fixed_size_list<fixed_size_list<float32, 3>, 5>"
        );
        assert_eq!(leaf_and_shape(&t).unwrap(), (DataType::Float32, vec![5, 3]));
        assert_eq!(
            leaf_and_shape(&DataType::Int64).unwrap(),
            (DataType::Int64, vec![1])
        );
        assert!(parse_type("fixed_size_list<float32, M>", &params).is_err());
        assert!(parse_type("float128", &params).is_err());
        // A nullable item is outside the grammar.
        let nullable =
            DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Int8, true)), 2);
        assert_eq!(render_type(&nullable), None);
    }

    #[test]
    fn ingest_schema_columns_and_nullability() {
        let shape = IngestShape {
            n_points: 4,
            colors: false,
            action: ActionKind::Relative,
        };
        let s = ingest_schema(&shape).unwrap();
        let names: Vec<&str> = s.fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!(
            names,
            vec![
                "index",
                "episode_index",
                "frame_index",
                "timestamp",
                "task_index",
                "timestamp_ns",
                "observation.points",
                "observation.state",
                "action"
            ]
        );
        assert!(s.fields().iter().all(|f| !f.is_nullable()));
        check_numbered_columns("test", &s).unwrap();
        let zero = IngestShape {
            n_points: 0,
            ..shape
        };
        assert!(ingest_schema(&zero).is_err());
    }
}
