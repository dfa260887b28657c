//! A trained policy as users (eval, a ROS node) call it: `Policy::load(RUN, best|last|path)` and
//! `predict(last n_obs raw observations) -> the executed action chunk in the base frame`.
//!
//! `predict` runs the canon stage's own code on the raw clouds (the run's `[canon]` estimator,
//! `canon::canonicalize`, `canon::knn`), the run's normalizer, the EMA weights, the head's
//! sampler, and maps the rows back with the last observation's frame T_t
//! (`canon::canonicalize::action_to_base`: T_t·A, or T_t·ΔA·T_t⁻¹ for relative actions).

use std::path::{Path, PathBuf};

use burn::tensor::Device;

use crate::action::{ActionKind, STATE_DIM};
use crate::canon::canonicalize::{action_to_base, canonical_points, canonical_state};
use crate::canon::estimator::{CanonicalFrame, FrameEstimator};
use crate::canon::knn::knn;
use crate::canon::select::estimator_for;
use crate::config::{Estimator, ObsFrame, Pipeline, RotationSource};
use crate::model::ddim::DdimScheduler;
use crate::model::device::DeviceChoice;
use crate::model::learned::RawObservation as LearnedRaw;
use crate::model::policy_net::{HeadSpec, ObsShape, Observation, PolicyNet};
use crate::train::TrainError;
use crate::train::batches::learned_state_row;
use crate::train::checkpoint::{self, Part, Which};
use crate::train::net;
use crate::train::normalize::Normalizer;
use crate::train::run::FrameMode;
use crate::train::run_info::{RunInfo, STATS_FILE};
use crate::train::seeds::{TAG_SAMPLE, stream};

/// One observation step as a robot gives it: the cropped, sampled cloud (N points, base frame,
/// metres) and the EE state (position, quaternion xyzw, gripper width).
#[derive(Debug, Clone, PartialEq)]
pub struct RawObservation {
    pub points: Vec<[f32; 3]>,
    pub state: [f32; STATE_DIM],
}

/// A loaded policy.
pub struct Policy {
    info: RunInfo,
    net: PolicyNet,
    head: HeadSpec,
    scheduler: DdimScheduler,
    normalizer: Normalizer,
    /// The canon stage's estimator (precomputed-rotation runs; a learned run's frames come
    /// from its own VN).
    estimator: Option<Box<dyn FrameEstimator>>,
    device: Device,
    checkpoint: PathBuf,
}

impl Policy {
    /// The EMA weights of checkpoint `which` of run `run`, with the run's normalizer and
    /// canonicalization, on the CPU.
    pub fn load(run: &Path, which: Which) -> Result<Policy, TrainError> {
        Policy::load_on(run, which, DeviceChoice::Cpu)
    }

    /// [`Policy::load`] onto `device` (a GPU needs its cargo feature).
    pub fn load_on(run: &Path, which: Which, device: DeviceChoice) -> Result<Policy, TrainError> {
        let info = RunInfo::load(run)?;
        let normalizer = Normalizer::load(&run.join(STATS_FILE))?;
        let device = device.device()?;
        let net_cfg = net::net_config(&info)?;
        let template = net_cfg.init(&device, 0)?;
        let checkpoint = checkpoint::resolve(run, &which)?;
        let net = checkpoint::load_part(&checkpoint, Part::Ema, template)?;
        let head = net::head_spec(&info)?;
        let scheduler = net::scheduler(&info.train)?;
        let estimator = match info.train.rotation {
            RotationSource::Precomputed => Some(canon_estimator(&info)?),
            RotationSource::Learned => None,
        };
        Ok(Policy {
            info,
            net,
            head,
            scheduler,
            normalizer,
            estimator,
            device,
            checkpoint,
        })
    }

    pub fn info(&self) -> &RunInfo {
        &self.info
    }

    /// The checkpoint directory the weights came from.
    pub fn checkpoint(&self) -> &Path {
        &self.checkpoint
    }

    /// Writes the learned VN rotation estimator (`rotation = "learned"`) as a burnpack file
    /// that `canopy-canon` loads as `[canon] vn_checkpoint` (with `vn_hidden`, `vn_layers` and
    /// `knn` of this run's `[train]` / `encoder_knn`).
    pub fn export_vn(&self, path: &Path) -> Result<(), TrainError> {
        let vn = self.net.vn.as_ref().ok_or_else(|| {
            TrainError::Refused(format!(
                "{}: a precomputed-rotation run has no VN to export",
                self.checkpoint.display()
            ))
        })?;
        Ok(crate::model::weights::save_file(vn, path)?)
    }

    pub fn action_kind(&self) -> ActionKind {
        self.info.action
    }

    pub fn n_obs_steps(&self) -> usize {
        self.info.train.n_obs_steps
    }

    pub fn n_action_steps(&self) -> usize {
        self.info.train.n_action_steps
    }

    /// The executed chunk (prediction rows n_obs − 1 … n_obs + n_action − 2, official
    /// `action_pred[:, To−1 : To−1+n_action]`) in the base frame, from the last `n_obs_steps`
    /// observations (oldest first). The sampler's noise comes from stream `(seed,
    /// TAG_SAMPLE, noise_index)`: the same index gives the same noise.
    pub fn predict(
        &self,
        observations: &[RawObservation],
        seed: u64,
        noise_index: u64,
    ) -> Result<Vec<Vec<f32>>, TrainError> {
        let to = self.n_obs_steps();
        if observations.len() != to {
            return Err(TrainError::Refused(format!(
                "predict: {} observations given, the policy takes the last {to}",
                observations.len()
            )));
        }
        let n = self.info.n_points;
        if let Some((i, o)) = observations
            .iter()
            .enumerate()
            .find(|(_, o)| o.points.len() != n)
        {
            return Err(TrainError::Refused(format!(
                "predict: observation {i} has {} points, the policy was trained on {n}",
                o.points.len()
            )));
        }
        let (obs, last) = match self.info.train.rotation {
            RotationSource::Precomputed => {
                let clouds: Vec<&[[f32; 3]]> =
                    observations.iter().map(|o| o.points.as_slice()).collect();
                let estimator = self.estimator.as_deref().ok_or_else(|| {
                    TrainError::Refused("predict: the run has no canon estimator".into())
                })?;
                let frames = estimator
                    .estimate(&clouds)
                    .map_err(|e| TrainError::Refused(format!("predict: canonical frame: {e}")))?;
                let last = frames
                    .last()
                    .cloned()
                    .ok_or_else(|| TrainError::Refused("predict: no observation".into()))?;
                (self.observation(observations, &frames, &last)?, last)
            }
            RotationSource::Learned => self.learned_observation(observations)?,
        };
        let (h, a) = (self.info.train.horizon, self.info.action.dim());
        let mut rng = stream(seed, TAG_SAMPLE, noise_index);
        let noise = net::normal_tensor(&mut rng, [1, h, a], &self.device);
        let sample = self.net.sample(&obs, &self.head, noise, &self.scheduler)?;
        let rows = crate::model::tensors::read_f32(sample)?;
        let start = to - 1;
        let mut out = Vec::with_capacity(self.n_action_steps());
        for r in start..start + self.n_action_steps() {
            let mut row = rows[r * a..(r + 1) * a].to_vec();
            self.normalizer.action.unapply(&mut row);
            let base = action_to_base(&last, self.info.action, &row)
                .map_err(|e| TrainError::Refused(format!("predict: action row {r}: {e}")))?;
            out.push(base);
        }
        Ok(out)
    }

    /// `rotation = "learned"`: the raw clouds (with their kNN, the canon stage's), states as
    /// position, rotation matrix and normalized gripper, expressed by the network in the frame
    /// its VN estimates from the last cloud; that frame, for mapping the actions back.
    fn learned_observation(
        &self,
        observations: &[RawObservation],
    ) -> Result<(Observation, CanonicalFrame), TrainError> {
        let q = self.info.train.encoder_knn;
        let (mut points, mut neighbors) = (Vec::new(), Vec::new());
        let (mut position, mut rotation, mut gripper) = (Vec::new(), Vec::new(), Vec::new());
        for o in observations {
            let nn =
                knn(&o.points, q).map_err(|e| TrainError::Refused(format!("predict: kNN: {e}")))?;
            points.extend(o.points.iter().flatten());
            neighbors.extend(nn.iter().map(|&i| i64::from(i)));
            let (p, r, g) = learned_state_row(&self.normalizer, &o.state)
                .map_err(|e| TrainError::Refused(format!("predict: state: {e}")))?;
            position.extend(p);
            rotation.extend(r);
            gripper.push(g);
        }
        let raw = LearnedRaw {
            batch: 1,
            n_obs: observations.len(),
            n_points: self.info.n_points,
            q,
            points,
            neighbors,
            state_position: position,
            state_rotation: rotation,
            state_gripper: gripper,
        };
        let FrameMode::Learned { scales, so2 } = FrameMode::of(&self.info, &self.normalizer)?
        else {
            return Err(TrainError::Refused(
                "predict: not a learned-rotation run".into(),
            ));
        };
        let (obs, _, frame) =
            self.net
                .learned_inputs(&raw.tensors(&self.device)?, None, &scales, so2)?;
        let (r, c) = frame
            .to_host()?
            .first()
            .copied()
            .ok_or_else(|| TrainError::Refused("predict: the VN returned no frame".into()))?;
        Ok((
            obs,
            CanonicalFrame {
                rotation: r,
                translation: c,
                flags: 0,
            },
        ))
    }

    /// The network's input: normalized points, first-q neighbours and states of the observation
    /// steps, each in its own frame (`obs_frame = own`) or in the last one's.
    fn observation(
        &self,
        observations: &[RawObservation],
        frames: &[CanonicalFrame],
        last: &CanonicalFrame,
    ) -> Result<Observation, TrainError> {
        let q = self.info.train.encoder_knn;
        let q_stored = self.info.q_stored;
        let (mut points, mut neighbors, mut states) = (Vec::new(), Vec::new(), Vec::new());
        for (o, own) in observations.iter().zip(frames) {
            let frame = match self.info.train.obs_frame {
                ObsFrame::Own => own,
                ObsFrame::Last => last,
            };
            let cloud = canonical_points(frame, &o.points);
            let nn = knn(&cloud, q_stored)
                .map_err(|e| TrainError::Refused(format!("predict: kNN: {e}")))?;
            for p in &cloud {
                let mut v = p.to_vec();
                self.normalizer.points.apply(&mut v);
                points.extend(v);
            }
            for point in nn.chunks_exact(q_stored) {
                neighbors.extend(point[..q].iter().map(|&i| i64::from(i)));
            }
            let mut s = canonical_state(frame, &o.state)
                .map_err(|e| TrainError::Refused(format!("predict: state: {e}")))?
                .to_vec();
            self.normalizer.state.apply(&mut s);
            states.extend(s);
        }
        let shape = ObsShape {
            batch: 1,
            n_obs: observations.len(),
            n_points: self.info.n_points,
            q,
            state_dim: STATE_DIM,
        };
        Ok(Observation::from_host(
            shape,
            &points,
            &neighbors,
            &states,
            &self.device,
        )?)
    }
}

/// The run's canon estimator: the one its datasets were canonicalized with, rebuilt from the
/// pipeline text they recorded (a `vn` estimator's weights must hash as they did then).
fn canon_estimator(info: &RunInfo) -> Result<Box<dyn FrameEstimator>, TrainError> {
    if info.canon.estimator != Estimator::Vn {
        return estimator_for(&info.canon)
            .map_err(|e| TrainError::Refused(format!("canon estimator: {e}")));
    }
    let pipeline = Pipeline::from_toml(&info.canon_pipeline, Path::new("run.json canon_pipeline"))
        .map_err(|e| TrainError::Refused(format!("run.json canon_pipeline: {e}")))?;
    let est = crate::cli::canon::vn_estimator(&pipeline)
        .map_err(|e| TrainError::Refused(format!("vn canon estimator: {e}")))?
        .ok_or_else(|| TrainError::Refused("vn canon estimator missing".into()))?;
    let now = est.describe().weights_sha256().map(str::to_string);
    if now != info.canon_weights_sha256 {
        return Err(TrainError::Refused(format!(
            "the vn canon weights hash {:?} now, {:?} when the datasets were made",
            now, info.canon_weights_sha256
        )));
    }
    Ok(est)
}
