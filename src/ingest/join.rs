//! `canopy-ingest --join` (issue 12 item 4): the dataset of a sharded run, finalized from the
//! cached parts and the shards' manifests alone. No bag is opened, listed or hashed: the
//! manifests name every part (by its input's recorded SHA-256) and the parts' footers hold
//! the rest. One join at a time per cache ([`crate::dataset::lock`]).

use std::path::{Path, PathBuf};
use std::time::Instant;

use super::IngestError;
use super::batch::{finalize_options, ingest_provenance};
use crate::config::Pipeline;
use crate::dataset::lock::lock_join;
use crate::dataset::shards::read_complete_run;
use crate::dataset::{Cache, DatasetError, PartKey, PruneSummary, finalize};

/// What a join did.
#[derive(Debug, Clone)]
pub struct JoinSummary {
    /// Shards whose manifests were joined.
    pub shards: usize,
    /// The inputs the shards reported failed (their recorded names), in shard order.
    pub failed: Vec<String>,
    pub episodes: u64,
    pub frames: u64,
    pub data_files: usize,
    pub seconds: f64,
    pub cache_dir: PathBuf,
    /// What `prune` removed (the join knows every part of the run).
    pub pruned: Option<PruneSummary>,
}

/// Finalizes the dataset `out` from the parts every shard of the last sharded run under
/// `pipeline`'s ingest config left in the cache (`cache_dir`, default `OUT.cache`).
pub fn join_ingest(
    pipeline: &Pipeline,
    out: &Path,
    cache_dir: Option<&Path>,
    prune: bool,
) -> Result<JoinSummary, IngestError> {
    let started = Instant::now();
    let prov = ingest_provenance(pipeline)?;
    let cache = Cache::open(out, cache_dir)?;
    let _lock = lock_join(&cache)?;
    let manifests = read_complete_run(&cache, &prov.stage, &prov.config_hash())?;
    let mut keys: Vec<PartKey> = Vec::new();
    let mut failed = Vec::new();
    for m in &manifests {
        keys.extend(m.keys()?);
        failed.extend(m.failed.iter().cloned());
    }
    if keys.is_empty() {
        return Err(DatasetError::NoParts {
            dir: cache.parts_dir(),
            config_hash: prov.config_hash(),
        }
        .into());
    }
    let s = finalize(
        out,
        &cache,
        &finalize_options(pipeline, &prov, keys.clone()),
    )?;
    let pruned = if prune {
        Some(cache.prune(&keys)?)
    } else {
        None
    };
    Ok(JoinSummary {
        shards: manifests.len(),
        failed,
        episodes: s.episodes,
        frames: s.frames,
        data_files: s.data_files.len(),
        seconds: started.elapsed().as_secs_f64(),
        cache_dir: cache.root().to_path_buf(),
        pruned,
    })
}
