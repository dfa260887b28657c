//! One bag -> one episode (ARCHITECTURE.md "Time alignment", "Actions", "Extrinsics"), in steps:
//! open and resolve the roles, pass 1 ([`scan`]), the camera the bag brings, the ticks, each
//! tick's inputs, pass 2 ([`sample_frames`]), the kept clouds, their actions.
//!
//! Frames stream (issue 12 item 5): pass 2 hands each cloud on in tick order, its action is
//! made as soon as the next kept frame's state is known (one frame of look-ahead), and the
//! finished frame goes to the caller's sink (a part's writer), so memory does not grow with
//! the bag; only the per-tick states (a few hundred bytes a tick) are held.

use std::path::Path;

use super::IngestError;
use super::frames::{FrameResult, FrameWork, Wanted, sample_frames};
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

/// What one bag gave, its frames held (for tests and small bags; a batch streams them,
/// [`IngestPlan::stream_bag`]).
#[derive(Debug, Clone)]
pub struct IngestedEpisode {
    pub frames: Vec<FrameRecord>,
    /// Everything else the bag gave (`summary.frames` = `frames.len()`).
    pub summary: StreamedEpisode,
}

/// What one bag gave besides its frames, which went to a sink.
#[derive(Debug, Clone)]
pub struct StreamedEpisode {
    /// Frames handed to the sink.
    pub frames: u64,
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
    /// Ingests one bag against this plan, its frames collected. `on_frame` is called for every
    /// depth frame decoded.
    pub fn ingest_bag(
        &self,
        path: &Path,
        on_frame: impl FnMut(),
    ) -> Result<IngestedEpisode, IngestError> {
        let mut frames = Vec::new();
        let summary = self.stream_bag(path, on_frame, |f| {
            frames.push(f);
            Ok(())
        })?;
        Ok(IngestedEpisode { frames, summary })
    }

    /// Ingests one bag against this plan, handing each finished frame to `sink` in frame
    /// order. `on_frame` is called for every depth frame decoded.
    pub fn stream_bag(
        &self,
        path: &Path,
        on_frame: impl FnMut(),
        sink: impl FnMut(FrameRecord) -> Result<(), IngestError>,
    ) -> Result<StreamedEpisode, IngestError> {
        self.prepare_bag(path)?.stream(on_frame, sink)
    }

    /// Everything before pass 2: open the bag, resolve its roles, pass 1, its camera, the
    /// ticks and each tick's inputs (a batch runs this beside the input's hash, `batch`).
    pub(crate) fn prepare_bag<'p>(
        &'p self,
        path: &'p Path,
    ) -> Result<PreparedBag<'p>, IngestError> {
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
        Ok(PreparedBag {
            plan: self,
            path,
            bag,
            roles,
            sampler,
            wanted,
            states,
            drops,
            warnings,
            ticks_with_frame: ticks.frames.len() as u64,
            empty_ticks: ticks.empty_ticks,
            superseded_frames: ticks.superseded_frames,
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

/// One bag after pass 1: what pass 2 reads and what each chosen frame's record is made of.
pub(crate) struct PreparedBag<'p> {
    plan: &'p IngestPlan,
    path: &'p Path,
    bag: crate::bag::Bag,
    roles: Roles,
    sampler: crate::cloud::FrameSampler,
    wanted: Vec<Wanted>,
    states: Vec<TickState>,
    drops: DropCounts,
    warnings: Vec<String>,
    ticks_with_frame: u64,
    empty_ticks: u64,
    superseded_frames: u64,
}

impl PreparedBag<'_> {
    /// Pass 2 and the actions: each finished frame to `sink` in frame order; `on_frame` is
    /// called for every depth frame decoded.
    pub(crate) fn stream(
        self,
        mut on_frame: impl FnMut(),
        mut sink: impl FnMut(FrameRecord) -> Result<(), IngestError>,
    ) -> Result<StreamedEpisode, IngestError> {
        let PreparedBag {
            plan,
            path,
            bag,
            roles,
            sampler,
            wanted,
            states,
            mut drops,
            warnings,
            ticks_with_frame,
            empty_ticks,
            superseded_frames,
        } = self;
        let cfg = plan.config();
        let mut actions = Actions {
            control: cfg.control,
            pending: None,
            frames: 0,
        };
        sample_frames(
            &bag,
            &FrameWork::new(path, &roles, &sampler, cfg.depth_scale, &wanted),
            plan.frame_workers(),
            |slot, result| {
                on_frame();
                let (Some(s), Some(w)) = (states.get(slot), wanted.get(slot)) else {
                    return Ok(());
                };
                match keep_cloud(s, w, result, &roles.depth.name, &mut drops) {
                    Some(kept) => actions.push(kept, &mut sink),
                    None => Ok(()),
                }
            },
        )?;
        let frames = actions.finish(&mut drops, &mut sink)?;
        Ok(StreamedEpisode {
            frames,
            ticks_with_frame,
            empty_ticks,
            superseded_frames,
            drops,
            warnings,
            recovered: bag.layout() == Layout::Rosbag2WithoutMetadata,
        })
    }
}

/// A frame with a cloud, before its action.
struct Kept {
    record: FrameRecord,
    state: EeState,
    commanded: Option<Se3>,
}

/// The tick's frame with its cloud, or `None` when it gave none (counted).
fn keep_cloud(
    s: &TickState,
    w: &Wanted,
    result: FrameResult,
    depth_topic: &str,
    drops: &mut DropCounts,
) -> Option<Kept> {
    match result {
        FrameResult::TooFewPoints { valid, needed } => {
            drops.add_with_example(&format!("too few points (< {needed})"), || {
                format!(
                    "{}: {valid} valid points in the crop box",
                    message_of_topic(w.depth as u64, depth_topic)
                )
            });
            None
        }
        FrameResult::Cloud { cloud, colors } => Some(Kept {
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

/// Each kept frame's action: from its commanded pose, else from the next kept frame's state
/// (the last frame then has none and is dropped). Holds one frame until the next arrives.
struct Actions {
    control: ActionKind,
    pending: Option<Kept>,
    /// Frames handed on.
    frames: u64,
}

impl Actions {
    fn emit(
        &mut self,
        k: Kept,
        target: EeState,
        sink: &mut impl FnMut(FrameRecord) -> Result<(), IngestError>,
    ) -> Result<(), IngestError> {
        let action = match self.control {
            ActionKind::Absolute => absolute_action(&target).to_vec(),
            ActionKind::Relative => relative_action(&k.state, &target).to_vec(),
        };
        self.frames += 1;
        sink(FrameRecord { action, ..k.record })
    }

    /// A commanded pose as a target: its gripper is the current width (the topic has none).
    fn commanded(k: &Kept) -> Option<EeState> {
        k.commanded.map(|a| EeState {
            pose: a,
            gripper: k.state.gripper,
        })
    }

    /// The next kept frame: the one before it now has its action.
    fn push(
        &mut self,
        next: Kept,
        sink: &mut impl FnMut(FrameRecord) -> Result<(), IngestError>,
    ) -> Result<(), IngestError> {
        let next_state = next.state;
        if let Some(k) = self.pending.replace(next) {
            let target = Actions::commanded(&k).unwrap_or(next_state);
            self.emit(k, target, sink)?;
        }
        Ok(())
    }

    /// The last kept frame: handed on with a commanded pose, else dropped and counted.
    fn finish(
        mut self,
        drops: &mut DropCounts,
        sink: &mut impl FnMut(FrameRecord) -> Result<(), IngestError>,
    ) -> Result<u64, IngestError> {
        if let Some(k) = self.pending.take() {
            match Actions::commanded(&k) {
                Some(target) => self.emit(k, target, sink)?,
                None => drops.add(REASON_LAST_FRAME),
            }
        }
        Ok(self.frames)
    }
}
