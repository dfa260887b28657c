//! `rotation = "learned"` (issue 10 "Model", third bullet; official `canonical_extractor.py`
//! 117-150): the frame T = (R, c) of each window is estimated inside the network from its last
//! observation step's raw (base-frame) cloud — c its mean, R the VN estimator of the decentred
//! cloud ([`learned_frame`]; `so2`: its rotation about z) — and everything the U-Net sees is
//! expressed in T and then normalized, so the diffusion (noise, denoising, loss) runs in T and
//! only the final sample is mapped back (on the host: `canon::canonicalize::action_to_base` with
//! the frame of [`LearnedFrame::to_host`]). Gradients reach the VN through the canonicalized
//! observations AND targets.
//!
//! Every observation step is expressed in the last step's T (the official learned extractor
//! computes one frame per window and applies it to all steps, 140-146): `obs_frame` plays no
//! part here.
//!
//! Ground truth enters T through rotation matrices decoded on the host (never by rotating a 6D
//! vector or a quaternion):
//! - points: `Rᵀ (x − c)` per observation step;
//! - state: position `Rᵀ (p − c)`; rotation `Rᵀ R_S` as a quaternion xyzw with w >= 0
//!   ([`matrix_to_quaternion`]); gripper as given (normalized on the host);
//! - absolute action: position `Rᵀ (p − c)`; 6D = the first two ROWS of `Rᵀ R_A` (pytorch3d's
//!   `matrix_to_rotation_6d`, `geometry::rot6d`); gripper;
//! - relative action: `ω' = Rᵀ ω` (a rotation vector turns like a vector), `t' = Rᵀ (t + ΔR c −
//!   c)` (`T⁻¹ ΔA T`, `canon/canonicalize.rs` module docs); gripper.
//!
//! Then the isotropic normalization ([`IsotropicScales`]: one factor per 3-D quantity, no
//! offset, so it commutes with R): the network's inputs and targets are exactly what the
//! precomputed path feeds [`PolicyNet::condition`] / [`PolicyNet::loss`] /
//! [`PolicyNet::sample`], which are shared.

use burn::tensor::{DType, Device, Int, Tensor, TensorData};

use super::ModelError;
use super::policy_net::{ObsShape, Observation, PolicyNet, learned_frame, points_to_frame};
use super::tensors::read_f64;
use crate::action::ActionKind;

/// Below this, a Shepperd candidate's `1 + …` is clamped before its square root: the candidates
/// not selected stay finite (their weight is 0, and 0 · NaN would be NaN); the selected one's is
/// >= 1 for a rotation, so it is never clamped.
const SHEPPERD_CLAMP: f64 = 1e-6;

/// The isotropic normalization of the 3-D quantities: `y = v · factor` (factor = 1 / s, s the
/// fitted max |v| of that quantity; `train::normalize::NormMode::Isotropic`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IsotropicScales {
    /// Points (decentred cloud).
    pub points: f32,
    /// State position.
    pub state_position: f32,
    /// Absolute action position, or relative action translation.
    pub action_position: f32,
    /// Relative action rotation vector (1 for absolute actions: unused).
    pub action_rotvec: f32,
}

/// The raw observations of B windows, row-major on the host (the trainer's learned batch, or
/// `Policy::predict`'s last observations).
#[derive(Debug, Clone, PartialEq)]
pub struct RawObservation {
    pub batch: usize,
    pub n_obs: usize,
    pub n_points: usize,
    pub q: usize,
    /// B·To·N·3, base frame (metres).
    pub points: Vec<f32>,
    /// B·To·N·q, each point's neighbours nearest first (the stored / canon-stage kNN).
    pub neighbors: Vec<i64>,
    /// B·To·3, base frame.
    pub state_position: Vec<f32>,
    /// B·To·9, R_S row-major (from the state quaternion, on the host).
    pub state_rotation: Vec<f32>,
    /// B·To, normalized.
    pub state_gripper: Vec<f32>,
}

/// The raw action chunks of B windows (base frame), row-major on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTargets {
    pub horizon: usize,
    pub kind: ActionKind,
    /// B·H·3: absolute position p, or relative translation t.
    pub position: Vec<f32>,
    /// B·H·9 row-major: absolute R_A (Gram–Schmidt of the stored 6D), or relative ΔR = exp([ω]×).
    pub rotation: Vec<f32>,
    /// B·H·3 relative rotation vectors ω (empty for absolute actions).
    pub rotvec: Vec<f32>,
    /// B·H, normalized.
    pub gripper: Vec<f32>,
}

/// [`RawObservation`] as tensors.
#[derive(Debug, Clone)]
pub struct LearnedObservation {
    /// `[B, To, N, 3]`.
    pub points: Tensor<4>,
    /// `[B, To, N, q]`.
    pub neighbors: Tensor<4, Int>,
    /// `[B, To, 3]`.
    pub state_position: Tensor<3>,
    /// `[B, To, 3, 3]`.
    pub state_rotation: Tensor<4>,
    /// `[B, To, 1]`.
    pub state_gripper: Tensor<3>,
}

/// [`RawTargets`] as tensors.
#[derive(Debug, Clone)]
pub struct LearnedTargets {
    pub kind: ActionKind,
    /// `[B, H, 3]`: absolute position p, or relative translation t.
    pub position: Tensor<3>,
    /// `[B, H, 3, 3]`: absolute R_A, or relative ΔR.
    pub rotation: Tensor<4>,
    /// `[B, H, 3]` relative ω (`None` for absolute actions).
    pub rotvec: Option<Tensor<3>>,
    /// `[B, H, 1]`.
    pub gripper: Tensor<3>,
}

/// One window's frame on the host: R (rows of the matrix whose columns are the frame's axes) and c.
pub type HostFrame = ([[f64; 3]; 3], [f64; 3]);

/// The frame of each window: `rotation` `[B, 3, 3]` (columns = the frame's axes, p_base =
/// R p + c), `center` `[B, 1, 3]`.
#[derive(Debug, Clone)]
pub struct LearnedFrame {
    pub rotation: Tensor<3>,
    pub center: Tensor<3>,
}

impl LearnedFrame {
    /// Per window `(R` row-major as rows, `c)` in f64, for `CanonicalFrame { rotation, translation:
    /// c, flags: 0 }` and `action_to_base` on the host.
    pub fn to_host(&self) -> Result<Vec<HostFrame>, ModelError> {
        let r = read_f64(self.rotation.clone())?;
        let c = read_f64(self.center.clone())?;
        Ok(r.chunks_exact(9)
            .zip(c.chunks_exact(3))
            .map(|(r, c)| {
                (
                    [[r[0], r[1], r[2]], [r[3], r[4], r[5]], [r[6], r[7], r[8]]],
                    [c[0], c[1], c[2]],
                )
            })
            .collect())
    }
}

fn check(what: &'static str, len: usize, dims: &[usize]) -> Result<(), ModelError> {
    let want: usize = dims.iter().product();
    if len != want || want == 0 {
        return Err(ModelError::Shape {
            what,
            expected: format!("{dims:?} = {want} values (all sizes >= 1)"),
            got: vec![len],
        });
    }
    Ok(())
}

fn tensor<const D: usize>(v: &[f32], shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), (device, DType::F32))
}

impl RawObservation {
    /// The tensors, shapes and neighbour indices checked (as [`Observation::from_host`]).
    pub fn tensors(&self, device: &Device) -> Result<LearnedObservation, ModelError> {
        let (b, to) = (self.batch, self.n_obs);
        let shape = ObsShape {
            batch: b,
            n_obs: to,
            n_points: self.n_points,
            q: self.q,
            state_dim: 1,
        };
        // The gripper stands in for a 1-D state: points, neighbours (checked) and gripper.
        let o = Observation::from_host(
            shape,
            &self.points,
            &self.neighbors,
            &self.state_gripper,
            device,
        )?;
        check(
            "raw observation state position",
            self.state_position.len(),
            &[b, to, 3],
        )?;
        check(
            "raw observation state rotation",
            self.state_rotation.len(),
            &[b, to, 3, 3],
        )?;
        Ok(LearnedObservation {
            points: o.points,
            neighbors: o.neighbors,
            state_position: tensor(&self.state_position, [b, to, 3], device),
            state_rotation: tensor(&self.state_rotation, [b, to, 3, 3], device),
            state_gripper: o.state,
        })
    }
}

impl RawTargets {
    /// The tensors of `batch` windows.
    pub fn tensors(&self, batch: usize, device: &Device) -> Result<LearnedTargets, ModelError> {
        let (b, h) = (batch, self.horizon);
        check("raw target position", self.position.len(), &[b, h, 3])?;
        check("raw target rotation", self.rotation.len(), &[b, h, 3, 3])?;
        check("raw target gripper", self.gripper.len(), &[b, h])?;
        let position = tensor(&self.position, [b, h, 3], device);
        let rotation = tensor(&self.rotation, [b, h, 3, 3], device);
        let gripper = tensor(&self.gripper, [b, h, 1], device);
        let rotvec = match self.kind {
            ActionKind::Absolute => None,
            ActionKind::Relative => {
                check("raw target rotation vector", self.rotvec.len(), &[b, h, 3])?;
                Some(tensor(&self.rotvec, [b, h, 3], device))
            }
        };
        Ok(LearnedTargets {
            kind: self.kind,
            position,
            rotation,
            rotvec,
            gripper,
        })
    }
}

/// `Rᵀ M` per window and row: `R` `[B, 3, 3]`, `M` `[B, K, 3, 3]`.
fn rotate_into(rotation: &Tensor<3>, m: Tensor<4>) -> Tensor<4> {
    let k = m.dims()[1];
    let rt: Tensor<4> = rotation.clone().swap_dims(1, 2).unsqueeze_dim(1);
    rt.repeat_dim(1, k).matmul(m)
}

impl PolicyNet {
    /// `rotation = "learned"`: the frame of each window (the VN on its last observation cloud,
    /// reduced to z with `so2`) and the network's inputs expressed in it and normalized by
    /// `scales`: the [`Observation`] (points `[B, To, N, 3]`, state `[B, To, 8]` = position,
    /// quaternion xyzw, gripper), the target chunk `[B, H, A]` when `targets` are given, and the
    /// frame. Differentiable end to end (the VN receives gradients through both).
    pub fn learned_inputs(
        &self,
        raw: &LearnedObservation,
        targets: Option<&LearnedTargets>,
        scales: &IsotropicScales,
        so2: bool,
    ) -> Result<(Observation, Option<Tensor<3>>, LearnedFrame), ModelError> {
        let vn = self.vn.as_ref().ok_or_else(|| {
            ModelError::Config(
                "learned_inputs: the network has no VN estimator (rotation = \"precomputed\")"
                    .into(),
            )
        })?;
        let [b, to, n, three] = raw.points.dims();
        let q = raw.neighbors.dims()[3];
        if to == 0 || three != 3 {
            return Err(ModelError::Shape {
                what: "raw observation points",
                expected: "[B, To >= 1, N, 3]".into(),
                got: vec![b, to, n, three],
            });
        }
        let last = to - 1;
        let cloud = raw
            .points
            .clone()
            .slice([0..b, last..to, 0..n, 0..3])
            .reshape([b, n, 3]);
        let nbrs = raw
            .neighbors
            .clone()
            .slice([0..b, last..to, 0..n, 0..q])
            .reshape([b, n, q]);
        let (rotation, center) = learned_frame(vn, cloud, nbrs, so2)?;

        let points = points_to_frame(
            raw.points.clone().reshape([b, to * n, 3]),
            rotation.clone(),
            center.clone(),
        )
        .mul_scalar(scales.points)
        .reshape([b, to, n, 3]);
        let position =
            points_to_frame(raw.state_position.clone(), rotation.clone(), center.clone())
                .mul_scalar(scales.state_position);
        let rs = rotate_into(&rotation, raw.state_rotation.clone()).reshape([b * to, 3, 3]);
        let quat = matrix_to_quaternion(rs)?.reshape([b, to, 4]);
        let state = Tensor::cat(vec![position, quat, raw.state_gripper.clone()], 2);

        let target = match targets {
            None => None,
            Some(tg) => Some(targets_to_frame(tg, &rotation, &center, scales)?),
        };
        let obs = Observation {
            points,
            neighbors: raw.neighbors.clone(),
            state,
        };
        Ok((obs, target, LearnedFrame { rotation, center }))
    }
}

/// A target chunk `[B, H, A]` in the frame (R, c), normalized (module docs).
fn targets_to_frame(
    tg: &LearnedTargets,
    rotation: &Tensor<3>,
    center: &Tensor<3>,
    scales: &IsotropicScales,
) -> Result<Tensor<3>, ModelError> {
    let [b, h, _] = tg.position.dims();
    match (tg.kind, &tg.rotvec) {
        (ActionKind::Absolute, _) => {
            let p = points_to_frame(tg.position.clone(), rotation.clone(), center.clone())
                .mul_scalar(scales.action_position);
            // The first two rows of Rᵀ R_A, row-major: [M00, M01, M02, M10, M11, M12].
            let six = rotate_into(rotation, tg.rotation.clone())
                .slice([0..b, 0..h, 0..2, 0..3])
                .reshape([b, h, 6]);
            Ok(Tensor::cat(vec![p, six, tg.gripper.clone()], 2))
        }
        (ActionKind::Relative, Some(rotvec)) => {
            // ΔR c per row: Σ_j ΔR_ij c_j; then t' = Rᵀ (t + ΔR c − c).
            let drc: Tensor<3> = (tg.rotation.clone() * center.clone().reshape([b, 1, 1, 3]))
                .sum_dim(3)
                .reshape([b, h, 3]);
            let t = points_to_frame(tg.position.clone() + drc, rotation.clone(), center.clone())
                .mul_scalar(scales.action_position);
            // Rᵀ ω as a row: ωᵀ R.
            let w = rotvec
                .clone()
                .matmul(rotation.clone())
                .mul_scalar(scales.action_rotvec);
            Ok(Tensor::cat(vec![t, w, tg.gripper.clone()], 2))
        }
        (ActionKind::Relative, None) => Err(ModelError::Config(
            "learned targets: a relative chunk without its rotation vectors".into(),
        )),
    }
}

/// Shepperd's branch (0: w, 1: x, 2: y, 3: z — `geometry::Quat::from_matrix`'s rule and tie
/// order) and the sign that makes the quaternion canonical (`Quat::canonical`: w >= 0, at
/// w == 0 the first non-zero of x, y, z positive). `m` holds the tensor's values exactly (f32 or
/// f64), so the signs of the sums and differences below (exact in sign when rounded) are those
/// of the in-graph candidates.
fn branch_and_sign(m: &[f64]) -> (usize, f64) {
    let t = m[0] + m[4] + m[8];
    let branch = if t >= m[0] && t >= m[4] && t >= m[8] {
        0
    } else if m[0] >= m[4] && m[0] >= m[8] {
        1
    } else if m[4] >= m[8] {
        2
    } else {
        3
    };
    // The selected candidate's components before the division by s > 0, in the order
    // (w, x, y), the branch's own component being s / 4 > 0.
    let (w, x, y) = match branch {
        1 => (m[7] - m[5], 1.0, 0.0),
        2 => (m[2] - m[6], m[1] + m[3], 1.0),
        3 => (m[3] - m[1], m[2] + m[6], m[5] + m[7]),
        _ => (1.0, 0.0, 0.0),
    };
    let first = [w, x, y].into_iter().find(|c| *c != 0.0).unwrap_or(1.0);
    (branch, if first < 0.0 { -1.0 } else { 1.0 })
}

/// The unit quaternions xyzw `[K, 4]` (w >= 0) of rotation matrices `[K, 3, 3]`, in the graph:
/// Shepperd's four candidates (the square root taken of the largest of 1 + trace and the
/// three `1 + 2 m_ii − trace`), the candidate selected with a one-hot weight chosen on the
/// detached values (read back), normalized, and the sign standardized with a detached sign —
/// `geometry::Quat::from_matrix(..).canonical()` computed differentiably.
pub fn matrix_to_quaternion(m: Tensor<3>) -> Result<Tensor<2>, ModelError> {
    let [k, r, c] = m.dims();
    if r != 3 || c != 3 {
        return Err(ModelError::Shape {
            what: "rotation matrices",
            expected: "[K, 3, 3]".into(),
            got: vec![k, r, c],
        });
    }
    let host = read_f64(m.clone())?;
    let mut weights = vec![0f64; k * 4];
    for (i, row) in host.chunks_exact(9).enumerate() {
        let (branch, sign) = branch_and_sign(row);
        weights[i * 4 + branch] = sign;
    }
    let device = m.device();
    let flat = m.reshape([k, 9]);
    let e = |i: usize| flat.clone().slice([0..k, i..i + 1]);
    let [m00, m01, m02, m10, m11, m12, m20, m21, m22] = std::array::from_fn(e);
    let root = |x: Tensor<2>| {
        x.add_scalar(1.0)
            .clamp_min(SHEPPERD_CLAMP)
            .sqrt()
            .mul_scalar(2.0)
    };
    let sw = root(m00.clone() + m11.clone() + m22.clone());
    let sx = root(m00.clone() - m11.clone() - m22.clone());
    let sy = root(m11.clone() - m00.clone() - m22.clone());
    let sz = root(m22 - m00 - m11);
    let (a21, a02, a10) = (
        m21.clone() - m12.clone(),
        m02.clone() - m20.clone(),
        m10.clone() - m01.clone(),
    );
    let (p01, p02, p12) = (m01 + m10, m02 + m20, m12 + m21);
    let quarter = |s: &Tensor<2>| s.clone().mul_scalar(0.25);
    let candidates = [
        vec![
            a21.clone() / sw.clone(),
            a02.clone() / sw.clone(),
            a10.clone() / sw.clone(),
            quarter(&sw),
        ],
        vec![
            quarter(&sx),
            p01.clone() / sx.clone(),
            p02.clone() / sx.clone(),
            a21 / sx.clone(),
        ],
        vec![
            p01 / sy.clone(),
            quarter(&sy),
            p12.clone() / sy.clone(),
            a02 / sy.clone(),
        ],
        vec![p02 / sz.clone(), p12 / sz.clone(), quarter(&sz), a10 / sz],
    ];
    let weights: Tensor<2> =
        Tensor::from_data(TensorData::new(weights, [k, 4]), (&device, flat.dtype()));
    let mut q: Option<Tensor<2>> = None;
    for (j, cand) in candidates.into_iter().enumerate() {
        let term = Tensor::cat(cand, 1) * weights.clone().slice([0..k, j..j + 1]);
        q = Some(match q {
            None => term,
            Some(acc) => acc + term,
        });
    }
    let q = q.ok_or_else(|| ModelError::Config("no Shepperd candidates".into()))?;
    let norm = q.clone().square().sum_dim(1).sqrt();
    Ok(q / norm)
}
