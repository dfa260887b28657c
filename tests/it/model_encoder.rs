//! The aggregation encoder and the state MLP (`model::encoder`) against the official code's
//! outputs (`tests/parity/`, cases `encoder` and `state_mlp`, closed-form weights), their
//! parameter counts at the official sizes, the PyTorch names they load, their invariances
//! (neighbour order, point order), gradients and errors.

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};
use canopy::model::ModelError;
use canopy::model::encoder::{
    AGG_ENCODER_PREFIX, AggEncoder, AggEncoderConfig, STATE_MLP_PREFIX, StateMlpConfig,
};
use canopy::model::tensors::{neighbors_tensor, read_f64};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::parity::{Array, fixture, relative_error, weight_values};
use crate::support::GradCheck;

/// The parity bound: max|Δ| / max|ref| for every f32 output.
const PARITY: f64 = 1e-5;
/// Reordering the inputs may only change the float summation order of σ: one f32 epsilon
/// (measured: 0).
const TIE: f64 = f32::EPSILON as f64;

/// The fixture's closed-form value of every parameter, rounded once to f32 (the modules are f32).
fn fixture_weights(name: &str, shape: &[usize]) -> Result<Vec<f64>, ModelError> {
    Ok(weight_values(name, shape)
        .into_iter()
        .map(|v| f64::from(v as f32))
        .collect())
}

fn float_tensor<const D: usize>(a: &Array, device: &Device) -> Tensor<D> {
    let shape: [usize; D] = a.shape.clone().try_into().unwrap();
    let values: Vec<f32> = a.values.iter().map(|&v| v as f32).collect();
    Tensor::from_data(TensorData::new(values, shape), device)
}

/// The fixture encoder's config (hidden 16, q 10), with the closed-form weights.
fn fixture_encoder(device: &Device) -> AggEncoder {
    let cfg = &fixture().case("encoder")["config"];
    let config = AggEncoderConfig {
        hidden: cfg["hidden_dim"].as_u64().unwrap() as usize,
        q: cfg["ksize"].as_u64().unwrap() as usize,
    };
    assert_eq!(config, AggEncoderConfig { hidden: 16, q: 10 });
    config
        .init(device, 7)
        .unwrap()
        .load_torch(AGG_ENCODER_PREFIX, &mut fixture_weights)
        .unwrap()
}

/// The fixture's clouds `[B, N, 3]` and neighbour indices (per cloud, N * q, row-major).
fn fixture_inputs() -> (Array, Vec<Vec<u16>>, [usize; 3]) {
    let f = fixture();
    let points = f.case_array("encoder", "inputs", "points");
    let nbr = f.case_array("encoder", "inputs", "neighbors");
    let [b, n, q]: [usize; 3] = nbr.shape.clone().try_into().unwrap();
    let per_cloud = nbr
        .values
        .chunks_exact(n * q)
        .map(|c| c.iter().map(|&v| v as u16).collect())
        .collect();
    (points, per_cloud, [b, n, q])
}

fn slices<T>(v: &[Vec<T>]) -> Vec<&[T]> {
    v.iter().map(Vec::as_slice).collect()
}

fn encode(model: &AggEncoder, points: &Array, nbr: &[Vec<u16>], device: &Device) -> Vec<f64> {
    let [_, n, _]: [usize; 3] = points.shape.clone().try_into().unwrap();
    let nbr = neighbors_tensor(&slices(nbr), n, model.q, device).unwrap();
    read_f64(model.forward(float_tensor(points, device), nbr).unwrap()).unwrap()
}

#[test]
fn the_aggregation_encoder_matches_the_official_outputs() {
    let device = Device::flex();
    let f = fixture();
    let model = fixture_encoder(&device);
    let (points, nbr, [_, n, q]) = fixture_inputs();
    let nbr_t = neighbors_tensor(&slices(&nbr), n, q, &device).unwrap();
    let trace = model
        .forward_trace(float_tensor(&points, &device), nbr_t)
        .unwrap();
    let stages: Vec<(&str, Vec<usize>, Vec<f64>)> = vec![
        (
            "embedding",
            trace.embedding.dims().to_vec(),
            read_f64(trace.embedding).unwrap(),
        ),
        (
            "std",
            trace.std.dims().to_vec(),
            read_f64(trace.std).unwrap(),
        ),
        (
            "grouped",
            trace.grouped.dims().to_vec(),
            read_f64(trace.grouped).unwrap(),
        ),
        (
            "pre_block",
            trace.pre_block.dims().to_vec(),
            read_f64(trace.pre_block).unwrap(),
        ),
        (
            "pooled",
            trace.pooled.dims().to_vec(),
            read_f64(trace.pooled).unwrap(),
        ),
        (
            "pos_block",
            trace.pos_block.dims().to_vec(),
            read_f64(trace.pos_block).unwrap(),
        ),
        (
            "global_max",
            trace.global_max.dims().to_vec(),
            read_f64(trace.global_max).unwrap(),
        ),
    ];
    for (name, shape, got) in stages {
        let want = f.case_array("encoder", "intermediates", name);
        assert_eq!(shape, want.shape, "{name}");
        let err = relative_error(&got, &want.values);
        println!("encoder.{name}: relative error {err:.3e}");
        assert!(err <= PARITY, "encoder.{name}: {err:e}");
    }
    let want = f.case_array("encoder", "outputs", "out");
    assert_eq!(trace.out.dims().to_vec(), want.shape);
    let got = read_f64(trace.out).unwrap();
    let err = relative_error(&got, &want.values);
    println!("encoder.out: relative error {err:.3e}");
    assert!(err <= PARITY, "encoder.out: {err:e}");
    // forward reorders the grouping's linear algebra (AggEncoder::group_projected): the same
    // bound against the official output, and within f32 rounding of the official order.
    let fast = encode(&model, &points, &nbr, &device);
    let err = relative_error(&fast, &want.values);
    let err_trace = relative_error(&fast, &got);
    println!("encoder.out (forward): relative error {err:.3e}, {err_trace:.3e} from the trace");
    assert!(err <= PARITY, "encoder.out (forward): {err:e}");
    // measured 4.4e-7
    assert!(
        err_trace <= 1e-6,
        "encoder.out (forward vs trace): {err_trace:e}"
    );
}

#[test]
fn the_state_mlp_matches_the_official_outputs() {
    let device = Device::flex();
    let f = fixture();
    let case = f.case("state_mlp");
    assert_eq!(case["config"]["state_dim"].as_u64(), Some(8));
    let model = StateMlpConfig::new(8)
        .init(&device, 7)
        .unwrap()
        .load_torch(STATE_MLP_PREFIX, &mut fixture_weights)
        .unwrap();
    let state = f.case_array("state_mlp", "inputs", "state");
    let want = f.case_array("state_mlp", "outputs", "out");
    let out = model.forward(float_tensor::<2>(&state, &device)).unwrap();
    assert_eq!(out.dims().to_vec(), want.shape);
    let err = relative_error(&read_f64(out).unwrap(), &want.values);
    println!("state_mlp.out: relative error {err:.3e}");
    assert!(err <= PARITY, "state_mlp.out: {err:e}");
}

#[test]
fn parameter_counts_are_the_official_ones() {
    let device = Device::flex();
    let encoder = AggEncoderConfig::default().init(&device, 1).unwrap();
    assert_eq!(encoder.config(), AggEncoderConfig { hidden: 64, q: 10 });
    assert_eq!(encoder.num_params(), 645_824);
    let s8 = StateMlpConfig::new(8).init(&device, 1).unwrap();
    assert_eq!(s8.num_params(), 4_736);
    assert_eq!(s8.state_dim(), 8);
    assert_eq!(
        StateMlpConfig::new(9)
            .init(&device, 1)
            .unwrap()
            .num_params(),
        4_800
    );
    // The official counts, as the fixture measured them, and the reduced fixture modules.
    let measured = &fixture().doc()["param_counts_default"]["measured"];
    assert_eq!(
        measured["obs_encoder.xyz_extractor"].as_u64(),
        Some(645_824)
    );
    assert_eq!(
        measured["obs_encoder.state_mlp (state8)"].as_u64(),
        Some(4_736)
    );
    assert_eq!(
        measured["obs_encoder.state_mlp (state9)"].as_u64(),
        Some(4_800)
    );
    let reduced = fixture_encoder(&device).num_params() as u64;
    assert_eq!(
        Some(reduced),
        fixture().case("encoder")["param_count"].as_u64()
    );
}

/// The loaders ask for exactly the official `state_dict` names and shapes, in its order.
#[test]
fn the_loaders_ask_for_the_official_names_and_shapes() {
    let device = Device::flex();
    for (case, prefix) in [
        ("encoder", AGG_ENCODER_PREFIX),
        ("state_mlp", STATE_MLP_PREFIX),
    ] {
        let mut asked: Vec<(String, Vec<usize>)> = Vec::new();
        let mut record = |name: &str, shape: &[usize]| {
            asked.push((name.to_string(), shape.to_vec()));
            fixture_weights(name, shape)
        };
        if case == "encoder" {
            AggEncoderConfig { hidden: 16, q: 10 }
                .init(&device, 0)
                .unwrap()
                .load_torch(prefix, &mut record)
                .unwrap();
        } else {
            StateMlpConfig::new(8)
                .init(&device, 0)
                .unwrap()
                .load_torch(prefix, &mut record)
                .unwrap();
        }
        assert_eq!(asked, fixture().params(case), "{case}");
    }
}

/// Every stage after the gather is order-invariant over the q slots (max over q, one σ per
/// cloud) and over the points (max over N): only the float summation order of σ changes.
#[test]
fn the_encoding_ignores_neighbour_order_and_point_order() {
    let device = Device::flex();
    let model = fixture_encoder(&device);
    let (points, nbr, [b, n, q]) = fixture_inputs();
    let base = encode(&model, &points, &nbr, &device);
    let mut rng = ChaCha8Rng::seed_from_u64(0x0e4c_0de7);

    // Each point's neighbour slots shuffled.
    let shuffled: Vec<Vec<u16>> = nbr
        .iter()
        .map(|cloud| {
            let mut c = cloud.clone();
            for row in c.chunks_exact_mut(q) {
                row.shuffle(&mut rng);
            }
            c
        })
        .collect();
    assert_ne!(shuffled, nbr);
    let err = relative_error(&encode(&model, &points, &shuffled, &device), &base);
    println!("neighbour order: relative change {err:.3e}");
    assert!(err <= TIE, "neighbour order: {err:e}");

    // The points of each cloud permuted (new point i = old point perm[i]), indices remapped.
    let mut new_points = points.clone();
    let mut new_nbr = nbr.clone();
    for c in 0..b {
        let mut perm: Vec<usize> = (0..n).collect();
        perm.shuffle(&mut rng);
        let mut inverse = vec![0u16; n];
        for (new, &old) in perm.iter().enumerate() {
            inverse[old] = new as u16;
        }
        for (new, &old) in perm.iter().enumerate() {
            for a in 0..3 {
                new_points.values[(c * n + new) * 3 + a] = points.values[(c * n + old) * 3 + a];
            }
            for j in 0..q {
                new_nbr[c][new * q + j] = inverse[usize::from(nbr[c][old * q + j])];
            }
        }
    }
    let err = relative_error(&encode(&model, &new_points, &new_nbr, &device), &base);
    println!("point order: relative change {err:.3e}");
    // The gathered per-point projections and σ's sums meet the points in another order
    // (AggEncoder::group_projected; burn-flex's SIMD reductions): measured 3.3e-7.
    assert!(err <= 4.0 * TIE, "point order: {err:e}");
}

/// On an autodiff device, a loss of both modules' outputs reaches every parameter (the loaded
/// ones too: loading keeps them trainable).
#[test]
fn gradients_reach_every_parameter() {
    let device = Device::flex().autodiff();
    let encoder = fixture_encoder(&device);
    let state_mlp = StateMlpConfig::new(8)
        .init(&device, 3)
        .unwrap()
        .load_torch(STATE_MLP_PREFIX, &mut fixture_weights)
        .unwrap();
    let (points, nbr, [_, n, q]) = fixture_inputs();
    let nbr_t: Tensor<3, Int> = neighbors_tensor(&slices(&nbr), n, q, &device).unwrap();
    let feat = encoder
        .forward(float_tensor(&points, &device), nbr_t)
        .unwrap();
    let state = fixture().case_array("state_mlp", "inputs", "state");
    let s = state_mlp
        .forward(float_tensor::<2>(&state, &device))
        .unwrap();
    let loss = feat.square().sum() + s.square().sum();
    let grads = loss.backward();
    for (module, count) in [("encoder", 34usize), ("state_mlp", 4)] {
        let mut v = GradCheck::new(&grads);
        if module == "encoder" {
            encoder.visit(&mut v);
        } else {
            state_mlp.visit(&mut v);
        }
        assert_eq!(v.seen.len(), count, "{module}: {:?}", v.seen);
        for (path, max_abs, finite) in &v.seen {
            assert!(*finite, "{module}.{path}: non-finite gradient");
            assert!(*max_abs > 0.0, "{module}.{path}: zero gradient");
        }
    }
}

#[test]
fn bad_shapes_and_bad_weights_are_errors() {
    let device = Device::flex();
    let model = AggEncoderConfig { hidden: 8, q: 4 }
        .init(&device, 0)
        .unwrap();
    let pts = Tensor::<3>::zeros([2, 6, 3], &device);
    let wrong_q = Tensor::<3, Int>::zeros([2, 6, 5], &device);
    assert!(matches!(
        model.forward(pts.clone(), wrong_q),
        Err(ModelError::Shape {
            what: "neighbors",
            ..
        })
    ));
    let wrong_xyz = Tensor::<3>::zeros([2, 6, 2], &device);
    let nbr = Tensor::<3, Int>::zeros([2, 6, 4], &device);
    assert!(matches!(
        model.forward(wrong_xyz, nbr.clone()),
        Err(ModelError::Shape { what: "points", .. })
    ));
    assert_eq!(model.forward(pts, nbr).unwrap().dims(), [2, 8]);
    assert!(matches!(
        AggEncoderConfig { hidden: 0, q: 4 }.init(&device, 0),
        Err(ModelError::Config(_))
    ));

    let mlp = StateMlpConfig::new(8).init(&device, 0).unwrap();
    assert!(matches!(
        mlp.forward(Tensor::<2>::zeros([3, 9], &device)),
        Err(ModelError::Shape { what: "state", .. })
    ));
    assert!(matches!(
        StateMlpConfig::new(0).init(&device, 0),
        Err(ModelError::Config(_))
    ));
    // A source giving the wrong number of values names the parameter.
    let mut short = |_: &str, shape: &[usize]| -> Result<Vec<f64>, ModelError> {
        Ok(vec![0.0; shape.iter().product::<usize>() - 1])
    };
    match mlp.load_torch(STATE_MLP_PREFIX, &mut short) {
        Err(ModelError::Weights { path, .. }) => assert_eq!(path, "obs_encoder.state_mlp.0.weight"),
        other => panic!("{other:?}"),
    }
    // A source's own error passes through.
    let mut missing = |name: &str, _: &[usize]| -> Result<Vec<f64>, ModelError> {
        Err(ModelError::Weights {
            path: name.to_string(),
            message: "missing".into(),
        })
    };
    assert!(matches!(
        model.load_torch(AGG_ENCODER_PREFIX, &mut missing),
        Err(ModelError::Weights { .. })
    ));
}

/// The seeded initialization is reproducible and differs between seeds.
#[test]
fn the_seeded_init_is_deterministic() {
    let device = Device::flex();
    let (points, nbr, _) = fixture_inputs();
    let config = AggEncoderConfig { hidden: 16, q: 10 };
    let a = encode(&config.init(&device, 11).unwrap(), &points, &nbr, &device);
    let b = encode(&config.init(&device, 11).unwrap(), &points, &nbr, &device);
    let c = encode(&config.init(&device, 12).unwrap(), &points, &nbr, &device);
    assert_eq!(a, b);
    assert_ne!(a, c);
}
