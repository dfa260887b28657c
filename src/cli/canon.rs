//! `canopy-canon` / the canon step of `canopy run`: a bar over frames, the summary.

use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use canopy::canon::FrameEstimator;
use canopy::canon::select::in_group;
use canopy::canon::stage::{CanonEvent, CanonOptions, canonicalize_datasets};
use canopy::config::{Estimator, Pipeline};
use canopy::model::VnEstimatorConfig;
use canopy::model::vn_estimator::{Precision, VnFrameEstimator};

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
    pub quiet: bool,
}

pub fn run(args: &CanonArgs) -> anyhow::Result<()> {
    let bar = ProgressBar::with_draw_target(
        None,
        if args.quiet {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        },
    );
    bar.set_style(
        ProgressStyle::with_template("canon [{bar:30}] {pos}/{len} frames {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let inputs: Vec<&std::path::Path> = args.inputs.iter().map(|p| p.as_path()).collect();
    // `vn` needs its weights: a checkpoint, or the seeded random init (the paper's "frozen").
    let mut options = CanonOptions {
        cache_dir: args.cache_dir.clone(),
        prune: args.prune,
        ..CanonOptions::default()
    };
    let canon = &args.pipeline.canon;
    let vn: Option<Box<dyn FrameEstimator>>;
    if canon.estimator == Estimator::Vn {
        let cfg = VnEstimatorConfig {
            hidden: args.pipeline.train.vn_hidden,
            layers: args.pipeline.train.vn_layers,
            k: canon.knn,
        };
        let est = match &canon.vn_checkpoint {
            Some(path) => VnFrameEstimator::from_file(cfg, path, Precision::F64)?,
            None => VnFrameEstimator::seeded(cfg, canon.vn_seed, Precision::F64)?,
        };
        options.weights_sha256 = Some(est.weights_sha256().to_string());
        vn = Some(in_group(Box::new(est), canon.group));
    } else {
        vn = None;
    }
    options.estimator = vn.as_deref();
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
    println!(
        "canon: {} episodes ({} computed, {} unchanged), {} frames, estimator {} ({}), {} degenerate frames flagged -> {}",
        summary.episodes,
        summary.computed,
        summary.skipped,
        summary.frames,
        summary.estimator,
        match summary.group {
            canopy::config::Group::So3 => "so3",
            canopy::config::Group::So2 => "so2",
        },
        summary.degenerate_frames,
        args.out.display()
    );
    if let Some(p) = &summary.pruned {
        println!(
            "canon: {}",
            super::ingest::pruned_line(p, &summary.cache_dir)
        );
    }
    Ok(())
}
