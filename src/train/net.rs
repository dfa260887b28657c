//! What a run's `[train]` config means for the model: the network's sizes, the head, the DDIM
//! scheduler, and the noise every step and validation window draws.

use burn::tensor::{DType, Device, Tensor, TensorData};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::TrainError;
use super::run_info::RunInfo;
use crate::action::{ActionKind, STATE_DIM};
use crate::config::{Head, PredictionType, RotationSource, TrainConfig};
use crate::model::VnEstimatorConfig;
use crate::model::ddim::{DdimConfig, DdimScheduler, Prediction};
use crate::model::encoder::AggEncoderConfig;
use crate::model::policy_net::{HeadKind, HeadSpec, LossKind, PolicyNetConfig, TrainTimes};

/// The network of a `[train]` config for `action` actions and canopy's 8-D state.
pub fn net_config_for(train: &TrainConfig, action: ActionKind) -> PolicyNetConfig {
    PolicyNetConfig {
        state_dim: STATE_DIM,
        action_dim: action.dim(),
        n_obs_steps: train.n_obs_steps,
        horizon: train.horizon,
        encoder: AggEncoderConfig {
            hidden: train.encoder_hidden,
            q: train.encoder_knn,
        },
        down_dims: train.down_dims.clone(),
        kernel_size: train.kernel_size,
        n_groups: train.n_groups,
        step_embed_dim: train.step_embed_dim,
        vn: (train.rotation == RotationSource::Learned).then_some(VnEstimatorConfig {
            hidden: train.vn_hidden,
            layers: train.vn_layers,
            k: train.encoder_knn,
        }),
    }
}

/// The network of a run.
pub fn net_config(info: &RunInfo) -> Result<PolicyNetConfig, TrainError> {
    if info.train.encoder_knn > info.q_stored {
        return Err(TrainError::Refused(format!(
            "train.encoder_knn = {} but the datasets store {} neighbours per point (canon.knn)",
            info.train.encoder_knn, info.q_stored
        )));
    }
    Ok(net_config_for(&info.train, info.action))
}

/// Head and loss: L1 for absolute actions, MSE for relative ones (official).
pub fn head_spec_for(train: &TrainConfig, action: ActionKind) -> HeadSpec {
    HeadSpec {
        kind: match train.head {
            Head::Diffusion => HeadKind::Diffusion,
            Head::FlowMatching => HeadKind::FlowMatching {
                steps: train.num_inference_steps,
            },
        },
        loss: match action {
            ActionKind::Absolute => LossKind::L1,
            ActionKind::Relative => LossKind::Mse,
        },
    }
}

pub fn head_spec(info: &RunInfo) -> Result<HeadSpec, TrainError> {
    Ok(head_spec_for(&info.train, info.action))
}

/// The official DDIM scheduler with the run's steps and prediction type, inference timesteps
/// set (flow matching uses only its `num_train_timesteps`).
pub fn scheduler(train: &TrainConfig) -> Result<DdimScheduler, TrainError> {
    let mut s = DdimScheduler::new(DdimConfig {
        num_train_timesteps: train.num_train_timesteps,
        prediction: match train.prediction {
            PredictionType::Sample => Prediction::Sample,
            PredictionType::Epsilon => Prediction::Epsilon,
        },
        ..DdimConfig::default()
    })?;
    s.set_timesteps(train.num_inference_steps)?;
    Ok(s)
}

/// `--summary`: parameters per module of a config's network (no data needed).
pub fn parameter_counts(
    train: &TrainConfig,
    action: ActionKind,
) -> Result<Vec<(String, usize)>, TrainError> {
    let net = net_config_for(train, action).init(&Device::flex(), 0)?;
    Ok(net
        .param_counts()
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect())
}

/// Standard normal values (Box–Muller on the stream's uniforms, f64 math, f32 out).
pub fn normal_values(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n + 1);
    while out.len() < n {
        // (0, 1]: ln never sees 0.
        let u1 = 1.0 - rng.random::<f64>();
        let u2 = rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let a = std::f64::consts::TAU * u2;
        out.push((r * a.cos()) as f32);
        out.push((r * a.sin()) as f32);
    }
    out.truncate(n);
    out
}

/// A `[B, H, A]` tensor of standard normal noise from one stream.
pub fn normal_tensor(rng: &mut ChaCha8Rng, dims: [usize; 3], device: &Device) -> Tensor<3> {
    let n = dims.iter().product();
    Tensor::from_data(
        TensorData::new(normal_values(rng, n), dims),
        (device, DType::F32),
    )
}

/// The noise levels of B windows from one uniform `u` in [0, 1) each: a DDIM timestep
/// `floor(u · T)` or a flow time τ = u.
fn times_from_uniform(head: &HeadSpec, num_train_timesteps: usize, u: &[f64]) -> TrainTimes {
    match head.kind {
        HeadKind::Diffusion => TrainTimes::Steps(
            u.iter()
                .map(|&u| ((u * num_train_timesteps as f64) as usize).min(num_train_timesteps - 1))
                .collect(),
        ),
        HeadKind::FlowMatching { .. } => TrainTimes::Tau(u.iter().map(|&u| u as f32).collect()),
    }
}

/// One training step's draws, on the host: noise `[B, H, A]` (stream `noise`) and one uniform
/// per window (stream `times`), handed out by window range (the step's shards).
pub struct StepDraw {
    noise: Vec<f32>,
    uniform: Vec<f64>,
    /// H · A: noise values per window.
    per_window: usize,
    horizon: usize,
    action_dim: usize,
}

impl StepDraw {
    /// The draws of a `[B, H, A]` step.
    pub fn new(noise: &mut ChaCha8Rng, times: &mut ChaCha8Rng, dims: [usize; 3]) -> StepDraw {
        let uniform: Vec<f64> = (0..dims[0]).map(|_| times.random::<f64>()).collect();
        StepDraw {
            noise: normal_values(noise, dims.iter().product()),
            uniform,
            per_window: dims[1] * dims[2],
            horizon: dims[1],
            action_dim: dims[2],
        }
    }

    /// The noise `[len, H, A]` and times of windows `rows` (within `0..B`).
    pub fn rows(
        &self,
        rows: std::ops::Range<usize>,
        head: &HeadSpec,
        num_train_timesteps: usize,
        device: &Device,
    ) -> (Tensor<3>, TrainTimes) {
        let values = self.noise[rows.start * self.per_window..rows.end * self.per_window].to_vec();
        let dims = [rows.len(), self.horizon, self.action_dim];
        (
            Tensor::from_data(TensorData::new(values, dims), (device, DType::F32)),
            times_from_uniform(head, num_train_timesteps, &self.uniform[rows]),
        )
    }
}

/// Noise and time per window, each window from its own stream (validation: the same window
/// gets the same draw at every checkpoint, whatever the batch it falls in).
pub fn draw_per_window(
    streams: impl Iterator<Item = ChaCha8Rng>,
    dims: [usize; 3],
    head: &HeadSpec,
    num_train_timesteps: usize,
    device: &Device,
) -> (Tensor<3>, TrainTimes) {
    let per = dims[1] * dims[2];
    let mut values = Vec::with_capacity(dims[0] * per);
    let mut u = Vec::with_capacity(dims[0]);
    for mut rng in streams.take(dims[0]) {
        values.extend(normal_values(&mut rng, per));
        u.push(rng.random::<f64>());
    }
    let noise = Tensor::from_data(TensorData::new(values, dims), (device, DType::F32));
    (noise, times_from_uniform(head, num_train_timesteps, &u))
}
