//! The U-Net, the DDIM scheduler and the training schedules against the official code's outputs
//! (tests/parity/fixture.json cases `unet`, `scheduler`, `ema`; spec: tests/parity/README.md).

use std::collections::BTreeSet;

use burn::module::Module;
use burn::tensor::{DType, Device, Tensor, TensorData};
use canopy::model::ModelError;
use canopy::model::ddim::{DdimConfig, DdimScheduler, DdimVariant, Prediction};
use canopy::model::schedule::{EmaConfig, ema_decay, ema_update, lr_factor};
use canopy::model::tensors::read_f64;
use canopy::model::unet::{ConditionalUnet1D, ConditionalUnet1DConfig};

use crate::parity::{fixture, relative_error, weight_values};

/// The pass criterion for f32 modules: max|Δ| / max|ref|.
const F32_CRITERION: f64 = 1e-5;

fn fixture_unet_config() -> ConditionalUnet1DConfig {
    let c = &fixture().case("unet")["config"];
    let u = |k: &str| c[k].as_u64().unwrap() as usize;
    ConditionalUnet1DConfig {
        input_dim: u("input_dim"),
        global_cond_dim: u("global_cond_dim"),
        step_embed_dim: u("diffusion_step_embed_dim"),
        down_dims: c["down_dims"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d.as_u64().unwrap() as usize)
            .collect(),
        kernel_size: u("kernel_size"),
        n_groups: u("n_groups"),
    }
}

/// The fixture U-Net with the closed-form weights (rounded to f32 by `load_torch`), and the
/// names it asked for.
fn fixture_unet(device: &Device) -> (ConditionalUnet1D, Vec<(String, Vec<usize>)>) {
    let mut asked = Vec::new();
    let model = fixture_unet_config()
        .init(device)
        .unwrap()
        .load_torch("model.", |name, shape| {
            asked.push((name.to_string(), shape.to_vec()));
            weight_values(name, shape)
        })
        .unwrap();
    (model, asked)
}

fn tensor<const D: usize>(values: &[f64], shape: [usize; D], device: &Device) -> Tensor<D> {
    let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
    Tensor::from_data(TensorData::new(v, shape), (device, DType::F32))
}

fn dims<const D: usize>(shape: &[usize]) -> [usize; D] {
    shape.try_into().unwrap()
}

#[test]
fn unet_loads_exactly_the_official_parameter_names_and_shapes() {
    let device = Device::flex();
    let (model, asked) = fixture_unet(&device);
    let want: BTreeSet<(String, Vec<usize>)> = fixture().params("unet").into_iter().collect();
    let got: BTreeSet<(String, Vec<usize>)> = asked.iter().cloned().collect();
    assert_eq!(got.len(), asked.len(), "a parameter was asked for twice");
    assert_eq!(got, want);
    let count = fixture().case("unet")["param_count"].as_u64().unwrap() as usize;
    assert_eq!(model.num_params(), count);
}

#[test]
fn unet_matches_the_official_forward_and_intermediates() {
    let device = Device::flex();
    let (model, _) = fixture_unet(&device);
    let f = fixture();
    let inp = |k: &str| f.case_array("unet", "inputs", k);
    let (sample, timestep, cond) = (inp("sample"), inp("timestep"), inp("global_cond"));
    let x = tensor::<3>(&sample.values, dims(&sample.shape), &device);
    let t = tensor::<1>(&timestep.values, dims(&timestep.shape), &device);
    let g = tensor::<2>(&cond.values, dims(&cond.shape), &device);

    let (out, mid) = model
        .forward_with_intermediates(x.clone(), t, g.clone())
        .unwrap();
    let mut checks: Vec<(String, Vec<f64>)> = vec![
        ("out".into(), read_f64(out).unwrap()),
        (
            "step_embedding".into(),
            read_f64(mid.step_embedding).unwrap(),
        ),
        ("mid".into(), read_f64(mid.mid).unwrap()),
        ("final_block".into(), read_f64(mid.final_block).unwrap()),
    ];
    assert_eq!(mid.down.len(), 3);
    assert_eq!(mid.up.len(), 2);
    for (i, d) in mid.down.into_iter().enumerate() {
        checks.push((format!("down{i}"), read_f64(d).unwrap()));
    }
    for (i, u) in mid.up.into_iter().enumerate() {
        checks.push((format!("up{i}"), read_f64(u).unwrap()));
    }
    // One timestep for the whole batch (the official Python-int call), broadcast.
    let t42 = tensor::<1>(&[42.0], [1], &device);
    checks.push((
        "out_timestep_int_42".into(),
        read_f64(model.forward(x, t42, g).unwrap()).unwrap(),
    ));
    for (name, got) in &checks {
        let group = if name.starts_with("out") {
            "outputs"
        } else {
            "intermediates"
        };
        let want = f.case_array("unet", group, name);
        let err = relative_error(got, &want.values);
        println!("unet {name}: relative error {err:.3e}");
        assert!(err <= F32_CRITERION, "unet {name}: {err:e}");
    }
}

#[test]
fn unet_rejects_bad_shapes_with_errors() {
    let device = Device::flex();
    let model = fixture_unet_config().init(&device).unwrap();
    let g = Tensor::<2>::zeros([2, 64], &device);
    let t = Tensor::<1>::zeros([2], &device);
    // Wrong action dim, a horizon not divisible by 4, a wrong condition, a wrong step count.
    for (x, t, g) in [
        (
            Tensor::<3>::zeros([2, 16, 7], &device),
            t.clone(),
            g.clone(),
        ),
        (
            Tensor::<3>::zeros([2, 10, 10], &device),
            t.clone(),
            g.clone(),
        ),
        (
            Tensor::<3>::zeros([2, 16, 10], &device),
            t.clone(),
            Tensor::<2>::zeros([2, 65], &device),
        ),
        (
            Tensor::<3>::zeros([2, 16, 10], &device),
            Tensor::<1>::zeros([3], &device),
            g.clone(),
        ),
    ] {
        assert!(matches!(
            model.forward(x, t, g),
            Err(ModelError::Shape { .. })
        ));
    }
    // Too few values for a parameter is an error naming it.
    let err = fixture_unet_config()
        .init(&device)
        .unwrap()
        .load_torch("model.", |_, _| vec![0.0])
        .unwrap_err();
    assert!(
        format!("{err}").contains("model.diffusion_step_encoder.1.weight"),
        "{err}"
    );
}

#[test]
fn unet_parameter_counts_at_the_official_sizes() {
    let device = Device::flex();
    let counts = &fixture().doc()["param_counts_default"]["measured"];
    for (action, key) in [
        (10, "model ConditionalUnet1D (action 10)"),
        (7, "model ConditionalUnet1D (action 7)"),
    ] {
        let config = ConditionalUnet1DConfig {
            input_dim: action,
            ..ConditionalUnet1DConfig::default()
        };
        let n = config.init(&device).unwrap().num_params();
        println!("U-Net parameters, action {action}: {n}");
        assert_eq!(n as u64, counts[key].as_u64().unwrap(), "{key}");
    }
    let n10 = ConditionalUnet1DConfig::default()
        .init(&device)
        .unwrap()
        .num_params();
    assert_eq!(n10, 13_160_074);
    let n7 = ConditionalUnet1DConfig {
        input_dim: 7,
        ..ConditionalUnet1DConfig::default()
    }
    .init(&device)
    .unwrap()
    .num_params();
    assert_eq!(n7, 13_157_383);
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

fn widen(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| f64::from(x)).collect()
}

#[test]
fn ddim_matches_both_diffusers_versions() {
    let f = fixture();
    let case = f.case("scheduler");
    let inp = |k: &str| f.case_array("scheduler", "inputs", k);
    let usizes = |v: &[f64]| v.iter().map(|&x| x as usize).collect::<Vec<_>>();
    let (sample, model_output) = (
        f32s(&inp("step_sample").values),
        f32s(&inp("step_model_output").values),
    );
    let step_ts = usizes(&inp("step_timesteps").values);
    let x0 = f32s(&inp("add_noise_original").values);
    let noise = f32s(&inp("add_noise_noise").values);
    let noise_ts = usizes(&inp("add_noise_timesteps").values);
    assert_eq!(DdimConfig::default().variant, DdimVariant::Pinned0_11);
    for (run, variant) in [
        ("pinned", DdimVariant::Pinned0_11),
        ("installed", DdimVariant::Current),
    ] {
        let want = |k: &str| {
            f.array(case["runs"][run]["arrays"][k].as_str().unwrap())
                .values
        };
        let check = |what: &str, got: &[f64], bound: f64| {
            let err = relative_error(got, &want(what));
            println!("ddim {run} {what}: relative error {err:.3e}");
            assert!(err <= bound, "ddim {run} {what}: {err:e}");
        };
        for prediction in [Prediction::Sample, Prediction::Epsilon] {
            let mut s = DdimScheduler::new(DdimConfig {
                prediction,
                variant,
                ..DdimConfig::default()
            })
            .unwrap();
            s.set_timesteps(10).unwrap();
            if prediction == Prediction::Sample {
                check("betas", &widen(s.betas()), 0.0);
                check("alphas_cumprod", &widen(s.alphas_cumprod()), 1e-6);
                check(
                    "final_alpha_cumprod",
                    &[f64::from(s.final_alpha_cumprod())],
                    0.0,
                );
                let ts: Vec<f64> = s.timesteps().iter().map(|&t| t as f64).collect();
                check("timesteps_10", &ts, 0.0);
                let noised = s.add_noise(&x0, &noise, &noise_ts).unwrap();
                check("add_noise_out", &widen(&noised), 1e-6);
            }
            let p = match prediction {
                Prediction::Sample => "sample",
                Prediction::Epsilon => "epsilon",
            };
            for &t in &step_ts {
                let r = s.step(&model_output, t, &sample).unwrap();
                check(
                    &format!("step_{p}_t{t}_prev_sample"),
                    &widen(&r.prev_sample),
                    1e-6,
                );
                check(
                    &format!("step_{p}_t{t}_pred_original_sample"),
                    &widen(&r.pred_original_sample),
                    1e-6,
                );
            }
        }
        // The other variant's `sample` step is far off (README: 159 % / 190 % at t 90 / 40).
        let other = match variant {
            DdimVariant::Pinned0_11 => DdimVariant::Current,
            DdimVariant::Current => DdimVariant::Pinned0_11,
        };
        let mut s = DdimScheduler::new(DdimConfig {
            variant: other,
            ..DdimConfig::default()
        })
        .unwrap();
        s.set_timesteps(10).unwrap();
        let r = s.step(&model_output, 90, &sample).unwrap();
        let err = relative_error(&widen(&r.prev_sample), &want("step_sample_t90_prev_sample"));
        assert!(err > 1.0, "ddim {run}: the other variant is {err:e} away");
        let lt = usizes(&inp("lr_warmup_total").values);
        let (warm, total) = (lt[0] as u64, lt[1] as u64);
        let lrs: Vec<f64> = (0..total + 2)
            .map(|k| 8e-5 * lr_factor(k, warm, total))
            .collect();
        check("lr_seen_by_step", &lrs, 1e-15);
    }
}

#[test]
fn ema_decay_and_updates_match_the_official_ema_model() {
    let f = fixture();
    let case = f.case("ema");
    let arr = |k: &str| f.array(case[k].as_str().unwrap()).values;
    let decays: Vec<f64> = (0..21).map(ema_decay).collect();
    assert_eq!(decays[0], 0.0);
    assert_eq!(decays[1], 0.0);
    let err = relative_error(&decays, &arr("get_decay_0_to_20"));
    println!("ema get_decay_0_to_20: relative error {err:.3e}");
    assert!(err <= 1e-15, "{err:e}");
    let far: Vec<f64> = case["far_steps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| ema_decay(k.as_u64().unwrap()))
        .collect();
    let err = relative_error(&far, &arr("get_decay_far"));
    println!("ema get_decay_far: relative error {err:.3e}");
    assert!(err <= 1e-15, "{err:e}");
    assert_eq!(far[8], EmaConfig::default().max_value);
    // The model's scalar before each step() call, the EMA starting as a copy (0.5).
    let params = arr("param_sequence");
    let mut ema = case["initial_ema_value"].as_f64().unwrap();
    let mut used = Vec::new();
    let mut values = Vec::new();
    for (k, &p) in params.iter().enumerate() {
        let d = ema_decay(k as u64);
        ema = ema_update(ema, p, d);
        used.push(d);
        values.push(ema);
    }
    for (name, got) in [
        ("decay_used_by_step_call", &used),
        ("ema_value_after_step_call", &values),
    ] {
        let err = relative_error(got, &arr(name));
        println!("ema {name}: relative error {err:.3e}");
        assert!(err <= 1e-15, "{name}: {err:e}");
    }
}
