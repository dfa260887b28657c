//! Forward parity of canopy's Vector Neuron rotation estimator (`model::vn*`) with the official
//! `VecPointNet` + `VN_Regressor` + `construct_rotation_matrix` + `extract_z_rotation`
//! (`tests/parity/README.md`, "VN rotation estimator"; fixture case `vn`: h = c = 12, 4 layers,
//! k = 10, regressor 512 / 256 / 2, 2 clouds x 40 points, f64), with the closed-form weights
//! loaded by official name ([`VnEstimator::load_torch`]), and the parameter counts at the
//! official sizes.

use std::collections::HashMap;

use burn::module::Module;
use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use canopy::model::tensors::{neighbors_tensor, read_f64};
use canopy::model::vn_net::z_rotation;
use canopy::model::vn_torch::{ENCODER_PREFIX, REGRESSOR_PREFIX};
use canopy::model::{ModelError, VnEstimator, VnEstimatorConfig, gram_schmidt};

use crate::parity::{fixture, relative_error, weight_values};

/// The fixture's reduced configuration.
const CFG: VnEstimatorConfig = VnEstimatorConfig {
    hidden: 12,
    layers: 4,
    k: 10,
};
/// Every output and intermediate in f64 (the README's numpy re-implementation: <= 3e-14).
const TOL: f64 = 1e-12;

/// The closed-form weights of the fixture's parameters, by official name.
fn fixture_params() -> HashMap<String, (Vec<usize>, Vec<f64>)> {
    fixture()
        .params("vn")
        .into_iter()
        .map(|(name, shape)| {
            let v = weight_values(&name, &shape);
            (name, (shape, v))
        })
        .collect()
}

fn fixture_model(device: &Device) -> VnEstimator {
    let params = fixture_params();
    CFG.init_with_dtype(device, 0, DType::F64)
        .unwrap()
        .load_torch(|name| params.get(name).cloned())
        .unwrap()
}

/// The fixture's `points` `[2, 40, 3]` (f64) and `neighbors` `[2, 40, 10]`.
fn fixture_inputs(device: &Device) -> (Tensor<3>, Tensor<3, Int>) {
    let f = fixture();
    let p = f.case_array("vn", "inputs", "points");
    let nn = f.case_array("vn", "inputs", "neighbors");
    assert_eq!(p.shape, vec![2, 40, 3]);
    assert_eq!(nn.shape, vec![2, 40, CFG.k]);
    let points = Tensor::from_data(TensorData::new(p.values, [2, 40, 3]), (device, DType::F64));
    let idx: Vec<u16> = nn.values.iter().map(|&v| v as u16).collect();
    let clouds: Vec<&[u16]> = idx.chunks_exact(40 * CFG.k).collect();
    let neighbors = neighbors_tensor(&clouds, 40, CFG.k, device).unwrap();
    (points, neighbors)
}

/// Compares `got` (already in the PyTorch layout) with the fixture's array; returns the error.
fn check<const D: usize>(group: &str, key: &str, got: Tensor<D>) -> f64 {
    let want = fixture().case_array("vn", group, key);
    assert_eq!(got.dims().to_vec(), want.shape, "{key}: shape");
    let err = relative_error(&read_f64(got).unwrap(), &want.values);
    eprintln!("vn {key:>17}: relative error {err:.2e}");
    assert!(err <= TOL, "{key}: relative error {err:e} > {TOL:e}");
    err
}

/// Channel-last `[B, N, 3, C]` -> PyTorch `[B, C, 3, N]`.
fn torch_points(t: Tensor<4>) -> Tensor<4> {
    t.permute([0, 3, 2, 1])
}

#[test]
fn vn_matches_the_official_network_in_f64() {
    let device = Device::flex();
    let model = fixture_model(&device);
    let (points, neighbors) = fixture_inputs(&device);
    let trace = model.trace(points.clone(), neighbors.clone()).unwrap();
    let enc = &trace.encoder;

    // Intermediates, official order of computation.
    let mut worst = 0f64;
    // [B, N, k, xyz, channel] -> [B, channel, xyz, N, k].
    worst = worst.max(check(
        "intermediates",
        "edge_features",
        enc.edges.clone().permute([0, 4, 3, 1, 2]),
    ));
    worst = worst.max(check(
        "intermediates",
        "pooled",
        torch_points(enc.pooled.clone()),
    ));
    for i in 0..CFG.layers {
        worst = worst.max(check(
            "intermediates",
            &format!("layer{i}"),
            torch_points(enc.layers[i].clone()),
        ));
        worst = worst.max(check(
            "intermediates",
            &format!("global_layer{i}"),
            torch_points(enc.global_layers[i].clone()),
        ));
    }
    worst = worst.max(check(
        "intermediates",
        "conv_out",
        torch_points(enc.conv_out.clone()),
    ));
    worst = worst.max(check(
        "intermediates",
        "regressor_hidden",
        trace.hidden.clone().swap_dims(1, 2),
    ));

    // Outputs.
    check("outputs", "equiv_feat", enc.feature.clone().swap_dims(1, 2));
    let v = trace.vectors.clone();
    check(
        "outputs",
        "v1",
        v.clone().slice([0..2, 0..1, 0..3]).reshape([2, 3]),
    );
    check(
        "outputs",
        "v2",
        v.clone().slice([0..2, 1..2, 0..3]).reshape([2, 3]),
    );
    let rot = gram_schmidt(v);
    check("outputs", "rot_so3", rot.clone());
    check("outputs", "rot_so2", z_rotation(rot));

    // The fast path (conv_out after the mean over N, fused first layer, split global layer)
    // is the same function: same outputs.
    let rot = model.forward(points.clone(), neighbors.clone()).unwrap();
    let fast_rot = check("outputs", "rot_so3", rot.clone());
    check("outputs", "rot_so2", z_rotation(rot));
    let v = model.vectors(points, neighbors).unwrap();
    let fast_v1 = check(
        "outputs",
        "v1",
        v.clone().slice([0..2, 0..1, 0..3]).reshape([2, 3]),
    );
    let fast_v2 = check("outputs", "v2", v.slice([0..2, 1..2, 0..3]).reshape([2, 3]));
    eprintln!(
        "vn: worst intermediate {worst:.2e}; fast path v1 {fast_v1:.2e}, v2 {fast_v2:.2e}, \
         rot_so3 {fast_rot:.2e}"
    );
}

#[test]
fn vn_official_names_and_shapes() {
    assert_eq!(CFG.torch_params(), fixture().params("vn"));
    let counts = &fixture().case("vn")["param_count"];
    let (enc, reg) = CFG.torch_param_counts();
    assert_eq!(enc as u64, counts["equiv_extractor"].as_u64().unwrap());
    assert_eq!(reg as u64, counts["rot_predictor"].as_u64().unwrap());
    let model = fixture_model(&Device::flex());
    assert_eq!(model.encoder.num_params(), enc);
    assert_eq!(model.regressor.num_params(), reg);
    assert!(
        CFG.torch_params()
            .iter()
            .all(|(n, _)| n.starts_with(ENCODER_PREFIX) || n.starts_with(REGRESSOR_PREFIX))
    );
}

/// Issue 10's counts at the official sizes (h = c = 48, 4 layers, k = 10).
#[test]
fn vn_parameter_counts_at_the_official_sizes() {
    let cfg = VnEstimatorConfig::default();
    assert_eq!(
        cfg,
        VnEstimatorConfig {
            hidden: 48,
            layers: 4,
            k: 10
        }
    );
    assert_eq!(cfg.torch_param_counts(), (57_744, 483_840));
    let model = cfg.init(&Device::flex(), 0).unwrap();
    assert_eq!(model.encoder.num_params(), 57_744);
    assert_eq!(model.regressor.num_params(), 483_840);
    let measured = &fixture().doc()["param_counts_default"]["measured"];
    assert_eq!(
        measured["obs_encoder.equiv_extractor"].as_u64(),
        Some(57_744)
    );
    assert_eq!(
        measured["obs_encoder.rot_predictor"].as_u64(),
        Some(483_840)
    );
}

/// A missing tensor or a wrong (e.g. un-transposed) shape is an error naming the tensor.
#[test]
fn vn_load_torch_errors_name_the_tensor() {
    let device = Device::flex();
    let params = fixture_params();
    let model = || CFG.init_with_dtype(&device, 0, DType::F64).unwrap();
    let missing = "obs_encoder.rot_predictor.rot_head.weight";
    let err = model()
        .load_torch(|n| (n != missing).then(|| params[n].clone()))
        .unwrap_err();
    assert!(
        matches!(&err, ModelError::Weights { path, .. } if path == missing),
        "{err}"
    );
    let flipped = "obs_encoder.equiv_extractor.conv_in.lin.weight";
    let err = model()
        .load_torch(|n| {
            let (mut shape, v) = params[n].clone();
            if n == flipped {
                shape.reverse();
            }
            Some((shape, v))
        })
        .unwrap_err();
    assert!(
        matches!(&err, ModelError::Weights { path, .. } if path == flipped),
        "{err}"
    );
    let err = model()
        .load_torch(|n| {
            let (shape, mut v) = params[n].clone();
            v.pop();
            Some((shape, v))
        })
        .unwrap_err();
    assert!(matches!(err, ModelError::Weights { .. }), "{err}");
}
