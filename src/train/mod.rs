//! `canopy-train`: the Canonical Policy trained from canonical datasets (ARCHITECTURE.md
//! "Trainer"). Data (windows, split, normalizer, batches), optimizer, EMA, checkpoints,
//! metrics and the loop; the networks are `crate::model`.

pub mod batches;
pub mod data;
pub mod error;
pub mod normalize;
pub mod seeds;
pub mod split;
pub mod windows;

pub use error::TrainError;
