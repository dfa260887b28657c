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
use super::seeds::{TAG_SHUFFLE, stream};
use super::windows::{Window, WindowSpec, window_rows};
use crate::action::STATE_DIM;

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
/// at most `prefetch` wait in the channel. Dropping the loader stops the thread.
pub struct BatchLoader {
    rx: Option<Receiver<Result<(u64, Batch), TrainError>>>,
    handle: Option<JoinHandle<()>>,
}

/// What the loader thread needs (training windows, their spec and normalizer, q, seed, B).
pub struct LoaderInput {
    pub data: Arc<TrainData>,
    pub windows: Vec<Window>,
    pub spec: WindowSpec,
    pub normalizer: Normalizer,
    pub q: usize,
    pub seed: u64,
    pub batch: usize,
}

fn produce(
    input: LoaderInput,
    first_step: u64,
    last_step: u64,
    tx: SyncSender<Result<(u64, Batch), TrainError>>,
) {
    let mut shuffle = Shuffle::new(input.seed, input.windows.len());
    for step in first_step..last_step {
        let ws: Vec<Window> = shuffle
            .batch(input.batch, step)
            .into_iter()
            .filter_map(|i| input.windows.get(i).copied())
            .collect();
        let b = make_batch(&input.data, &ws, &input.spec, &input.normalizer, input.q);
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
            .spawn(move || produce(input, first_step, last_step, tx))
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
    type Item = Result<(u64, Batch), TrainError>;

    /// The next step's batch; `None` after `last_step` (or after an error was returned).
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
