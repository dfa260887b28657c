//! `canopy-train` / the train step of `canopy run`: a bar with loss and steps/s, the summary;
//! `--export-vn`.

use std::path::{Path, PathBuf};

use super::CliError;
use crate::canon::vn::check::{Equivariance, so3_equivariance};
use crate::canon::vn::{Precision, VnFrameEstimator};
use crate::config::TrainConfig;
use crate::dataset::Dataset;
use crate::model::VnEstimatorConfig;
use crate::policy::Policy;
use crate::train::checkpoint::Which;
use crate::train::run::{TrainEvent, TrainOptions, TrainSummary, train};
use crate::train::run_info::RunInfo;
use crate::train::seeds::{TAG_VN_CHECK, stream};

pub struct TrainArgs {
    pub train: TrainConfig,
    pub datasets: Vec<PathBuf>,
    pub run: PathBuf,
    pub options: TrainOptions,
    pub quiet: bool,
}

/// Trains (or resumes) with a bar over steps (none with `quiet`) and returns the summary.
pub fn run(args: &TrainArgs) -> Result<TrainSummary, CliError> {
    let bar = super::progress_bar(
        args.quiet,
        "train [{bar:30}] {pos}/{len} steps {per_sec} {msg} {elapsed} (eta {eta})",
    );
    let mut last_val: Option<f64> = None;
    let summary = train(
        &args.datasets,
        &args.run,
        &args.train,
        &args.options,
        &mut |ev| match ev {
            TrainEvent::Started { first_step, steps } => {
                bar.set_length(*steps);
                bar.set_position(*first_step);
                bar.reset_eta();
            }
            TrainEvent::Step { step, loss, .. } => {
                bar.set_position(step + 1);
                let val = last_val.map_or(String::new(), |v| format!(" val {v:.4}"));
                bar.set_message(format!("loss {loss:.4}{val}"));
            }
            TrainEvent::Validated { val_loss, .. } => last_val = Some(*val_loss),
            TrainEvent::Checkpoint { .. } => {}
        },
    )?;
    bar.finish_and_clear();
    Ok(summary)
}

/// The summary as printed (ends in `\n`): steps, windows, the validation losses, speed.
pub fn report(s: &TrainSummary, run: &Path) -> String {
    let mut text = format!(
        "train: steps {}..{} on {} windows of {} episodes (val: {} windows of {} episodes), {:.2} steps/s, {:.1} s -> {}\n",
        s.first_step,
        s.steps,
        s.train_windows,
        s.train_episodes,
        s.val_windows,
        s.val_episodes,
        s.steps_per_s,
        s.seconds,
        run.display()
    );
    if !s.val_losses.is_empty() {
        let losses: Vec<String> = s
            .val_losses
            .iter()
            .map(|(k, v)| format!("{k}: {v:.4}"))
            .collect();
        text.push_str(&format!("train: val loss (EMA) {}\n", losses.join(", ")));
    }
    if let (Some(first), Some(last)) = (s.train_losses.first(), s.train_losses.last()) {
        text.push_str(&format!(
            "train: train loss step {}: {:.4} -> step {}: {:.4}\n",
            first.0, first.1, last.0, last.1
        ));
    }
    text
}

/// `--summary`: parameters per module and in all.
pub fn parameter_report(counts: &[(String, usize)]) -> String {
    let total: usize = counts.iter().map(|(_, n)| n).sum();
    let width = counts
        .iter()
        .map(|(k, _)| k.len())
        .max()
        .unwrap_or(5)
        .max(5);
    let mut text = String::new();
    for (k, n) in counts {
        text.push_str(&format!("{k:<width$}  {}\n", group_thousands(*n)));
    }
    text.push_str(&format!(
        "{:<width$}  {}\n",
        "total",
        group_thousands(total)
    ));
    text
}

/// `14352218` -> `14,352,218`.
pub fn group_thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, ch) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

/// Clouds `--export-vn` checks the exported VN on, spread over the run's episodes.
pub const VN_CHECK_CLOUDS: usize = 256;
/// Random rigid motions per checked cloud.
pub const VN_CHECK_MOTIONS: usize = 4;

/// What `--export-vn` wrote and measured.
pub struct VnExport {
    pub file: PathBuf,
    pub checkpoint: PathBuf,
    pub config: VnEstimatorConfig,
    pub clouds: usize,
    pub equivariance: Equivariance,
}

/// `canopy-train --export-vn RUN -o FILE`: the learned VN of the run's best checkpoint written
/// for `[canon] vn_checkpoint` (`Policy::export_vn`), loaded back the way `canopy-canon` loads
/// it (f64 pass) and checked for SO(3) equivariance on the run's own f32 clouds
/// ([`VN_CHECK_CLOUDS`] of them, [`VN_CHECK_MOTIONS`] motions each, seed 0).
pub fn export_vn(run: &Path, file: &Path) -> Result<VnExport, CliError> {
    let policy = Policy::load(run, Which::Best)?;
    policy.export_vn(file)?;
    let info = policy.info();
    let config = VnEstimatorConfig {
        hidden: info.train.vn_hidden,
        layers: info.train.vn_layers,
        k: info.train.encoder_knn,
    };
    let est = VnFrameEstimator::from_file(config, file, Precision::F64)?;
    let clouds = run_clouds(info, VN_CHECK_CLOUDS)?;
    let mut rng = stream(0, TAG_VN_CHECK, 0);
    let equivariance = so3_equivariance(&est, &clouds, VN_CHECK_MOTIONS, &mut rng)
        .map_err(|e| CliError::Usage(format!("{}: {e}", file.display())))?;
    Ok(VnExport {
        file: file.to_path_buf(),
        checkpoint: policy.checkpoint().to_path_buf(),
        config,
        clouds: clouds.len(),
        equivariance,
    })
}

/// About `count` raw clouds (`observation.points`) of the run's datasets, every episode's
/// frames taken at one stride.
fn run_clouds(info: &RunInfo, count: usize) -> Result<Vec<Vec<[f32; 3]>>, CliError> {
    let datasets = info
        .datasets
        .iter()
        .map(|d| Dataset::open(&d.path))
        .collect::<Result<Vec<_>, _>>()?;
    let frames: usize = datasets
        .iter()
        .flat_map(|d| d.episodes())
        .map(|e| e.length as usize)
        .sum();
    let stride = frames.div_ceil(count.max(1)).max(1);
    let mut clouds = Vec::new();
    for d in &datasets {
        for episode in 0..d.episodes().len() {
            let record = d.read_ingest_episode(episode)?;
            clouds.extend(record.frames.into_iter().step_by(stride).map(|f| f.points));
        }
    }
    Ok(clouds)
}

/// The export's lines as printed (ends in `\n`): the file, the `[canon]` keys that load it,
/// the equivariance figures.
pub fn export_report(e: &VnExport) -> String {
    let q = &e.equivariance;
    format!(
        "export-vn: {} -> {}\n\
         export-vn: load it with [canon] estimator = \"vn\", vn_checkpoint = \"{}\", knn = {} \
         and [train] vn_hidden = {}, vn_layers = {}\n\
         export-vn: SO(3) equivariance on {} f32 clouds of the run x {} motions ({} checked, {} \
         flagged): max |R(Qx+b) - Q R(x)| median {:.1e}, p90 {:.1e}, p99 {:.1e}, max {:.1e}\n",
        e.checkpoint.display(),
        e.file.display(),
        e.file.display(),
        e.config.k,
        e.config.hidden,
        e.config.layers,
        e.clouds,
        VN_CHECK_MOTIONS,
        q.checked,
        q.flagged,
        q.median,
        q.p90,
        q.p99,
        q.max,
    )
}
