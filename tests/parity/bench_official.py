#!/usr/bin/env python3
"""Times one training step of the official Canonical Policy modules on the CPU, for
`cargo bench --bench train` (benches/train.rs), which runs it and prints the ratios beside its own
numbers. Same shapes as the bench: batch B = 32 windows, To = 2 observation steps, N = 256 points
(FPS from 1024 xyz+rgb points, as the official encoder does), q = 10, 10-D absolute actions,
horizon 16, the official sizes (encoder D = 64, state MLP 64-64 on a 9-D state, U-Net
down_dims [128, 256, 384], step embedding 128, VN h = c = 48, 4 layers, k = 10). Inputs are seeded
random values; weights are PyTorch's default init (seeded). torch.set_num_threads(2) unless
--threads says otherwise.

    python tests/parity/bench_official.py --official /root/.cache/canonical_policy [--rounds 3]

The official modules are imported from the checkout (never copied), with the pytorch3d shim of
tests/parity/shim (README "The pytorch3d shim": `sample_farthest_points` and `knn_points` there
are plain torch code, not pytorch3d's C++ kernels). Rows timed (best of --rounds, wall and
process CPU seconds):

- fps: `sample_farthest_points([B*To, 1024, 6], K=256)` (`canonical_extractor.py` 113-114);
- encoder_fwd / encoder_fwd_bwd: `AggEncoder` (its own top-k kNN included, `agg_encoder.py`
  29-32) + `state_mlp` on the B*To clouds, forward only / forward + backward of the sum;
- unet_fwd_bwd: `ConditionalUnet1D` (not its canonical wrapper) on [B, 16, 10] with a
  [B, 256] condition, L1 loss, backward;
- vn_fwd_bwd: `VecPointNet` + `VN_Regressor` + `construct_rotation_matrix` +
  `extract_z_rotation` (so2) on the B*To decentred clouds (the official code estimates one frame
  per observation step), its kNN included, backward of the frame's sum;
- step_precomputed: encoder + state MLP + U-Net + L1 loss + backward (no VN; the official step
  "without its VN", less its FPS: the shim's FPS is a Python loop, ~25x slower than pytorch3d's
  kernel, so `fps` is its own row and the steps leave it out);
- step_learned: the same with the VN frame applied to the clouds first (`canonical_extractor.py`
  117-143).

Prints one JSON object on the last line of stdout: {"threads": t, "torch": version,
"rows": {name: {"wall": s, "cpu": s}}}.
"""

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SHIM = os.path.join(HERE, "shim")

B, TO, N, N_RAW, Q, A, H, S = 32, 2, 256, 1024, 10, 10, 16, 9


def best(fn, rounds):
    out = {"wall": float("inf"), "cpu": float("inf")}
    fn()  # warm-up
    for _ in range(rounds):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        out["wall"] = min(out["wall"], time.perf_counter() - w0)
        out["cpu"] = min(out["cpu"], time.process_time() - c0)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--official", default=os.environ.get("CANONICAL_POLICY_DIR", "/root/.cache/canonical_policy"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--only", default="", help="comma-separated row names (default: all)")
    a = ap.parse_args()
    if not os.path.isdir(os.path.join(a.official, "canonical_policy")):
        sys.exit(f"--official {a.official} must hold canonical_policy/")
    sys.path.insert(0, os.path.abspath(a.official))
    sys.path.insert(0, SHIM)

    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    torch.set_num_threads(a.threads)
    torch.manual_seed(0)

    from canonical_policy.model.vision.canonical_utils.agg_encoder import AggEncoder
    from canonical_policy.model.vision.canonical_utils.vec_pointnet import VecPointNet, VN_Regressor
    from canonical_policy.model.vision.canonical_utils.utils import (
        construct_rotation_matrix, extract_z_rotation)
    from canonical_policy.model.vision.canonical_extractor import create_mlp
    from canonical_policy.model.diffusion.conditional_unet1d import ConditionalUnet1D
    from pytorch3d.ops import sample_farthest_points

    enc = AggEncoder(hidden_dim=64, ksize=Q)
    state_mlp = nn.Sequential(*create_mlp(S, 64, [64], nn.ReLU))
    unet = ConditionalUnet1D(input_dim=A, local_cond_dim=None, global_cond_dim=TO * 128,
                             diffusion_step_embed_dim=128, down_dims=[128, 256, 384],
                             kernel_size=5, n_groups=8, cond_predict_scale=True)
    vn = VecPointNet(h_dim=48, c_dim=48, num_layers=4, ksize=Q)
    reg = VN_Regressor(pc_feat_dim=48)

    g = torch.Generator().manual_seed(1)
    raw = torch.rand(B * TO, N_RAW, 6, generator=g) * 2 - 1
    cloud = raw[:, :N, :3].contiguous()
    cloud = cloud - cloud.mean(dim=1, keepdim=True)
    state = torch.randn(B * TO, S, generator=g)
    target = torch.rand(B, H, A, generator=g) * 2 - 1
    noise = torch.randn(B, H, A, generator=g)
    t = torch.randint(0, 100, (B,), generator=g)
    # add_noise coefficients stand-in (a per-window scalar pair; its cost is negligible)
    sa = torch.rand(B, 1, 1, generator=g)
    sb = (1 - sa * sa).sqrt()

    def zero():
        for m in (enc, state_mlp, unet, vn, reg):
            m.zero_grad(set_to_none=True)

    def encode(points):
        return torch.cat([enc(points), state_mlp(state)], dim=-1).reshape(B, -1)

    def unet_loss(cond):
        pred = unet(sample=sa * target + sb * noise, timestep=t, global_cond=cond)
        return F.l1_loss(pred, target)

    def frame(points):
        v1, v2 = reg(vn(points))
        return extract_z_rotation(construct_rotation_matrix(v1, v2))

    def fps():
        with torch.no_grad():
            sample_farthest_points(raw, K=N)

    def encoder_fwd():
        with torch.no_grad():
            encode(cloud)

    def encoder_fwd_bwd():
        zero()
        encode(cloud).sum().backward()

    cond0 = torch.randn(B, TO * 128, generator=g)

    def unet_fwd_bwd():
        zero()
        cond = cond0.clone().requires_grad_(True)
        unet_loss(cond).backward()

    def vn_fwd_bwd():
        zero()
        frame(cloud).sum().backward()

    def step_precomputed():
        zero()
        unet_loss(encode(cloud)).backward()

    def step_learned():
        zero()
        rot = frame(cloud)
        unet_loss(encode(torch.matmul(cloud, rot))).backward()

    rows = {}
    fns = [("fps", fps), ("encoder_fwd", encoder_fwd), ("encoder_fwd_bwd", encoder_fwd_bwd),
           ("unet_fwd_bwd", unet_fwd_bwd), ("vn_fwd_bwd", vn_fwd_bwd),
           ("step_precomputed", step_precomputed), ("step_learned", step_learned)]
    only = {s for s in a.only.split(",") if s}
    for name, fn in fns:
        if only and name not in only:
            continue
        rows[name] = best(fn, a.rounds)
        print(f"official {name:<18} wall {rows[name]['wall']:7.3f} s  cpu {rows[name]['cpu']:7.3f} s",
              file=sys.stderr, flush=True)
    print(json.dumps({"threads": a.threads, "torch": torch.__version__, "rows": rows}))


if __name__ == "__main__":
    main()
