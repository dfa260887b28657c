//! A private temporary folder, removed when dropped: holds decompressed `*.db3.zstd` files
//! and copies of WAL-mode databases, so nothing is ever written beside the user's bag.

use super::BagError;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// The start of every temporary folder's name.
const PREFIX: &str = "canopy-bag-";

/// Removes the temporary folders in `$TMPDIR` that a canopy process of this host left when it
/// was killed (its pid is gone; [`crate::stale`]): bag-sized copies a dropped [`TempDir`] would
/// have removed. Best effort (a folder that cannot be removed stays, as it would have before);
/// returns how many it removed.
pub fn remove_stale() -> u64 {
    let base = std::env::temp_dir();
    let Ok(rd) = std::fs::read_dir(&base) else {
        return 0;
    };
    let mut removed = 0;
    for entry in rd.filter_map(|e| e.ok()) {
        let name = entry.file_name().to_string_lossy().into_owned();
        if crate::stale::stale_prefix(&name) == Some(PREFIX)
            && std::fs::remove_dir_all(entry.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

#[derive(Debug)]
pub struct TempDir {
    path: PathBuf,
}

impl TempDir {
    /// Creates `$TMPDIR/canopy-bag-<host>-<pid>-<n>` (a fresh name; `create_dir` refuses
    /// existing ones).
    pub fn new() -> Result<Self, BagError> {
        let base = std::env::temp_dir();
        let owner = crate::stale::owner_tag();
        loop {
            let n = COUNTER.fetch_add(1, Ordering::Relaxed);
            let path = base.join(format!("{PREFIX}{owner}-{n}"));
            match std::fs::create_dir(&path) {
                Ok(()) => return Ok(TempDir { path }),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(BagError::io(path, e)),
            }
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        // Best effort: a failure to clean up must not turn into a panic.
        let _ = std::fs::remove_dir_all(&self.path);
    }
}

/// Creates a temporary folder on first use and hands out its path afterwards.
#[derive(Default, Debug)]
pub struct LazyTemp {
    dir: Option<TempDir>,
}

impl LazyTemp {
    pub fn get(&mut self) -> Result<PathBuf, BagError> {
        if let Some(d) = &self.dir {
            return Ok(d.path().to_path_buf());
        }
        let d = TempDir::new()?;
        let path = d.path().to_path_buf();
        self.dir = Some(d);
        Ok(path)
    }

    pub fn into_inner(self) -> Option<TempDir> {
        self.dir
    }
}
