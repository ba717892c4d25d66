import sys, numpy as np, torch
from vitas import envs
from vitas.il.policy import load_policy
from vitas.checkpoint import read_checkpoint_meta
from vitas.il.evaluate import rollout
ckpt, n, seed0, na = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
torch.set_num_threads(1)
meta = read_checkpoint_meta(ckpt, kind="diffusion-policy")["meta"]
pol = load_policy(ckpt, use_ema=True); pol.config.n_action_steps = na
opts = {**meta["env_options"], "render_camera": False}
env = envs.make("stack", **opts); gen = torch.Generator().manual_seed(seed0)
k = 0
for i in range(n):
    r = rollout(env, pol, seed0 + i, opts["max_episode_steps"], None, gen); k += r["success"]
print("Na", na, "successes", k, "/", n)
