//! `canopy-eval` / the eval step of `canopy run`: which episodes, a bar over windows, `eval.json`
//! (written atomically), the tables.

use std::path::{Path, PathBuf};

use super::CliError;
use crate::config::{EvalConfig, Group};
use crate::dataset::atomic::create_dir_all;
use crate::eval::metrics::Summary;
use crate::eval::run::{
    Condition, EpisodeSummary, EvalEvent, EvalOptions, EvalResult, TransformSpec, evaluate,
};
use crate::eval::transform::TransformGroup;
use crate::model::device::DeviceChoice;
use crate::policy::Policy;
use crate::train::checkpoint::Which;
use crate::train::data::{TrainData, load};
use crate::train::run_info::{SPLIT_FILE, write_json};
use crate::train::split::{EpisodeRef, Split};

/// The file the evaluation writes (in the run by default, in `<output_dir>/eval` for `canopy run`).
pub const EVAL_FILE: &str = "eval.json";

/// `--episodes`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Episodes {
    /// The run's validation episodes (`RUN/split.json`); the datasets must be the run's.
    Val,
    /// Every episode of the datasets given.
    All,
    /// Episodes by number: `(None, e)` is episode e of every dataset, `(Some(d), e)` episode e of
    /// the d-th dataset given (from 0).
    List(Vec<(Option<usize>, usize)>),
}

/// `val`, `all`, or a comma-separated list of `E` or `D:E`.
pub fn parse_episodes(s: &str) -> Result<Episodes, CliError> {
    match s.trim() {
        "val" => return Ok(Episodes::Val),
        "all" => return Ok(Episodes::All),
        _ => {}
    }
    let bad = || {
        CliError::Usage(format!(
            "--episodes {s:?}: expected val, all, or a list like 0,3,1:2 (episode E of every \
             dataset, or D:E for the D-th dataset given)"
        ))
    };
    let number = |t: &str| t.trim().parse::<usize>().map_err(|_| bad());
    s.split(',')
        .map(|item| match item.split_once(':') {
            Some((d, e)) => Ok((Some(number(d)?), number(e)?)),
            None => Ok((None, number(item)?)),
        })
        .collect::<Result<Vec<_>, _>>()
        .map(Episodes::List)
}

/// `--checkpoint best|last|PATH`.
pub fn parse_checkpoint(s: &str) -> Which {
    match s {
        "best" => Which::Best,
        "last" => Which::Last,
        path => Which::Path(PathBuf::from(path)),
    }
}

/// `--transform so2|se3|identity`.
pub fn parse_transform(s: &str) -> Result<TransformGroup, CliError> {
    TransformGroup::parse(s).ok_or_else(|| {
        CliError::Usage(format!(
            "--transform {s:?}: expected so2, se3 or identity (the identity checks the \
             transformed path: it must give the plain numbers)"
        ))
    })
}

/// The `[eval]` group's motions: `so3` → full SE(3), `so2` → rotation about z, each with the
/// section's translation range and `n_transforms` repeats.
pub fn transform_of(cfg: &EvalConfig) -> TransformSpec {
    TransformSpec {
        group: match cfg.group {
            Group::So3 => TransformGroup::Se3,
            Group::So2 => TransformGroup::So2,
        },
        repeats: cfg.n_transforms,
        max_translation_m: cfg.max_translation_m,
    }
}

pub struct EvalArgs {
    pub run: PathBuf,
    pub datasets: Vec<PathBuf>,
    pub episodes: Episodes,
    pub checkpoint: Which,
    pub options: EvalOptions,
    /// Where `eval.json` goes.
    pub out: PathBuf,
    /// Where the policy runs.
    pub device: DeviceChoice,
    pub quiet: bool,
}

/// The episodes `choice` names in `data`.
pub fn select_episodes(
    choice: &Episodes,
    run: &Path,
    data: &TrainData,
) -> Result<Vec<EpisodeRef>, CliError> {
    let every = || {
        data.episodes
            .iter()
            .map(|e| EpisodeRef {
                dataset: e.dataset,
                episode: e.episode,
            })
            .collect::<Vec<_>>()
    };
    match choice {
        Episodes::All => Ok(every()),
        Episodes::Val => {
            let split = Split::load(&run.join(SPLIT_FILE))?;
            split.check(data).map_err(|e| {
                CliError::Usage(format!(
                    "--episodes val: {e}; the run's validation episodes are defined only on the \
                     datasets it was split on (use --episodes all or a list for other data)"
                ))
            })?;
            if split.val.is_empty() {
                return Err(CliError::Usage(format!(
                    "--episodes val: {} has no validation episodes (val_fraction {}): use \
                     --episodes all or a list",
                    run.join(SPLIT_FILE).display(),
                    split.val_fraction
                )));
            }
            Ok(split.val)
        }
        Episodes::List(items) => {
            let mut out = Vec::new();
            for &(d, e) in items {
                let datasets: Vec<usize> = match d {
                    Some(d) if d < data.datasets.len() => vec![d],
                    Some(d) => {
                        return Err(CliError::Usage(format!(
                            "--episodes {d}:{e}: there are {} datasets (0..{})",
                            data.datasets.len(),
                            data.datasets.len()
                        )));
                    }
                    None => (0..data.datasets.len()).collect(),
                };
                for d in datasets {
                    let info = &data.datasets[d];
                    if e >= info.episodes {
                        return Err(CliError::Usage(format!(
                            "--episodes: {} has {} episodes (0..{}), not episode {e}",
                            info.path.display(),
                            info.episodes,
                            info.episodes
                        )));
                    }
                    out.push(EpisodeRef {
                        dataset: d,
                        episode: e,
                    });
                }
            }
            out.sort();
            out.dedup();
            Ok(out)
        }
    }
}

/// Loads the policy and datasets, evaluates with a bar over windows (none with `quiet`) and
/// writes `eval.json` to `args.out` (temporary file + rename).
pub fn run(args: &EvalArgs) -> Result<EvalResult, CliError> {
    let policy = Policy::load_on(&args.run, args.checkpoint.clone(), args.device)?;
    let data = load(&args.datasets)?;
    let episodes = select_episodes(&args.episodes, &args.run, &data)?;
    let bar = super::progress_bar(
        args.quiet,
        "eval [{bar:30}] {pos}/{len} windows {per_sec} {elapsed} (eta {eta})",
    );
    let result = evaluate(
        &policy,
        &data,
        &episodes,
        &args.options,
        &mut |ev| match ev {
            EvalEvent::Started { windows } => bar.set_length(windows),
            EvalEvent::Window => bar.inc(1),
        },
    )?;
    bar.finish_and_clear();
    write_result(&args.out, &result)?;
    Ok(result)
}

/// `eval.json`, pretty, atomically (`train::run_info::write_json`; the parent directory is
/// created).
pub fn write_result(path: &Path, result: &EvalResult) -> Result<(), CliError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        create_dir_all(dir)?;
    }
    Ok(write_json(path, result)?)
}

fn cell(v: Option<f64>, decimals: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.decimals$}"))
}

/// One condition as a table (ends in `\n`): a row per episode, then `overall`.
fn table(title: &str, c: &Condition) -> String {
    let label = |e: &EpisodeSummary| format!("{} #{}", e.dataset, e.episode);
    let width = c
        .episodes
        .iter()
        .map(|e| label(e).len())
        .max()
        .unwrap_or(0)
        .max("episode".len());
    let mut text = format!(
        "{title}\n  {:<width$}  {:>7}  {:>7}  {:>11}  {:>12}  {:>10}\n",
        "episode", "windows", "flagged", "position mm", "rotation deg", "gripper mm"
    );
    let row = |name: &str, s: &Summary| {
        format!(
            "  {name:<width$}  {:>7}  {:>7}  {:>11}  {:>12}  {:>10}\n",
            s.windows,
            s.flagged,
            cell(s.position_error_mm, 3),
            cell(s.rotation_error_deg, 3),
            cell(s.gripper_error_mm, 3)
        )
    };
    for e in &c.episodes {
        text.push_str(&row(&label(e), &e.summary));
    }
    text.push_str(&row("overall", &c.overall));
    text
}

/// The tables as printed (ends in `\n`): plain, and with a transform the transformed one and
/// the ratio row; then where `eval.json` went.
pub fn report(r: &EvalResult, out: &Path) -> String {
    let mut text = table(
        &format!(
            "eval: {} (seed {}), {:.1} s",
            r.checkpoint, r.seed, r.seconds
        ),
        &r.plain(),
    );
    if let (Some(t), Some(c)) = (&r.transform, &r.transformed) {
        text.push_str(&table(
            &format!(
                "eval: under --transform {} ({} per episode, translation up to {} m)",
                t.group.name(),
                t.repeats,
                t.max_translation_m
            ),
            c,
        ));
        if let Some(q) = &r.ratio {
            let ratios = [
                q.position_error_mm,
                q.rotation_error_deg,
                q.gripper_error_mm,
            ];
            let deviation = ratios
                .iter()
                .flatten()
                .map(|v| (v - 1.0).abs())
                .fold(None, |m: Option<f64>, d| Some(m.map_or(d, |m| m.max(d))));
            text.push_str(&format!(
                "eval: ratio transformed / plain: position {}, rotation {}, gripper {} (max |ratio - 1| {})\n",
                cell(q.position_error_mm, 7),
                cell(q.rotation_error_deg, 7),
                cell(q.gripper_error_mm, 7),
                deviation.map_or_else(|| "-".into(), |d| format!("{d:.1e}"))
            ));
        }
    }
    text.push_str(&format!("eval: -> {}\n", out.display()));
    text
}
