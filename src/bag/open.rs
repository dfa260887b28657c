//! `bag::open`: what the path is (rosbag2 directory, its `metadata.yaml`, a single `.db3`,
//! `.db3.zstd` or `.mcap`), which storage files it has, and the bag's topic list.
//!
//! Storage files are recognized by their first bytes (SQLite header, MCAP magic, zstd frame),
//! not by their names or the metadata's `storage_identifier`, so a mislabelled file still opens.

use super::mcap_storage::McapFile;
use super::metadata::{self, BagMetadata, Compression};
use super::sqlite::{SqliteFile, ZstdMode};
use super::temp::LazyTemp;
use super::{
    Bag, BagError, BagFile, Layout, OpenedFile, Storage, StorageKind, TopicInfo, compression,
    normalize_type_name,
};
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};

const SQLITE_MAGIC: &[u8; 16] = b"SQLite format 3\0";

/// Opens a bag: a rosbag2 directory, a path to its `metadata.yaml`, a single `.db3`
/// (optionally `.db3.zstd`) or a bare `.mcap` file.
pub fn open(path: impl AsRef<Path>) -> Result<Bag, BagError> {
    let path = path.as_ref();
    let meta = std::fs::metadata(path).map_err(|e| BagError::io(path, e))?;
    let warnings = Vec::new();
    let mut temp = LazyTemp::default();
    if meta.is_dir() {
        open_dir(path, &path.join("metadata.yaml"), warnings, temp)
    } else if is_yaml(path) {
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let mut bag = open_dir(&dir, path, warnings, temp)?;
        bag.path = path.to_path_buf();
        Ok(bag)
    } else {
        let (storage, file_compressed) = open_storage(path, path, 0, &mut temp)?;
        let layout = match storage {
            Storage::Sqlite(_) => Layout::SingleDb3,
            Storage::Mcap(_) => Layout::BareMcap,
        };
        assemble(
            path,
            layout,
            None,
            None,
            vec![(storage, file_compressed)],
            warnings,
            temp,
        )
    }
}

fn is_yaml(path: &Path) -> bool {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    name.ends_with(".yaml") || name.ends_with(".yml")
}

/// The storage-file names a metadata-less directory is searched for.
fn is_storage_name(name: &str) -> bool {
    [".db3", ".db3.zstd", ".mcap", ".mcap.zstd"]
        .iter()
        .any(|ext| name.ends_with(ext))
}

/// Natural order, so `bag_10.db3` comes after `bag_9.db3`.
fn natural_key(name: &str) -> Vec<String> {
    let mut key = Vec::new();
    let mut chars = name.chars().peekable();
    while let Some(&c) = chars.peek() {
        let digit = c.is_ascii_digit();
        let mut chunk = String::new();
        while let Some(&c) = chars.peek() {
            if c.is_ascii_digit() != digit {
                break;
            }
            chunk.push(c);
            chars.next();
        }
        if digit {
            let trimmed = chunk.trim_start_matches('0');
            key.push(format!("1{:0>40}", trimmed));
        } else {
            key.push(format!("0{chunk}"));
        }
    }
    key
}

fn storage_files_in(dir: &Path) -> Result<Vec<PathBuf>, BagError> {
    let entries = std::fs::read_dir(dir).map_err(|e| BagError::io(dir, e))?;
    let mut files: Vec<PathBuf> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| BagError::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if is_storage_name(&name) && entry.path().is_file() {
            files.push(entry.path());
        }
    }
    files.sort_by_cached_key(|p| {
        natural_key(
            &p.file_name()
                .map(|n| n.to_string_lossy())
                .unwrap_or_default(),
        )
    });
    // One storage format: db3 files if there are any, else mcap files.
    let db3: Vec<PathBuf> = files
        .iter()
        .filter(|p| {
            let n = p.to_string_lossy();
            n.ends_with(".db3") || n.ends_with(".db3.zstd")
        })
        .cloned()
        .collect();
    Ok(if db3.is_empty() { files } else { db3 })
}

/// Finds a listed storage file: as listed, else by base name beside metadata.yaml (Foxy wrote
/// a directory prefix that does not exist), each also with `.zstd` or a storage extension added.
fn resolve_listed(dir: &Path, listed: &str, storage_id: &str) -> Option<(PathBuf, bool)> {
    let as_listed = dir.join(listed);
    let base = Path::new(listed).file_name().map(|b| dir.join(b));
    let ext = match storage_id {
        "mcap" => ".mcap",
        _ => ".db3",
    };
    let variants = |p: &Path| {
        let mut v = vec![p.to_path_buf()];
        for suffix in [".zstd", ext] {
            let mut s = p.as_os_str().to_os_string();
            s.push(suffix);
            v.push(PathBuf::from(s));
        }
        v
    };
    if let Some(p) = variants(&as_listed).into_iter().find(|p| p.is_file()) {
        return Some((p, false));
    }
    let base = base?;
    variants(&base)
        .into_iter()
        .find(|p| p.is_file())
        .map(|p| (p, true))
}

fn open_dir(
    dir: &Path,
    metadata_path: &Path,
    mut warnings: Vec<String>,
    mut temp: LazyTemp,
) -> Result<Bag, BagError> {
    let parsed: Result<BagMetadata, String> = if metadata_path.is_file() {
        std::fs::read_to_string(metadata_path)
            .map_err(|e| format!("cannot be read ({e})"))
            .and_then(|text| metadata::parse(&text).map_err(|e| format!("is garbled ({e})")))
    } else {
        Err("is missing".to_string())
    };
    let meta = match parsed {
        Ok(m) => m,
        Err(reason) => {
            let found = storage_files_in(dir)?;
            if found.is_empty() {
                return Err(BagError::NotABag {
                    path: dir.to_path_buf(),
                    reason: format!("metadata.yaml {reason} and there are no .db3 or .mcap files"),
                });
            }
            // A value, not a print: `bag info` and ingest show it (ingest counts the bag as
            // recovered); the path names the file even when many bags are converted at once.
            warnings.push(format!(
                "{}: metadata.yaml {reason}: reading the {} storage file(s) found instead",
                metadata_path.display(),
                found.len()
            ));
            let opened = open_all(&found, &mut temp)?;
            let layout = Layout::Rosbag2WithoutMetadata;
            return assemble(dir, layout, None, None, opened, warnings, temp);
        }
    };
    if meta.version > metadata::NEWEST_KNOWN_VERSION {
        warnings.push(format!(
            "{}: metadata version {} is newer than {}: read as {}",
            metadata_path.display(),
            meta.version,
            metadata::NEWEST_KNOWN_VERSION,
            metadata::NEWEST_KNOWN_VERSION
        ));
    }
    if let Err((format, mode)) = meta.compression() {
        return Err(BagError::UnsupportedCompression {
            path: metadata_path.to_path_buf(),
            format,
            mode,
        });
    }
    let listed = meta.file_paths();
    let mut paths = Vec::new();
    if listed.is_empty() {
        paths = storage_files_in(dir)?;
        if !paths.is_empty() {
            warnings.push(format!(
                "{}: lists no files: reading the {} storage file(s) found",
                metadata_path.display(),
                paths.len()
            ));
        }
    }
    let mut by_base_name = Vec::new();
    for l in &listed {
        let Some((p, by_base)) = resolve_listed(dir, l, &meta.storage_identifier) else {
            return Err(BagError::MissingFile {
                path: dir.to_path_buf(),
                listed: l.clone(),
            });
        };
        if by_base {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            by_base_name.push(format!("'{l}' -> '{}'", name.unwrap_or_default()));
        }
        paths.push(p);
    }
    if let Some(first) = by_base_name.first() {
        warnings.push(format!(
            "{}: {} file path(s) do not exist as listed; found by base name beside it (e.g. \
             {first})",
            metadata_path.display(),
            by_base_name.len()
        ));
    }
    let opened = open_all(&paths, &mut temp)?;
    let mp = Some(metadata_path.to_path_buf());
    assemble(dir, Layout::Rosbag2, Some(meta), mp, opened, warnings, temp)
}

fn open_all(paths: &[PathBuf], temp: &mut LazyTemp) -> Result<Vec<(Storage, bool)>, BagError> {
    paths
        .iter()
        .enumerate()
        .map(|(i, p)| open_storage(p, p, i, temp))
        .collect()
}

fn read_head(path: &Path) -> Result<Vec<u8>, BagError> {
    let mut f = std::fs::File::open(path).map_err(|e| BagError::io(path, e))?;
    let mut head = vec![0u8; 16];
    let mut got = 0;
    while got < head.len() {
        match f.read(&mut head[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) => return Err(BagError::io(path, e)),
        }
    }
    head.truncate(got);
    Ok(head)
}

/// Opens one storage file by its content; a zstd-compressed file is decompressed into the
/// temporary folder first (returns `true` then).
fn open_storage(
    path: &Path,
    label: &Path,
    n: usize,
    temp: &mut LazyTemp,
) -> Result<(Storage, bool), BagError> {
    let head = read_head(path)?;
    if head.starts_with(SQLITE_MAGIC) {
        let db = SqliteFile::open(path, label, &mut || temp.get())?;
        return Ok((Storage::Sqlite(db), false));
    }
    if head.starts_with(mcap::MAGIC) {
        return Ok((Storage::Mcap(McapFile::open(path, label)?), false));
    }
    if compression::is_zstd(&head) {
        let name = label
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let plain = name.strip_suffix(".zstd").unwrap_or(&name).to_string();
        let target = temp.get()?.join(format!("{n}_{plain}"));
        compression::decompress_file(path, &target)?;
        let head = read_head(&target)?;
        let storage = if head.starts_with(SQLITE_MAGIC) {
            Storage::Sqlite(SqliteFile::open(&target, label, &mut || temp.get())?)
        } else if head.starts_with(mcap::MAGIC) {
            Storage::Mcap(McapFile::open(&target, label)?)
        } else {
            return Err(BagError::NotABag {
                path: label.to_path_buf(),
                reason: "decompressed file is neither SQLite nor MCAP".into(),
            });
        };
        return Ok((storage, true));
    }
    Err(BagError::NotABag {
        path: label.to_path_buf(),
        reason: "neither a SQLite (.db3), MCAP nor zstd file".into(),
    })
}

/// Collects topics: metadata.yaml's first (its order), then any the storage has in addition.
struct TopicTable {
    topics: Vec<TopicInfo>,
    by_name: HashMap<String, usize>,
    type_conflicts: Vec<String>,
}

impl TopicTable {
    fn index_for(
        &mut self,
        name: &str,
        type_name: &str,
        format: &str,
        definition: Option<&String>,
    ) -> usize {
        let type_name = normalize_type_name(type_name);
        if let Some(&i) = self.by_name.get(name) {
            if let Some(t) = self.topics.get_mut(i) {
                if t.type_name.is_empty() {
                    t.type_name = type_name;
                } else if !type_name.is_empty() && t.type_name != type_name {
                    self.type_conflicts.push(format!(
                        "topic '{name}': type '{}' in metadata/earlier file, '{type_name}' in storage",
                        t.type_name
                    ));
                }
                if t.serialization_format.is_empty() {
                    t.serialization_format = format.to_string();
                }
                if t.definition.is_none() {
                    t.definition = definition.cloned();
                }
            }
            return i;
        }
        let i = self.topics.len();
        self.topics.push(TopicInfo {
            name: name.to_string(),
            type_name,
            serialization_format: format.to_string(),
            message_count: 0,
            metadata_count: None,
            definition: definition.cloned(),
        });
        self.by_name.insert(name.to_string(), i);
        i
    }

    fn add_count(&mut self, i: usize, n: u64) {
        if let Some(t) = self.topics.get_mut(i) {
            t.message_count = t.message_count.saturating_add(n);
        }
    }
}

fn to_i64(t: u64) -> i64 {
    i64::try_from(t).unwrap_or(i64::MAX)
}

fn assemble(
    path: &Path,
    layout: Layout,
    meta: Option<BagMetadata>,
    metadata_path: Option<PathBuf>,
    opened: Vec<(Storage, bool)>,
    mut warnings: Vec<String>,
    temp: LazyTemp,
) -> Result<Bag, BagError> {
    let mut table = TopicTable {
        topics: Vec::new(),
        by_name: HashMap::new(),
        type_conflicts: Vec::new(),
    };
    let mut in_metadata = 0usize;
    if let Some(m) = &meta {
        for t in &m.topics_with_message_count {
            let md = &t.topic_metadata;
            let i = table.index_for(&md.name, &md.type_name, &md.serialization_format, None);
            if let Some(topic) = table.topics.get_mut(i) {
                topic.metadata_count = Some(
                    topic
                        .metadata_count
                        .unwrap_or(0)
                        .saturating_add(t.message_count),
                );
            }
        }
        in_metadata = table.topics.len();
    }
    let zstd = match (&meta, meta.as_ref().map(|m| m.compression())) {
        (None, _) => ZstdMode::Sniff,
        (Some(_), Some(Ok(Compression::ZstdMessage))) => ZstdMode::Always,
        _ => ZstdMode::Never,
    };
    let mut files = Vec::new();
    let mut opened_files = Vec::new();
    let mut ros_distro = meta
        .as_ref()
        .map(|m| m.ros_distro.trim().to_string())
        .filter(|d| !d.is_empty());
    for (storage, file_compressed) in opened {
        let mut topic_map = BTreeMap::new();
        let file = match &storage {
            Storage::Sqlite(db) => {
                for t in &db.topics {
                    let def = db.definitions.get(&t.type_name).map(|(_, text)| text);
                    let i = table.index_for(&t.name, &t.type_name, &t.serialization_format, def);
                    topic_map.insert(t.id, i);
                    table.add_count(i, db.stats.get(&t.id).map_or(0, |s| s.count));
                }
                let orphans: u64 = db
                    .stats
                    .iter()
                    .filter(|(id, _)| !topic_map.contains_key(id))
                    .map(|(_, s)| s.count)
                    .sum();
                if orphans > 0 {
                    warnings.push(format!(
                        "{}: {orphans} message(s) refer to topic ids missing from the topics table",
                        db.path.display()
                    ));
                }
                if db.wal_copied {
                    warnings.push(format!(
                        "{}: has a non-empty -wal file; read from a private copy so that its \
                         messages are included",
                        db.path.display()
                    ));
                }
                if ros_distro.is_none() {
                    ros_distro = db.ros_distro.clone().filter(|d| !d.is_empty());
                }
                let range = db.time_range();
                BagFile {
                    path: db.path.clone(),
                    storage: StorageKind::Sqlite3,
                    size_bytes: file_size(&db.path),
                    file_compressed,
                    message_count: db.message_count(),
                    start_ns: range.map(|r| r.0),
                    end_ns: range.map(|r| r.1),
                }
            }
            Storage::Mcap(m) => {
                for ch in m.channels.values() {
                    let i = table.index_for(
                        &ch.topic,
                        &ch.schema_name,
                        &ch.message_encoding,
                        ch.schema_text.as_ref(),
                    );
                    topic_map.insert(i64::from(ch.id), i);
                    table.add_count(i, m.counts.get(&ch.id).copied().unwrap_or(0));
                }
                if let Some(e) = &m.scan_error {
                    warnings.push(format!(
                        "{}: reading stopped early ({e}); {} message(s) readable",
                        m.path.display(),
                        m.message_count()
                    ));
                } else if let Some(e) = &m.summary_error {
                    // The scan read the whole file: only the index was lost.
                    warnings.push(format!(
                        "{}: summary section unreadable ({e}); channels and counts taken from a \
                         scan of the whole file",
                        m.path.display()
                    ));
                }
                BagFile {
                    path: m.path.clone(),
                    storage: StorageKind::Mcap,
                    size_bytes: file_size(&m.path),
                    file_compressed,
                    message_count: m.message_count(),
                    start_ns: m.time_range.map(|r| to_i64(r.0)),
                    end_ns: m.time_range.map(|r| to_i64(r.1)),
                }
            }
        };
        files.push(file);
        opened_files.push(OpenedFile {
            storage,
            topic_map,
            zstd,
        });
    }
    // Warnings about metadata.yaml name it (a bag folder's path when it is not known).
    let yaml_shown = metadata_path
        .as_deref()
        .unwrap_or(path)
        .display()
        .to_string();
    if meta.is_some() {
        for t in table.topics.iter().skip(in_metadata) {
            warnings.push(format!(
                "{yaml_shown}: topic '{}' is in the storage but not in it",
                t.name
            ));
        }
    }
    warnings.append(&mut table.type_conflicts);
    let kinds: Vec<StorageKind> = files.iter().map(|f| f.storage).collect();
    let actual = kinds.first().map(|k| k.id()).unwrap_or("");
    if kinds.iter().any(|k| k.id() != actual) {
        warnings.push(format!(
            "{}: the bag mixes sqlite3 and mcap storage files",
            path.display()
        ));
    }
    let storage_id = match &meta {
        Some(m) if !m.storage_identifier.trim().is_empty() => {
            let declared = m.storage_identifier.trim().to_string();
            if !actual.is_empty() && declared != actual {
                warnings.push(format!(
                    "{yaml_shown}: says storage '{declared}' but the files are {actual}"
                ));
            }
            declared
        }
        _ => actual.to_string(),
    };
    let compression = match &meta {
        Some(m) => m.compression().unwrap_or(Compression::None),
        None if files.iter().any(|f| f.file_compressed) => Compression::ZstdFile,
        None => Compression::None,
    };
    Ok(Bag {
        path: path.to_path_buf(),
        layout,
        storage_id,
        metadata: meta,
        metadata_path,
        compression,
        files,
        opened: opened_files,
        topics: table.topics,
        warnings,
        ros_distro,
        _temp: temp.into_inner(),
    })
}

fn file_size(path: &Path) -> u64 {
    std::fs::metadata(path).map(|m| m.len()).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec!["b_10.db3", "b_9.db3", "b_0.db3", "a.db3", "b_1.db3"];
        v.sort_by_key(|s| natural_key(s));
        assert_eq!(
            v,
            vec!["a.db3", "b_0.db3", "b_1.db3", "b_9.db3", "b_10.db3"]
        );
    }
}
