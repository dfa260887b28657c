//! The whole per-frame chain for ingest: deproject -> base frame + crop -> FPS (with pad policy),
//! returning the picked base-frame points and their pixel indices (for colours).

use std::cell::RefCell;

use super::crop::{
    CropBox, CroppedCloud, Extrinsic, TiledCloud, deproject_and_crop_tiled, transform_and_crop,
};
use super::deproject::{CameraPoints, Deprojector, Depth, DepthRange};
use super::error::CloudError;
use super::fps::fps_ordered;
use super::intrinsics::Intrinsics;
use super::pad::{PadPolicy, Sample, apply_policy, sample_indices};

/// The sampled points of one frame, in selection order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampledCloud {
    /// Base-frame coordinates (metres, f32) of the picks.
    pub base: Vec<[f32; 3]>,
    /// Camera-frame coordinates of the picks (what FPS ran on).
    pub cam: Vec<[f32; 3]>,
    /// Pixel index `v * width + u` of each pick.
    pub pixel: Vec<u32>,
    /// Valid points after the crop (what FPS sampled from).
    pub valid: usize,
    /// Entries that repeat earlier picks (pad policy), 0 otherwise.
    pub padded: usize,
}

/// FPS settings of the pipeline file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FpsConfig {
    pub n_points: usize,
    /// Index into the cropped, row-major list of the first pick (default 0).
    pub start: usize,
    pub pad: PadPolicy,
}

/// Crops to `bbox` in the base frame, then samples `cfg.n_points` on the camera-frame coordinates.
pub fn crop_and_sample(
    points: &CameraPoints,
    extrinsic: &Extrinsic,
    bbox: &CropBox,
    cfg: &FpsConfig,
) -> Result<SampledCloud, CloudError> {
    let cropped = transform_and_crop(points, extrinsic, bbox)?;
    sample_cropped(&cropped, cfg)
}

/// Samples an already cropped cloud.
pub fn sample_cropped(cloud: &CroppedCloud, cfg: &FpsConfig) -> Result<SampledCloud, CloudError> {
    let s = sample_indices(&cloud.cam, cfg.n_points, cfg.start, cfg.pad)?;
    // Every index comes from FPS over `cloud.cam`, whose three vectors have one length.
    Ok(collect_picks(&s, |i| {
        Some((
            *cloud.base.get(i)?,
            *cloud.cam.get(i)?,
            *cloud.pixel.get(i)?,
        ))
    }))
}

/// The sampled cloud of `s`: `pick(i)` gives the base point, camera point and pixel of index i.
fn collect_picks(
    s: &Sample,
    pick: impl Fn(usize) -> Option<([f32; 3], [f32; 3], u32)>,
) -> SampledCloud {
    let mut out = SampledCloud {
        valid: s.valid,
        padded: s.padded,
        ..SampledCloud::default()
    };
    for (base, cam, pixel) in s.indices.iter().filter_map(|&i| pick(i as usize)) {
        out.base.push(base);
        out.cam.push(cam);
        out.pixel.push(pixel);
    }
    out
}

thread_local! {
    /// The cropped cloud of the frame being sampled, reused from frame to frame (issue 13 item 2:
    /// no image-sized allocation per frame). Per thread rather than in [`FrameSampler`], so that
    /// one sampler stays shareable (`Sync`) between threads that sample frames of one bag; it
    /// holds up to `width * height` points (20 bytes each) for the thread's lifetime.
    static CROPPED: RefCell<TiledCloud> = RefCell::default();
}

/// Samples a cloud of [`deproject_and_crop_tiled`] as [`sample_cropped`] samples the row-major
/// one (the same picks: `cfg.start` and ties are row-major positions, `points.idx`), with the
/// base-frame points of the picks computed by `extrinsic`, as the crop computed them.
fn sample_tiled(
    cloud: &TiledCloud,
    extrinsic: &Extrinsic,
    cfg: &FpsConfig,
) -> Result<SampledCloud, CloudError> {
    let s = apply_policy(cloud.len(), cfg.n_points, cfg.pad, |k| {
        fps_ordered(&cloud.points, k, cfg.start).map(|(picks, _)| picks)
    })?;
    // Every position comes from FPS over `cloud.points`, whose arrays have one length.
    Ok(collect_picks(&s, |k| {
        let pixel = *cloud.pixel.get(k)?;
        let cam = cloud.points.point(k);
        Some((extrinsic.apply(cam), cam, pixel))
    }))
}

/// One camera's whole chain, set up once per bag and applied to every depth frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameSampler {
    deprojector: Deprojector,
    extrinsic: Extrinsic,
    bbox: CropBox,
    fps: FpsConfig,
}

impl FrameSampler {
    pub fn new(
        intrinsics: Intrinsics,
        range: DepthRange,
        extrinsic: Extrinsic,
        bbox: CropBox,
        fps: FpsConfig,
    ) -> Result<Self, CloudError> {
        extrinsic.validate()?;
        bbox.validate()?;
        if fps.n_points == 0 {
            return Err(CloudError::ZeroSamples);
        }
        Ok(Self {
            deprojector: Deprojector::new(intrinsics, range)?,
            extrinsic,
            bbox,
            fps,
        })
    }

    pub fn deprojector(&self) -> &Deprojector {
        &self.deprojector
    }

    /// Deproject, crop and sample one frame (with a per-frame extrinsic, e.g. from `/tf`).
    pub fn sample_with(
        &self,
        depth: Depth<'_>,
        extrinsic: &Extrinsic,
    ) -> Result<SampledCloud, CloudError> {
        CROPPED.with_borrow_mut(|cropped| {
            deproject_and_crop_tiled(&self.deprojector, depth, extrinsic, &self.bbox, cropped)?;
            sample_tiled(cropped, extrinsic, &self.fps)
        })
    }

    /// Deproject, crop and sample one frame with the fixed extrinsic.
    pub fn sample(&self, depth: Depth<'_>) -> Result<SampledCloud, CloudError> {
        self.sample_with(depth, &self.extrinsic)
    }
}
