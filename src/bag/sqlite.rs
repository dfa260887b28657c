//! rosbag2 sqlite3 storage: one `.db3` file.
//!
//! Opening never writes beside the user's file. SQLite creates `-shm`/`-wal` files next to a
//! WAL-mode database even when it is opened read-only, so:
//! - without a non-empty `-wal` file beside it, the db is opened read-only with the URI
//!   parameter `immutable=1` (no locks, no side files);
//! - with one, the db and its `-wal` are copied into a private temporary folder and the copy is
//!   opened, so the messages still in the WAL are read (with `immutable=1` they would be
//!   silently lost).
//!
//! Messages stream from a worker thread that owns the connection and its statement (a rusqlite
//! `Rows` borrows its statement, which borrows its connection, so they cannot live in one
//! iterator) and hands rows over a bounded channel: memory stays at a few messages whatever the
//! bag's size, and zstd decompression runs beside the consumer.

use super::BagError;
use super::compression;
use super::stream::{HEAD_BYTES, Keep};
use rusqlite::{Connection, OpenFlags};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

/// How a db3 file is opened.
#[derive(Debug, Clone)]
enum OpenTarget {
    /// `file:...?immutable=1`, read-only.
    Immutable(String),
    /// A private copy (db + wal) in a temporary folder.
    Copy(PathBuf),
}

/// One row of the db's `topics` table.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DbTopic {
    pub id: i64,
    pub name: String,
    pub type_name: String,
    pub serialization_format: String,
}

/// Message statistics of one topic in one file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TopicStats {
    pub count: u64,
    pub min_ns: i64,
    pub max_ns: i64,
}

/// An opened (and summarized) db3 file.
#[derive(Debug)]
pub struct SqliteFile {
    /// The user's file (what errors name). For `*.db3.zstd` this is the compressed file.
    pub path: PathBuf,
    target: OpenTarget,
    pub topics: Vec<DbTopic>,
    /// Keyed by topic id.
    pub stats: BTreeMap<i64, TopicStats>,
    /// From the `schema` table (Humble and newer).
    pub ros_distro: Option<String>,
    /// `message_definitions` table (schema 4+): type name -> (encoding, text).
    pub definitions: BTreeMap<String, (String, String)>,
    /// The WAL was copied and replayed.
    pub wal_copied: bool,
}

/// Percent-encodes everything but unreserved URI characters and `/`, so any path (spaces, `?`,
/// `#`, `%`, non-UTF-8 bytes) becomes a valid SQLite URI path.
fn file_uri(path: &Path) -> String {
    use std::os::unix::ffi::OsStrExt;
    let mut uri = String::from("file:");
    for &b in path.as_os_str().as_bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'/' | b'.' | b'-' | b'_' | b'~') {
            uri.push(char::from(b));
        } else {
            uri.push_str(&format!("%{b:02X}"));
        }
    }
    uri.push_str("?immutable=1");
    uri
}

fn non_empty_file(path: &Path) -> bool {
    std::fs::metadata(path)
        .map(|m| m.len() > 0)
        .unwrap_or(false)
}

fn with_suffix(path: &Path, suffix: &str) -> PathBuf {
    let mut s = path.as_os_str().to_os_string();
    s.push(suffix);
    PathBuf::from(s)
}

fn connect(target: &OpenTarget) -> rusqlite::Result<Connection> {
    match target {
        OpenTarget::Immutable(uri) => Connection::open_with_flags(
            uri,
            OpenFlags::SQLITE_OPEN_READ_ONLY
                | OpenFlags::SQLITE_OPEN_URI
                | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        ),
        OpenTarget::Copy(path) => Connection::open_with_flags(
            path,
            OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX,
        ),
    }
}

fn table_exists(conn: &Connection, name: &str) -> rusqlite::Result<bool> {
    conn.query_row(
        "SELECT count(*) FROM sqlite_master WHERE type = 'table' AND name = ?1",
        [name],
        |r| r.get::<_, i64>(0),
    )
    .map(|n| n > 0)
}

impl SqliteFile {
    /// Opens `db` (an uncompressed db3 file) for reading. `label` is the path errors name
    /// (the user's file), `temp` a folder for a WAL copy, made on demand.
    pub fn open(
        db: &Path,
        label: &Path,
        temp: &mut dyn FnMut() -> Result<PathBuf, BagError>,
    ) -> Result<SqliteFile, BagError> {
        let abs = std::path::absolute(db).map_err(|e| BagError::io(db, e))?;
        std::fs::metadata(&abs).map_err(|e| BagError::io(label, e))?;
        let wal = with_suffix(&abs, "-wal");
        let (target, wal_copied) = if non_empty_file(&wal) {
            let dir = temp()?;
            let name = abs
                .file_name()
                .map(|n| n.to_os_string())
                .unwrap_or_else(|| "bag.db3".into());
            let copy = dir.join(&name);
            std::fs::copy(&abs, &copy).map_err(|e| BagError::io(&abs, e))?;
            std::fs::copy(&wal, with_suffix(&copy, "-wal")).map_err(|e| BagError::io(&wal, e))?;
            (OpenTarget::Copy(copy), true)
        } else {
            (OpenTarget::Immutable(file_uri(&abs)), false)
        };
        let sq = |e| BagError::sqlite(label, e);
        let conn = connect(&target).map_err(sq)?;
        for table in ["topics", "messages"] {
            if !table_exists(&conn, table).map_err(sq)? {
                return Err(BagError::SqliteSchema {
                    path: label.to_path_buf(),
                    reason: format!("no '{table}' table"),
                });
            }
        }
        let topics = read_topics(&conn).map_err(sq)?;
        let stats = read_stats(&conn).map_err(sq)?;
        let ros_distro = if table_exists(&conn, "schema").map_err(sq)? {
            match conn.query_row("SELECT ros_distro FROM schema", [], |r| {
                r.get::<_, String>(0)
            }) {
                Ok(d) => Some(d),
                Err(rusqlite::Error::QueryReturnedNoRows) => None,
                Err(e) => return Err(sq(e)),
            }
        } else {
            None
        };
        let definitions = if table_exists(&conn, "message_definitions").map_err(sq)? {
            read_definitions(&conn).map_err(sq)?
        } else {
            BTreeMap::new()
        };
        Ok(SqliteFile {
            path: label.to_path_buf(),
            target,
            topics,
            stats,
            ros_distro,
            definitions,
            wal_copied,
        })
    }

    pub fn message_count(&self) -> u64 {
        self.stats.values().map(|s| s.count).sum()
    }

    /// (min, max) log time over all messages, `None` for an empty file.
    pub fn time_range(&self) -> Option<(i64, i64)> {
        let min = self.stats.values().map(|s| s.min_ns).min()?;
        let max = self.stats.values().map(|s| s.max_ns).max()?;
        Some((min, max))
    }

    /// Streams the file's messages ordered by (timestamp, id); `topic_ids` keeps only those,
    /// `plan` says how much of each row to read (all of every row without one).
    pub fn stream(
        &self,
        zstd: ZstdMode,
        topic_ids: Option<Vec<i64>>,
        plan: Option<RowPlan>,
    ) -> SqliteStream {
        // A few messages in flight: bounded memory, yet the worker can decompress ahead.
        let (tx, rx) = sync_channel(4);
        let target = self.target.clone();
        let spawned = std::thread::Builder::new()
            .name("canopy-bag-sqlite".into())
            .spawn(move || worker(target, zstd, topic_ids, plan, tx));
        match spawned {
            Ok(handle) => SqliteStream {
                rx: Some(rx),
                handle: Some(handle),
                spawn_error: None,
            },
            Err(e) => SqliteStream {
                rx: None,
                handle: None,
                spawn_error: Some(e),
            },
        }
    }
}

fn read_topics(conn: &Connection) -> rusqlite::Result<Vec<DbTopic>> {
    let mut stmt =
        conn.prepare("SELECT id, name, type, serialization_format FROM topics ORDER BY id")?;
    let rows = stmt.query_map([], |r| {
        Ok(DbTopic {
            id: r.get(0)?,
            name: r.get(1)?,
            type_name: r.get(2)?,
            serialization_format: r.get(3)?,
        })
    })?;
    rows.collect()
}

fn read_stats(conn: &Connection) -> rusqlite::Result<BTreeMap<i64, TopicStats>> {
    let mut stmt = conn.prepare(
        "SELECT topic_id, count(*), min(timestamp), max(timestamp) FROM messages GROUP BY topic_id",
    )?;
    let rows = stmt.query_map([], |r| {
        let count: i64 = r.get(1)?;
        Ok((
            r.get::<_, i64>(0)?,
            TopicStats {
                count: u64::try_from(count).unwrap_or(0),
                min_ns: r.get(2)?,
                max_ns: r.get(3)?,
            },
        ))
    })?;
    rows.collect()
}

fn read_definitions(conn: &Connection) -> rusqlite::Result<BTreeMap<String, (String, String)>> {
    let mut stmt = conn.prepare(
        "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions \
         ORDER BY id",
    )?;
    let rows = stmt.query_map([], |r| {
        Ok((
            r.get::<_, String>(0)?,
            (r.get::<_, String>(1)?, r.get::<_, String>(2)?),
        ))
    })?;
    rows.collect()
}

/// Whether message data is zstd-compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZstdMode {
    /// Data is delivered as stored.
    Never,
    /// Every message is one zstd frame (`compression_mode: MESSAGE`).
    Always,
    /// No metadata says: decompress data that starts with the zstd magic (CDR never does).
    Sniff,
}

impl ZstdMode {
    pub fn applies(self, data: &[u8]) -> bool {
        match self {
            ZstdMode::Never => false,
            ZstdMode::Always => true,
            ZstdMode::Sniff => compression::is_zstd(data),
        }
    }
}

/// One message (or a failure) from the worker.
pub enum SqliteItem {
    Row {
        topic_id: i64,
        timestamp: i64,
        /// `Err` when decompression failed.
        data: std::io::Result<Vec<u8>>,
        /// The whole message's length, when `data` may hold only its head.
        len: Option<usize>,
    },
    /// A row the plan keeps nothing of (its data never read).
    Skipped { topic_id: i64 },
    /// The query failed; the file's stream ends here.
    Failed(rusqlite::Error),
}

/// Which rows a selective stream reads, and how far ([`super::Keep`]).
pub struct RowPlan {
    pub select: super::Selector,
    /// Topic id -> bag topic.
    pub topics: BTreeMap<i64, usize>,
    /// Topic id -> index of its next row among the topic's messages (bag order).
    pub next_index: BTreeMap<i64, u64>,
}

impl RowPlan {
    fn keep(&mut self, topic_id: i64, zstd: ZstdMode) -> Keep {
        let Some(&topic) = self.topics.get(&topic_id) else {
            return Keep::Whole; // unknown topic: the stream reports it
        };
        let next = self.next_index.entry(topic_id).or_insert(0);
        let index = *next;
        *next += 1;
        (self.select)(topic, index).in_file(zstd)
    }
}

/// The row's data as far as `keep` says, and the whole message's length, through SQLite's
/// incremental blob I/O: only the pages read are loaded (a `SELECT data` loads the whole overflow
/// chain of a 1.5 MB image row).
fn read_row(
    conn: &Connection,
    rowid: i64,
    keep: Keep,
    zstd: ZstdMode,
) -> rusqlite::Result<(std::io::Result<Vec<u8>>, usize)> {
    let blob = conn.blob_open(rusqlite::MAIN_DB, "messages", "data", rowid, true)?;
    let len = blob.len();
    let first = if keep == Keep::Head {
        len.min(HEAD_BYTES)
    } else {
        len
    };
    let mut data = vec![0u8; first];
    blob.read_at_exact(&mut data, 0)?;
    if !zstd.applies(&data) {
        return Ok((Ok(data), len));
    }
    if first < len {
        data.resize(len, 0);
        blob.read_at_exact(&mut data[first..], first)?;
    }
    let data = compression::decompress_message(&data);
    let len = data.as_ref().map_or(len, Vec::len);
    Ok((data, len))
}

fn worker(
    target: OpenTarget,
    zstd: ZstdMode,
    topic_ids: Option<Vec<i64>>,
    plan: Option<RowPlan>,
    tx: SyncSender<SqliteItem>,
) {
    let result = (|| -> rusqlite::Result<()> {
        let conn = connect(&target)?;
        // The ids are integers of ours, so formatting them into the SQL is safe.
        let filter = match &topic_ids {
            None => String::new(),
            Some(ids) => {
                let list: Vec<String> = ids.iter().map(|i| i.to_string()).collect();
                format!("WHERE topic_id IN ({})", list.join(","))
            }
        };
        if let Some(plan) = plan {
            return selected_rows(&conn, &filter, zstd, plan, &tx);
        }
        let sql = format!(
            "SELECT topic_id, timestamp, data FROM messages {filter} ORDER BY timestamp, id"
        );
        let mut stmt = conn.prepare(&sql)?;
        let mut rows = stmt.query([])?;
        while let Some(row) = rows.next()? {
            let topic_id: i64 = row.get(0)?;
            let timestamp: i64 = row.get(1)?;
            let blob = row.get_ref(2)?;
            let raw = match blob {
                rusqlite::types::ValueRef::Blob(b) | rusqlite::types::ValueRef::Text(b) => b,
                rusqlite::types::ValueRef::Null => &[][..],
                _ => {
                    return Err(rusqlite::Error::InvalidColumnType(
                        2,
                        "data".into(),
                        blob.data_type(),
                    ));
                }
            };
            let data = if zstd.applies(raw) {
                compression::decompress_message(raw)
            } else {
                Ok(raw.to_vec())
            };
            let item = SqliteItem::Row {
                topic_id,
                timestamp,
                data,
                len: None,
            };
            if tx.send(item).is_err() {
                return Ok(()); // the consumer stopped listening
            }
        }
        Ok(())
    })();
    if let Err(e) = result {
        let _ = tx.send(SqliteItem::Failed(e));
    }
}

/// The rows of a [`RowPlan`]: the query names rowids (and the data's type, which SQLite knows
/// without loading the data); each row's data is then read as far as the plan says.
fn selected_rows(
    conn: &Connection,
    filter: &str,
    zstd: ZstdMode,
    mut plan: RowPlan,
    tx: &SyncSender<SqliteItem>,
) -> rusqlite::Result<()> {
    let sql = format!(
        "SELECT rowid, topic_id, timestamp, typeof(data) FROM messages {filter} \
         ORDER BY timestamp, id"
    );
    let mut stmt = conn.prepare(&sql)?;
    let mut rows = stmt.query([])?;
    while let Some(row) = rows.next()? {
        let rowid: i64 = row.get(0)?;
        let topic_id: i64 = row.get(1)?;
        let timestamp: i64 = row.get(2)?;
        let item = match plan.keep(topic_id, zstd) {
            Keep::Nothing => SqliteItem::Skipped { topic_id },
            keep => {
                let (data, len) = match row.get_ref(3)?.as_str()? {
                    "blob" | "text" => read_row(conn, rowid, keep, zstd)?,
                    "null" => (Ok(Vec::new()), 0), // as the plain stream reads a NULL
                    other => {
                        let found = match other {
                            "integer" => rusqlite::types::Type::Integer,
                            _ => rusqlite::types::Type::Real,
                        };
                        return Err(rusqlite::Error::InvalidColumnType(3, "data".into(), found));
                    }
                };
                SqliteItem::Row {
                    topic_id,
                    timestamp,
                    data,
                    len: Some(len),
                }
            }
        };
        if tx.send(item).is_err() {
            return Ok(()); // the consumer stopped listening
        }
    }
    Ok(())
}

/// The receiving end of a file's stream.
pub struct SqliteStream {
    rx: Option<Receiver<SqliteItem>>,
    handle: Option<JoinHandle<()>>,
    spawn_error: Option<std::io::Error>,
}

/// What `SqliteStream::next_item` yields.
pub enum StreamItem {
    Item(SqliteItem),
    /// The worker thread could not be started or died without a word.
    WorkerLost(String),
}

impl SqliteStream {
    pub fn next_item(&mut self) -> Option<StreamItem> {
        if let Some(e) = self.spawn_error.take() {
            return Some(StreamItem::WorkerLost(format!(
                "cannot start reader thread: {e}"
            )));
        }
        let rx = self.rx.as_ref()?;
        match rx.recv() {
            Ok(item) => Some(StreamItem::Item(item)),
            Err(_) => {
                // The sender is gone: the worker finished (or panicked).
                self.rx = None;
                match self.handle.take().map(|h| h.join()) {
                    Some(Err(_)) => Some(StreamItem::WorkerLost("reader thread panicked".into())),
                    _ => None,
                }
            }
        }
    }
}

impl Drop for SqliteStream {
    fn drop(&mut self) {
        // Hang up first, so a worker blocked on `send` sees the closed channel and returns.
        self.rx = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uri_escapes_awkward_bytes() {
        assert_eq!(
            file_uri(Path::new("/a b/c?d#e%.db3")),
            "file:/a%20b/c%3Fd%23e%25.db3?immutable=1"
        );
    }
}
