//! The canonical dataset's columns (`schemas/canonical.json`): the input (ingest) columns,
//! then the canon stage's own.

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Schema, SchemaRef};

use crate::action::{ActionKind, STATE_DIM};
use crate::dataset::DatasetError;
use crate::dataset::schema::{fixed_list, owned_names, state_names};

pub const COL_ROTATION: &str = "canonical.rotation";
pub const COL_TRANSLATION: &str = "canonical.translation";
pub const COL_CANONICAL_POINTS: &str = "canonical.points";
pub const COL_CANONICAL_STATE: &str = "canonical.state";
pub const COL_CANONICAL_ACTION: &str = "canonical.action";
pub const COL_NEIGHBORS: &str = "neighbors";
pub const COL_FLAGS: &str = "canonical.flags";

/// The canon stage's columns, in order.
pub const CANON_COLUMNS: [&str; 7] = [
    COL_ROTATION,
    COL_TRANSLATION,
    COL_CANONICAL_POINTS,
    COL_CANONICAL_STATE,
    COL_CANONICAL_ACTION,
    COL_NEIGHBORS,
    COL_FLAGS,
];

/// Whether a column name belongs to the canon stage (an input that has one was canonicalized
/// already).
pub fn is_canon_column(name: &str) -> bool {
    CANON_COLUMNS.contains(&name) || name.starts_with("canonical.")
}

/// The canon stage's fields for N points, action length A and q neighbours.
pub fn canon_fields(n: usize, a: usize, q: usize) -> Result<Vec<Field>, DatasetError> {
    let xyz = fixed_list(DataType::Float32, 3, "canonical.points")?;
    let nbrs = fixed_list(DataType::UInt16, q, "canon.knn")?;
    Ok(vec![
        Field::new(
            COL_ROTATION,
            fixed_list(DataType::Float32, 9, COL_ROTATION)?,
            false,
        ),
        Field::new(
            COL_TRANSLATION,
            fixed_list(DataType::Float32, 3, COL_TRANSLATION)?,
            false,
        ),
        Field::new(COL_CANONICAL_POINTS, fixed_list(xyz, n, "n_points")?, false),
        Field::new(
            COL_CANONICAL_STATE,
            fixed_list(DataType::Float32, STATE_DIM, COL_CANONICAL_STATE)?,
            false,
        ),
        Field::new(
            COL_CANONICAL_ACTION,
            fixed_list(DataType::Float32, a, COL_CANONICAL_ACTION)?,
            false,
        ),
        Field::new(COL_NEIGHBORS, fixed_list(nbrs, n, "n_points")?, false),
        Field::new(COL_FLAGS, DataType::UInt8, false),
    ])
}

/// The output schema: the input's fields, then [`canon_fields`].
pub fn canonical_schema(
    input: &Schema,
    n: usize,
    a: usize,
    q: usize,
) -> Result<SchemaRef, DatasetError> {
    let mut fields: Vec<Field> = input.fields().iter().map(|f| f.as_ref().clone()).collect();
    fields.extend(canon_fields(n, a, q)?);
    Ok(Arc::new(Schema::new(fields)))
}

/// `info.json` names of the canon columns for an input whose actions are of kind `action`.
pub fn canon_feature_names(action: ActionKind) -> BTreeMap<String, Vec<String>> {
    let s = owned_names;
    BTreeMap::from([
        (
            COL_ROTATION.to_string(),
            s(&[
                "r00", "r01", "r02", "r10", "r11", "r12", "r20", "r21", "r22",
            ]),
        ),
        (COL_TRANSLATION.to_string(), s(&["x", "y", "z"])),
        (COL_CANONICAL_POINTS.to_string(), s(&["points", "xyz"])),
        (COL_CANONICAL_STATE.to_string(), state_names()),
        (COL_CANONICAL_ACTION.to_string(), s(action.names())),
        (COL_NEIGHBORS.to_string(), s(&["points", "neighbors"])),
    ])
}
