import sys, numpy as np, torch
from vitas import envs
from vitas.il.policy import load_policy
from vitas.checkpoint import read_checkpoint_meta
from vitas.il.evaluate import rollout
ckpt, seed = sys.argv[1], int(sys.argv[2])
torch.set_num_threads(1)
meta = read_checkpoint_meta(ckpt, kind="diffusion-policy")["meta"]
pol = load_policy(ckpt, use_ema=True)
opts = {**meta["env_options"], "render_camera": False}
env = envs.make("stack", **opts)
orig = env.step; t = [0]
def step(a):
    o, r, te, tr, info = orig(a)
    s = env.unwrapped.sim_state(); A, B = s["objects"]["cubeA"]["pos"], s["objects"]["cubeB"]["pos"]; eef = s["eef_pos"][0]
    if t[0] % 4 == 0 or t[0] > 60:
        print(t[0], "a", np.round(a, 2), "A-B z %.3f xy %.3f" % (A[2] - B[2], np.linalg.norm(A[:2] - B[:2])), "eef-A z %.3f" % (eef[2]-A[2]), "grasp", int(env.unwrapped.is_grasping("cubeA")), "succ", info["is_success"])
    t[0] += 1
    return o, r, te, tr, info
env.step = step
rollout(env, pol, seed, 160, None, torch.Generator().manual_seed(seed))
