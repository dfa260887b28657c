//! How a dataset says how it was made: SHA-256 of inputs and config, and the Parquet
//! key-value metadata that every part and data file carries.

use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use parquet::file::metadata::KeyValue;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::error::{DatasetError, Result};
use crate::hex;

/// canopy's version, as written into `canopy.version`.
pub const CANOPY_VERSION: &str = env!("CARGO_PKG_VERSION");

pub const KEY_VERSION: &str = "canopy.version";
pub const KEY_CONFIG: &str = "canopy.config";
pub const KEY_CONFIG_HASH: &str = "canopy.config_hash";
pub const KEY_INPUTS: &str = "canopy.inputs";
pub const KEY_STAGE: &str = "canopy.stage";
/// Part files only: the episode's task text.
pub const KEY_TASK: &str = "canopy.task";

/// One input of a unit of work: as given on the command line, its content hash and size.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct SourceInfo {
    pub path: String,
    /// Lowercase hex SHA-256 (see [`sha256_path`] for directories).
    pub sha256: String,
    pub size_bytes: u64,
}

impl SourceInfo {
    /// Hashes `path` (a file or a directory) and records it as given.
    pub fn from_path(path: &Path) -> Result<SourceInfo> {
        let (sha256, size_bytes) = sha256_path(path)?;
        Ok(SourceInfo {
            path: path.to_string_lossy().into_owned(),
            sha256,
            size_bytes,
        })
    }
}

/// Which stage wrote a file and with which resolved pipeline text.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Provenance {
    /// `ingest`, `canon`, ...
    pub stage: String,
    /// The resolved pipeline file text; its SHA-256 is the config hash.
    pub config_text: String,
}

impl Provenance {
    pub fn new(stage: impl Into<String>, config_text: impl Into<String>) -> Self {
        Provenance {
            stage: stage.into(),
            config_text: config_text.into(),
        }
    }

    /// Lowercase hex SHA-256 of the config text.
    pub fn config_hash(&self) -> String {
        config_hash(&self.config_text)
    }

    /// The key-value metadata of a file made from `inputs`.
    pub fn key_values(&self, inputs: &[SourceInfo]) -> Result<Vec<KeyValue>> {
        let inputs_json = serde_json::to_string(inputs)
            .map_err(|e| DatasetError::json(PathBuf::from(KEY_INPUTS), e))?;
        Ok(vec![
            KeyValue::new(KEY_VERSION.to_string(), CANOPY_VERSION.to_string()),
            KeyValue::new(KEY_STAGE.to_string(), self.stage.clone()),
            KeyValue::new(KEY_CONFIG.to_string(), self.config_text.clone()),
            KeyValue::new(KEY_CONFIG_HASH.to_string(), self.config_hash()),
            KeyValue::new(KEY_INPUTS.to_string(), inputs_json),
        ])
    }
}

/// Lowercase hex SHA-256 of a resolved config text.
pub fn config_hash(config_text: &str) -> String {
    hex::encode(&Sha256::digest(config_text.as_bytes()))
}

/// Lowercase hex SHA-256 and size of a file, read in 1 MiB blocks (memory stays flat).
/// A directory (a rosbag2 folder) hashes the sorted list of its regular files, one line
/// `relative/path \0 size \0 sha256 \n` each, recursively; its size is the files' total.
pub fn sha256_path(path: &Path) -> Result<(String, u64)> {
    sha256_path_with(path, &mut sha256_file)
}

/// [`sha256_path`], with each regular file's SHA-256 and size from `file_hash` (the cache's
/// index of earlier hashes, [`super::Cache::source_info`]): the same result whenever
/// `file_hash` gives each file's true hash.
pub fn sha256_path_with(
    path: &Path,
    file_hash: &mut dyn FnMut(&Path) -> Result<(String, u64)>,
) -> Result<(String, u64)> {
    let meta = std::fs::metadata(path).map_err(|e| DatasetError::io(path, e))?;
    if meta.is_dir() {
        let mut files = Vec::new();
        collect_files(path, path, &mut files)?;
        files.sort();
        let mut h = Sha256::new();
        let mut total: u64 = 0;
        for rel in files {
            let (sha, size) = file_hash(&path.join(&rel))?;
            total = total.saturating_add(size);
            h.update(rel.as_bytes());
            h.update(b"\0");
            h.update(size.to_string().as_bytes());
            h.update(b"\0");
            h.update(sha.as_bytes());
            h.update(b"\n");
        }
        Ok((hex::encode(&h.finalize()), total))
    } else {
        file_hash(path)
    }
}

/// The size in bytes of a file, or of a directory's regular files (recursively), as
/// [`sha256_path`] counts it but without reading the contents (sharding by size).
pub fn size_of_path(path: &Path) -> Result<u64> {
    let meta = std::fs::metadata(path).map_err(|e| DatasetError::io(path, e))?;
    if !meta.is_dir() {
        return Ok(meta.len());
    }
    let mut files = Vec::new();
    collect_files(path, path, &mut files)?;
    let mut total: u64 = 0;
    for rel in files {
        let p = path.join(&rel);
        let len = std::fs::metadata(&p)
            .map_err(|e| DatasetError::io(&p, e))?
            .len();
        total = total.saturating_add(len);
    }
    Ok(total)
}

/// Lowercase hex SHA-256 and size of one file's contents.
pub(super) fn sha256_file(path: &Path) -> Result<(String, u64)> {
    let mut f = File::open(path).map_err(|e| DatasetError::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut size: u64 = 0;
    loop {
        let n = f.read(&mut buf).map_err(|e| DatasetError::io(path, e))?;
        if n == 0 {
            break;
        }
        let chunk = buf.get(..n).unwrap_or_default();
        h.update(chunk);
        size = size.saturating_add(n as u64);
    }
    Ok((hex::encode(&h.finalize()), size))
}

/// Relative paths (with `/`) of the regular files under `dir`.
fn collect_files(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| DatasetError::io(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| DatasetError::io(dir, e))?;
        let p = entry.path();
        let meta = std::fs::metadata(&p).map_err(|e| DatasetError::io(&p, e))?;
        if meta.is_dir() {
            collect_files(root, &p, out)?;
        } else if meta.is_file() {
            let rel = p.strip_prefix(root).unwrap_or(&p);
            let parts: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            out.push(parts.join("/"));
        }
    }
    Ok(())
}

/// Looks up a key-value entry.
pub fn find_key<'a>(kv: Option<&'a Vec<KeyValue>>, key: &str) -> Option<&'a str> {
    kv?.iter()
        .find(|e| e.key == key)
        .and_then(|e| e.value.as_deref())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_of_known_strings() {
        // FIPS 180-2 test vectors.
        assert_eq!(
            config_hash("abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(
            config_hash(""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
    }

    #[test]
    fn file_and_directory_hashes() {
        let dir = std::env::temp_dir().join(format!("canopy-prov-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(dir.join("a.db3"), b"abc").unwrap();
        std::fs::write(dir.join("sub/metadata.yaml"), b"").unwrap();
        let (sha, size) = sha256_path(&dir.join("a.db3")).unwrap();
        assert_eq!(
            sha,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_eq!(size, 3);
        let (dir_sha, dir_size) = sha256_path(&dir).unwrap();
        assert_eq!(dir_size, 3);
        let listing = format!(
            "a.db3\u{0}3\u{0}{}\nsub/metadata.yaml\u{0}0\u{0}{}\n",
            config_hash("abc"),
            config_hash("")
        );
        assert_eq!(dir_sha, config_hash(&listing));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
