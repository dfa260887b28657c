//! A loaded policy evaluated on episodes of canonical datasets (issue 11, "Build" 1–3;
//! ARCHITECTURE.md, "Evaluation"), the library side of `canopy-eval`.
//!
//! - Windows: one per frame t of each episode (`train::windows::frame_windows`: the observation
//!   rows as training takes them, padded at a segment's start, cut at timestamp gaps).
//! - Inputs: the **raw** columns (points, state) of the window's observation rows, given to
//!   `Policy::predict`, which canonicalizes them with the canon stage's code; the stored
//!   canonical columns are never read, so a canonicalization bug cannot hide.
//! - Noise: `predict`'s noise index is [`window_noise_index`] (dataset, episode, t), so a window
//!   draws the same noise with and without a transform, and the ratio measures the policy, not
//!   the sampler.
//! - Truth: the raw actions of frames t … t+7 inside the segment, scored by
//!   `metrics::chunk_errors` from the raw state S_t. Frames the canon stage flagged are counted,
//!   not scored, in every condition alike.
//! - Transform (optional): per episode and repeat k one rigid motion G
//!   ([`Rigid::draw`]: seed, dataset, episode, k) applied to the episode's raw rows before the
//!   same windows are taken; the truth moves with them.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::error::EvalError;
use super::metrics::{Accumulator, Ratio, Summary, chunk_errors, ratio};
use super::transform::{Rigid, TransformGroup};
use crate::action::STATE_DIM;
use crate::canon::canonicalize::PoseError;
use crate::policy::{Policy, RawObservation};
use crate::train::data::TrainData;
use crate::train::seeds::{TAG_EVAL_NOISE, stream_seed};
use crate::train::split::EpisodeRef;
use crate::train::windows::{WindowSpec, frame_windows};

/// The transformed condition: `repeats` motions per episode from `group`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TransformSpec {
    pub group: TransformGroup,
    pub repeats: usize,
    /// Half-width of the translation cube (m).
    pub max_translation_m: f64,
}

/// What to evaluate besides the plain condition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalOptions {
    /// Seeds the sampler's noise and the transforms.
    pub seed: u64,
    pub transform: Option<TransformSpec>,
}

/// One episode's summary in `eval.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// The dataset's path as given.
    pub dataset: String,
    pub episode: usize,
    #[serde(flatten)]
    pub summary: Summary,
}

/// One condition: the overall means (over all windows) and each episode's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Condition {
    pub overall: Summary,
    pub episodes: Vec<EpisodeSummary>,
}

/// `eval.json` (README "Evaluation" lists the keys).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalResult {
    /// The checkpoint directory the weights came from.
    pub checkpoint: String,
    pub datasets: Vec<String>,
    pub seed: u64,
    pub overall: Summary,
    pub episodes: Vec<EpisodeSummary>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transform: Option<TransformSpec>,
    /// Over every repeat of every episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transformed: Option<Condition>,
    /// Transformed / plain overall means, per metric (`null` below 1e-9).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ratio: Option<Ratio>,
    /// Wall time of the evaluation (every condition), seconds.
    #[serde(default)]
    pub seconds: f64,
}

impl EvalResult {
    /// The plain condition.
    pub fn plain(&self) -> Condition {
        Condition {
            overall: self.overall,
            episodes: self.episodes.clone(),
        }
    }
}

/// Progress, one event per window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalEvent {
    /// Windows to predict in all (every condition, every repeat).
    Started {
        windows: u64,
    },
    Window,
}

/// `predict`'s noise index of the window ending at frame `frame` of episode `episode` of the
/// `dataset`-th dataset: the same in every condition.
pub fn window_noise_index(dataset: usize, episode: usize, frame: usize) -> u64 {
    stream_seed(
        stream_seed(dataset as u64, TAG_EVAL_NOISE, episode as u64),
        TAG_EVAL_NOISE,
        frame as u64,
    )
}

/// Evaluates `policy` on `episodes` of `data` (plain, and transformed when asked).
pub fn evaluate(
    policy: &Policy,
    data: &TrainData,
    episodes: &[EpisodeRef],
    options: &EvalOptions,
    progress: &mut dyn FnMut(EvalEvent),
) -> Result<EvalResult, EvalError> {
    let started = std::time::Instant::now();
    check_compatible(policy, data)?;
    let spec = WindowSpec::of(&policy.info().train);
    let selected = episodes
        .iter()
        .map(|r| {
            data.episodes
                .iter()
                .position(|e| e.dataset == r.dataset && e.episode == r.episode)
                .ok_or_else(|| {
                    let name = data
                        .datasets
                        .get(r.dataset)
                        .map_or_else(|| format!("dataset #{}", r.dataset), |d| path_text(&d.path));
                    EvalError::Refused(format!("{name} has no episode {}", r.episode))
                })
        })
        .collect::<Result<Vec<usize>, EvalError>>()?;
    if selected.is_empty() {
        return Err(EvalError::Refused("no episodes to evaluate".into()));
    }
    let repeats = options.transform.map_or(0, |t| t.repeats);
    let frames: usize = selected.iter().map(|&i| data.episodes[i].rows).sum();
    progress(EvalEvent::Started {
        windows: (frames * (1 + repeats)) as u64,
    });

    let mut plain = Vec::new();
    let mut moved = Vec::new();
    for &index in &selected {
        let e = &data.episodes[index];
        let name = data
            .dataset_of(e)
            .map_or_else(String::new, |d| path_text(&d.path));
        let score = |g: Option<&Rigid>, progress: &mut dyn FnMut(EvalEvent)| {
            score_episode(policy, data, index, &spec, g, options.seed, progress)
        };
        plain.push((name.clone(), e.episode, score(None, progress)?));
        if let Some(t) = &options.transform {
            let mut acc = Accumulator::default();
            for k in 0..t.repeats {
                let g = Rigid::draw(
                    t.group,
                    t.max_translation_m,
                    options.seed,
                    e.dataset,
                    e.episode,
                    k,
                );
                acc.merge(&score(Some(&g), progress)?);
            }
            moved.push((name, e.episode, acc));
        }
    }
    let plain = condition(&plain);
    let transformed = options.transform.map(|_| condition(&moved));
    let ratio = transformed
        .as_ref()
        .map(|t| ratio(&t.overall, &plain.overall));
    Ok(EvalResult {
        checkpoint: path_text(policy.checkpoint()),
        datasets: data.datasets.iter().map(|d| path_text(&d.path)).collect(),
        seed: options.seed,
        overall: plain.overall,
        episodes: plain.episodes,
        transform: options.transform,
        transformed,
        ratio,
        seconds: started.elapsed().as_secs_f64(),
    })
}

fn path_text(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// The per-episode summaries and their merge.
fn condition(episodes: &[(String, usize, Accumulator)]) -> Condition {
    let mut all = Accumulator::default();
    let episodes = episodes
        .iter()
        .map(|(dataset, episode, acc)| {
            all.merge(acc);
            EpisodeSummary {
                dataset: dataset.clone(),
                episode: *episode,
                summary: acc.summary(),
            }
        })
        .collect();
    Condition {
        overall: all.summary(),
        episodes,
    }
}

/// The run and the datasets must agree in control mode and point count.
fn check_compatible(policy: &Policy, data: &TrainData) -> Result<(), EvalError> {
    let name = data
        .datasets
        .first()
        .map_or_else(String::new, |d| path_text(&d.path));
    let run = path_text(policy.checkpoint());
    if data.action != policy.action_kind() {
        return Err(EvalError::Refused(format!(
            "{name} holds {:?} actions, the policy of {run} predicts {:?} ones",
            data.action,
            policy.action_kind()
        )));
    }
    let n = policy.info().n_points;
    if data.n_points != n {
        return Err(EvalError::Refused(format!(
            "{name} has {}-point clouds, the policy of {run} was trained on {n}",
            data.n_points
        )));
    }
    Ok(())
}

/// An episode's raw rows, moved by G when given: clouds, states, actions.
type RawRows = (Vec<Vec<[f32; 3]>>, Vec<[f32; STATE_DIM]>, Vec<Vec<f32>>);

fn raw_rows(data: &TrainData, index: usize, g: Option<&Rigid>) -> Result<RawRows, EvalError> {
    let e = &data.episodes[index];
    let path = data
        .dataset_of(e)
        .map(|d| d.path.clone())
        .unwrap_or_default();
    let row_err = |row: usize, what: &'static str| {
        let path = path.clone();
        move |source: PoseError| EvalError::Row {
            path,
            episode: e.episode,
            row,
            what,
            source: Box::new(source),
        }
    };
    let (n, kind) = (data.n_points, data.action);
    let mut out: RawRows = (
        Vec::with_capacity(e.rows),
        Vec::with_capacity(e.rows),
        Vec::with_capacity(e.rows),
    );
    let rows = e
        .points
        .chunks_exact(n * 3)
        .zip(e.state.chunks_exact(STATE_DIM))
        .zip(e.action.chunks_exact(kind.dim()));
    for (r, ((points, state), action)) in rows.enumerate() {
        let cloud: Vec<[f32; 3]> = points.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        match g {
            None => {
                out.0.push(cloud);
                out.1.push(state.try_into().map_err(|_| {
                    row_err(r, "state")(PoseError::Length {
                        what: "state",
                        len: state.len(),
                        expected: STATE_DIM,
                    })
                })?);
                out.2.push(action.to_vec());
            }
            Some(g) => {
                out.0.push(g.points(&cloud));
                out.1.push(g.state(state).map_err(row_err(r, "state"))?);
                out.2
                    .push(g.action(kind, action).map_err(row_err(r, "action"))?);
            }
        }
    }
    if out.0.len() != e.rows {
        return Err(EvalError::Refused(format!(
            "{} episode {}: {} rows of raw columns, {} frames",
            path.display(),
            e.episode,
            out.0.len(),
            e.rows
        )));
    }
    Ok(out)
}

/// Every frame window of episode `index`, under G when given.
fn score_episode(
    policy: &Policy,
    data: &TrainData,
    index: usize,
    spec: &WindowSpec,
    g: Option<&Rigid>,
    seed: u64,
    progress: &mut dyn FnMut(EvalEvent),
) -> Result<Accumulator, EvalError> {
    let e = &data.episodes[index];
    let path = data
        .dataset_of(e)
        .map(|d| d.path.clone())
        .unwrap_or_default();
    let (points, states, actions) = raw_rows(data, index, g)?;
    let executed = spec.n_obs.saturating_sub(1)..spec.n_obs.saturating_sub(1) + spec.n_action;
    let mut acc = Accumulator::default();
    for w in frame_windows(data, index, spec) {
        let t = w.frame_row(spec);
        progress(EvalEvent::Window);
        if e.flags.get(t).copied().unwrap_or(0) != 0 {
            acc.add_flagged();
            continue;
        }
        let observations: Vec<RawObservation> = (0..spec.n_obs)
            .map(|k| {
                let r = w.row(k).0;
                RawObservation {
                    points: points[r].clone(),
                    state: states[r],
                }
            })
            .collect();
        let noise = window_noise_index(e.dataset, e.episode, t);
        let predicted = policy
            .predict(&observations, seed, noise)
            .map_err(|source| EvalError::Predict {
                path: path.clone(),
                episode: e.episode,
                frame: t,
                source: Box::new(source),
            })?;
        let truth: Vec<Vec<f32>> = executed
            .clone()
            .map(|k| w.row(k))
            .take_while(|(_, real)| *real)
            .map(|(r, _)| actions[r].clone())
            .collect();
        let errors =
            chunk_errors(data.action, &states[t], &predicted, &truth).map_err(|source| {
                EvalError::Window {
                    path: path.clone(),
                    episode: e.episode,
                    frame: t,
                    source: Box::new(source),
                }
            })?;
        acc.add(&errors);
    }
    Ok(acc)
}
