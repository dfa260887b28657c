//! The action-error metrics of `canopy-eval`, defined once (issue 11, "Build" 1; ARCHITECTURE.md,
//! "Evaluation").
//!
//! A window whose last observation is frame t executes the chunk's rows 1…8; they are compared
//! with the ground-truth actions of frames t … t+7 that exist (rows without truth, past the
//! episode's end, are dropped). Per row:
//! - position error: |p_pred − p_true| (mm);
//! - rotation error: the geodesic angle (deg) between the two rotations, each decoded from its
//!   6D by Gram–Schmidt (`action::state_from_absolute`, `geometry::rotation_distance`);
//! - gripper error: |w_pred − w_true| (mm).
//!
//! Relative actions are scored as the absolute poses they compose to from the observed state S_t,
//! ΔA chained over the chunk (S_{k+1} = ΔA_k · S_k, `action::apply_relative`), for the prediction
//! and the truth alike. So the numbers mean the same in both control modes, and a rigid motion G
//! of the whole episode (S → G S, A → G A, ΔA → G ΔA G⁻¹) leaves them unchanged: every error is
//! between two poses that both move by G.
//!
//! A window's error is the mean over its rows; a summary is the mean over windows (per episode,
//! and overall by [`Accumulator::merge`]: the mean over all windows, not over episodes). Frames
//! flagged by the canon stage (`canonical.flags`) are counted, not scored.

use serde::{Deserialize, Serialize};

use super::error::EvalError;
use crate::action::{
    ABSOLUTE_ACTION_DIM, ActionKind, EeState, RELATIVE_ACTION_DIM, STATE_DIM, apply_relative,
    state_from_absolute, state_from_vector,
};
use crate::geometry::{norm, rotation_distance, vec3_sub};

/// Below this untransformed mean a ratio is undefined (issue 11, "Build" 3).
pub const RATIO_MIN_DENOMINATOR: f64 = 1e-9;

/// The errors of one window's executed rows that have ground truth, in row order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChunkErrors {
    pub position_mm: Vec<f64>,
    pub rotation_deg: Vec<f64>,
    pub gripper_mm: Vec<f64>,
}

impl ChunkErrors {
    /// Number of scored rows.
    pub fn rows(&self) -> usize {
        self.position_mm.len()
    }

    /// Means over the rows (position mm, rotation deg, gripper mm); `None` without rows.
    pub fn means(&self) -> Option<[f64; 3]> {
        let n = self.rows();
        if n == 0 {
            return None;
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / n as f64;
        Some([
            mean(&self.position_mm),
            mean(&self.rotation_deg),
            mean(&self.gripper_mm),
        ])
    }
}

/// Row `row` of `what` as f64, checked for length and finiteness.
fn row_f64<const N: usize>(
    kind: ActionKind,
    what: &'static str,
    row: usize,
    v: &[f32],
) -> Result<[f64; N], EvalError> {
    let a: [f32; N] = v.try_into().map_err(|_| EvalError::RowLength {
        what,
        row,
        got: v.len(),
        expected: N,
        kind,
    })?;
    if !a.iter().all(|x| x.is_finite()) {
        return Err(EvalError::NonFinite { what, row });
    }
    Ok(a.map(f64::from))
}

/// The absolute target poses of `rows` (of `what`): decoded one by one (absolute), or ΔA chained
/// from `observed` (relative).
pub fn chunk_poses(
    kind: ActionKind,
    observed: &EeState,
    rows: &[Vec<f32>],
    what: &'static str,
) -> Result<Vec<EeState>, EvalError> {
    let mut poses = Vec::with_capacity(rows.len());
    let mut current = *observed;
    for (row, v) in rows.iter().enumerate() {
        let pose = match kind {
            ActionKind::Absolute => {
                let a = row_f64::<ABSOLUTE_ACTION_DIM>(kind, what, row, v)?;
                state_from_absolute(&a).map_err(|source| EvalError::Pose { what, row, source })?
            }
            ActionKind::Relative => {
                let a = row_f64::<RELATIVE_ACTION_DIM>(kind, what, row, v)?;
                apply_relative(&current, &a)
            }
        };
        current = pose;
        poses.push(pose);
    }
    Ok(poses)
}

/// The errors of one pose against another (position mm, rotation deg, gripper mm).
pub fn pose_errors(predicted: &EeState, truth: &EeState) -> [f64; 3] {
    let dp = vec3_sub(&predicted.pose.translation, &truth.pose.translation);
    [
        norm(&dp) * 1e3,
        rotation_distance(&predicted.pose.rotation, &truth.pose.rotation).to_degrees(),
        (predicted.gripper - truth.gripper).abs() * 1e3,
    ]
}

/// The errors of a window's executed chunk `predicted` against the ground-truth actions `truth`
/// of the same frames, both of `kind`, with `observed_state` the window's last observed state
/// S_t (the start of the relative chain; absolute actions only check it). Rows past the shorter
/// of the two are dropped (truth ends with the episode).
pub fn chunk_errors(
    kind: ActionKind,
    observed_state: &[f32; STATE_DIM],
    predicted: &[Vec<f32>],
    truth: &[Vec<f32>],
) -> Result<ChunkErrors, EvalError> {
    const STATE: &str = "observed state";
    if !observed_state.iter().all(|x| x.is_finite()) {
        return Err(EvalError::NonFinite {
            what: STATE,
            row: 0,
        });
    }
    let observed =
        state_from_vector(&observed_state.map(f64::from)).map_err(|source| EvalError::Pose {
            what: STATE,
            row: 0,
            source,
        })?;
    let n = predicted.len().min(truth.len());
    let pred = chunk_poses(kind, &observed, &predicted[..n], "predicted action")?;
    let true_ = chunk_poses(kind, &observed, &truth[..n], "true action")?;
    let mut out = ChunkErrors::default();
    for (p, t) in pred.iter().zip(&true_) {
        let [dp, dr, dg] = pose_errors(p, t);
        out.position_mm.push(dp);
        out.rotation_deg.push(dr);
        out.gripper_mm.push(dg);
    }
    Ok(out)
}

/// Sums of window means, for one episode or (merged) for a whole evaluation.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Accumulator {
    sums: [f64; 3],
    windows: u64,
    flagged: u64,
}

impl Accumulator {
    /// Adds a window's errors (its mean over rows); a window without rows adds nothing.
    pub fn add(&mut self, errors: &ChunkErrors) {
        if let Some(m) = errors.means() {
            for (s, v) in self.sums.iter_mut().zip(m) {
                *s += v;
            }
            self.windows += 1;
        }
    }

    /// Counts a window whose frame the canon stage flagged (excluded from the means).
    pub fn add_flagged(&mut self) {
        self.flagged += 1;
    }

    /// Adds another accumulator's windows: merging the episodes gives the overall means.
    pub fn merge(&mut self, other: &Accumulator) {
        for (s, v) in self.sums.iter_mut().zip(other.sums) {
            *s += v;
        }
        self.windows += other.windows;
        self.flagged += other.flagged;
    }

    /// The means over the windows added (`None` without windows) and the counts.
    pub fn summary(&self) -> Summary {
        let mean = |s: f64| (self.windows > 0).then(|| s / self.windows as f64);
        Summary {
            position_error_mm: mean(self.sums[0]),
            rotation_error_deg: mean(self.sums[1]),
            gripper_error_mm: mean(self.sums[2]),
            windows: self.windows,
            flagged: self.flagged,
        }
    }
}

/// One entry of `eval.json` (`overall`, `episodes[]`, `transformed`): means over windows of the
/// windows' means over their rows; `null` where no window was scored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub position_error_mm: Option<f64>,
    pub rotation_error_deg: Option<f64>,
    pub gripper_error_mm: Option<f64>,
    /// Windows scored.
    pub windows: u64,
    /// Windows excluded because the canon stage flagged their frame.
    pub flagged: u64,
}

/// `eval.json`'s `ratio`: transformed / untransformed overall means, per metric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ratio {
    pub position_error_mm: Option<f64>,
    pub rotation_error_deg: Option<f64>,
    pub gripper_error_mm: Option<f64>,
}

/// `transformed / untransformed`; `None` when either is missing or the denominator is below
/// [`RATIO_MIN_DENOMINATOR`].
pub fn ratio_of(transformed: Option<f64>, untransformed: Option<f64>) -> Option<f64> {
    match (transformed, untransformed) {
        (Some(t), Some(u)) if u >= RATIO_MIN_DENOMINATOR => Some(t / u),
        _ => None,
    }
}

/// Per metric, [`ratio_of`] the two summaries' means.
pub fn ratio(transformed: &Summary, untransformed: &Summary) -> Ratio {
    Ratio {
        position_error_mm: ratio_of(
            transformed.position_error_mm,
            untransformed.position_error_mm,
        ),
        rotation_error_deg: ratio_of(
            transformed.rotation_error_deg,
            untransformed.rotation_error_deg,
        ),
        gripper_error_mm: ratio_of(transformed.gripper_error_mm, untransformed.gripper_error_mm),
    }
}
