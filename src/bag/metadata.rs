//! rosbag2 `metadata.yaml`, versions 4 through 9, read leniently and written as version 5.
//!
//! Reading: every field has a default and `null` reads as the default, because real bags
//! leave fields out (`custom_data` before v6, `ros_distro` before v8), write them as `~`
//! (`custom_data: ~`) or change their shape (`offered_qos_profiles` is a YAML-in-a-string up
//! to v8 and a list in v9). Fields we do not use are kept as raw YAML values.
//!
//! Writing: version 5 (Humble) in rosbag2's own layout, so `ros2 bag` and Python `rosbags`
//! read it; strings are written double-quoted (JSON escapes are valid YAML escapes).

use serde::{Deserialize, Deserializer};
use std::collections::BTreeMap;

/// Reads `null` as the type's default (serde's `default` alone only covers a missing key).
fn null_default<'de, D, T>(d: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: Default + Deserialize<'de>,
{
    Ok(Option::<T>::deserialize(d)?.unwrap_or_default())
}

#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
pub struct Nanoseconds {
    #[serde(default, deserialize_with = "null_default")]
    pub nanoseconds: i64,
}

#[derive(Debug, Clone, Default, PartialEq, Eq, Deserialize)]
pub struct TimePoint {
    #[serde(default, deserialize_with = "null_default")]
    pub nanoseconds_since_epoch: i64,
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct TopicMetadata {
    #[serde(default, deserialize_with = "null_default")]
    pub name: String,
    #[serde(default, rename = "type", deserialize_with = "null_default")]
    pub type_name: String,
    #[serde(default, deserialize_with = "null_default")]
    pub serialization_format: String,
    /// A YAML text (v4-v8) or a list (v9); not interpreted.
    #[serde(default)]
    pub offered_qos_profiles: serde_yaml::Value,
    #[serde(default, deserialize_with = "null_default")]
    pub type_description_hash: String,
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct TopicWithCount {
    #[serde(default, deserialize_with = "null_default")]
    pub topic_metadata: TopicMetadata,
    #[serde(default, deserialize_with = "null_default")]
    pub message_count: u64,
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct FileInformation {
    #[serde(default, deserialize_with = "null_default")]
    pub path: String,
    #[serde(default, deserialize_with = "null_default")]
    pub starting_time: TimePoint,
    #[serde(default, deserialize_with = "null_default")]
    pub duration: Nanoseconds,
    #[serde(default, deserialize_with = "null_default")]
    pub message_count: u64,
}

/// The `rosbag2_bagfile_information` mapping.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct BagMetadata {
    #[serde(default, deserialize_with = "null_default")]
    pub version: u32,
    #[serde(default, deserialize_with = "null_default")]
    pub storage_identifier: String,
    #[serde(default, deserialize_with = "null_default")]
    pub duration: Nanoseconds,
    #[serde(default, deserialize_with = "null_default")]
    pub starting_time: TimePoint,
    #[serde(default, deserialize_with = "null_default")]
    pub message_count: u64,
    #[serde(default, deserialize_with = "null_default")]
    pub topics_with_message_count: Vec<TopicWithCount>,
    #[serde(default, deserialize_with = "null_default")]
    pub compression_format: String,
    #[serde(default, deserialize_with = "null_default")]
    pub compression_mode: String,
    #[serde(default, deserialize_with = "null_default")]
    pub relative_file_paths: Vec<String>,
    #[serde(default, deserialize_with = "null_default")]
    pub files: Vec<FileInformation>,
    #[serde(default, deserialize_with = "null_default")]
    pub custom_data: BTreeMap<String, serde_yaml::Value>,
    #[serde(default, deserialize_with = "null_default")]
    pub ros_distro: String,
}

#[derive(Deserialize)]
struct MetadataDocument {
    rosbag2_bagfile_information: Option<BagMetadata>,
}

/// The newest metadata version this reader knows.
pub const NEWEST_KNOWN_VERSION: u32 = 9;

/// Parses a `metadata.yaml` text. Also accepts the bare mapping (without the
/// `rosbag2_bagfile_information` key) that rosbag2 stores in a db3's `metadata` table.
pub fn parse(text: &str) -> Result<BagMetadata, String> {
    let value: serde_yaml::Value = serde_yaml::from_str(text).map_err(|e| e.to_string())?;
    let mapping = value
        .as_mapping()
        .ok_or_else(|| "the document is not a YAML mapping".to_string())?;
    if mapping.contains_key("rosbag2_bagfile_information") {
        let doc: MetadataDocument = serde_yaml::from_value(value).map_err(|e| e.to_string())?;
        doc.rosbag2_bagfile_information
            .ok_or_else(|| "'rosbag2_bagfile_information' is empty".to_string())
    } else if mapping.contains_key("version") && mapping.contains_key("storage_identifier") {
        serde_yaml::from_value(value).map_err(|e| e.to_string())
    } else {
        Err("no 'rosbag2_bagfile_information' key".to_string())
    }
}

/// Compression declared by the metadata.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    None,
    /// Each storage file is one zstd frame (`*.db3.zstd`, `*.mcap.zstd`).
    ZstdFile,
    /// Each message's data is one zstd frame.
    ZstdMessage,
}

impl BagMetadata {
    /// Interprets `compression_format` / `compression_mode` (case-insensitive; empty or
    /// `none` mode = uncompressed). `Err((format, mode))` for what we cannot read.
    pub fn compression(&self) -> Result<Compression, (String, String)> {
        let mode = self.compression_mode.trim().to_ascii_lowercase();
        let format = self.compression_format.trim().to_ascii_lowercase();
        let unsupported = || {
            (
                self.compression_format.clone(),
                self.compression_mode.clone(),
            )
        };
        match mode.as_str() {
            "" | "none" => Ok(Compression::None),
            "file" if format == "zstd" => Ok(Compression::ZstdFile),
            "message" if format == "zstd" => Ok(Compression::ZstdMessage),
            _ => Err(unsupported()),
        }
    }

    /// The storage files in order: `relative_file_paths`, else `files[].path`.
    pub fn file_paths(&self) -> Vec<String> {
        if !self.relative_file_paths.is_empty() {
            self.relative_file_paths.clone()
        } else {
            self.files.iter().map(|f| f.path.clone()).collect()
        }
    }
}

/// What the writers put into metadata.yaml.
#[derive(Debug, Clone)]
pub struct WrittenTopic {
    pub name: String,
    pub type_name: String,
    pub offered_qos_profiles: String,
    pub message_count: u64,
}

#[derive(Debug, Clone)]
pub struct WrittenFile {
    pub path: String,
    pub start_ns: i64,
    pub duration_ns: i64,
    pub message_count: u64,
}

/// A version 5 metadata record (what Humble writes).
#[derive(Debug, Clone)]
pub struct WrittenMetadata {
    pub storage_identifier: String,
    pub start_ns: i64,
    pub duration_ns: i64,
    pub message_count: u64,
    pub topics: Vec<WrittenTopic>,
    pub compression_format: String,
    pub compression_mode: String,
    pub files: Vec<WrittenFile>,
}

pub const WRITTEN_VERSION: u32 = 5;

fn quoted(s: &str) -> String {
    // JSON string syntax is a subset of YAML's double-quoted scalars.
    serde_json::to_string(s).unwrap_or_else(|_| "\"\"".to_string())
}

impl WrittenMetadata {
    /// The mapping's lines, each indented by `indent` spaces.
    fn body(&self, indent: usize) -> String {
        let p = " ".repeat(indent);
        let mut out = String::new();
        let mut line = |s: String| {
            out.push_str(&p);
            out.push_str(&s);
            out.push('\n');
        };
        line(format!("version: {WRITTEN_VERSION}"));
        line(format!(
            "storage_identifier: {}",
            quoted(&self.storage_identifier)
        ));
        line("duration:".into());
        line(format!("  nanoseconds: {}", self.duration_ns));
        line("starting_time:".into());
        line(format!("  nanoseconds_since_epoch: {}", self.start_ns));
        line(format!("message_count: {}", self.message_count));
        if self.topics.is_empty() {
            line("topics_with_message_count: []".into());
        } else {
            line("topics_with_message_count:".into());
        }
        for t in &self.topics {
            line("  - topic_metadata:".into());
            line(format!("      name: {}", quoted(&t.name)));
            line(format!("      type: {}", quoted(&t.type_name)));
            line("      serialization_format: cdr".into());
            line(format!(
                "      offered_qos_profiles: {}",
                quoted(&t.offered_qos_profiles)
            ));
            line(format!("    message_count: {}", t.message_count));
        }
        line(format!(
            "compression_format: {}",
            quoted(&self.compression_format)
        ));
        line(format!(
            "compression_mode: {}",
            quoted(&self.compression_mode)
        ));
        line("relative_file_paths:".into());
        for f in &self.files {
            line(format!("  - {}", quoted(&f.path)));
        }
        line("files:".into());
        for f in &self.files {
            line(format!("  - path: {}", quoted(&f.path)));
            line("    starting_time:".into());
            line(format!("      nanoseconds_since_epoch: {}", f.start_ns));
            line("    duration:".into());
            line(format!("      nanoseconds: {}", f.duration_ns));
            line(format!("    message_count: {}", f.message_count));
        }
        out
    }

    /// The text of `metadata.yaml`.
    pub fn to_yaml(&self) -> String {
        format!("rosbag2_bagfile_information:\n{}", self.body(2))
    }

    /// The bare mapping rosbag2 stores in the db3's `metadata` table.
    pub fn to_bare_yaml(&self) -> String {
        self.body(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn null_and_missing_fields_default() {
        let m = parse(
            "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n  \
             custom_data: ~\n  ros_distro: ''\n  compression_format: ~\n",
        )
        .unwrap();
        assert_eq!(m.version, 8);
        assert!(m.custom_data.is_empty());
        assert_eq!(m.ros_distro, "");
        assert_eq!(m.compression().unwrap(), Compression::None);
        assert!(m.file_paths().is_empty());
    }

    #[test]
    fn qos_as_list_v9() {
        let m = parse(
            "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: sqlite3\n  \
             topics_with_message_count:\n    - topic_metadata:\n        name: /a\n        \
             type: std_msgs/msg/String\n        serialization_format: cdr\n        \
             offered_qos_profiles:\n          - history: keep_last\n            depth: 10\n      \
             message_count: 3\n",
        )
        .unwrap();
        assert_eq!(m.topics_with_message_count.len(), 1);
        assert_eq!(m.topics_with_message_count[0].message_count, 3);
        assert!(
            m.topics_with_message_count[0]
                .topic_metadata
                .offered_qos_profiles
                .is_sequence()
        );
    }

    #[test]
    fn written_yaml_parses_back() {
        let w = WrittenMetadata {
            storage_identifier: "sqlite3".into(),
            start_ns: 5,
            duration_ns: 10,
            message_count: 2,
            topics: vec![WrittenTopic {
                name: "/a \"b\"".into(),
                type_name: "std_msgs/msg/String".into(),
                offered_qos_profiles: "- history: 3\n  depth: 0".into(),
                message_count: 2,
            }],
            compression_format: "zstd".into(),
            compression_mode: "MESSAGE".into(),
            files: vec![WrittenFile {
                path: "x_0.db3".into(),
                start_ns: 5,
                duration_ns: 10,
                message_count: 2,
            }],
        };
        for text in [w.to_yaml(), w.to_bare_yaml()] {
            let m = parse(&text).unwrap();
            assert_eq!(m.version, 5);
            assert_eq!(m.duration.nanoseconds, 10);
            assert_eq!(m.starting_time.nanoseconds_since_epoch, 5);
            assert_eq!(
                m.topics_with_message_count[0].topic_metadata.name,
                "/a \"b\""
            );
            assert_eq!(
                m.topics_with_message_count[0]
                    .topic_metadata
                    .offered_qos_profiles
                    .as_str(),
                Some("- history: 3\n  depth: 0")
            );
            assert_eq!(m.compression().unwrap(), Compression::ZstdMessage);
            assert_eq!(m.file_paths(), vec!["x_0.db3".to_string()]);
            assert_eq!(m.files[0].message_count, 2);
        }
    }

    #[test]
    fn garbled_is_an_error() {
        assert!(parse("::: not yaml [").is_err());
        assert!(parse("- a list").is_err());
        assert!(parse("other_key: 1").is_err());
        assert!(parse("rosbag2_bagfile_information:\n  version: [1, 2]").is_err());
    }
}
