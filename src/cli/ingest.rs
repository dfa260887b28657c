//! `canopy-ingest` / the ingest step of `canopy run`: bars per bag and overall, the summary.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use super::CliError;
use crate::config::Pipeline;
use crate::dataset::PruneSummary;
use crate::ingest::{
    BagOutcome, BagStatus, IngestOptions, IngestProgress, IngestSummary, JoinSummary,
    discover_inputs, join_ingest, run_ingest,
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
    /// Record inputs relative to this folder (`--input-root`).
    pub input_root: Option<PathBuf>,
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
            // Above the bars, where they are drawn; the report lists every failure again, so
            // a line the terminal could not take loses nothing.
            let _ = self.multi.println(format!("ingest: FAILED {e}"));
        }
    }
}

/// The summary line of a prune.
pub fn pruned_line(p: &PruneSummary, cache: &Path) -> String {
    format!(
        "pruned {} cached parts ({:.1} MB) and {} temporary files from {}, kept {}",
        p.removed,
        p.removed_bytes as f64 / 1e6,
        p.removed_temp,
        cache.display(),
        p.kept
    )
}

/// `--shard i/n`: shard i of n, 0 <= i < n.
pub fn parse_shard(s: &str) -> Result<(usize, usize), CliError> {
    let bad = || {
        CliError::Usage(format!(
            "--shard {s}: expected i/n with 0 <= i < n, e.g. 0/8"
        ))
    };
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: usize = i.trim().parse().map_err(|_| bad())?;
    let n: usize = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// Runs ingest with progress bars (none with `quiet`) and returns its summary; some inputs may
/// have failed (`summary.failed()`), the others are converted.
pub fn run(args: &IngestArgs) -> Result<IngestSummary, CliError> {
    // A misspelled crash point must not let the run go on unfaulted.
    crate::dataset::fault::check_env().map_err(CliError::Usage)?;
    let bags = discover_inputs(&args.inputs)?;
    if bags.is_empty() {
        return Err(CliError::Usage(format!(
            "no bags found in {:?}",
            args.inputs
        )));
    }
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
        input_root: args.input_root.clone(),
        cache_dir: args.cache_dir.clone(),
        prune: args.prune,
    };
    let summary = run_ingest(&bags, &args.pipeline, &args.out, &options, &bars)?;
    bars.overall.finish_and_clear();
    Ok(summary)
}

/// `--join`: finalizes `args.out` from the shards' parts and manifests (inputs unused).
pub fn join(args: &IngestArgs) -> Result<JoinSummary, CliError> {
    crate::dataset::fault::check_env().map_err(CliError::Usage)?;
    let bar = super::progress_bar(args.quiet, "ingest join {spinner} {msg} {elapsed}");
    bar.set_message("finalizing");
    let s = join_ingest(
        &args.pipeline,
        &args.out,
        args.cache_dir.as_deref(),
        args.prune,
    )?;
    bar.finish_and_clear();
    Ok(s)
}

/// The summary of a join into `out`, as printed (every line ends in `\n`).
pub fn join_report(s: &JoinSummary, out: &Path) -> String {
    let mut text = format!(
        "ingest: joined {} shards -> {}: {} episodes, {} frames, {} data files, {:.1} s\n",
        s.shards,
        out.display(),
        s.episodes,
        s.frames,
        s.data_files,
        s.seconds
    );
    if !s.failed.is_empty() {
        let _ = writeln!(
            text,
            "ingest: {} inputs failed in their shards and are not in the dataset: {}",
            s.failed.len(),
            s.failed.join(", ")
        );
    }
    if let Some(p) = &s.pruned {
        let _ = writeln!(text, "ingest: {}", pruned_line(p, &s.cache_dir));
    }
    text
}

/// The summary of a run into `out`, as printed: one line of totals, then dropped frames,
/// superseded depth frames and each failed bag, where there are any (every line ends in `\n`).
pub fn report(s: &IngestSummary, out: &Path) -> String {
    let (mut converted, mut skipped) = (0, 0);
    let (mut empty, mut superseded) = (0, 0);
    for o in &s.outcomes {
        match &o.status {
            BagStatus::Converted {
                empty_ticks,
                superseded_frames,
                ..
            } => {
                converted += 1;
                empty += empty_ticks;
                superseded += superseded_frames;
            }
            BagStatus::Skipped => skipped += 1,
            BagStatus::Failed(_) => {}
        }
    }
    let mut text = String::new();
    // Writing into a String cannot fail.
    for o in &s.outcomes {
        if let BagStatus::Converted { warnings, .. } = &o.status {
            for w in warnings {
                let _ = writeln!(text, "ingest: warning: {w}");
            }
        }
    }
    let _ = writeln!(
        text,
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
        let _ = writeln!(
            text,
            "ingest: {} bags recovered: read from their storage files without a usable metadata.yaml (see the warnings)",
            s.recovered()
        );
    }
    if s.drops.total() > 0 || empty > 0 {
        let mut parts = s.drops.describe();
        if empty > 0 {
            parts.push(format!("ticks without a depth frame: {empty}"));
        }
        let _ = writeln!(
            text,
            "ingest: dropped {} frames ({})",
            s.drops.total(),
            parts.join(", ")
        );
    }
    if let Some(p) = &s.pruned {
        let _ = writeln!(text, "ingest: {}", pruned_line(p, &s.cache_dir));
    }
    if superseded > 0 {
        let _ = writeln!(
            text,
            "ingest: {superseded} depth frames not chosen by any tick (camera faster than rate_hz)"
        );
    }
    for o in &s.outcomes {
        if let BagStatus::Failed(e) = &o.status {
            let _ = writeln!(text, "ingest: FAILED {e}");
        }
    }
    text
}
