//! One training step of the policy network at the official sizes (issue 10 "Done when",
//! `cargo bench --bench train`): batch B = 32 windows, To = 2 observation steps, N = 256 points,
//! q = 10 precomputed neighbours, 8-D state, 10-D absolute actions, horizon 16, encoder D = 64,
//! U-Net down_dims [128, 256, 384], step embedding 128, DDIM head with the L1 loss; the VN
//! estimator (h = 48, 4 layers, k = 10, so2) for the learned rows. Seeded random inputs and
//! weights on `Device::flex().autodiff()`; per-module rows beside the official PyTorch modules'
//! (tests/parity/bench_official.py, same shapes, `torch.set_num_threads(2)`) in the same run.
//!
//! Run: `cargo bench --bench train` (CARGO_TARGET_DIR as for the other builds). The reference
//! needs the parity venv (tests/parity/README.md "Regenerating", steps 1-2): `$PARITY_PYTHON`
//! (default /root/.cache/parity-venv/bin/python) and `$CANONICAL_POLICY_DIR` (default
//! /root/.cache/canonical_policy); without them the bench prints a note and only our rows.
//! `TRAIN_BENCH_ROUNDS` (default 3) timed rounds after one warm-up, best of them;
//! `TRAIN_BENCH_ONLY=row,row` limits the rows (ours and the reference's).
//! `TRAIN_BENCH_DEVICE` picks canopy's backend (README "Training speed", backends table):
//! `flex` (default; with `--features flex-simd-rayon` its simd kernels and rayon threads),
//! `ndarray` (`--features ndarray`, or `openblas-system` for its matmul on the system OpenBLAS)
//! or `wgpu` (`--features wgpu`); a backend this build lacks is an error naming its feature.
//!
//! Rows (seconds, wall and process CPU time, best of the rounds, each timed on its own):
//! - `encoder_fwd`: aggregation encoder + state MLP of the B·To clouds (`PolicyNet::condition`)
//!   on the plain device (the reference runs it under `no_grad`);
//! - `encoder_fwd_bwd`: the same on the autodiff device, backward of its sum;
//! - `unet_fwd_bwd`: the U-Net on `[B, 16, 10]` with a `[B, 256]` leaf condition, L1, backward;
//! - `vn_fwd_bwd`: the VN frame (so2) of B·To clouds, backward of its sum (the official code
//!   estimates one frame per observation step; canopy's learned step needs one per window);
//! - the two step rows run as canopy-train runs a step: the batch cut into `TRAIN_BENCH_SHARDS`
//!   shards (default: one per core, canopy-train's `[train] threads = 0`), each shard's loss and
//!   backward on its own thread, the gradients summed (src/train/shards.rs); the module rows
//!   above them run on one thread;
//! - `step_precomputed`: `PolicyNet::loss` + backward (the official step also runs FPS, which
//!   canopy's canon stage did once per frame; the reference's steps leave it out and time it as
//!   its own `fps` row, with the shim's FPS, a Python loop much slower than pytorch3d's kernel);
//! - `step_learned`: the VN frame of each window's last cloud, every observation cloud of the
//!   window expressed in it (`points_to_frame`), then the loss + backward, gradients reaching
//!   the VN through the clouds (the reference: its full step, VN per observation step).
//!
//! CPU time is the whole process's (`/proc/self/stat`, 10 ms ticks): the machine may be shared,
//! and the CPU-time ratio is the one that survives load; wall time is what a user waits.
//! The step allocates ~11 GB of tensors; the bench declares canopy's block cache as its global
//! allocator, as canopy-train does (freed large blocks reused, huge pages; src/block_cache.rs).
//! `TRAIN_BENCH_ALLOC=system` runs it on glibc's malloc instead, where every large tensor is a
//! fresh mmap and its page faults are two thirds of the encoder's time (README "Training speed").

use std::process::Command;
use std::time::Instant;

use burn::tensor::{DType, Device, Int, Tensor, TensorData};
use canopy::canon::knn::knn;
use canopy::model::VnEstimatorConfig;
use canopy::model::ddim::{DdimConfig, DdimScheduler};
use canopy::model::device::DeviceChoice;
use canopy::model::policy_net::{
    HeadKind, HeadSpec, LossInputs, LossKind, Observation, PolicyNet, PolicyNetConfig, TrainTimes,
    learned_frame, masked_mean, points_to_frame,
};
use canopy::model::tensors::read_f32;
use canopy::train::TrainError;
use canopy::train::shards::{shard_ranges, sharded_grads};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

// As canopy-train: freed tensor buffers reused (src/block_cache.rs); `TRAIN_BENCH_ALLOC=system`
// measures without it (glibc's malloc, every large tensor a fresh mmap).
#[global_allocator]
static ALLOC: canopy::block_cache::BlockCache = canopy::block_cache::BlockCache;

const B: usize = 32;
const TO: usize = 2;
const N: usize = 256;
const Q: usize = 10;
const S: usize = 8;
const A: usize = 10;
const H: usize = 16;

type Error = Box<dyn std::error::Error>;

const HEAD: HeadSpec = HeadSpec {
    kind: HeadKind::Diffusion,
    loss: LossKind::L1,
};

/// Process CPU seconds (user + system) from `/proc/self/stat`.
fn process_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
        return f64::NAN;
    };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok());
    match (ticks(11), ticks(12)) {
        (Some(u), Some(s)) => (u + s) / 100.0,
        _ => f64::NAN,
    }
}

#[derive(Debug, Clone, Copy)]
struct Time {
    wall: f64,
    cpu: f64,
}

/// Best wall and best CPU time of `rounds` calls after one warm-up call.
fn best(rounds: usize, mut f: impl FnMut() -> Result<(), Error>) -> Result<Time, Error> {
    f()?;
    let mut t = Time {
        wall: f64::INFINITY,
        cpu: f64::INFINITY,
    };
    let (mapped0, _) = canopy::block_cache::traffic();
    for _ in 0..rounds {
        let (w0, c0) = (Instant::now(), process_cpu_s());
        f()?;
        t.wall = t.wall.min(w0.elapsed().as_secs_f64());
        t.cpu = t.cpu.min(process_cpu_s() - c0);
    }
    let (mapped, unmapped) = canopy::block_cache::traffic();
    println!(
        "  block cache: {:.2} GB mapped fresh per timed round ({:.2} GB mapped, {:.2} GB returned \
         in all so far)",
        (mapped - mapped0) as f64 / 1e9 / rounds.max(1) as f64,
        mapped as f64 / 1e9,
        unmapped as f64 / 1e9
    );
    Ok(t)
}

/// Seeded host inputs of one batch.
struct Host {
    points: Vec<f32>,
    neighbors: Vec<i64>,
    state: Vec<f32>,
    target: Vec<f32>,
    noise: Vec<f32>,
    steps: Vec<usize>,
}

fn host(seed: u64) -> Result<Host, Error> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut uniform = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|_| (2.0 * rng.random::<f64>() - 1.0) as f32)
            .collect()
    };
    let points = uniform(B * TO * N * 3);
    let state = uniform(B * TO * S);
    let target = uniform(B * H * A);
    let noise = uniform(B * H * A);
    let mut neighbors = Vec::with_capacity(B * TO * N * Q);
    for cloud in points.chunks_exact(N * 3) {
        let xyz: Vec<[f32; 3]> = cloud.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
        neighbors.extend(knn(&xyz, Q)?.into_iter().map(i64::from));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let steps = (0..B).map(|_| rng.random_range(0..100usize)).collect();
    Ok(Host {
        points,
        neighbors,
        state,
        target,
        noise,
        steps,
    })
}

fn t3(v: &[f32], shape: [usize; 3], device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), (device, DType::F32))
}

fn observation(h: &Host, device: &Device) -> Result<Observation, Error> {
    let shape = canopy::model::policy_net::ObsShape {
        batch: B,
        n_obs: TO,
        n_points: N,
        q: Q,
        state_dim: S,
    };
    Ok(Observation::from_host(
        shape,
        &h.points,
        &h.neighbors,
        &h.state,
        device,
    )?)
}

/// The observation and loss inputs of windows `r` of the batch (one shard's).
fn shard_inputs(
    h: &Host,
    r: std::ops::Range<usize>,
    device: &Device,
) -> Result<(Observation, LossInputs), TrainError> {
    let b = r.len();
    let cut = |v: &[f32], per: usize| v[r.start * per..r.end * per].to_vec();
    let shape = canopy::model::policy_net::ObsShape {
        batch: b,
        n_obs: TO,
        n_points: N,
        q: Q,
        state_dim: S,
    };
    let obs = Observation::from_host(
        shape,
        &cut(&h.points, TO * N * 3),
        &h.neighbors[r.start * TO * N * Q..r.end * TO * N * Q],
        &cut(&h.state, TO * S),
        device,
    )?;
    let inputs = LossInputs {
        target: t3(&cut(&h.target, H * A), [b, H, A], device),
        mask: Tensor::ones([b, H], (device, DType::F32)),
        noise: t3(&cut(&h.noise, H * A), [b, H, A], device),
        times: TrainTimes::Steps(h.steps[r].to_vec()),
    };
    Ok((obs, inputs))
}

/// Forces the value (the backends may queue work).
fn sync<const D: usize>(t: Tensor<D>) -> Result<(), Error> {
    read_f32(t.sum())?;
    Ok(())
}

struct Rows(Vec<(&'static str, Time)>);

fn wanted(name: &str) -> bool {
    match std::env::var("TRAIN_BENCH_ONLY") {
        Ok(only) if !only.is_empty() => only.split(',').any(|s| s == name),
        _ => true,
    }
}

/// The backend `TRAIN_BENCH_DEVICE` names (default `flex`), built with its cargo feature.
fn bench_device(name: &str) -> Result<Device, Error> {
    match name {
        "flex" => Ok(Device::flex()),
        "ndarray" => ndarray_device(),
        // Refused with the build command where the feature is off (src/model/device.rs).
        "wgpu" => Ok(DeviceChoice::Wgpu.device()?),
        _ => Err(format!("TRAIN_BENCH_DEVICE={name:?}: expected flex, ndarray or wgpu").into()),
    }
}

// burn 0.22 deprecates ndarray in favour of flex; it is here to be measured against it.
#[cfg(feature = "ndarray")]
#[allow(deprecated)]
fn ndarray_device() -> Result<Device, Error> {
    Ok(Device::ndarray())
}

#[cfg(not(feature = "ndarray"))]
fn ndarray_device() -> Result<Device, Error> {
    Err(
        "TRAIN_BENCH_DEVICE=ndarray: this bench was built without the `ndarray` feature \
         (cargo bench --bench train --features ndarray)"
            .into(),
    )
}

fn ours(plain: Device, rounds: usize, shards: usize, rows: &mut Rows) -> Result<(), Error> {
    let device = plain.clone().autodiff();
    let cfg = PolicyNetConfig::official(S, A);
    let net: PolicyNet = cfg.init(&device, 7)?;
    let net_plain: PolicyNet = cfg.init(&plain, 7)?;
    let vn = VnEstimatorConfig::default().init(&device, 11)?;
    // The learned step's network: the same with the VN estimator inside (as canopy-train's).
    let net_learned: PolicyNet = PolicyNetConfig {
        vn: Some(VnEstimatorConfig::default()),
        ..cfg.clone()
    }
    .init(&device, 7)?;
    let h = host(3)?;
    let obs = observation(&h, &device)?;
    let obs_plain = observation(&h, &plain)?;
    let mut scheduler = DdimScheduler::new(DdimConfig::default())?;
    scheduler.set_timesteps(10)?;
    let mut run = |name: &'static str, f: &mut dyn FnMut() -> Result<(), Error>| {
        if !wanted(name) {
            return Ok::<(), Error>(());
        }
        let t = best(rounds, f)?;
        eprintln!(
            "canopy   {name:<18} wall {:7.3} s  cpu {:7.3} s",
            t.wall, t.cpu
        );
        rows.0.push((name, t));
        Ok(())
    };
    run("encoder_fwd", &mut || {
        sync(net_plain.condition(&obs_plain)?)
    })?;
    run("encoder_fwd_bwd", &mut || {
        let _grads = net.condition(&obs)?.sum().backward();
        Ok(())
    })?;
    let cond0 = t3(
        &h.noise
            .iter()
            .cycle()
            .take(B * 256)
            .copied()
            .collect::<Vec<_>>(),
        [B, 16, 16],
        &device,
    )
    .reshape([B, 256]);
    run("unet_fwd_bwd", &mut || {
        let cond = cond0.clone().detach().require_grad();
        let x = t3(&h.target, [B, H, A], &device);
        let steps: Vec<f32> = h.steps.iter().map(|&t| t as f32).collect();
        let t = Tensor::<1>::from_data(TensorData::new(steps, [B]), (&device, DType::F32));
        let pred = net.unet.forward(x.clone(), t, cond)?;
        let loss = masked_mean(
            pred - x,
            Tensor::ones([B, H], (&device, DType::F32)),
            HEAD.loss,
        );
        let _grads = loss.backward();
        Ok(())
    })?;
    let clouds = obs.points.clone().reshape([B * TO, N, 3]);
    let clouds = clouds.clone() - clouds.mean_dim(1);
    let nbrs: Tensor<3, Int> = obs.neighbors.clone().reshape([B * TO, N, Q]);
    run("vn_fwd_bwd", &mut || {
        let (rot, _) = learned_frame(&vn, clouds.clone(), nbrs.clone(), true)?;
        let _grads = rot.sum().backward();
        Ok(())
    })?;
    // The steps as canopy-train runs them: the batch cut into `shards` runs of windows, one
    // thread each, gradients summed (src/train/shards.rs); each shard builds its own inputs.
    // Each call's loss bits (same weights and batch every call), printed below: equal within a
    // run and between runs on the same device and shard count (the promise of exact resume).
    let ranges = shard_ranges(B, shards);
    let shard_loss = |net: &PolicyNet, s: usize, learned: bool| -> Result<Tensor<1>, TrainError> {
        let r = ranges[s].clone();
        let (obs, inputs) = shard_inputs(&h, r.clone(), &device)?;
        let obs = if learned {
            let (b, to) = (r.len(), TO);
            let last = obs.points.clone().narrow(1, to - 1, 1).reshape([b, N, 3]);
            let last_nbrs = obs
                .neighbors
                .clone()
                .narrow(1, to - 1, 1)
                .reshape([b, N, Q]);
            let vn = net
                .vn
                .as_ref()
                .ok_or_else(|| TrainError::Refused("the learned row's network has no VN".into()))?;
            let (rot, center) = learned_frame(vn, last, last_nbrs, true)?;
            let all = obs.points.clone().reshape([b, to * N, 3]);
            Observation {
                points: points_to_frame(all, rot, center).reshape([b, to, N, 3]),
                neighbors: obs.neighbors,
                state: obs.state,
            }
        } else {
            obs
        };
        let loss = net.loss(&obs, inputs, &HEAD, &scheduler)?;
        Ok(if ranges.len() == 1 {
            loss
        } else {
            loss.mul_scalar(r.len() as f64 / B as f64)
        })
    };
    for (name, learned) in [("step_precomputed", false), ("step_learned", true)] {
        let mut bits = Vec::new();
        let model = if learned { &net_learned } else { &net };
        run(name, &mut || {
            let step = sharded_grads(model, ranges.len(), |n, s| shard_loss(n, s, learned))?;
            bits.push((step.loss as f32).to_bits());
            Ok(())
        })?;
        print_bits(name, &bits);
    }
    Ok(())
}

fn print_bits(row: &str, bits: &[u32]) {
    if let Some(first) = bits.first() {
        let same = bits.iter().all(|b| b == first);
        println!(
            "  {row} loss {} (bits {first:#010x}) in each of {} calls: {}",
            f32::from_bits(*first),
            bits.len(),
            if same { "identical" } else { "DIFFERENT" }
        );
        if !same {
            println!("    all bits: {bits:#010x?}");
        }
    }
}

/// The official modules' rows from tests/parity/bench_official.py, or why not.
fn official(rounds: usize) -> Result<Vec<(String, Time)>, String> {
    let python = std::env::var("PARITY_PYTHON")
        .unwrap_or_else(|_| "/root/.cache/parity-venv/bin/python".into());
    let repo = std::env::var("CANONICAL_POLICY_DIR")
        .unwrap_or_else(|_| "/root/.cache/canonical_policy".into());
    if !std::path::Path::new(&python).exists() {
        return Err(format!("no Python at {python} (set PARITY_PYTHON)"));
    }
    if !std::path::Path::new(&repo)
        .join("canonical_policy")
        .is_dir()
    {
        return Err(format!(
            "no official checkout at {repo} (set CANONICAL_POLICY_DIR)"
        ));
    }
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/parity/bench_official.py"
    );
    let mut cmd = Command::new(&python);
    cmd.args([script, "--official", &repo, "--rounds", &rounds.to_string()]);
    if let Ok(only) = std::env::var("TRAIN_BENCH_ONLY") {
        cmd.args(["--only", &only]);
    }
    let out = cmd.output().map_err(|e| format!("{python}: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "{script} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    let doc: serde_json::Value =
        serde_json::from_str(last).map_err(|e| format!("{script} output: {e}"))?;
    let rows = doc["rows"]
        .as_object()
        .ok_or_else(|| format!("{script} output has no rows"))?;
    Ok(rows
        .iter()
        .map(|(k, v)| {
            let get = |f: &str| v[f].as_f64().unwrap_or(f64::NAN);
            (
                k.clone(),
                Time {
                    wall: get("wall"),
                    cpu: get("cpu"),
                },
            )
        })
        .collect())
}

fn main() -> Result<(), Error> {
    let system_alloc = std::env::var("TRAIN_BENCH_ALLOC").is_ok_and(|v| v == "system");
    if system_alloc {
        canopy::block_cache::use_system_only();
    }
    let rounds: usize = std::env::var("TRAIN_BENCH_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3);
    println!(
        "train step, B = {B}, To = {TO}, N = {N}, q = {Q}, A = {A}, H = {H}, official sizes; \
         best of {rounds}"
    );
    println!(
        "allocator: {}",
        if system_alloc {
            "system (TRAIN_BENCH_ALLOC=system)"
        } else {
            "canopy's block cache"
        }
    );
    println!(
        "GLIBC_TUNABLES={} RAYON_NUM_THREADS={} (threads used by burn-flex with its `rayon` \
         feature; one thread without it)",
        std::env::var("GLIBC_TUNABLES").unwrap_or_default(),
        std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "unset (all cores)".into())
    );
    let device_name = std::env::var("TRAIN_BENCH_DEVICE").unwrap_or_else(|_| "flex".into());
    let plain = bench_device(&device_name)?;
    println!(
        "device: {device_name} ({plain:?}); burn features: simd {}, rayon {}, openblas {}",
        cfg!(feature = "flex-simd-rayon"),
        cfg!(feature = "flex-simd-rayon"),
        cfg!(feature = "openblas-system")
    );
    let mut rows = Rows(Vec::new());
    // canopy-train's default: one shard per core (README "Training speed").
    let shards: usize = std::env::var("TRAIN_BENCH_SHARDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    println!("step rows: the batch in {shards} shards, one thread each (TRAIN_BENCH_SHARDS)");
    ours(plain, rounds, shards, &mut rows)?;
    let theirs = match official(rounds) {
        Ok(t) => t,
        Err(why) => {
            println!("note: official reference skipped: {why}");
            Vec::new()
        }
    };
    let find = |name: &str| theirs.iter().find(|(k, _)| k == name).map(|(_, t)| *t);
    println!(
        "{:<18} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9}",
        "row", "wall s", "cpu s", "torch wall", "torch cpu", "rate wall", "rate cpu"
    );
    for (name, t) in &rows.0 {
        let (tw, tc, rw, rc) = match find(name) {
            Some(o) => (
                format!("{:.3}", o.wall),
                format!("{:.3}", o.cpu),
                format!("{:.2}x", o.wall / t.wall),
                format!("{:.2}x", o.cpu / t.cpu),
            ),
            None => ("-".into(), "-".into(), "-".into(), "-".into()),
        };
        println!(
            "{name:<18} {:>10.3} {:>10.3} {tw:>10} {tc:>10} {rw:>9} {rc:>9}",
            t.wall, t.cpu
        );
    }
    if let Some(fps) = find("fps") {
        println!(
            "torch fps (in its step, left out of the rows above; the shim's, not pytorch3d's \
             kernel): wall {:.3} s, cpu {:.3} s",
            fps.wall, fps.cpu
        );
    }
    println!("rate = torch time / canopy time (>= 1: canopy at least as fast)");
    Ok(())
}
