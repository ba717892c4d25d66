"""Where does a DP policy fail on stack? per episode: ever grasped cube A, max lift of A, min |A-B|xy."""
import sys, numpy as np, torch
from vitas import envs
from vitas.il.policy import load_policy
from vitas.checkpoint import read_checkpoint_meta
ckpt, n, seed0 = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
torch.set_num_threads(1)
meta = read_checkpoint_meta(ckpt, kind="diffusion-policy")["meta"]
pol = load_policy(ckpt, use_ema=True)
opts = {**meta["env_options"], "render_camera": False}
env = envs.make("stack", **opts)
from vitas.il.evaluate import rollout
import vitas.il.evaluate as ev
gen = torch.Generator().manual_seed(seed0)
orig_step = env.step
rec = {}
def step(a):
    o, r, te, tr, info = orig_step(a)
    e = env.unwrapped; s = e.sim_state()
    A, B = s["objects"]["cubeA"]["pos"], s["objects"]["cubeB"]["pos"]
    rec["grasp"] = rec.get("grasp", 0) + int(e.is_grasping("cubeA"))
    rec["maxz"] = max(rec.get("maxz", -1), A[2] - rec["z0"])
    rec["minxy"] = min(rec.get("minxy", 9), float(np.linalg.norm(A[:2] - B[:2])) if A[2] - rec["z0"] > 0.03 else 9)
    rec["closes"] = rec.get("closes", 0) + int(a[6] > 0)
    return o, r, te, tr, info
env.step = step
for i in range(n):
    rec.clear()
    o, _ = env.reset(seed=seed0 + i)
    rec["z0"] = env.unwrapped.sim_state()["objects"]["cubeA"]["pos"][2]
    env.reset = (lambda f: (lambda **kw: (o, {"is_success": False})))(env.reset) if False else env.reset
    r = rollout(env, pol, seed0 + i, opts["max_episode_steps"], None, gen)
    print(seed0 + i, "success" if r["success"] else "fail   ", "steps", r["steps"], "grasp_steps", rec.get("grasp"), "close_cmds", rec.get("closes"),
          "max_lift_cm %.1f" % (100 * rec.get("maxz", 0)), "min_xy_AB_lifted_cm %.1f" % (100 * rec.get("minxy", 9)), flush=True)
