//! `canopy-ingest` / the ingest step of `canopy run`: bars per bag and overall, the summary.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::Context;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use canopy::config::Pipeline;
use canopy::ingest::{
    BagOutcome, BagStatus, IngestOptions, IngestProgress, IngestSummary, discover_inputs,
    run_ingest,
};

/// Arguments shared by the binary and `canopy run`.
pub struct IngestArgs {
    pub pipeline: Pipeline,
    pub inputs: Vec<PathBuf>,
    pub out: PathBuf,
    /// The output's cache directory (`None`: `<out>.cache`).
    pub cache_dir: Option<PathBuf>,
    /// Drop cached parts of bags or configs this run does not use.
    pub prune: bool,
    pub jobs: usize,
    pub shard: Option<(usize, usize)>,
    pub quiet: bool,
}

struct Bars {
    multi: MultiProgress,
    overall: ProgressBar,
    per_bag: Mutex<HashMap<PathBuf, ProgressBar>>,
}

impl IngestProgress for Bars {
    fn bag_started(&self, path: &Path) {
        let bar = self
            .multi
            .insert_before(&self.overall, ProgressBar::new_spinner());
        bar.set_style(
            ProgressStyle::with_template("  {spinner} {msg} {pos} frames {elapsed}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        bar.set_message(path.display().to_string());
        if let Ok(mut m) = self.per_bag.lock() {
            m.insert(path.to_path_buf(), bar);
        }
    }
    fn frame_done(&self, path: &Path) {
        if let Ok(m) = self.per_bag.lock()
            && let Some(bar) = m.get(path)
        {
            bar.inc(1);
        }
    }
    fn bag_finished(&self, outcome: &BagOutcome) {
        if let Ok(mut m) = self.per_bag.lock()
            && let Some(bar) = m.remove(&outcome.path)
        {
            bar.finish_and_clear();
        }
        self.overall.inc(1);
        if let BagStatus::Failed(e) = &outcome.status {
            self.multi.suspend(|| eprintln!("ingest: FAILED {e}"));
        }
    }
}

/// The summary line of a prune.
pub fn pruned_line(p: &canopy::dataset::PruneSummary, cache: &Path) -> String {
    format!(
        "pruned {} cached parts ({:.1} MB) and {} temporary files from {}, kept {}",
        p.removed,
        p.removed_bytes as f64 / 1e6,
        p.removed_temp,
        cache.display(),
        p.kept
    )
}

pub fn parse_shard(s: &str) -> anyhow::Result<(usize, usize)> {
    let (i, n) = s
        .split_once('/')
        .context("--shard: expected i/n, e.g. 0/8")?;
    let (i, n): (usize, usize) = (i.trim().parse()?, n.trim().parse()?);
    anyhow::ensure!(n > 0 && i < n, "--shard {i}/{n}: need 0 <= i < n");
    Ok((i, n))
}

/// Runs ingest and prints its summary; `Ok(false)` when some input failed.
pub fn run(args: &IngestArgs) -> anyhow::Result<bool> {
    let bags = discover_inputs(&args.inputs)?;
    anyhow::ensure!(!bags.is_empty(), "no bags found in {:?}", args.inputs);
    let multi = MultiProgress::with_draw_target(if args.quiet {
        ProgressDrawTarget::hidden()
    } else {
        ProgressDrawTarget::stderr()
    });
    let overall = multi.add(ProgressBar::new(bags.len() as u64));
    overall.set_style(
        ProgressStyle::with_template("ingest [{bar:30}] {pos}/{len} bags {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let bars = Bars {
        multi,
        overall,
        per_bag: Mutex::new(HashMap::new()),
    };
    let options = IngestOptions {
        jobs: args.jobs,
        shard: args.shard,
        cache_dir: args.cache_dir.clone(),
        prune: args.prune,
    };
    let summary = run_ingest(&bags, &args.pipeline, &args.out, &options, &bars)?;
    bars.overall.finish_and_clear();
    print_summary(&summary, &args.out);
    Ok(summary.failed() == 0)
}

fn print_summary(s: &IngestSummary, out: &Path) {
    let (mut converted, mut skipped) = (0, 0);
    let (mut empty, mut superseded) = (0, 0);
    for o in &s.outcomes {
        match &o.status {
            BagStatus::Converted {
                empty_ticks,
                superseded_frames,
                warnings,
                ..
            } => {
                converted += 1;
                empty += empty_ticks;
                superseded += superseded_frames;
                for w in warnings {
                    println!("ingest: warning: {w}");
                }
            }
            BagStatus::Skipped => skipped += 1,
            BagStatus::Failed(_) => {}
        }
    }
    println!(
        "ingest: {} bags ({converted} converted, {skipped} unchanged, {} failed) -> {}: {} episodes, {} frames, {} data files, {:.1} s",
        s.outcomes.len(),
        s.failed(),
        out.display(),
        s.episodes,
        s.frames,
        s.data_files,
        s.seconds
    );
    if s.recovered() > 0 {
        println!(
            "ingest: {} bags recovered: read from their storage files without a usable metadata.yaml (see the warnings)",
            s.recovered()
        );
    }
    if s.drops.total() > 0 || empty > 0 {
        let mut parts = s.drops.describe();
        if empty > 0 {
            parts.push(format!("ticks without a depth frame: {empty}"));
        }
        println!(
            "ingest: dropped {} frames ({})",
            s.drops.total(),
            parts.join(", ")
        );
    }
    if let Some(p) = &s.pruned {
        println!("ingest: {}", pruned_line(p, &s.cache_dir));
    }
    if superseded > 0 {
        println!(
            "ingest: {superseded} depth frames not chosen by any tick (camera faster than rate_hz)"
        );
    }
    for o in &s.outcomes {
        if let BagStatus::Failed(e) = &o.status {
            println!("ingest: FAILED {e}");
        }
    }
}
