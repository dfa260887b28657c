//! `canopy-train`: the Canonical Policy trained from canonical datasets (ARCHITECTURE.md
//! "Trainer"). Data (windows, split, normalizer, batches), optimizer, EMA, checkpoints,
//! metrics and the loop; the networks are `crate::model`.

pub mod adamw;
pub mod batches;
pub mod checkpoint;
pub mod data;
pub mod ema;
pub mod error;
pub mod metrics;
pub mod net;
pub mod normalize;
pub mod plot;
pub mod run;
pub mod run_info;
pub mod seeds;
pub mod shards;
pub mod split;
pub mod windows;

pub use error::TrainError;
