//! canopy: ROS 2 RGB-D robot demonstrations -> cropped, farthest-point-sampled point clouds ->
//! canonicalized datasets (LeRobot v3.0 Parquet) -> Canonical Policy training.
//!
//! Data flows one way: bag -> msg -> sync -> cloud -> canon -> dataset -> train -> eval.
//! `geometry` serves everyone and imports nothing of ours; `bag`/`msg` know nothing of clouds;
//! `dataset` knows nothing of burn; `model` is tensors in, tensors out. `cli` is the binaries'
//! side (progress bars, summaries as text); the rest of the library never prints.

pub mod action;
pub mod bag;
pub mod block_cache;
pub mod canon;
pub mod cli;
pub mod cloud;
pub mod config;
pub mod dataset;
pub mod error_text;
pub mod eval;
pub mod geometry;
pub mod hex;
pub mod ingest;
pub mod inspect;
pub mod model;
pub mod msg;
pub mod policy;
pub mod stale;
pub mod sync;
pub mod synth;
pub mod tf;
pub mod train;
