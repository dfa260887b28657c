//! Time alignment (ARCHITECTURE.md, "Input contract: Time alignment"): the reference clock of depth
//! ticks, as-of joins of the other streams, pose interpolation and drop counts. Pure logic on
//! stamps and values: it knows no bag, message or cloud type.
//!
//! Decisions where ARCHITECTURE.md is silent:
//! - All times are integer nanoseconds (`i64`, as ROS stamps). Tick times are
//!   t_k = t_0 + round(k * 1e9 / rate_hz) ns ([`tick_offset_ns`]); the window of tick k is
//!   (t_{k-1}, t_k], so a stamp exactly on t_k belongs to tick k.
//! - t_0 is the earliest depth stamp, even when the stream is not in stamp order.
//! - Equal depth stamps: the later message wins, the earlier one is counted as superseded.
//! - As-of is inclusive: a sample at exactly t is taken; age = t - stamp must be <= max_age.
//!   Samples after t are never used by as-of (no look-ahead).
//! - Interpolation ([`pose_at`]) needs s0 < t < s1 with both within max_age of t; otherwise it
//!   falls back to as-of (so a sample at exactly t is returned unchanged, and a pose is never
//!   extrapolated). Only poses are interpolated; the gripper width is taken as-of.
//! - [`Track`]s hold one sample per stamp: a re-published stamp replaces the earlier value.
//! - Drop reasons are short stable strings made by [`miss_reason`] ("no ee pose",
//!   "stale gripper (>100 ms)") plus the constants [`REASON_LAST_FRAME`] and
//!   [`REASON_SUPERSEDED`].

mod drops;
mod ticks;
mod track;

pub use drops::{DropCounts, REASON_LAST_FRAME, REASON_SUPERSEDED, miss_reason};
pub use ticks::{
    SyncError, TickFrame, TickPlan, TickRate, assign_ticks, tick_offset_ns, tick_timestamp_s,
};
pub use track::{Miss, PoseTrack, Sample, SyncParams, Track, pose_at};
