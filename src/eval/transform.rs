//! The random rigid motions of `canopy-eval --transform` (issue 11, "Build" 3) and their action on
//! a clouds dataset's raw rows: points x → G x, state S → G S (position G p, quaternion
//! q_G ⊗ q), absolute action A → G A, relative action ΔA → G ΔA G⁻¹.
//!
//! Each map is written so that G = identity returns its input bit for bit (every product is with
//! an exact 1 or 0, nothing is renormalized), which is what lets a test demand *exactly* the
//! untransformed metrics from the identity transform: any difference is a bug in the transformed
//! path, not rounding.

use serde::{Deserialize, Serialize};

use crate::action::{ActionKind, STATE_DIM};
use crate::canon::CanonicalFrame;
use crate::canon::canonicalize::{
    PoseError, absolute_action_pose, action_to_base, points_to_base, to_base_point,
};
use crate::geometry::sample::{random_planar_se3, random_se3};
use crate::geometry::{Quat, Se3};
use crate::train::seeds::{TAG_EVAL_TRANSFORM, stream, stream_seed};

/// The group the random motions are drawn from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransformGroup {
    /// A rotation about the base z axis (uniform yaw) and a translation.
    So2,
    /// A uniform rotation and a translation.
    Se3,
    /// G = identity: a check of the transformed path, which must give the plain numbers.
    Identity,
}

impl TransformGroup {
    pub fn name(self) -> &'static str {
        match self {
            TransformGroup::So2 => "so2",
            TransformGroup::Se3 => "se3",
            TransformGroup::Identity => "identity",
        }
    }

    /// `so2`, `se3` or `identity`.
    pub fn parse(s: &str) -> Option<TransformGroup> {
        [
            TransformGroup::So2,
            TransformGroup::Se3,
            TransformGroup::Identity,
        ]
        .into_iter()
        .find(|g| g.name() == s)
    }
}

/// A rigid motion G in the forms its maps use.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// G as a frame (the canon maps' `T`: x → R x + m).
    frame: CanonicalFrame,
    /// q_G, the unit quaternion of R (w ≥ 0).
    quat: Quat,
}

impl Rigid {
    pub fn new(g: &Se3) -> Rigid {
        Rigid {
            frame: CanonicalFrame {
                rotation: g.rotation,
                translation: g.translation,
                flags: 0,
            },
            quat: Quat::from_matrix(&g.rotation),
        }
    }

    pub fn se3(&self) -> Se3 {
        self.frame.se3()
    }

    /// G of episode `episode` of dataset `dataset`, repeat `repeat`: stream (seed,
    /// `TAG_EVAL_TRANSFORM`, (dataset, episode, repeat)), translation uniform in the cube of
    /// half-width `max_translation_m`.
    pub fn draw(
        group: TransformGroup,
        max_translation_m: f64,
        seed: u64,
        dataset: usize,
        episode: usize,
        repeat: usize,
    ) -> Rigid {
        let index = stream_seed(
            stream_seed(dataset as u64, TAG_EVAL_TRANSFORM, episode as u64),
            TAG_EVAL_TRANSFORM,
            repeat as u64,
        );
        let mut rng = stream(seed, TAG_EVAL_TRANSFORM, index);
        let g = match group {
            TransformGroup::So2 => random_planar_se3(&mut rng, max_translation_m),
            TransformGroup::Se3 => random_se3(&mut rng, max_translation_m),
            TransformGroup::Identity => Se3::identity(),
        };
        Rigid::new(&g)
    }

    /// G x of a cloud (the canon stage's `points_to_base`).
    pub fn points(&self, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
        points_to_base(&self.frame, points)
    }

    /// G S: position G p, quaternion q_G ⊗ q (not renormalized: the policy and the metrics
    /// normalize it), gripper unchanged.
    pub fn state(&self, state: &[f32]) -> Result<[f32; STATE_DIM], PoseError> {
        let s: [f32; STATE_DIM] = state.try_into().map_err(|_| PoseError::Length {
            what: "state",
            len: state.len(),
            expected: STATE_DIM,
        })?;
        if !s.iter().all(|v| v.is_finite()) {
            return Err(PoseError::NonFinite { what: "state" });
        }
        let p = to_base_point(&self.frame, &[s[0], s[1], s[2]].map(f64::from));
        let q = self
            .quat
            .mul(&Quat::new(
                f64::from(s[3]),
                f64::from(s[4]),
                f64::from(s[5]),
                f64::from(s[6]),
            ))
            .to_array_xyzw();
        Ok([
            p[0] as f32,
            p[1] as f32,
            p[2] as f32,
            q[0] as f32,
            q[1] as f32,
            q[2] as f32,
            q[3] as f32,
            s[7],
        ])
    }

    /// G A (absolute) or G ΔA G⁻¹ (relative; the canon stage's `action_to_base`, exact for the
    /// identity since its translation is 0).
    pub fn action(&self, kind: ActionKind, action: &[f32]) -> Result<Vec<f32>, PoseError> {
        match kind {
            ActionKind::Relative => action_to_base(&self.frame, kind, action),
            ActionKind::Absolute => {
                // The rotation of G A is R_G R_A, whose first two rows (the 6D) are
                // Σ_j R_G[i][j] · row_j(R_A) with rows 1 and 2 as stored and row 3 = b1 × b2
                // of their Gram–Schmidt decoding (`absolute_action_pose`, which also checks
                // the row). The stored rows are not renormalized, so the identity keeps them.
                let b3 = absolute_action_pose(action)?.rotation[2];
                let a = |i: usize| f64::from(action[i]);
                let rows = [[a(3), a(4), a(5)], [a(6), a(7), a(8)], b3];
                let r = &self.frame.rotation;
                let p = to_base_point(&self.frame, &[a(0), a(1), a(2)]);
                let mut out: Vec<f32> = p.iter().map(|v| *v as f32).collect();
                let [m0, m1, m2] = rows;
                for gi in &r[..2] {
                    out.extend(
                        (0..3).map(|k| (gi[0] * m0[k] + gi[1] * m1[k] + gi[2] * m2[k]) as f32),
                    );
                }
                out.push(action[9]);
                Ok(out)
            }
        }
    }
}
