"""Scheduler half of the parity fixture, run by make_fixture.py once per diffusers version.

    python sched_case.py --official DIR --inputs IN.npz --out OUT.npz

Runs, with whichever `diffusers` is first on sys.path:
  - diffusers.schedulers.scheduling_ddim.DDIMScheduler with the official config
    (canonical_policy/config/train_canonical_diffusion_unet_abs.yaml, `policy.noise_scheduler`):
    betas, alphas_cumprod, final_alpha_cumprod, set_timesteps(10), add_noise, and step() at a few
    timesteps for prediction_type "sample" (official) and "epsilon";
  - the official LR schedule (canonical_policy/model/common/lr_scheduler.py get_scheduler, i.e.
    diffusers.optimization's cosine with warm-up; with a diffusers too new for that wrapper's
    imports, diffusers.optimization.get_scheduler itself) on a one-parameter AdamW, lr as seen by
    each optimizer.step().
Writes every array to OUT.npz and prints a JSON line {"diffusers": version}.
"""

import argparse
import json
import sys

import numpy as np


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--official", required=True)
    ap.add_argument("--inputs", required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    sys.path.insert(0, a.official)

    import torch
    import diffusers
    from diffusers.schedulers.scheduling_ddim import DDIMScheduler

    torch.set_num_threads(1)
    inp = np.load(a.inputs)
    out = {}

    def make(pred_type):
        # policy.noise_scheduler of train_canonical_diffusion_unet_abs.yaml (lines 42-51)
        return DDIMScheduler(
            num_train_timesteps=100,
            beta_start=0.0001,
            beta_end=0.02,
            beta_schedule="squaredcos_cap_v2",
            clip_sample=True,
            set_alpha_to_one=True,
            steps_offset=0,
            prediction_type=pred_type,
        )

    s = make("sample")
    out["betas"] = s.betas.numpy()
    out["alphas_cumprod"] = s.alphas_cumprod.numpy()
    out["final_alpha_cumprod"] = np.asarray(s.final_alpha_cumprod).reshape(1)
    s.set_timesteps(10)
    out["timesteps_10"] = s.timesteps.numpy().astype(np.int64)

    x0 = torch.from_numpy(inp["add_noise_original"])
    eps = torch.from_numpy(inp["add_noise_noise"])
    ts = torch.from_numpy(inp["add_noise_timesteps"])
    out["add_noise_out"] = s.add_noise(x0, eps, ts).numpy()

    sample = torch.from_numpy(inp["step_sample"])
    model_output = torch.from_numpy(inp["step_model_output"])
    for pred_type in ("sample", "epsilon"):
        sch = make(pred_type)
        sch.set_timesteps(10)
        for t in inp["step_timesteps"].tolist():
            r = sch.step(model_output, int(t), sample)
            out[f"step_{pred_type}_t{t}_prev_sample"] = r.prev_sample.numpy()
            out[f"step_{pred_type}_t{t}_pred_original_sample"] = r.pred_original_sample.numpy()

    # LR schedule: the official wrapper around diffusers.optimization.
    try:
        from canonical_policy.model.common.lr_scheduler import get_scheduler
        lr_source = "canonical_policy.model.common.lr_scheduler.get_scheduler"
    except ImportError:
        # The official wrapper imports typing names from diffusers.optimization, which newer
        # diffusers no longer re-exports; its get_scheduler is the same function otherwise.
        from diffusers.optimization import get_scheduler
        lr_source = "diffusers.optimization.get_scheduler (official wrapper does not import here)"

    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([p], lr=8.0e-5, betas=(0.95, 0.999), eps=1.0e-8, weight_decay=1.0e-6)
    warm, total = int(inp["lr_warmup_total"][0]), int(inp["lr_warmup_total"][1])
    sched = get_scheduler("cosine", optimizer=opt, num_warmup_steps=warm,
                          num_training_steps=total, last_epoch=-1)
    lrs = []
    for _ in range(total + 2):
        lrs.append(opt.param_groups[0]["lr"])
        p.grad = torch.ones(1)
        opt.step()
        opt.zero_grad()
        sched.step()
    out["lr_seen_by_step"] = np.asarray(lrs, dtype=np.float64)

    np.savez(a.out, **out)
    print(json.dumps({"diffusers": diffusers.__version__, "torch": torch.__version__,
                      "lr_source": lr_source}))


if __name__ == "__main__":
    main()
