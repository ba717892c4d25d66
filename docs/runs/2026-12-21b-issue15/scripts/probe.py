"""Linear probe: do the policy's vision features encode cube A/B positions? ridge on eps 0-39, test 40-49."""
import sys, numpy as np, torch, zarr
from vitas.il.policy import load_policy
torch.set_num_threads(1)
ckpt, demos, sdemos = sys.argv[1], sys.argv[2], sys.argv[3]
pol = load_policy(ckpt, use_ema=True)
z = zarr.open_group(demos, mode="r"); d = z["data"]; ends = z["meta/episode_ends"][:]
zs = zarr.open_group(sdemos, mode="r"); P = zs["data/proprio"][:]
assert len(P) == d["rgb"].shape[0], (len(P), d["rgb"].shape[0])
keys = pol.obs_keys; N = len(P)
feats = {"v": [], "t": [], "all": []}
with torch.no_grad():
    for i in range(0, N, 256):
        sl = slice(i, min(N, i + 256))
        obs = {k: torch.from_numpy(d[k][sl])[:, None].repeat_interleave(2, 1) for k in keys}
        o = pol._prepare_obs(obs)
        v, t = pol.method.embed(o)
        feats["v"].append(v.numpy()); feats["t"].append(t.numpy() if t is not None else v.numpy()[:, :0])
        feats["all"].append(pol.method.encode(o).numpy())
ep = np.searchsorted(ends, np.arange(N), side="right")
tr, te = ep < 40, ep >= 40
Y = np.concatenate([P[:, 9:11], P[:, 16:18]], 1)  # cube A xy, cube B xy (m)
for name, F in feats.items():
    F = np.concatenate(F); F = np.concatenate([F, np.ones((N, 1))], 1)
    lam = 1e-2 * np.eye(F.shape[1])
    W = np.linalg.solve(F[tr].T @ F[tr] + lam, F[tr].T @ Y[tr])
    for part, m in (("train", tr), ("test", te)):
        err = np.abs(F[m] @ W - Y[m]).mean(0) * 100
        print(f"{name:4s} dim {F.shape[1]-1:4d} {part}: mean abs err cm  A_x {err[0]:.2f} A_y {err[1]:.2f}  B_x {err[2]:.2f} B_y {err[3]:.2f}")
print("baseline (predict train mean) cm:", (np.abs(Y[te] - Y[tr].mean(0)).mean(0) * 100).round(2))
