//! Canonical frames, canonical clouds / states / actions, and kNN (paper: "SE(3) Equivariance
//! via Data Canonicalization"; ARCHITECTURE.md "Canonicalization").
//!
//! - [`estimator`]: the [`FrameEstimator`] trait, T = (R, mean) mapping canonical -> base.
//!   Estimators: [`none`] (identity), [`translation`] (mean only), [`pca`] (principal axes with
//!   third-moment signs), [`planar`] (SO(2): the Rz wrapper and the planar PCA), [`vn`] (the
//!   Vector Neuron network of `model::vn_net` on clouds and their kNN). Each describes every
//!   setting it reads ([`FrameEstimator::describe`]), which keys the stage's parts.
//!   [`select::estimator_for`] picks one from `[canon]`.
//! - [`canonicalize`]: canonical points, state and action of a frame, and the inverse maps.
//! - [`knn`]: exact, deterministic kNN of a cloud (per-query SIMD passes; kiddo for large clouds).
//! - [`stage`]: the canon stage, a clouds dataset -> a canonical dataset ([`columns`]).
//!
//! Numbers: means, moments and eigenvectors in f64 of the f32 points; outputs rounded to f32 once.

pub mod canonicalize;
pub mod columns;
pub mod eigen;
pub mod episode;
pub mod error;
pub mod estimator;
pub mod knn;
pub mod moments;
pub mod none;
pub mod pca;
pub mod planar;
pub mod select;
pub mod stage;
pub mod translation;
pub mod vn;

pub use error::CanonError;
pub use estimator::{CanonicalFrame, Description, EstimateError, FrameEstimator, Setting, flags};
pub use select::{estimator_for, in_group};
pub use stage::{
    CanonEvent, CanonOptions, CanonSummary, canonicalize_dataset, canonicalize_datasets,
};
