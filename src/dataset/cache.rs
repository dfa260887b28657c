//! A dataset's cache: the parts (one per input and config, [`super::part`]) and finalize's
//! scratch space, kept outside the dataset directory so that the dataset holds each row once
//! (a query over `OUT/**/*.parquet` sees the dataset's files and nothing else).
//!
//! ```text
//! CACHE/                 default: OUT.cache, beside OUT (`out/sample/clouds.cache`)
//!   parts/<input-sha256[..16]>-<config-hash[..16]>.parquet
//!   hashes/<sha256(absolute path)[..32]>.json   content hash index of the inputs (below)
//!   finalize.tmp/        the new data/ + meta/ being built
//!   previous.tmp/        the old data/ + meta/ being swapped out
//! ```
//!
//! Finalize moves `finalize.tmp/data` and `finalize.tmp/meta` into `OUT` by rename, so the cache
//! must be on the filesystem of `OUT` ([`Cache::open`] checks). One cache belongs to one dataset
//! ([`Cache::prune`] drops every part the dataset's current run does not name). Datasets written
//! before the cache moved out kept their parts in `OUT/.parts`: the first [`Cache::open`] moves
//! them into the cache by rename.
//!
//! **Input hash index** (issue 13 item 2): the part key needs each input's SHA-256 before
//! anything else, and hashing a 1.4 GB bag costs seconds on a no-op re-run. [`Cache::source_info`]
//! hashes like [`super::sha256_path`] but takes each file's hash from `hashes/` when the file's
//! (absolute path, device, inode, size, mtime, ctime) are those recorded with it. ctime cannot be
//! set back by a user (`touch -d` sets mtime, and moves ctime forward), so any rewrite is seen. A
//! file changed in the second before it was hashed is not recorded (a later write in the same
//! timestamp tick could leave all of these unchanged: git's "racy" entries). Any entry that does
//! not parse or match is ignored and rewritten: the index is only ever a shortcut to the hash.

use std::collections::BTreeSet;
use std::ffi::OsString;
use std::path::{Path, PathBuf};

use super::atomic::{
    TEMP_SUFFIX, create_dir_all, remove_dir_all_if_exists, remove_stale_temp_files, sync_dir,
    write_atomic,
};
use super::error::{DatasetError, Result};
use super::layout::{
    CACHE_SUFFIX, LEGACY_PARTS_DIR, LEGACY_TEMP_DIRS, PARTS_DIR, STAGING_DIR, TRASH_DIR,
    is_part_file_name,
};
use super::part::PartKey;
use super::provenance::{SourceInfo, sha256_file, sha256_path_with};

/// `CACHE/hashes`: the input hash index.
const HASHES_DIR: &str = "hashes";

/// A file whose mtime or ctime is less than this old when it is hashed is not recorded.
const RACY_WINDOW: std::time::Duration = std::time::Duration::from_secs(1);

/// What identifies one version of a file: an index entry is used only while all of it matches.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
struct FileStamp {
    path: String,
    dev: u64,
    ino: u64,
    size: u64,
    mtime_ns: i128,
    ctime_ns: i128,
}

impl FileStamp {
    /// The stamp of `file` now; `None` where the platform has no inode numbers.
    #[cfg(unix)]
    fn of(file: &Path) -> Result<Option<FileStamp>> {
        use std::os::unix::fs::MetadataExt;
        let abs = std::path::absolute(file).map_err(|e| DatasetError::io(file, e))?;
        let m = std::fs::metadata(&abs).map_err(|e| DatasetError::io(file, e))?;
        let ns = |s: i64, n: i64| i128::from(s) * 1_000_000_000 + i128::from(n);
        Ok(Some(FileStamp {
            path: abs.to_string_lossy().into_owned(),
            dev: m.dev(),
            ino: m.ino(),
            size: m.len(),
            mtime_ns: ns(m.mtime(), m.mtime_nsec()),
            ctime_ns: ns(m.ctime(), m.ctime_nsec()),
        }))
    }

    #[cfg(not(unix))]
    fn of(_file: &Path) -> Result<Option<FileStamp>> {
        Ok(None)
    }

    /// Neither time is within `window` of now (or in the future).
    fn settled(&self, window: std::time::Duration) -> bool {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i128);
        let newest = self.mtime_ns.max(self.ctime_ns);
        now - newest >= window.as_nanos() as i128
    }
}

/// One entry of the input hash index.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
struct HashEntry {
    stamp: FileStamp,
    sha256: String,
}

/// The cache directory of one dataset.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Cache {
    root: PathBuf,
}

/// What [`Cache::prune`] removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PruneSummary {
    /// Parts no current input and config refers to, removed.
    pub removed: u64,
    /// Their bytes.
    pub removed_bytes: u64,
    /// Temporary files of interrupted part writes, removed.
    pub removed_temp: u64,
    /// Parts kept.
    pub kept: u64,
}

fn cache_error(reason: String) -> DatasetError {
    DatasetError::Option {
        key: "cache_dir",
        reason,
    }
}

impl Cache {
    /// The default cache directory of the dataset `out`: `OUT.cache` beside it.
    pub fn default_dir(out: &Path) -> Result<PathBuf> {
        let with_suffix = |p: &Path| {
            p.file_name().map(|name| {
                let mut n: OsString = name.to_os_string();
                n.push(CACHE_SUFFIX);
                p.with_file_name(n)
            })
        };
        if let Some(dir) = with_suffix(out) {
            return Ok(dir);
        }
        // `.` or `..`: name the directory itself.
        let abs = std::fs::canonicalize(out).map_err(|e| DatasetError::io(out, e))?;
        with_suffix(&abs).ok_or_else(|| {
            cache_error(format!(
                "{} has no directory name to put `{CACHE_SUFFIX}` after: give a cache directory",
                out.display()
            ))
        })
    }

    /// Opens (creating) the cache of the dataset `out`: `dir`, or [`Cache::default_dir`].
    /// Creates `out` too. Errors: a cache inside the dataset or around it (finalize replaces
    /// the dataset's folders; a cache inside it would be read as rows), or on another
    /// filesystem (finalize renames into `out`). Moves the parts of an earlier layout
    /// (`OUT/.parts`) into the cache by rename and removes that layout's scratch directories.
    /// Removes the temporary part files of killed runs on this host
    /// ([`super::atomic::remove_stale_temp_files`]; a live shard's are kept).
    pub fn open(out: &Path, dir: Option<&Path>) -> Result<Cache> {
        let root = match dir {
            Some(d) => d.to_path_buf(),
            None => Cache::default_dir(out)?,
        };
        let abs = |p: &Path| std::path::absolute(p).map_err(|e| DatasetError::io(p, e));
        let (out_abs, root_abs) = (abs(out)?, abs(&root)?);
        if out_abs.starts_with(&root_abs) || root_abs.starts_with(&out_abs) {
            return Err(cache_error(format!(
                "{} and the dataset {} must not contain one another",
                root.display(),
                out.display()
            )));
        }
        create_dir_all(out)?;
        create_dir_all(&root)?;
        same_filesystem(out, &root)?;
        let cache = Cache { root };
        cache.adopt_legacy_parts(out)?;
        create_dir_all(&cache.parts_dir())?;
        remove_stale_temp_files(&cache.parts_dir())?;
        remove_stale_temp_files(&cache.hashes_dir())?;
        Ok(cache)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `CACHE/parts`.
    pub fn parts_dir(&self) -> PathBuf {
        self.root.join(PARTS_DIR)
    }

    /// `CACHE/hashes`, the input hash index (created when the first entry is written).
    pub fn hashes_dir(&self) -> PathBuf {
        self.root.join(HASHES_DIR)
    }

    /// The input `path` (a file or a rosbag2 folder) recorded as given: its SHA-256 as
    /// [`super::sha256_path`] computes it, each file's hash taken from the index when the file is
    /// unchanged (see the module docs), hashed (and recorded) otherwise.
    pub fn source_info(&self, path: &Path) -> Result<SourceInfo> {
        let (sha256, size_bytes) =
            sha256_path_with(path, &mut |file| self.file_hash(file, RACY_WINDOW))?;
        Ok(SourceInfo {
            path: path.to_string_lossy().into_owned(),
            sha256,
            size_bytes,
        })
    }

    /// [`Cache::source_info`] when the index knows every file of `path` unchanged (nothing is
    /// hashed), else `None`: a batch then hashes beside pass 1 (issue 13 item 2).
    pub fn indexed_source_info(&self, path: &Path) -> Result<Option<SourceInfo>> {
        let mut missed = false;
        let (sha256, size_bytes) = sha256_path_with(path, &mut |file| {
            Ok(match FileStamp::of(file)? {
                Some(stamp) => match self.recorded_hash(&stamp) {
                    Some(sha) => (sha, stamp.size),
                    None => {
                        missed = true;
                        (String::new(), 0)
                    }
                },
                None => {
                    missed = true;
                    (String::new(), 0)
                }
            })
        })?;
        Ok((!missed).then(|| SourceInfo {
            path: path.to_string_lossy().into_owned(),
            sha256,
            size_bytes,
        }))
    }

    /// The index's entry of a file stamped `stamp`.
    fn hash_entry_path(&self, stamp: &FileStamp) -> PathBuf {
        self.hashes_dir().join(format!(
            "{}.json",
            &super::provenance::config_hash(&stamp.path)[..32]
        ))
    }

    /// The SHA-256 the index records for a file stamped `stamp`, if it is that file unchanged.
    fn recorded_hash(&self, stamp: &FileStamp) -> Option<String> {
        std::fs::read(self.hash_entry_path(stamp))
            .ok()
            .and_then(|b| serde_json::from_slice::<HashEntry>(&b).ok())
            .filter(|e| e.stamp == *stamp)
            .map(|e| e.sha256)
    }

    /// One file's SHA-256 and size, from the index or hashed; `racy`: see [`RACY_WINDOW`].
    fn file_hash(&self, file: &Path, racy: std::time::Duration) -> Result<(String, u64)> {
        let Some(stamp) = FileStamp::of(file)? else {
            return sha256_file(file);
        };
        let entry_path = self.hash_entry_path(&stamp);
        if let Some(sha256) = self.recorded_hash(&stamp) {
            return Ok((sha256, stamp.size));
        }
        let (sha256, size) = sha256_file(file)?;
        // Recorded only if the file did not change while it was read and has settled.
        if size == stamp.size
            && FileStamp::of(file)?.as_ref() == Some(&stamp)
            && stamp.settled(racy)
        {
            let entry = HashEntry {
                stamp,
                sha256: sha256.clone(),
            };
            let bytes = serde_json::to_vec(&entry)
                .map_err(|e| DatasetError::json(entry_path.clone(), e))?;
            create_dir_all(&self.hashes_dir())?;
            write_atomic(&entry_path, &bytes)?;
        }
        Ok((sha256, size))
    }

    /// Where finalize builds the new dataset.
    pub fn staging_dir(&self) -> PathBuf {
        self.root.join(STAGING_DIR)
    }

    /// Where finalize moves the previous dataset's folders before deleting them.
    pub fn trash_dir(&self) -> PathBuf {
        self.root.join(TRASH_DIR)
    }

    /// Moves `out/.parts/*` into `parts/` (one rename for the whole directory when the cache
    /// has no parts yet, else one per part; a part already in the cache is the same input
    /// under the same config and the old copy is dropped), then removes `out/.parts` and the
    /// old layout's staging and trash directories. Shards of one run may do this at once: a
    /// source another process moved first is not an error.
    fn adopt_legacy_parts(&self, out: &Path) -> Result<()> {
        let legacy = out.join(LEGACY_PARTS_DIR);
        let parts = self.parts_dir();
        let moved = |from: &Path, to: &Path| match std::fs::rename(from, to) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(DatasetError::io(from, e)),
        };
        if legacy.is_dir() {
            if !parts.exists() {
                moved(&legacy, &parts)?;
            } else {
                for entry in std::fs::read_dir(&legacy).map_err(|e| DatasetError::io(&legacy, e))? {
                    let entry = entry.map_err(|e| DatasetError::io(&legacy, e))?;
                    let name = entry.file_name();
                    if !is_part_file_name(&name.to_string_lossy()) {
                        continue;
                    }
                    let target = parts.join(&name);
                    if !target.exists() {
                        moved(&entry.path(), &target)?;
                    }
                }
                remove_dir_all_if_exists(&legacy)?;
            }
            sync_dir(&self.root)?;
        }
        // Synced only when something was removed: an fsync of the output directory costs
        // 40-150 ms right after a large tree was deleted (the journal's commit), on every run.
        let mut removed = false;
        for d in LEGACY_TEMP_DIRS {
            removed |= remove_dir_all_if_exists(&out.join(d))?;
        }
        if removed {
            sync_dir(out)?;
        }
        Ok(())
    }

    /// Removes every part that is not one of `keep` (the inputs of this run under its config),
    /// and the temporary files interrupted part writes left. Files that are neither are left
    /// alone. Run it only after a complete run: a part it removes is recomputed when needed.
    pub fn prune(&self, keep: &[PartKey]) -> Result<PruneSummary> {
        let keep: BTreeSet<String> = keep.iter().map(PartKey::file_name).collect();
        let dir = self.parts_dir();
        let mut summary = PruneSummary::default();
        let rd = match std::fs::read_dir(&dir) {
            Ok(rd) => rd,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(summary),
            Err(e) => return Err(DatasetError::io(&dir, e)),
        };
        for entry in rd {
            let entry = entry.map_err(|e| DatasetError::io(&dir, e))?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let path = entry.path();
            if is_part_file_name(&name) {
                if keep.contains(&name) {
                    summary.kept += 1;
                    continue;
                }
                let bytes = entry.metadata().map_or(0, |m| m.len());
                std::fs::remove_file(&path).map_err(|e| DatasetError::io(&path, e))?;
                summary.removed += 1;
                summary.removed_bytes = summary.removed_bytes.saturating_add(bytes);
            } else if name.starts_with('.') && name.ends_with(TEMP_SUFFIX) {
                std::fs::remove_file(&path).map_err(|e| DatasetError::io(&path, e))?;
                summary.removed_temp += 1;
            }
        }
        sync_dir(&dir)?;
        Ok(summary)
    }
}

#[cfg(unix)]
fn same_filesystem(out: &Path, cache: &Path) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let dev = |p: &Path| {
        std::fs::metadata(p)
            .map(|m| m.dev())
            .map_err(|e| DatasetError::io(p, e))
    };
    if dev(out)? != dev(cache)? {
        return Err(cache_error(format!(
            "{} is on another filesystem than the dataset {}: finalize moves the new dataset \
             from the cache into place by rename, which cannot cross filesystems",
            cache.display(),
            out.display()
        )));
    }
    Ok(())
}

#[cfg(not(unix))]
fn same_filesystem(_out: &Path, _cache: &Path) -> Result<()> {
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("canopy-cache-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// A recorded hash is used while the file's stamp matches (seen here through an entry
    /// rewritten to a wrong hash), and a changed file is hashed again.
    #[test]
    fn the_hash_index_is_used_only_for_an_unchanged_file() {
        let dir = scratch("index");
        let cache = Cache::open(&dir.join("ds"), None).unwrap();
        let bag = dir.join("bag.mcap");
        std::fs::write(&bag, b"abc").unwrap();
        let abc = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
        let zero = std::time::Duration::ZERO;
        assert_eq!(cache.file_hash(&bag, zero).unwrap(), (abc.to_string(), 3));
        let entries: Vec<PathBuf> = std::fs::read_dir(cache.hashes_dir())
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        assert_eq!(entries.len(), 1);
        let text = std::fs::read_to_string(&entries[0]).unwrap();
        let forged = "f".repeat(64);
        std::fs::write(&entries[0], text.replace(abc, &forged)).unwrap();
        assert_eq!(cache.file_hash(&bag, zero).unwrap(), (forged, 3));
        // New contents, same size: the mtime / ctime differ, so it is hashed again.
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(&bag, b"abd").unwrap();
        let abd = super::super::provenance::config_hash("abd");
        assert_eq!(cache.file_hash(&bag, zero).unwrap(), (abd.clone(), 3));
        // A folder (a rosbag2 bag) combines its files' hashes as sha256_path does.
        let folder = dir.join("rosbag2");
        std::fs::create_dir_all(&folder).unwrap();
        std::fs::write(folder.join("metadata.yaml"), b"x").unwrap();
        std::fs::copy(&bag, folder.join("bag_0.mcap")).unwrap();
        assert_eq!(
            cache.source_info(&folder).unwrap(),
            SourceInfo::from_path(&folder).unwrap()
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A file written a moment ago is hashed but not recorded (it could still change within
    /// the same timestamp tick).
    #[test]
    fn a_fresh_file_is_not_recorded() {
        let dir = scratch("racy");
        let cache = Cache::open(&dir.join("ds"), None).unwrap();
        let bag = dir.join("bag.db3");
        std::fs::write(&bag, b"abc").unwrap();
        let (sha, size) = cache.file_hash(&bag, RACY_WINDOW).unwrap();
        assert_eq!((sha, size), super::super::sha256_path(&bag).unwrap());
        assert!(!cache.hashes_dir().exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_default_cache_is_a_sibling_named_after_the_dataset() {
        let d = |s: &str| Cache::default_dir(Path::new(s)).unwrap();
        assert_eq!(
            d("out/sample/clouds"),
            PathBuf::from("out/sample/clouds.cache")
        );
        assert_eq!(
            d("out/sample/clouds/"),
            PathBuf::from("out/sample/clouds.cache")
        );
        assert_eq!(d("clouds"), PathBuf::from("clouds.cache"));
        assert_eq!(d("/data/run.1"), PathBuf::from("/data/run.1.cache"));
    }
}
