//! The ingest stage: one bag -> one episode of synced, cropped, FPS-sampled clouds with EE state
//! and action, in the robot base frame; many bags -> a LeRobot v3.0 dataset.
//!
//! Each bag is read twice, streaming (memory does not grow with the bag): pass 1 collects stamps
//! and the small streams (poses, gripper, CameraInfo, TF); the tick plan and every frame's state
//! are fixed from those; pass 2 decodes only the depth (and colour) frames that ticks chose.

mod batch;
mod episode;
mod error;
mod frames;
mod join;
mod plan;
mod pool;
mod roles;
mod scan;
mod stamps;

pub use batch::{
    BagOutcome, BagStatus, IngestOptions, IngestProgress, IngestSummary, NoProgress,
    discover_inputs, ingest_config_text, ingest_provenance, input_name, run_ingest,
};
pub use episode::{IngestedEpisode, StreamedEpisode, ingest_bag};
pub use error::IngestError;
pub use join::{JoinSummary, join_ingest};
pub use plan::{ExtrinsicSource, IngestPlan};
