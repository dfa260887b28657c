//! Training batches (issue 10 "Build" 1): batch k is a function of (seed, k) only — the windows
//! of a seeded permutation per epoch — so `--resume` at step k sees exactly what an
//! uninterrupted run sees; a background thread prepares them ahead through a bounded channel.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;

use rand::seq::SliceRandom;

use super::data::TrainData;
use super::error::TrainError;
use super::normalize::Normalizer;
use super::normalize::{Affine, NormMode};
use super::seeds::{TAG_SHUFFLE, stream};
use super::shards::shard_ranges;
use super::windows::{Window, WindowSpec, window_rows};
use crate::action::{ActionKind, STATE_DIM};
use crate::canon::canonicalize::{
    PoseError, absolute_action_pose, relative_action_pose, state_pose,
};
use crate::geometry::Mat3;
use crate::model::learned::{RawObservation, RawTargets};

/// B windows, flat row-major, normalized (`mask` and the frames are not).
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub size: usize,
    pub n_obs: usize,
    pub n_points: usize,
    pub q: usize,
    pub horizon: usize,
    pub action_dim: usize,
    /// B * To * N * 3.
    pub points: Vec<f32>,
    /// B * To * N * q.
    pub neighbors: Vec<i64>,
    /// B * To * 8.
    pub state: Vec<f32>,
    /// B * H * A, in each window's T_t.
    pub action: Vec<f32>,
    /// B * H: 1 for real rows, 0 for repeated edge rows.
    pub mask: Vec<f32>,
    /// B * 9: R of each window's T_t, row-major.
    pub frame_rotation: Vec<f32>,
    /// B * 3: m of each window's T_t.
    pub frame_translation: Vec<f32>,
    /// `rotation = "learned"` ([`make_learned_batch`]): the raw rows; then `points`, `neighbors`,
    /// `state`, `action` and the frames above are empty (the network estimates the frame).
    pub learned: Option<LearnedRows>,
}

/// The raw rows of a learned batch (`model::learned`: the network expresses them in its frame).
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedRows {
    pub obs: RawObservation,
    pub targets: RawTargets,
}

/// The batch of `windows` (in order) with q neighbours per point, normalized by `norm`.
pub fn make_batch(
    data: &TrainData,
    windows: &[Window],
    spec: &WindowSpec,
    norm: &Normalizer,
    q: usize,
) -> Result<Batch, TrainError> {
    let b = windows.len();
    let n = data.n_points;
    let a = data.action.dim();
    let mut out = Batch {
        size: b,
        n_obs: spec.n_obs,
        n_points: n,
        q,
        horizon: spec.horizon,
        action_dim: a,
        points: Vec::with_capacity(b * spec.n_obs * n * 3),
        neighbors: Vec::with_capacity(b * spec.n_obs * n * q),
        state: Vec::with_capacity(b * spec.n_obs * STATE_DIM),
        action: Vec::with_capacity(b * spec.horizon * a),
        mask: Vec::with_capacity(b * spec.horizon),
        frame_rotation: Vec::with_capacity(b * 9),
        frame_translation: Vec::with_capacity(b * 3),
        learned: None,
    };
    for w in windows {
        let mut r = window_rows(data, w, spec, q)?;
        norm.points.apply(&mut r.points);
        norm.state.apply(&mut r.state);
        norm.action.apply(&mut r.action);
        out.points.append(&mut r.points);
        out.neighbors.append(&mut r.neighbors);
        out.state.append(&mut r.state);
        out.action.append(&mut r.action);
        out.mask.append(&mut r.mask);
        out.frame_rotation.extend_from_slice(&r.frame_rotation);
        out.frame_translation
            .extend_from_slice(&r.frame_translation);
    }
    Ok(out)
}

/// `y = x·scale + offset` of dimension `d` alone.
fn affine_dim(a: &Affine, d: usize, x: f32) -> f32 {
    match (a.scale.get(d), a.offset.get(d)) {
        (Some(s), Some(o)) => x.mul_add(*s, *o),
        _ => f32::NAN,
    }
}

fn mat_f32(m: &Mat3) -> [f32; 9] {
    std::array::from_fn(|i| m[i / 3][i % 3] as f32)
}

/// One raw state row (8: position, quaternion xyzw, gripper) as the learned network takes it:
/// position (base frame), R_S row-major (from the normalized quaternion), gripper normalized by
/// `norm.state`'s dimension 7. `Policy::predict` builds its [`RawObservation`] with it.
pub fn learned_state_row(
    norm: &Normalizer,
    state: &[f32],
) -> Result<([f32; 3], [f32; 9], f32), PoseError> {
    let pose = state_pose(state)?;
    let p = pose.translation.map(|v| v as f32);
    let g = affine_dim(&norm.state, STATE_DIM - 1, state[STATE_DIM - 1]);
    Ok((p, mat_f32(&pose.rotation), g))
}

/// `rotation = "learned"` (issue 10 "Model", third bullet): the batch of `windows` as raw rows
/// ([`LearnedRows`]) — rows, edge padding, mask and neighbours (the first q stored) as in
/// [`make_batch`], but base-frame values: clouds, state position and rotation matrix (from the
/// quaternion), absolute action position and rotation (Gram–Schmidt of the stored 6D,
/// `absolute_action_pose`) or relative translation, ΔR = exp([ω]×) and ω; grippers normalized
/// by `norm` (which must be [`NormMode::Isotropic`]).
pub fn make_learned_batch(
    data: &TrainData,
    windows: &[Window],
    spec: &WindowSpec,
    norm: &Normalizer,
    q: usize,
) -> Result<Batch, TrainError> {
    if norm.mode != NormMode::Isotropic {
        return Err(TrainError::Refused(format!(
            "rotation = \"learned\" batches need an isotropic normalizer (got {:?})",
            norm.mode
        )));
    }
    let (b, n, qs) = (windows.len(), data.n_points, data.q_stored);
    if q == 0 || q > qs {
        return Err(TrainError::Refused(format!(
            "the encoder groups q = {q} neighbours; the datasets store {qs} per point (1..={qs})"
        )));
    }
    let (to, h, kind) = (spec.n_obs, spec.horizon, data.action);
    let a = kind.dim();
    let mut obs = RawObservation {
        batch: b,
        n_obs: to,
        n_points: n,
        q,
        points: Vec::with_capacity(b * to * n * 3),
        neighbors: Vec::with_capacity(b * to * n * q),
        state_position: Vec::with_capacity(b * to * 3),
        state_rotation: Vec::with_capacity(b * to * 9),
        state_gripper: Vec::with_capacity(b * to),
    };
    let mut targets = RawTargets {
        horizon: h,
        kind,
        position: Vec::with_capacity(b * h * 3),
        rotation: Vec::with_capacity(b * h * 9),
        rotvec: Vec::new(),
        gripper: Vec::with_capacity(b * h),
    };
    let mut mask = Vec::with_capacity(b * h);
    for w in windows {
        let e = data.episode_at(w.episode)?;
        let row_err = |row: usize| data.row_error(e, row);
        for k in 0..to {
            let (r, _) = w.row(k);
            obs.points.extend_from_slice(rows(&e.points, r, n * 3));
            for p in rows_u16(&e.neighbors, r, n * qs).chunks_exact(qs) {
                obs.neighbors
                    .extend(p.iter().take(q).map(|j| i64::from(*j)));
            }
            let (p, rot, g) =
                learned_state_row(norm, rows(&e.state, r, STATE_DIM)).map_err(row_err(r))?;
            obs.state_position.extend_from_slice(&p);
            obs.state_rotation.extend_from_slice(&rot);
            obs.state_gripper.push(g);
        }
        for k in 0..h {
            let (r, real) = w.row(k);
            let row = rows(&e.action, r, a);
            let pose = match kind {
                ActionKind::Absolute => absolute_action_pose(row),
                ActionKind::Relative => relative_action_pose(row),
            }
            .map_err(row_err(r))?;
            targets
                .position
                .extend(pose.translation.iter().map(|v| *v as f32));
            targets.rotation.extend_from_slice(&mat_f32(&pose.rotation));
            if kind == ActionKind::Relative {
                targets.rotvec.extend_from_slice(&row[3..6]);
            }
            targets
                .gripper
                .push(affine_dim(&norm.action, a - 1, row[a - 1]));
            mask.push(if real { 1.0 } else { 0.0 });
        }
    }
    Ok(Batch {
        size: b,
        n_obs: to,
        n_points: n,
        q,
        horizon: h,
        action_dim: a,
        points: Vec::new(),
        neighbors: Vec::new(),
        state: Vec::new(),
        action: Vec::new(),
        mask,
        frame_rotation: Vec::new(),
        frame_translation: Vec::new(),
        learned: Some(LearnedRows { obs, targets }),
    })
}

/// Row `row` of a flat column of `width` values (empty past the end; `load` checked lengths).
fn rows(v: &[f32], row: usize, width: usize) -> &[f32] {
    v.get(row * width..(row + 1) * width).unwrap_or_default()
}

fn rows_u16(v: &[u16], row: usize, width: usize) -> &[u16] {
    v.get(row * width..(row + 1) * width).unwrap_or_default()
}

/// The permutation of epoch `epoch` (`stream(seed, TAG_SHUFFLE, epoch)`), cached for the next
/// call.
struct Shuffle {
    seed: u64,
    n: usize,
    cached: Option<(u64, Vec<usize>)>,
}

impl Shuffle {
    fn new(seed: u64, n: usize) -> Shuffle {
        Shuffle {
            seed,
            n,
            cached: None,
        }
    }

    fn index(&mut self, epoch: u64, i: usize) -> usize {
        if self.cached.as_ref().is_none_or(|(e, _)| *e != epoch) {
            let mut p: Vec<usize> = (0..self.n).collect();
            p.shuffle(&mut stream(self.seed, TAG_SHUFFLE, epoch));
            self.cached = Some((epoch, p));
        }
        self.cached
            .as_ref()
            .and_then(|(_, p)| p.get(i).copied())
            .unwrap_or(0)
    }

    /// Positions step·B .. step·B + B of the concatenated epoch permutations.
    fn batch(&mut self, batch: usize, step: u64) -> Vec<usize> {
        if self.n == 0 {
            return Vec::new();
        }
        let n = self.n as u64;
        let first = step.saturating_mul(batch as u64);
        (0..batch as u64)
            .map(|j| {
                let pos = first.saturating_add(j);
                self.index(pos / n, usize::try_from(pos % n).unwrap_or(0))
            })
            .collect()
    }
}

/// The window indices of training batch `step`: position p = step·B + j (j < B) of the
/// sequence of per-epoch permutations, epoch p / n, entry p mod n (a batch that crosses an
/// epoch end wraps into the next epoch's permutation). Empty when there are no windows.
pub fn train_batch_windows(n_windows: usize, batch: usize, seed: u64, step: u64) -> Vec<usize> {
    Shuffle::new(seed, n_windows).batch(batch, step)
}

/// Training batches `first_step .. last_step` (end exclusive) made ahead on a background thread;
/// at most `prefetch` wait in the channel. Each step's batch comes as its shards (contiguous
/// runs of its windows, `train::shards`). Dropping the loader stops the thread.
pub struct BatchLoader {
    rx: Option<Receiver<StepBatches>>,
    handle: Option<JoinHandle<()>>,
}

/// A step and its batch's shards, or why the batch could not be made.
pub type StepBatches = Result<(u64, Vec<Batch>), TrainError>;

/// What the loader thread needs (training windows, their spec and normalizer, q, seed, B, and
/// the shards each batch is cut into).
pub struct LoaderInput {
    pub data: Arc<TrainData>,
    pub windows: Vec<Window>,
    pub spec: WindowSpec,
    pub normalizer: Normalizer,
    pub q: usize,
    pub seed: u64,
    pub batch: usize,
    pub shards: usize,
}

/// The builder of one batch: [`make_batch`] or [`make_learned_batch`].
type Builder =
    fn(&TrainData, &[Window], &WindowSpec, &Normalizer, usize) -> Result<Batch, TrainError>;

fn produce(
    input: LoaderInput,
    first_step: u64,
    last_step: u64,
    tx: SyncSender<StepBatches>,
    build: Builder,
) {
    let mut shuffle = Shuffle::new(input.seed, input.windows.len());
    for step in first_step..last_step {
        let ws: Vec<Window> = shuffle
            .batch(input.batch, step)
            .into_iter()
            .filter_map(|i| input.windows.get(i).copied())
            .collect();
        let b: Result<Vec<Batch>, TrainError> = shard_ranges(ws.len(), input.shards)
            .into_iter()
            .map(|r| build(&input.data, &ws[r], &input.spec, &input.normalizer, input.q))
            .collect();
        let failed = b.is_err();
        // A closed channel: the loader was dropped.
        if tx.send(b.map(|b| (step, b))).is_err() || failed {
            return;
        }
    }
}

impl BatchLoader {
    /// Starts the thread for steps `first_step .. last_step`. Refuses an empty window list or
    /// batch size 0.
    pub fn spawn(
        input: LoaderInput,
        first_step: u64,
        last_step: u64,
        prefetch: usize,
    ) -> Result<BatchLoader, TrainError> {
        Self::spawn_with(input, first_step, last_step, prefetch, make_batch)
    }

    /// [`BatchLoader::spawn`] for `rotation = "learned"`: the batches of [`make_learned_batch`]
    /// (same windows per step).
    pub fn spawn_learned(
        input: LoaderInput,
        first_step: u64,
        last_step: u64,
        prefetch: usize,
    ) -> Result<BatchLoader, TrainError> {
        Self::spawn_with(input, first_step, last_step, prefetch, make_learned_batch)
    }

    fn spawn_with(
        input: LoaderInput,
        first_step: u64,
        last_step: u64,
        prefetch: usize,
        build: Builder,
    ) -> Result<BatchLoader, TrainError> {
        if input.windows.is_empty() || input.batch == 0 {
            return Err(TrainError::Refused(format!(
                "batches of {} from {} training windows",
                input.batch,
                input.windows.len()
            )));
        }
        let (tx, rx) = sync_channel(prefetch.max(1));
        let handle = std::thread::Builder::new()
            .name("canopy-batches".into())
            .spawn(move || produce(input, first_step, last_step, tx, build))
            .map_err(|source| TrainError::Io {
                path: "batch loader thread".into(),
                source,
            })?;
        Ok(BatchLoader {
            rx: Some(rx),
            handle: Some(handle),
        })
    }
}

impl Iterator for BatchLoader {
    type Item = StepBatches;

    /// The next step's batch, as its shards; `None` after `last_step` (or after an error was returned).
    fn next(&mut self) -> Option<Self::Item> {
        self.rx.as_ref()?.recv().ok()
    }
}

impl Drop for BatchLoader {
    fn drop(&mut self) {
        // Closing the receiver makes the thread's next send fail, so it returns.
        drop(self.rx.take());
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}
