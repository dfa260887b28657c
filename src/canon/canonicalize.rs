//! Clouds, states and actions in a canonical frame T = (R, m) (p_base = R p_cn + m), and back.
//!
//! All arithmetic is f64; stored values (f32) are rounded once at the end.
//!
//! - Points: `x_cn = R^T (x - m)`; back: `x = R x_cn + m`.
//! - State S = (p, q, g) as a pose: `S_cn = T^-1 S`, i.e. `p_cn = R^T (p - m)`,
//!   `R_cn = R^T R_S` stored as a quaternion (x, y, z, w), w >= 0; the gripper width is unchanged.
//! - Absolute action A = (p, 6D rows of R_A, g): `A_cn = T^-1 A` likewise, the rotation decoded
//!   from its 6D form (rows b1, b2, b1 x b2) and stored again as its first two rows.
//! - Relative action ΔA with A_t = ΔA · A_{t-1}, stored by ingest as ΔA = S_{t+1} S_t^-1:
//!   translation `t = p_{t+1} - ΔR p_t`, rotation vector `ω` of `ΔR = R_{t+1} R_t^T`, and the
//!   absolute target gripper width g. `ΔA_cn = T^-1 ΔA T` in closed form:
//!   ```text
//!   ΔR_cn = R^T ΔR R            so  ω_cn = R^T ω   (a rotation vector turns like a vector:
//!                                                    exp([R^T ω]x) = R^T exp([ω]x) R)
//!   t_cn  = R^T (t + ΔR m - m)  (T^-1 ΔA T applied to p: R^T (ΔR (R p + m) + t - m))
//!   g_cn  = g
//!   ```
//!   and it is the delta of the canonical states: `(T^-1 S_{t+1}) (T^-1 S_t)^-1 = T^-1 ΔA T`.
//!   Back: `ω = R ω_cn`, `t = R t_cn + m - ΔR m` with ΔR = exp([ω]x).
//!   (Using `R^T ω` rather than re-extracting the axis-angle of R^T ΔR R keeps the choice of sign
//!   at exactly pi the same in both frames.)

use super::estimator::CanonicalFrame;
use crate::action::{ActionKind, STATE_DIM};
use crate::geometry::{
    GeometryError, Mat3, Quat, Se3, Vec3, gram_schmidt_columns, mat3_mul_vec, mat3_transpose,
    matrix_from_axis_angle, matrix_from_rot6d, rot6d_from_matrix, vec3_add, vec3_sub,
};

/// Why a state or action could not be mapped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("{what}")]
    Geometry {
        what: &'static str,
        #[source]
        source: GeometryError,
    },
    #[error("{what}: length {len}, expected {expected}")]
    Length {
        what: &'static str,
        len: usize,
        expected: usize,
    },
    #[error("{what}: non-finite value")]
    NonFinite { what: &'static str },
}

fn geometry(what: &'static str) -> impl FnOnce(GeometryError) -> PoseError {
    move |source| PoseError::Geometry { what, source }
}

fn check_finite(what: &'static str, v: &[f32]) -> Result<(), PoseError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(PoseError::NonFinite { what })
    }
}

fn vec3_at(v: &[f32], at: usize) -> Vec3 {
    [0, 1, 2].map(|k| v.get(at + k).copied().map_or(f64::NAN, f64::from))
}

impl CanonicalFrame {
    /// T as a rigid transform (canonical -> base).
    pub fn se3(&self) -> Se3 {
        Se3::new(self.rotation, self.translation)
    }

    /// The frame stored in a dataset row (`canonical.rotation` row-major, `canonical.translation`).
    /// The f32 rotation is re-orthonormalized by Gram–Schmidt on its first two columns, which
    /// returns an exact rotation unchanged up to rounding.
    pub fn from_stored(
        rotation: &[f32; 9],
        translation: &[f32; 3],
        flags: u8,
    ) -> Result<CanonicalFrame, PoseError> {
        check_finite("canonical.rotation", rotation)?;
        check_finite("canonical.translation", translation)?;
        let r = |i: usize| f64::from(rotation[i]);
        let rotation = gram_schmidt_columns([r(0), r(3), r(6)], [r(1), r(4), r(7)])
            .map_err(geometry("canonical.rotation"))?;
        Ok(CanonicalFrame {
            rotation,
            translation: translation.map(f64::from),
            flags,
        })
    }

    /// `canonical.rotation` (row-major f32) and `canonical.translation`.
    pub fn to_stored(&self) -> ([f32; 9], [f32; 3]) {
        let r = &self.rotation;
        let mut out = [0f32; 9];
        for (i, o) in out.iter_mut().enumerate() {
            *o = r[i / 3][i % 3] as f32;
        }
        (out, self.translation.map(|v| v as f32))
    }
}

/// `R^T (x - m)` of a point (f64).
#[inline]
pub fn to_canonical_point(frame: &CanonicalFrame, x: &Vec3) -> Vec3 {
    let r = &frame.rotation;
    let d = vec3_sub(x, &frame.translation);
    [
        r[0][0] * d[0] + r[1][0] * d[1] + r[2][0] * d[2],
        r[0][1] * d[0] + r[1][1] * d[1] + r[2][1] * d[2],
        r[0][2] * d[0] + r[1][2] * d[1] + r[2][2] * d[2],
    ]
}

/// `R x + m` of a point (f64).
#[inline]
pub fn to_base_point(frame: &CanonicalFrame, x: &Vec3) -> Vec3 {
    vec3_add(&mat3_mul_vec(&frame.rotation, x), &frame.translation)
}

/// The canonical cloud, appended to `out` (f64 math, f32 out).
pub fn canonical_points_into(frame: &CanonicalFrame, points: &[[f32; 3]], out: &mut Vec<[f32; 3]>) {
    out.extend(
        points
            .iter()
            .map(|p| to_canonical_point(frame, &p.map(f64::from)).map(|v| v as f32)),
    );
}

/// The canonical cloud `R^T (x - m)`.
pub fn canonical_points(frame: &CanonicalFrame, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
    let mut out = Vec::with_capacity(points.len());
    canonical_points_into(frame, points, &mut out);
    out
}

/// The base-frame cloud `R x_cn + m` of a canonical cloud.
pub fn points_to_base(frame: &CanonicalFrame, canonical: &[[f32; 3]]) -> Vec<[f32; 3]> {
    canonical
        .iter()
        .map(|p| to_base_point(frame, &p.map(f64::from)).map(|v| v as f32))
        .collect()
}

/// `T^-1 P` of a pose.
pub fn pose_to_canonical(frame: &CanonicalFrame, pose: &Se3) -> Se3 {
    frame.se3().inverse().compose(pose)
}

/// `T P` of a canonical pose.
pub fn pose_to_base(frame: &CanonicalFrame, pose: &Se3) -> Se3 {
    frame.se3().compose(pose)
}

/// The pose of a state vector (position, quaternion xyzw normalized).
pub fn state_pose(state: &[f32]) -> Result<Se3, PoseError> {
    if state.len() != STATE_DIM {
        return Err(PoseError::Length {
            what: "state",
            len: state.len(),
            expected: STATE_DIM,
        });
    }
    check_finite("state", state)?;
    let q =
        Quat::from_array_xyzw([3, 4, 5, 6].map(|i| state.get(i).copied().map_or(0.0, f64::from)))
            .normalized()
            .map_err(geometry("state quaternion"))?;
    Ok(Se3::from_quat_translation(&q, vec3_at(state, 0)))
}

/// A state vector from a pose and a gripper width (quaternion with w >= 0).
pub fn state_from_pose(pose: &Se3, gripper: f32) -> [f32; STATE_DIM] {
    let q = Quat::from_matrix(&pose.rotation).to_array_xyzw();
    let p = pose.translation;
    [
        p[0] as f32,
        p[1] as f32,
        p[2] as f32,
        q[0] as f32,
        q[1] as f32,
        q[2] as f32,
        q[3] as f32,
        gripper,
    ]
}

fn gripper_of(v: &[f32], at: usize) -> f32 {
    v.get(at).copied().unwrap_or(f32::NAN)
}

/// `S_cn = T^-1 S` (gripper unchanged).
pub fn canonical_state(
    frame: &CanonicalFrame,
    state: &[f32],
) -> Result<[f32; STATE_DIM], PoseError> {
    let s = state_pose(state)?;
    Ok(state_from_pose(
        &pose_to_canonical(frame, &s),
        gripper_of(state, 7),
    ))
}

/// `S = T S_cn` (gripper unchanged).
pub fn state_to_base(
    frame: &CanonicalFrame,
    state_cn: &[f32],
) -> Result<[f32; STATE_DIM], PoseError> {
    let s = state_pose(state_cn)?;
    Ok(state_from_pose(
        &pose_to_base(frame, &s),
        gripper_of(state_cn, 7),
    ))
}

/// The pose of an absolute action (position, 6D rotation rows decoded by Gram–Schmidt).
pub fn absolute_action_pose(action: &[f32]) -> Result<Se3, PoseError> {
    check_len("absolute action", action, ActionKind::Absolute)?;
    let r6: [f64; 6] =
        [3, 4, 5, 6, 7, 8].map(|i| action.get(i).copied().map_or(f64::NAN, f64::from));
    let r = matrix_from_rot6d(&r6).map_err(geometry("absolute action 6D rotation"))?;
    Ok(Se3::new(r, vec3_at(action, 0)))
}

/// An absolute action vector from a pose and a gripper width.
pub fn absolute_action_from_pose(pose: &Se3, gripper: f32) -> Vec<f32> {
    let mut v: Vec<f32> = pose.translation.iter().map(|x| *x as f32).collect();
    v.extend(rot6d_from_matrix(&pose.rotation).iter().map(|x| *x as f32));
    v.push(gripper);
    v
}

/// A relative action as (ΔR, t, ω).
fn relative_parts(action: &[f32]) -> Result<(Mat3, Vec3, Vec3), PoseError> {
    check_len("relative action", action, ActionKind::Relative)?;
    let t = vec3_at(action, 0);
    let w = vec3_at(action, 3);
    Ok((matrix_from_axis_angle(&w), t, w))
}

/// A relative action as the transform ΔA (rotation exp([ω]x), translation t).
pub fn relative_action_pose(action: &[f32]) -> Result<Se3, PoseError> {
    let (dr, t, _) = relative_parts(action)?;
    Ok(Se3::new(dr, t))
}

fn check_len(what: &'static str, v: &[f32], kind: ActionKind) -> Result<(), PoseError> {
    if v.len() != kind.dim() {
        return Err(PoseError::Length {
            what,
            len: v.len(),
            expected: kind.dim(),
        });
    }
    check_finite(what, v)
}

/// The closed form `ΔA_cn = T^-1 ΔA T` of a relative action: (t_cn, ω_cn).
pub fn relative_to_canonical(frame: &CanonicalFrame, t: &Vec3, w: &Vec3) -> (Vec3, Vec3) {
    let rt = mat3_transpose(&frame.rotation);
    let m = &frame.translation;
    let dr = matrix_from_axis_angle(w);
    let inner = vec3_sub(&vec3_add(t, &mat3_mul_vec(&dr, m)), m);
    (mat3_mul_vec(&rt, &inner), mat3_mul_vec(&rt, w))
}

/// The inverse of [`relative_to_canonical`]: `ΔA = T ΔA_cn T^-1` as (t, ω).
pub fn relative_to_base(frame: &CanonicalFrame, t_cn: &Vec3, w_cn: &Vec3) -> (Vec3, Vec3) {
    let r = &frame.rotation;
    let m = &frame.translation;
    let w = mat3_mul_vec(r, w_cn);
    let dr = matrix_from_axis_angle(&w);
    let t = vec3_sub(&vec3_add(&mat3_mul_vec(r, t_cn), m), &mat3_mul_vec(&dr, m));
    (t, w)
}

fn relative_vec(t: &Vec3, w: &Vec3, gripper: f32) -> Vec<f32> {
    let mut v: Vec<f32> = t.iter().chain(w).map(|x| *x as f32).collect();
    v.push(gripper);
    v
}

/// The canonical action of row t in frame T_t: `T^-1 A` (absolute) or `T^-1 ΔA T` (relative).
pub fn canonical_action(
    frame: &CanonicalFrame,
    kind: ActionKind,
    action: &[f32],
) -> Result<Vec<f32>, PoseError> {
    match kind {
        ActionKind::Absolute => {
            let a = absolute_action_pose(action)?;
            Ok(absolute_action_from_pose(
                &pose_to_canonical(frame, &a),
                gripper_of(action, 9),
            ))
        }
        ActionKind::Relative => {
            let (_, t, w) = relative_parts(action)?;
            let (tc, wc) = relative_to_canonical(frame, &t, &w);
            Ok(relative_vec(&tc, &wc, gripper_of(action, 6)))
        }
    }
}

/// The base-frame action of a canonical one (the policy's output mapped back for execution).
pub fn action_to_base(
    frame: &CanonicalFrame,
    kind: ActionKind,
    action_cn: &[f32],
) -> Result<Vec<f32>, PoseError> {
    match kind {
        ActionKind::Absolute => {
            let a = absolute_action_pose(action_cn)?;
            Ok(absolute_action_from_pose(
                &pose_to_base(frame, &a),
                gripper_of(action_cn, 9),
            ))
        }
        ActionKind::Relative => {
            let (_, t, w) = relative_parts(action_cn)?;
            let (tb, wb) = relative_to_base(frame, &t, &w);
            Ok(relative_vec(&tb, &wb, gripper_of(action_cn, 6)))
        }
    }
}

/// ΔR of a stored relative action (for tests and eval).
pub fn relative_rotation(action: &[f32]) -> Result<Mat3, PoseError> {
    relative_parts(action).map(|(dr, _, _)| dr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{identity, rz};

    #[test]
    fn points_state_and_action_by_hand() {
        // T: 90 degrees about z, then +1 in x.
        let f = CanonicalFrame {
            rotation: rz(std::f64::consts::FRAC_PI_2),
            translation: [1.0, 0.0, 0.0],
            flags: 0,
        };
        // Base (1, 2, 0) is 2 along the frame's +x (= base +y).
        let c = canonical_points(&f, &[[1.0, 2.0, 0.0]]);
        assert!(
            (c[0][0] - 2.0).abs() < 1e-7 && c[0][1].abs() < 1e-7,
            "{c:?}"
        );
        // A state with the frame's orientation is the identity in the frame.
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let st = canonical_state(&f, &[1.0, 0.0, 0.5, 0.0, 0.0, s, s, 0.04]).unwrap();
        let want = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0, 0.04];
        for (a, b) in st.iter().zip(want) {
            assert!((a - b).abs() < 1e-7, "{st:?}");
        }
        // A pure translation delta (ΔR = I) only turns: t_cn = R^T t.
        let a = canonical_action(
            &f,
            ActionKind::Relative,
            &[0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.02],
        )
        .unwrap();
        assert!(
            (a[0] - 0.1).abs() < 1e-7 && a[1].abs() < 1e-7 && a[6] == 0.02,
            "{a:?}"
        );
        // The identity frame changes nothing.
        let id = CanonicalFrame {
            rotation: identity(),
            translation: [0.0; 3],
            flags: 0,
        };
        let abs = [0.3, -0.2, 0.1, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.07];
        assert_eq!(
            canonical_action(&id, ActionKind::Absolute, &abs).unwrap(),
            abs.to_vec()
        );
    }

    #[test]
    fn bad_vectors_are_errors() {
        let f = CanonicalFrame {
            rotation: identity(),
            translation: [0.0; 3],
            flags: 0,
        };
        assert!(matches!(
            canonical_state(&f, &[0.0; 7]),
            Err(PoseError::Length { .. })
        ));
        assert!(matches!(
            canonical_state(&f, &[0.0; 8]),
            Err(PoseError::Geometry { .. })
        ));
        assert!(matches!(
            canonical_action(
                &f,
                ActionKind::Relative,
                &[0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]
            ),
            Err(PoseError::NonFinite { .. })
        ));
        assert!(matches!(
            canonical_action(&f, ActionKind::Absolute, &[0.0; 10]),
            Err(PoseError::Geometry { .. })
        ));
        assert!(CanonicalFrame::from_stored(&[0.0; 9], &[0.0; 3], 0).is_err());
    }
}
