"""Perception ceiling with a spatial-softmax head: can the DP-ViTaS vision trunk locate the cubes
to < 1 cm when its feature map is read out as keypoints (Levine et al. 2016; robomimic / DP's
ResNet pooling) instead of flatten + Linear?

Same data, split, optimiser and budget as ../../2026-12-21b-issue15/scripts/ceiling.py: a fresh
copy of the checkpoint's vision trunk + a head, trained to regress cube A / B table xy (cm, from
the state demos' object poses) on the frames of episodes 0-39, scored on 40-49 (mean abs error).
Heads: "flat" = the encoder's own flatten -> Linear -> LayerNorm (+ Linear to 4), "ssm" = a
spatial softmax over the trunk's conv map (expected x, y per channel, learned temperature)
-> Linear to 4.

  python ceiling_ssm.py CKPT DEMOS STATE_DEMOS STEPS HEAD [N_TRAIN_EPISODES=40] [SHIFT=0]

N_TRAIN_EPISODES: train on episodes 0..N-1 (test stays 40-49); SHIFT: DrQ random shift of the
training frames by up to SHIFT pixels (replicate padding, one shift per sample).
"""
import sys
import time

import numpy as np
import torch
import zarr

from vitas.checkpoint import read_checkpoint_meta
from vitas.il.policy import DiffusionPolicy
from vitas.nets.encoders import rgb_to_float

torch.set_num_threads(1)
torch.manual_seed(0)
np.random.seed(0)
ckpt, demos, sdemos, steps, head_kind = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
meta = read_checkpoint_meta(ckpt, kind="diffusion-policy")["meta"]
pol = DiffusionPolicy.from_config_dict(meta["policy"])
vis = pol.method.vision  # fresh weights, the architecture the policy uses
z = zarr.open_group(demos, mode="r")
ends = z["meta/episode_ends"][:]
rgb = torch.from_numpy(z["data/rgb"][:])
N = rgb.shape[0]
P = zarr.open_group(sdemos, mode="r")["data/proprio"][:]
Y = torch.from_numpy(np.concatenate([P[:, 9:11], P[:, 16:18]], 1)).float() * 100  # cm
ep = np.searchsorted(ends, np.arange(N), side="right")
n_train = int(sys.argv[6]) if len(sys.argv) > 6 else 40
shift = int(sys.argv[7]) if len(sys.argv) > 7 else 0
tr, te = np.where(ep < n_train)[0], np.where(ep >= 40)[0]
mu = Y[tr].mean(0)


class SpatialSoftmax(torch.nn.Module):
    """[B, C, H, W] -> [B, 2C]: per channel the softmax-weighted mean of the pixel coordinates."""

    def __init__(self, h, w):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
        self.register_buffer("pos", torch.stack([xs.reshape(-1), ys.reshape(-1)], 1))  # [HW, 2]
        self.log_temp = torch.nn.Parameter(torch.zeros(()))

    def forward(self, f):
        b, c, h, w = f.shape
        att = torch.softmax(f.reshape(b, c, h * w) / self.log_temp.exp(), dim=-1)
        return (att @ self.pos).reshape(b, 2 * c)


def frames(idx, augment=False):  # two identical frames, as the policy's [B, To=2] stack
    x = rgb_to_float(rgb[idx][:, None].repeat_interleave(2, 1))
    if augment and shift:
        b, _, h, w = x.shape
        xp = torch.nn.functional.pad(x, (shift,) * 4, mode="replicate")
        dx, dy = np.random.randint(0, 2 * shift + 1, (2, b))
        x = torch.stack([xp[i, :, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(b)])
    return x


with torch.no_grad():
    fmap = vis.trunk(frames(tr[:2]))
c, h, w = fmap.shape[1:]
if head_kind == "ssm":
    trunk = vis.trunk[:-2] if isinstance(vis.trunk[-1], torch.nn.ReLU) else vis.trunk  # before the 1x1 token conv + ReLU
    with torch.no_grad():
        c, h, w = trunk(frames(tr[:2])).shape[1:]
    head = torch.nn.Sequential(SpatialSoftmax(h, w), torch.nn.Linear(2 * c, 4))
    params = list(trunk.parameters()) + list(head.parameters())
    def predict(idx, augment=False):
        return head(trunk(frames(idx, augment)))
else:
    head = torch.nn.Linear(vis.head[0].out_features, 4)
    params = list(vis.parameters()) + list(head.parameters())
    def predict(idx, augment=False):
        return head(vis.head(vis.trunk(frames(idx, augment)).flatten(1)))
print(f"train episodes 0-{n_train - 1}, shift {shift}; head {head_kind}: trunk map {c}x{h}x{w}, {sum(p.numel() for p in params)} parameters", flush=True)
opt = torch.optim.Adam(params, lr=3e-4)
t0 = time.time()
for s in range(steps + 1):
    if s % 250 == 0:
        with torch.no_grad():
            err = (predict(te) + mu - Y[te]).abs().mean(0)
            trs = tr[:: max(1, len(tr) // len(te))]  # as many training frames as test frames
            tre = (predict(trs) + mu - Y[trs]).abs().mean(0)
        print(f"step {s}: test mean abs err cm A_x {err[0]:.2f} A_y {err[1]:.2f} B_x {err[2]:.2f} "
              f"B_y {err[3]:.2f} | train A_x {tre[0]:.2f} A_y {tre[1]:.2f} B_x {tre[2]:.2f} "
              f"B_y {tre[3]:.2f}  ({time.time() - t0:.0f}s)", flush=True)
    idx = tr[np.random.randint(0, len(tr), 64)]
    loss = torch.nn.functional.smooth_l1_loss(predict(idx, augment=True) + mu, Y[idx])
    opt.zero_grad()
    loss.backward()
    opt.step()
