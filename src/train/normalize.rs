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
use super::windows::{Window, WindowSpec, window_rows};
use crate::action::STATE_DIM;
use crate::dataset::atomic::write_atomic;

/// Dimensions whose range is below this are shifted, not scaled (Diffusion Policy's `range_eps`).
pub const RANGE_EPS: f64 = 1e-4;

/// y = x·scale + offset per dimension (the dimension is the index modulo `scale.len()`), with
/// the fitted extremes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
}

/// The three fields' maps (`stats.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub mode: NormMode,
    pub points: Affine,
    pub state: Affine,
    pub action: Affine,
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

    /// Writes the normalizer as pretty JSON, atomically (`stats.json`).
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let text = serde_json::to_string_pretty(self).map_err(|source| TrainError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        write_atomic(path, text.as_bytes()).map_err(|source| TrainError::Dataset {
            path: path.to_path_buf(),
            source,
        })?;
        Ok(())
    }

    pub fn load(path: &Path) -> Result<Normalizer, TrainError> {
        let text = std::fs::read(path).map_err(|source| TrainError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        serde_json::from_slice(&text).map_err(|source| TrainError::Json {
            path: path.to_path_buf(),
            source,
        })
    }
}
