"""probe.py with a freshly initialised (untrained) encoder of the same config and the trained normaliser."""
import sys, torch, runpy
import vitas.il.policy as P
from vitas.checkpoint import read_checkpoint_meta
orig = P.load_policy
def fresh(path, use_ema=True, device="cpu"):
    p = orig(path, use_ema=use_ema)
    q = P.DiffusionPolicy.from_config_dict(read_checkpoint_meta(path, kind="diffusion-policy")["meta"]["policy"])
    q.normalizer.load_state_dict(p.normalizer.state_dict())
    return q.eval()
P.load_policy = fresh
sys.argv = ["probe.py"] + sys.argv[1:]
runpy.run_path(__file__.replace("probe_rand.py", "probe.py"), run_name="__main__")
