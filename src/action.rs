//! End-effector state and action vectors (ARCHITECTURE.md, "Input contract: Actions" and "Geometry
//! conventions"; the exact columns are in `schemas/ingest.json`).
//!
//! - State S (8): position (3, m), quaternion x, y, z, w (4, canonical sign: w >= 0), gripper
//!   width (1, m).
//! - Absolute action A (10): position (3), 6D rotation = first two ROWS of R (6, pytorch3d
//!   `matrix_to_rotation_6d`), gripper width (1).
//! - Relative action ΔA (7): ΔA_t = A_t · S_t^-1, the world-frame, left-multiplied delta
//!   (A_t = ΔA_t · S_t): translation p_A - ΔR p_t (3), axis-angle of ΔR = R_A R_t^T (3, rad,
//!   angle in [0, pi]), gripper (1). A_t is the next kept frame's state S_{t+1}, or the
//!   `action_topic`'s target; the functions take it as `next` / `target` either way.
//!
//! Gripper of a relative action: the target's ABSOLUTE width, not a width difference. The
//! gripper is a scalar command, invariant under canonicalization; robomimic's delta-pose action
//! spaces (which the official Canonical Policy relative variant trains on, passing the last
//! dimension through its SE(3) maps unchanged) and Diffusion Policy / DP3 all carry an absolute
//! gripper command next to a delta pose. So a policy never integrates gripper errors.
//!
//! Everything is computed in f64; the `[f32; N]` functions round once at the end. The `_f64`
//! variants and the decoders ([`apply_relative`], [`state_from_absolute`], [`state_from_vector`])
//! are for tests, evaluation and inference.

use serde::{Deserialize, Serialize};

use crate::geometry::{
    GeometryError, Quat, Se3, axis_angle_from_matrix, mat3_mul, mat3_mul_vec, mat3_transpose,
    matrix_from_axis_angle, matrix_from_rot6d, rot6d_from_matrix, vec3_sub,
};

/// Length of `observation.state`.
pub const STATE_DIM: usize = 8;
/// Length of an absolute action.
pub const ABSOLUTE_ACTION_DIM: usize = 10;
/// Length of a relative action.
pub const RELATIVE_ACTION_DIM: usize = 7;

/// Component names (the `names` of the features in `meta/info.json`).
pub const STATE_NAMES: [&str; STATE_DIM] = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper"];
pub const ABSOLUTE_ACTION_NAMES: [&str; ABSOLUTE_ACTION_DIM] = [
    "x", "y", "z", "r00", "r01", "r02", "r10", "r11", "r12", "gripper",
];
pub const RELATIVE_ACTION_NAMES: [&str; RELATIVE_ACTION_DIM] =
    ["dx", "dy", "dz", "rx", "ry", "rz", "gripper"];

/// How `action` is encoded: the pipeline's `[ingest] control` (`"absolute"`, `"relative"`), the
/// dataset's `action` column and the canon stage's mapping of it. The one definition of the
/// action layout: every stage asks this type for the length and the names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ActionKind {
    /// A_t = S_{t+1} (or the action topic's target): position 3, 6D rotation 6, gripper 1.
    Absolute,
    /// ΔA_t = A_t S_t^-1 (world frame, left-multiplied): translation 3, axis-angle 3, gripper 1.
    Relative,
}

impl ActionKind {
    /// Length of the action vector.
    pub const fn dim(self) -> usize {
        match self {
            ActionKind::Absolute => ABSOLUTE_ACTION_DIM,
            ActionKind::Relative => RELATIVE_ACTION_DIM,
        }
    }

    /// Per-dimension names (the `names` of `action` in `meta/info.json`).
    pub fn names(self) -> &'static [&'static str] {
        match self {
            ActionKind::Absolute => &ABSOLUTE_ACTION_NAMES,
            ActionKind::Relative => &RELATIVE_ACTION_NAMES,
        }
    }

    /// The kind whose vectors have length `dim` (the two lengths differ), `None` for others.
    pub fn from_dim(dim: usize) -> Option<ActionKind> {
        [ActionKind::Absolute, ActionKind::Relative]
            .into_iter()
            .find(|k| k.dim() == dim)
    }
}

/// EE state of a frame: pose in the base frame, gripper width (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EeState {
    pub pose: Se3,
    pub gripper: f64,
}

fn to_f32<const N: usize>(v: [f64; N]) -> [f32; N] {
    v.map(|x| x as f32)
}

/// Position 3, quaternion xyzw 4 (canonical: w >= 0), gripper 1.
pub fn state_vector_f64(s: &EeState) -> [f64; STATE_DIM] {
    let p = s.pose.translation;
    let q = Quat::from_matrix(&s.pose.rotation)
        .canonical()
        .to_array_xyzw();
    [p[0], p[1], p[2], q[0], q[1], q[2], q[3], s.gripper]
}

/// [`state_vector_f64`] rounded to f32.
pub fn state_vector(s: &EeState) -> [f32; STATE_DIM] {
    to_f32(state_vector_f64(s))
}

/// Back from a state vector; the quaternion is normalized (an error if zero or non-finite).
pub fn state_from_vector(v: &[f64; STATE_DIM]) -> Result<EeState, GeometryError> {
    let q = Quat::new(v[3], v[4], v[5], v[6]).normalized()?;
    Ok(EeState {
        pose: Se3::from_quat_translation(&q, [v[0], v[1], v[2]]),
        gripper: v[7],
    })
}

/// Position 3, 6D rotation (first two rows) 6, gripper 1.
pub fn absolute_action_f64(target: &EeState) -> [f64; ABSOLUTE_ACTION_DIM] {
    let p = target.pose.translation;
    let r = rot6d_from_matrix(&target.pose.rotation);
    [
        p[0],
        p[1],
        p[2],
        r[0],
        r[1],
        r[2],
        r[3],
        r[4],
        r[5],
        target.gripper,
    ]
}

/// [`absolute_action_f64`] rounded to f32.
pub fn absolute_action(target: &EeState) -> [f32; ABSOLUTE_ACTION_DIM] {
    to_f32(absolute_action_f64(target))
}

/// The target state of an absolute action: the 6D part decoded by Gram–Schmidt (rows b1, b2,
/// b1 x b2), so a network's noisy output still gives a rotation; degenerate halves are an error.
pub fn state_from_absolute(a: &[f64; ABSOLUTE_ACTION_DIM]) -> Result<EeState, GeometryError> {
    let r = matrix_from_rot6d(&[a[3], a[4], a[5], a[6], a[7], a[8]])?;
    Ok(EeState {
        pose: Se3::new(r, [a[0], a[1], a[2]]),
        gripper: a[9],
    })
}

/// ΔA = S_next · S_current^-1 as a transform: (ΔR = R_next R_cur^T, p_next - ΔR p_cur).
pub fn relative_delta(current: &Se3, next: &Se3) -> Se3 {
    let dr = mat3_mul(&next.rotation, &mat3_transpose(&current.rotation));
    let dt = vec3_sub(&next.translation, &mat3_mul_vec(&dr, &current.translation));
    Se3::new(dr, dt)
}

/// Translation of ΔA 3, axis-angle of ΔR 3, the target's gripper width 1 (module docs).
pub fn relative_action_f64(current: &EeState, next: &EeState) -> [f64; RELATIVE_ACTION_DIM] {
    let d = relative_delta(&current.pose, &next.pose);
    let t = d.translation;
    let v = axis_angle_from_matrix(&d.rotation);
    [t[0], t[1], t[2], v[0], v[1], v[2], next.gripper]
}

/// [`relative_action_f64`] rounded to f32.
pub fn relative_action(current: &EeState, next: &EeState) -> [f32; RELATIVE_ACTION_DIM] {
    to_f32(relative_action_f64(current, next))
}

/// The target state of a relative action taken at `current`: S_next = ΔA · S_current, gripper
/// from the action.
pub fn apply_relative(current: &EeState, action: &[f64; RELATIVE_ACTION_DIM]) -> EeState {
    let dr = matrix_from_axis_angle(&[action[3], action[4], action[5]]);
    let delta = Se3::new(dr, [action[0], action[1], action[2]]);
    EeState {
        pose: delta.compose(&current.pose),
        gripper: action[6],
    }
}
