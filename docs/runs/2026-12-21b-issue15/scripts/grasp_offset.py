"""Where does an image policy close the gripper? eef - cube A (cm) at its first close command,
per episode (demos: -0.2 / 0.0 / +0.5 cm with a spread of 0.1-0.3 cm)."""
import sys, numpy as np, torch
from vitas import envs
from vitas.il.policy import load_policy
from vitas.il.evaluate import rollout
from vitas.il.collect import EXTRA_CAMERAS, CameraRig
from vitas.checkpoint import read_checkpoint_meta
ckpt, n, seed0 = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
eta = float(sys.argv[4]) if len(sys.argv) > 4 else None
torch.set_num_threads(1)
meta = read_checkpoint_meta(ckpt, kind="diffusion-policy")["meta"]
pol = load_policy(ckpt, use_ema=True)
if eta is not None:
    pol.config.ddim_eta = eta
env = envs.make("stack", **meta["env_options"])
orig_step, rec = env.step, {}
def step(a):
    if a[6] > 0 and "off" not in rec:
        s = env.unwrapped.sim_state()
        rec["off"] = (np.asarray(s["eef_pos"]) - s["objects"]["cubeA"]["pos"]) * 100
    return orig_step(a)
env.step = step
gen = torch.Generator().manual_seed(seed0)
extra = {k: EXTRA_CAMERAS[k] for k in pol.obs_keys if k in EXTRA_CAMERAS}  # e.g. the wrist camera
rig = CameraRig(env, extra, pol.shapes.image_size) if extra else None
offs = []
for i in range(n):
    rec.clear()
    r = rollout(env, pol, seed0 + i, meta["env_options"]["max_episode_steps"], rig, gen)
    off = rec.get("off", np.full(3, np.nan)); offs.append(off)
    print(seed0 + i, "success" if r["success"] else "fail", "eef-A at first close cm", np.round(off, 1), flush=True)
offs = np.array(offs); print("mean |offset| cm (x, y, z):", np.round(np.nanmean(np.abs(offs), 0), 2))
