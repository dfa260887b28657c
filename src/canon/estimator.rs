//! The canonical-frame estimator trait (ARCHITECTURE.md "Canonicalization"): a cloud in, a frame
//! T = (R, mean) out, with T mapping canonical -> base coordinates; and its [`Description`],
//! every setting it reads, which the canon stage hashes into its parts' names.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::geometry::{Mat3, Vec3};

/// Per-frame flags stored in `canonical.flags` (bit set).
pub mod flags {
    /// The estimator could not fix the rotation reliably (near-equal eigenvalues, near-zero
    /// third moment, near-parallel VN outputs): the frame is exempt from equivariance checks.
    pub const DEGENERATE: u8 = 1;
}

/// One frame's canonical pose: p_base = rotation · p_canonical + translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanonicalFrame {
    pub rotation: Mat3,
    pub translation: Vec3,
    pub flags: u8,
}

/// Why an estimate failed (not degenerate - impossible: empty or non-finite cloud, bad weights).
#[derive(Debug, thiserror::Error)]
pub enum EstimateError {
    #[error("empty point cloud")]
    Empty,
    #[error("non-finite point at index {0}")]
    NonFinite(usize),
    #[error("{0}")]
    Model(String),
}

/// One setting's value in a [`Description`].
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Setting {
    Number(f64),
    Count(u64),
    Text(String),
}

impl From<f64> for Setting {
    fn from(v: f64) -> Self {
        Setting::Number(v)
    }
}

impl From<usize> for Setting {
    fn from(v: usize) -> Self {
        Setting::Count(v as u64)
    }
}

impl From<String> for Setting {
    fn from(v: String) -> Self {
        Setting::Text(v)
    }
}

impl From<&str> for Setting {
    fn from(v: &str) -> Self {
        Setting::Text(v.to_string())
    }
}

/// What an estimator computes with: its name and every setting it reads (thresholds, the
/// weights' hash, architecture, precision), and nothing it does not read. The canon stage hashes
/// it into each part's config hash, so a part is reused only by the same computation; two
/// estimators whose frames can differ must describe themselves differently.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Description {
    /// [`FrameEstimator::name`].
    pub name: String,
    /// Hex SHA-256 of learned weights; `None` for estimators without weights.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weights_sha256: Option<String>,
    /// The other settings by name.
    pub settings: BTreeMap<String, Setting>,
    /// The estimator this one wraps (the SO(2) wrapper's SO(3) estimator).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inner: Option<Box<Description>>,
}

impl Description {
    /// An estimator without settings.
    pub fn new(name: impl Into<String>) -> Self {
        Description {
            name: name.into(),
            weights_sha256: None,
            settings: BTreeMap::new(),
            inner: None,
        }
    }

    /// With setting `key` = `value`.
    pub fn with(mut self, key: &str, value: impl Into<Setting>) -> Self {
        self.settings.insert(key.to_string(), value.into());
        self
    }

    /// With the hash of the weights it computes with.
    pub fn with_weights(mut self, sha256: &str) -> Self {
        self.weights_sha256 = Some(sha256.to_string());
        self
    }

    /// Wrapping the estimator described by `inner`.
    pub fn wrapping(mut self, inner: Description) -> Self {
        self.inner = Some(Box::new(inner));
        self
    }

    /// The weights' hash of this estimator or of the one it wraps.
    pub fn weights_sha256(&self) -> Option<&str> {
        self.weights_sha256
            .as_deref()
            .or_else(|| self.inner.as_deref().and_then(Description::weights_sha256))
    }
}

/// A rotation estimator Φ + mean, behind one trait so the canon stage picks it from the
/// pipeline file (`none`, `translation`, `pca`, `vn`) and group (`so3`, `so2`).
pub trait FrameEstimator: Send + Sync {
    /// Name recorded in the dataset metadata.
    fn name(&self) -> &str;
    /// Every setting the frames depend on (see [`Description`]). An estimator with settings
    /// must list each of them: a setting left out lets a part computed with one value be reused
    /// for another.
    fn describe(&self) -> Description;
    /// Frames of a batch of clouds (each N x 3, metres, base frame). Batched so that network
    /// estimators run one forward pass; the default loops `estimate_one`.
    fn estimate(&self, clouds: &[&[[f32; 3]]]) -> Result<Vec<CanonicalFrame>, EstimateError> {
        clouds.iter().map(|c| self.estimate_one(c)).collect()
    }
    fn estimate_one(&self, cloud: &[[f32; 3]]) -> Result<CanonicalFrame, EstimateError>;
}
