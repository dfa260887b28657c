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
use crate::dataset::shards::{ShardManifest, assign_shards, plan_hash, write_manifest};
use crate::dataset::{
    Cache, FinalizeOptions, IngestPartWriter, IngestShape, PartKey, PartSelection, Provenance,
    PruneSummary, SourceInfo, finalize, part_exists, size_of_path,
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
    /// Threads: bags converted at the same time, and when there are fewer bags than that,
    /// each bag's frames sampled on `jobs / bags` threads ([`run_ingest`]).
    pub jobs: usize,
    /// Only the inputs of shard `index` of `n` (`--shard index/n`, balanced by size,
    /// [`crate::dataset::shards`]); the shard then writes its manifest and does not finalize.
    pub shard: Option<(usize, usize)>,
    /// Inputs are recorded (provenance, episode order, shard plan) by their path relative to
    /// this folder, so that every machine names them alike; `None`: as given.
    pub input_root: Option<PathBuf>,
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

/// The name an input is recorded under: its path relative to `root` (`/`-separated), or the
/// path as given without a root.
pub fn input_name(path: &Path, root: Option<&Path>) -> Result<String, IngestError> {
    let Some(root) = root else {
        return Ok(path.to_string_lossy().into_owned());
    };
    let abs = |p: &Path| {
        std::path::absolute(p).map_err(|source| IngestError::Io {
            path: p.to_path_buf(),
            source,
        })
    };
    let (p, r) = (abs(path)?, abs(root)?);
    let outside = || IngestError::OutsideRoot {
        path: path.to_path_buf(),
        root: root.to_path_buf(),
    };
    let rel = p.strip_prefix(&r).map_err(|_| outside())?;
    let parts: Vec<String> = rel
        .components()
        .map(|c| match c {
            std::path::Component::Normal(s) => Ok(s.to_string_lossy().into_owned()),
            _ => Err(outside()),
        })
        .collect::<Result<_, _>>()?;
    if parts.is_empty() {
        return Err(outside());
    }
    Ok(parts.join("/"))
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

/// The provenance of every ingest file under `pipeline`.
pub fn ingest_provenance(pipeline: &Pipeline) -> Result<Provenance, IngestError> {
    Ok(Provenance::new("ingest", ingest_config_text(pipeline)?))
}

/// Finalize's options for the ingest dataset of exactly the parts `keys`.
pub(crate) fn finalize_options(
    pipeline: &Pipeline,
    prov: &Provenance,
    keys: Vec<PartKey>,
) -> FinalizeOptions {
    let mut fo = FinalizeOptions::new(prov.clone(), pipeline.ingest.rate_hz);
    fo.robot_type = Some(pipeline.ingest.robot_type.clone());
    fo.names = shape_of(pipeline).feature_names();
    fo.parts = PartSelection::Only(keys);
    fo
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

/// One input: where it is here and the name it is recorded under ([`input_name`]).
struct Input<'a> {
    path: &'a Path,
    name: String,
}

/// Converts one bag into its part (or finds it); returns its recorded source on success.
fn convert_one(input: &Input, run: &Run) -> Result<(SourceInfo, BagStatus), IngestError> {
    let path = input.path;
    // The hash index in the cache spares a no-op re-run the input's SHA-256 (issue 13 item 2).
    let source = match run.cache.indexed_source_info(path)? {
        Some(s) => s,
        None if run.plan.frame_workers() > 1 => return convert_while_hashing(input, run),
        None => run.cache.source_info(path)?,
    };
    let (source, mut part) = match open_part(input, run, source)? {
        (source, Some(part)) => (source, part),
        (source, None) => return Ok((source, BagStatus::Skipped)),
    };
    let ep = run
        .plan
        .prepare_bag(path)?
        .stream(|| run.progress.frame_done(path), |f| Ok(part.push(f)?))?;
    let status = finish_part(path, part, ep)?;
    Ok((source, status))
}

/// An input not in the hash index, with threads to spare (one bag on several cores): the hash
/// runs on a thread of its own beside pass 1 and pass 2, whose frames are held in memory until
/// it is in (they are small: N points each). The outcome is the one thread's order would give
/// (the hash's error, then an existing part, the part writer's error, the bag's): once the hash
/// is in and the part exists, pass 2 stops at its next frame, and a bag that fails before the
/// hash is in waits for it.
fn convert_while_hashing(input: &Input, run: &Run) -> Result<(SourceInfo, BagStatus), IngestError> {
    let path = input.path;
    std::thread::scope(|scope| {
        let mut gate = HashGate {
            hash: Some(scope.spawn(|| run.cache.source_info(path))),
            held: Vec::new(),
            open: None,
        };
        let streamed = run.plan.prepare_bag(path).and_then(|bag| {
            bag.stream(
                || run.progress.frame_done(path),
                |f| gate.push(f, |s| open_part(input, run, s)),
            )
        });
        gate.wait(|s| open_part(input, run, s));
        match gate.open.take() {
            Some(Ok((source, Some(mut part)))) => {
                // Frames held until the end (a bag shorter than its hash) go in now.
                for f in gate.held.drain(..) {
                    part.push(f)?;
                }
                let status = finish_part(path, part, streamed?)?;
                Ok((source, status))
            }
            Some(Ok((source, None))) => Ok((source, BagStatus::Skipped)),
            Some(Err(e)) => Err(e),
            None => unreachable!("HashGate::wait always opens the gate"),
        }
    })
}

/// The source as recorded in the run and its part's writer (`None`: the part exists).
type OpenPart = Result<(SourceInfo, Option<IngestPartWriter>), IngestError>;

/// Frames of a bag whose input is still being hashed (see [`convert_while_hashing`]).
struct HashGate<'scope> {
    hash: Option<std::thread::ScopedJoinHandle<'scope, crate::dataset::Result<SourceInfo>>>,
    held: Vec<crate::dataset::FrameRecord>,
    /// Once the hash is in: the source and its part's writer, or the error the hash or the
    /// writer gave.
    open: Option<OpenPart>,
}

impl HashGate<'_> {
    /// Waits for the hash (if not in yet) and opens the part with it.
    fn wait(&mut self, open: impl FnOnce(SourceInfo) -> OpenPart) {
        if self.open.is_some() {
            return;
        }
        let Some(hash) = self.hash.take() else { return };
        let hashed = hash
            .join()
            .unwrap_or_else(|payload| std::panic::resume_unwind(payload));
        self.open = Some(hashed.map_err(IngestError::from).and_then(open));
    }

    /// One finished frame: held while the hash runs, then written to the part. An error stops
    /// pass 2; it is returned only where the part is open (the writer's own), the gate's
    /// outcome otherwise.
    fn push(
        &mut self,
        f: crate::dataset::FrameRecord,
        open: impl FnOnce(SourceInfo) -> OpenPart,
    ) -> Result<(), IngestError> {
        if self.open.is_none() {
            if !self.hash.as_ref().is_some_and(|h| h.is_finished()) {
                self.held.push(f);
                return Ok(());
            }
            self.wait(open);
        }
        match &mut self.open {
            Some(Ok((_, Some(part)))) => {
                for held in self.held.drain(..) {
                    part.push(held)?;
                }
                Ok(part.push(f)?)
            }
            // The part exists, or the hash or the writer failed: pass 2 stops here; this error
            // only stops it (the gate's outcome is what `convert_while_hashing` returns).
            _ => Err(IngestError::Worker {
                message: "pass 2 stopped: the input's hash decided the outcome".into(),
            }),
        }
    }
}

/// `source` named as in the run, and the part it goes to open for writing (`None`: it exists).
fn open_part(input: &Input, run: &Run, source: SourceInfo) -> OpenPart {
    let source = source_named(input, source);
    let key = PartKey::of(&source, run.prov)?;
    if part_exists(run.cache, &key)? {
        return Ok((source, None));
    }
    // Frames go to the part's writer as they are made (issue 12 item 5); an error or an
    // empty episode drops the unfinished part (it is atomic).
    let part = IngestPartWriter::create(
        run.cache,
        run.prov,
        &shape_of(run.pipeline),
        run.pipeline.ingest.rate_hz,
        &run.pipeline.ingest.task,
        &source,
    )?;
    Ok((source, Some(part)))
}

/// `source` recorded under the input's name ([`input_name`]).
fn source_named(input: &Input, mut source: SourceInfo) -> SourceInfo {
    source.path.clone_from(&input.name);
    source
}

/// A streamed bag's part finished, or the bag refused when no frame survived.
fn finish_part(
    path: &Path,
    part: IngestPartWriter,
    ep: super::StreamedEpisode,
) -> Result<BagStatus, IngestError> {
    if ep.frames == 0 {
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
    part.finish()?;
    Ok(BagStatus::Converted {
        frames: ep.frames,
        drops: ep.drops,
        empty_ticks: ep.empty_ticks,
        superseded_frames: ep.superseded_frames,
        warnings: ep.warnings,
        recovered: ep.recovered,
    })
}

/// [`convert_one`] as an outcome: an error is stored with all its causes, and a panic (a bug
/// here or in a library) fails this bag only, naming it.
fn outcome_of(input: &Input, run: &Run) -> (Option<SourceInfo>, BagOutcome) {
    let path = input.path;
    let t = Instant::now();
    let result =
        catch_unwind(AssertUnwindSafe(|| convert_one(input, run))).unwrap_or_else(|payload| {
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
    let prov = ingest_provenance(pipeline)?;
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
    let mut inputs: Vec<Input> = bags
        .iter()
        .map(|b| {
            Ok(Input {
                path: b,
                name: input_name(b, options.input_root.as_deref())?,
            })
        })
        .collect::<Result<_, IngestError>>()?;
    // Named alike everywhere, so sorted alike everywhere (the shard plan's order).
    inputs.sort_by(|a, b| a.name.cmp(&b.name));
    let plan_of_shards = match options.shard {
        None => None,
        Some((k, n)) => {
            let sizes = inputs
                .iter()
                .map(|i| size_of_path(i.path))
                .collect::<Result<Vec<u64>, _>>()?;
            let items: Vec<(&str, u64)> = inputs
                .iter()
                .zip(&sizes)
                .map(|(i, s)| (i.name.as_str(), *s))
                .collect();
            let shard_of = assign_shards(&items, n);
            let plan = plan_hash(&items, n);
            let mut mine = shard_of.iter().map(|s| *s == k);
            inputs.retain(|_| mine.next().unwrap_or(false));
            Some((k, n, plan))
        }
    };
    let bags = inputs;
    // `jobs` threads in all (`--jobs`, default one per core): `min(jobs, bags)` bags at a time,
    // each bag's frames sampled on `jobs / bags at a time` of them (issue 13 item 2), so that
    // one long bag uses every core and a batch of many bags does not oversubscribe them.
    let jobs = options.jobs.max(1);
    let in_flight = jobs.min(bags.len().max(1));
    let plan = plan.with_frame_workers(jobs / in_flight);
    let run = Run {
        plan: &plan,
        pipeline,
        cache: &cache,
        prov: &prov,
        progress,
    };
    let next = AtomicUsize::new(0);
    // Each worker returns its outcomes: no shared table, so nothing is lost if one stops.
    let mut results: Vec<(usize, Option<SourceInfo>, BagOutcome)> = Vec::with_capacity(bags.len());
    std::thread::scope(|scope| {
        let mut workers = Vec::new();
        for _ in 0..in_flight {
            workers.push(scope.spawn(|| {
                let mut mine = Vec::new();
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(input) = bags.get(i) else { break };
                    progress.bag_started(input.path);
                    let (key, outcome) = outcome_of(input, &run);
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
    let sources: Vec<SourceInfo> = results.iter().filter_map(|(_, s, _)| s.clone()).collect();
    let keys: Vec<PartKey> = sources
        .iter()
        .map(|s| PartKey::of(s, &prov))
        .collect::<Result<_, _>>()?;
    let failed: Vec<String> = results
        .iter()
        .filter(|(_, s, _)| s.is_none())
        .filter_map(|(i, _, _)| bags.get(*i).map(|b| b.name.clone()))
        .collect();
    let outcomes: Vec<BagOutcome> = results.into_iter().map(|(_, _, o)| o).collect();
    if let Some((shard, shards, plan)) = plan_of_shards {
        // What a join finalizes from, without these bags (issue 12 item 4).
        write_manifest(
            &cache,
            &ShardManifest {
                stage: prov.stage.clone(),
                config_hash: prov.config_hash(),
                plan,
                shard,
                shards,
                parts: sources,
                failed,
            },
        )?;
    }
    let mut drops = DropCounts::default();
    for o in &outcomes {
        if let BagStatus::Converted { drops: d, .. } = &o.status {
            drops.merge(d);
        }
    }
    // A shard only converts; a join (or an unsharded run) finalizes all parts.
    let (episodes, frames, data_files, pruned) = if keys.is_empty() || options.shard.is_some() {
        (0, 0, 0, None)
    } else {
        let fo = finalize_options(pipeline, &prov, keys.clone());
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::FrameRecord;

    fn frame(tick: u64) -> FrameRecord {
        FrameRecord {
            tick,
            timestamp_ns: tick as i64,
            points: vec![[0.0; 3]; 4],
            colors: None,
            state: [0.0; crate::action::STATE_DIM],
            action: vec![0.0; 10],
        }
    }

    fn source() -> SourceInfo {
        SourceInfo {
            path: "bag".into(),
            sha256: "00".repeat(32),
            size_bytes: 7,
        }
    }

    /// Frames are held while the hash runs; once it is in and names an existing part, the next
    /// frame stops pass 2 and the gate's outcome is the skip (the frames held are dropped); a
    /// failed hash is the outcome whatever pass 2 did.
    #[test]
    fn the_hash_gate_holds_frames_until_the_hash_decides() {
        for hash_ok in [true, false] {
            let (release, wait) = std::sync::mpsc::channel::<()>();
            std::thread::scope(|scope| {
                let mut gate = HashGate {
                    hash: Some(scope.spawn(move || {
                        wait.recv().unwrap();
                        if hash_ok {
                            Ok(source())
                        } else {
                            Err(crate::dataset::DatasetError::io(
                                Path::new("bag"),
                                std::io::Error::other("unreadable"),
                            ))
                        }
                    })),
                    held: Vec::new(),
                    open: None,
                };
                let mut opened = 0;
                for k in 0..3 {
                    gate.push(frame(k), |_| unreachable!("the hash is not in"))
                        .unwrap();
                }
                assert_eq!(gate.held.len(), 3);
                release.send(()).unwrap();
                while !gate.hash.as_ref().unwrap().is_finished() {
                    std::thread::yield_now();
                }
                let stopped = gate.push(frame(3), |s| {
                    opened += 1;
                    assert_eq!(s, source());
                    Ok((s, None))
                });
                assert!(stopped.is_err());
                assert_eq!(opened, usize::from(hash_ok));
                gate.wait(|_| unreachable!("the gate is open"));
                match gate.open.take() {
                    Some(Ok((s, None))) => assert!(hash_ok && s == source()),
                    Some(Err(e)) => {
                        assert!(!hash_ok);
                        assert!(crate::error_text::chain(&e).contains("unreadable"), "{e}");
                    }
                    other => panic!("{:?}", other.map(|r| r.map(|(s, _)| s))),
                }
            });
        }
    }
}
