//! The trainer's persistence: AdamW against torch, the official EMA, atomic checkpoints,
//! metrics.csv and the loss plot (src/train/{adamw, ema, checkpoint, metrics, plot}.rs).

// The torch fixture's values are printed with "%.9g", the f32 round-trip form.
#![allow(clippy::excessive_precision)]

use std::fs;
use std::path::Path;

use burn::module::{Module, Param};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::{Device, Tensor, TensorData};
use canopy::model::schedule::{EmaConfig, ema_decay};
use canopy::model::tensors::read_f32;
use canopy::train::TrainError;
use canopy::train::adamw::{AdamW, AdamWConfig};
use canopy::train::checkpoint::{
    self, CheckpointState, Parts, Retention, Which, parse_step_dir, step_dir_name,
};
use canopy::train::ema::Ema;
use canopy::train::metrics::{self, HEADER, Metrics, MetricsRow};

use crate::support::temp_dir;

/// A small module with nesting, an optional bias and a norm: Linear 1→3 + LayerNorm 3.
#[derive(Module, Debug)]
struct Tiny {
    lin: Linear,
    norm: LayerNorm,
}

/// `Tiny` with the 12 values `p` (weight [1, 3], bias, gamma, beta), on `device`.
fn tiny(device: &Device, p: &[f32]) -> Tiny {
    let param =
        |v: &[f32], shape: [usize; 2]| Param::from_data(TensorData::new(v.to_vec(), shape), device);
    let vector = |v: &[f32]| Param::from_data(TensorData::new(v.to_vec(), [v.len()]), device);
    let mut t = Tiny {
        lin: LinearConfig::new(1, 3).init(device),
        norm: LayerNormConfig::new(3).init(device),
    };
    t.lin.weight = param(&p[0..3], [1, 3]);
    t.lin.bias = Some(vector(&p[3..6]));
    t.norm.gamma = vector(&p[6..9]);
    t.norm.beta = Some(vector(&p[9..12]));
    t
}

/// The 12 values of a `Tiny`, in `tiny`'s order.
fn values(t: &Tiny) -> Vec<f32> {
    let mut v = read_f32(t.lin.weight.val()).unwrap();
    v.extend(read_f32(t.lin.bias.as_ref().unwrap().val()).unwrap());
    v.extend(read_f32(t.norm.gamma.val()).unwrap());
    v.extend(read_f32(t.norm.beta.as_ref().unwrap().val()).unwrap());
    v
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Σ p ⊙ g over the four parameters: its gradient is `g` exactly.
fn linear_loss(t: &Tiny, g: &[f32], device: &Device) -> Tensor<1> {
    let c = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [v.len()]), device);
    (t.lin.weight.val() * c(&g[0..3]).reshape([1, 3])).sum()
        + (t.lin.bias.as_ref().unwrap().val() * c(&g[3..6])).sum()
        + (t.norm.gamma.val() * c(&g[6..9])).sum()
        + (t.norm.beta.as_ref().unwrap().val() * c(&g[9..12])).sum()
}

// torch 2.15.0 (CPU, float32) `torch.optim.AdamW` on one 12-element parameter (here: Tiny's 12 values), p.grad set to
// GRADS[k] before step k and the group's lr set per step; made by
// `/root/.cache/parity-venv/bin/python adamw_fixture.py`:
//
//   p0 = [0.5, -1.25, 2.0, 0.0, 3.5, -0.75, 0.1, -0.2, 1.0, 1.0, 0.0, 0.0]
//   def grad(k): return [0.0 if i == 3 else float(np.float32(np.sin(1.7*i + 0.9*k)
//                        * 10.0 ** (-(i % 4)))) for i in range(12)]
//   for name, lrs, betas, eps, wd in [("A", [1e-3, 2e-3, 5e-4], (0.95, 0.999), 1e-8, 1e-6),
//                                     ("B", [0.1, 0.05, 0.2], (0.9, 0.99), 1e-3, 0.1)]:
//       p = torch.nn.Parameter(torch.tensor(p0, dtype=torch.float32))
//       opt = torch.optim.AdamW([p], lr=lrs[0], betas=betas, eps=eps, weight_decay=wd)
//       for k, lr in enumerate(lrs):
//           for g in opt.param_groups: g["lr"] = lr
//           p.grad = torch.tensor(grad(k), dtype=torch.float32); opt.step()
//           print(name, "step", k + 1, p.tolist())          # "%.9g" each
//       print(name, "m", opt.state[p]["exp_avg"].tolist(), "v", opt.state[p]["exp_avg_sq"].tolist())
const P0: [f32; 12] = [
    0.5, -1.25, 2.0, 0.0, 3.5, -0.75, 0.1, -0.2, 1.0, 1.0, 0.0, 0.0,
];
const GRADS: [[f32; 12]; 3] = [
    [
        0.0,
        0.0991664827,
        -0.00255541108,
        0.0,
        0.494113356,
        0.0798487142,
        -0.00699874666,
        -0.000618137128,
        0.859161794,
        0.0396740586,
        -0.00961397495,
        -0.000148999025,
    ],
    [
        0.783326924,
        0.0515501387,
        -0.00916165952,
        0.0,
        0.98816824,
        0.0024775425,
        -0.00994552579,
        0.000231509825,
        0.934895039,
        -0.0472421981,
        -0.00813157111,
        0.000681963633,
    ],
    [
        0.973847628,
        -0.0350783244,
        -0.00883454643,
        0.0,
        0.734397113,
        -0.0767685845,
        -0.00536572933,
        0.000905954745,
        0.303118348,
        -0.0984065011,
        -0.000495356391,
        0.000996829825,
    ],
];

struct TorchCase {
    config: AdamWConfig,
    lrs: [f64; 3],
    after: [[f32; 12]; 3],
    m: [f32; 12],
    v: [f32; 12],
}

fn torch_cases() -> [TorchCase; 2] {
    [
        TorchCase {
            config: AdamWConfig::default(),
            lrs: [1e-3, 2e-3, 5e-4],
            after: [
                [
                    0.5,
                    -1.25100005,
                    2.00099993,
                    0.0,
                    3.49900007,
                    -0.750999987,
                    0.101000004,
                    -0.199000016,
                    0.999000013,
                    0.999000013,
                    0.000999998767,
                    0.000999932759,
                ],
                [
                    0.498549879,
                    -1.2528919,
                    2.00276685,
                    0.0,
                    3.49708676,
                    -0.752422631,
                    0.102979049,
                    -0.198218197,
                    0.996999681,
                    0.999224603,
                    0.00298886793,
                    -0.000122713158,
                ],
                [
                    0.498132676,
                    -1.25316,
                    2.00323081,
                    0.0,
                    3.49660182,
                    -0.752416193,
                    0.103461698,
                    -0.198372021,
                    0.996542215,
                    0.99950546,
                    0.00339607848,
                    -0.000499354675,
                ],
            ],
            m: [
                0.085900411,
                0.00516960304,
                -0.00099221908,
                0.0,
                0.105954714,
                -0.000117572177,
                -0.00105651747,
                2.84010184e-05,
                0.0983331129,
                -0.00537403766,
                -0.000844848051,
                7.55111832e-05,
            ],
            v: [
                0.00156136684,
                1.36995832e-05,
                1.68418367e-07,
                0.0,
                0.00175849919,
                1.22626197e-05,
                1.76490161e-07,
                1.25562694e-09,
                0.00170171901,
                1.34843176e-05,
                1.58545475e-07,
                1.48043544e-09,
            ],
        },
        TorchCase {
            config: AdamWConfig {
                beta1: 0.9,
                beta2: 0.99,
                eps: 1e-3,
                weight_decay: 0.1,
            },
            lrs: [0.1, 0.05, 0.2],
            after: [
                [
                    0.495000005,
                    -1.3365016,
                    2.05187392,
                    0.0,
                    3.36520219,
                    -0.841263175,
                    0.186498046,
                    -0.159799457,
                    0.890116274,
                    0.892458558,
                    0.0905784592,
                    0.0129677234,
                ],
                [
                    0.455468744,
                    -1.37618375,
                    2.08058333,
                    0.0,
                    3.30024362,
                    -0.871171236,
                    0.230064601,
                    -0.15316923,
                    0.835665464,
                    0.894796371,
                    0.13474068,
                    0.00325728953,
                ],
                [
                    0.275407702,
                    -1.44751167,
                    2.2050302,
                    0.0,
                    3.03963733,
                    -0.842543602,
                    0.395587385,
                    -0.177580118,
                    0.638627529,
                    0.994521141,
                    0.271535486,
                    -0.0613016225,
                ],
            ],
            m: [
                0.167884186,
                0.00916416571,
                -0.00191499235,
                0.0,
                0.202398047,
                -0.000986133236,
                -0.00199856865,
                6.13622542e-05,
                0.184044495,
                -0.0108788498,
                -0.00156010897,
                0.000148990788,
            ],
            v: [
                0.0155584421,
                0.000134996269,
                1.67546034e-06,
                0.0,
                0.0174534023,
                0.0001214843,
                1.74723095e-06,
                1.24830475e-08,
                0.0168063883,
                0.00013436054,
                1.56295789e-06,
                1.47585224e-08,
            ],
        },
    ]
}

/// Largest distance in units in the last place (f32) between `got` and `want`.
fn max_ulps(got: &[f32], want: &[f32]) -> u32 {
    assert_eq!(got.len(), want.len());
    let key = |x: f32| {
        let b = x.to_bits() as i32;
        if b < 0 { i32::MIN - b } else { b }
    };
    got.iter()
        .zip(want)
        .map(|(&g, &w)| (i64::from(key(g)) - i64::from(key(w))).unsigned_abs() as u32)
        .max()
        .unwrap_or(0)
}

/// max |got − want| / max |want|.
fn rel(got: &[f32], want: &[f32]) -> f32 {
    let scale = want.iter().fold(0f32, |a, &b| a.max(b.abs()));
    got.iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max)
        / scale
}

#[test]
fn adamw_matches_torch_adamw_over_three_steps() {
    let device = Device::flex().autodiff();
    for (case, c) in torch_cases().iter().enumerate() {
        let mut model = tiny(&device, &P0);
        let mut adam = AdamW::new(c.config, &model);
        for (k, g) in GRADS.iter().enumerate() {
            let grads = linear_loss(&model, g, &device).backward();
            model = adam.step(c.lrs[k], model, grads).unwrap();
            let got = values(&model);
            let ulps = max_ulps(&got, &c.after[k]);
            let dp = rel(&got, &c.after[k]);
            eprintln!(
                "case {case} step {}: max {ulps} ulp, max |Δ|/max|p| {dp:e} from torch",
                k + 1
            );
            // Official hyper-parameters: bit-exact (measured 0 ulp). Case 1's large lr and eps
            // carry m's fused-rounding difference into p (measured max |Δ|/max|p| 2.0e-8).
            let ok = if case == 0 { ulps <= 1 } else { dp <= 1e-7 };
            assert!(
                ok,
                "case {case} step {}: {got:?} vs torch {:?}",
                k + 1,
                c.after[k]
            );
        }
        assert_eq!(adam.steps, 3);
        // The moments: torch's vectorized `lerp_` fuses the multiply-add (one rounding, here
        // two), so m differs where g and m nearly cancel: measured max |Δm| / max |m| = 7.0e-8
        // (case 0), under one ulp of the largest moment (f32::EPSILON relative); v to 1 ulp.
        let (m, v) = (values(&adam.m), values(&adam.v));
        let (dm, uv) = (rel(&m, &c.m), max_ulps(&v, &c.v));
        eprintln!("case {case}: m max |Δ|/max|m| {dm:e}, v max {uv} ulp from torch");
        assert!(
            dm <= f32::EPSILON && uv <= 1,
            "case {case}: m {m:?} v {v:?}"
        );
        // The updated parameters still train: one more backward reaches all four.
        let grads = linear_loss(&model, &GRADS[0], &device).backward();
        assert!(model.lin.weight.val().grad(&grads).is_some());
        assert!(
            model
                .norm
                .beta
                .as_ref()
                .unwrap()
                .val()
                .grad(&grads)
                .is_some()
        );
    }
}

#[test]
fn adamw_steps_a_real_forward_and_refuses_foreign_moments() {
    let device = Device::flex().autodiff();
    let mut model = tiny(&device, &P0);
    let x = Tensor::<2>::from_data(
        TensorData::new(vec![0.3f32, -1.2, 0.8, 1.5], [4, 1]),
        &device,
    );
    let target = Tensor::<2>::from_data(
        TensorData::new(
            vec![
                1.0f32, -1.0, 0.5, 0.5, -1.0, 1.0, 0.0, 2.0, -0.5, -1.0, 0.2, 0.3,
            ],
            [4, 3],
        ),
        &device,
    );
    let loss = |m: &Tiny| {
        (m.norm.forward(m.lin.forward(x.clone())) - target.clone())
            .powi_scalar(2)
            .mean()
    };
    let config = AdamWConfig::default();
    let mut adam = AdamW::new(config, &model);
    let mut losses = Vec::new();
    for _ in 0..20 {
        let l = loss(&model);
        losses.push(read_f32(l.clone()).unwrap()[0]);
        model = adam.step(0.05, model, l.backward()).unwrap();
    }
    eprintln!("real forward losses: {losses:?}");
    let moved: Vec<f32> = values(&model).iter().zip(P0).map(|(a, b)| a - b).collect();
    eprintln!("moved: {moved:?}");
    assert!(
        moved.iter().all(|d| d.abs() > 1e-3),
        "every parameter moved: {moved:?}"
    );
    assert!(losses[19] < losses[0], "{losses:?}");

    // Moments of another shape are refused, naming the parameter.
    let other = Tiny {
        lin: LinearConfig::new(1, 4).init(&device),
        norm: LayerNormConfig::new(4).init(&device),
    };
    let foreign = AdamW::new(config, &other);
    let err = AdamW::from_state(config, &model, foreign.m, foreign.v, 3).unwrap_err();
    assert!(
        matches!(err, TrainError::Refused(ref s) if s.contains("lin.weight")),
        "{err}"
    );
}

#[test]
fn adamw_first_step_is_lr_times_sign_of_the_gradient() {
    // t = 1: m̂ = g, v̂ = g², so p1 = p0·(1 − lr·wd) − lr·g/(|g| + eps), per element.
    let device = Device::flex().autodiff();
    let config = AdamWConfig::default();
    let lr = 1e-3;
    let model = tiny(&device, &P0);
    let mut adam = AdamW::new(config, &model);
    let grads = linear_loss(&model, &GRADS[1], &device).backward();
    let got = values(&adam.step(lr, model, grads).unwrap());
    for (i, ((&p, &g), &got)) in P0.iter().zip(&GRADS[1]).zip(&got).enumerate() {
        let g = f64::from(g);
        let want =
            f64::from(p) * (1.0 - lr * config.weight_decay) - lr * g / (g.abs() + config.eps);
        assert!(
            (f64::from(got) - want).abs() <= 2.5e-7 * want.abs().max(1e-3),
            "{i}: {got} vs {want}"
        );
    }
}

#[test]
fn ema_follows_the_official_decay_and_copies_frozen_parameters() {
    let device = Device::flex().autodiff();
    let mut model = tiny(&device, &P0);
    model.norm.gamma = model.norm.gamma.set_require_grad(false);
    let mut ema = Ema::new(EmaConfig::default(), &model);
    let mut want = values(&model);
    for k in 0..5u64 {
        // The model's k-th parameters: P0 shifted by a different amount per element and step.
        let p: Vec<f32> = P0
            .iter()
            .enumerate()
            .map(|(i, &x)| x + 0.1 * (k as f32 + 1.0) * (i as f32 - 5.5))
            .collect();
        model = tiny(&device, &p);
        model.norm.gamma = model.norm.gamma.set_require_grad(false);
        let decay = ema_decay(k);
        assert_eq!(ema.next_decay(), decay);
        ema.update(&model).unwrap();
        for (i, (w, &p)) in want.iter_mut().zip(&p).enumerate() {
            // gamma (6..9) is frozen: copied, as the official code copies `requires_grad = False`.
            *w = if (6..9).contains(&i) {
                p
            } else {
                *w * decay as f32 + p * (1.0 - decay) as f32
            };
        }
        assert_eq!(
            bits(&values(&ema.model)),
            bits(&want),
            "update {k} (decay {decay})"
        );
        if k < 2 {
            assert_eq!(
                values(&ema.model),
                p,
                "update {k}: decay 0 copies the model"
            );
        }
    }
    assert_eq!(ema.updates, 5);
    assert!((ema_decay(2) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-15);
    // The average has no autodiff (it is never trained).
    assert!(!ema.model.lin.weight.val().is_autodiff());
}

/// A trained `Tiny`, its optimizer and its average after `steps` steps of the torch fixture.
fn trained(device: &Device, steps: usize) -> (Tiny, AdamW<Tiny>, Ema<Tiny>) {
    let mut model = tiny(device, &P0);
    let mut adam = AdamW::new(AdamWConfig::default(), &model);
    let mut ema = Ema::new(EmaConfig::default(), &model);
    for k in 0..steps {
        let grads = linear_loss(&model, &GRADS[k % 3], device).backward();
        model = adam.step(1e-2, model, grads).unwrap();
        ema.update(&model).unwrap();
    }
    (model, adam, ema)
}

fn state(step: u64, val_loss: Option<f64>, best: Option<f64>) -> CheckpointState {
    CheckpointState {
        step,
        adam_steps: step,
        ema_updates: step,
        val_loss,
        best_val_loss: best,
        config_hash: "cafe".into(),
    }
}

fn save(
    run: &Path,
    model: &Tiny,
    adam: &AdamW<Tiny>,
    ema: &Ema<Tiny>,
    st: &CheckpointState,
    best: bool,
    keep_every: u64,
) {
    let parts = Parts {
        model,
        ema: &ema.model,
        adam_m: &adam.m,
        adam_v: &adam.v,
    };
    let retention = Retention {
        checkpoint_every: 2,
        keep_every,
    };
    checkpoint::save(
        run,
        parts,
        st,
        &[("stats.json", b"{\"mode\":\"per_dim\"}")],
        best,
        retention,
    )
    .unwrap();
}

fn dirs(run: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(run.join(checkpoint::CHECKPOINTS))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn checkpoint_round_trip_is_bit_exact_and_resumes_the_same_steps() {
    let device = Device::flex().autodiff();
    let run = temp_dir("train", "ckpt-roundtrip");
    let (model, adam, ema) = trained(&device, 2);
    save(
        &run,
        &model,
        &adam,
        &ema,
        &state(2, Some(0.5), Some(0.5)),
        true,
        0,
    );
    assert_eq!(dirs(&run), vec![step_dir_name(2)]);

    let template = tiny(&device, &[0.0; 12]);
    let loaded = checkpoint::load(&run, &Which::Last, &template).unwrap();
    assert_eq!(loaded.state, state(2, Some(0.5), Some(0.5)));
    assert_eq!(loaded.dir, run.join("checkpoints/step-0000002"));
    assert_eq!(
        fs::read(loaded.dir.join("stats.json")).unwrap(),
        b"{\"mode\":\"per_dim\"}"
    );
    assert_eq!(bits(&values(&loaded.model)), bits(&values(&model)));
    assert_eq!(bits(&values(&loaded.ema)), bits(&values(&ema.model)));
    assert_eq!(bits(&values(&loaded.adam_m)), bits(&values(&adam.m)));
    assert_eq!(bits(&values(&loaded.adam_v)), bits(&values(&adam.v)));
    assert!(
        loaded.model.lin.weight.val().is_require_grad(),
        "the model loads ready to train"
    );

    // Going on from the checkpoint equals going on without it, bit for bit.
    let mut adam2 = AdamW::from_state(
        AdamWConfig::default(),
        &loaded.model,
        loaded.adam_m,
        loaded.adam_v,
        loaded.state.adam_steps,
    )
    .unwrap();
    let mut ema2 = Ema::from_state(
        EmaConfig::default(),
        &loaded.model,
        loaded.ema,
        loaded.state.ema_updates,
    )
    .unwrap();
    let (mut a_model, mut a_adam, mut a_ema) = (model, adam, ema);
    let mut b_model = loaded.model;
    for k in 2..5 {
        let g = &GRADS[k % 3];
        a_model = a_adam
            .step(
                1e-2,
                a_model.clone(),
                linear_loss(&a_model, g, &device).backward(),
            )
            .unwrap();
        a_ema.update(&a_model).unwrap();
        b_model = adam2
            .step(
                1e-2,
                b_model.clone(),
                linear_loss(&b_model, g, &device).backward(),
            )
            .unwrap();
        ema2.update(&b_model).unwrap();
    }
    assert_eq!(bits(&values(&a_model)), bits(&values(&b_model)));
    assert_eq!(bits(&values(&a_ema.model)), bits(&values(&ema2.model)));
    let (full, _, _) = trained(&device, 5);
    assert_eq!(
        bits(&values(&full)),
        bits(&values(&b_model)),
        "resumed = uninterrupted"
    );
    let _ = fs::remove_dir_all(&run);
}

#[test]
fn a_killed_write_is_never_loaded_and_is_cleaned_by_the_next_save() {
    let device = Device::flex().autodiff();
    let run = temp_dir("train", "ckpt-kill");
    let (model, adam, ema) = trained(&device, 2);
    save(&run, &model, &adam, &ema, &state(2, None, None), false, 0);

    // A save of step 4 killed mid-write: its temporary directory holds a part of the files.
    let ckpts = run.join(checkpoint::CHECKPOINTS);
    let half = ckpts.join(".step-0000004.99999-0.tmp");
    fs::create_dir(&half).unwrap();
    fs::write(half.join("model.bpk"), b"BURNPACK half").unwrap();
    fs::write(half.join("state.json"), b"{\"step\": 4").unwrap();
    // A save of step 6 killed after its rename, before the pointer moved: a directory no
    // pointer names.
    let orphan = ckpts.join(step_dir_name(6));
    fs::create_dir(&orphan).unwrap();
    for e in fs::read_dir(ckpts.join(step_dir_name(2))).unwrap() {
        let e = e.unwrap();
        fs::copy(e.path(), orphan.join(e.file_name())).unwrap();
    }

    let template = tiny(&device, &[0.0; 12]);
    let loaded = checkpoint::load(&run, &Which::Last, &template).unwrap();
    assert_eq!(loaded.state.step, 2);
    assert_eq!(bits(&values(&loaded.model)), bits(&values(&model)));
    assert!(matches!(
        checkpoint::load(&run, &Which::Path(half.clone()), &template),
        Err(TrainError::Refused(_))
    ));
    assert!(matches!(
        checkpoint::load(&run, &Which::Step(4), &template),
        Err(TrainError::Refused(_))
    ));
    assert!(
        matches!(
            checkpoint::load(&run, &Which::Best, &template),
            Err(TrainError::Refused(_))
        ),
        "no best yet"
    );
    // The orphan's state names step 2: refused, not loaded as step 6.
    assert!(matches!(
        checkpoint::load(&run, &Which::Step(6), &template),
        Err(TrainError::Refused(_))
    ));
    assert_eq!(parse_step_dir(".step-0000004.99999-0.tmp"), None);

    save(
        &run,
        &model,
        &adam,
        &ema,
        &state(4, Some(1.0), Some(1.0)),
        true,
        0,
    );
    assert!(
        !half.exists(),
        "the next save removes what a killed save left"
    );
    assert_eq!(
        dirs(&run),
        vec![step_dir_name(4)],
        "steps 2 and 6: neither pointed to nor periodic"
    );
    let last = checkpoint::load(&run, &Which::Last, &template).unwrap();
    assert_eq!(last.state.step, 4);
    let _ = fs::remove_dir_all(&run);
}

#[test]
fn retention_keeps_last_best_and_the_periodic_steps() {
    let device = Device::flex().autodiff();
    let run = temp_dir("train", "ckpt-retention");
    let (model, adam, ema) = trained(&device, 1);
    // checkpoint_every 2, keep_every 2: steps that are multiples of 4 stay.
    let vals = [(2, 0.9), (4, 0.95), (6, 0.5), (8, 0.7), (10, 0.6)];
    let mut best = f64::INFINITY;
    for (step, val) in vals {
        let is_best = val < best;
        best = best.min(val);
        save(
            &run,
            &model,
            &adam,
            &ema,
            &state(step, Some(val), Some(best)),
            is_best,
            2,
        );
    }
    let want: Vec<String> = [4, 6, 8, 10].iter().map(|&s| step_dir_name(s)).collect();
    assert_eq!(dirs(&run), want);
    let template = tiny(&device, &[0.0; 12]);
    assert_eq!(
        checkpoint::load(&run, &Which::Best, &template)
            .unwrap()
            .state
            .step,
        6
    );
    assert_eq!(
        checkpoint::load(&run, &Which::Last, &template)
            .unwrap()
            .state
            .step,
        10
    );
    // Saving a step again replaces it; keep_every 0 keeps only last and best.
    save(
        &run,
        &model,
        &adam,
        &ema,
        &state(10, Some(0.65), Some(0.5)),
        false,
        0,
    );
    assert_eq!(dirs(&run), vec![step_dir_name(6), step_dir_name(10)]);
    let last = checkpoint::load(&run, &Which::Step(10), &template).unwrap();
    assert_eq!(last.state.val_loss, Some(0.65));
    let _ = fs::remove_dir_all(&run);
}

fn row(step: u64) -> MetricsRow {
    MetricsRow {
        step,
        lr: 8e-5 * step as f64 / 10.0,
        train_loss: Some(1.0 / (1.0 + step as f64)),
        val_loss: step.is_multiple_of(2).then_some(0.9 / (1.0 + step as f64)),
        steps_per_s: 3.25,
        elapsed_s: step as f64 / 3.25,
    }
}

#[test]
fn metrics_resume_truncates_to_the_checkpoint_step() {
    let a = temp_dir("train", "metrics-a");
    let b = temp_dir("train", "metrics-b");
    // Uninterrupted: steps 1..=8.
    let mut m = Metrics::create(&a).unwrap();
    for s in 1..=8 {
        m.append(&row(s)).unwrap();
    }
    // Interrupted after step 6 (checkpoint at 4), the last line cut by the kill; resumed at 4.
    let mut m = Metrics::create(&b).unwrap();
    for s in 1..=6 {
        m.append(&row(s)).unwrap();
    }
    drop(m);
    let mut f = fs::OpenOptions::new()
        .append(true)
        .open(b.join(metrics::METRICS))
        .unwrap();
    std::io::Write::write_all(&mut f, b"7,0.0000").unwrap();
    drop(f);
    let mut m = Metrics::resume(&b, 4).unwrap();
    let kept = fs::read_to_string(b.join(metrics::METRICS)).unwrap();
    let want: String = std::iter::once(HEADER.to_string())
        .chain((1..=4).map(|s| row(s).to_line()))
        .map(|l| l + "\n")
        .collect();
    assert_eq!(kept, want);
    for s in 5..=8 {
        m.append(&row(s)).unwrap();
    }
    let text_a = fs::read_to_string(a.join(metrics::METRICS)).unwrap();
    assert_eq!(
        fs::read_to_string(b.join(metrics::METRICS)).unwrap(),
        text_a
    );
    assert!(
        text_a.starts_with(
            "step,lr,train_loss,val_loss,steps_per_s,elapsed_s\n1,0.000008000000000000001,0.5,,3.250,0.308\n2,"
        ),
        "{text_a}"
    );
    let rows = metrics::read(&a).unwrap();
    assert_eq!(
        rows,
        (1..=8)
            .map(row)
            .map(|mut r| {
                r.elapsed_s = (r.elapsed_s * 1000.0).round() / 1000.0;
                r
            })
            .collect::<Vec<_>>()
    );
    // Another file under the name is refused, not truncated.
    fs::write(b.join(metrics::METRICS), "a,b\n1,2\n").unwrap();
    assert!(matches!(
        Metrics::resume(&b, 4),
        Err(TrainError::Refused(_))
    ));
    assert_eq!(
        fs::read_to_string(b.join(metrics::METRICS)).unwrap(),
        "a,b\n1,2\n"
    );
    let _ = fs::remove_dir_all(&a);
    let _ = fs::remove_dir_all(&b);
}
