//! The one integration-test crate (one link, one binary): each module tests one area.

mod bag;
mod canon;
mod canon_stage;
mod cli;
mod cloud;
mod config;
#[cfg(unix)]
mod crash_points;
mod dataset;
mod eval_metrics;
mod eval_run;
mod faults_input;
mod fuzz;
mod geometry;
mod ingest;
mod inspect;
// wait4 with the 64-bit Linux layout of `struct rusage`.
#[cfg(all(target_os = "linux", target_pointer_width = "64"))]
mod long_bag;
mod model_encoder;
mod model_learned;
mod model_policy;
mod model_unet;
mod model_vn;
mod msg;
mod parity;
mod sharding;
mod support;
mod sync;
mod synth;
mod train_data;
mod train_loop;
mod train_persist;
mod vn;
