//! One bag -> one episode (ARCHITECTURE.md "Time alignment", "Actions", "Extrinsics"), in steps:
//! open and resolve the roles, pass 1 ([`scan`]), the camera the bag brings, the ticks, each
//! tick's inputs, pass 2 ([`sample_frames`]), the kept clouds, their actions.

use std::path::Path;

use super::IngestError;
use super::frames::{FrameResult, Wanted, sample_frames};
use super::plan::{ExtrinsicSource, IngestPlan, extrinsic_of};
use super::roles::Roles;
use super::scan::{Scan, scan};
use crate::action::ActionKind;
use crate::action::{EeState, absolute_action, relative_action, state_vector};
use crate::bag::{Layout, message_of_topic};
use crate::cloud::Intrinsics;
use crate::config::IngestConfig;
use crate::dataset::FrameRecord;
use crate::geometry::Se3;
use crate::sync::{
    DropCounts, PoseTrack, REASON_LAST_FRAME, TickFrame, Track, assign_ticks, miss_reason, pose_at,
};
use crate::tf::TfBuffer;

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
    /// What was odd about the bag and how it was read anyway (`crate::bag::Bag::warnings`:
    /// a garbled `metadata.yaml`, a truncated file, ...), each naming its file.
    pub warnings: Vec<String>,
    /// The bag is a rosbag2 folder read without its `metadata.yaml` (missing or garbled).
    pub recovered: bool,
}

/// Ingests one bag with `cfg` (checked here; a batch checks it once with [`IngestPlan::new`]
/// and calls [`IngestPlan::ingest_bag`]). `on_frame` is called for every depth frame decoded.
pub fn ingest_bag(
    path: &Path,
    cfg: &IngestConfig,
    on_frame: impl FnMut(),
) -> Result<IngestedEpisode, IngestError> {
    IngestPlan::new(cfg)?.ingest_bag(path, on_frame)
}

/// What the bag brings about its camera, checked once per bag.
struct Camera {
    intrinsics: Intrinsics,
    /// `CameraInfo.header.frame_id`: the source frame of TF lookups.
    frame_id: String,
}

fn camera_of(
    scan: &Scan,
    path: &Path,
    roles: &Roles,
    cfg: &IngestConfig,
) -> Result<Camera, IngestError> {
    let topic_err = |message: String| IngestError::Topic {
        path: path.to_path_buf(),
        topic: roles.camera_info.name.clone(),
        message,
    };
    let info = scan
        .camera_info
        .as_ref()
        .ok_or_else(|| topic_err("no CameraInfo message: intrinsics unknown".into()))?;
    if info.d.iter().any(|d| *d != 0.0) && !cfg.ignore_distortion {
        return Err(topic_err(format!(
            "distortion D = {:?} ({}) is not zero: canopy deprojects with the pinhole model \
             only; record the rectified image (image_rect_raw / aligned_depth_to_color) or set \
             ingest.ignore_distortion = true if D is known to be negligible",
            info.d, info.distortion_model
        )));
    }
    let intrinsics = Intrinsics::from_k(info.width, info.height, &info.k)
        .map_err(|e| topic_err(e.to_string()))?;
    Ok(Camera {
        intrinsics,
        frame_id: info.header.frame_id.clone(),
    })
}

/// The streams pass 1 collected, as tracks to read at a tick's stamp.
struct Streams {
    poses: PoseTrack,
    gripper: Track<f64>,
    /// Commanded target poses, when the pipeline has `action_topic`.
    actions: Option<PoseTrack>,
    /// Colour message index by stamp, when the pipeline has `color_topic`.
    colors: Option<Track<usize>>,
    tf: TfBuffer,
}

impl Streams {
    fn new(scan: Scan, roles: &Roles) -> Streams {
        let colors = scan.color.iter().copied().enumerate().map(|(i, t)| (t, i));
        Streams {
            poses: Track::new(scan.poses),
            gripper: Track::new(scan.gripper),
            actions: roles.action.is_some().then(|| Track::new(scan.actions)),
            colors: roles.color.is_some().then(|| Track::new(colors.collect())),
            tf: scan.tf,
        }
    }
}

/// One tick's state, before its cloud is made.
struct TickState {
    tick: u64,
    stamp_ns: i64,
    state: EeState,
    /// The commanded pose at the tick (`action_topic`), else `None`.
    commanded: Option<Se3>,
}

/// Why a tick was dropped: the reason counted, and an example message for the summary.
struct TickDrop {
    reason: String,
    example: Option<String>,
}

impl TickDrop {
    fn plain(reason: String) -> TickDrop {
        TickDrop {
            reason,
            example: None,
        }
    }
}

impl IngestPlan {
    /// Ingests one bag against this plan. `on_frame` is called for every depth frame decoded.
    pub fn ingest_bag(
        &self,
        path: &Path,
        on_frame: impl FnMut(),
    ) -> Result<IngestedEpisode, IngestError> {
        let cfg = self.config();
        let bag = crate::bag::open(path)?;
        let roles = Roles::resolve(&bag, path, cfg)?;
        let scan = scan(&bag, path, &roles, cfg)?;
        let camera = camera_of(&scan, path, &roles, cfg)?;
        let sampler = self
            .sampler(camera.intrinsics)
            .map_err(|e| IngestError::Topic {
                path: path.to_path_buf(),
                topic: roles.camera_info.name.clone(),
                message: e.to_string(),
            })?;
        let ticks = assign_ticks(&scan.depth, self.rate);
        let mut warnings = bag.warnings().to_vec();
        warnings.extend(super::stamps::stamp_warnings(
            path,
            &roles.depth.name,
            &scan.depth,
        ));
        let streams = Streams::new(scan, &roles);

        let mut drops = DropCounts::default();
        let mut wanted = Vec::new();
        let mut states = Vec::new();
        for tick in &ticks.frames {
            match self.tick_inputs(tick, &streams, &camera) {
                Ok((state, w)) => {
                    states.push(state);
                    wanted.push(w);
                }
                Err(d) => match d.example {
                    Some(e) => drops.add_with_example(&d.reason, || e),
                    None => drops.add(&d.reason),
                },
            }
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
        let kept = keep_clouds(states, &wanted, results, &roles.depth.name, &mut drops);
        let frames = with_actions(kept, cfg.control, &mut drops);
        Ok(IngestedEpisode {
            frames,
            ticks_with_frame: ticks.frames.len() as u64,
            empty_ticks: ticks.empty_ticks,
            superseded_frames: ticks.superseded_frames,
            drops,
            warnings,
            recovered: bag.layout() == Layout::Rosbag2WithoutMetadata,
        })
    }

    /// A tick's state and the messages its cloud is made of, or why the tick is dropped.
    fn tick_inputs(
        &self,
        tick: &TickFrame,
        s: &Streams,
        camera: &Camera,
    ) -> Result<(TickState, Wanted), TickDrop> {
        let t = tick.stamp_ns;
        let p = &self.sync;
        let miss = |stream: &str, m| TickDrop::plain(miss_reason(stream, &m, p.max_age_ns));
        let pose = pose_at(&s.poses, t, p).map_err(|m| miss("ee pose", m))?;
        let gripper = s
            .gripper
            .as_of(t, p.max_age_ns)
            .map_err(|m| miss("gripper", m))?;
        let commanded = match &s.actions {
            Some(track) => Some(pose_at(track, t, p).map_err(|m| miss("action", m))?),
            None => None,
        };
        let color = match &s.colors {
            Some(track) => Some(
                track
                    .as_of(t, p.max_age_ns)
                    .map_err(|m| miss("colour image", m))?,
            ),
            None => None,
        };
        let extrinsic = match &self.extrinsic {
            ExtrinsicSource::Fixed(e) => *e,
            ExtrinsicSource::Tf { base_frame } => {
                let prefix = format!("no tf {base_frame} <- {}", camera.frame_id);
                s.tf.lookup(base_frame, &camera.frame_id, t, p.max_age_ns)
                    .map_err(|e| TickDrop {
                        reason: format!("{prefix}: {}", e.category(p.max_age_ns)),
                        example: Some(format!("tick {}: {e}", tick.tick)),
                    })?
            }
        };
        let extrinsic = extrinsic_of(&extrinsic).map_err(|e| TickDrop {
            reason: "extrinsic is not a rigid transform".into(),
            example: Some(format!("tick {}: {e}", tick.tick)),
        })?;
        let state = TickState {
            tick: tick.tick,
            stamp_ns: t,
            state: EeState { pose, gripper },
            commanded,
        };
        let wanted = Wanted {
            depth: tick.frame,
            color: color.filter(|_| self.config().store_colors),
            extrinsic,
        };
        Ok((state, wanted))
    }
}

/// A frame with a cloud, before its action.
struct Kept {
    record: FrameRecord,
    state: EeState,
    commanded: Option<Se3>,
}

/// The ticks whose frame gave a cloud, in tick order; the others are counted.
fn keep_clouds(
    states: Vec<TickState>,
    wanted: &[Wanted],
    results: Vec<FrameResult>,
    depth_topic: &str,
    drops: &mut DropCounts,
) -> Vec<Kept> {
    let mut kept = Vec::with_capacity(states.len());
    for ((s, w), result) in states.into_iter().zip(wanted).zip(results) {
        match result {
            FrameResult::TooFewPoints { valid, needed } => {
                drops.add_with_example(&format!("too few points (< {needed})"), || {
                    format!(
                        "{}: {valid} valid points in the crop box",
                        message_of_topic(w.depth as u64, depth_topic)
                    )
                });
            }
            FrameResult::Cloud { cloud, colors } => kept.push(Kept {
                record: FrameRecord {
                    tick: s.tick,
                    timestamp_ns: s.stamp_ns,
                    points: cloud.base,
                    colors,
                    state: state_vector(&s.state),
                    action: Vec::new(),
                },
                state: s.state,
                commanded: s.commanded,
            }),
        }
    }
    kept
}

/// Each kept frame's action: from its commanded pose, else from the next kept frame's state
/// (the last frame then has none and is dropped).
fn with_actions(kept: Vec<Kept>, control: ActionKind, drops: &mut DropCounts) -> Vec<FrameRecord> {
    let next_states: Vec<EeState> = kept.iter().skip(1).map(|k| k.state).collect();
    let mut frames = Vec::with_capacity(kept.len());
    for (i, k) in kept.into_iter().enumerate() {
        let target = match (k.commanded, next_states.get(i)) {
            // A commanded pose: its gripper is the current width (the topic has none).
            (Some(a), _) => EeState {
                pose: a,
                gripper: k.state.gripper,
            },
            (None, Some(next)) => *next,
            (None, None) => {
                drops.add(REASON_LAST_FRAME);
                continue;
            }
        };
        let action = match control {
            ActionKind::Absolute => absolute_action(&target).to_vec(),
            ActionKind::Relative => relative_action(&k.state, &target).to_vec(),
        };
        frames.push(FrameRecord { action, ..k.record });
    }
    frames
}
