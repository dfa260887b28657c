//! The policy network of the Canonical Policy (issue 10 "Model"; spec: tests/parity/README.md):
//! the aggregation encoder of each observation step's canonical cloud and the state MLP of its
//! state make the U-Net's global condition; the `ConditionalUnet1D` denoises an action chunk
//! `[B, H, A]` under one of two heads:
//!
//! - **diffusion** (official): the DDIM scheduler's `add_noise` for training, its `step` for
//!   sampling (`diffusion_canonical_unet_policy.py` 228-306 and 114-155), prediction `sample`
//!   (official) or `epsilon` from the scheduler's config;
//! - **flow matching** ([`super::flow`]): velocity regression on the linear noise→data path,
//!   Euler sampling.
//!
//! The loss is L1 for absolute actions, MSE for relative ones (official
//! `diffusion_canonical_unet_policy.py` 303 and `..._rel_policy.py` 301), averaged over the
//! valid (mask = 1) rows and all action dims. The official loss averages over every row (its
//! `loss_mask` is the inpainting mask, all ones): canopy masks the rows that window padding
//! repeated (issue 10 "Windows").
//!
//! Inputs are what the trainer's batches hold: normalized canonical clouds, their kNN, normalized
//! canonical states, normalized actions (ARCHITECTURE.md "Trainer"). The clouds are used as
//! they come (canonical clouds are decentred by the canon stage before normalization).
//!
//! `rotation = "learned"`: [`learned_frame`] (the VN estimator's frame of a window's last
//! observation cloud, differentiable) and [`points_to_frame`]; [`super::learned`] expresses a
//! window's raw observations and targets in that frame (`PolicyNet::learned_inputs`), and what
//! it returns goes through the same [`PolicyNet::condition`], [`PolicyNet::loss`] and
//! [`PolicyNet::sample`] as precomputed batches.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::ModelError;
use super::ddim::{DdimScheduler, Prediction};
use super::encoder::{AggEncoder, AggEncoderConfig, STATE_MLP_WIDTH, StateMlp, StateMlpConfig};
use super::flow;
use super::tensors::read_f32;
use super::unet::{ConditionalUnet1D, ConditionalUnet1DConfig};
use super::vn_net::{VnEstimator, VnEstimatorConfig, z_rotation};

/// The whole network's hyper-parameters (the official ones from [`PolicyNetConfig::official`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyNetConfig {
    /// S: canopy's canonical state is 8-D (the official one 9-D).
    pub state_dim: usize,
    /// A: 10 for absolute actions, 7 for relative ones.
    pub action_dim: usize,
    /// To: observation steps per window (2).
    pub n_obs_steps: usize,
    /// H: action rows per window (16).
    pub horizon: usize,
    pub encoder: AggEncoderConfig,
    /// U-Net channels per level (`[128, 256, 384]`).
    pub down_dims: Vec<usize>,
    pub kernel_size: usize,
    pub n_groups: usize,
    /// `diffusion_step_embed_dim` (128).
    pub step_embed_dim: usize,
    /// The VN rotation estimator (`rotation = "learned"`); `None` with precomputed frames.
    pub vn: Option<VnEstimatorConfig>,
}

impl PolicyNetConfig {
    /// The official sizes (tests/parity/README.md, "Parameter counts at the official sizes";
    /// `train_canonical_diffusion_unet_abs.yaml` 27-40, 60-64), precomputed rotation.
    pub fn official(state_dim: usize, action_dim: usize) -> Self {
        let unet = ConditionalUnet1DConfig::default();
        Self {
            state_dim,
            action_dim,
            n_obs_steps: 2,
            horizon: 16,
            encoder: AggEncoderConfig::default(),
            down_dims: unet.down_dims,
            kernel_size: unet.kernel_size,
            n_groups: unet.n_groups,
            step_embed_dim: unet.step_embed_dim,
            vn: None,
        }
    }

    /// One observation step's feature: `cat[xyz_feat (D), state_feat (64)]`
    /// (`canonical_extractor.py` 150).
    pub fn obs_feature_dim(&self) -> usize {
        self.encoder.hidden + STATE_MLP_WIDTH
    }

    /// The U-Net's `global_cond_dim`: To · (D + 64) (256 officially).
    pub fn global_cond_dim(&self) -> usize {
        self.n_obs_steps * self.obs_feature_dim()
    }

    pub fn unet_config(&self) -> ConditionalUnet1DConfig {
        ConditionalUnet1DConfig {
            input_dim: self.action_dim,
            global_cond_dim: self.global_cond_dim(),
            step_embed_dim: self.step_embed_dim,
            down_dims: self.down_dims.clone(),
            kernel_size: self.kernel_size,
            n_groups: self.n_groups,
        }
    }

    pub fn validate(&self) -> Result<(), ModelError> {
        if self.state_dim == 0 || self.action_dim == 0 || self.n_obs_steps == 0 {
            return Err(ModelError::Config(format!(
                "policy: state_dim, action_dim and n_obs_steps must be >= 1 (got {}, {}, {})",
                self.state_dim, self.action_dim, self.n_obs_steps
            )));
        }
        let factor = 1usize << self.down_dims.len().saturating_sub(1);
        if self.horizon == 0 || !self.horizon.is_multiple_of(factor) {
            return Err(ModelError::Config(format!(
                "policy: horizon {} must be a positive multiple of {factor} (2^(levels - 1) for \
                 the U-Net's skips)",
                self.horizon
            )));
        }
        self.encoder.validate()?;
        if let Some(vn) = &self.vn {
            vn.validate()?;
        }
        self.unet_config().validate()
    }

    /// A fresh network, f32 on `device`, every weight a function of `seed` alone: four
    /// sub-seeds drawn from `ChaCha8Rng::seed_from_u64(seed)` (encoder, state MLP, U-Net, VN),
    /// the encoder, state MLP and VN with their own seeded inits, the U-Net's burn init
    /// replaced by PyTorch's default init drawn on the host ([`TorchInit`]).
    pub fn init(&self, device: &Device, seed: u64) -> Result<PolicyNet, ModelError> {
        self.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let seeds: [u64; 4] = std::array::from_fn(|_| rng.random::<u64>());
        let encoder = self.encoder.init(device, seeds[0])?;
        let state_mlp = StateMlpConfig::new(self.state_dim).init(device, seeds[1])?;
        let unet = self
            .unet_config()
            .init(device)?
            .map(&mut TorchInit::new(seeds[2]));
        let vn = match &self.vn {
            Some(c) => Some(c.init(device, seeds[3])?),
            None => None,
        };
        Ok(PolicyNet {
            encoder,
            state_mlp,
            unet,
            vn,
            n_obs_steps: self.n_obs_steps,
            horizon: self.horizon,
            action_dim: self.action_dim,
        })
    }
}

/// The observations of a batch of windows, each observation step's values in its frame.
#[derive(Debug, Clone)]
pub struct Observation {
    /// `[B, To, N, 3]` normalized canonical clouds.
    pub points: Tensor<4>,
    /// `[B, To, N, q]` kNN indices into the same cloud (the point itself included).
    pub neighbors: Tensor<4, Int>,
    /// `[B, To, S]` normalized canonical states.
    pub state: Tensor<3>,
}

/// The sizes of an [`Observation`] held on the host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObsShape {
    pub batch: usize,
    pub n_obs: usize,
    pub n_points: usize,
    pub q: usize,
    pub state_dim: usize,
}

impl Observation {
    /// From row-major host values (the trainer's `Batch` fields): `points` B·To·N·3,
    /// `neighbors` B·To·N·q (each in `0..N`, checked), `state` B·To·S.
    pub fn from_host(
        shape: ObsShape,
        points: &[f32],
        neighbors: &[i64],
        state: &[f32],
        device: &Device,
    ) -> Result<Self, ModelError> {
        let ObsShape {
            batch: b,
            n_obs: to,
            n_points: n,
            q,
            state_dim: s,
        } = shape;
        let check = |what: &'static str, len: usize, dims: Vec<usize>| {
            let want: usize = dims.iter().product();
            if len != want || want == 0 {
                return Err(ModelError::Shape {
                    what,
                    expected: format!("{dims:?} = {want} values (all sizes >= 1)"),
                    got: vec![len],
                });
            }
            Ok(())
        };
        check("observation points", points.len(), vec![b, to, n, 3])?;
        check("observation neighbors", neighbors.len(), vec![b, to, n, q])?;
        check("observation state", state.len(), vec![b, to, s])?;
        let mut idx = Vec::with_capacity(neighbors.len());
        for (pos, &j) in neighbors.iter().enumerate() {
            let ok = usize::try_from(j).ok().filter(|&j| j < n);
            let j = ok.and_then(|j| i32::try_from(j).ok());
            match j {
                Some(j) => idx.push(j),
                None => {
                    return Err(ModelError::Shape {
                        what: "observation neighbor index (window, step, point, slot)",
                        expected: format!("an index in 0..{n}"),
                        got: vec![pos / (to * n * q), pos / (n * q) % to, pos / q % n, pos % q],
                    });
                }
            }
        }
        Ok(Self {
            points: Tensor::from_data(
                TensorData::new(points.to_vec(), [b, to, n, 3]),
                (device, DType::F32),
            ),
            neighbors: Tensor::from_data(TensorData::new(idx, [b, to, n, q]), device),
            state: Tensor::from_data(
                TensorData::new(state.to_vec(), [b, to, s]),
                (device, DType::F32),
            ),
        })
    }
}

/// Which head denoises the action chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeadKind {
    /// DDIM (the scheduler's config says what the network predicts; the scheduler's
    /// `set_timesteps` says how many sampling steps).
    Diffusion,
    /// Flow matching with `steps` Euler steps at sampling.
    FlowMatching { steps: usize },
}

/// The per-element loss: L1 for absolute actions, MSE for relative ones (official).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LossKind {
    L1,
    Mse,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeadSpec {
    pub kind: HeadKind,
    pub loss: LossKind,
}

/// The noise level of each window of a training batch.
#[derive(Debug, Clone, PartialEq)]
pub enum TrainTimes {
    /// Diffusion: a timestep in `0..num_train_timesteps` per window (official: uniform,
    /// `diffusion_canonical_unet_policy.py` 260-263).
    Steps(Vec<usize>),
    /// Flow matching: τ in `[0, 1]` per window.
    Tau(Vec<f32>),
}

/// What a training loss compares against, for a batch of B windows.
#[derive(Debug, Clone)]
pub struct LossInputs {
    /// `[B, H, A]` the normalized action chunk x0.
    pub target: Tensor<3>,
    /// `[B, H]`: 1 for a row of the episode, 0 for a padding row.
    pub mask: Tensor<2>,
    /// `[B, H, A]` standard normal noise ε.
    pub noise: Tensor<3>,
    pub times: TrainTimes,
}

/// Encoder + state MLP + U-Net (+ the VN estimator with `rotation = "learned"`).
#[derive(Module, Debug)]
pub struct PolicyNet {
    /// `obs_encoder.xyz_extractor`.
    pub encoder: AggEncoder,
    /// `obs_encoder.state_mlp`.
    pub state_mlp: StateMlp,
    /// `model`.
    pub unet: ConditionalUnet1D,
    /// `obs_encoder.equiv_extractor` + `obs_encoder.rot_predictor`.
    pub vn: Option<VnEstimator>,
    pub n_obs_steps: usize,
    pub horizon: usize,
    pub action_dim: usize,
}

impl PolicyNet {
    /// The U-Net's global condition `[B, To · (D + 64)]`: per window and observation step
    /// `cat[encoder(points), state_mlp(state)]`, the steps in time order:
    /// `[xyz_0, state_0, xyz_1, state_1, ...]`. Official: the observations are flattened
    /// window-major to `[B · To, ...]` (`diffusion_canonical_unet_policy.py` 246, `x[:, :To]
    /// .reshape(-1, ...)`), each row's feature is `cat[xyz_feat, state_feat]`
    /// (`canonical_extractor.py` 150) and `final_feat.reshape(B, -1)` (policy 250) puts the
    /// steps of a window side by side.
    ///
    /// The observations are frame-expressed and normalized: a precomputed batch, or (with a
    /// VN, `rotation = "learned"`) what `learned_inputs` made of the raw ones.
    pub fn condition(&self, obs: &Observation) -> Result<Tensor<2>, ModelError> {
        let [b, to, n] = self.check_obs(obs)?;
        let q = obs.neighbors.dims()[3];
        let s = obs.state.dims()[2];
        let points = obs.points.clone().reshape([b * to, n, 3]);
        let neighbors = obs.neighbors.clone().reshape([b * to, n, q]);
        let xyz = self.encoder.forward(points, neighbors)?;
        let state = self
            .state_mlp
            .forward(obs.state.clone().reshape([b * to, s]))?;
        let feat = Tensor::cat(vec![xyz, state], 1);
        let width = feat.dims()[1];
        Ok(feat.reshape([b, to * width]))
    }

    /// The training loss, a scalar `[1]` (differentiable on an autodiff device): the masked
    /// mean ([`masked_mean`]) of the head's error.
    ///
    /// - Diffusion: `x_t = sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε` (the scheduler's `add_noise`, its
    ///   f32 coefficients gathered per window), the U-Net at timestep t; the target is x0
    ///   (`Prediction::Sample`) or ε (`Epsilon`) (policy 267-287).
    /// - Flow matching: `x_τ = (1 − τ) ε + τ x0`, the U-Net at `τ · num_train_timesteps`, the
    ///   target `x0 − ε`.
    pub fn loss(
        &self,
        obs: &Observation,
        inputs: LossInputs,
        head: &HeadSpec,
        scheduler: &DdimScheduler,
    ) -> Result<Tensor<1>, ModelError> {
        let LossInputs {
            target,
            mask,
            noise,
            times,
        } = inputs;
        let [b, h, _] = self.check_actions("loss target", &target)?;
        if self.check_actions("loss noise", &noise)? != target.dims() {
            return Err(ModelError::Shape {
                what: "loss noise (the target's shape)",
                expected: format!("{:?}", target.dims()),
                got: noise.dims().to_vec(),
            });
        }
        if mask.dims() != [b, h] {
            return Err(ModelError::Shape {
                what: "loss mask",
                expected: format!("[{b}, {h}]"),
                got: mask.dims().to_vec(),
            });
        }
        let [ob, _, _] = self.check_obs(obs)?;
        if ob != b {
            return Err(ModelError::Shape {
                what: "observation batch (the target's B)",
                expected: format!("{b}"),
                got: vec![ob],
            });
        }
        let cond = self.condition(obs)?;
        let n_train = scheduler.config().num_train_timesteps;
        let (pred, goal) = match (head.kind, times) {
            (HeadKind::Diffusion, TrainTimes::Steps(t)) => {
                check_len("diffusion timesteps", t.len(), b)?;
                let (sa, sb) = noise_coefficients(scheduler, &t)?;
                let x_t = target.clone() * flow::per_sample(&target, &sa)
                    + noise.clone() * flow::per_sample(&target, &sb);
                let steps: Vec<f32> = t.iter().map(|&t| t as f32).collect();
                let pred = self
                    .unet
                    .forward(x_t, timesteps(&steps, &cond.device()), cond)?;
                let goal = match scheduler.config().prediction {
                    Prediction::Sample => target,
                    Prediction::Epsilon => noise,
                };
                (pred, goal)
            }
            (HeadKind::FlowMatching { .. }, TrainTimes::Tau(tau)) => {
                check_len("flow-matching tau", tau.len(), b)?;
                if let Some(bad) = tau.iter().find(|t| !(0.0..=1.0).contains(*t)) {
                    return Err(ModelError::Config(format!(
                        "flow-matching tau {bad} outside [0, 1]"
                    )));
                }
                let x = flow::interpolate(target.clone(), noise.clone(), &tau);
                let steps: Vec<f32> = tau.iter().map(|&t| t * n_train as f32).collect();
                let pred = self
                    .unet
                    .forward(x, timesteps(&steps, &cond.device()), cond)?;
                (pred, flow::velocity_target(target, noise))
            }
            (kind, times) => {
                return Err(ModelError::Config(format!(
                    "training times {} do not fit the {kind:?} head",
                    match times {
                        TrainTimes::Steps(_) => "Steps",
                        TrainTimes::Tau(_) => "Tau",
                    }
                )));
            }
        };
        Ok(masked_mean(pred - goal, mask, head.loss))
    }

    /// The normalized action chunk `[B, H, A]` sampled from `noise` `[B, H, A]`: DDIM over the
    /// scheduler's inference timesteps ([`ddim_sample`]; `set_timesteps` first), or flow
    /// matching's Euler steps ([`flow::euler`]). The condition is computed once.
    pub fn sample(
        &self,
        obs: &Observation,
        head: &HeadSpec,
        noise: Tensor<3>,
        scheduler: &DdimScheduler,
    ) -> Result<Tensor<3>, ModelError> {
        let [b, _, _] = self.check_actions("sample noise", &noise)?;
        let [ob, _, _] = self.check_obs(obs)?;
        if ob != b {
            return Err(ModelError::Shape {
                what: "observation batch (the noise's B)",
                expected: format!("{b}"),
                got: vec![ob],
            });
        }
        let cond = self.condition(obs)?;
        let device = cond.device();
        match head.kind {
            HeadKind::Diffusion => ddim_sample(scheduler, noise, |x, t| {
                self.unet
                    .forward(x, timesteps(&[t as f32], &device), cond.clone())
            }),
            HeadKind::FlowMatching { steps } => {
                let scale = scheduler.config().num_train_timesteps as f32;
                flow::euler(noise, steps, |x, tau| {
                    self.unet
                        .forward(x, timesteps(&[tau * scale], &device), cond.clone())
                })
            }
        }
    }

    /// Parameters per module: encoder, state_mlp, unet (and vn_encoder, vn_regressor with a VN).
    pub fn param_counts(&self) -> Vec<(&'static str, usize)> {
        let mut counts = vec![
            ("encoder", self.encoder.num_params()),
            ("state_mlp", self.state_mlp.num_params()),
            ("unet", self.unet.num_params()),
        ];
        if let Some(vn) = &self.vn {
            counts.push(("vn_encoder", vn.encoder.num_params()));
            counts.push(("vn_regressor", vn.regressor.num_params()));
        }
        counts
    }

    /// Checks `[B, To, N, 3]`, `[B, To, N, q]`, `[B, To, S]`; returns `[B, To, N]`.
    fn check_obs(&self, obs: &Observation) -> Result<[usize; 3], ModelError> {
        let [b, to, n, three] = obs.points.dims();
        let s = self.state_mlp.state_dim();
        if b == 0 || n == 0 || three != 3 || to != self.n_obs_steps {
            return Err(ModelError::Shape {
                what: "observation points",
                expected: format!("[B >= 1, {}, N >= 1, 3]", self.n_obs_steps),
                got: vec![b, to, n, three],
            });
        }
        let nd = obs.neighbors.dims();
        if nd[..3] != [b, to, n] {
            return Err(ModelError::Shape {
                what: "observation neighbors",
                expected: format!("[{b}, {to}, {n}, q]"),
                got: nd.to_vec(),
            });
        }
        let sd = obs.state.dims();
        if sd != [b, to, s] {
            return Err(ModelError::Shape {
                what: "observation state",
                expected: format!("[{b}, {to}, {s}]"),
                got: sd.to_vec(),
            });
        }
        Ok([b, to, n])
    }

    /// Checks an action-chunk tensor `[B >= 1, H, A]`.
    fn check_actions(&self, what: &'static str, t: &Tensor<3>) -> Result<[usize; 3], ModelError> {
        let d = t.dims();
        if d[0] == 0 || d[1] != self.horizon || d[2] != self.action_dim {
            return Err(ModelError::Shape {
                what,
                expected: format!("[B >= 1, {}, {}]", self.horizon, self.action_dim),
                got: d.to_vec(),
            });
        }
        Ok(d)
    }
}

/// The masked mean of the per-element loss of `diff` = prediction − target `[B, H, A]`:
/// `Σ_{b,h,a} mask[b,h] · ℓ(diff) / (A · Σ mask)` (ℓ = |·| or (·)²); 0 when no row is valid.
pub fn masked_mean(diff: Tensor<3>, mask: Tensor<2>, kind: LossKind) -> Tensor<1> {
    let [b, h, a] = diff.dims();
    let per = match kind {
        LossKind::L1 => diff.abs(),
        LossKind::Mse => diff.square(),
    };
    let mask = mask.reshape([b, h, 1]);
    let total = (per * mask.clone()).sum();
    total / mask.sum().mul_scalar(a as f64).clamp_min(1.0)
}

/// `rotation = "learned"` (issue 10 "Model"; official `canonical_extractor.py` 117-131): the
/// frame of each window from its last observation cloud `[B, N, 3]`: the centre `c` = the
/// cloud's mean `[B, 1, 3]` (118), the rotation `R` `[B, 3, 3]` (columns) = the VN estimator on
/// the decentred cloud (119-124), reduced to its rotation about z for `so2` (126-127, the
/// official default). `neighbors` `[B, N, q]` lists each point's neighbours nearest first (the
/// canon stage's order), so its first k (the VN's, q >= k) are the VN's kNN. Differentiable:
/// gradients reach the VN through everything expressed in the frame ([`points_to_frame`]).
pub fn learned_frame(
    vn: &VnEstimator,
    points: Tensor<3>,
    neighbors: Tensor<3, Int>,
    so2: bool,
) -> Result<(Tensor<3>, Tensor<3>), ModelError> {
    let [b, n, q] = neighbors.dims();
    if q < vn.k {
        return Err(ModelError::Shape {
            what: "neighbors for the VN estimator (q >= the VN's k)",
            expected: format!("[{b}, {n}, >= {}]", vn.k),
            got: vec![b, n, q],
        });
    }
    let neighbors = neighbors.slice([0..b, 0..n, 0..vn.k]);
    let center = points.clone().mean_dim(1);
    let rotation = vn.forward(points - center.clone(), neighbors)?;
    let rotation = if so2 { z_rotation(rotation) } else { rotation };
    Ok((rotation, center))
}

/// Points `[B, M, 3]` (rows) in the frame `(R, c)` of their window: `Rᵀ (x − c)`, computed as
/// the official `(x − c) · R` (`canonical_extractor.py` 143).
pub fn points_to_frame(points: Tensor<3>, rotation: Tensor<3>, center: Tensor<3>) -> Tensor<3> {
    (points - center).matmul(rotation)
}

/// DDIM sampling (official `conditional_sample`, `diffusion_canonical_unet_policy.py` 127-155,
/// no inpainting): from `x` = the noise, for each of the scheduler's inference timesteps t
/// (descending) `x ← step(model(x, t), t, x).prev_sample`, with the host scheduler's own
/// [`DdimScheduler::step`] (one implementation of the update; a `[B, H, A]` read back per step).
pub fn ddim_sample<F>(
    scheduler: &DdimScheduler,
    mut x: Tensor<3>,
    mut model: F,
) -> Result<Tensor<3>, ModelError>
where
    F: FnMut(Tensor<3>, usize) -> Result<Tensor<3>, ModelError>,
{
    if scheduler.timesteps().is_empty() {
        return Err(ModelError::Config(
            "DDIM sampling before set_timesteps".into(),
        ));
    }
    let dims = x.dims();
    let device = x.device();
    let mut host = read_f32(x.clone())?;
    for &t in scheduler.timesteps() {
        let out = read_f32(model(x, t)?)?;
        host = scheduler.step(&out, t, &host)?.prev_sample;
        x = Tensor::from_data(TensorData::new(host.clone(), dims), (&device, DType::F32));
    }
    Ok(x)
}

/// `sqrt(ᾱ_t)` and `sqrt(1 − ᾱ_t)` per window, in f32 as [`DdimScheduler::add_noise`] computes
/// them.
fn noise_coefficients(
    scheduler: &DdimScheduler,
    t: &[usize],
) -> Result<(Vec<f32>, Vec<f32>), ModelError> {
    let ac = scheduler.alphas_cumprod();
    let mut sa = Vec::with_capacity(t.len());
    let mut sb = Vec::with_capacity(t.len());
    for &t in t {
        let a = *ac.get(t).ok_or_else(|| ModelError::Shape {
            what: "diffusion training timestep",
            expected: format!("< {}", ac.len()),
            got: vec![t],
        })?;
        sa.push(a.sqrt());
        sb.push((1.0 - a).sqrt());
    }
    Ok((sa, sb))
}

fn check_len(what: &'static str, len: usize, b: usize) -> Result<(), ModelError> {
    if len != b {
        return Err(ModelError::Shape {
            what,
            expected: format!("one per window ({b})"),
            got: vec![len],
        });
    }
    Ok(())
}

/// U-Net timesteps `[n]` (f32).
fn timesteps(values: &[f32], device: &Device) -> Tensor<1> {
    Tensor::from_data(
        TensorData::new(values.to_vec(), [values.len()]),
        (device, DType::F32),
    )
}

/// Replaces every `Linear`, `Conv1d` and `ConvTranspose1d` weight and bias of a module with
/// PyTorch's default initialization, drawn on the host from `ChaCha8Rng::seed_from_u64(seed)`
/// in the module's visiting order: uniform in `±1/sqrt(fan_in)` (`kaiming_uniform_(a = √5)`
/// for weights, the same bound for biases; fan_in = `in` for a Linear (burn `[in, out]`),
/// `in · k` for a Conv1d (`[out, in, k]`), `out · k` for a ConvTranspose1d (`[in, out, k]`,
/// PyTorch's `weight.size(1) · k`)). GroupNorm keeps gamma 1, beta 0. The U-Net's burn init is
/// drawn from the backend's process-global RNG; this makes it a function of the seed.
pub struct TorchInit {
    rng: ChaCha8Rng,
    path: Vec<(String, String)>,
    fan_in: usize,
}

impl TorchInit {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            path: Vec::new(),
            fan_in: 1,
        }
    }
}

impl ModuleMapper for TorchInit {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path
            .push((name.to_string(), container_type.to_string()));
    }

    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let Some((field, owner)) = self.path.last() else {
            return param;
        };
        let layer = matches!(
            owner.as_str(),
            "Struct:Linear" | "Struct:Conv1d" | "Struct:ConvTranspose1d"
        );
        let is_weight = field == "weight";
        if !layer || !(is_weight || field == "bias") {
            return param;
        }
        let shape = param.lazy_shape();
        if is_weight {
            let dims = shape.as_slice();
            self.fan_in = match dims.len() {
                2 => dims[0],
                3 => dims[1] * dims[2],
                _ => return param,
            };
        }
        let bound = 1.0 / (self.fan_in.max(1) as f64).sqrt();
        let values: Vec<f32> = (0..shape.num_elements())
            .map(|_| (bound * (2.0 * self.rng.random::<f64>() - 1.0)) as f32)
            .collect();
        let device = param.lazy_device();
        let tensor = Tensor::from_data(TensorData::new(values, shape), (&device, DType::F32));
        let id = param.id;
        param.transform_for_load(tensor, id)
    }
}
