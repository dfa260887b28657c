//! The join lock (issue 12 item 4): one `--join` at a time per cache. An advisory `flock` on
//! `CACHE/join.lock`, so the kernel drops it when the holder exits, killed or not: a stale lock
//! file is harmless and never needs removing by hand. A second join while one holds it is
//! refused at once with [`DatasetError::Locked`] naming the holder (host and pid, written into
//! the file), rather than waiting: a scheduler re-runs a failed step, a silent wait would only
//! hide a second chain writing into the same dataset.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::PathBuf;

use super::cache::Cache;
use super::error::{DatasetError, Result};
use super::layout::JOIN_LOCK;

/// Held while it lives; dropping it releases the lock.
#[derive(Debug)]
pub struct JoinLock {
    _file: File,
    path: PathBuf,
}

impl JoinLock {
    /// The lock file.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }
}

/// Takes the cache's join lock, or fails at once if another process holds it.
pub fn lock_join(cache: &Cache) -> Result<JoinLock> {
    let path = cache.root().join(JOIN_LOCK);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| DatasetError::io(&path, e))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            let mut holder = String::new();
            // Best effort: the holder may be between truncating and writing its name.
            let _ = file.read_to_string(&mut holder);
            let holder = match holder.trim() {
                "" => "holder unknown".to_string(),
                h => h.to_string(),
            };
            return Err(DatasetError::Locked { path, holder });
        }
        Err(TryLockError::Error(e)) => return Err(DatasetError::io(&path, e)),
    }
    let who = format!("host {} pid {}\n", crate::stale::host(), std::process::id());
    file.set_len(0)
        .and_then(|()| file.seek(SeekFrom::Start(0)).map(|_| ()))
        .and_then(|()| file.write_all(who.as_bytes()))
        .map_err(|e| DatasetError::io(&path, e))?;
    Ok(JoinLock { _file: file, path })
}
