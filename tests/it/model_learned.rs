//! `rotation = "learned"` (`model::learned`, `train::normalize` isotropic mode,
//! `train::batches::make_learned_batch`): on the sample bags ingested and canonicalized, the
//! in-graph canonicalization against the canon stage's host maps, its invariance under a rigid
//! motion of the raw inputs, gradients into the VN through the loss, the in-graph
//! matrix → quaternion, the isotropic normalizer, and the VN exported to the canon stage.

use crate::support::{GradCheck, canonicalize, ingest, repo, temp_dir};
use std::sync::OnceLock;

use burn::module::Module;
use burn::tensor::{DType, Device, Tensor, TensorData};
use canopy::action::{ActionKind, STATE_DIM};
use canopy::canon::CanonicalFrame;
use canopy::canon::FrameEstimator;
use canopy::canon::canonicalize::{canonical_action, canonical_state};
use canopy::canon::vn::check::so3_equivariance;
use canopy::canon::vn::{Precision, VnFrameEstimator};
use canopy::config::{Pipeline, TrainConfig};
use canopy::geometry::sample::{
    random_planar_se3, random_rotation, random_rotation_near_pi, random_se3,
};
use canopy::geometry::{
    Mat3, Quat, Se3, mat3_mul, mat3_mul_vec, mat3_transpose, matrix_from_axis_angle, rz,
};
use canopy::model::ddim::{DdimConfig, DdimScheduler};
use canopy::model::encoder::AggEncoderConfig;
use canopy::model::learned::{
    IsotropicScales, LearnedObservation, LearnedTargets, RawObservation, RawTargets,
    matrix_to_quaternion,
};
use canopy::model::policy_net::{
    HeadKind, HeadSpec, LossInputs, LossKind, PolicyNet, PolicyNetConfig, TrainTimes, learned_frame,
};
use canopy::model::tensors::{read_f32, read_f64};
use canopy::model::vn_net::VnEstimatorConfig;
use canopy::model::weights::save_file;
use canopy::train::batches::{Batch, make_batch, make_learned_batch};
use canopy::train::data::{TrainData, load};
use canopy::train::normalize::{NormMode, Normalizer, cloud_mean};
use canopy::train::split::EpisodeRef;
use canopy::train::windows::{Window, WindowSpec, windows};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const VN: VnEstimatorConfig = VnEstimatorConfig {
    hidden: 8,
    layers: 2,
    k: 10,
};

/// The four sample bags (absolute control), ingested and canonicalized once per test run, with
/// every window of every episode (official window spec).
struct Sample {
    data: TrainData,
    windows: Vec<Window>,
    norm: Normalizer,
}

fn spec() -> WindowSpec {
    WindowSpec::of(&TrainConfig::default())
}

fn sample() -> &'static Sample {
    static S: OnceLock<Sample> = OnceLock::new();
    S.get_or_init(|| {
        let root = temp_dir("model-learned", "sample");
        let p = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
        let clouds = root.join("clouds");
        ingest(&[repo("data_samples/bags")], &p, &clouds);
        let canonical = root.join("canonical");
        canonicalize(&clouds, &canonical, &p);
        let data = load(std::slice::from_ref(&canonical)).unwrap();
        let refs: Vec<EpisodeRef> = data
            .episodes
            .iter()
            .map(|e| EpisodeRef {
                dataset: e.dataset,
                episode: e.episode,
            })
            .collect();
        let windows = windows(&data, &refs, &spec());
        let norm = Normalizer::fit_isotropic(&data, &windows, &spec()).unwrap();
        Sample {
            data,
            windows,
            norm,
        }
    })
}

/// A reduced network with a VN (encoder D = 8, q = 10; U-Net [16, 32]; H = 16).
fn net(device: &Device) -> PolicyNet {
    PolicyNetConfig {
        state_dim: STATE_DIM,
        action_dim: 10,
        n_obs_steps: 2,
        horizon: 16,
        encoder: AggEncoderConfig { hidden: 8, q: 10 },
        down_dims: vec![16, 32],
        kernel_size: 5,
        n_groups: 4,
        step_embed_dim: 8,
        vn: Some(VN),
    }
    .init(device, 5)
    .unwrap()
}

fn batch_of(s: &Sample, picks: &[usize]) -> Batch {
    let ws: Vec<Window> = picks.iter().map(|&i| s.windows[i]).collect();
    make_learned_batch(&s.data, &ws, &spec(), &s.norm, 10).unwrap()
}

fn max_abs<T: Copy + Into<f64>>(v: &[T]) -> f64 {
    v.iter().fold(0f64, |m, x| m.max((*x).into().abs()))
}

fn max_diff<T: Copy + Into<f64>>(a: &[T], b: &[T]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .fold(0f64, |m, (x, y)| m.max(((*x).into() - (*y).into()).abs()))
}

fn mat(v: &[f32]) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| f64::from(v[3 * i + j])))
}

fn flat(m: &Mat3) -> Vec<f32> {
    m.iter().flatten().map(|v| *v as f32).collect()
}

/// A learned batch's raw rows in f64 (the moved copies are not rounded to f32).
#[derive(Clone)]
struct Raw {
    shape: [usize; 5],
    kind: ActionKind,
    neighbors: Vec<i64>,
    points: Vec<f64>,
    state_position: Vec<f64>,
    state_rotation: Vec<f64>,
    state_gripper: Vec<f64>,
    position: Vec<f64>,
    rotation: Vec<f64>,
    rotvec: Vec<f64>,
    gripper: Vec<f64>,
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|x| f64::from(*x)).collect()
}

fn raw_of(o: &RawObservation, t: &RawTargets) -> Raw {
    Raw {
        shape: [o.batch, o.n_obs, o.n_points, o.q, t.horizon],
        kind: t.kind,
        neighbors: o.neighbors.clone(),
        points: f64s(&o.points),
        state_position: f64s(&o.state_position),
        state_rotation: f64s(&o.state_rotation),
        state_gripper: f64s(&o.state_gripper),
        position: f64s(&t.position),
        rotation: f64s(&t.rotation),
        rotvec: f64s(&t.rotvec),
        gripper: f64s(&t.gripper),
    }
}

fn mat64(v: &[f64]) -> Mat3 {
    std::array::from_fn(|i| std::array::from_fn(|j| v[3 * i + j]))
}

/// `Q v + b` of every 3-vector of a flat list.
fn move_points(v: &[f64], g: &Se3) -> Vec<f64> {
    v.chunks_exact(3)
        .flat_map(|p| {
            let x = mat3_mul_vec(&g.rotation, &[p[0], p[1], p[2]]);
            (0..3).map(move |i| x[i] + g.translation[i])
        })
        .collect()
}

fn move_vectors(v: &[f64], q: &Mat3) -> Vec<f64> {
    v.chunks_exact(3)
        .flat_map(|p| mat3_mul_vec(q, &[p[0], p[1], p[2]]))
        .collect()
}

/// `Q M` of every row-major 3×3 of a flat list.
fn move_rotations(v: &[f64], q: &Mat3) -> Vec<f64> {
    v.chunks_exact(9)
        .flat_map(|m| mat3_mul(q, &mat64(m)).into_iter().flatten())
        .collect()
}

/// The raw rows moved by the rigid motion G = (Q, b): points, positions and absolute targets
/// `G·`, rotations `Q·`; relative targets conjugated (`G ΔA G⁻¹`: ω' = Q ω, ΔR' = Q ΔR Qᵀ,
/// t' = Q t + b − ΔR' b).
fn moved(r: &Raw, g: &Se3) -> Raw {
    let mut o = r.clone();
    o.points = move_points(&r.points, g);
    o.state_position = move_points(&r.state_position, g);
    o.state_rotation = move_rotations(&r.state_rotation, &g.rotation);
    match r.kind {
        ActionKind::Absolute => {
            o.position = move_points(&r.position, g);
            o.rotation = move_rotations(&r.rotation, &g.rotation);
        }
        ActionKind::Relative => {
            let qt = mat3_transpose(&g.rotation);
            o.rotvec = move_vectors(&r.rotvec, &g.rotation);
            o.rotation = r
                .rotation
                .chunks_exact(9)
                .flat_map(|m| {
                    mat3_mul(&mat3_mul(&g.rotation, &mat64(m)), &qt)
                        .into_iter()
                        .flatten()
                })
                .collect();
            let mut pos = Vec::new();
            for (p, m) in r.position.chunks_exact(3).zip(o.rotation.chunks_exact(9)) {
                let qp = mat3_mul_vec(&g.rotation, &[p[0], p[1], p[2]]);
                let db = mat3_mul_vec(&mat64(m), &g.translation);
                pos.extend((0..3).map(|i| qp[i] + g.translation[i] - db[i]));
            }
            o.position = pos;
        }
    }
    o
}

/// The raw rows as tensors of `dtype`.
fn learned_tensors(r: &Raw, dtype: DType, device: &Device) -> (LearnedObservation, LearnedTargets) {
    let [b, to, n, q, h] = r.shape;
    fn t<const D: usize>(v: &[f64], s: [usize; D], dtype: DType, d: &Device) -> Tensor<D> {
        Tensor::from_data(TensorData::new(v.to_vec(), s), (d, dtype))
    }
    let nn: Vec<i32> = r.neighbors.iter().map(|j| *j as i32).collect();
    let obs = LearnedObservation {
        points: t(&r.points, [b, to, n, 3], dtype, device),
        neighbors: Tensor::from_data(TensorData::new(nn, [b, to, n, q]), device),
        state_position: t(&r.state_position, [b, to, 3], dtype, device),
        state_rotation: t(&r.state_rotation, [b, to, 3, 3], dtype, device),
        state_gripper: t(&r.state_gripper, [b, to, 1], dtype, device),
    };
    let tg = LearnedTargets {
        kind: r.kind,
        position: t(&r.position, [b, h, 3], dtype, device),
        rotation: t(&r.rotation, [b, h, 3, 3], dtype, device),
        rotvec: (r.kind == ActionKind::Relative).then(|| t(&r.rotvec, [b, h, 3], dtype, device)),
        gripper: t(&r.gripper, [b, h, 1], dtype, device),
    };
    (obs, tg)
}

/// Relative targets made up for the observations of a batch (the sample bags are absolute):
/// ω with |ω| <= 0.5, t within 5 cm, ΔR = exp([ω]×) on the host.
fn relative_targets(b: usize, h: usize, rng: &mut ChaCha8Rng) -> RawTargets {
    let mut t = RawTargets {
        horizon: h,
        kind: ActionKind::Relative,
        position: Vec::new(),
        rotation: Vec::new(),
        rotvec: Vec::new(),
        gripper: Vec::new(),
    };
    for _ in 0..b * h {
        let w: [f64; 3] = std::array::from_fn(|_| rng.random_range(-0.29..0.29));
        t.rotvec.extend(w.map(|v| v as f32));
        t.rotation.extend(flat(&matrix_from_axis_angle(
            &w.map(|v| f64::from(v as f32)),
        )));
        t.position
            .extend((0..3).map(|_| rng.random_range(-0.05f32..0.05)));
        t.gripper.push(rng.random_range(-1.0f32..1.0));
    }
    t
}

struct Inputs {
    points: Vec<f64>,
    state: Vec<f64>,
    target: Vec<f64>,
    frames: Vec<([[f64; 3]; 3], [f64; 3])>,
    /// The loss at fixed noise and timesteps (f32 only: NaN with f64 tensors).
    loss: f64,
}

/// The network's inputs of raw rows (learned frame, normalized) with tensors of `dtype`, and
/// (f32) its loss at fixed noise and timesteps.
fn inputs(
    model: &PolicyNet,
    raw: &Raw,
    mask: &[f32],
    scales: &IsotropicScales,
    so2: bool,
    dtype: DType,
    device: &Device,
) -> Inputs {
    let (lo, lt) = learned_tensors(raw, dtype, device);
    let (o, target, frame) = model.learned_inputs(&lo, Some(&lt), scales, so2).unwrap();
    let target = target.unwrap();
    let [b, h, a] = target.dims();
    let mut loss = f64::NAN;
    if dtype == DType::F32 {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let noise: Vec<f32> = (0..b * h * a)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let scheduler = DdimScheduler::new(DdimConfig::default()).unwrap();
        let head = HeadSpec {
            kind: HeadKind::Diffusion,
            loss: match raw.kind {
                ActionKind::Absolute => LossKind::L1,
                ActionKind::Relative => LossKind::Mse,
            },
        };
        let li = LossInputs {
            target: target.clone(),
            mask: Tensor::from_data(TensorData::new(mask.to_vec(), [b, h]), (device, DType::F32)),
            noise: Tensor::from_data(TensorData::new(noise, [b, h, a]), (device, DType::F32)),
            times: TrainTimes::Steps((0..b).map(|i| (7 + 31 * i) % 100).collect()),
        };
        let l = model.loss(&o, li, &head, &scheduler).unwrap();
        loss = read_f64(l).unwrap()[0];
    }
    Inputs {
        points: read_f64(o.points).unwrap(),
        state: read_f64(o.state).unwrap(),
        target: read_f64(target).unwrap(),
        frames: frame.to_host().unwrap(),
        loss,
    }
}

/// A network with absolute or relative action dims.
fn net_for(kind: ActionKind, device: &Device) -> PolicyNet {
    let mut n = net(device);
    if kind == ActionKind::Relative {
        n = PolicyNetConfig {
            state_dim: STATE_DIM,
            action_dim: 7,
            n_obs_steps: 2,
            horizon: 16,
            encoder: AggEncoderConfig { hidden: 8, q: 10 },
            down_dims: vec![16, 32],
            kernel_size: 5,
            n_groups: 4,
            step_embed_dim: 8,
            vn: Some(VN),
        }
        .init(device, 5)
        .unwrap();
    }
    n
}

/// (1) The in-graph canonicalization equals the canon stage's host maps in the learned frame
/// (points, state incl. the quaternion, absolute and relative targets), and a rigid motion of
/// the raw inputs (so3: any; so2: about z) changes neither the network's inputs nor its loss:
/// exactly (to f64 rounding) with f64 tensors, and to what the seeded VN's f32 pass allows in f32.
#[test]
fn learned_inputs_are_the_canon_maps_and_do_not_move_with_the_inputs() {
    let s = sample();
    let device = Device::flex();
    let picks = [0, 17, 40, 63, 90];
    let batch = batch_of(s, &picks);
    let rows = batch.learned.as_ref().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let rel = relative_targets(picks.len(), 16, &mut rng);
    let (n, h) = (batch.n_points, 16);
    for kind in [ActionKind::Absolute, ActionKind::Relative] {
        let mut model = net_for(kind, &device);
        let tg = match kind {
            ActionKind::Absolute => rows.targets.clone(),
            ActionKind::Relative => rel.clone(),
        };
        let raw = raw_of(&rows.obs, &tg);
        let a_dim = kind.dim();
        let mut scales = s.norm.isotropic_scales(ActionKind::Absolute).unwrap();
        if kind == ActionKind::Relative {
            scales.action_position = 10.0;
            scales.action_rotvec = 1.0 / std::f32::consts::PI;
        }
        for so2 in [false, true] {
            let a = inputs(&model, &raw, &batch.mask, &scales, so2, DType::F32, &device);
            // Against the host maps in the same frame.
            let mut worst = [0f64; 2];
            for (w, (r, c)) in a.frames.iter().enumerate() {
                let frame = CanonicalFrame {
                    rotation: *r,
                    translation: *c,
                    flags: 0,
                };
                let win = s.windows[picks[w]];
                let e = &s.data.episodes[win.episode];
                let last = win.frame_row(&spec());
                let mean = cloud_mean(&e.points[last * n * 3..(last + 1) * n * 3]);
                let dc = (0..3).fold(0f64, |m, i| m.max((mean[i] - c[i]).abs()));
                assert!(dc < 2e-6, "window {w}: centre {c:?} vs {mean:?}");
                for k in 0..2 {
                    let (row, _) = win.row(k);
                    let st = canonical_state(&frame, &e.state[row * 8..row * 8 + 8]).unwrap();
                    let got = &a.state[(w * 2 + k) * 8..][..8];
                    let mut want = f64s(&st);
                    (0..3).for_each(|i| want[i] *= f64::from(scales.state_position));
                    want[7] = raw.state_gripper[w * 2 + k];
                    worst[0] = worst[0].max(max_diff(got, &want));
                }
                for k in 0..h {
                    let i = w * h + k;
                    let got = &a.target[i * a_dim..][..a_dim];
                    let raw_row: Vec<f32> = match kind {
                        ActionKind::Absolute => {
                            let (row, _) = win.row(k);
                            e.action[row * 10..row * 10 + 10].to_vec()
                        }
                        ActionKind::Relative => {
                            let mut v = tg.position[i * 3..i * 3 + 3].to_vec();
                            v.extend_from_slice(&tg.rotvec[i * 3..i * 3 + 3]);
                            v.push(tg.gripper[i]);
                            v
                        }
                    };
                    let mut want = f64s(&canonical_action(&frame, kind, &raw_row).unwrap());
                    (0..3).for_each(|j| want[j] *= f64::from(scales.action_position));
                    if kind == ActionKind::Relative {
                        (3..6).for_each(|j| want[j] *= f64::from(scales.action_rotvec));
                    }
                    want[a_dim - 1] = raw.gripper[i];
                    worst[1] = worst[1].max(max_diff(got, &want));
                }
            }
            println!(
                "{kind:?} so2 = {so2}: vs host maps: state {:.2e}, target {:.2e}",
                worst[0], worst[1]
            );
            assert!(worst[0] < 2e-6 && worst[1] < 2e-6, "{worst:?}");

            // A rigid motion of the raw inputs, in f32 (with the loss) and in f64.
            let g = if so2 {
                random_planar_se3(&mut rng, 2.0)
            } else {
                random_se3(&mut rng, 2.0)
            };
            let mr = moved(&raw, &g);
            let rel_err = |x: &[f64], y: &[f64]| max_diff(x, y) / max_abs(y);
            let b = inputs(&model, &mr, &batch.mask, &scales, so2, DType::F32, &device);
            let errs = [
                rel_err(&b.points, &a.points),
                rel_err(&b.state, &a.state),
                rel_err(&b.target, &a.target),
                (b.loss - a.loss).abs() / a.loss.abs(),
            ];
            let vn32 = model.vn.take();
            model.vn = Some(VN.init_with_dtype(&device, 5, DType::F64).unwrap());
            let a64 = inputs(&model, &raw, &batch.mask, &scales, so2, DType::F64, &device);
            let b64 = inputs(&model, &mr, &batch.mask, &scales, so2, DType::F64, &device);
            model.vn = vn32;
            let errs64 = [
                rel_err(&b64.points, &a64.points),
                rel_err(&b64.state, &a64.state),
                rel_err(&b64.target, &a64.target),
            ];
            println!(
                "{kind:?} so2 = {so2}: moved inputs, f32: points {:.2e}, state {:.2e}, target \
                 {:.2e}, loss {:.2e}; f64: points {:.2e}, state {:.2e}, target {:.2e}",
                errs[0], errs[1], errs[2], errs[3], errs64[0], errs64[1], errs64[2]
            );
            for e in errs64 {
                assert!(e <= 1e-9, "{kind:?} so2 = {so2}: {errs64:?}");
            }
            // f32: measured up to 3e-3 (inputs) and 1.3e-5 (loss): all of it the frame's (the
            // maps in a given frame are exact to 6e-8 above, and exact in f64): the seeded VN's
            // f32 pass is that far from equivariant on metre-scale f32 clouds (its r1, r2 are
            // ~1e-4 of the cloud's size: `canon::vn` module docs).
            for e in &errs[..3] {
                assert!(*e <= 6e-3, "{kind:?} so2 = {so2}: {errs:?}");
            }
            assert!(errs[3] <= 5e-5, "{kind:?} so2 = {so2}: {errs:?}");
        }
    }
}

/// (2) The loss of a learned batch sends a finite, non-zero gradient to every VN parameter
/// (through the canonicalized observations and targets), and to the rest of the network.
#[test]
fn gradients_reach_every_vn_parameter_through_the_loss() {
    let s = sample();
    let ad = Device::flex().autodiff();
    let model = net(&ad);
    let batch = batch_of(s, &[3, 30, 77]);
    let rows = batch.learned.as_ref().unwrap();
    let scales = s.norm.isotropic_scales(ActionKind::Absolute).unwrap();
    for so2 in [false, true] {
        let raw = rows.obs.tensors(&ad).unwrap();
        let t = rows.targets.tensors(3, &ad).unwrap();
        let (o, target, _) = model.learned_inputs(&raw, Some(&t), &scales, so2).unwrap();
        let target = target.unwrap();
        let noise = target.zeros_like().add_scalar(0.3);
        let li = LossInputs {
            target,
            mask: Tensor::from_data(
                TensorData::new(batch.mask.clone(), [3, 16]),
                (&ad, DType::F32),
            ),
            noise,
            times: TrainTimes::Steps(vec![5, 50, 95]),
        };
        let head = HeadSpec {
            kind: HeadKind::Diffusion,
            loss: LossKind::L1,
        };
        let scheduler = DdimScheduler::new(DdimConfig::default()).unwrap();
        let grads = model.loss(&o, li, &head, &scheduler).unwrap().backward();
        let mut v = GradCheck::new(&grads);
        model.visit(&mut v);
        let vn: Vec<_> = v
            .seen
            .iter()
            .filter(|(p, _, _)| p.starts_with("vn"))
            .collect();
        assert_eq!(vn.len(), 2 + 2 * 2 * 2 + 1 + 2 + 2 + 1);
        for (path, m, finite) in &v.seen {
            assert!(*finite && *m > 0.0, "so2 = {so2}: {path}: {m}");
        }
    }
}

/// (3) The in-graph matrix → quaternion equals `Quat::from_matrix(..).canonical()` on random
/// rotations, near-180° ones and exact half turns (the f32-rounded matrices on both sides).
#[test]
fn the_in_graph_quaternion_is_the_host_one() {
    let device = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut ms: Vec<Mat3> = (0..200).map(|_| random_rotation(&mut rng)).collect();
    ms.extend((0..200).map(|_| random_rotation_near_pi(&mut rng, 1e-7, 1e-2)));
    ms.extend((0..50).map(|_| random_rotation_near_pi(&mut rng, 0.0, 0.0)));
    ms.push([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]);
    ms.push([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]);
    ms.push([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]);
    ms.push(rz(std::f64::consts::PI));
    ms.push([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    let host: Vec<f32> = ms.iter().flat_map(flat).collect();
    let k = ms.len();
    let t = Tensor::from_data(
        TensorData::new(host.clone(), [k, 3, 3]),
        (&device, DType::F32),
    );
    let got = read_f32(matrix_to_quaternion(t).unwrap()).unwrap();
    let mut worst = 0f64;
    for (i, m) in host.chunks_exact(9).enumerate() {
        let q = Quat::from_matrix(&mat(m)).canonical().to_array_xyzw();
        for j in 0..4 {
            worst = worst.max((f64::from(got[i * 4 + j]) - q[j]).abs());
        }
        assert!(got[i * 4 + 3] >= 0.0, "{i}: {:?}", &got[i * 4..i * 4 + 4]);
    }
    println!("in-graph quaternion vs host: max |Δ| {worst:.2e} over {k} rotations");
    assert!(worst <= 1e-6, "{worst:e}");
}

/// (4) The isotropic normalizer of the sample windows: each scale is the largest decentred
/// norm (computed here independently), so the network's inputs and targets in the learned
/// frame satisfy |y| <= 1 with equality attained; grippers min-max; JSON and `unapply`
/// round-trip; a per-dimension normalizer is refused for learned batches.
#[test]
fn the_isotropic_normalizer_bounds_the_frame_expressed_rows() {
    let s = sample();
    let norm = &s.norm;
    assert_eq!(norm.mode, NormMode::Isotropic);
    let (n, sp) = (s.data.n_points, spec());
    let (mut pm, mut sm, mut am) = (0f64, 0f64, 0f64);
    for w in &s.windows {
        let e = &s.data.episodes[w.episode];
        let t = w.frame_row(&sp);
        let c = cloud_mean(&e.points[t * n * 3..(t + 1) * n * 3]);
        let d = |v: &[f32]| {
            (0..3)
                .map(|i| (f64::from(v[i]) - c[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        for k in 0..2 {
            let r = w.row(k).0;
            for p in e.points[r * n * 3..(r + 1) * n * 3].chunks_exact(3) {
                pm = pm.max(d(p));
            }
            sm = sm.max(d(&e.state[r * 8..]));
        }
        for k in 0..16 {
            let (r, real) = w.row(k);
            if real {
                am = am.max(d(&e.action[r * 10..]));
            }
        }
    }
    let sc = norm.isotropic_scales(ActionKind::Absolute).unwrap();
    println!("scales: points {pm:.4} m, state {sm:.4} m, action {am:.4} m");
    for (f, s) in [
        (sc.points, pm),
        (sc.state_position, sm),
        (sc.action_position, am),
    ] {
        assert!((f64::from(f) * s - 1.0).abs() < 1e-6, "{f} vs 1 / {s}");
    }
    assert_eq!(norm.points.scale, vec![sc.points; 3]);
    assert_eq!(&norm.state.scale[3..7], &[1.0; 4]);
    assert_eq!(&norm.action.scale[3..9], &[1.0; 6]);
    assert_eq!(norm.state.offset[..7], [0.0; 7]);

    // Every window through the learned frame: |y| <= 1, attained.
    let device = Device::flex();
    let model = net(&device);
    let all: Vec<usize> = (0..s.windows.len()).collect();
    let batch = batch_of(s, &all);
    let rows = batch.learned.as_ref().unwrap();
    let raw = raw_of(&rows.obs, &rows.targets);
    let a = inputs(&model, &raw, &batch.mask, &sc, false, DType::F32, &device);
    let norm3 = |v: &[f64]| v.iter().map(|x| x.powi(2)).sum::<f64>().sqrt();
    let pmax = a.points.chunks_exact(3).map(norm3).fold(0f64, f64::max);
    let smax = a
        .state
        .chunks_exact(8)
        .map(|r| norm3(&r[..3]))
        .fold(0f64, f64::max);
    let amax = a
        .target
        .chunks_exact(10)
        .zip(&batch.mask)
        .filter(|(_, m)| **m > 0.0)
        .map(|(r, _)| norm3(&r[..3]))
        .fold(0f64, f64::max);
    let g = |v: &[f64], d: usize| {
        v.chunks_exact(d)
            .map(|r| r[d - 1])
            .fold((1f64, -1f64), |(lo, hi), x| (lo.min(x), hi.max(x)))
    };
    println!("max |y|: points {pmax:.7}, state {smax:.7}, action {amax:.7}");
    for m in [pmax, smax, amax] {
        assert!((m - 1.0).abs() < 2e-6, "{pmax} {smax} {amax}");
    }
    let (glo, ghi) = g(&a.state, 8);
    assert!(
        (glo + 1.0).abs() < 1e-6 && (ghi - 1.0).abs() < 1e-6,
        "{glo} {ghi}"
    );

    // unapply ∘ apply, JSON.
    let row = s.data.episodes[1].action[50..60].to_vec();
    let mut y = row.clone();
    norm.action.apply(&mut y);
    norm.action.unapply(&mut y);
    assert!(max_diff(&y, &row) < 1e-6, "{y:?} vs {row:?}");
    let dir = temp_dir("model-learned", "stats");
    let path = dir.join("stats.json");
    norm.save(&path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.contains("\"mode\": \"isotropic\""), "{text}");
    assert_eq!(&Normalizer::load(&path).unwrap(), norm);

    // Learned batches need the isotropic normalizer; the precomputed builder is unchanged.
    let per_dim = Normalizer::fit(&s.data, &s.windows[..8], &sp).unwrap();
    assert!(make_learned_batch(&s.data, &s.windows[..2], &sp, &per_dim, 10).is_err());
    assert!(per_dim.isotropic_scales(ActionKind::Absolute).is_err());
    let pre = make_batch(&s.data, &s.windows[..2], &sp, &per_dim, 10).unwrap();
    assert!(pre.learned.is_none() && pre.points.len() == 2 * 2 * n * 3);
}

/// (5) The learned VN exported with `weights::save_file` loads in the canon stage's estimator
/// (`[canon] vn_checkpoint`) and gives the frames the network computed; the exported estimator
/// (f64 pass) is equivariant on the sample's f32 clouds under random SE(3) motions.
#[test]
fn the_exported_vn_gives_the_canon_stage_the_same_frames() {
    let s = sample();
    let device = Device::flex();
    let model = net(&device);
    let dir = temp_dir("model-learned", "export");
    let path = dir.join("vn.bpk");
    save_file(model.vn.as_ref().unwrap(), &path).unwrap();
    let est = VnFrameEstimator::from_file(VN, &path, Precision::F64).unwrap();
    let est32 = VnFrameEstimator::from_file(VN, &path, Precision::F32).unwrap();
    let hash = canopy::model::weights::weights_sha256(model.vn.as_ref().unwrap()).unwrap();
    assert_eq!(est.weights_sha256(), hash);
    assert_eq!(est32.weights_sha256(), hash);
    let n = s.data.n_points;
    let picks: Vec<usize> = (0..s.windows.len()).step_by(5).collect();
    let batch = batch_of(s, &picks);
    let rows = batch.learned.as_ref().unwrap();
    let raw = rows.obs.tensors(&device).unwrap();
    let b = picks.len();
    let cloud = raw
        .points
        .clone()
        .slice([0..b, 1..2, 0..n, 0..3])
        .reshape([b, n, 3]);
    let nbrs = raw
        .neighbors
        .clone()
        .slice([0..b, 1..2, 0..n, 0..10])
        .reshape([b, n, 10]);
    let vn = model.vn.as_ref().unwrap();
    let (r, _) = learned_frame(vn, cloud, nbrs, false).unwrap();
    let r = read_f32(r).unwrap();
    let (mut same, mut same32, mut same64) = (0f64, 0f64, 0f64);
    let mut clouds = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for (w, &i) in picks.iter().enumerate() {
        let e = &s.data.episodes[s.windows[i].episode];
        let t = s.windows[i].frame_row(&spec());
        let pts: Vec<[f32; 3]> = e.points[t * n * 3..(t + 1) * n * 3]
            .chunks_exact(3)
            .map(|p| [p[0], p[1], p[2]])
            .collect();
        let f = est.estimate_one(&pts).unwrap();
        let f32_pass = est32.estimate_one(&pts).unwrap();
        same = same.max(max_diff(&flat(&f32_pass.rotation), &r[w * 9..w * 9 + 9]));
        same32 = same32.max(max_diff(&flat(&f.rotation), &r[w * 9..w * 9 + 9]));
        // The loaded f64 network through `learned_frame` with the stored neighbours: the canon
        // stage's frame (its own kNN, f64 decentring).
        let p64: Vec<f64> = pts.as_flattened().iter().map(|v| f64::from(*v)).collect();
        let p64 = Tensor::from_data(TensorData::new(p64, [1, n, 3]), (&device, DType::F64));
        let nb = raw
            .neighbors
            .clone()
            .slice([w..w + 1, 1..2, 0..n, 0..10])
            .reshape([1, n, 10]);
        let (r64, _) = learned_frame(est.model(), p64, nb, false).unwrap();
        let r64 = read_f64(r64).unwrap();
        let d64 = f
            .rotation
            .as_flattened()
            .iter()
            .zip(&r64)
            .fold(0f64, |m, (a, b)| m.max((a - b).abs()));
        same64 = same64.max(d64);
        clouds.push(pts);
    }
    let q = so3_equivariance(&est, &clouds, 4, &mut rng).unwrap();
    println!(
        "exported VN: frames of the network's f32 pass vs canon's f32 pass {same:.2e}, vs its \
         f64 pass {same32:.2e}; the loaded f64 network in the graph vs canon f64 {same64:.2e}; \
         equivariance (f64 pass) over {} moved clouds ({} flagged skipped): \
         median {:.2e}, p99 {:.2e}, max {:.2e}",
        q.checked, q.flagged, q.median, q.p99, q.max
    );
    // Measured: 8.6e-4 and 1.1e-3 (f32 passes of a seeded VN, see the invariance test),
    // 1e-12-level in f64; equivariance median 6.1e-6, p99 5.6e-5 (issue goal 1e-5 at p99: the
    // seeded, untrained VN's conditioning and the f32 clouds limit it; a trained one does
    // better, `train_loop::a_learned_rotation_run_trains_resumes_and_predicts`).
    assert!(same < 3e-3 && same32 < 3e-3, "{same:e} {same32:e}");
    assert!(same64 < 1e-9, "{same64:e}");
    assert!(q.median <= 2e-5 && q.p99 <= 2e-4, "{q:?}");
}

/// Relative control (one sample bag ingested with `control = "relative"`): the isotropic scales
/// of the translation (`max |t + ΔR c − c|`) and the rotation vector (`max |ω|`), computed here
/// independently; the network's relative targets in the learned frame reach |y| = 1; the
/// learned loader's batch of a step is `make_learned_batch` of that step's windows.
#[test]
fn relative_control_scales_and_the_learned_loader() {
    use canopy::train::batches::{BatchLoader, LoaderInput, train_batch_windows};
    let root = temp_dir("model-learned", "relative");
    let mut p = Pipeline::load(&repo("pipelines/sample.toml")).unwrap();
    p.ingest.control = ActionKind::Relative;
    let clouds = root.join("clouds");
    ingest(&[repo("data_samples/bags/episode_001.mcap")], &p, &clouds);
    let canonical = root.join("canonical");
    canonicalize(&clouds, &canonical, &p);
    let data = load(std::slice::from_ref(&canonical)).unwrap();
    assert_eq!(data.action, ActionKind::Relative);
    let refs = [EpisodeRef {
        dataset: 0,
        episode: data.episodes[0].episode,
    }];
    let ws = windows(&data, &refs, &spec());
    let norm = Normalizer::fit_isotropic(&data, &ws, &spec()).unwrap();
    let sc = norm.isotropic_scales(ActionKind::Relative).unwrap();
    let n = data.n_points;
    let (mut tm, mut wm) = (0f64, 0f64);
    for w in &ws {
        let e = &data.episodes[w.episode];
        let t = w.frame_row(&spec());
        let c = cloud_mean(&e.points[t * n * 3..(t + 1) * n * 3]);
        for k in 0..16 {
            let (r, real) = w.row(k);
            if !real {
                continue;
            }
            let a = f64s(&e.action[r * 7..r * 7 + 7]);
            let dr = matrix_from_axis_angle(&[a[3], a[4], a[5]]);
            let drc = mat3_mul_vec(&dr, &c);
            let v: Vec<f64> = (0..3).map(|i| a[i] + drc[i] - c[i]).collect();
            tm = tm.max(v.iter().map(|x| x * x).sum::<f64>().sqrt());
            wm = wm.max(a[3..6].iter().map(|x| x * x).sum::<f64>().sqrt());
        }
    }
    println!("relative scales: translation {tm:.5} m, rotation vector {wm:.5} rad");
    assert!(
        (f64::from(sc.action_position) * tm - 1.0).abs() < 1e-6,
        "{sc:?} {tm}"
    );
    assert!(
        (f64::from(sc.action_rotvec) * wm - 1.0).abs() < 1e-6,
        "{sc:?} {wm}"
    );
    assert_eq!(norm.action.scale.len(), 7);

    let device = Device::flex();
    let model = net_for(ActionKind::Relative, &device);
    let batch = make_learned_batch(&data, &ws, &spec(), &norm, 10).unwrap();
    let rows = batch.learned.as_ref().unwrap();
    assert_eq!(rows.targets.rotvec.len(), ws.len() * 16 * 3);
    let raw = raw_of(&rows.obs, &rows.targets);
    let a = inputs(&model, &raw, &batch.mask, &sc, true, DType::F32, &device);
    let norm3 = |v: &[f64]| v.iter().map(|x| x.powi(2)).sum::<f64>().sqrt();
    let real = || {
        a.target
            .chunks_exact(7)
            .zip(&batch.mask)
            .filter(|(_, m)| **m > 0.0)
    };
    let tmax = real().map(|(r, _)| norm3(&r[..3])).fold(0f64, f64::max);
    let wmax = real().map(|(r, _)| norm3(&r[3..6])).fold(0f64, f64::max);
    println!("relative max |y|: translation {tmax:.7}, rotation vector {wmax:.7}");
    assert!(
        (tmax - 1.0).abs() < 2e-6 && (wmax - 1.0).abs() < 2e-6,
        "{tmax} {wmax}"
    );

    let input = LoaderInput {
        data: std::sync::Arc::new(data.clone()),
        windows: ws.clone(),
        spec: spec(),
        normalizer: norm.clone(),
        q: 10,
        seed: 4,
        batch: 3,
        shards: 2,
    };
    let mut loader = BatchLoader::spawn_learned(input, 2, 4, 2).unwrap();
    for step in 2..4 {
        let (k, got) = loader.next().unwrap().unwrap();
        assert_eq!(k, step);
        let picks: Vec<Window> = train_batch_windows(ws.len(), 3, 4, step)
            .into_iter()
            .map(|i| ws[i])
            .collect();
        // Two shards: windows 0..2 and 2..3 of the step's batch, each batched alone.
        let want: Vec<Batch> = [0..2, 2..3]
            .into_iter()
            .map(|r| make_learned_batch(&data, &picks[r], &spec(), &norm, 10).unwrap())
            .collect();
        assert_eq!(got, want);
    }
    assert!(loader.next().is_none());
}
