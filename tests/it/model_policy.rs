//! The policy network (`model::policy_net`, `model::flow`): parameter counts at the official
//! sizes, the global condition's layout (official order), both heads' losses against a host
//! computation, gradients, an overfit of one fixed batch, and the sampling loops.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::{DType, Device, Gradients, Tensor, TensorData};
use canopy::model::ModelError;
use canopy::model::ddim::{DdimConfig, DdimScheduler, Prediction};
use canopy::model::encoder::AggEncoderConfig;
use canopy::model::flow;
use canopy::model::policy_net::{
    HeadKind, HeadSpec, LossInputs, LossKind, ObsShape, Observation, PolicyNet, PolicyNetConfig,
    TrainTimes, ddim_sample, learned_frame, points_to_frame,
};
use canopy::model::tensors::read_f32;
use canopy::model::vn_net::VnEstimatorConfig;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::support::GradCheck;

const DIFFUSION_L1: HeadSpec = HeadSpec {
    kind: HeadKind::Diffusion,
    loss: LossKind::L1,
};
const FLOW_MSE: HeadSpec = HeadSpec {
    kind: HeadKind::FlowMatching { steps: 4 },
    loss: LossKind::Mse,
};

/// A reduced config (encoder D = 8, q = 4; U-Net [16, 32], step embedding 8; H = 8).
fn tiny() -> PolicyNetConfig {
    PolicyNetConfig {
        state_dim: 8,
        action_dim: 10,
        n_obs_steps: 2,
        horizon: 8,
        encoder: AggEncoderConfig { hidden: 8, q: 4 },
        down_dims: vec![16, 32],
        kernel_size: 5,
        n_groups: 8,
        step_embed_dim: 8,
        vn: None,
    }
}

/// A batch on the host: B windows, To = 2, N points.
struct HostBatch {
    shape: ObsShape,
    points: Vec<f32>,
    neighbors: Vec<i64>,
    state: Vec<f32>,
    target: Vec<f32>,
    noise: Vec<f32>,
    mask: Vec<f32>,
}

const B: usize = 3;
const N: usize = 24;

fn normal(rng: &mut ChaCha8Rng) -> f32 {
    // Box-Muller.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// The q nearest points of each point (itself first), ties to the lower index.
fn knn(cloud: &[f32], q: usize) -> Vec<i64> {
    let n = cloud.len() / 3;
    let mut out = Vec::with_capacity(n * q);
    for i in 0..n {
        let mut d: Vec<(f32, usize)> = (0..n)
            .map(|j| {
                let s: f32 = (0..3)
                    .map(|c| (cloud[3 * i + c] - cloud[3 * j + c]).powi(2))
                    .sum();
                (s, j)
            })
            .collect();
        d.sort_by(|a, b| a.partial_cmp(b).unwrap());
        out.extend(d[..q].iter().map(|&(_, j)| j as i64));
    }
    out
}

fn host_batch(cfg: &PolicyNetConfig, seed: u64) -> HostBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let to = cfg.n_obs_steps;
    let q = cfg.encoder.q;
    let mut uniform = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| (2.0 * rng.random::<f64>() - 1.0) as f32)
            .collect()
    };
    let points = uniform(B * to * N * 3);
    let state = uniform(B * to * cfg.state_dim);
    let target = uniform(B * cfg.horizon * cfg.action_dim);
    let neighbors = points.chunks_exact(N * 3).flat_map(|c| knn(c, q)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let noise = (0..target.len()).map(|_| normal(&mut rng)).collect();
    // Window 0 starts with two padding rows, window 2 ends with three.
    let mut mask = vec![1f32; B * cfg.horizon];
    mask[0] = 0.0;
    mask[1] = 0.0;
    for m in &mut mask[3 * cfg.horizon - 3..] {
        *m = 0.0;
    }
    HostBatch {
        shape: ObsShape {
            batch: B,
            n_obs: to,
            n_points: N,
            q,
            state_dim: cfg.state_dim,
        },
        points,
        neighbors,
        state,
        target,
        noise,
        mask,
    }
}

fn obs(h: &HostBatch, device: &Device) -> Observation {
    Observation::from_host(h.shape, &h.points, &h.neighbors, &h.state, device).unwrap()
}

fn t3(v: &[f32], shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), (device, DType::F32))
}

fn actions(cfg: &PolicyNetConfig, v: &[f32], device: &Device) -> Tensor<3> {
    t3(v, [B, cfg.horizon, cfg.action_dim], device)
}

fn inputs(cfg: &PolicyNetConfig, h: &HostBatch, times: TrainTimes, d: &Device) -> LossInputs {
    LossInputs {
        target: actions(cfg, &h.target, d),
        mask: Tensor::from_data(
            TensorData::new(h.mask.clone(), [B, cfg.horizon]),
            (d, DType::F32),
        ),
        noise: actions(cfg, &h.noise, d),
        times,
    }
}

fn scheduler(prediction: Prediction) -> DdimScheduler {
    let mut s = DdimScheduler::new(DdimConfig {
        prediction,
        ..DdimConfig::default()
    })
    .unwrap();
    s.set_timesteps(10).unwrap();
    s
}

fn scalar(t: Tensor<1>) -> f64 {
    f64::from(read_f32(t).unwrap()[0])
}

fn max_rel(got: &[f32], want: &[f32]) -> f64 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
    got.iter()
        .zip(want)
        .map(|(a, b)| f64::from((a - b).abs()))
        .fold(0.0, f64::max)
        / scale
}

/// The masked mean on the host: Σ mask · ℓ(pred − goal) / (A · Σ mask).
fn host_masked_mean(pred: &[f32], goal: &[f32], mask: &[f32], a: usize, kind: LossKind) -> f64 {
    let mut total = 0f64;
    for (i, (p, g)) in pred.iter().zip(goal).enumerate() {
        let d = f64::from(p - g);
        let l = match kind {
            LossKind::L1 => d.abs(),
            LossKind::Mse => d * d,
        };
        total += f64::from(mask[i / a]) * l;
    }
    total / (a as f64 * mask.iter().map(|&m| f64::from(m)).sum::<f64>())
}

#[test]
fn parameter_counts_are_the_official_ones() {
    let device = Device::flex();
    let abs = PolicyNetConfig::official(8, 10);
    assert_eq!(abs.global_cond_dim(), 256);
    let net = abs.init(&device, 0).unwrap();
    assert_eq!(
        net.param_counts(),
        vec![
            ("encoder", 645_824),
            ("state_mlp", 4_736),
            ("unet", 13_160_074)
        ]
    );
    let rel = PolicyNetConfig::official(9, 7).init(&device, 0).unwrap();
    assert_eq!(
        rel.param_counts(),
        vec![
            ("encoder", 645_824),
            ("state_mlp", 4_800),
            ("unet", 13_157_383)
        ]
    );
    let learned = PolicyNetConfig {
        vn: Some(VnEstimatorConfig::default()),
        ..abs
    }
    .init(&device, 0)
    .unwrap();
    let counts = learned.param_counts();
    assert_eq!(
        counts[3..],
        [("vn_encoder", 57_744), ("vn_regressor", 483_840)]
    );
    let total: usize = counts.iter().map(|c| c.1).sum();
    assert_eq!(total, 14_352_218);
    assert_eq!(learned.num_params(), total);
}

/// Same seed, same weights (the U-Net's too: drawn on the host, PyTorch's bounds); another seed,
/// other weights.
#[test]
fn the_seeded_init_is_deterministic_with_torch_bounds() {
    let device = Device::flex();
    let cfg = tiny();
    let h = host_batch(&cfg, 1);
    let o = obs(&h, &device);
    let s = scheduler(Prediction::Sample);
    let run = |seed: u64| {
        let net = cfg.init(&device, seed).unwrap();
        let out = net
            .sample(&o, &DIFFUSION_L1, actions(&cfg, &h.noise, &device), &s)
            .unwrap();
        (net, read_f32(out).unwrap())
    };
    let (net, a) = run(7);
    let (_, b) = run(7);
    let (_, c) = run(8);
    assert_eq!(a, b);
    assert_ne!(a, c);
    // Linear [in, out]: fan_in = in; Conv1d [out, in, k]: in·k; ConvTranspose1d [in, out, k]:
    // out·k. Uniform in ±1/sqrt(fan_in): the largest |w| within 10% of the bound.
    let dsed = cfg.step_embed_dim;
    let conv = &net.unet.down[0].res0.block0.conv;
    let up = &net.unet.up[0].upsample;
    let checks: [(&str, Vec<f32>, usize); 4] = [
        (
            "step_fc1",
            read_f32(net.unet.step_fc1.weight.val()).unwrap(),
            dsed,
        ),
        (
            "step_fc2",
            read_f32(net.unet.step_fc2.weight.val()).unwrap(),
            4 * dsed,
        ),
        ("down0.conv", read_f32(conv.weight.val()).unwrap(), 10 * 5),
        ("up0.upsample", read_f32(up.weight.val()).unwrap(), 16 * 4),
    ];
    for (name, w, fan_in) in checks {
        let bound = 1.0 / (fan_in as f32).sqrt();
        let max = w.iter().fold(0f32, |m, v| m.max(v.abs()));
        println!("{name}: max |w| {max:.4}, bound {bound:.4}");
        assert!(
            max <= bound && max > 0.9 * bound,
            "{name}: {max} vs {bound}"
        );
    }
}

/// The condition is `[xyz_0, state_0, xyz_1, state_1]` per window (official
/// `diffusion_canonical_unet_policy.py` 246-250, `canonical_extractor.py` 150).
#[test]
fn the_condition_is_each_steps_features_in_time_order() {
    let device = Device::flex();
    let cfg = tiny();
    let h = host_batch(&cfg, 2);
    let net = cfg.init(&device, 3).unwrap();
    let cond = read_f32(net.condition(&obs(&h, &device)).unwrap()).unwrap();
    let (to, q, s, d) = (cfg.n_obs_steps, cfg.encoder.q, cfg.state_dim, 8 + 64);
    assert_eq!(cond.len(), B * to * d);
    for b in 0..B {
        for t in 0..to {
            let row = b * to + t;
            let p = &h.points[row * N * 3..(row + 1) * N * 3];
            let nn = &h.neighbors[row * N * q..(row + 1) * N * q];
            let nn: Vec<i32> = nn.iter().map(|&j| j as i32).collect();
            let xyz = net
                .encoder
                .forward(
                    t3(p, [1, N, 3], &device),
                    Tensor::from_data(TensorData::new(nn, [1, N, q]), &device),
                )
                .unwrap();
            let st = &h.state[row * s..(row + 1) * s];
            let st = net
                .state_mlp
                .forward(Tensor::<2>::from_data(
                    TensorData::new(st.to_vec(), [1, s]),
                    (&device, DType::F32),
                ))
                .unwrap();
            let mut want = read_f32(xyz).unwrap();
            want.extend(read_f32(st).unwrap());
            let got = &cond[(b * to + t) * d..(b * to + t + 1) * d];
            let err = max_rel(got, &want);
            assert!(err <= 1e-6, "window {b} step {t}: {err:e}");
        }
    }
}

/// Diffusion: the loss is the masked mean of ℓ(U-Net(add_noise(x0, ε, t), t) − goal), with the
/// host scheduler's `add_noise`; goal x0 (sample) or ε (epsilon).
#[test]
fn the_diffusion_loss_is_the_masked_error_of_the_noised_chunk() {
    let device = Device::flex();
    let cfg = tiny();
    let h = host_batch(&cfg, 4);
    let net = cfg.init(&device, 5).unwrap();
    let o = obs(&h, &device);
    let t = vec![0usize, 37, 99];
    for (prediction, loss) in [
        (Prediction::Sample, LossKind::L1),
        (Prediction::Epsilon, LossKind::Mse),
    ] {
        let s = scheduler(prediction);
        let head = HeadSpec {
            kind: HeadKind::Diffusion,
            loss,
        };
        let got = net
            .loss(
                &o,
                inputs(&cfg, &h, TrainTimes::Steps(t.clone()), &device),
                &head,
                &s,
            )
            .unwrap();
        let x_t = s.add_noise(&h.target, &h.noise, &t).unwrap();
        let ts: Vec<f32> = t.iter().map(|&t| t as f32).collect();
        let pred = net
            .unet
            .forward(
                actions(&cfg, &x_t, &device),
                Tensor::from_data(TensorData::new(ts, [B]), (&device, DType::F32)),
                net.condition(&o).unwrap(),
            )
            .unwrap();
        let goal = match prediction {
            Prediction::Sample => &h.target,
            Prediction::Epsilon => &h.noise,
        };
        let want = host_masked_mean(
            &read_f32(pred).unwrap(),
            goal,
            &h.mask,
            cfg.action_dim,
            loss,
        );
        let got = scalar(got);
        println!("{prediction:?} {loss:?}: loss {got:.6} (host {want:.6})");
        assert!((got - want).abs() <= 1e-6 * want, "{got} vs {want}");
    }
}

/// Flow matching: x_τ = (1 − τ) ε + τ x0, the U-Net at τ · 100, goal x0 − ε.
#[test]
fn the_flow_loss_is_the_masked_velocity_error() {
    let device = Device::flex();
    let cfg = tiny();
    let h = host_batch(&cfg, 6);
    let net = cfg.init(&device, 7).unwrap();
    let o = obs(&h, &device);
    let s = scheduler(Prediction::Sample);
    let tau = vec![0.0f32, 0.3, 1.0];
    let got = net
        .loss(
            &o,
            inputs(&cfg, &h, TrainTimes::Tau(tau.clone()), &device),
            &FLOW_MSE,
            &s,
        )
        .unwrap();
    let per = cfg.horizon * cfg.action_dim;
    let x: Vec<f32> = (0..h.target.len())
        .map(|i| (1.0 - tau[i / per]) * h.noise[i] + tau[i / per] * h.target[i])
        .collect();
    let ts: Vec<f32> = tau.iter().map(|&t| t * 100.0).collect();
    let pred = net
        .unet
        .forward(
            actions(&cfg, &x, &device),
            Tensor::from_data(TensorData::new(ts, [B]), (&device, DType::F32)),
            net.condition(&o).unwrap(),
        )
        .unwrap();
    let goal: Vec<f32> = h.target.iter().zip(&h.noise).map(|(x, e)| x - e).collect();
    let want = host_masked_mean(
        &read_f32(pred).unwrap(),
        &goal,
        &h.mask,
        cfg.action_dim,
        LossKind::Mse,
    );
    let got = scalar(got);
    println!("flow MSE: loss {got:.6} (host {want:.6})");
    assert!((got - want).abs() <= 1e-6 * want, "{got} vs {want}");
}

#[test]
fn gradients_reach_every_parameter_under_both_heads() {
    let device = Device::flex().autodiff();
    let cfg = tiny();
    let h = host_batch(&cfg, 8);
    let net = cfg.init(&device, 9).unwrap();
    let o = obs(&h, &device);
    let s = scheduler(Prediction::Sample);
    let n_params = {
        let mut count = CountParams(0);
        net.visit(&mut count);
        count.0
    };
    assert_eq!(n_params, 34 + 4 + 100);
    for (head, times) in [
        (DIFFUSION_L1, TrainTimes::Steps(vec![3, 50, 97])),
        (FLOW_MSE, TrainTimes::Tau(vec![0.1, 0.5, 0.9])),
    ] {
        let loss = net
            .loss(&o, inputs(&cfg, &h, times, &device), &head, &s)
            .unwrap();
        let grads = loss.backward();
        let mut v = GradCheck::new(&grads);
        net.visit(&mut v);
        assert_eq!(v.seen.len(), n_params);
        for (path, max_abs, finite) in &v.seen {
            assert!(*finite, "{head:?} {path}: non-finite gradient");
            assert!(*max_abs > 0.0, "{head:?} {path}: no gradient");
        }
        println!("{head:?}: {} parameters, all with gradients", v.seen.len());
    }
}

/// Counts the float parameter tensors of a module.
struct CountParams(usize);

impl ModuleVisitor for CountParams {
    fn visit_float<const D: usize>(&mut self, _: &Param<Tensor<D>>) {
        self.0 += 1;
    }
}

/// `p ← p − lr · ∂loss/∂p` for every float parameter (plain gradient descent).
struct Descend<'a> {
    grads: &'a Gradients,
    lr: f64,
}

impl ModuleMapper for Descend<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let tensor = match tensor.grad(self.grads) {
            Some(g) => Tensor::from_inner(tensor.inner() - g.mul_scalar(self.lr)).require_grad(),
            None => tensor,
        };
        Param::from_mapped_value(id, tensor, mapper)
    }
}

/// Overfitting one fixed batch (fixed noise and timesteps) with plain gradient descent, both
/// heads: the loss falls steadily.
#[test]
fn the_loss_falls_when_one_batch_is_overfit() {
    let device = Device::flex().autodiff();
    let cfg = tiny();
    let h = host_batch(&cfg, 10);
    let o = obs(&h, &device);
    let s = scheduler(Prediction::Sample);
    // Measured: diffusion 0.588 -> 0.210 (0.36x), flow 1.414 -> 0.271 (0.19x).
    for (head, times, lr, ratio) in [
        (DIFFUSION_L1, TrainTimes::Steps(vec![5, 40, 80]), 0.05, 0.45),
        (FLOW_MSE, TrainTimes::Tau(vec![0.2, 0.5, 0.8]), 0.05, 0.25),
    ] {
        let mut net: PolicyNet = cfg.init(&device, 11).unwrap();
        let mut losses = Vec::new();
        for _ in 0..50 {
            let loss = net
                .loss(&o, inputs(&cfg, &h, times.clone(), &device), &head, &s)
                .unwrap();
            losses.push(scalar(loss.clone()));
            let grads = loss.backward();
            net = net.map(&mut Descend { grads: &grads, lr });
        }
        let (first, last) = (losses[0], losses[49]);
        println!("{head:?}: loss {first:.4} -> {last:.4}: {losses:.4?}");
        assert!(last <= ratio * first, "{head:?}: {first} -> {last}");
        // Steadily: no step more than 10% above the best loss so far.
        let mut best = f64::INFINITY;
        for (k, &l) in losses.iter().enumerate() {
            assert!(l <= 1.1 * best, "{head:?}: step {k}: {l} after best {best}");
            best = best.min(l);
        }
    }
}

/// `sample` with DDIM is the host scheduler's `step` loop over the U-Net's outputs, step for
/// step (both variants of the prediction).
#[test]
fn ddim_sampling_is_the_host_step_loop() {
    let device = Device::flex();
    let cfg = tiny();
    let h = host_batch(&cfg, 12);
    let net = cfg.init(&device, 13).unwrap();
    let o = obs(&h, &device);
    let cond = net.condition(&o).unwrap();
    for prediction in [Prediction::Sample, Prediction::Epsilon] {
        let s = scheduler(prediction);
        let got = net
            .sample(&o, &DIFFUSION_L1, actions(&cfg, &h.noise, &device), &s)
            .unwrap();
        let mut x = h.noise.clone();
        for &t in s.timesteps() {
            let out = net
                .unet
                .forward(
                    actions(&cfg, &x, &device),
                    Tensor::from_data(TensorData::new(vec![t as f32], [1]), (&device, DType::F32)),
                    cond.clone(),
                )
                .unwrap();
            x = s.step(&read_f32(out).unwrap(), t, &x).unwrap().prev_sample;
        }
        assert_eq!(s.timesteps().len(), 10);
        assert_eq!(read_f32(got).unwrap(), x, "{prediction:?}");
    }
    // A model that predicts the sample c ends at clip(c) (the last step has ᾱ_prev = 1).
    let s = scheduler(Prediction::Sample);
    let c = [0.25f32, -0.5, 3.0, -7.0];
    let mut seen = Vec::new();
    let out = ddim_sample(&s, t3(&[0.0; 4], [1, 1, 4], &device), |x, t| {
        seen.push(t);
        Ok(t3(&c, [1, 1, 4], &x.device()))
    })
    .unwrap();
    assert_eq!(seen, vec![90, 80, 70, 60, 50, 40, 30, 20, 10, 0]);
    assert_eq!(read_f32(out).unwrap(), vec![0.25, -0.5, 1.0, -1.0]);
}

/// Euler from τ = 0 to 1: the left ends τ_i = i / n; for v = 2τ (4 steps, all dyadic) the
/// result is exactly x + Σ 2 τ_i / 4 = x + 0.75. Through the network: a U-Net whose last
/// convolution is zero with bias c moves the noise by exactly c.
#[test]
fn flow_euler_is_exact_for_known_velocities() {
    let device = Device::flex();
    assert_eq!(flow::euler_times(4), vec![0.0, 0.25, 0.5, 0.75]);
    let x = t3(&[0.5, -1.0, 2.0], [1, 1, 3], &device);
    let mut taus = Vec::new();
    let out = flow::euler(x, 4, |x, tau| {
        taus.push(tau);
        Ok(x.ones_like().mul_scalar(2.0 * tau))
    })
    .unwrap();
    assert_eq!(taus, vec![0.0, 0.25, 0.5, 0.75]);
    assert_eq!(read_f32(out).unwrap(), vec![1.25, -0.25, 2.75]);

    let cfg = tiny();
    let h = host_batch(&cfg, 14);
    let mut net = cfg.init(&device, 15).unwrap();
    let fc = &mut net.unet.final_conv;
    fc.weight = Param::from_tensor(fc.weight.val().zeros_like());
    fc.bias = fc
        .bias
        .take()
        .map(|b| Param::from_tensor(b.val().ones_like().mul_scalar(0.5)));
    let s = scheduler(Prediction::Sample);
    let got = net
        .sample(
            &obs(&h, &device),
            &FLOW_MSE,
            actions(&cfg, &h.noise, &device),
            &s,
        )
        .unwrap();
    let want: Vec<f32> = h
        .noise
        .iter()
        .map(|&e| e + 0.125 + 0.125 + 0.125 + 0.125)
        .collect();
    assert_eq!(read_f32(got).unwrap(), want);
}

#[test]
fn bad_inputs_are_errors() {
    let device = Device::flex();
    let cfg = tiny();
    let h = host_batch(&cfg, 16);
    let net = cfg.init(&device, 17).unwrap();
    let o = obs(&h, &device);
    let s = scheduler(Prediction::Sample);
    let shape_err = |r: Result<Tensor<1>, ModelError>| {
        matches!(
            r,
            Err(ModelError::Shape { .. }) | Err(ModelError::Config(_))
        )
    };
    // Times that do not fit the head, wrong count, out of range.
    for (head, times) in [
        (DIFFUSION_L1, TrainTimes::Tau(vec![0.5; B])),
        (FLOW_MSE, TrainTimes::Steps(vec![1; B])),
        (DIFFUSION_L1, TrainTimes::Steps(vec![1; B - 1])),
        (DIFFUSION_L1, TrainTimes::Steps(vec![1, 2, 100])),
        (FLOW_MSE, TrainTimes::Tau(vec![0.0, 0.5, 1.5])),
    ] {
        let r = net.loss(&o, inputs(&cfg, &h, times.clone(), &device), &head, &s);
        assert!(shape_err(r), "{head:?} {times:?}");
    }
    // A mask of the wrong shape; a target of the wrong horizon.
    let mut bad = inputs(&cfg, &h, TrainTimes::Steps(vec![1; B]), &device);
    bad.mask = bad.mask.slice([0..B, 0..4]);
    assert!(shape_err(net.loss(&o, bad, &DIFFUSION_L1, &s)));
    let mut bad = inputs(&cfg, &h, TrainTimes::Steps(vec![1; B]), &device);
    bad.target = bad.target.slice([0..B, 0..4, 0..10]);
    assert!(shape_err(net.loss(&o, bad, &DIFFUSION_L1, &s)));
    // One observation step instead of two.
    let one = Observation {
        points: o.points.clone().slice([0..B, 0..1, 0..N, 0..3]),
        neighbors: o.neighbors.clone().slice([0..B, 0..1, 0..N, 0..4]),
        state: o.state.clone().slice([0..B, 0..1, 0..8]),
    };
    assert!(matches!(
        net.condition(&one),
        Err(ModelError::Shape {
            what: "observation points",
            ..
        })
    ));
    // A neighbour index outside the cloud, named by window, step, point and slot.
    let mut nn = h.neighbors.clone();
    let pos = ((2 * 2 + 1) * N + 5) * 4 + 3;
    nn[pos] = N as i64;
    let e = Observation::from_host(h.shape, &h.points, &nn, &h.state, &device).unwrap_err();
    assert!(
        matches!(&e, ModelError::Shape { got, .. } if got == &vec![2, 1, 5, 3]),
        "{e}"
    );
    // Sampling before set_timesteps.
    let fresh = DdimScheduler::new(DdimConfig::default()).unwrap();
    assert!(matches!(
        net.sample(&o, &DIFFUSION_L1, actions(&cfg, &h.noise, &device), &fresh),
        Err(ModelError::Config(_))
    ));
}

/// A rotation matrix (row-major) from a unit quaternion (w, x, y, z).
fn quat_matrix(q: [f64; 4]) -> [[f64; 3]; 3] {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [w, x, y, z] = q.map(|v| v / n);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// `G x + t` of every point of a row-major cloud.
fn moved(cloud: &[f32], g: &[[f64; 3]; 3], t: [f64; 3]) -> Vec<f32> {
    cloud
        .chunks_exact(3)
        .flat_map(|p| {
            (0..3).map(move |r| {
                (0..3).map(|c| g[r][c] * f64::from(p[c])).sum::<f64>() as f32 + t[r] as f32
            })
        })
        .collect()
}

/// Learned rotation: the frame of a moved cloud is the moved frame (so3: R' = G R; so2 with a
/// rotation about z: the same), so the cloud in its frame does not move; gradients of a loss of
/// the canonical cloud reach every VN parameter.
#[test]
fn the_learned_frame_makes_the_cloud_invariant_and_trains_the_vn() {
    let device = Device::flex();
    let vn = VnEstimatorConfig {
        hidden: 8,
        layers: 2,
        k: 4,
    }
    .init(&device, 21)
    .unwrap();
    let cfg = PolicyNetConfig {
        encoder: AggEncoderConfig { hidden: 8, q: 6 },
        ..tiny()
    };
    let h = host_batch(&cfg, 22);
    let cloud = &h.points[..N * 3];
    let nn: Vec<i32> = h.neighbors[..N * 6].iter().map(|&j| j as i32).collect();
    let nbr = || Tensor::from_data(TensorData::new(nn.clone(), [1, N, 6]), &device);
    let canonical = |c: &[f32], so2: bool| {
        let (r, m) = learned_frame(&vn, t3(c, [1, N, 3], &device), nbr(), so2).unwrap();
        read_f32(points_to_frame(t3(c, [1, N, 3], &device), r, m)).unwrap()
    };
    let t = [0.3, -1.2, 0.7];
    let g3 = quat_matrix([0.4, -0.3, 0.8, 0.2]);
    let phi: f64 = 1.1;
    let gz = [
        [phi.cos(), -phi.sin(), 0.0],
        [phi.sin(), phi.cos(), 0.0],
        [0.0, 0.0, 1.0],
    ];
    for (so2, g) in [(false, g3), (true, gz)] {
        let a = canonical(cloud, so2);
        let b = canonical(&moved(cloud, &g, t), so2);
        let err = max_rel(&b, &a);
        println!("so2 = {so2}: canonical cloud moved by {err:.3e} (relative)");
        assert!(err <= 1e-5, "so2 = {so2}: {err:e}");
    }

    let ad = Device::flex().autodiff();
    let vn = VnEstimatorConfig {
        hidden: 8,
        layers: 2,
        k: 4,
    }
    .init(&ad, 21)
    .unwrap();
    for so2 in [false, true] {
        let nbr = Tensor::from_data(TensorData::new(nn.clone(), [1, N, 6]), &ad);
        let (r, m) = learned_frame(&vn, t3(cloud, [1, N, 3], &ad), nbr, so2).unwrap();
        let pc = points_to_frame(t3(cloud, [1, N, 3], &ad), r, m);
        // An asymmetric function of the canonical cloud (a sum of squares would not see R).
        let w = t3(&h.target[..N * 3], [1, N, 3], &ad);
        let grads = (pc * w).sum().backward();
        let mut v = GradCheck::new(&grads);
        vn.visit(&mut v);
        assert_eq!(v.seen.len(), 2 + 2 * 2 * 2 + 1 + 2 + 2 + 1);
        for (path, max_abs, finite) in &v.seen {
            assert!(*finite && *max_abs > 0.0, "so2 = {so2}: {path}: {max_abs}");
        }
    }
    // q < k is refused.
    let few = Tensor::from_data(TensorData::new(vec![0i32; N * 2], [1, N, 2]), &device);
    let vn = VnEstimatorConfig {
        hidden: 8,
        layers: 2,
        k: 4,
    }
    .init(&device, 21)
    .unwrap();
    assert!(learned_frame(&vn, t3(cloud, [1, N, 3], &device), few, false).is_err());
}
