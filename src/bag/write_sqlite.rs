//! A rosbag2 sqlite3 bag writer: `<dir>/<name>_0.db3` + `metadata.yaml`.
//!
//! Format: what ROS 2 Humble writes, so `ros2 bag` and Python `rosbags` read it: db schema
//! version 3 (tables `schema`, `metadata`, `topics` with `offered_qos_profiles`, `messages`,
//! index `timestamp_idx`) and metadata.yaml version 5. Schema 3 has no `message_definitions`
//! table (schema 4 adds it together with RIHS01 type hashes, which `rosbags` verifies), so the
//! definition text given to [`Rosbag2Sqlite3Writer::add_topic`] is not stored; readers decode
//! by type name. Optional message-level zstd (`compression_mode: MESSAGE`).
//!
//! Output is a pure function of the calls: no clock, no host name, fixed SQLite settings.

use super::compression;
use super::metadata::{WrittenFile, WrittenMetadata, WrittenTopic};
use super::write_common::{self, offered_qos};
use super::{BagError, BagWriter, normalize_type_name};
use rusqlite::{Connection, params};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sqlite3WriterOptions {
    /// Base name of the storage file (`<name>_0.db3`); `None`: the directory's name.
    pub name: Option<String>,
    /// zstd level for message-level compression; `None` stores messages uncompressed.
    pub zstd_message_level: Option<i32>,
    /// Stored in the db's `schema` table.
    pub ros_distro: String,
    /// Replace an existing bag at the destination (only once the new one is complete).
    pub overwrite: bool,
}

impl Default for Sqlite3WriterOptions {
    fn default() -> Self {
        Sqlite3WriterOptions {
            name: None,
            zstd_message_level: None,
            ros_distro: "humble".to_string(),
            overwrite: false,
        }
    }
}

const DB_SCHEMA_VERSION: i64 = 3;

const CREATE: &str = "\
    CREATE TABLE schema(schema_version INTEGER PRIMARY KEY,ros_distro TEXT NOT NULL);\
    CREATE TABLE metadata(id INTEGER PRIMARY KEY,metadata_version INTEGER NOT NULL,\
        metadata TEXT NOT NULL);\
    CREATE TABLE topics(id INTEGER PRIMARY KEY,name TEXT NOT NULL,type TEXT NOT NULL,\
        serialization_format TEXT NOT NULL,offered_qos_profiles TEXT NOT NULL);\
    CREATE TABLE messages(id INTEGER PRIMARY KEY,topic_id INTEGER NOT NULL,\
        timestamp INTEGER NOT NULL, data BLOB NOT NULL);\
    CREATE INDEX timestamp_idx ON messages (timestamp ASC);";

struct Topic {
    name: String,
    type_name: String,
    qos: String,
    count: u64,
}

pub struct Rosbag2Sqlite3Writer {
    final_dir: PathBuf,
    partial_dir: PathBuf,
    file_name: String,
    zstd_message_level: Option<i32>,
    overwrite: bool,
    conn: Option<Connection>,
    topics: Vec<Topic>,
    range: Option<(i64, i64)>,
    count: u64,
    done: bool,
}

impl Rosbag2Sqlite3Writer {
    /// Starts a bag that will appear at `dir` when [`Rosbag2Sqlite3Writer::finish`] succeeds.
    pub fn create(dir: impl AsRef<Path>, options: Sqlite3WriterOptions) -> Result<Self, BagError> {
        let final_dir = dir.as_ref().to_path_buf();
        let base = match &options.name {
            Some(n) => n.clone(),
            None => final_dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .ok_or_else(|| BagError::write(&final_dir, "the path has no directory name"))?,
        };
        if base.is_empty() || base.contains('/') {
            return Err(BagError::write(
                &final_dir,
                format!("bad bag name '{base}'"),
            ));
        }
        let partial_dir = write_common::partial_path(&final_dir)?;
        write_common::prepare(&final_dir, &partial_dir, options.overwrite)?;
        std::fs::create_dir_all(&partial_dir).map_err(|e| BagError::io(&partial_dir, e))?;
        let file_name = format!("{base}_0.db3");
        let db_path = partial_dir.join(&file_name);
        let sq = |e| BagError::sqlite(&db_path, e);
        let conn = Connection::open(&db_path).map_err(sq)?;
        // No rollback journal: an interrupted run is discarded whole anyway (partial folder).
        conn.execute_batch(
            "PRAGMA journal_mode=OFF; PRAGMA synchronous=OFF; PRAGMA page_size=4096;",
        )
        .map_err(sq)?;
        conn.execute_batch(CREATE).map_err(sq)?;
        conn.execute(
            "INSERT INTO schema (schema_version, ros_distro) VALUES (?1, ?2)",
            params![DB_SCHEMA_VERSION, options.ros_distro],
        )
        .map_err(sq)?;
        conn.execute_batch("BEGIN").map_err(sq)?;
        Ok(Rosbag2Sqlite3Writer {
            final_dir,
            partial_dir,
            file_name,
            zstd_message_level: options.zstd_message_level,
            overwrite: options.overwrite,
            conn: Some(conn),
            topics: Vec::new(),
            range: None,
            count: 0,
            done: false,
        })
    }

    fn db_path(&self) -> PathBuf {
        self.partial_dir.join(&self.file_name)
    }

    fn conn(&self) -> Result<&Connection, BagError> {
        self.conn
            .as_ref()
            .ok_or_else(|| BagError::write(&self.final_dir, "the writer is closed"))
    }

    /// Declares a topic (type `pkg/Type` is normalized to `pkg/msg/Type`); returns its handle.
    pub fn add_topic(
        &mut self,
        name: &str,
        type_name: &str,
        _definition: &str,
    ) -> Result<usize, BagError> {
        if name.is_empty() {
            return Err(BagError::write(&self.final_dir, "empty topic name"));
        }
        if self.topics.iter().any(|t| t.name == name) {
            return Err(BagError::write(
                &self.final_dir,
                format!("topic '{name}' added twice"),
            ));
        }
        let type_name = normalize_type_name(type_name);
        let qos = offered_qos(name);
        let id = i64::try_from(self.topics.len() + 1)
            .map_err(|_| BagError::write(&self.final_dir, "too many topics"))?;
        let db = self.db_path();
        self.conn()?
            .execute(
                "INSERT INTO topics (id, name, type, serialization_format, offered_qos_profiles) \
                 VALUES (?1, ?2, ?3, 'cdr', ?4)",
                params![id, name, type_name, qos],
            )
            .map_err(|e| BagError::sqlite(&db, e))?;
        self.topics.push(Topic {
            name: name.to_string(),
            type_name,
            qos,
            count: 0,
        });
        Ok(self.topics.len() - 1)
    }

    /// Appends one message (CDR bytes) received at `log_time_ns`.
    pub fn write(&mut self, topic: usize, log_time_ns: i64, data: &[u8]) -> Result<(), BagError> {
        if topic >= self.topics.len() {
            return Err(BagError::write(
                &self.final_dir,
                format!("unknown topic handle {topic}"),
            ));
        }
        let topic_id = i64::try_from(topic + 1).unwrap_or(i64::MAX);
        let stored;
        let bytes = match self.zstd_message_level {
            Some(level) => {
                stored = compression::compress_message(data, level)
                    .map_err(|e| BagError::io(self.partial_dir.join(&self.file_name), e))?;
                &stored[..]
            }
            None => data,
        };
        let db = self.db_path();
        self.conn()?
            .prepare_cached("INSERT INTO messages (topic_id, timestamp, data) VALUES (?1, ?2, ?3)")
            .and_then(|mut s| s.execute(params![topic_id, log_time_ns, bytes]))
            .map_err(|e| BagError::sqlite(&db, e))?;
        if let Some(t) = self.topics.get_mut(topic) {
            t.count += 1;
        }
        self.count += 1;
        self.range = Some(match self.range {
            None => (log_time_ns, log_time_ns),
            Some((lo, hi)) => (lo.min(log_time_ns), hi.max(log_time_ns)),
        });
        Ok(())
    }

    fn metadata(&self) -> WrittenMetadata {
        // rosbag2 writes an empty bag's start as the largest time point.
        let (start_ns, duration_ns) = match self.range {
            Some((lo, hi)) => (lo, hi.saturating_sub(lo)),
            None => (i64::MAX, 0),
        };
        let (compression_format, compression_mode) = match self.zstd_message_level {
            Some(_) => ("zstd".to_string(), "MESSAGE".to_string()),
            None => (String::new(), String::new()),
        };
        WrittenMetadata {
            storage_identifier: "sqlite3".into(),
            start_ns,
            duration_ns,
            message_count: self.count,
            topics: self
                .topics
                .iter()
                .map(|t| WrittenTopic {
                    name: t.name.clone(),
                    type_name: t.type_name.clone(),
                    offered_qos_profiles: t.qos.clone(),
                    message_count: t.count,
                })
                .collect(),
            compression_format,
            compression_mode,
            files: vec![WrittenFile {
                path: self.file_name.clone(),
                start_ns,
                duration_ns,
                message_count: self.count,
            }],
        }
    }

    /// Completes the bag: commits the db, writes metadata.yaml (counts and times of the messages
    /// written) and renames the bag into place. Returns the bag's directory.
    pub fn finish(mut self) -> Result<PathBuf, BagError> {
        let meta = self.metadata();
        let db = self.db_path();
        let sq = |e| BagError::sqlite(&db, e);
        let conn = self
            .conn
            .take()
            .ok_or_else(|| BagError::write(&self.final_dir, "the writer is closed"))?;
        conn.execute(
            "INSERT INTO metadata (metadata_version, metadata) VALUES (?1, ?2)",
            params![
                i64::from(super::metadata::WRITTEN_VERSION),
                meta.to_bare_yaml()
            ],
        )
        .map_err(sq)?;
        conn.execute_batch("COMMIT").map_err(sq)?;
        conn.close().map_err(|(_, e)| sq(e))?;
        write_common::sync_file(&db)?;
        let yaml_path = self.partial_dir.join("metadata.yaml");
        std::fs::write(&yaml_path, meta.to_yaml()).map_err(|e| BagError::io(&yaml_path, e))?;
        write_common::sync_file(&yaml_path)?;
        write_common::commit(&self.partial_dir, &self.final_dir, self.overwrite)?;
        self.done = true;
        Ok(self.final_dir.clone())
    }
}

impl Drop for Rosbag2Sqlite3Writer {
    fn drop(&mut self) {
        // Not finished (error or early return): leave nothing behind.
        if !self.done {
            drop(self.conn.take());
            let _ = write_common::remove_any(&self.partial_dir);
        }
    }
}

impl BagWriter for Rosbag2Sqlite3Writer {
    fn add_topic(
        &mut self,
        name: &str,
        type_name: &str,
        definition: &str,
    ) -> Result<usize, BagError> {
        Rosbag2Sqlite3Writer::add_topic(self, name, type_name, definition)
    }

    fn write(&mut self, topic: usize, log_time_ns: i64, data: &[u8]) -> Result<(), BagError> {
        Rosbag2Sqlite3Writer::write(self, topic, log_time_ns, data)
    }
}
