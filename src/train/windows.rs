//! Training windows (issue 10 "Build" 1) and their rows as the model sees them.
//!
//! Cutting: Diffusion Policy's `SequenceSampler` (official `diffusion_policy/common/sampler.py`,
//! `create_indices`: `min_start = -pad_before`, `max_start = episode_length - sequence_length +
//! pad_after`; `sample_to_data` repeats the first / last frame into the padding) with
//! `pad_before = n_obs_steps - 1`, `pad_after = n_action_steps - 1`, run per *segment*: an
//! episode is cut at timestamp gaps (dt > 1.5 / fps) so no window spans a dropped stretch.
//! canopy masks the repeated (clamped) rows out of the action loss.
//!
//! Frames (ARCHITECTURE.md "Trainer"): frame t is the window's last observation row (window row
//! n_obs - 1). Every action row is expressed in T_t, computed from the raw base-frame action
//! with the canon stage's own map (`canon::canonicalize::canonical_action`: T_t⁻¹A absolute,
//! T_t⁻¹ΔA T_t relative — the conjugation X·ΔA_cn·X⁻¹ with X = T_t⁻¹T_s, never a left product).
//! Observation rows: `obs_frame = own` (official) uses each row's stored canonical points and
//! state; `last` re-expresses the raw points and state in T_t too.

use crate::action::STATE_DIM;
use crate::canon::CanonicalFrame;
use crate::canon::canonicalize::{
    PoseError, canonical_action, canonical_points_into, canonical_state,
};
use crate::config::{ObsFrame, TrainConfig};

use super::data::{EpisodeData, TrainData};
use super::error::TrainError;
use super::split::EpisodeRef;

/// Window shape and observation frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowSpec {
    /// H rows per window (actions).
    pub horizon: usize,
    /// To observation rows (window rows 0..To).
    pub n_obs: usize,
    /// Executed actions (prediction rows 1..=n_action; official `action_pred[:, 1:9]`).
    pub n_action: usize,
    pub obs_frame: ObsFrame,
}

impl WindowSpec {
    pub fn of(cfg: &TrainConfig) -> WindowSpec {
        WindowSpec {
            horizon: cfg.horizon,
            n_obs: cfg.n_obs_steps,
            n_action: cfg.n_action_steps,
            obs_frame: cfg.obs_frame,
        }
    }

    fn pad_before(&self) -> isize {
        signed(self.n_obs.saturating_sub(1))
    }

    fn pad_after(&self) -> isize {
        signed(self.n_action.saturating_sub(1))
    }
}

fn signed(v: usize) -> isize {
    isize::try_from(v).unwrap_or(isize::MAX)
}

/// One window: rows `start .. start + horizon` of episode `episode`, clamped into the segment
/// `seg_start .. seg_end` (rows of the episode, end exclusive).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Index into [`TrainData::episodes`].
    pub episode: usize,
    /// Episode row of window row 0 (below `seg_start` when padded before).
    pub start: isize,
    pub seg_start: usize,
    pub seg_end: usize,
}

impl Window {
    /// Episode row of window row k (clamped into the segment: the edge frame repeated) and
    /// whether it is a real row (mask 1).
    pub fn row(&self, k: usize) -> (usize, bool) {
        let want = self.start.saturating_add(signed(k));
        let lo = signed(self.seg_start);
        let hi = signed(self.seg_end.saturating_sub(1));
        let clamped = want.clamp(lo, hi.max(lo));
        (usize::try_from(clamped).unwrap_or(0), want == clamped)
    }

    /// Episode row of frame t (window row n_obs - 1).
    pub fn frame_row(&self, spec: &WindowSpec) -> usize {
        self.row(spec.n_obs.saturating_sub(1)).0
    }
}

/// Segments `[start, end)` of an episode's rows: cut wherever a timestamp step exceeds 1.5 / fps
/// (a dropped tick leaves a 2 / fps step; `timestamp` is k / fps, see `schemas/canonical.json`).
pub fn segments(timestamp: &[f32], fps: f64) -> Vec<(usize, usize)> {
    let max_dt = 1.5 / fps;
    let mut out = Vec::new();
    let mut start = 0;
    for (i, w) in timestamp.windows(2).enumerate() {
        if let [a, b] = w
            && f64::from(*b) - f64::from(*a) > max_dt
        {
            out.push((start, i + 1));
            start = i + 1;
        }
    }
    if start < timestamp.len() {
        out.push((start, timestamp.len()));
    }
    out
}

/// Every window of the given episodes, in their order, segment by segment, start by start.
/// Episodes not in `data` are skipped.
pub fn windows(data: &TrainData, episodes: &[EpisodeRef], spec: &WindowSpec) -> Vec<Window> {
    let mut out = Vec::new();
    let h = signed(spec.horizon);
    for r in episodes {
        let Some((index, e)) = data
            .episodes
            .iter()
            .enumerate()
            .find(|(_, e)| e.dataset == r.dataset && e.episode == r.episode)
        else {
            continue;
        };
        let fps = data
            .datasets
            .get(e.dataset)
            .map_or(f64::INFINITY, |d| d.fps);
        for (s0, s1) in segments(&e.timestamp, fps) {
            let len = signed(s1 - s0);
            let first = -spec.pad_before();
            let last = len - h + spec.pad_after();
            for s in first..=last {
                out.push(Window {
                    episode: index,
                    start: signed(s0) + s,
                    seg_start: s0,
                    seg_end: s1,
                });
            }
        }
    }
    out
}

/// One window per frame of episode `index` of `data` (the evaluation's windows, issue 11 "Build"
/// 1): frame t is window row n_obs - 1, the observation rows before it padded at the segment's
/// start exactly as training windows are, and t runs over every row of every segment, including
/// the last n_action - 1 that no training window ends on ([`Window::row`]'s real flag then drops
/// the rows past the segment's end).
pub fn frame_windows(data: &TrainData, index: usize, spec: &WindowSpec) -> Vec<Window> {
    let Some(e) = data.episodes.get(index) else {
        return Vec::new();
    };
    let fps = data
        .datasets
        .get(e.dataset)
        .map_or(f64::INFINITY, |d| d.fps);
    let mut out = Vec::new();
    for (s0, s1) in segments(&e.timestamp, fps) {
        for t in s0..s1 {
            out.push(Window {
                episode: index,
                start: signed(t) - spec.pad_before(),
                seg_start: s0,
                seg_end: s1,
            });
        }
    }
    out
}

/// One window's rows as the model sees them, before normalization.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowRows {
    /// To * N * 3.
    pub points: Vec<f32>,
    /// To * N * q.
    pub neighbors: Vec<i64>,
    /// To * 8.
    pub state: Vec<f32>,
    /// H * A, in T_t.
    pub action: Vec<f32>,
    /// H: 1 for real rows, 0 for repeated edge rows.
    pub mask: Vec<f32>,
    /// T_t as used (re-orthonormalized from the stored f32 columns): row-major R, m.
    pub frame_rotation: [f32; 9],
    pub frame_translation: [f32; 3],
}

/// Slice `row * width .. (row + 1) * width` (empty past the end; `load` checked the lengths).
fn at(v: &[f32], row: usize, width: usize) -> &[f32] {
    v.get(row * width..(row + 1) * width).unwrap_or_default()
}

/// T_t of an episode row, from the stored columns (`CanonicalFrame::from_stored`).
pub fn stored_frame(e: &EpisodeData, row: usize) -> Result<CanonicalFrame, PoseError> {
    let r = <[f32; 9]>::try_from(at(&e.rotation, row, 9)).unwrap_or([f32::NAN; 9]);
    let m = <[f32; 3]>::try_from(at(&e.translation, row, 3)).unwrap_or([f32::NAN; 3]);
    CanonicalFrame::from_stored(&r, &m, e.flags.get(row).copied().unwrap_or(0))
}

/// The rows of window `w` with q neighbours per point (q <= `data.q_stored`).
pub fn window_rows(
    data: &TrainData,
    w: &Window,
    spec: &WindowSpec,
    q: usize,
) -> Result<WindowRows, TrainError> {
    let e = data.episode_at(w.episode)?;
    let row_err = |row: usize| data.row_error(e, row);
    let n = data.n_points;
    let qs = data.q_stored;
    if q == 0 || q > qs {
        return Err(TrainError::Refused(format!(
            "the encoder groups q = {q} neighbours; the datasets store {qs} per point (1..={qs})"
        )));
    }
    let a = data.action.dim();
    let t = w.frame_row(spec);
    let frame = stored_frame(e, t).map_err(row_err(t))?;

    let mut out = WindowRows {
        points: Vec::with_capacity(spec.n_obs * n * 3),
        neighbors: Vec::with_capacity(spec.n_obs * n * q),
        state: Vec::with_capacity(spec.n_obs * STATE_DIM),
        action: Vec::with_capacity(spec.horizon * a),
        mask: Vec::with_capacity(spec.horizon),
        frame_rotation: [0.0; 9],
        frame_translation: [0.0; 3],
    };
    (out.frame_rotation, out.frame_translation) = frame.to_stored();

    let mut cloud: Vec<[f32; 3]> = Vec::with_capacity(n);
    let mut moved: Vec<[f32; 3]> = Vec::with_capacity(n);
    for k in 0..spec.n_obs {
        let (r, _) = w.row(k);
        match spec.obs_frame {
            ObsFrame::Own => {
                out.points
                    .extend_from_slice(at(&e.canonical_points, r, n * 3));
                out.state
                    .extend_from_slice(at(&e.canonical_state, r, STATE_DIM));
            }
            ObsFrame::Last => {
                cloud.clear();
                cloud.extend(
                    at(&e.points, r, n * 3)
                        .chunks_exact(3)
                        .map(|p| [p[0], p[1], p[2]]),
                );
                moved.clear();
                canonical_points_into(&frame, &cloud, &mut moved);
                out.points.extend(moved.iter().flatten());
                let s = canonical_state(&frame, at(&e.state, r, STATE_DIM)).map_err(row_err(r))?;
                out.state.extend_from_slice(&s);
            }
        }
        for p in at_u16(&e.neighbors, r, n * qs).chunks_exact(qs.max(1)) {
            out.neighbors
                .extend(p.iter().take(q).map(|j| i64::from(*j)));
        }
    }
    for k in 0..spec.horizon {
        let (r, real) = w.row(k);
        let v = canonical_action(&frame, data.action, at(&e.action, r, a)).map_err(row_err(r))?;
        out.action.extend_from_slice(&v);
        out.mask.push(if real { 1.0 } else { 0.0 });
    }
    Ok(out)
}

fn at_u16(v: &[u16], row: usize, width: usize) -> &[u16] {
    v.get(row * width..(row + 1) * width).unwrap_or_default()
}
