#!/usr/bin/env python3
"""An independent numpy re-implementation of tests/parity/README.md's module specs, checked
against the fixture (needs numpy only: no torch, no official code).

    python3 tests/parity/check_spec.py

It rebuilds every weight from parity_weights.py, runs each module as the README describes it
(in f64, on the f32-rounded weights and inputs for the f32 modules) and prints max|d| / max|ref|
per output; it fails if any exceeds 1e-5 (the issue's parity bound). This is what the Rust test
does, written out plainly: if it passes, the README, the fixture and the weight formula agree.
"""

import json
import math
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import parity_weights as W  # noqa: E402

DOC = json.load(open(os.path.join(HERE, "fixture.json")))
BUF = open(os.path.join(HERE, DOC["bin"]["file"]), "rb").read()
CODES = {"f32": "<f4", "f64": "<f8", "i64": "<i8"}
TOL = 1e-5
failures = []


def arr(name):
    e = DOC["arrays"][name]
    n = int(np.prod(e["shape"])) if e["shape"] else 1
    return np.frombuffer(BUF, CODES[e["dtype"]], n, e["offset"]).reshape(e["shape"])


def f64(name):
    return arr(name).astype(np.float64)


def report(label, got, ref, tol=TOL):
    ref = np.asarray(ref, dtype=np.float64)
    err = float(np.max(np.abs(got - ref)) / max(np.max(np.abs(ref)), 1e-300))
    ok = err <= tol
    print(f"{'ok  ' if ok else 'FAIL'} {label:48s} rel {err:.3e}")
    if not ok:
        failures.append(label)


def weights(prefix, f32):
    def w(local, shape):
        v = W.values(prefix + local, shape)
        return v.astype(np.float32).astype(np.float64) if f32 else v
    return w


# ---------------------------------------------------------------- shared ops
def linear(x, w, b=None):  # w [out, in]
    y = x @ w.T
    return y + b if b is not None else y


def layer_norm(x, g, b, eps=1e-5):
    m = x.mean(-1, keepdims=True)
    v = ((x - m) ** 2).mean(-1, keepdims=True)  # biased
    return (x - m) / np.sqrt(v + eps) * g + b


def relu(x):
    return np.maximum(x, 0.0)


def mish(x):
    return x * np.tanh(np.logaddexp(0.0, x))


def conv1d(x, w, b, stride=1, pad=0):  # x [B, Cin, L], w [Cout, Cin, k]
    Bn, C, L = x.shape
    k = w.shape[2]
    xp = np.pad(x, ((0, 0), (0, 0), (pad, pad)))
    Lout = (L + 2 * pad - k) // stride + 1
    cols = np.stack([xp[:, :, t * stride: t * stride + k] for t in range(Lout)], axis=2)  # [B,C,Lout,k]
    return np.einsum("bclk,ock->bol", cols, w) + b[None, :, None]


def conv_transpose1d(x, w, b, stride=2, pad=1):  # w [Cin, Cout, k]
    Bn, C, L = x.shape
    k = w.shape[2]
    Lout = (L - 1) * stride - 2 * pad + k
    y = np.zeros((Bn, w.shape[1], Lout + 2 * pad))
    for s in range(L):
        y[:, :, s * stride: s * stride + k] += np.einsum("bi,iok->bok", x[:, :, s], w)
    return y[:, :, pad: pad + Lout] + b[None, :, None]


def group_norm(x, groups, g, b, eps=1e-5):  # x [B, C, L]
    Bn, C, L = x.shape
    xg = x.reshape(Bn, groups, C // groups * L)
    m = xg.mean(-1, keepdims=True)
    v = ((xg - m) ** 2).mean(-1, keepdims=True)
    return ((xg - m) / np.sqrt(v + eps)).reshape(Bn, C, L) * g[None, :, None] + b[None, :, None]


# ---------------------------------------------------------------- (a) encoder
def check_encoder():
    c = DOC["cases"]["encoder"]
    D, K = c["config"]["hidden_dim"], c["config"]["ksize"]
    w = weights(c["prefix"], True)
    x = f64("encoder.points")
    idx = arr("encoder.neighbors")
    Bn, N, _ = x.shape

    def lin_ln(pre, x, i_lin, i_ln, din, dout):
        return layer_norm(linear(x, w(f"{pre}.{i_lin}.weight", [dout, din]), w(f"{pre}.{i_lin}.bias", [dout])),
                          w(f"{pre}.{i_ln}.weight", [dout]), w(f"{pre}.{i_ln}.bias", [dout]))

    def res_block(pre, x, dim, hid):
        h = relu(lin_ln(f"{pre}.mlp", x, 0, 1, dim, hid))
        h = lin_ln(f"{pre}.mlp", h, 3, 4, hid, dim)
        return relu(x + h)

    e = relu(lin_ln("embedding", x, 0, 1, 3, D))
    report("encoder.embedding", e, f64("encoder.embedding"))
    grouped = e[np.arange(Bn)[:, None, None], idx]  # [B, N, K, D]
    cen = grouped - e[:, :, None, :]
    std = cen.reshape(Bn, -1).std(axis=1, ddof=1)
    report("encoder.std", std, f64("encoder.std"))
    gn = cen / (std[:, None, None, None] + 1e-5)
    alpha = w("local_grouper.affine_alpha", [1, 1, 1, D])
    beta = w("local_grouper.affine_beta", [1, 1, 1, D])
    gn = alpha * gn + beta
    feat = np.concatenate([gn, np.broadcast_to(e[:, :, None, :], gn.shape)], -1)
    report("encoder.grouped", feat, f64("encoder.grouped"))
    h = lin_ln("pre_mlp", feat, 0, 1, 2 * D, 4 * D)
    h = res_block("pre_block", h, 4 * D, 8 * D)
    report("encoder.pre_block", h, f64("encoder.pre_block"))
    h = h.max(axis=2)
    report("encoder.pooled", h, f64("encoder.pooled"))
    h = lin_ln("pos_mlp", h, 0, 1, 4 * D, 4 * D)
    h = res_block("pos_block", h, 4 * D, 8 * D)
    report("encoder.pos_block", h, f64("encoder.pos_block"))
    h = h.max(axis=1)
    report("encoder.global_max", h, f64("encoder.global_max"))
    out = lin_ln("final_projection", h, 0, 1, 4 * D, D)
    report("encoder.out", out, f64("encoder.out"))


# ---------------------------------------------------------------- (b) state MLP
def check_state_mlp():
    c = DOC["cases"]["state_mlp"]
    w = weights(c["prefix"], True)
    s = f64("state_mlp.state")
    sd = s.shape[1]
    h = relu(linear(s, w("0.weight", [64, sd]), w("0.bias", [64])))
    out = linear(h, w("2.weight", [64, 64]), w("2.bias", [64]))
    report("state_mlp.out", out, f64("state_mlp.out"))


# ---------------------------------------------------------------- (c) U-Net
def check_unet():
    c = DOC["cases"]["unet"]
    cfg = c["config"]
    w = weights(c["prefix"], True)
    dims = [cfg["input_dim"]] + cfg["down_dims"]
    dsed, k, G = cfg["diffusion_step_embed_dim"], cfg["kernel_size"], cfg["n_groups"]
    gcd = cfg["global_cond_dim"]
    cond_dim = dsed + gcd

    def step_embed(t, f32):
        half = dsed // 2
        if f32:  # as torch computes it: f32 frequencies, f32 product, f32 sin/cos
            fr = np.exp(np.arange(half, dtype=np.float32) * np.float32(-math.log(10000) / (half - 1)))
            a = t.astype(np.float32)[:, None] * fr[None, :]
            e = np.concatenate([np.sin(a), np.cos(a)], -1).astype(np.float64)
        else:
            fr = np.exp(np.arange(half) * (-math.log(10000) / (half - 1)))
            a = t.astype(np.float64)[:, None] * fr[None, :]
            e = np.concatenate([np.sin(a), np.cos(a)], -1)
        h = mish(linear(e, w("diffusion_step_encoder.1.weight", [4 * dsed, dsed]),
                        w("diffusion_step_encoder.1.bias", [4 * dsed])))
        return linear(h, w("diffusion_step_encoder.3.weight", [dsed, 4 * dsed]),
                      w("diffusion_step_encoder.3.bias", [dsed]))

    def conv_block(pre, x, cin, cout, groups):
        y = conv1d(x, w(f"{pre}.block.0.weight", [cout, cin, k]), w(f"{pre}.block.0.bias", [cout]), pad=k // 2)
        return mish(group_norm(y, groups, w(f"{pre}.block.1.weight", [cout]), w(f"{pre}.block.1.bias", [cout])))

    def res(pre, x, cond, cin, cout):
        out = conv_block(f"{pre}.blocks.0", x, cin, cout, G)
        emb = linear(mish(cond), w(f"{pre}.cond_encoder.1.weight", [2 * cout, cond_dim]),
                     w(f"{pre}.cond_encoder.1.bias", [2 * cout]))
        scale, bias = emb[:, :cout, None], emb[:, cout:, None]
        out = scale * out + bias
        out = conv_block(f"{pre}.blocks.1", out, cout, cout, G)
        if cin != cout:
            r = conv1d(x, w(f"{pre}.residual_conv.weight", [cout, cin, 1]), w(f"{pre}.residual_conv.bias", [cout]))
        else:
            r = x
        return out + r

    def forward(sample, t, gcond, f32_embed=True, st=None):
        te = step_embed(t, f32_embed)
        if st is not None:
            st["step_embedding"] = te
        cond = np.concatenate([te, gcond], -1)
        x = sample.transpose(0, 2, 1)
        in_out = list(zip(dims[:-1], dims[1:]))
        hs = []
        for i, (a, b) in enumerate(in_out):
            x = res(f"down_modules.{i}.0", x, cond, a, b)
            x = res(f"down_modules.{i}.1", x, cond, b, b)
            hs.append(x)
            if st is not None:
                st[f"down{i}"] = x
            if i < len(in_out) - 1:
                x = conv1d(x, w(f"down_modules.{i}.2.conv.weight", [b, b, 3]),
                           w(f"down_modules.{i}.2.conv.bias", [b]), stride=2, pad=1)
        for j in range(2):
            x = res(f"mid_modules.{j}", x, cond, dims[-1], dims[-1])
        if st is not None:
            st["mid"] = x
        for i, (a, b) in enumerate(reversed(in_out[1:])):
            x = np.concatenate([x, hs.pop()], axis=1)
            x = res(f"up_modules.{i}.0", x, cond, 2 * b, a)
            x = res(f"up_modules.{i}.1", x, cond, a, a)
            if st is not None:
                st[f"up{i}"] = x
            x = conv_transpose1d(x, w(f"up_modules.{i}.2.conv.weight", [a, a, 4]),
                                 w(f"up_modules.{i}.2.conv.bias", [a]))
        x = conv_block("final_conv.0", x, dims[1], dims[1], 8)
        if st is not None:
            st["final_block"] = x
        x = conv1d(x, w("final_conv.1.weight", [dims[0], dims[1], 1]), w("final_conv.1.bias", [dims[0]]))
        return x.transpose(0, 2, 1)

    sample, gcond = f64("unet.sample"), f64("unet.global_cond")
    t = arr("unet.timestep")
    st = {}
    out = forward(sample, t, gcond, True, st)
    for key in ["step_embedding", "down0", "down1", "down2", "mid", "up0", "up1", "final_block"]:
        report(f"unet.{key}", st[key], f64(f"unet.{key}"))
    report("unet.out", out, f64("unet.out"))
    report("unet.out (f64 step embedding)", forward(sample, t, gcond, False), f64("unet.out"))
    out42 = forward(sample, np.array([42, 42]), gcond, True)
    report("unet.out_timestep_int_42", out42, f64("unet.out_timestep_int_42"))


# ---------------------------------------------------------------- (d) VN
def check_vn():
    c = DOC["cases"]["vn"]
    cfg = c["config"]
    H, L, K = cfg["h_dim"], cfg["num_layers"], cfg["ksize"]
    we = weights("obs_encoder.equiv_extractor.", False)
    wr = weights("obs_encoder.rot_predictor.", False)
    x = f64("vn.points")
    idx = arr("vn.neighbors")
    Bn, N, _ = x.shape

    # Layout here: PyTorch's [B, C, 3, ...].
    def vlin(v, wm):  # wm [out, in]; mixes axis 1
        return np.einsum("oi,bi...->bo...", wm, v)

    def normalize3(v):  # F.normalize over the xyz axis (2), eps 1e-12
        n = np.sqrt((v * v).sum(2, keepdims=True))
        return v / np.maximum(n, 1e-12)

    def vact(q, wdir, slope):
        kdir = normalize3(vlin(q, wdir))
        para = (q * kdir).sum(2, keepdims=True)
        orth = q - para * kdir
        acted = np.where(para >= 0, para, slope * para)
        return orth + kdir * acted

    def vlna(w, pre, v, cin, cout, slope):
        q = vlin(v, w(f"{pre}.lin.weight", [cout, cin]))
        return vact(q, w(f"{pre}.act.lin_dir.weight", [cout, cout]), slope)

    pts = x.transpose(0, 2, 1)[:, None]  # [B, 1, 3, N]
    nb = pts[np.arange(Bn)[:, None, None], :, :, idx]  # [B, N, K, 1, 3] (advanced idx first)
    nb = nb.transpose(0, 3, 4, 1, 2)  # [B, 1, 3, N, K]
    mean = nb.mean(-1, keepdims=True)
    cen = nb - mean
    std = cen.reshape(Bn, -1).std(axis=1, ddof=1)
    nbn = cen / (std[:, None, None, None, None] + 1e-5)
    xp = np.broadcast_to(pts[..., None], nbn.shape)
    xdir = np.broadcast_to(normalize3(pts)[..., None], nbn.shape)
    cross = np.cross(xdir, nbn, axis=2)
    edge = np.concatenate([cross, nbn - xp, xp], axis=1)  # [B, 3, 3, N, K]
    report("vn.edge_features", edge, f64("vn.edge_features"), 1e-12)
    y = vlna(we, "conv_in", edge, 3, H, 0.0).mean(-1)  # [B, H, 3, N]
    report("vn.pooled", y, f64("vn.pooled"), 1e-12)
    feats = []
    for i in range(L):
        y = vlna(we, f"layers.{i}", y, H, H, 0.0)
        report(f"vn.layer{i}", y, f64(f"vn.layer{i}"), 1e-12)
        y = np.concatenate([y, np.broadcast_to(y.mean(-1, keepdims=True), y.shape)], axis=1)
        y = vlna(we, f"global_layers.{i}", y, 2 * H, H, 0.0)
        report(f"vn.global_layer{i}", y, f64(f"vn.global_layer{i}"), 1e-12)
        feats.append(y)
    y = vlin(np.concatenate(feats, axis=1), we("conv_out.weight", [H, H * L]))
    report("vn.conv_out", y, f64("vn.conv_out"), 1e-12)
    g = y.mean(-1)  # [B, H, 3]
    report("vn.equiv_feat", g, f64("vn.equiv_feat"), 1e-12)
    h = vlna(wr, "fc_layers.0", g, H, 512, 0.2)
    h = vlna(wr, "fc_layers.1", h, 512, 256, 0.2)
    report("vn.regressor_hidden", h, f64("vn.regressor_hidden"), 1e-12)
    o = vlin(h, wr("rot_head.weight", [2, 256]))
    v1, v2 = o[:, 0], o[:, 1]
    report("vn.v1", v1, f64("vn.v1"), 1e-12)
    report("vn.v2", v2, f64("vn.v2"), 1e-12)
    e1 = v1 / np.maximum(np.linalg.norm(v1, axis=-1, keepdims=True), 1e-12)
    u2 = v2 - (v2 * e1).sum(-1, keepdims=True) * e1
    e2 = u2 / np.maximum(np.linalg.norm(u2, axis=-1, keepdims=True), 1e-12)
    e3 = np.cross(e1, e2)
    R = np.stack([e1, e2, e3], axis=-1)  # columns
    report("vn.rot_so3", R, f64("vn.rot_so3"), 1e-12)
    th = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    Rz = np.zeros_like(R)
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = np.cos(th), -np.sin(th), np.sin(th), np.cos(th), 1
    report("vn.rot_so2", Rz, f64("vn.rot_so2"), 1e-12)


# ---------------------------------------------------------------- (e) scheduler, LR
def check_scheduler():
    c = DOC["cases"]["scheduler"]
    T = 100
    # squaredcos_cap_v2 (betas_for_alpha_bar, max_beta 0.999), in f64 then f32 as diffusers stores it
    ab = lambda t: math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2
    betas = np.array([min(1 - ab((i + 1) / T) / ab(i / T), 0.999) for i in range(T)]).astype(np.float32)
    alphas_cumprod = np.cumprod((np.float32(1.0) - betas).astype(np.float32), dtype=np.float32)
    inp = {k: arr(v) for k, v in c["inputs"].items()}
    for label, run in c["runs"].items():
        r = {k: arr(v) for k, v in run["arrays"].items()}
        report(f"sched.{label}.betas", betas.astype(np.float64), r["betas"])
        report(f"sched.{label}.alphas_cumprod", alphas_cumprod.astype(np.float64), r["alphas_cumprod"], 1e-6)
        ac = r["alphas_cumprod"].astype(np.float64)  # use the reference table from here on
        ts = np.arange(0, 10)[::-1] * (T // 10)
        assert np.array_equal(ts, r["timesteps_10"]), label
        x0, eps, tn = inp["add_noise_original"], inp["add_noise_noise"], inp["add_noise_timesteps"]
        a = ac[tn][:, None, None]
        report(f"sched.{label}.add_noise", np.sqrt(a) * x0 + np.sqrt(1 - a) * eps, r["add_noise_out"])
        xt, mo = inp["step_sample"].astype(np.float64), inp["step_model_output"].astype(np.float64)
        for pred in ("sample", "epsilon"):
            for t in inp["step_timesteps"].tolist():
                at = ac[t]
                prev = t - T // 10
                ap = ac[prev] if prev >= 0 else 1.0  # set_alpha_to_one
                bt = 1 - at
                if pred == "sample":
                    x0h = mo
                    eps_h = (xt - np.sqrt(at) * x0h) / np.sqrt(bt)
                else:
                    x0h = (xt - np.sqrt(bt) * mo) / np.sqrt(at)
                    eps_h = mo
                x0c = np.clip(x0h, -1, 1)
                if label == "pinned" and run["diffusers"] == "0.11.1":
                    direction = np.sqrt(1 - ap) * mo  # 0.11.1 uses model_output as the direction
                else:
                    direction = np.sqrt(1 - ap) * eps_h  # newer diffusers: the (unclipped) epsilon
                got = np.sqrt(ap) * x0c + direction
                report(f"sched.{label}.step_{pred}_t{t}", got, r[f"step_{pred}_t{t}_prev_sample"])
                report(f"sched.{label}.step_{pred}_t{t}.x0", x0c, r[f"step_{pred}_t{t}_pred_original_sample"])
        warm, total = inp["lr_warmup_total"].tolist()
        lam = [k / max(1, warm) if k < warm else
               max(0.0, 0.5 * (1 + math.cos(math.pi * 0.5 * 2 * (k - warm) / max(1, total - warm))))
               for k in range(total + 2)]
        report(f"sched.{label}.lr", 8e-5 * np.array(lam), r["lr_seen_by_step"], 1e-12)


# ---------------------------------------------------------------- (f) EMA
def check_ema():
    def decay(k, power=0.75, inv_gamma=1.0, lo=0.0, hi=0.9999, after=0):
        step = max(0, k - after - 1)
        if step <= 0:
            return 0.0
        return max(lo, min(1 - (1 + step / inv_gamma) ** -power, hi))

    report("ema.get_decay_0_to_20", np.array([decay(k) for k in range(21)]), f64("ema.get_decay_0_to_20"), 1e-15)
    far = DOC["cases"]["ema"]["far_steps"]
    report("ema.get_decay_far", np.array([decay(k) for k in far]), f64("ema.get_decay_far"), 1e-15)
    e = DOC["cases"]["ema"]["initial_ema_value"]
    vals = []
    for k, p in enumerate(f64("ema.param_sequence")):
        d = decay(k)
        e = e * d + p * (1 - d)
        vals.append(e)
    report("ema.value_after", np.array(vals), f64("ema.value_after"), 1e-15)


if __name__ == "__main__":
    W.self_test()
    for p in DOC["weights"]["probes"]:
        v = W.values(p["name"], p["shape"]).reshape(-1)[p["index"]]
        assert v == p["value_f64"] and float(np.float32(v)) == p["value_f32"], p
        assert f"{W.fnv1a64(p['name']):016x}" == p["fnv1a64"]
    check_encoder()
    check_state_mlp()
    check_unet()
    check_vn()
    check_scheduler()
    check_ema()
    if failures:
        sys.exit(f"{len(failures)} check(s) failed: {failures}")
    print("all parity spec checks passed")
