//! One bag -> one episode (DESIGN.md "Time alignment", "Actions", "Extrinsics").

use std::path::Path;

use super::IngestError;
use super::frames::{FrameResult, Wanted, sample_frames};
use super::roles::Roles;
use super::scan::scan;
use crate::action::{ActionKind, EeState, absolute_action, relative_action, state_vector};
use crate::cloud::{CropBox, DepthRange, Extrinsic, FpsConfig, FrameSampler, Intrinsics};
use crate::config::{Extrinsics, IngestConfig};
use crate::dataset::FrameRecord;
use crate::geometry::{Quat, Se3};
use crate::sync::{
    DropCounts, REASON_LAST_FRAME, SyncParams, Track, assign_ticks, miss_reason, pose_at,
};

/// What one bag gave.
#[derive(Debug, Clone)]
pub struct IngestedEpisode {
    pub frames: Vec<FrameRecord>,
    /// Ticks with a depth frame (before drops).
    pub ticks_with_frame: u64,
    /// Ticks of the episode's span with no depth frame (gaps).
    pub empty_ticks: u64,
    /// Depth frames no tick chose (camera faster than `rate_hz`).
    pub superseded_frames: u64,
    pub drops: DropCounts,
}

fn extrinsic_of(pose: &Se3) -> Result<Extrinsic, crate::cloud::CloudError> {
    Extrinsic::new(pose.rotation, pose.translation)
}

/// Ingests one bag. `on_frame` is called for every depth frame decoded (progress).
pub fn ingest_bag(
    path: &Path,
    cfg: &IngestConfig,
    on_frame: impl FnMut(),
) -> Result<IngestedEpisode, IngestError> {
    let bag = crate::bag::open(path)?;
    let roles = Roles::resolve(&bag, path, cfg)?;
    let scan = scan(&bag, path, &roles, cfg)?;
    let config_err = |message: String| IngestError::Config {
        path: path.to_path_buf(),
        message,
    };

    let info = scan
        .camera_info
        .as_ref()
        .ok_or_else(|| IngestError::Topic {
            path: path.to_path_buf(),
            topic: roles.camera_info.name.clone(),
            message: "no CameraInfo message: intrinsics unknown".into(),
        })?;
    if info.d.iter().any(|d| *d != 0.0) && !cfg.ignore_distortion {
        return Err(IngestError::Topic {
            path: path.to_path_buf(),
            topic: roles.camera_info.name.clone(),
            message: format!(
                "distortion D = {:?} ({}) is not zero: canopy deprojects with the pinhole model \
                 only; record the rectified image (image_rect_raw / aligned_depth_to_color) or set \
                 ingest.ignore_distortion = true if D is known to be negligible",
                info.d, info.distortion_model
            ),
        });
    }
    let intrinsics =
        Intrinsics::from_k(info.width, info.height, &info.k).map_err(|e| IngestError::Topic {
            path: path.to_path_buf(),
            topic: roles.camera_info.name.clone(),
            message: e.to_string(),
        })?;
    let fixed_extrinsic = match (&cfg.extrinsics, &cfg.camera_to_base) {
        (Extrinsics::Fixed, Some(t)) => {
            let q = Quat::from_array_xyzw(t.rotation_xyzw)
                .normalized()
                .map_err(|e| config_err(format!("ingest.camera_to_base.rotation_xyzw: {e}")))?;
            Some(Se3::from_quat_translation(&q, t.translation))
        }
        _ => None,
    };
    let sampler = FrameSampler::new(
        intrinsics,
        DepthRange::new(cfg.depth_min_m, cfg.depth_max_m).map_err(|e| config_err(e.to_string()))?,
        extrinsic_of(&fixed_extrinsic.unwrap_or_else(Se3::identity))
            .map_err(|e| config_err(format!("ingest.camera_to_base: {e}")))?,
        CropBox::new(cfg.crop_min, cfg.crop_max).map_err(|e| config_err(e.to_string()))?,
        FpsConfig {
            n_points: cfg.n_points,
            start: cfg.fps_start,
            pad: cfg.too_few_points,
        },
    )
    .map_err(|e| config_err(e.to_string()))?;

    let params = SyncParams {
        rate_hz: cfg.rate_hz,
        max_age_ns: (cfg.max_age_ms * 1e6).round() as i64,
        interpolate_poses: cfg.interpolate_poses,
    };
    let plan = assign_ticks(&scan.depth, cfg.rate_hz);
    let poses = Track::new(scan.poses);
    let gripper = Track::new(scan.gripper);
    let actions = Track::new(scan.actions);
    let colors = Track::new(
        scan.color
            .iter()
            .copied()
            .enumerate()
            .map(|(i, t)| (t, i))
            .collect(),
    );
    let camera_frame = info.header.frame_id.clone();

    // Every tick's state and inputs, decided before any image is decoded.
    let mut drops = DropCounts::default();
    let mut wanted = Vec::new();
    let mut states = Vec::new(); // (tick, stamp, state, commanded action pose)
    for tf in &plan.frames {
        let t = tf.stamp_ns;
        let pose = match pose_at(&poses, t, &params) {
            Ok(p) => p,
            Err(m) => {
                drops.add(&miss_reason("ee pose", &m, params.max_age_ns));
                continue;
            }
        };
        let width = match gripper.as_of(t, params.max_age_ns) {
            Ok(w) => w,
            Err(m) => {
                drops.add(&miss_reason("gripper", &m, params.max_age_ns));
                continue;
            }
        };
        let commanded = if roles.action.is_some() {
            match pose_at(&actions, t, &params) {
                Ok(a) => Some(a),
                Err(m) => {
                    drops.add(&miss_reason("action", &m, params.max_age_ns));
                    continue;
                }
            }
        } else {
            None
        };
        let color = if roles.color.is_some() {
            match colors.as_of(t, params.max_age_ns) {
                Ok(c) => Some(c),
                Err(m) => {
                    drops.add(&miss_reason("colour image", &m, params.max_age_ns));
                    continue;
                }
            }
        } else {
            None
        };
        let extrinsic = match fixed_extrinsic {
            Some(e) => e,
            None => match scan
                .tf
                .lookup(&cfg.base_frame, &camera_frame, t, params.max_age_ns)
            {
                Ok(e) => e,
                Err(_) => {
                    drops.add(&format!("no tf {} <- {camera_frame}", cfg.base_frame));
                    continue;
                }
            },
        };
        wanted.push(Wanted {
            depth: tf.frame,
            color: color.filter(|_| cfg.store_colors),
            extrinsic: extrinsic_of(&extrinsic)
                .map_err(|e| config_err(format!("extrinsic: {e}")))?,
        });
        states.push((
            tf.tick,
            t,
            EeState {
                pose,
                gripper: width,
            },
            commanded,
        ));
    }

    let results = sample_frames(
        &bag,
        path,
        &roles,
        &sampler,
        cfg.depth_scale,
        &wanted,
        on_frame,
    )?;

    // Frames that have a cloud, in tick order; then actions from the next kept frame.
    let mut kept: Vec<(FrameRecord, EeState, Option<Se3>)> = Vec::new();
    for ((tick, stamp, state, commanded), result) in states.into_iter().zip(results) {
        match result {
            FrameResult::TooFewPoints => {
                drops.add(&format!("too few points (< {})", cfg.n_points));
            }
            FrameResult::Cloud { cloud, colors } => kept.push((
                FrameRecord {
                    tick,
                    timestamp_ns: stamp,
                    points: cloud.base,
                    colors,
                    state: state_vector(&state),
                    action: Vec::new(),
                },
                state,
                commanded,
            )),
        }
    }
    let mut frames = Vec::with_capacity(kept.len());
    let n = kept.len();
    for i in 0..n {
        let (record, state, commanded) = &kept[i];
        let target = match commanded {
            // A commanded pose: its gripper is the current width (the topic has none).
            Some(a) => EeState {
                pose: *a,
                gripper: state.gripper,
            },
            None if i + 1 < n => kept[i + 1].1,
            None => {
                drops.add(REASON_LAST_FRAME);
                continue;
            }
        };
        let action = match cfg.control {
            ActionKind::Absolute => absolute_action(&target).to_vec(),
            ActionKind::Relative => relative_action(state, &target).to_vec(),
        };
        frames.push(FrameRecord {
            action,
            ..record.clone()
        });
    }
    Ok(IngestedEpisode {
        frames,
        ticks_with_frame: plan.frames.len() as u64,
        empty_ticks: plan.empty_ticks,
        superseded_frames: plan.superseded_frames,
        drops,
    })
}
