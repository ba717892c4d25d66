"""Perception ceiling: can the DP-ViTaS vision encoder's architecture locate the cubes at all?
Train a fresh copy of the checkpoint's vision encoder (+ a linear head) to regress cube A/B xy
(supervised, from the state demos' object poses) on episodes 0-39; report test error on 40-49."""
import sys, time, numpy as np, torch, zarr
from vitas.il.policy import DiffusionPolicy
from vitas.checkpoint import read_checkpoint_meta
torch.set_num_threads(1); torch.manual_seed(0)
ckpt, demos, sdemos, steps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
meta = read_checkpoint_meta(ckpt, kind="diffusion-policy")["meta"]
pol = DiffusionPolicy.from_config_dict(meta["policy"])
vis = pol.method.vision  # fresh weights, the architecture the policy uses
z = zarr.open_group(demos, mode="r"); ends = z["meta/episode_ends"][:]
rgb = torch.from_numpy(z["data/rgb"][:]); N = rgb.shape[0]
P = zarr.open_group(sdemos, mode="r")["data/proprio"][:]
Y = torch.from_numpy(np.concatenate([P[:, 9:11], P[:, 16:18]], 1)).float() * 100  # cm
ep = np.searchsorted(ends, np.arange(N), side="right"); tr = np.where(ep < 40)[0]; te = np.where(ep >= 40)[0]
mu = Y[tr].mean(0)
def x_of(idx):  # two identical frames, as the policy's [B, To=2] stack -> the encoder's input
    img = rgb[idx][:, None].repeat_interleave(2, 1)
    return pol.method.embed({"rgb": img, "tactile": torch.zeros(len(idx), 2, *pol.shapes.tactile), "proprio": torch.zeros(len(idx), 2, pol.shapes.proprio_dim)})[0]
head = torch.nn.Linear(vis.head[0].out_features if hasattr(vis, "head") else 128, 4)
opt = torch.optim.Adam(list(pol.method.parameters()) + list(head.parameters()), lr=3e-4)
t0 = time.time()
for s in range(steps + 1):
    if s % 250 == 0:
        with torch.no_grad():
            pol.eval(); err = (head(x_of(te)) + mu - Y[te]).abs().mean(0); pol.train()
        print(f"step {s}: test mean abs err cm A_x {err[0]:.2f} A_y {err[1]:.2f} B_x {err[2]:.2f} B_y {err[3]:.2f}  ({time.time()-t0:.0f}s)", flush=True)
    idx = tr[np.random.randint(0, len(tr), 64)]
    loss = torch.nn.functional.smooth_l1_loss(head(x_of(idx)) + mu, Y[idx])
    opt.zero_grad(); loss.backward(); opt.step()
