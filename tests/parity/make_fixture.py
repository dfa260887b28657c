#!/usr/bin/env python3
"""Writes tests/parity/fixture.json + tests/parity/fixture.bin: per-module forward outputs of the
official Canonical Policy code (ZhangZhiyuanZhang/canonical_policy) on reduced-width configs, with
every parameter set by the closed-form formula of parity_weights.py, so that canopy's burn modules
can be checked against them without any weights in the repository. See tests/parity/README.md
(how to regenerate, what each case holds, the name -> tensor mapping).

    python tests/parity/make_fixture.py --official /root/.cache/canonical_policy \
        [--old-diffusers /root/.cache/parity-diffusers-0.11.1] [--out-dir tests/parity]

--official: a checkout (or `git archive`) of the official repository: the directory that holds
  `canonical_policy/`. Its commit is read from DIR/COMMIT or `git -C DIR rev-parse HEAD`.
--old-diffusers: a `pip install --target` folder holding diffusers==0.11.1 (the version the
  official conda_environment.yaml pins) and a huggingface_hub it imports with; the scheduler
  case is then also run under it. Without it only the installed diffusers is used.

Everything runs on the CPU with one thread, in well under a minute.
"""

import argparse
import copy
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import types

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
SHIM = os.path.join(HERE, "shim")


class Bin:
    """Arrays packed little-endian, each 8-byte aligned, with a JSON index."""

    CODES = {"f32": "<f4", "f64": "<f8", "i64": "<i8"}

    def __init__(self):
        self.buf = bytearray()
        self.index = {}

    def add(self, name, arr, dtype):
        if name in self.index:
            raise KeyError(f"duplicate array {name}")
        if hasattr(arr, "detach"):
            arr = arr.detach().cpu().numpy()
        a = np.ascontiguousarray(np.asarray(arr), dtype=self.CODES[dtype])
        while len(self.buf) % 8:
            self.buf.append(0)
        self.index[name] = {"offset": len(self.buf), "dtype": dtype, "shape": list(a.shape)}
        self.buf += a.tobytes()
        return name


def official_commit(d):
    p = os.path.join(d, "COMMIT")
    if os.path.exists(p):
        return open(p).read().strip()
    try:
        return subprocess.check_output(["git", "-C", d, "rev-parse", "HEAD"], text=True).strip()
    except Exception:
        return "unknown"


def capture(module, store, key, pre=False, first=True):
    """Forward (pre-)hook that stores the module's output (or first input) under key."""

    def hook_out(_m, _inp, out):
        store[key] = (out[0] if isinstance(out, tuple) and first else out).detach().clone()

    def hook_in(_m, inp):
        store[key] = inp[0].detach().clone()

    return module.register_forward_pre_hook(hook_in) if pre else module.register_forward_hook(hook_out)


def rel_err(a, b):
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


def knn_sorted(points64, k):
    """Per row: the k nearest indices (self included) by exact f64 squared distance, nearest
    first, ties by index; and the gap between the k-th and (k+1)-th distance."""
    d = ((points64[:, :, None, :] - points64[:, None, :, :]) ** 2).sum(-1)
    order = np.argsort(d, axis=-1, kind="stable")
    idx = order[..., :k]
    dk = np.take_along_axis(d, order[..., k - 1 : k], -1)
    dk1 = np.take_along_axis(d, order[..., k : k + 1], -1)
    return idx.astype(np.int64), float(np.min(dk1 - dk))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--official", default=os.environ.get("CANONICAL_POLICY_DIR"))
    ap.add_argument("--old-diffusers", default=os.environ.get("PARITY_OLD_DIFFUSERS"))
    ap.add_argument("--out-dir", default=HERE)
    a = ap.parse_args()
    if not a.official or not os.path.isdir(os.path.join(a.official, "canonical_policy")):
        sys.exit("--official DIR (or CANONICAL_POLICY_DIR) must hold canonical_policy/")
    official = os.path.abspath(a.official)
    sys.path.insert(0, official)
    sys.path.insert(0, SHIM)

    import torch
    import torch.nn as nn

    import parity_weights as W

    torch.set_num_threads(1)
    W.self_test()

    # The official modules (imported, never copied).
    from canonical_policy.model.vision.canonical_utils import agg_encoder as agg
    from canonical_policy.model.vision.canonical_utils import vec_pointnet as vpn
    from canonical_policy.model.vision.canonical_utils.utils import (
        construct_rotation_matrix, extract_z_rotation)
    from canonical_policy.model.vision.canonical_extractor import CanonicalEncoder, create_mlp
    from canonical_policy.model.diffusion.conditional_unet1d import ConditionalUnet1D
    from canonical_policy.model.diffusion.canonical_conditional_unet1d import CanonicalConditionalUnet1D
    from canonical_policy.model.diffusion.canonical_conditional_unet1d_rel import CanonicalConditionalUnet1DRel
    from canonical_policy.model.diffusion.ema_model import EMAModel

    B = Bin()
    cases = {}
    nparams = lambda m: sum(p.numel() for p in m.parameters())

    # ------------------------------------------------------------------ (a) aggregation encoder
    D, N, K, NB = 16, 48, 10, 2
    enc = agg.AggEncoder(hidden_dim=D, ksize=K)
    enc_names = W.fill(enc, "obs_encoder.xyz_extractor.")
    g = torch.Generator().manual_seed(101)
    pts = (torch.rand(NB, N, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor(
        [0.40, 0.28, 0.12], dtype=torch.float64)
    pts = pts.float()
    pts = pts - pts.mean(dim=1, keepdim=True)  # decentred, as CanonicalEncoder feeds it
    idx_ref, gap = knn_sorted(pts.double().numpy(), K)
    idx_off = agg.knn_point(K, pts, pts).numpy()
    assert all(set(idx_off[b, i]) == set(idx_ref[b, i]) for b in range(NB) for i in range(N)), \
        "official top-k set differs from the f64 kNN"
    assert gap > 1e-7, f"k-th / (k+1)-th neighbour distances too close ({gap})"
    assert np.all(idx_ref[..., 0] == np.arange(N)[None, :]), "a point is not its own nearest neighbour"

    st = {}
    hooks = [capture(enc.embedding, st, "embedding"), capture(enc.local_grouper, st, "grouped"),
             capture(enc.pre_block, st, "pre_block"), capture(enc.pos_mlp, st, "pooled", pre=True),
             capture(enc.pos_block, st, "pos_block"), capture(enc.final_projection, st, "global_max", pre=True)]
    with torch.no_grad():
        out_official_knn = enc(pts)
        orig_knn = agg.knn_point
        agg.knn_point = lambda nsample, xyz, new_xyz: torch.from_numpy(idx_ref)
        try:
            out = enc(pts)
        finally:
            agg.knn_point = orig_knn
    for h in hooks:
        h.remove()
    emb = st["embedding"]
    grouped_raw = emb[torch.arange(NB)[:, None, None], torch.from_numpy(idx_ref)]  # [B, N, K, D]
    std = torch.std((grouped_raw - emb.unsqueeze(-2)).reshape(NB, -1), dim=-1)
    cases["encoder"] = {
        "module": "canonical_policy/model/vision/canonical_utils/agg_encoder.py AggEncoder",
        "config": {"hidden_dim": D, "ksize": K, "points": N, "batch": NB, "dtype": "f32"},
        "prefix": "obs_encoder.xyz_extractor.",
        "params": enc_names,
        "param_count": nparams(enc),
        "inputs": {"points": B.add("encoder.points", pts, "f32"),
                   "neighbors": B.add("encoder.neighbors", idx_ref, "i64")},
        "outputs": {"out": B.add("encoder.out", out, "f32")},
        "intermediates": {
            "embedding": B.add("encoder.embedding", st["embedding"], "f32"),
            "grouped": B.add("encoder.grouped", st["grouped"], "f32"),
            "std": B.add("encoder.std", std, "f32"),
            "pre_block": B.add("encoder.pre_block", st["pre_block"].reshape(NB, N, K, 4 * D), "f32"),
            "pooled": B.add("encoder.pooled", st["pooled"], "f32"),
            "pos_block": B.add("encoder.pos_block", st["pos_block"], "f32"),
            "global_max": B.add("encoder.global_max", st["global_max"], "f32"),
        },
        "checks": {
            "official_topk_vs_stored_neighbors_rel_err": rel_err(out_official_knn, out),
            "min_gap_kth_to_next_sq_dist": gap,
        },
    }

    # ------------------------------------------------------------------ (b) state MLP
    SD = 8
    mlp = nn.Sequential(*create_mlp(SD, 64, [64], nn.ReLU))  # CanonicalEncoder, state_mlp_size (64, 64)
    mlp_names = W.fill(mlp, "obs_encoder.state_mlp.")
    state = torch.randn(4, SD, generator=torch.Generator().manual_seed(102))
    with torch.no_grad():
        mlp_out = mlp(state)
    cases["state_mlp"] = {
        "module": "canonical_policy/model/vision/canonical_extractor.py create_mlp (CanonicalEncoder.state_mlp)",
        "config": {"state_dim": SD, "hidden": [64], "out": 64, "activation": "ReLU", "dtype": "f32"},
        "prefix": "obs_encoder.state_mlp.",
        "params": mlp_names,
        "param_count": nparams(mlp),
        "inputs": {"state": B.add("state_mlp.state", state, "f32")},
        "outputs": {"out": B.add("state_mlp.out", mlp_out, "f32")},
    }

    # ------------------------------------------------------------------ (c) ConditionalUnet1D
    ucfg = dict(input_dim=10, local_cond_dim=None, global_cond_dim=64, diffusion_step_embed_dim=32,
                down_dims=[32, 64, 96], kernel_size=5, n_groups=8, cond_predict_scale=True)
    unet = ConditionalUnet1D(**ucfg)
    unet_names = W.fill(unet, "model.")
    gu = torch.Generator().manual_seed(103)
    T = 16
    sample = torch.randn(2, T, 10, generator=gu)
    gcond = torch.randn(2, 64, generator=gu)
    tsteps = torch.tensor([7, 63], dtype=torch.int64)
    st = {}
    hooks = [capture(unet.diffusion_step_encoder, st, "step_embedding")]
    for i, m in enumerate(unet.down_modules):
        hooks.append(capture(m[1], st, f"down{i}"))
    hooks.append(capture(unet.mid_modules[1], st, "mid"))
    for i, m in enumerate(unet.up_modules):
        hooks.append(capture(m[1], st, f"up{i}"))
    hooks.append(capture(unet.final_conv[0], st, "final_block"))
    with torch.no_grad():
        u_out = unet(sample=sample, timestep=tsteps, global_cond=gcond)
    for h in hooks:
        h.remove()
    with torch.no_grad():
        u_out_int = unet(sample=sample, timestep=42, global_cond=gcond)
    inter = {k: B.add(f"unet.{k}", v, "f32") for k, v in st.items()}
    cases["unet"] = {
        "module": "canonical_policy/model/diffusion/conditional_unet1d.py ConditionalUnet1D",
        "config": dict(ucfg, horizon=T, batch=2, dtype="f32"),
        "prefix": "model.",
        "params": unet_names,
        "param_count": nparams(unet),
        "inputs": {"sample": B.add("unet.sample", sample, "f32"),
                   "timestep": B.add("unet.timestep", tsteps, "i64"),
                   "global_cond": B.add("unet.global_cond", gcond, "f32")},
        "outputs": {"out": B.add("unet.out", u_out, "f32"),
                    "out_timestep_int_42": B.add("unet.out_timestep_int_42", u_out_int, "f32")},
        "intermediates": inter,
    }

    # ------------------------------------------------------------------ (d) VN estimator, f64
    H, VL, VN_N = 12, 4, 40
    ext = vpn.VecPointNet(h_dim=H, c_dim=H, num_layers=VL, ksize=K).double()
    reg = vpn.VN_Regressor(pc_feat_dim=H).double()
    ext_names = W.fill(ext, "obs_encoder.equiv_extractor.")
    reg_names = W.fill(reg, "obs_encoder.rot_predictor.")
    gv = torch.Generator().manual_seed(104)
    cloud = (torch.rand(2, VN_N, 3, generator=gv, dtype=torch.float64) - 0.5) * torch.tensor(
        [0.36, 0.22, 0.10], dtype=torch.float64)
    cloud = cloud + 0.03 * torch.randn(2, VN_N, 3, generator=gv, dtype=torch.float64) ** 3
    cloud = cloud - cloud.mean(dim=1, keepdim=True)
    vn_idx, vn_gap = knn_sorted(cloud.numpy(), K)
    assert vn_gap > 1e-9

    st = {}
    orig_ggf = ext.get_graph_feature

    def ggf(x, k, knn_idx=None, cross=False):
        y, idx = orig_ggf(x, k, knn_idx=knn_idx, cross=cross)
        st["edge"] = y.detach().clone()
        st["knn"] = idx.detach().clone()
        return y, idx

    def run_vn(x):
        ext.get_graph_feature = ggf
        try:
            feat = ext(x)
        finally:
            ext.get_graph_feature = orig_ggf
        v1, v2 = reg(feat)
        rot = construct_rotation_matrix(v1, v2)
        return feat, v1, v2, rot, extract_z_rotation(rot)

    hooks = [capture(ext.layers[0], st, "pooled", pre=True), capture(ext.conv_out, st, "conv_out"),
             capture(reg.fc_layers, st, "regressor_hidden")]
    for i in range(VL):
        hooks.append(capture(ext.layers[i], st, f"layer{i}"))
        hooks.append(capture(ext.global_layers[i], st, f"global_layer{i}"))
    with torch.no_grad():
        feat, v1, v2, rot, rot_z = run_vn(cloud)
    for h in hooks:
        h.remove()
    assert np.array_equal(st["knn"].numpy(), vn_idx), "shim knn_points differs from the f64 kNN"
    edge_ref = st["edge"]
    # Equivariance of the official network (information only): rotate the input.
    c, s_ = math.cos(0.9), math.sin(0.9)
    Qz = torch.tensor([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    q = torch.tensor([0.3, -0.5, 0.7, 0.4], dtype=torch.float64)
    q = q / q.norm()
    w_, x_, y_, z_ = q.tolist()
    Q = torch.tensor([[1 - 2 * (y_ * y_ + z_ * z_), 2 * (x_ * y_ - z_ * w_), 2 * (x_ * z_ + y_ * w_)],
                      [2 * (x_ * y_ + z_ * w_), 1 - 2 * (x_ * x_ + z_ * z_), 2 * (y_ * z_ - x_ * w_)],
                      [2 * (x_ * z_ - y_ * w_), 2 * (y_ * z_ + x_ * w_), 1 - 2 * (x_ * x_ + y_ * y_)]],
                     dtype=torch.float64)
    with torch.no_grad():
        _, _, _, rot_q, _ = run_vn(cloud @ Q.T)
        _, _, _, _, rotz_qz = run_vn(cloud @ Qz.T)
    vn_inter = {"edge_features": B.add("vn.edge_features", edge_ref, "f64"),
                "pooled": B.add("vn.pooled", st["pooled"], "f64")}
    for i in range(VL):
        vn_inter[f"layer{i}"] = B.add(f"vn.layer{i}", st[f"layer{i}"], "f64")
        vn_inter[f"global_layer{i}"] = B.add(f"vn.global_layer{i}", st[f"global_layer{i}"], "f64")
    vn_inter["conv_out"] = B.add("vn.conv_out", st["conv_out"], "f64")
    vn_inter["regressor_hidden"] = B.add("vn.regressor_hidden", st["regressor_hidden"], "f64")
    cases["vn"] = {
        "module": "canonical_policy/model/vision/canonical_utils/vec_pointnet.py VecPointNet + VN_Regressor; "
                  "canonical_utils/utils.py construct_rotation_matrix, extract_z_rotation",
        "config": {"h_dim": H, "c_dim": H, "num_layers": VL, "ksize": K, "points": VN_N, "batch": 2,
                   "regressor_widths": [512, 256, 2], "dtype": "f64"},
        "prefix": ["obs_encoder.equiv_extractor.", "obs_encoder.rot_predictor."],
        "params": ext_names + reg_names,
        "param_count": {"equiv_extractor": nparams(ext), "rot_predictor": nparams(reg)},
        "inputs": {"points": B.add("vn.points", cloud, "f64"),
                   "neighbors": B.add("vn.neighbors", vn_idx, "i64")},
        "outputs": {"equiv_feat": B.add("vn.equiv_feat", feat, "f64"),
                    "v1": B.add("vn.v1", v1, "f64"), "v2": B.add("vn.v2", v2, "f64"),
                    "rot_so3": B.add("vn.rot_so3", rot, "f64"),
                    "rot_so2": B.add("vn.rot_so2", rot_z, "f64")},
        "intermediates": vn_inter,
        "checks": {
            "so3_equivariance_rel_err (R(xQ^T) vs Q R(x))": rel_err(rot_q, Q @ rot),
            "so2_equivariance_rel_err (Rz(xQz^T) vs Qz Rz(x))": rel_err(rotz_qz, Qz @ rot_z),
            "min_gap_kth_to_next_sq_dist": vn_gap,
        },
    }

    # ------------------------------------------------------------------ (e) scheduler + LR
    gs = torch.Generator().manual_seed(105)
    sched_in = {
        "step_sample": torch.randn(2, T, 10, generator=gs).numpy(),
        "step_model_output": (1.5 * torch.randn(2, T, 10, generator=gs)).numpy(),
        "step_timesteps": np.array([90, 40, 0], dtype=np.int64),
        "add_noise_original": (2 * torch.rand(3, T, 10, generator=gs) - 1).numpy(),
        "add_noise_noise": torch.randn(3, T, 10, generator=gs).numpy(),
        "add_noise_timesteps": np.array([0, 37, 99], dtype=np.int64),
        "lr_warmup_total": np.array([5, 20], dtype=np.int64),
    }
    sched_inputs = {k: B.add(f"sched.{k}", v, "i64" if v.dtype == np.int64 else "f32")
                    for k, v in sched_in.items()}
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        ip = os.path.join(tmp, "in.npz")
        np.savez(ip, **sched_in)
        envs = [("installed", None)]
        if a.old_diffusers:
            envs.insert(0, ("pinned", os.path.abspath(a.old_diffusers)))
        for label, extra in envs:
            op = os.path.join(tmp, f"{label}.npz")
            env = dict(os.environ, OMP_NUM_THREADS="1")
            env["PYTHONPATH"] = os.pathsep.join([p for p in (extra, SHIM, official) if p])
            info = subprocess.check_output(
                [sys.executable, os.path.join(HERE, "sched_case.py"), "--official", official,
                 "--inputs", ip, "--out", op], env=env, text=True, stderr=subprocess.DEVNULL)
            meta = json.loads(info.strip().splitlines()[-1])
            res = dict(np.load(op))
            arrays = {}
            for k, v in sorted(res.items()):
                dt = "i64" if v.dtype == np.int64 else ("f64" if v.dtype == np.float64 else "f32")
                arrays[k] = B.add(f"sched.{label}.{k}", v, dt)
            runs[label] = {"diffusers": meta["diffusers"], "lr_source": meta["lr_source"], "arrays": arrays, "_res": res}
    if "pinned" in runs:
        pr, ir = runs["pinned"]["_res"], runs["installed"]["_res"]
        diffs = {k: rel_err(pr[k], ir[k]) for k in pr if k in ir and pr[k].dtype != np.int64}
    else:
        diffs = None
    for r in runs.values():
        del r["_res"]
    cases["scheduler"] = {
        "module": "diffusers DDIMScheduler as configured in canonical_policy/config/"
                  "train_canonical_diffusion_unet_abs.yaml (policy.noise_scheduler); "
                  "LR: canonical_policy/model/common/lr_scheduler.py get_scheduler('cosine')",
        "config": {"num_train_timesteps": 100, "beta_start": 0.0001, "beta_end": 0.02,
                   "beta_schedule": "squaredcos_cap_v2", "clip_sample": True, "set_alpha_to_one": True,
                   "steps_offset": 0, "prediction_type": "sample (official); epsilon also given",
                   "num_inference_steps": 10, "eta": 0.0,
                   "lr": {"base": 8.0e-5, "warmup": 5, "total": 20, "num_cycles": 0.5}},
        "inputs": sched_inputs,
        "runs": runs,
        "pinned_vs_installed_rel_err": diffs,
    }

    # ------------------------------------------------------------------ (f) EMA
    lin = nn.Linear(1, 1, bias=False).double()
    with torch.no_grad():
        lin.weight.fill_(0.5)
    ema = EMAModel(copy.deepcopy(lin), update_after_step=0, inv_gamma=1.0, power=0.75,
                   min_value=0.0, max_value=0.9999)
    get_decay = [ema.get_decay(k) for k in range(21)]
    p_seq, decay_used, ema_vals = [], [], []
    for k in range(21):
        pk = math.cos(0.3 * k) + 0.05 * k
        with torch.no_grad():
            lin.weight.fill_(pk)
        ema.step(lin)
        p_seq.append(pk)
        decay_used.append(ema.decay)
        ema_vals.append(float(ema.averaged_model.weight.item()))
    far = [1, 2, 3, 10, 100, 1000, 10000, 215443, 215444, 1000000]
    cases["ema"] = {
        "module": "canonical_policy/model/diffusion/ema_model.py EMAModel (config ema: in "
                  "train_canonical_diffusion_unet_abs.yaml: update_after_step 0, inv_gamma 1.0, "
                  "power 0.75, min_value 0.0, max_value 0.9999)",
        "get_decay_0_to_20": B.add("ema.get_decay_0_to_20", np.array(get_decay), "f64"),
        "far_steps": far,
        "get_decay_far": B.add("ema.get_decay_far", np.array([ema.get_decay(k) for k in far]), "f64"),
        "initial_ema_value": 0.5,
        "param_sequence": B.add("ema.param_sequence", np.array(p_seq), "f64"),
        "decay_used_by_step_call": B.add("ema.decay_used", np.array(decay_used), "f64"),
        "ema_value_after_step_call": B.add("ema.value_after", np.array(ema_vals), "f64"),
    }

    # ------------------------------------------------------------------ parameter counts, defaults
    cfg = types.SimpleNamespace(num_points=256, neighbor_num=10, rot_hidden_dim=48, rot_layers=4)
    counts = {}
    default_shapes = {}
    for label, grip in (("state9", 2), ("state8", 1)):
        obs = {"point_cloud": [1024, 6], "robot0_eef_pos": [3], "robot0_eef_quat": [4],
               "robot0_gripper_qpos": [grip]}
        import contextlib, io
        with contextlib.redirect_stdout(io.StringIO()):
            e = CanonicalEncoder(observation_space=obs, canonical_encoder_cfg=cfg, out_channel=64,
                                 pointnet_type="cp_so2")
        counts[f"obs_encoder.state_mlp ({label})"] = nparams(e.state_mlp)
        if label == "state9":
            for sub in ("xyz_extractor", "equiv_extractor", "rot_predictor"):
                counts[f"obs_encoder.{sub}"] = nparams(getattr(e, sub))
            default_shapes.update({f"obs_encoder.{k}": list(v.shape) for k, v in e.state_dict().items()})
    for adim, wrapper in ((10, CanonicalConditionalUnet1D), (7, CanonicalConditionalUnet1DRel)):
        kw = dict(input_dim=adim, global_cond_dim=(64 + 64) * 2, diffusion_step_embed_dim=128,
                  down_dims=[128, 256, 384], kernel_size=5, n_groups=8, cond_predict_scale=True)
        u = ConditionalUnet1D(local_cond_dim=None, **kw)
        wr = wrapper(n_obs_steps=2, local_cond_dim=None, **kw)
        su, sw = u.state_dict(), wr.state_dict()
        assert list(su) == list(sw) and all(su[k].shape == sw[k].shape for k in su), \
            "ConditionalUnet1D and the canonical wrapper differ in parameters"
        counts[f"model ConditionalUnet1D (action {adim})"] = nparams(u)
        if adim == 10:
            default_shapes.update({f"model.{k}": list(v.shape) for k, v in su.items()})
    counts["total, learned rotation, 8-D state, 10-D action"] = (
        counts["obs_encoder.xyz_extractor"] + counts["obs_encoder.state_mlp (state8)"]
        + counts["model ConditionalUnet1D (action 10)"] + counts["obs_encoder.equiv_extractor"]
        + counts["obs_encoder.rot_predictor"])
    issue = {"obs_encoder.xyz_extractor": 645824, "obs_encoder.state_mlp (state8)": 4736,
             "obs_encoder.state_mlp (state9)": 4800, "model ConditionalUnet1D (action 10)": 13160074,
             "model ConditionalUnet1D (action 7)": 13157383, "obs_encoder.equiv_extractor": 57744,
             "obs_encoder.rot_predictor": 483840,
             "total, learned rotation, 8-D state, 10-D action": 14352218}

    # ------------------------------------------------------------------ weight-formula probes
    probes = []
    for name, shape in [(enc_names[0][0], enc_names[0][1]), ("obs_encoder.xyz_extractor.local_grouper.affine_alpha", [1, 1, 1, D]),
                        ("model.down_modules.0.0.blocks.0.block.1.bias", [32]),
                        ("model.up_modules.0.2.conv.weight", [64, 64, 4]),
                        ("obs_encoder.rot_predictor.rot_head.weight", [2, 256])]:
        v = W.values(name, shape).reshape(-1)
        for i in (0, 1, len(v) - 1):
            probes.append({"name": name, "shape": shape, "kind": W.kind_of(name, shape),
                           "fnv1a64": f"{W.fnv1a64(name):016x}", "index": i,
                           "s": W.unit_scalar(name, i), "value_f64": float(v[i]),
                           "value_f32": float(np.float32(v[i]))})

    import diffusers
    bin_path = os.path.join(a.out_dir, "fixture.bin")
    with open(bin_path, "wb") as f:
        f.write(B.buf)
    doc = {
        "format": "canopy-parity-fixture/1",
        "generated_by": "tests/parity/make_fixture.py (see tests/parity/README.md)",
        "official": {"repository": "ZhangZhiyuanZhang/canonical_policy", "commit": official_commit(official)},
        "versions": {"python": sys.version.split()[0], "torch": torch.__version__, "numpy": np.__version__,
                     "diffusers_installed": diffusers.__version__,
                     "diffusers_pinned": runs.get("pinned", {}).get("diffusers")},
        "bin": {"file": "fixture.bin", "bytes": len(B.buf), "sha256": hashlib.sha256(B.buf).hexdigest(),
                "layout": "little-endian, row-major (C order), each array 8-byte aligned at `offset`"},
        "weights": {"formula": "tests/parity/parity_weights.py (README: 'The weight formula')", "probes": probes},
        "cases": cases,
        "param_counts_default": {"measured": counts, "issue_10": issue,
                                 "differences": {k: [counts[k], v] for k, v in issue.items() if counts[k] != v}},
        "default_shapes": default_shapes,
        "arrays": B.index,
    }
    with open(os.path.join(a.out_dir, "fixture.json"), "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    print(json.dumps({"bin_bytes": len(B.buf), "param_counts": counts,
                      "differences": doc["param_counts_default"]["differences"],
                      "checks": {k: v.get("checks") for k, v in cases.items() if "checks" in v},
                      "pinned_vs_installed": diffs}, indent=1))


if __name__ == "__main__":
    main()
