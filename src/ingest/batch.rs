//! Many bags -> one dataset: discover inputs, convert each bag into its part (skipping parts
//! whose input and config hashes are unchanged), in parallel, then finalize.
//!
//! One broken bag never stops the batch: it is reported in the summary with its error and the
//! others still convert; the dataset is finalized from the bags that converted.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use super::error::panic_text;
use super::{IngestError, IngestPlan};
use crate::config::Pipeline;
use crate::dataset::{
    Cache, EpisodeRecord, FinalizeOptions, IngestShape, PartKey, PartSelection, Provenance,
    PruneSummary, SourceInfo, finalize, part_exists, write_ingest_part,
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
        /// What was odd about the bag and how it was read anyway, each naming its file.
        warnings: Vec<String>,
        /// Read without its (missing or garbled) `metadata.yaml`.
        recovered: bool,
    },
    /// Its part (same content, same config) already existed.
    Skipped,
    /// The error with every cause (`crate::error_text::chain`).
    Failed(String),
}

#[derive(Debug, Clone)]
pub struct BagOutcome {
    pub path: PathBuf,
    pub status: BagStatus,
    pub seconds: f64,
}

#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct IngestOptions {
    /// Bags converted at the same time.
    pub jobs: usize,
    /// Only inputs `i` with `i % n == index` (sorted order): `--shard index/n`.
    pub shard: Option<(usize, usize)>,
    /// The output's cache directory (parts, finalize's scratch); `None`: `OUT.cache` beside it.
    pub cache_dir: Option<PathBuf>,
    /// After finalizing, drop the cached parts that are not of these bags under this config
    /// (not with `shard`: a shard does not see the other shards' bags).
    pub prune: bool,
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
    /// The cache directory used.
    pub cache_dir: PathBuf,
    /// What `prune` removed (`None` without it, or when nothing was finalized).
    pub pruned: Option<PruneSummary>,
}

impl IngestSummary {
    pub fn failed(&self) -> usize {
        self.outcomes
            .iter()
            .filter(|o| matches!(o.status, BagStatus::Failed(_)))
            .count()
    }

    /// Bags converted although their `metadata.yaml` was missing or garbled.
    pub fn recovered(&self) -> usize {
        self.outcomes
            .iter()
            .filter(|o| {
                matches!(
                    o.status,
                    BagStatus::Converted {
                        recovered: true,
                        ..
                    }
                )
            })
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
/// canopy version, so a change in `[train]` does not invalidate converted bags. A section that
/// cannot be written is an error: an empty text would give every such config one hash.
pub fn ingest_config_text(pipeline: &Pipeline) -> Result<String, IngestError> {
    let section =
        toml::to_string(&pipeline.ingest).map_err(|source| IngestError::ConfigText { source })?;
    Ok(format!(
        "# canopy {} ingest\n{section}",
        env!("CARGO_PKG_VERSION")
    ))
}

fn shape_of(pipeline: &Pipeline) -> IngestShape {
    let ing = &pipeline.ingest;
    IngestShape {
        n_points: ing.n_points,
        colors: ing.color_topic.is_some() && ing.store_colors,
        action: ing.control,
    }
}

/// What a run shares between its bags.
struct Run<'a> {
    plan: &'a IngestPlan,
    pipeline: &'a Pipeline,
    cache: &'a Cache,
    prov: &'a Provenance,
    progress: &'a dyn IngestProgress,
}

/// Converts one bag into its part (or finds it); returns the part key on success.
fn convert_one(path: &Path, run: &Run) -> Result<(PartKey, BagStatus), IngestError> {
    let source = SourceInfo::from_path(path)?;
    let key = PartKey::of(&source, run.prov)?;
    if part_exists(run.cache, &key)? {
        return Ok((key, BagStatus::Skipped));
    }
    let ep = run
        .plan
        .ingest_bag(path, || run.progress.frame_done(path))?;
    if ep.frames.is_empty() {
        let dropped = ep.drops.describe();
        return Err(IngestError::NoFrames {
            path: path.to_path_buf(),
            detail: format!(
                "{} ticks with a depth frame; dropped: {}",
                ep.ticks_with_frame,
                if dropped.is_empty() {
                    "none".into()
                } else {
                    dropped.join(", ")
                }
            ),
        });
    }
    let record = EpisodeRecord {
        task: run.pipeline.ingest.task.clone(),
        source,
        frames: ep.frames,
    };
    write_ingest_part(
        run.cache,
        run.prov,
        &shape_of(run.pipeline),
        run.pipeline.ingest.rate_hz,
        &record,
    )?;
    Ok((
        key,
        BagStatus::Converted {
            frames: record.frames.len() as u64,
            drops: ep.drops,
            empty_ticks: ep.empty_ticks,
            superseded_frames: ep.superseded_frames,
            warnings: ep.warnings,
            recovered: ep.recovered,
        },
    ))
}

/// [`convert_one`] as an outcome: an error is stored with all its causes, and a panic (a bug
/// here or in a library) fails this bag only, naming it.
fn outcome_of(path: &Path, run: &Run) -> (Option<PartKey>, BagOutcome) {
    let t = Instant::now();
    let result =
        catch_unwind(AssertUnwindSafe(|| convert_one(path, run))).unwrap_or_else(|payload| {
            Err(IngestError::Panicked {
                path: path.to_path_buf(),
                message: panic_text(payload.as_ref()),
            })
        });
    let (key, status) = match result {
        Ok((key, status)) => (Some(key), status),
        Err(e) => (None, BagStatus::Failed(crate::error_text::chain(&e))),
    };
    let outcome = BagOutcome {
        path: path.to_path_buf(),
        status,
        seconds: t.elapsed().as_secs_f64(),
    };
    (key, outcome)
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
    // What the pipeline file fixes is checked once, here, for every bag.
    let plan = IngestPlan::new(&pipeline.ingest)?;
    let prov = Provenance::new("ingest", ingest_config_text(pipeline)?);
    if options.prune && options.shard.is_some() {
        return Err(IngestError::Config {
            key: "--prune".into(),
            message: "prune needs every input: run it without a shard".into(),
        });
    }
    // Creates `out` too, and removes killed runs' temporary part files.
    let cache = Cache::open(out, options.cache_dir.as_deref())?;
    // And the bag copies killed runs left in the temp folder (issue 12 item 2).
    crate::bag::remove_stale_temp_dirs();
    let bags: Vec<&PathBuf> = bags
        .iter()
        .enumerate()
        .filter(|(i, _)| options.shard.is_none_or(|(k, n)| i % n == k))
        .map(|(_, b)| b)
        .collect();
    let run = Run {
        plan: &plan,
        pipeline,
        cache: &cache,
        prov: &prov,
        progress,
    };
    let next = AtomicUsize::new(0);
    // Each worker returns its outcomes: no shared table, so nothing is lost if one stops.
    let mut results: Vec<(usize, Option<PartKey>, BagOutcome)> = Vec::with_capacity(bags.len());
    std::thread::scope(|scope| {
        let mut workers = Vec::new();
        for _ in 0..options.jobs.max(1).min(bags.len().max(1)) {
            workers.push(scope.spawn(|| {
                let mut mine = Vec::new();
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(path) = bags.get(i) else { break };
                    progress.bag_started(path);
                    let (key, outcome) = outcome_of(path, &run);
                    progress.bag_finished(&outcome);
                    mine.push((i, key, outcome));
                }
                mine
            }));
        }
        // Every worker is joined (a panicked one is an error, after the others finish).
        let mut stopped = None;
        for w in workers {
            match w.join() {
                Ok(mine) => results.extend(mine),
                Err(payload) => {
                    stopped.get_or_insert_with(|| panic_text(payload.as_ref()));
                }
            }
        }
        stopped.map_or(Ok(()), |message| Err(IngestError::Worker { message }))
    })?;
    results.sort_by_key(|r| r.0);
    let keys: Vec<PartKey> = results.iter().filter_map(|(_, k, _)| k.clone()).collect();
    let outcomes: Vec<BagOutcome> = results.into_iter().map(|(_, _, o)| o).collect();
    let mut drops = DropCounts::default();
    for o in &outcomes {
        if let BagStatus::Converted { drops: d, .. } = &o.status {
            drops.merge(d);
        }
    }
    // A shard only converts; the unsharded run (or a later one) finalizes all parts.
    let (episodes, frames, data_files, pruned) = if keys.is_empty() || options.shard.is_some() {
        (0, 0, 0, None)
    } else {
        let mut fo = FinalizeOptions::new(prov.clone(), pipeline.ingest.rate_hz);
        fo.robot_type = Some(pipeline.ingest.robot_type.clone());
        fo.names = shape_of(pipeline).feature_names();
        fo.parts = PartSelection::Only(keys.clone());
        let s = finalize(out, &cache, &fo)?;
        let pruned = if options.prune {
            Some(cache.prune(&keys)?)
        } else {
            None
        };
        (s.episodes, s.frames, s.data_files.len(), pruned)
    };
    Ok(IngestSummary {
        outcomes,
        episodes,
        frames,
        drops,
        data_files,
        seconds: started.elapsed().as_secs_f64(),
        cache_dir: cache.root().to_path_buf(),
        pruned,
    })
}
