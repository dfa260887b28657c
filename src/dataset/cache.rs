//! A dataset's cache: the parts (one per input and config, [`super::part`]) and finalize's
//! scratch space, kept outside the dataset directory so that the dataset holds each row once
//! (a query over `OUT/**/*.parquet` sees the dataset's files and nothing else).
//!
//! ```text
//! CACHE/                 default: OUT.cache, beside OUT (`out/sample/clouds.cache`)
//!   parts/<input-sha256[..16]>-<config-hash[..16]>.parquet
//!   finalize.tmp/        the new data/ + meta/ being built
//!   previous.tmp/        the old data/ + meta/ being swapped out
//! ```
//!
//! Finalize moves `finalize.tmp/data` and `finalize.tmp/meta` into `OUT` by rename, so the cache
//! must be on the filesystem of `OUT` ([`Cache::open`] checks). One cache belongs to one dataset
//! ([`Cache::prune`] drops every part the dataset's current run does not name). Datasets written
//! before the cache moved out kept their parts in `OUT/.parts`: the first [`Cache::open`] moves
//! them into the cache by rename.

use std::collections::BTreeSet;
use std::ffi::OsString;
use std::path::{Path, PathBuf};

use super::atomic::{
    TEMP_SUFFIX, create_dir_all, remove_dir_all_if_exists, remove_stale_temp_files, sync_dir,
};
use super::error::{DatasetError, Result};
use super::layout::{
    CACHE_SUFFIX, LEGACY_PARTS_DIR, LEGACY_TEMP_DIRS, PARTS_DIR, STAGING_DIR, TRASH_DIR,
    is_part_file_name,
};
use super::part::PartKey;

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
        Ok(cache)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `CACHE/parts`.
    pub fn parts_dir(&self) -> PathBuf {
        self.root.join(PARTS_DIR)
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
        for d in LEGACY_TEMP_DIRS {
            remove_dir_all_if_exists(&out.join(d))?;
        }
        sync_dir(out)?;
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
