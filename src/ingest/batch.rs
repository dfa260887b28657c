//! Many bags -> one dataset: discover inputs, convert each bag into its part (skipping parts
//! whose input and config hashes are unchanged), in parallel, then finalize.
//!
//! One broken bag never stops the batch: it is reported in the summary with its error and the
//! others still convert; the dataset is finalized from the bags that converted.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use super::{IngestError, ingest_bag};
use crate::config::Pipeline;
use crate::dataset::{
    EpisodeRecord, FinalizeOptions, IngestShape, PartKey, PartSelection, Provenance, SourceInfo,
    finalize, part_exists, write_ingest_part,
};
use crate::sync::DropCounts;

/// Progress callbacks (the library never prints; the CLI draws bars).
pub trait IngestProgress: Sync {
    fn bag_started(&self, _path: &Path) {}
    fn frame_done(&self, _path: &Path) {}
    fn bag_finished(&self, _outcome: &BagOutcome) {}
}

/// Progress that shows nothing.
pub struct NoProgress;
impl IngestProgress for NoProgress {}

/// What happened to one input.
#[derive(Debug, Clone)]
pub enum BagStatus {
    Converted {
        frames: u64,
        drops: DropCounts,
        empty_ticks: u64,
        superseded_frames: u64,
    },
    /// Its part (same content, same config) already existed.
    Skipped,
    Failed(String),
}

#[derive(Debug, Clone)]
pub struct BagOutcome {
    pub path: PathBuf,
    pub status: BagStatus,
    pub seconds: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IngestOptions {
    /// Bags converted at the same time.
    pub jobs: usize,
    /// Only inputs `i` with `i % n == index` (sorted order): `--shard index/n`.
    pub shard: Option<(usize, usize)>,
}

/// The whole run.
#[derive(Debug, Clone)]
pub struct IngestSummary {
    pub outcomes: Vec<BagOutcome>,
    pub episodes: u64,
    pub frames: u64,
    pub drops: DropCounts,
    pub data_files: usize,
    pub seconds: f64,
}

impl IngestSummary {
    pub fn failed(&self) -> usize {
        self.outcomes
            .iter()
            .filter(|o| matches!(o.status, BagStatus::Failed(_)))
            .count()
    }
}

/// A rosbag2 directory is one with `metadata.yaml`; elsewhere every `.db3` / `.mcap` file is a
/// bag of its own (a folder of split files without metadata is not guessed at).
fn is_bag_dir(dir: &Path) -> bool {
    dir.join("metadata.yaml").is_file()
}

fn is_bag_file(p: &Path) -> bool {
    p.extension().is_some_and(|x| x == "mcap" || x == "db3")
}

/// Expands the inputs into bags: a rosbag2 directory (it has `metadata.yaml`), a `.mcap` /
/// `.db3` file, or a folder searched recursively. Sorted, deduplicated.
pub fn discover_inputs(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, IngestError> {
    let mut out = Vec::new();
    for input in inputs {
        let meta = std::fs::metadata(input).map_err(|source| IngestError::Io {
            path: input.clone(),
            source,
        })?;
        if meta.is_file() || is_bag_dir(input) {
            out.push(input.clone());
            continue;
        }
        let mut stack = vec![input.clone()];
        while let Some(dir) = stack.pop() {
            let rd = std::fs::read_dir(&dir).map_err(|source| IngestError::Io {
                path: dir.clone(),
                source,
            })?;
            for entry in rd.filter_map(|e| e.ok()) {
                let p = entry.path();
                if p.is_dir() {
                    if is_bag_dir(&p) {
                        out.push(p);
                    } else {
                        stack.push(p);
                    }
                } else if is_bag_file(&p) {
                    out.push(p);
                }
            }
        }
    }
    out.sort();
    out.dedup();
    Ok(out)
}

/// The text the ingest config hash is computed from: the `[ingest]` section (resolved) and the
/// canopy version, so a change in `[train]` does not invalidate converted bags.
pub fn ingest_config_text(pipeline: &Pipeline) -> String {
    let section = toml::to_string(&pipeline.ingest).unwrap_or_default();
    format!("# canopy {} ingest\n{section}", env!("CARGO_PKG_VERSION"))
}

fn shape_of(pipeline: &Pipeline) -> IngestShape {
    let ing = &pipeline.ingest;
    IngestShape {
        n_points: ing.n_points,
        colors: ing.color_topic.is_some() && ing.store_colors,
        action: ing.control,
    }
}

/// Converts one bag into its part (or finds it); returns the part key on success.
fn convert_one(
    path: &Path,
    pipeline: &Pipeline,
    out: &Path,
    prov: &Provenance,
    progress: &dyn IngestProgress,
) -> (Option<PartKey>, BagStatus) {
    let run = || -> Result<(PartKey, BagStatus), IngestError> {
        let source = SourceInfo::from_path(path)?;
        let key = PartKey::of(&source, prov)?;
        if part_exists(out, &key)? {
            return Ok((key, BagStatus::Skipped));
        }
        let ep = ingest_bag(path, &pipeline.ingest, || progress.frame_done(path))?;
        if ep.frames.is_empty() {
            let detail: Vec<String> = ep.drops.iter().map(|(r, n)| format!("{r}: {n}")).collect();
            return Err(IngestError::NoFrames {
                path: path.to_path_buf(),
                detail: format!(
                    "{} ticks with a depth frame; dropped: {}",
                    ep.ticks_with_frame,
                    if detail.is_empty() {
                        "none".into()
                    } else {
                        detail.join(", ")
                    }
                ),
            });
        }
        let record = EpisodeRecord {
            task: pipeline.ingest.task.clone(),
            source,
            frames: ep.frames,
        };
        write_ingest_part(
            out,
            prov,
            &shape_of(pipeline),
            pipeline.ingest.rate_hz,
            &record,
        )?;
        Ok((
            key,
            BagStatus::Converted {
                frames: record.frames.len() as u64,
                drops: ep.drops,
                empty_ticks: ep.empty_ticks,
                superseded_frames: ep.superseded_frames,
            },
        ))
    };
    match run() {
        Ok((key, status)) => (Some(key), status),
        Err(e) => (None, BagStatus::Failed(e.to_string())),
    }
}

/// Runs the ingest stage over `bags` (already discovered) into the dataset at `out`.
pub fn run_ingest(
    bags: &[PathBuf],
    pipeline: &Pipeline,
    out: &Path,
    options: &IngestOptions,
    progress: &dyn IngestProgress,
) -> Result<IngestSummary, IngestError> {
    let started = Instant::now();
    std::fs::create_dir_all(out).map_err(|source| IngestError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let bags: Vec<&PathBuf> = bags
        .iter()
        .enumerate()
        .filter(|(i, _)| options.shard.is_none_or(|(k, n)| i % n == k))
        .map(|(_, b)| b)
        .collect();
    let prov = Provenance::new("ingest", ingest_config_text(pipeline));
    let next = AtomicUsize::new(0);
    let results: Mutex<BTreeMap<usize, (Option<PartKey>, BagOutcome)>> =
        Mutex::new(BTreeMap::new());
    std::thread::scope(|scope| {
        for _ in 0..options.jobs.max(1).min(bags.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(path) = bags.get(i) else { break };
                    progress.bag_started(path);
                    let t = Instant::now();
                    let (key, status) = convert_one(path, pipeline, out, &prov, progress);
                    let outcome = BagOutcome {
                        path: path.to_path_buf(),
                        status,
                        seconds: t.elapsed().as_secs_f64(),
                    };
                    progress.bag_finished(&outcome);
                    if let Ok(mut r) = results.lock() {
                        r.insert(i, (key, outcome));
                    }
                }
            });
        }
    });
    let results = results.into_inner().unwrap_or_default();
    let keys: Vec<PartKey> = results.values().filter_map(|(k, _)| k.clone()).collect();
    let outcomes: Vec<BagOutcome> = results.into_values().map(|(_, o)| o).collect();
    let mut drops = DropCounts::default();
    for o in &outcomes {
        if let BagStatus::Converted { drops: d, .. } = &o.status {
            drops.merge(d);
        }
    }
    // A shard only converts; the unsharded run (or a later one) finalizes all parts.
    let (episodes, frames, data_files) = if keys.is_empty() || options.shard.is_some() {
        (0, 0, 0)
    } else {
        let mut fo = FinalizeOptions::new(prov.clone(), pipeline.ingest.rate_hz);
        fo.robot_type = Some(pipeline.ingest.robot_type.clone());
        fo.names = shape_of(pipeline).feature_names();
        fo.parts = PartSelection::Only(keys);
        let s = finalize(out, &fo)?;
        (s.episodes, s.frames, s.data_files.len())
    };
    Ok(IngestSummary {
        outcomes,
        episodes,
        frames,
        drops,
        data_files,
        seconds: started.elapsed().as_secs_f64(),
    })
}
