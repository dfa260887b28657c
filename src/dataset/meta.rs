//! `meta/info.json` (every LeRobot v3.0 key, in LeRobot's order) and `meta/canopy.json`
//! (how the dataset was made).

use std::collections::BTreeMap;
use std::path::Path;

use arrow::datatypes::{DataType, Schema};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::Value;

use super::error::{DatasetError, Result};
use super::ordered::OrderedMap;
use super::provenance::SourceInfo;
use super::schema::{dtype_name, leaf_and_shape};

/// One entry of `features`: numpy dtype name, shape, and names (per dimension of a vector,
/// per axis of a 2-D feature, or null).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureInfo {
    pub dtype: String,
    pub shape: Vec<usize>,
    #[serde(default)]
    pub names: Value,
}

/// `meta/info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    pub robot_type: Option<String>,
    pub total_episodes: u64,
    pub total_frames: u64,
    pub total_tasks: u64,
    pub chunks_size: u64,
    pub data_files_size_in_mb: u64,
    pub video_files_size_in_mb: u64,
    /// LeRobot stores an integer; a fractional rate is written as a float.
    #[serde(serialize_with = "ser_fps", deserialize_with = "de_fps")]
    pub fps: f64,
    pub splits: BTreeMap<String, String>,
    pub data_path: String,
    pub video_path: Option<String>,
    pub features: OrderedMap<FeatureInfo>,
}

fn ser_fps<S: Serializer>(fps: &f64, s: S) -> std::result::Result<S::Ok, S::Error> {
    if fps.fract() == 0.0 && *fps >= 0.0 && *fps < 9.0e15 {
        s.serialize_u64(*fps as u64)
    } else {
        s.serialize_f64(*fps)
    }
}

fn de_fps<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    f64::deserialize(d)
}

impl Info {
    /// Reads `info.json`.
    pub fn load(path: &Path) -> Result<Info> {
        let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| DatasetError::json(path, e))
    }

    /// Every feature's `names` as a flat list of strings (what canopy writes and carries on
    /// into the datasets it makes); `null` means none. Any other value (a nested list, a
    /// mapping such as LeRobot v2's `{"motors": [...]}`) is an error naming `path` (this
    /// `info.json`) and the key, not a silent drop.
    pub fn flat_names(&self, path: &Path) -> Result<BTreeMap<String, Vec<String>>> {
        let mut out = BTreeMap::new();
        for (feature, f) in self.features.0.iter() {
            let not_flat = || DatasetError::JsonKey {
                path: path.to_path_buf(),
                key: format!("features.{feature}.names"),
                reason: format!("expected null or a flat list of strings, got {}", f.names),
            };
            match &f.names {
                Value::Null => {}
                Value::Array(v) => {
                    let names: Option<Vec<String>> =
                        v.iter().map(|s| s.as_str().map(str::to_string)).collect();
                    out.insert(feature.clone(), names.ok_or_else(not_flat)?);
                }
                _ => return Err(not_flat()),
            }
        }
        Ok(out)
    }

    /// The pretty JSON text (LeRobot writes it indented by 4; 2 is as readable).
    pub fn to_json_text(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| DatasetError::json(super::layout::INFO_PATH, e))
    }
}

/// The `features` of a schema: every column, in column order. `names` gives per-column
/// names (others get null, as LeRobot's default columns).
pub fn features_of(
    schema: &Schema,
    names: &BTreeMap<String, Vec<String>>,
) -> Result<OrderedMap<FeatureInfo>> {
    let mut out = Vec::new();
    for f in schema.fields() {
        let (dtype, shape) = match f.data_type() {
            DataType::Utf8 | DataType::LargeUtf8 => ("string", vec![1]),
            dt => {
                let (leaf, shape) = leaf_and_shape(dt).ok_or_else(|| {
                    DatasetError::schema("features", format!("column `{}`: type {dt}", f.name()))
                })?;
                let name = dtype_name(&leaf).ok_or_else(|| {
                    DatasetError::schema("features", format!("column `{}`: leaf {leaf}", f.name()))
                })?;
                (name, shape)
            }
        };
        let n = match names.get(f.name()) {
            Some(v) => Value::from(v.clone()),
            None => Value::Null,
        };
        out.push((
            f.name().clone(),
            FeatureInfo {
                dtype: dtype.to_string(),
                shape,
                names: n,
            },
        ));
    }
    Ok(OrderedMap(out))
}

/// `meta/canopy.json`: the stage, canopy version, resolved config, and every input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CanopyMeta {
    pub canopy_version: String,
    pub stage: String,
    pub config_hash: String,
    pub config: String,
    pub inputs: Vec<SourceInfo>,
}

impl CanopyMeta {
    pub fn load(path: &Path) -> Result<CanopyMeta> {
        let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| DatasetError::json(path, e))
    }
}
