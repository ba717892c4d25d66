"""Does the policy's first chunk depend on where cube A is? For N new start states (seeds from
SEED0): the expert's first 8 actions (run from the reset state) against the policy's first
sampled chunk from the same reset observation (S samples averaged). Reported per translation
axis x, y: the spread of the expert's net command over the seeds, the policy's error, and R^2 of
the policy's net command as a predictor of the expert's (0: the chunk ignores the cube; 1: it
follows it).   python firstchunk.py CKPT N SEED0 [S]"""
import sys
from collections import deque

import numpy as np
import torch

from vitas import envs
from vitas.checkpoint import read_checkpoint_meta
from vitas.il.collect import EXTRA_CAMERAS, CameraRig
from vitas.il.policy import load_policy

ckpt, n, seed0 = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
samples = int(sys.argv[4]) if len(sys.argv) > 4 else 4
torch.set_num_threads(1)
meta = read_checkpoint_meta(ckpt, kind="diffusion-policy")["meta"]
pol = load_policy(ckpt, use_ema=True)
env = envs.make("stack", **meta["env_options"])
extra = {k: EXTRA_CAMERAS[k] for k in pol.obs_keys if k in EXTRA_CAMERAS}
rig = CameraRig(env, extra, pol.shapes.image_size) if extra else None
na = pol.config.n_action_steps
gen = torch.Generator().manual_seed(seed0)
exp_net, pol_net = [], []
for i in range(n):
    obs, _ = env.reset(seed=seed0 + i)
    expert = envs.make_expert("stack")
    expert.reset()
    acts = []
    for _ in range(na):
        a = expert(env)
        acts.append(a)
        env.step(a)
    obs, _ = env.reset(seed=seed0 + i)
    f = dict(obs)
    if rig is not None:
        f.update(rig.render())
    f = {k: f[k] for k in pol.obs_keys}
    hist = deque([f] * pol.config.n_obs_steps)
    batch = {k: torch.from_numpy(np.stack([h[k] for h in hist]))[None].repeat(samples, *([1] * (1 + f[k].ndim))) for k in pol.obs_keys}
    chunk = pol.predict_action(batch, generator=gen).cpu().numpy().mean(0)  # [Na, A]
    exp_net.append(np.sum(acts, 0)[:2])
    pol_net.append(chunk[:, :2].sum(0))
e, p = np.array(exp_net), np.array(pol_net)
for ax, name in enumerate("xy"):
    resid = e[:, ax] - p[:, ax]
    r2 = 1 - np.sum(resid**2) / np.sum((e[:, ax] - e[:, ax].mean()) ** 2)
    corr = np.corrcoef(e[:, ax], p[:, ax])[0, 1]
    print(f"{name}: expert net std {e[:, ax].std():.3f}, policy mean abs error {np.abs(resid).mean():.3f}, R^2 {r2:.2f}, corr {corr:.2f}")
