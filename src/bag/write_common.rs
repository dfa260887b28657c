//! What both writers share: the offered-QoS text they record, and writing under a temporary
//! name that is renamed into place only when the bag is complete (a killed run leaves no
//! half-written bag, only a hidden `.NAME.partial` that the next run removes).

use super::BagError;
use std::path::{Path, PathBuf};

/// The offered QoS text rosbag2 (Humble) records for a topic: history "unknown" (3) with
/// depth 0, as rosbag2 records a publisher's offered QoS; reliable; volatile, except
/// `/tf_static`, which is transient-local so that a replay still delivers it to late
/// subscribers; infinite durations written as Humble writes them.
pub fn offered_qos(topic: &str) -> String {
    let durability = if topic == "/tf_static" { 1 } else { 2 };
    format!(
        "- history: 3\n  depth: 0\n  reliability: 1\n  durability: {durability}\n  deadline:\n    \
         sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n    nsec: \
         854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: \
         854775807\n  avoid_ros_namespace_conventions: false"
    )
}

/// `<parent>/.<name>.partial`, where a bag is written before it is renamed to `final_path`.
pub fn partial_path(final_path: &Path) -> Result<PathBuf, BagError> {
    let name = final_path
        .file_name()
        .ok_or_else(|| BagError::write(final_path, "the path has no file name"))?;
    let mut partial = std::ffi::OsString::from(".");
    partial.push(name);
    partial.push(".partial");
    Ok(final_path.with_file_name(partial))
}

/// Checks the destination and clears a leftover partial output of an earlier, killed run.
pub fn prepare(final_path: &Path, partial: &Path, overwrite: bool) -> Result<(), BagError> {
    if final_path.exists() && !overwrite {
        return Err(BagError::write(
            final_path,
            "already exists (set `overwrite` to replace it)",
        ));
    }
    if let Some(parent) = final_path.parent()
        && !parent.as_os_str().is_empty()
    {
        std::fs::create_dir_all(parent).map_err(|e| BagError::io(parent, e))?;
    }
    remove_any(partial)
}

pub fn remove_any(path: &Path) -> Result<(), BagError> {
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(path).map_err(|e| BagError::io(path, e)),
        Ok(_) => std::fs::remove_file(path).map_err(|e| BagError::io(path, e)),
        Err(_) => Ok(()),
    }
}

pub fn sync_file(path: &Path) -> Result<(), BagError> {
    std::fs::File::open(path)
        .and_then(|f| f.sync_all())
        .map_err(|e| BagError::io(path, e))
}

/// Moves the finished `partial` to `final_path`, replacing an existing one when allowed.
pub fn commit(partial: &Path, final_path: &Path, overwrite: bool) -> Result<(), BagError> {
    if final_path.exists() {
        if !overwrite {
            return Err(BagError::write(final_path, "appeared while writing"));
        }
        // Rename the old one out of the way first, so the final name is never half-replaced.
        let mut old = partial.as_os_str().to_os_string();
        old.push(".old");
        let old = PathBuf::from(old);
        remove_any(&old)?;
        std::fs::rename(final_path, &old).map_err(|e| BagError::io(final_path, e))?;
        std::fs::rename(partial, final_path).map_err(|e| BagError::io(partial, e))?;
        remove_any(&old)?;
    } else {
        std::fs::rename(partial, final_path).map_err(|e| BagError::io(partial, e))?;
    }
    if let Some(parent) = final_path.parent() {
        // Persist the rename itself; best effort (not every file system supports it).
        let parent = if parent.as_os_str().is_empty() {
            Path::new(".")
        } else {
            parent
        };
        let _ = std::fs::File::open(parent).and_then(|f| f.sync_all());
    }
    Ok(())
}
