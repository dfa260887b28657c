//! Depth image -> camera points -> base frame + crop -> exact farthest point sampling.
//!
//! Arithmetic is fixed by ARCHITECTURE.md ("Geometry conventions") so that the picks equal the textbook
//! algorithm's and Open3D's `farthest_point_down_sample` on the same points:
//! deprojection in f32 from per-column / per-row tables, FPS on the cropped points' camera-frame
//! coordinates with squared distances in f64 of the f32 values, ties to the lowest index.

pub mod crop;
pub mod deproject;
pub mod error;
pub mod fps;
mod fps_tree;
pub mod intrinsics;
mod keep_f32;
pub mod pad;
pub mod sample;

pub use crop::{CropBox, CroppedCloud, Extrinsic, deproject_and_crop_into, transform_and_crop};
pub use deproject::{CameraPoints, Deprojector, Depth, DepthRange, deproject};
pub use error::CloudError;
pub use fps::{FpsStats, fps, fps_reference, fps_reference_with_stats, fps_with_stats};
pub use intrinsics::{Intrinsics, RayTables};
pub use pad::{PadPolicy, Sample, pad_cyclic, sample_indices};
pub use sample::{FpsConfig, FrameSampler, SampledCloud, crop_and_sample, sample_cropped};
