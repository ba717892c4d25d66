"""Open-loop fit: sample action chunks for demo windows and compare with the demo's actions."""
import sys, numpy as np, torch, zarr
from vitas.il.policy import load_policy
torch.set_num_threads(1)
ckpt, demos = sys.argv[1], sys.argv[2]
eps = [int(x) for x in sys.argv[3].split(",")]
pol = load_policy(ckpt, use_ema=True)
z = zarr.open_group(demos, mode="r"); d = z["data"]; ends = z["meta/episode_ends"][:]
keys = pol.obs_keys; To = pol.config.n_obs_steps; H = pol.config.horizon
gen = torch.Generator().manual_seed(0)
errs = {"ddim": [], "ddpm": []}
for ep in eps:
    s0 = 0 if ep == 0 else int(ends[ep - 1]); e0 = int(ends[ep])
    for t in range(0, e0 - s0 - 8, 16):
        rows = [s0 + max(0, t - To + 1 + i) for i in range(To)]
        batch = {k: torch.from_numpy(np.stack([d[k][r] for r in rows]))[None] for k in keys}
        want = np.stack([d["action"][min(e0 - 1, s0 + t + i)] for i in range(8)])
        for inf in ("ddim", "ddpm"):
            a = pol.predict_action(batch, generator=gen, inference=inf)[0].numpy()
            errs[inf].append(np.abs(a - want).mean(0))
for inf, v in errs.items():
    v = np.array(v); print(inf, "mean |a - a_demo| per dim", np.round(v.mean(0), 3), "overall", round(float(v.mean()), 4))
