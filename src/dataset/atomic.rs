//! Files that appear complete or not at all: write to a temporary name in the same directory
//! (same filesystem, so the rename is atomic), fsync, rename, fsync the directory.
//!
//! Temporary names are `.<final name>.<host>-<pid>-<n>.tmp`: hidden, and ending in `.tmp` so
//! that no reader's `*.parquet` / `*.json` pattern ever sees a half-written file. A killed
//! writer leaves its file behind; the host and pid in the name let a later run on that host
//! remove it once that process is gone ([`remove_stale_temp_files`]), while the files of a
//! live writer (another shard sharing the cache) are left alone.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use super::error::{DatasetError, Result};
use super::fault;

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Suffix of every temporary file and directory canopy creates.
pub const TEMP_SUFFIX: &str = ".tmp";

/// A file being written under a temporary name; [`AtomicFile::commit`] renames it into place.
/// Dropped without commit (an error, a panic elsewhere), it removes its temporary file.
#[derive(Debug)]
pub struct AtomicFile {
    file: Option<File>,
    temp: PathBuf,
    target: PathBuf,
}

impl AtomicFile {
    /// Creates the temporary file beside `target` (creating the parent directories).
    pub fn create(target: &Path) -> Result<AtomicFile> {
        let parent = parent_of(target);
        create_dir_all(&parent)?;
        let name = target
            .file_name()
            .ok_or_else(|| DatasetError::io(target, std::io::Error::other("no file name")))?
            .to_string_lossy();
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let temp = parent.join(format!(
            ".{name}.{}-{n}{TEMP_SUFFIX}",
            crate::stale::owner_tag()
        ));
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(&temp)
            .map_err(|e| DatasetError::io(&temp, e))?;
        Ok(AtomicFile {
            file: Some(file),
            temp,
            target: target.to_path_buf(),
        })
    }

    /// The open temporary file (write through `&mut File`, e.g. into a parquet writer).
    pub fn file_mut(&mut self) -> Result<&mut File> {
        let temp = &self.temp;
        self.file
            .as_mut()
            .ok_or_else(|| DatasetError::io(temp, std::io::Error::other("already committed")))
    }

    /// The temporary path (for error messages).
    pub fn temp_path(&self) -> &Path {
        &self.temp
    }

    /// The final path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Flushes and fsyncs the data, renames it to the final name (replacing an older file
    /// atomically) and fsyncs the directory so the rename itself survives a crash.
    pub fn commit(mut self) -> Result<PathBuf> {
        let mut file = self.file.take().ok_or_else(|| {
            DatasetError::io(&self.temp, std::io::Error::other("already committed"))
        })?;
        file.flush().map_err(|e| DatasetError::io(&self.temp, e))?;
        file.sync_all()
            .map_err(|e| DatasetError::io(&self.temp, e))?;
        drop(file);
        fault::point(fault::FILE_SYNCED);
        fs::rename(&self.temp, &self.target).map_err(|e| DatasetError::io(&self.target, e))?;
        fault::point(fault::FILE_RENAMED);
        sync_dir(&parent_of(&self.target))?;
        Ok(self.target.clone())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            // Not committed: the half-written temporary file must not stay behind.
            let _ = fs::remove_file(&self.temp);
        }
    }
}

/// Writes `bytes` to `target` atomically.
pub fn write_atomic(target: &Path, bytes: &[u8]) -> Result<PathBuf> {
    let mut f = AtomicFile::create(target)?;
    let temp = f.temp_path().to_path_buf();
    f.file_mut()?
        .write_all(bytes)
        .map_err(|e| DatasetError::io(&temp, e))?;
    f.commit()
}

/// `fs::create_dir_all` with the path in the error.
pub fn create_dir_all(dir: &Path) -> Result<()> {
    fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))
}

/// Removes a directory tree if it exists; returns whether it did.
pub fn remove_dir_all_if_exists(dir: &Path) -> Result<bool> {
    match fs::remove_dir_all(dir) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(DatasetError::io(dir, e)),
    }
}

/// Renames `from` to `to` if `from` exists; returns whether it did.
pub fn rename_if_exists(from: &Path, to: &Path) -> Result<bool> {
    match fs::rename(from, to) {
        Ok(()) => Ok(true),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
        Err(e) => Err(DatasetError::io(from, e)),
    }
}

/// Makes a directory's entries (renames, creations) durable. A no-op where directories cannot
/// be opened (not Unix).
pub fn sync_dir(dir: &Path) -> Result<()> {
    #[cfg(unix)]
    {
        let d = File::open(dir).map_err(|e| DatasetError::io(dir, e))?;
        d.sync_all().map_err(|e| DatasetError::io(dir, e))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    fault::point(fault::DIR_SYNCED);
    Ok(())
}

/// Removes the temporary files in `dir` (not recursively) whose writer ran on this host and
/// is no longer alive: what a killed run left. Returns how many it removed.
pub fn remove_stale_temp_files(dir: &Path) -> Result<u64> {
    let rd = match fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(DatasetError::io(dir, e)),
    };
    let mut removed = 0;
    for entry in rd {
        let entry = entry.map_err(|e| DatasetError::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(stem) = name
            .strip_prefix('.')
            .and_then(|n| n.strip_suffix(TEMP_SUFFIX))
        else {
            continue;
        };
        // `<final name>.<host>-<pid>-<n>`.
        if crate::stale::stale_prefix(stem).is_some_and(|b| b.len() > 1 && b.ends_with('.')) {
            let p = entry.path();
            match fs::remove_file(&p) {
                Ok(()) => removed += 1,
                // Another run removed it first.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(DatasetError::io(&p, e)),
            }
        }
    }
    Ok(removed)
}

fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "canopy-atomic-{name}-{}-{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        remove_dir_all_if_exists(&dir).unwrap();
        create_dir_all(&dir).unwrap();
        dir
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn commit_replaces_and_leaves_no_temp() {
        let dir = scratch("commit");
        let target = dir.join("a.json");
        write_atomic(&target, b"old").unwrap();
        write_atomic(&target, b"new").unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"new");
        assert_eq!(entries(&dir), vec!["a.json".to_string()]);
        remove_dir_all_if_exists(&dir).unwrap();
    }

    #[test]
    fn dropped_file_removes_its_temp_and_keeps_the_old_file() {
        let dir = scratch("drop");
        let target = dir.join("b.parquet");
        write_atomic(&target, b"complete").unwrap();
        {
            let mut f = AtomicFile::create(&target).unwrap();
            f.file_mut().unwrap().write_all(b"half").unwrap();
            assert!(f.temp_path().exists());
            assert!(
                f.temp_path()
                    .file_name()
                    .unwrap()
                    .to_string_lossy()
                    .ends_with(TEMP_SUFFIX)
            );
        }
        assert_eq!(fs::read(&target).unwrap(), b"complete");
        assert_eq!(entries(&dir), vec!["b.parquet".to_string()]);
        remove_dir_all_if_exists(&dir).unwrap();
    }
}
