//! The Vector Neuron rotation estimator (`model::vn*`): equivariance (exact inputs and f32
//! clouds), invariances, rotation output, determinism, weights round trip, gradients, errors,
//! and agreement with a plain f64 re-implementation of the official network's formulas.

use burn::module::{Module, Param};
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use canopy::canon::knn::knn;
use canopy::canon::vn::frame::KNN_TIE_GAP;
use canopy::canon::vn::{Precision, VnFrameEstimator, VnOutput, frame_of};
use canopy::canon::{EstimateError, FrameEstimator, flags};
use canopy::geometry::sample::random_rotation;
use canopy::geometry::{
    Mat3, Vec3, cross, det3, gram_schmidt_columns, is_rotation, mat3_max_abs_diff, mat3_mul,
    mat3_mul_vec, norm, orthogonality_error, vec3_max_abs_diff,
};
use canopy::model::tensors::{neighbors_tensor, points_tensor, points_tensor_f64, read_f64};
use canopy::model::{ModelError, VnEstimator, VnEstimatorConfig, gram_schmidt, weights};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::support::GradCheck;

const N: usize = 256;
const K: usize = 10;
const SEED: u64 = 20_251_213;

/// A scene-like cloud: 2-4 random boxes of 2-30 cm sides, centred within 40 cm of a random
/// point up to 1 m from the origin; points uniform inside the boxes.
fn random_cloud(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f32; 3]> {
    let parts = rng.random_range(2..=4usize);
    let origin: Vec3 = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
    let boxes: Vec<(Vec3, Vec3)> = (0..parts)
        .map(|_| {
            let c: Vec3 = std::array::from_fn(|i| origin[i] + rng.random_range(-0.4..0.4));
            let s: Vec3 = std::array::from_fn(|_| rng.random_range(0.02..0.3));
            (c, s)
        })
        .collect();
    (0..n)
        .map(|i| {
            let (c, s) = boxes[i % parts];
            std::array::from_fn(|a| (c[a] + s[a] * rng.random_range(-0.5..0.5)) as f32)
        })
        .collect()
}

/// `Q x + b` in f64, rounded to f32.
fn transform(cloud: &[[f32; 3]], q: &Mat3, b: &Vec3) -> Vec<[f32; 3]> {
    cloud
        .iter()
        .map(|p| {
            let r = mat3_mul_vec(q, &p.map(f64::from));
            std::array::from_fn(|a| (r[a] + b[a]) as f32)
        })
        .collect()
}

/// The f64 decentred copy of an f32 cloud.
fn decentred(cloud: &[[f32; 3]]) -> Vec<[f64; 3]> {
    let n = cloud.len() as f64;
    let mut m = [0f64; 3];
    for p in cloud {
        for a in 0..3 {
            m[a] += f64::from(p[a]);
        }
    }
    let m = m.map(|s| s / n);
    cloud
        .iter()
        .map(|p| std::array::from_fn(|a| f64::from(p[a]) - m[a]))
        .collect()
}

/// 64 random clouds x, random motions (Q, b) and the moved clouds f32(Q x + b).
#[allow(clippy::type_complexity)]
fn moved_batch(
    rng: &mut ChaCha8Rng,
) -> (Vec<Vec<[f32; 3]>>, Vec<(Mat3, Vec3)>, Vec<Vec<[f32; 3]>>) {
    let xs: Vec<Vec<[f32; 3]>> = (0..64).map(|_| random_cloud(rng, N)).collect();
    let motions: Vec<(Mat3, Vec3)> = (0..64)
        .map(|_| {
            let b: Vec3 = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
            (random_rotation(rng), b)
        })
        .collect();
    let ys = xs
        .iter()
        .zip(&motions)
        .map(|(x, (q, b))| transform(x, q, b))
        .collect();
    (xs, motions, ys)
}

fn frozen(precision: Precision) -> VnFrameEstimator {
    VnFrameEstimator::seeded(VnEstimatorConfig::default(), SEED, precision).unwrap()
}

fn slices<T>(v: &[Vec<T>]) -> Vec<&[T]> {
    v.iter().map(Vec::as_slice).collect()
}

fn quantile(mut v: Vec<f64>, f: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * f).round() as usize]
}

/// Rotations `[B, 3, 3]` (or vectors) of a batch of f64 clouds through the model, as f64.
fn model_out(
    model: &VnEstimator,
    device: &Device,
    dtype: DType,
    clouds: &[Vec<[f64; 3]>],
    nn: &[Vec<u16>],
    rotation: bool,
) -> Vec<f64> {
    let n = clouds[0].len();
    let pts = points_tensor_f64(&slices(clouds), device, dtype).unwrap();
    let nbr = neighbors_tensor(&slices(nn), n, model.k, device).unwrap();
    let out = if rotation {
        model.forward(pts, nbr).unwrap()
    } else {
        model.vectors(pts, nbr).unwrap()
    };
    read_f64(out).unwrap()
}

fn mat(v: &[f64]) -> Mat3 {
    [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]
}

/// The network itself is SO(3)-equivariant: on exactly rotated f64 inputs with the same kNN
/// indices, R(Q x) = Q R(x) up to f64 rounding. 1,024 random (cloud, Q) cases.
#[test]
fn network_so3_equivariance_exact_inputs() {
    let device = Device::flex();
    let model = VnEstimatorConfig::default()
        .init_with_dtype(&device, SEED, DType::F64)
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0002);
    let mut worst = 0f64;
    for _ in 0..32 {
        let xs: Vec<Vec<[f32; 3]>> = (0..32).map(|_| random_cloud(&mut rng, N)).collect();
        let qs: Vec<Mat3> = (0..32).map(|_| random_rotation(&mut rng)).collect();
        let xd: Vec<Vec<[f64; 3]>> = xs.iter().map(|x| decentred(x)).collect();
        let yd: Vec<Vec<[f64; 3]>> = xd
            .iter()
            .zip(&qs)
            .map(|(x, q)| x.iter().map(|p| mat3_mul_vec(q, p)).collect())
            .collect();
        let nn: Vec<Vec<u16>> = xs.iter().map(|x| knn(x, K).unwrap()).collect();
        let rx = model_out(&model, &device, DType::F64, &xd, &nn, true);
        let ry = model_out(&model, &device, DType::F64, &yd, &nn, true);
        for (c, q) in qs.iter().enumerate() {
            let (a, b) = (mat(&rx[9 * c..]), mat(&ry[9 * c..]));
            worst = worst.max(mat3_max_abs_diff(&b, &mat3_mul(q, &a)));
        }
    }
    eprintln!("vn network, exact inputs, 1024 cases: max |R(Qx) - Q R(x)| = {worst:.2e}");
    assert!(worst <= 1e-9, "network equivariance error {worst:e}");
}

/// The whole estimator on f32 clouds, the canon stage's input: y = f32(Q x + b) carries its own
/// rounding (up to ~1e-6 of the cloud's size at these coordinates), which the network
/// amplifies, and rounding can swap near-tied neighbours (flagged). 1,024 random (cloud, Q, b):
/// the statistics of |R(y) - Q R(x)| are printed and bounded.
#[test]
fn estimator_so3_equivariance_f32_clouds() {
    let est = frozen(Precision::F64);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0001);
    let (mut errors, mut max_trans, mut flagged) = (Vec::new(), 0f64, 0usize);
    for _ in 0..16 {
        let (xs, motions, ys) = moved_batch(&mut rng);
        let fx = est.estimate(&slices(&xs)).unwrap();
        let fy = est.estimate(&slices(&ys)).unwrap();
        for ((a, b), (q, t)) in fx.iter().zip(&fy).zip(&motions) {
            if (a.flags | b.flags) & flags::DEGENERATE != 0 {
                flagged += 1;
                continue;
            }
            errors.push(mat3_max_abs_diff(&b.rotation, &mat3_mul(q, &a.rotation)));
            let moved = mat3_mul_vec(q, &a.translation);
            let moved = std::array::from_fn(|i| moved[i] + t[i]);
            max_trans = max_trans.max(vec3_max_abs_diff(&b.translation, &moved));
        }
    }
    let checked = errors.len();
    let (p50, p90) = (quantile(errors.clone(), 0.5), quantile(errors.clone(), 0.9));
    let (p99, max) = (quantile(errors.clone(), 0.99), quantile(errors, 1.0));
    eprintln!(
        "vn estimator, f32 clouds, {checked} unflagged of 1024: |R(Qx+b) - Q R(x)| median \
         {p50:.2e}, p90 {p90:.2e}, p99 {p99:.2e}, max {max:.2e}; translation max {max_trans:.2e} \
         m; {flagged} flagged (kNN near-ties < {KNN_TIE_GAP:e} m)"
    );
    assert_eq!(checked + flagged, 1024);
    assert!(flagged <= 160, "{flagged} flagged");
    assert!(
        p50 <= 1e-5 && p99 <= 2e-4 && max <= 1e-3,
        "{p50:e} {p99:e} {max:e}"
    );
    assert!(max_trans <= 1e-6, "translation error {max_trans:e}");
}

/// The 24 rotations that permute and negate axes are exact in f32: the estimator's only
/// rounding is then its own (kNN, f64 forward), and R(Q x) = Q R(x) to f64 precision.
#[test]
fn estimator_equivariance_under_exact_rotations() {
    let mut rots = Vec::new();
    for perm in [
        [0, 1, 2],
        [1, 2, 0],
        [2, 0, 1],
        [1, 0, 2],
        [0, 2, 1],
        [2, 1, 0],
    ] {
        for signs in 0..8u32 {
            let mut m = [[0f64; 3]; 3];
            for (row, &col) in perm.iter().enumerate() {
                m[row][col] = if signs >> row & 1 == 1 { -1.0 } else { 1.0 };
            }
            if det3(&m) > 0.0 {
                rots.push(m);
            }
        }
    }
    assert_eq!(rots.len(), 24);
    let est = frozen(Precision::F64);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0003);
    let xs: Vec<Vec<[f32; 3]>> = (0..8).map(|_| random_cloud(&mut rng, N)).collect();
    let fx = est.estimate(&slices(&xs)).unwrap();
    let mut worst = 0f64;
    for q in &rots {
        let ys: Vec<Vec<[f32; 3]>> = xs.iter().map(|x| transform(x, q, &[0.0; 3])).collect();
        let fy = est.estimate(&slices(&ys)).unwrap();
        for (a, b) in fx.iter().zip(&fy) {
            worst = worst.max(mat3_max_abs_diff(&b.rotation, &mat3_mul(q, &a.rotation)));
        }
    }
    eprintln!("vn estimator, 192 exact rotations: max error {worst:.2e}");
    assert!(worst <= 1e-9, "{worst:e}");
}

/// On a dyadic grid, x + b is exact in f32 and the f64 mean exact: decentring gives the same
/// cloud bit for bit, so the frame's rotation is identical and its translation moves by b.
#[test]
fn translation_invariance_is_exact() {
    let est = frozen(Precision::F64);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0004);
    let grid = |v: f64, step: f64| (v / step).round() * step;
    for _ in 0..8 {
        let x: Vec<[f32; 3]> = random_cloud(&mut rng, N)
            .iter()
            .map(|p| p.map(|v| grid(f64::from(v), 1.0 / 1_048_576.0) as f32))
            .collect();
        let b: Vec3 = std::array::from_fn(|_| grid(rng.random_range(-1.0..1.0), 1.0 / 1024.0));
        let y = transform(&x, &canopy::geometry::identity(), &b);
        let (fx, fy) = (est.estimate_one(&x).unwrap(), est.estimate_one(&y).unwrap());
        assert_eq!(fx.rotation, fy.rotation);
        let moved: Vec3 = std::array::from_fn(|i| fx.translation[i] + b[i]);
        assert_eq!(fy.translation, moved);
        assert_eq!(fx.flags, fy.flags);
    }
}

/// Outputs are rotations: orthonormal with det +1 (host Gram–Schmidt in f64; the tensor
/// Gram–Schmidt in f32 and f64).
#[test]
fn outputs_are_rotations() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0005);
    let xs: Vec<Vec<[f32; 3]>> = (0..16).map(|_| random_cloud(&mut rng, N)).collect();
    for f in frozen(Precision::F64).estimate(&slices(&xs)).unwrap() {
        assert!(is_rotation(&f.rotation, 1e-12), "{:?}", f.rotation);
    }
    let device = Device::flex();
    let xd: Vec<Vec<[f64; 3]>> = xs.iter().map(|x| decentred(x)).collect();
    let nn: Vec<Vec<u16>> = xs.iter().map(|x| knn(x, K).unwrap()).collect();
    for (dtype, tol) in [(DType::F32, 1e-5), (DType::F64, 1e-12)] {
        let model = VnEstimatorConfig::default()
            .init_with_dtype(&device, SEED, dtype)
            .unwrap();
        let r = model_out(&model, &device, dtype, &xd, &nn, true);
        for c in 0..xs.len() {
            let m = mat(&r[9 * c..]);
            assert!(orthogonality_error(&m) <= tol, "{dtype:?} {m:?}");
            assert!((det3(&m) - 1.0).abs() <= tol, "{dtype:?} {m:?}");
        }
    }
    // The tensor Gram-Schmidt is the geometry one, column for column.
    let v = [[0.3, -1.2, 0.5], [2.0, 0.1, -0.7]];
    let t = Tensor::<3>::from_data(
        TensorData::new(v.concat(), [1, 2, 3]),
        (&device, DType::F64),
    );
    let got = mat(&read_f64(gram_schmidt(t)).unwrap());
    let want = gram_schmidt_columns(v[0], v[1]).unwrap();
    assert!(mat3_max_abs_diff(&got, &want) <= 1e-15, "{got:?} {want:?}");
}

/// Renumbering the points (and the kNN indices with them) leaves the output unchanged: every
/// pooling is a mean.
#[test]
fn point_permutation_invariance() {
    let device = Device::flex();
    let model = VnEstimatorConfig::default()
        .init_with_dtype(&device, SEED, DType::F64)
        .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0006);
    let xs: Vec<Vec<[f32; 3]>> = (0..8).map(|_| random_cloud(&mut rng, N)).collect();
    let xd: Vec<Vec<[f64; 3]>> = xs.iter().map(|x| decentred(x)).collect();
    let nn: Vec<Vec<u16>> = xs.iter().map(|x| knn(x, K).unwrap()).collect();
    let (mut pd, mut pn) = (Vec::new(), Vec::new());
    for (x, n) in xd.iter().zip(&nn) {
        // perm[i] = old index of new point i; inv[old] = new.
        let mut perm: Vec<usize> = (0..N).collect();
        for i in (1..N).rev() {
            perm.swap(i, rng.random_range(0..=i));
        }
        let mut inv = vec![0u16; N];
        for (new, &old) in perm.iter().enumerate() {
            inv[old] = new as u16;
        }
        pd.push(perm.iter().map(|&o| x[o]).collect::<Vec<_>>());
        pn.push(
            perm.iter()
                .flat_map(|&o| n[o * K..(o + 1) * K].iter().map(|&j| inv[usize::from(j)]))
                .collect::<Vec<u16>>(),
        );
    }
    let a = model_out(&model, &device, DType::F64, &xd, &nn, true);
    let b = model_out(&model, &device, DType::F64, &pd, &pn, true);
    let worst = a
        .iter()
        .zip(&b)
        .map(|(p, q)| (p - q).abs())
        .fold(0.0, f64::max);
    assert!(worst <= 1e-10, "{worst:e}");
}

/// Same seed: same weights (bit for bit, hash pinned); another seed: other weights.
#[test]
fn seeded_init_is_deterministic() {
    let device = Device::flex();
    let cfg = VnEstimatorConfig::default();
    let a = cfg.init(&device, SEED).unwrap();
    let b = cfg.init(&device, SEED).unwrap();
    let c = cfg.init(&device, SEED + 1).unwrap();
    let (ha, hb, hc) = (
        weights::weights_sha256(&a).unwrap(),
        weights::weights_sha256(&b).unwrap(),
        weights::weights_sha256(&c).unwrap(),
    );
    assert_eq!(ha, hb);
    assert_ne!(ha, hc);
    assert_eq!(
        ha, PINNED_HASH,
        "the seeded init changed: frozen datasets would not reproduce"
    );
    // The f64 copy holds the same (f32-rounded) values.
    let d = cfg.init_with_dtype(&device, SEED, DType::F64).unwrap();
    assert_eq!(weights::weights_sha256(&d).unwrap(), ha);
    // Parameter count of the official defaults.
    let h = 48;
    let encoder = 3 * h + h * h + 4 * (2 * h * h + 2 * h * h + h * h) + 4 * h * h;
    let regressor = h * 512 + 512 * 512 + 512 * 256 + 256 * 256 + 256 * 2;
    assert_eq!(a.num_params(), encoder + regressor);
    assert_eq!(a.config(), cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0007);
    let xs: Vec<Vec<[f32; 3]>> = (0..2).map(|_| random_cloud(&mut rng, N)).collect();
    let xd: Vec<Vec<[f64; 3]>> = xs.iter().map(|x| decentred(x)).collect();
    let nn: Vec<Vec<u16>> = xs.iter().map(|x| knn(x, K).unwrap()).collect();
    let va = model_out(&a, &device, DType::F32, &xd, &nn, false);
    let vb = model_out(&b, &device, DType::F32, &xd, &nn, false);
    let vc = model_out(&c, &device, DType::F32, &xd, &nn, false);
    assert_eq!(va, vb);
    assert_ne!(va, vc);
}

/// `weights_sha256` of `VnEstimatorConfig::default().init(_, SEED)`.
const PINNED_HASH: &str = "5e83375096099ef75c2ae1d2104cb5d14fee751e6c7bb353051abb535826f088";

/// Save -> load (file and bytes) restores the weights exactly; loading into a model of another
/// shape, or from a missing file, is an error.
#[test]
fn weights_round_trip() {
    let device = Device::flex();
    let cfg = VnEstimatorConfig::default();
    let a = cfg.init(&device, SEED).unwrap();
    let dir = std::env::temp_dir().join(format!("canopy-vn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("vn.bpk");
    weights::save_file(&a, &path).unwrap();
    let b = weights::load_file(cfg.init(&device, 99).unwrap(), &path).unwrap();
    let c = weights::from_bytes(
        cfg.init(&device, 98).unwrap(),
        &weights::to_bytes(&a).unwrap(),
    )
    .unwrap();
    let ha = weights::weights_sha256(&a).unwrap();
    assert_eq!(weights::weights_sha256(&b).unwrap(), ha);
    assert_eq!(weights::weights_sha256(&c).unwrap(), ha);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0008);
    let xs: Vec<Vec<[f32; 3]>> = (0..2).map(|_| random_cloud(&mut rng, N)).collect();
    let xd: Vec<Vec<[f64; 3]>> = xs.iter().map(|x| decentred(x)).collect();
    let nn: Vec<Vec<u16>> = xs.iter().map(|x| knn(x, K).unwrap()).collect();
    let va = model_out(&a, &device, DType::F32, &xd, &nn, true);
    assert_eq!(va, model_out(&b, &device, DType::F32, &xd, &nn, true));
    assert_eq!(va, model_out(&c, &device, DType::F32, &xd, &nn, true));
    // An f32 checkpoint into the f64 estimator: same weights, same hash.
    let est = VnFrameEstimator::from_file(cfg, &path, Precision::F64).unwrap();
    assert_eq!(est.weights_sha256(), ha);
    assert_eq!(est.name(), "vn");
    // Wrong shapes and missing files are errors, not panics.
    let small = VnEstimatorConfig { hidden: 32, ..cfg };
    let wrong = weights::load_file(small.init(&device, 0).unwrap(), &path);
    assert!(
        matches!(wrong, Err(ModelError::Weights { .. })),
        "{wrong:?}"
    );
    let missing = weights::load_file(cfg.init(&device, 0).unwrap(), &dir.join("none.bpk"));
    assert!(matches!(missing, Err(ModelError::Weights { .. })));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Gradients of a loss of R reach every parameter, finite and not all zero (the "learned"
/// variant trains the estimator end to end).
#[test]
fn gradients_reach_every_parameter() {
    let device = Device::flex().autodiff();
    let model = VnEstimatorConfig::default().init(&device, SEED).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0009);
    let xs: Vec<Vec<[f32; 3]>> = (0..2).map(|_| random_cloud(&mut rng, 64)).collect();
    let xd: Vec<Vec<[f32; 3]>> = xs
        .iter()
        .map(|x| decentred(x).iter().map(|p| p.map(|v| v as f32)).collect())
        .collect();
    let nn: Vec<Vec<u16>> = xs.iter().map(|x| knn(x, K).unwrap()).collect();
    let pts = points_tensor(&slices(&xd), &device).unwrap();
    let nbr: Tensor<3, Int> = neighbors_tensor(&slices(&nn), 64, K, &device).unwrap();
    let target: Vec<f32> = (0..18).map(|_| rng.random_range(-1.0f32..1.0)).collect();
    let target = Tensor::<3>::from_data(TensorData::new(target, [2, 3, 3]), &device);
    let loss = (model.forward(pts, nbr).unwrap() - target).square().sum();
    let grads = loss.backward();
    let mut v = GradCheck::new(&grads);
    model.visit(&mut v);
    // conv_in (2) + 4 x (2 + 2) + conv_out + fc1 (2) + fc2 (2) + head = 24 tensors.
    assert_eq!(v.seen.len(), 24, "{:?}", v.seen);
    for (path, max_abs, finite) in &v.seen {
        assert!(*finite, "{path}: non-finite gradient");
        assert!(*max_abs > 0.0, "{path}: zero gradient");
    }
}

/// Bad input is an error, never a panic.
#[test]
fn bad_inputs_are_errors() {
    let est = frozen(Precision::F64);
    let empty: Vec<[f32; 3]> = Vec::new();
    assert!(matches!(
        est.estimate_one(&empty),
        Err(EstimateError::Empty)
    ));
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_000a);
    let mut nan = random_cloud(&mut rng, 32);
    nan[7][1] = f32::NAN;
    assert!(matches!(
        est.estimate_one(&nan),
        Err(EstimateError::NonFinite(7))
    ));
    let few = random_cloud(&mut rng, K - 1);
    assert!(matches!(
        est.estimate_one(&few),
        Err(EstimateError::Model(_))
    ));
    // Exactly k points: every point is every point's neighbour; still a frame.
    let exact = random_cloud(&mut rng, K);
    assert!(est.estimate_one(&exact).is_ok());
    // Mixed sizes in one call are fine (separate passes).
    let (a, b) = (random_cloud(&mut rng, 40), random_cloud(&mut rng, 50));
    assert_eq!(est.estimate(&[&a, &b, &a]).unwrap().len(), 3);

    let device = Device::flex();
    let model = VnEstimatorConfig::default().init(&device, 1).unwrap();
    let pts = points_tensor(&[&a], &device).unwrap();
    let nn = knn(&a, K - 1).unwrap();
    let short = neighbors_tensor(&[&nn], 40, K - 1, &device).unwrap();
    assert!(matches!(
        model.vectors(pts, short),
        Err(ModelError::Shape { .. })
    ));
    let mut bad = knn(&a, K).unwrap();
    bad[13] = 40;
    assert!(matches!(
        neighbors_tensor(&[&bad], 40, K, &device),
        Err(ModelError::NeighborIndex {
            point: 1,
            slot: 3,
            index: 40,
            ..
        })
    ));
    assert!(matches!(
        points_tensor(&[&a, &b], &device),
        Err(ModelError::Shape { .. })
    ));
    let zero = VnEstimatorConfig {
        hidden: 0,
        ..VnEstimatorConfig::default()
    };
    assert!(matches!(zero.init(&device, 0), Err(ModelError::Config(_))));
}

/// The degeneracy rules of `frame_of`.
#[test]
fn degenerate_frames_are_flagged() {
    let out = |r1: Vec3, r2: Vec3, knn_gap: f64| VnOutput {
        mean: [0.1, 0.2, 0.3],
        vectors: [r1, r2],
        knn_gap,
    };
    let good = frame_of(&out([1e-4, 0.0, 0.0], [0.0, 2e-4, 1e-4], 1e-3));
    assert_eq!(good.flags, 0);
    assert_eq!(
        good.rotation,
        gram_schmidt_columns([1e-4, 0.0, 0.0], [0.0, 2e-4, 1e-4]).unwrap()
    );
    assert_eq!(good.translation, [0.1, 0.2, 0.3]);
    let cases = [
        out([1.0, 0.0, 0.0], [1.0, 1e-5, 0.0], 1.0), // near-parallel
        out([0.0; 3], [0.0, 1.0, 0.0], 1.0),         // zero r1: identity
        out([1e-13, 0.0, 0.0], [0.0, 1e-13, 0.0], 1.0), // tiny
        out([1e-8, 0.0, 0.0], [0.0, 1.0, 0.0], 1.0), // r1 negligible next to r2
        out([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 1e-7), // kNN near-tie
        out([f64::NAN, 0.0, 0.0], [0.0, 1.0, 0.0], 1.0),
    ];
    let cases: Vec<_> = cases.iter().map(frame_of).collect();
    for (i, c) in cases.iter().enumerate() {
        assert_eq!(c.flags, flags::DEGENERATE, "case {i}");
        assert!(is_rotation(&c.rotation, 1e-12), "case {i}");
    }
    assert_eq!(cases[1].rotation, canopy::geometry::identity());
}

/// The tensor implementation computes the official network: a plain f64 re-implementation of
/// `VecPointNet` + `VN_Regressor` (concatenation with the global mean, the activation as
/// `q_orth + k̂ · leaky(<q, k̂>)`, the final linear before pooling) on a small configuration,
/// with the same weights, agrees to f64 rounding (amplified ~1e4 by the pooling's cancellation:
/// a wrong formula differs at O(1)).
#[test]
fn matches_a_plain_reimplementation() {
    let device = Device::flex();
    let cfg = VnEstimatorConfig {
        hidden: 6,
        layers: 2,
        k: 4,
    };
    let model = cfg.init_with_dtype(&device, 5, DType::F64).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_000b);
    let xs: Vec<Vec<[f32; 3]>> = (0..3).map(|_| random_cloud(&mut rng, 24)).collect();
    let xd: Vec<Vec<[f64; 3]>> = xs.iter().map(|x| decentred(x)).collect();
    let nn: Vec<Vec<u16>> = xs.iter().map(|x| knn(x, cfg.k).unwrap()).collect();
    let got = model_out(&model, &device, DType::F64, &xd, &nn, false);
    let w = Weights::of(&model);
    let mut worst = 0f64;
    for (c, (x, n)) in xd.iter().zip(&nn).enumerate() {
        let want = reference(&w, x, n, cfg.k);
        for (j, r) in want.iter().enumerate() {
            let g = [
                got[6 * c + 3 * j],
                got[6 * c + 3 * j + 1],
                got[6 * c + 3 * j + 2],
            ];
            let err = vec3_max_abs_diff(&g, r) / norm(r);
            assert!(err <= 1e-9, "cloud {c} vector {j}: {g:?} vs {r:?}");
            worst = worst.max(err);
        }
    }
    eprintln!("vn network vs plain f64 re-implementation: max relative error {worst:.2e}");
}

/// Vector features: one `[x, y, z]` per channel.
type Feat = Vec<Vec3>;

/// A weight matrix `[in][out]`.
struct Mat {
    rows: usize,
    cols: usize,
    v: Vec<f64>,
}

fn param(p: &Param<Tensor<2>>) -> Mat {
    let t = p.val();
    let [rows, cols] = t.dims();
    Mat {
        rows,
        cols,
        v: read_f64(t).unwrap(),
    }
}

struct LinAct {
    lin: Mat,
    dir: Mat,
    slope: f64,
}

struct Weights {
    conv_in: LinAct,
    layers: Vec<LinAct>,
    globals: Vec<LinAct>,
    conv_out: Mat,
    fc: [LinAct; 2],
    head: Mat,
}

impl Weights {
    fn of(m: &VnEstimator) -> Self {
        let la = |l: &canopy::model::vn::VnLinearAct| LinAct {
            lin: param(&l.lin.weight),
            dir: param(&l.act.dir.weight),
            slope: l.act.negative_slope,
        };
        Weights {
            conv_in: la(&m.encoder.conv_in),
            layers: m.encoder.layers.iter().map(la).collect(),
            globals: m.encoder.global_layers.iter().map(la).collect(),
            conv_out: param(&m.encoder.conv_out.weight),
            fc: [la(&m.regressor.fc1), la(&m.regressor.fc2)],
            head: param(&m.regressor.head.weight),
        }
    }
}

fn linear(x: &Feat, w: &Mat) -> Feat {
    assert_eq!(x.len(), w.rows);
    (0..w.cols)
        .map(|o| {
            let mut s = [0f64; 3];
            for (i, xi) in x.iter().enumerate() {
                for a in 0..3 {
                    s[a] += w.v[i * w.cols + o] * xi[a];
                }
            }
            s
        })
        .collect()
}

fn lin_act(x: &Feat, l: &LinAct) -> Feat {
    let q = linear(x, &l.lin);
    let k = linear(&q, &l.dir);
    q.iter()
        .zip(&k)
        .map(|(q, k)| {
            let kd = k.map(|v| v / norm(k).max(1e-12));
            let p = q[0] * kd[0] + q[1] * kd[1] + q[2] * kd[2];
            let acted = if p >= 0.0 { p } else { l.slope * p };
            std::array::from_fn(|a| (q[a] - p * kd[a]) + kd[a] * acted)
        })
        .collect()
}

fn mean(fs: &[Feat]) -> Feat {
    let n = fs.len() as f64;
    (0..fs[0].len())
        .map(|c| std::array::from_fn(|a| fs.iter().map(|f| f[c][a]).sum::<f64>() / n))
        .collect()
}

/// The official network's forward pass, written from its formulas.
fn reference(w: &Weights, x: &[[f64; 3]], nn: &[u16], k: usize) -> Feat {
    let n = x.len();
    // Graph features.
    let nbr: Vec<Vec<Vec3>> = (0..n)
        .map(|i| (0..k).map(|s| x[usize::from(nn[i * k + s])]).collect())
        .collect();
    let centred: Vec<Vec<Vec3>> = nbr
        .iter()
        .map(|ns| {
            let m: Vec3 = std::array::from_fn(|a| ns.iter().map(|p| p[a]).sum::<f64>() / k as f64);
            ns.iter()
                .map(|p| std::array::from_fn(|a| p[a] - m[a]))
                .collect()
        })
        .collect();
    let all: Vec<f64> = centred.iter().flatten().flatten().copied().collect();
    let mu = all.iter().sum::<f64>() / all.len() as f64;
    let var = all.iter().map(|v| (v - mu) * (v - mu)).sum::<f64>() / (all.len() - 1) as f64;
    let scale = var.sqrt() + 1e-5;
    let mut per_point: Vec<Feat> = Vec::with_capacity(n);
    for i in 0..n {
        let xd = x[i].map(|v| v / norm(&x[i]).max(1e-12));
        let edges: Vec<Feat> = centred[i]
            .iter()
            .map(|c| {
                let c = c.map(|v| v / scale);
                vec![
                    cross(&xd, &c),
                    std::array::from_fn(|a| c[a] - x[i][a]),
                    x[i],
                ]
            })
            .collect();
        let acted: Vec<Feat> = edges.iter().map(|e| lin_act(e, &w.conv_in)).collect();
        per_point.push(mean(&acted));
    }
    let mut y = per_point;
    let mut blocks: Vec<Vec<Feat>> = Vec::new();
    for (layer, global) in w.layers.iter().zip(&w.globals) {
        y = y.iter().map(|f| lin_act(f, layer)).collect();
        let g = mean(&y);
        y = y
            .iter()
            .map(|f| lin_act(&f.iter().chain(&g).copied().collect(), global))
            .collect();
        blocks.push(y.clone());
    }
    let out: Vec<Feat> = (0..n)
        .map(|i| {
            let cat: Feat = blocks.iter().flat_map(|b| b[i].clone()).collect();
            linear(&cat, &w.conv_out)
        })
        .collect();
    let f = mean(&out);
    let f = lin_act(&lin_act(&f, &w.fc[0]), &w.fc[1]);
    linear(&f, &w.head)
}

/// Rank correlation (Spearman) of two samples.
fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let rank = |v: &[f64]| {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        for (k, &i) in idx.iter().enumerate() {
            r[i] = k as f64;
        }
        r
    };
    let (ra, rb) = (rank(a), rank(b));
    let m = (a.len() as f64 - 1.0) / 2.0;
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - m) * (y - m)).sum();
    let var: f64 = ra.iter().map(|x| (x - m) * (x - m)).sum();
    cov / var
}

/// Which per-frame quantity would predict the f32-rounding error |R(f32(Qx+b)) - Q R(x)| of
/// the seeded network, so that bad frames could be flagged? Candidates: a perturbation probe
/// (the same error for one fixed rotation, i.e. twice the work), the output norms |r1|,
/// |r2 ⊥ r1| relative to the cloud's RMS radius, and the sine between r1 and r2. Prints the
/// rank correlation of each with the error over 1,024 cases, and the worst error left when the
/// 10% most suspicious frames are flagged; checks the README's claim ("How exact vn is") that
/// none of them leaves the unflagged frames within 1e-5. Slow (3 x 1,024 f64 passes), so run
/// by hand: `cargo test --release --test it vn::conditioning_predictors -- --ignored --nocapture`.
#[test]
#[ignore]
fn conditioning_predictors() {
    let est = frozen(Precision::F64);
    let probe_rotation = canopy::geometry::matrix_from_axis_angle(&[0.5, -0.4, 0.3]);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0001);
    let mut rows: Vec<[f64; 5]> = Vec::new();
    for _ in 0..16 {
        let (xs, motions, ys) = moved_batch(&mut rng);
        let probes: Vec<Vec<[f32; 3]>> = xs
            .iter()
            .map(|x| transform(x, &probe_rotation, &[0.0; 3]))
            .collect();
        let fx = est.estimate(&slices(&xs)).unwrap();
        let fy = est.estimate(&slices(&ys)).unwrap();
        let fp = est.estimate(&slices(&probes)).unwrap();
        let ox = est.outputs(&slices(&xs)).unwrap();
        for c in 0..64 {
            if (fx[c].flags | fy[c].flags | fp[c].flags) & flags::DEGENERATE != 0 {
                continue;
            }
            let q = &motions[c].0;
            let error = mat3_max_abs_diff(&fy[c].rotation, &mat3_mul(q, &fx[c].rotation));
            let probe =
                mat3_max_abs_diff(&fp[c].rotation, &mat3_mul(&probe_rotation, &fx[c].rotation));
            let rms = (decentred(&xs[c])
                .iter()
                .map(|p| p.iter().map(|v| v * v).sum::<f64>())
                .sum::<f64>()
                / N as f64)
                .sqrt();
            let [r1, r2] = ox[c].vectors;
            let n1 = norm(&r1);
            let along = r2.iter().zip(&r1).map(|(a, b)| a * b).sum::<f64>() / (n1 * n1);
            let perp: Vec3 = std::array::from_fn(|a| r2[a] - along * r1[a]);
            let sine = norm(&cross(&r1, &r2)) / (n1 * norm(&r2));
            rows.push([error, probe, n1 / rms, norm(&perp) / rms, sine]);
        }
    }
    let error: Vec<f64> = rows.iter().map(|r| r[0]).collect();
    let over = error.iter().filter(|e| **e > 1e-5).count();
    eprintln!("{} unflagged cases, {over} with error > 1e-5", rows.len());
    for (k, name) in ["probe", "|r1|/rms", "|r2 perp|/rms", "sine"]
        .iter()
        .enumerate()
    {
        let p: Vec<f64> = rows.iter().map(|r| r[k + 1]).collect();
        // Suspicious: a large probe error, or small norms / sine.
        let mut order: Vec<usize> = (0..rows.len()).collect();
        order.sort_by(|&i, &j| {
            if k == 0 {
                p[j].total_cmp(&p[i])
            } else {
                p[i].total_cmp(&p[j])
            }
        });
        let kept = &order[rows.len() / 10..];
        let worst = kept.iter().map(|&i| error[i]).fold(0.0, f64::max);
        let left = kept.iter().filter(|&&i| error[i] > 1e-5).count();
        eprintln!(
            "{name:>14}: rank correlation {:+.2}; flagging 10%: worst unflagged {worst:.2e}, \
             {left} unflagged > 1e-5",
            spearman(&p, &error)
        );
        assert!(left > 0, "{name} would separate the frames above 1e-5");
    }
    assert!(
        rows.len() > 900 && over > 0,
        "{} cases, {over} over 1e-5",
        rows.len()
    );
}

/// Each cloud's output is the same, bit for bit, whatever batch it runs in, in f64 and in f32:
/// why the batch size is not part of `vn`'s description (the canon part key), and why the canon
/// stage's rows do not depend on its thread count or batch size.
#[test]
fn outputs_do_not_depend_on_the_batch() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0b47);
    // Two sizes, interleaved as runs of 3 and 5, so that batches split runs differently.
    let clouds: Vec<Vec<[f32; 3]>> = (0..16)
        .map(|i| random_cloud(&mut rng, if (i / 3) % 2 == 0 { N } else { N / 2 }))
        .collect();
    let refs = slices(&clouds);
    for precision in [Precision::F64, Precision::F32] {
        let one = frozen(precision).with_max_batch(1).outputs(&refs).unwrap();
        assert_eq!(one.len(), clouds.len());
        for batch in [2, 4, 16] {
            let est = frozen(precision).with_max_batch(batch);
            assert_eq!(
                est.outputs(&refs).unwrap(),
                one,
                "{precision:?}, batch {batch}"
            );
            // Cloud by cloud, as the canon stage's smallest batches call it.
            let single: Vec<_> = refs
                .iter()
                .flat_map(|c| est.outputs(&[c]).unwrap())
                .collect();
            assert_eq!(single, one, "{precision:?}, one cloud per call");
        }
        // The description names what changes outputs, and not the batch.
        let d = frozen(precision).describe();
        assert_eq!(d, frozen(precision).with_max_batch(16).describe());
        assert_eq!(d.name, "vn");
        assert_eq!(
            d.weights_sha256.as_deref(),
            Some(frozen(precision).weights_sha256())
        );
    }
    assert_ne!(
        frozen(Precision::F64).describe(),
        frozen(Precision::F32).describe()
    );
}
