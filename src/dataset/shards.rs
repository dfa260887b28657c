//! Sharded runs (issue 12 item 4): which shard converts which input, and the manifest each
//! shard leaves in the cache so that a join can finalize from the parts alone.
//!
//! Inputs go to shards by size, greedily: largest first, each into the currently lightest shard
//! (ties: the lower shard index; inputs of equal size in name order). Every shard computes the
//! same assignment from the same names and sizes, so no coordinator is needed.
//!
//! Shard `i` of `n` writes `CACHE/shards/<stage>-<config16>/shard-i-of-n.json`: the config
//! hash, the *plan* (SHA-256 of every input's name and size and of `n`: the same for all shards
//! of one run), the inputs whose parts it made or found, and those that failed. A join reads
//! only these manifests and the parts' footers: never the inputs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use super::atomic::{create_dir_all, sync_dir, write_atomic};
use super::cache::Cache;
use super::error::{DatasetError, Result};
use super::layout::{SHARDS_DIR, hash_prefix};
use super::part::PartKey;
use super::provenance::SourceInfo;
use crate::hex;

/// The shard (0..n) of each item (name, size), in the items' order.
pub fn assign_shards(items: &[(&str, u64)], n: usize) -> Vec<usize> {
    let n = n.max(1);
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.sort_by(|&a, &b| {
        let (na, sa) = items[a];
        let (nb, sb) = items[b];
        sb.cmp(&sa).then_with(|| na.cmp(nb))
    });
    let mut load = vec![0u64; n];
    let mut shard_of = vec![0usize; items.len()];
    for i in order {
        // `min_by_key` keeps the first of equal loads: the lower index.
        let lightest = (0..n).min_by_key(|&s| load[s]).unwrap_or(0);
        load[lightest] = load[lightest].saturating_add(items[i].1);
        shard_of[i] = lightest;
    }
    shard_of
}

/// The plan of a sharded run: SHA-256 of `name \0 size \n` per item (in order) and `n`.
pub fn plan_hash(items: &[(&str, u64)], n: usize) -> String {
    let mut h = Sha256::new();
    for (name, size) in items {
        h.update(name.as_bytes());
        h.update(b"\0");
        h.update(size.to_string().as_bytes());
        h.update(b"\n");
    }
    h.update(format!("shards {n}").as_bytes());
    hex::encode(&h.finalize())
}

/// What one shard did, as it left it in the cache.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardManifest {
    pub stage: String,
    pub config_hash: String,
    /// [`plan_hash`] of the whole run.
    pub plan: String,
    pub shard: usize,
    pub shards: usize,
    /// The inputs whose parts this shard made or found on disk.
    pub parts: Vec<SourceInfo>,
    /// The inputs that failed (their names), so a join can report them.
    pub failed: Vec<String>,
}

impl ShardManifest {
    /// The keys of this shard's parts.
    pub fn keys(&self) -> Result<Vec<PartKey>> {
        self.parts
            .iter()
            .map(|s| PartKey::new(&s.sha256, &self.config_hash))
            .collect()
    }
}

/// `CACHE/shards/<stage>-<config16>`.
pub fn manifest_dir(cache: &Cache, stage: &str, config_hash: &str) -> Result<PathBuf> {
    let c16 = hash_prefix("config_hash", config_hash)?;
    Ok(cache.root().join(SHARDS_DIR).join(format!("{stage}-{c16}")))
}

fn manifest_name(shard: usize, shards: usize) -> String {
    format!("shard-{shard}-of-{shards}.json")
}

fn is_manifest_name(name: &str) -> bool {
    name.starts_with("shard-") && name.ends_with(".json")
}

fn read_manifest(path: &Path) -> Result<ShardManifest> {
    let text = std::fs::read_to_string(path).map_err(|e| DatasetError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| DatasetError::json(path, e))
}

/// The manifest files in `dir` (none when it does not exist).
fn manifest_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(DatasetError::io(dir, e)),
    };
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| DatasetError::io(dir, e))?;
        if is_manifest_name(&entry.file_name().to_string_lossy()) {
            out.push(entry.path());
        }
    }
    out.sort();
    Ok(out)
}

/// Writes `m` (atomically) and removes the manifests of earlier runs of this stage and config
/// (another plan: other inputs or another `n`), which a join would otherwise have to reject.
pub fn write_manifest(cache: &Cache, m: &ShardManifest) -> Result<PathBuf> {
    let dir = manifest_dir(cache, &m.stage, &m.config_hash)?;
    create_dir_all(&dir)?;
    let path = dir.join(manifest_name(m.shard, m.shards));
    let text = serde_json::to_string_pretty(m).map_err(|e| DatasetError::json(&path, e))?;
    write_atomic(&path, text.as_bytes())?;
    for other in manifest_files(&dir)? {
        // One that does not parse is left for the join to name.
        if let Ok(o) = read_manifest(&other)
            && o.plan != m.plan
        {
            match std::fs::remove_file(&other) {
                Ok(()) => {}
                // A shard of this run removed it first.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(DatasetError::io(&other, e)),
            }
        }
    }
    sync_dir(&dir)?;
    Ok(path)
}

/// Every shard's manifest of one complete run of `stage` under `config_hash`, in shard order:
/// an error if none, if they are of different runs, or if a shard is missing.
pub fn read_complete_run(
    cache: &Cache,
    stage: &str,
    config_hash: &str,
) -> Result<Vec<ShardManifest>> {
    let dir = manifest_dir(cache, stage, config_hash)?;
    let bad = |reason: String| DatasetError::Shards {
        dir: dir.clone(),
        reason,
    };
    let mut by_shard: BTreeMap<usize, ShardManifest> = BTreeMap::new();
    let mut first: Option<(String, usize)> = None;
    for path in manifest_files(&dir)? {
        let m = read_manifest(&path)?;
        if m.stage != stage || m.config_hash != config_hash {
            return Err(bad(format!(
                "{}: of stage `{}` config {}, expected `{stage}` config {config_hash}",
                path.display(),
                m.stage,
                m.config_hash
            )));
        }
        match &first {
            None => first = Some((m.plan.clone(), m.shards)),
            Some((plan, n)) if *plan != m.plan || *n != m.shards => {
                return Err(bad(format!(
                    "{}: of another sharded run (plan {}, {} shards) than the others (plan {plan}, \
                     {n} shards): remove the stale manifests, or re-run every shard",
                    path.display(),
                    m.plan,
                    m.shards
                )));
            }
            Some(_) => {}
        }
        by_shard.insert(m.shard, m);
    }
    let Some((_, n)) = first else {
        return Err(bad(format!(
            "no shard manifests of stage `{stage}` under this config: run the shards \
             (`--shard i/n`) with this pipeline and cache first"
        )));
    };
    let missing: Vec<String> = (0..n)
        .filter(|i| !by_shard.contains_key(i))
        .map(|i| i.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(bad(format!(
            "shards {} of {n} have not finished (no manifest)",
            missing.join(", ")
        )));
    }
    Ok(by_shard.into_values().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn largest_first_into_the_lightest_shard() {
        let items = [("a", 10), ("b", 7), ("c", 5), ("d", 5), ("e", 1)];
        // a -> 0; b -> 1; c -> 1 (7 < 10); d -> 0 (10 < 12); e -> 1 (12 < 15).
        assert_eq!(assign_shards(&items, 2), vec![0, 1, 1, 0, 1]);
        assert_eq!(assign_shards(&items, 1), vec![0; 5]);
        // More shards than inputs: one each, the rest empty.
        assert_eq!(assign_shards(&items, 7), vec![0, 1, 2, 3, 4]);
        // Equal sizes go in name order whatever the input order.
        assert_eq!(assign_shards(&[("y", 3), ("x", 3)], 2), vec![1, 0]);
    }
}
