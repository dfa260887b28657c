//! What the pipeline file fixes, checked and converted once per run: the tick rate, the max
//! age, the depth range, the crop box, FPS and the extrinsic source. Every bag of a run is
//! then ingested against this one plan; per bag only what the bag brings is checked (its
//! topics' roles and types, its CameraInfo's intrinsics and distortion).
//!
//! `Pipeline::load` rejects bad values first with the key and file; the plan repeats only the
//! conversions into checked types, so a config built in code meets the same rules.

use super::IngestError;
use crate::cloud::{CropBox, DepthRange, Extrinsic, FpsConfig, FrameSampler, Intrinsics};
use crate::config::{Extrinsics, IngestConfig};
use crate::geometry::{Quat, Se3};
use crate::sync::{SyncParams, TickRate};

/// Where each frame's camera -> base transform comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum ExtrinsicSource {
    /// `extrinsics = "fixed"`: `camera_to_base` for every frame.
    Fixed(Se3),
    /// `extrinsics = "tf"`: `base_frame <- CameraInfo.frame_id`, looked up per tick.
    Tf { base_frame: String },
}

/// One run's validated ingest settings.
#[derive(Debug, Clone)]
pub struct IngestPlan {
    cfg: IngestConfig,
    pub(crate) rate: TickRate,
    pub(crate) sync: SyncParams,
    range: DepthRange,
    crop: CropBox,
    fps: FpsConfig,
    pub(crate) extrinsic: ExtrinsicSource,
    /// Threads that sample one bag's frames (1: the reading thread alone); see
    /// [`IngestPlan::with_frame_workers`].
    frame_workers: usize,
}

fn bad(key: &str, message: impl Into<String>) -> IngestError {
    IngestError::Config {
        key: key.to_string(),
        message: message.into(),
    }
}

/// The SE(3) of a pipeline `camera_to_base` (rotation checked to be a unit quaternion first).
fn fixed_extrinsic(cfg: &IngestConfig) -> Result<ExtrinsicSource, IngestError> {
    let Some(t) = &cfg.camera_to_base else {
        return Err(bad(
            "ingest.camera_to_base",
            "required when ingest.extrinsics = \"fixed\"",
        ));
    };
    let q = Quat::from_array_xyzw(t.rotation_xyzw);
    let norm = q.norm();
    if !norm.is_finite() || (norm - 1.0).abs() > 1e-3 {
        return Err(bad(
            "ingest.camera_to_base.rotation_xyzw",
            format!("must be a unit quaternion (x, y, z, w), |q| = {norm}"),
        ));
    }
    let q = q
        .normalized()
        .map_err(|e| bad("ingest.camera_to_base.rotation_xyzw", e.to_string()))?;
    let pose = Se3::from_quat_translation(&q, t.translation);
    extrinsic_of(&pose).map_err(|e| bad("ingest.camera_to_base", e.to_string()))?;
    Ok(ExtrinsicSource::Fixed(pose))
}

/// The cloud stage's checked form of a camera -> base pose.
pub(crate) fn extrinsic_of(pose: &Se3) -> Result<Extrinsic, crate::cloud::CloudError> {
    Extrinsic::new(pose.rotation, pose.translation)
}

impl IngestPlan {
    /// Checks and converts what the `[ingest]` section fixes; errors name the key.
    pub fn new(cfg: &IngestConfig) -> Result<IngestPlan, IngestError> {
        let rate = TickRate::new(cfg.rate_hz).map_err(|e| bad("ingest.rate_hz", e.to_string()))?;
        if !(cfg.max_age_ms.is_finite() && cfg.max_age_ms > 0.0) {
            return Err(bad(
                "ingest.max_age_ms",
                format!("must be a finite number > 0, got {}", cfg.max_age_ms),
            ));
        }
        if !(cfg.depth_scale.is_finite() && cfg.depth_scale > 0.0) {
            return Err(bad(
                "ingest.depth_scale",
                format!("must be a finite number > 0, got {}", cfg.depth_scale),
            ));
        }
        let range = DepthRange::new(cfg.depth_min_m, cfg.depth_max_m)
            .map_err(|e| bad("ingest.depth_min_m", e.to_string()))?;
        let crop = CropBox::new(cfg.crop_min, cfg.crop_max)
            .map_err(|e| bad("ingest.crop_min", e.to_string()))?;
        if cfg.n_points == 0 {
            return Err(bad("ingest.n_points", "must be at least 1"));
        }
        let extrinsic = match cfg.extrinsics {
            Extrinsics::Fixed => fixed_extrinsic(cfg)?,
            Extrinsics::Tf if cfg.base_frame.trim().is_empty() => {
                return Err(bad(
                    "ingest.base_frame",
                    "required when ingest.extrinsics = \"tf\"",
                ));
            }
            Extrinsics::Tf => ExtrinsicSource::Tf {
                base_frame: cfg.base_frame.clone(),
            },
        };
        Ok(IngestPlan {
            cfg: cfg.clone(),
            rate,
            sync: SyncParams::from_ms(rate.hz(), cfg.max_age_ms, cfg.interpolate_poses),
            range,
            crop,
            fps: FpsConfig {
                n_points: cfg.n_points,
                start: cfg.fps_start,
                pad: cfg.too_few_points,
            },
            extrinsic,
            frame_workers: 1,
        })
    }

    /// The plan with each bag's frames decoded and sampled on `workers` threads while the
    /// bag is read (issue 13 item 2; 0 counts as 1). The frames, their order and the errors
    /// are the same for any number; a batch sets it from `--jobs` (`run_ingest`).
    pub fn with_frame_workers(mut self, workers: usize) -> IngestPlan {
        self.frame_workers = workers.max(1);
        self
    }

    /// Threads that sample one bag's frames.
    pub fn frame_workers(&self) -> usize {
        self.frame_workers
    }

    /// The `[ingest]` section the plan was made from.
    pub fn config(&self) -> &IngestConfig {
        &self.cfg
    }

    /// One camera's sampler: the plan's range, crop and FPS with a bag's intrinsics (the fixed
    /// extrinsic, or the identity when each tick brings its own from TF).
    pub(crate) fn sampler(
        &self,
        intrinsics: Intrinsics,
    ) -> Result<FrameSampler, crate::cloud::CloudError> {
        let extrinsic = match &self.extrinsic {
            ExtrinsicSource::Fixed(pose) => extrinsic_of(pose)?,
            ExtrinsicSource::Tf { .. } => Extrinsic::IDENTITY,
        };
        FrameSampler::new(intrinsics, self.range, extrinsic, self.crop, self.fps)
    }
}
