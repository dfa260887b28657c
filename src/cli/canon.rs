//! `canopy-canon` / the canon step of `canopy run`: the estimator the pipeline names, a bar over
//! frames, the summary.

use std::path::{Path, PathBuf};

use super::CliError;
use crate::canon::FrameEstimator;
use crate::canon::select::in_group;
use crate::canon::stage::{
    CanonEvent, CanonMode, CanonOptions, CanonSummary, canonicalize_datasets,
};
use crate::canon::vn::{Precision, VnFrameEstimator};
use crate::config::{Estimator, Group, Pipeline};
use crate::model::VnEstimatorConfig;

pub struct CanonArgs {
    pub pipeline: Pipeline,
    /// The resolved pipeline text (recorded in the dataset's metadata).
    pub pipeline_text: String,
    pub inputs: Vec<PathBuf>,
    pub out: PathBuf,
    /// The output's cache directory (`None`: `<out>.cache`).
    pub cache_dir: Option<PathBuf>,
    /// Drop cached parts of episodes or configs this run does not use.
    pub prune: bool,
    /// `--shard i/n`, `--join`, or neither.
    pub mode: CanonMode,
    pub quiet: bool,
}

/// The estimator of a pipeline that `canon::estimator_for` cannot make: `vn`, whose weights
/// come from `[canon] vn_checkpoint` or, unset, the seeded init of `vn_seed` (the paper's
/// "frozen"), with the architecture of `[train]`. `None` for the other estimators.
pub fn vn_estimator(pipeline: &Pipeline) -> Result<Option<Box<dyn FrameEstimator>>, CliError> {
    let canon = &pipeline.canon;
    if canon.estimator != Estimator::Vn {
        return Ok(None);
    }
    let cfg = VnEstimatorConfig {
        hidden: pipeline.train.vn_hidden,
        layers: pipeline.train.vn_layers,
        k: canon.knn,
    };
    let est = match &canon.vn_checkpoint {
        Some(path) => VnFrameEstimator::from_file(cfg, path, Precision::F64)?,
        None => VnFrameEstimator::seeded(cfg, canon.vn_seed, Precision::F64)?,
    };
    Ok(Some(in_group(Box::new(est), canon.group)))
}

/// Runs the canon stage with a bar over frames (none with `quiet`) and returns its summary.
pub fn run(args: &CanonArgs) -> Result<CanonSummary, CliError> {
    // A misspelled crash point must not let the run go on unfaulted.
    crate::dataset::fault::check_env().map_err(CliError::Usage)?;
    let bar = super::progress_bar(
        args.quiet,
        "canon [{bar:30}] {pos}/{len} frames {elapsed} (eta {eta})",
    );
    let inputs: Vec<&Path> = args.inputs.iter().map(|p| p.as_path()).collect();
    let vn = vn_estimator(&args.pipeline)?;
    let options = CanonOptions {
        estimator: vn.as_deref(),
        cache_dir: args.cache_dir.clone(),
        prune: args.prune,
        mode: args.mode,
        ..CanonOptions::default()
    };
    let summary = canonicalize_datasets(
        &inputs,
        &args.out,
        &args.pipeline.canon,
        &args.pipeline_text,
        &options,
        &mut |ev| match ev {
            CanonEvent::Planned { frames, .. } => bar.set_length(frames),
            CanonEvent::Episode { frames, .. } => bar.inc(frames),
            CanonEvent::Finalizing => bar.set_message("finalizing"),
        },
    )?;
    bar.finish_and_clear();
    Ok(summary)
}

/// The summary line of a run into `out`, as printed (ends in `\n`).
pub fn report(s: &CanonSummary, out: &Path) -> String {
    if let CanonMode::Shard { index, n } = s.mode {
        return format!(
            "canon: shard {index}/{n}: {} episodes ({} computed, {} unchanged), {} degenerate frames flagged -> parts in {} (finalize with --join)\n",
            s.episodes,
            s.computed,
            s.skipped,
            s.degenerate_frames,
            s.cache_dir.display()
        );
    }
    let mut text = format!(
        "canon: {} episodes ({} computed, {} unchanged), {} frames, estimator {} ({}), {} degenerate frames flagged -> {}\n",
        s.episodes,
        s.computed,
        s.skipped,
        s.frames,
        s.estimator,
        match s.group {
            Group::So3 => "so3",
            Group::So2 => "so2",
        },
        s.degenerate_frames,
        out.display()
    );
    if let Some(p) = &s.pruned {
        text.push_str(&format!(
            "canon: {}\n",
            super::ingest::pruned_line(p, &s.cache_dir)
        ));
    }
    text
}
