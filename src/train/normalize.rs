//! The min-max normalizer (issue 10 "Build" 2): per dimension to [-1, 1], fitted on the training
//! split's window rows *as the model sees them* (after the re-expression of
//! [`super::windows::window_rows`]), so it is applied after canonicalization.
//!
//! The rule is Diffusion Policy's `limits` mode (official
//! `diffusion_policy/model/common/normalizer.py`, `_fit`, output range [-1, 1], `range_eps`
//! 1e-4): scale = 2 / (max - min), offset = -1 - scale·min; a dimension whose range is below
//! `range_eps` keeps scale 1 and is shifted so its minimum maps to the middle of the output
//! range, 0 (`offset[ignore_dim] = (output_max + output_min) / 2 - input_min`).
//! Fields: `points` (3: every point of every observation row), `state` (8: every observation
//! row), `action` (A: the rows with mask 1 only). Saved as `stats.json` (serde JSON).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::data::TrainData;
use super::error::TrainError;
use super::run_info::{read_json, write_json};
use super::windows::{Window, WindowSpec, window_rows};
use crate::action::{ActionKind, STATE_DIM};
use crate::geometry::matrix_from_axis_angle;
use crate::model::learned::IsotropicScales;

/// Dimensions whose range is below this are shifted, not scaled (Diffusion Policy's `range_eps`).
pub const RANGE_EPS: f64 = 1e-4;

/// y = x·scale + offset per dimension (the dimension is the index modulo `scale.len()`), with
/// the fitted extremes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Affine {
    pub scale: Vec<f32>,
    pub offset: Vec<f32>,
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

impl Affine {
    /// The map of the extremes `min`, `max` (equal lengths).
    pub fn from_limits(min: &[f32], max: &[f32]) -> Affine {
        let (scale, offset) = min
            .iter()
            .zip(max)
            .map(|(lo, hi)| {
                let (lo, hi) = (f64::from(*lo), f64::from(*hi));
                if hi - lo < RANGE_EPS {
                    (1.0, -lo as f32)
                } else {
                    let s = 2.0 / (hi - lo);
                    (s as f32, (-1.0 - s * lo) as f32)
                }
            })
            .unzip();
        Affine {
            scale,
            offset,
            min: min.to_vec(),
            max: max.to_vec(),
        }
    }

    pub fn dims(&self) -> usize {
        self.scale.len()
    }

    /// Normalizes `x` in place (x laid out as rows of `dims()` values).
    pub fn apply(&self, x: &mut [f32]) {
        let d = self.dims().max(1);
        for row in x.chunks_mut(d) {
            for ((v, s), o) in row.iter_mut().zip(&self.scale).zip(&self.offset) {
                *v = v.mul_add(*s, *o);
            }
        }
    }

    /// The inverse of [`Affine::apply`], in place.
    pub fn unapply(&self, y: &mut [f32]) {
        let d = self.dims().max(1);
        for row in y.chunks_mut(d) {
            for ((v, s), o) in row.iter_mut().zip(&self.scale).zip(&self.offset) {
                *v = (*v - *o) / *s;
            }
        }
    }
}

/// How the 3-D fields are scaled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NormMode {
    /// Every dimension on its own (the official rule).
    PerDim,
    /// `rotation = "learned"`: one scale per 3-D quantity, no offset ([`Normalizer::fit_isotropic`]).
    Isotropic,
}

/// The three fields' maps (`stats.json`). In [`NormMode::Isotropic`] the maps are the same
/// `Affine`s: a 3-D quantity's dimensions share scale 1 / s and offset 0 (min −s, max s), the
/// quaternion and 6D components keep scale 1 and offset 0 (min −1, max 1), the gripper is
/// min-max as in [`NormMode::PerDim`]; so `apply` / `unapply` of an action row are unchanged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mode: NormMode,
    pub points: Affine,
    pub state: Affine,
    pub action: Affine,
}

/// Isotropic scales below this are refused (a quantity that never moves from c).
pub const ISOTROPIC_MIN_SCALE: f64 = 1e-9;

/// The mean of a flat cloud (x, y, z, x, ...), f64.
pub fn cloud_mean(points: &[f32]) -> [f64; 3] {
    let mut sum = [0f64; 3];
    let mut count = 0usize;
    for p in points.chunks_exact(3) {
        for (s, v) in sum.iter_mut().zip(p) {
            *s += f64::from(*v);
        }
        count += 1;
    }
    sum.map(|s| s / count.max(1) as f64)
}

/// An isotropic `Affine` built block by block.
#[derive(Default)]
struct Iso(Affine);

impl Iso {
    /// `dims` dimensions of factor `f` = 1 / s, offset 0, range [−s, s].
    fn push(&mut self, dims: usize, (f, s): (f32, f32)) {
        for _ in 0..dims {
            self.0.scale.push(f);
            self.0.offset.push(0.0);
            self.0.min.push(-s);
            self.0.max.push(s);
        }
    }

    fn gripper(&mut self, g: &Affine) {
        self.0.scale.extend_from_slice(&g.scale);
        self.0.offset.extend_from_slice(&g.offset);
        self.0.min.extend_from_slice(&g.min);
        self.0.max.extend_from_slice(&g.max);
    }
}

/// Running per-dimension extremes.
struct Limits {
    min: Vec<f32>,
    max: Vec<f32>,
    seen: bool,
}

impl Limits {
    fn new(d: usize) -> Limits {
        Limits {
            min: vec![f32::INFINITY; d],
            max: vec![f32::NEG_INFINITY; d],
            seen: false,
        }
    }

    fn add(&mut self, row: &[f32]) {
        self.seen = true;
        for ((v, lo), hi) in row.iter().zip(&mut self.min).zip(&mut self.max) {
            *lo = lo.min(*v);
            *hi = hi.max(*v);
        }
    }

    fn affine(&self, what: &str) -> Result<Affine, TrainError> {
        let finite = self.min.iter().chain(&self.max).all(|v| v.is_finite());
        if !self.seen || !finite {
            return Err(TrainError::Refused(format!(
                "normalizer: no finite {what} rows in the training windows"
            )));
        }
        Ok(Affine::from_limits(&self.min, &self.max))
    }
}

impl Normalizer {
    /// Fits the maps on the rows of `windows` as the model sees them (q = 1 neighbour suffices:
    /// neighbours are not normalized).
    pub fn fit(
        data: &TrainData,
        windows: &[Window],
        spec: &WindowSpec,
    ) -> Result<Normalizer, TrainError> {
        let a = data.action.dim();
        let mut points = Limits::new(3);
        let mut state = Limits::new(STATE_DIM);
        let mut action = Limits::new(a);
        for w in windows {
            let r = window_rows(data, w, spec, 1)?;
            r.points.chunks_exact(3).for_each(|p| points.add(p));
            r.state.chunks_exact(STATE_DIM).for_each(|s| state.add(s));
            for (row, m) in r.action.chunks_exact(a).zip(&r.mask) {
                if *m > 0.0 {
                    action.add(row);
                }
            }
        }
        Ok(Normalizer {
            mode: NormMode::PerDim,
            points: points.affine("points")?,
            state: state.affine("state")?,
            action: action.affine("action")?,
        })
    }

    /// `rotation = "learned"` (issue 10 "Model", third bullet): one isotropic scale per 3-D
    /// quantity, fitted on the training windows' RAW rows decentred by the window's c (the mean
    /// of its last observation cloud, the learned frame's origin); |Rᵀ v| = |v|, so the scale
    /// does not depend on the frame the VN will choose:
    /// - points: s = max |x − c| over every point of every observation row;
    /// - state position: max |p − c| over the observation rows;
    /// - absolute action position: max |p − c|; relative translation: max |t + ΔR c − c|
    ///   (what `Rᵀ` turns into the frame's translation), relative rotation vector: max |ω|,
    ///   over the rows with mask 1;
    ///
    /// y = v / s, so |y| <= 1 with equality at the fitted maximum. Quaternion and 6D
    /// components are left as they are (in [−1, 1] already); the grippers (state and action)
    /// are min-max per dimension as in [`NormMode::PerDim`]. A scale below 1e-9 is refused.
    pub fn fit_isotropic(
        data: &TrainData,
        windows: &[Window],
        spec: &WindowSpec,
    ) -> Result<Normalizer, TrainError> {
        let n = data.n_points;
        let a = data.action.dim();
        let (mut sp, mut ss, mut sa, mut sw) = (0f64, 0f64, 0f64, 0f64);
        let mut state_g = Limits::new(1);
        let mut action_g = Limits::new(1);
        let norm3 = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let at = |v: &[f32], row: usize, width: usize, k: usize| -> [f64; 3] {
            [0, 1, 2].map(|j| {
                v.get(row * width + k + j)
                    .copied()
                    .map_or(f64::NAN, f64::from)
            })
        };
        for w in windows {
            let e = data.episodes.get(w.episode).ok_or_else(|| {
                TrainError::Refused(format!("window of unknown episode {}", w.episode))
            })?;
            let t = w.frame_row(spec);
            let c = cloud_mean(e.points.get(t * n * 3..(t + 1) * n * 3).unwrap_or_default());
            let dec = |v: [f64; 3]| norm3([v[0] - c[0], v[1] - c[1], v[2] - c[2]]);
            for k in 0..spec.n_obs {
                let (r, _) = w.row(k);
                for i in 0..n {
                    sp = sp.max(dec(at(&e.points, r, n * 3, i * 3)));
                }
                ss = ss.max(dec(at(&e.state, r, STATE_DIM, 0)));
                state_g.add(&[e.state.get(r * STATE_DIM + 7).copied().unwrap_or(f32::NAN)]);
            }
            for k in 0..spec.horizon {
                let (r, real) = w.row(k);
                if !real {
                    continue;
                }
                let p = at(&e.action, r, a, 0);
                match data.action {
                    ActionKind::Absolute => sa = sa.max(dec(p)),
                    ActionKind::Relative => {
                        let omega = at(&e.action, r, a, 3);
                        let dr = matrix_from_axis_angle(&omega);
                        let drc = [0, 1, 2].map(|i| (0..3).map(|j| dr[i][j] * c[j]).sum::<f64>());
                        sa = sa.max(dec([p[0] + drc[0], p[1] + drc[1], p[2] + drc[2]]));
                        sw = sw.max(norm3(omega));
                    }
                }
                action_g.add(&[e.action.get(r * a + a - 1).copied().unwrap_or(f32::NAN)]);
            }
        }
        let scale = |what: &str, s: f64| -> Result<(f32, f32), TrainError> {
            if !(s.is_finite() && s >= ISOTROPIC_MIN_SCALE) {
                return Err(TrainError::Refused(format!(
                    "normalizer (isotropic): the {what} scale is {s:e} (below                      {ISOTROPIC_MIN_SCALE:e} or not finite) over the training windows"
                )));
            }
            Ok(((1.0 / s) as f32, s as f32))
        };
        let points = scale("points", sp)?;
        let state_p = scale("state position", ss)?;
        let (g_state, g_action) = (
            state_g.affine("state gripper")?,
            action_g.affine("action gripper")?,
        );
        let mut state = Iso::default();
        state.push(3, state_p);
        state.push(4, (1.0, 1.0));
        state.gripper(&g_state);
        let mut action = Iso::default();
        match data.action {
            ActionKind::Absolute => {
                action.push(3, scale("absolute action position", sa)?);
                action.push(6, (1.0, 1.0));
            }
            ActionKind::Relative => {
                action.push(3, scale("relative action translation", sa)?);
                action.push(3, scale("relative action rotation vector", sw)?);
            }
        }
        action.gripper(&g_action);
        let mut pts = Iso::default();
        pts.push(3, points);
        Ok(Normalizer {
            mode: NormMode::Isotropic,
            points: pts.0,
            state: state.0,
            action: action.0,
        })
    }

    /// The in-graph factors of an isotropic normalizer (`model::learned`): the scales of the
    /// points, the state position, the action position / translation and (relative) the rotation
    /// vector.
    pub fn isotropic_scales(&self, kind: ActionKind) -> Result<IsotropicScales, TrainError> {
        let get = |a: &Affine, i: usize| a.scale.get(i).copied();
        let found = (
            get(&self.points, 0),
            get(&self.state, 0),
            get(&self.action, 0),
            match kind {
                ActionKind::Absolute => Some(1.0),
                ActionKind::Relative => get(&self.action, 3),
            },
        );
        match (self.mode, found) {
            (
                NormMode::Isotropic,
                (Some(points), Some(state_position), Some(action_position), Some(action_rotvec)),
            ) => Ok(IsotropicScales {
                points,
                state_position,
                action_position,
                action_rotvec,
            }),
            (mode, _) => Err(TrainError::Refused(format!(
                "normalizer: rotation = \"learned\" needs an isotropic normalizer (mode {mode:?}, \
                 {} state and {} action dims)",
                self.state.dims(),
                self.action.dims()
            ))),
        }
    }

    /// Writes it as pretty JSON, atomically.
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        write_json(path, self)
    }

    pub fn load(path: &Path) -> Result<Normalizer, TrainError> {
        read_json(path)
    }
}
