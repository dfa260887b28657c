//! `canopy-train` / the train step of `canopy run`: a bar with loss and steps/s, the summary.

use std::path::{Path, PathBuf};

use super::CliError;
use crate::config::TrainConfig;
use crate::train::run::{TrainEvent, TrainOptions, TrainSummary, train};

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
