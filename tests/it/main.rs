//! The one integration-test crate (one link, one binary): each module tests one area.

mod bag;
mod cloud;
mod config;
mod dataset;
mod geometry;
mod ingest;
mod msg;
mod sync;
mod synth;
