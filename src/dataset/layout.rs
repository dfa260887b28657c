//! Where every file of a dataset lives (LeRobot v3.0 layout), how data and episodes files are
//! numbered, and where the dataset's cache lives ([`super::cache`]: outside the dataset, so the
//! dataset holds each row once).
//!
//! ```text
//! OUT/
//!   data/chunk-000/file-000.parquet ...                       whole episodes per file
//!   meta/info.json  meta/stats.json  meta/tasks.parquet  meta/canopy.json  (meta/canon.json)
//!   meta/episodes/chunk-000/file-000.parquet ...              episode rows, split as data is
//! OUT.cache/                                                  (or --cache-dir / [run] cache_dir)
//!   parts/<input-sha256[..16]>-<config-hash[..16]>.parquet    one per input (unit of work)
//!   finalize.tmp/  previous.tmp/                              finalize's scratch space
//! ```

use std::path::{Path, PathBuf};

use super::error::{DatasetError, Result};

/// LeRobot's format version that canopy writes.
pub const CODEBASE_VERSION: &str = "v3.0";
/// LeRobot's default number of files per chunk directory.
pub const DEFAULT_CHUNKS_SIZE: u64 = 1000;
/// LeRobot's default size (MiB) past which a new data file is started.
pub const DEFAULT_DATA_FILES_SIZE_IN_MB: u64 = 100;
/// LeRobot's default video file size (MiB); canopy writes no videos but records the key.
pub const DEFAULT_VIDEO_FILES_SIZE_IN_MB: u64 = 200;
/// `data_path` template of `info.json` (Python format syntax, as LeRobot writes it).
pub const DATA_PATH_TEMPLATE: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";

/// The parts directory inside a cache directory.
pub const PARTS_DIR: &str = "parts";
/// Where earlier canopy versions kept the parts: inside the dataset (moved to the cache on the
/// next run, [`super::cache::Cache::open`]).
pub const LEGACY_PARTS_DIR: &str = ".parts";
/// Appended to the dataset directory's name for its default cache directory (a sibling).
pub const CACHE_SUFFIX: &str = ".cache";
pub const DATA_DIR: &str = "data";
pub const META_DIR: &str = "meta";
pub const INFO_PATH: &str = "meta/info.json";
pub const STATS_PATH: &str = "meta/stats.json";
pub const TASKS_PATH: &str = "meta/tasks.parquet";
pub const CANOPY_META_PATH: &str = "meta/canopy.json";
/// The canon stage's record of a canonical dataset (`canon::stage::CanonMeta`).
pub const CANON_META_PATH: &str = "meta/canon.json";
/// The episodes table's directory: `chunk-CCC/file-FFF.parquet` under it, numbered as data
/// files are ([`FileId::episodes_path`]).
pub const EPISODES_DIR: &str = "meta/episodes";
/// The staging directory (in the cache) finalize builds a new dataset in.
pub const STAGING_DIR: &str = "finalize.tmp";
/// Where finalize moves the previous `data/` and `meta/` (in the cache) before deleting them.
pub const TRASH_DIR: &str = "previous.tmp";
/// The staging and trash directories of the old layout, inside the dataset.
pub const LEGACY_TEMP_DIRS: [&str; 2] = [".finalize.tmp", ".previous.tmp"];

/// The manifests of sharded runs, in the cache (`shards/<stage>-<config16>/shard-I-of-N.json`).
pub const SHARDS_DIR: &str = "shards";
/// The join lock file in the cache.
pub const JOIN_LOCK: &str = "join.lock";

/// Length of the hash prefixes in a part's file name.
pub const PART_HASH_PREFIX: usize = 16;

/// A data file's (chunk, file) number pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct FileId {
    pub chunk: u64,
    pub file: u64,
}

impl FileId {
    pub const FIRST: FileId = FileId { chunk: 0, file: 0 };

    /// The next file: file numbers restart at 0 in a new chunk every `chunks_size` files
    /// (LeRobot's `update_chunk_file_indices`).
    pub fn next(self, chunks_size: u64) -> Result<FileId> {
        if chunks_size == 0 {
            return Err(DatasetError::Option {
                key: "chunks_size",
                reason: "must be at least 1".into(),
            });
        }
        let overflow = || DatasetError::Option {
            key: "chunks_size",
            reason: "file numbering overflows u64".into(),
        };
        if self.file.checked_add(1).ok_or_else(overflow)? >= chunks_size {
            Ok(FileId {
                chunk: self.chunk.checked_add(1).ok_or_else(overflow)?,
                file: 0,
            })
        } else {
            Ok(FileId {
                chunk: self.chunk,
                file: self.file + 1,
            })
        }
    }

    /// `data/chunk-CCC/file-FFF.parquet`, relative to the dataset root.
    pub fn data_path(self) -> PathBuf {
        self.under(Path::new(DATA_DIR))
    }

    /// `meta/episodes/chunk-CCC/file-FFF.parquet`, relative to the dataset root.
    pub fn episodes_path(self) -> PathBuf {
        self.under(Path::new(EPISODES_DIR))
    }

    fn under(self, dir: &Path) -> PathBuf {
        dir.join(format!("chunk-{:03}", self.chunk))
            .join(format!("file-{:03}.parquet", self.file))
    }

    /// The numbers of a `chunk-CCC` directory and a `file-FFF.parquet` file name (any number of
    /// digits); `None` for other names (temporary files, anything else).
    pub fn parse(chunk_dir: &str, file_name: &str) -> Option<FileId> {
        let digits = |s: &str| {
            (!s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()))
                .then(|| s.parse::<u64>().ok())
                .flatten()
        };
        let chunk = digits(chunk_dir.strip_prefix("chunk-")?)?;
        let file = digits(file_name.strip_prefix("file-")?.strip_suffix(".parquet")?)?;
        Some(FileId { chunk, file })
    }
}

/// The name of the part file of one input under one config:
/// `<input-sha256[..16]>-<config-hash[..16]>.parquet`. Both hashes must be lowercase hex
/// of at least 16 digits.
pub fn part_file_name(input_sha256: &str, config_hash: &str) -> Result<String> {
    let input = hash_prefix("input_sha256", input_sha256)?;
    let config = hash_prefix("config_hash", config_hash)?;
    Ok(format!("{input}-{config}.parquet"))
}

/// The first 16 hex digits of a hash, checked.
pub fn hash_prefix<'a>(key: &'static str, hash: &'a str) -> Result<&'a str> {
    let prefix = hash
        .get(..PART_HASH_PREFIX)
        .ok_or_else(|| DatasetError::Option {
            key,
            reason: format!("`{hash}` is shorter than {PART_HASH_PREFIX} hex digits"),
        })?;
    if !hash
        .bytes()
        .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
    {
        return Err(DatasetError::Option {
            key,
            reason: format!("`{hash}` is not lowercase hex"),
        });
    }
    Ok(prefix)
}

/// Whether a file name is a finished part of any config: `<16 hex>-<16 hex>.parquet`.
pub fn is_part_file_name(file_name: &str) -> bool {
    let hex16 = |s: &str| s.len() == PART_HASH_PREFIX && s.bytes().all(|b| b.is_ascii_hexdigit());
    file_name
        .strip_suffix(".parquet")
        .and_then(|stem| stem.split_once('-'))
        .is_some_and(|(input, config)| hex16(input) && hex16(config))
}

/// Whether a file name is a finished part of the config whose hash prefix is `config16`.
pub fn is_part_of_config(file_name: &str, config16: &str) -> bool {
    let Some(stem) = file_name.strip_suffix(".parquet") else {
        return false;
    };
    let Some((input, config)) = stem.split_once('-') else {
        return false;
    };
    input.len() == PART_HASH_PREFIX
        && input.bytes().all(|b| b.is_ascii_hexdigit())
        && config == config16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunk_numbering_rolls_over_every_chunks_size_files() {
        let mut id = FileId::FIRST;
        let mut seen = vec![id];
        for _ in 0..6 {
            id = id.next(3).unwrap();
            seen.push(id);
        }
        let pairs: Vec<(u64, u64)> = seen.iter().map(|f| (f.chunk, f.file)).collect();
        assert_eq!(
            pairs,
            vec![(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2), (2, 0)]
        );
        // chunks_size 1: every file is its own chunk.
        assert_eq!(FileId::FIRST.next(1).unwrap(), FileId { chunk: 1, file: 0 });
        assert!(FileId::FIRST.next(0).is_err());
    }

    #[test]
    fn paths_match_lerobot_templates() {
        let id = FileId { chunk: 2, file: 17 };
        assert_eq!(
            id.data_path(),
            PathBuf::from("data/chunk-002/file-017.parquet")
        );
        // Python's {:03d} widens past three digits; so does Rust's {:03}.
        let big = FileId {
            chunk: 1234,
            file: 5,
        };
        assert_eq!(
            big.data_path(),
            PathBuf::from("data/chunk-1234/file-005.parquet")
        );
        assert_eq!(
            id.episodes_path(),
            PathBuf::from("meta/episodes/chunk-002/file-017.parquet")
        );
        assert_eq!(FileId::parse("chunk-002", "file-017.parquet"), Some(id));
        assert_eq!(FileId::parse("chunk-1234", "file-005.parquet"), Some(big));
        for (c, f) in [
            ("chunk-002", ".file-017.parquet.12-0.tmp"),
            ("chunk-002", "file-017.parquet.tmp"),
            ("chunk-", "file-000.parquet"),
            ("chunk-0a", "file-000.parquet"),
            ("chunk-000", "file-+1.parquet"),
            ("x-000", "file-000.parquet"),
        ] {
            assert_eq!(FileId::parse(c, f), None, "{c}/{f}");
        }
    }

    #[test]
    fn part_names_use_16_digit_prefixes() {
        let a = "0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef";
        let b = "fedcba9876543210fedcba9876543210fedcba9876543210fedcba9876543210";
        let name = part_file_name(a, b).unwrap();
        assert_eq!(name, "0123456789abcdef-fedcba9876543210.parquet");
        assert!(is_part_of_config(&name, "fedcba9876543210"));
        assert!(!is_part_of_config(&name, "0123456789abcdef"));
        assert!(!is_part_of_config(
            &format!("{name}.tmp"),
            "fedcba9876543210"
        ));
        assert!(is_part_file_name(&name));
        assert!(!is_part_file_name(&format!(".{name}.4242-0.tmp")));
        assert!(!is_part_file_name("0123456789abcdef-fedcba98.parquet"));
        assert!(part_file_name("abc", b).is_err());
        assert!(part_file_name(&a.to_uppercase(), b).is_err());
    }
}
