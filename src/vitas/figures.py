"""``vitas figures recon``: the paper's reconstruction figures (Sec. IV-E, "Reconstruction
visualization") made from trained run folders.

    vitas figures recon --runs RUN_VITAS RUN_M3L RUN_BLOCK_CON RUN_BLOCK_CVAE --task egg-rotate \\
        --noise 0 0.1 0.3 0.5 --out figures/recon [--frames 4] [--seed 0] [--steps-into-episode 10]

1. Runs: each RUN is a run folder (its newest PPO checkpoint, picked as ``vitas eval`` picks it)
   or a checkpoint; method and actor-critic are rebuilt from the pickle-free checkpoint
   (``vitas.rl.evaluate.load_agent``) and run in float32, eval mode. Every run must have been
   trained on ``--task`` (default: the first run's task) with the same task options (``noise``
   aside). A method must reconstruct the image: a ViTaS-family method with a CVAE, or M3L; any
   other is a ValueError naming the run.
2. Frames, the SAME for every method: column i is episode i of one environment of the task
   (the runs' options, its own noise off), ``reset(seed=S+i)`` and then K =
   ``--steps-into-episode`` steps (fewer when the episode ends first). ``--actions policy``
   (default): the FIRST run's policy drives (its Gaussian's mean, its frame stack and observation
   normaliser); ``zero``: the zero action; ``random``: uniform actions from numpy's generator
   seeded (S, 3). The raw observations are kept and each run gets the frame stack it was trained
   with, built as ``vitas.envs.wrappers.FrameStack`` builds it (the last F observations, the
   reset observation repeated before the start), so every method sees the same newest frame.
3. Noise as ``vitas.envs.wrappers.ObservationNoise`` defines it, on every stacked frame:
   rgb' = clip(round(rgb + 255 sigma e), 0, 255), tactile' = tactile + sigma * tactile_scale * e
   (the env's ``tactile_scale``; 1 when it has none); target ``image``, ``touch`` or ``both``.
   The standard-normal draws e come from numpy generators seeded (S, 1) (rgb) and (S, 2) (touch),
   the same for every level, target and method: a level scales one fixed draw.
4. Masking (panel c): the central square of side round(mask_size * H) (default 0.5: 32 x 32 px of
   a 64 x 64 frame, a quarter of the pixels) is black in every stacked rgb frame; touch is clean.
5. Reconstructions of the newest frame (RGB in [0, 1]):
   * ViTaS family: the CVAE decoder conditioned on c = concat(vision, tactile embedding) of the
     noisy / masked observation. ``--latent prior`` (default, the paper's): z ~ N(0, I) from a
     torch generator seeded S (the same z for every level and target); ``posterior``: z ~
     q(z | o, c) exactly as the CVAE's forward pass ``method.cvae(frame, c)`` draws it, eps from
     torch's RNG seeded S (the caller's RNG state is restored); ``mean``: z = the posterior mean.
     o is the observed (noisy / masked) frame in both posterior modes.
   * M3L: the output of its MAE decoder (``m3l_image_patches``), by default with NO mask
     (``--m3l-mask-ratio 0``: every token visible, deterministic: what the encoder keeps of the
     observation), else a random mask of that ratio (training: 0.95) from a torch generator
     seeded S. Its image head predicts raw pixel patches (M3L's loss has no per-patch
     normalisation), so the newest frame's channels of every 8 x 8 patch are put back in place
     and clipped to [0, 1]. M3L has no latent: it is the same in every ``--latent`` mode.
6. Outputs in OUT, per latent mode L (each panel as .png and .pdf):
   panel_a_noise_L    ground truth, then per noise level the noisy input (target both) and every
                      run's reconstruction; columns: the frames
   panel_b_targets_L  the ViTaS run (the first run of method ``vitas``, else the first
                      ViTaS-family run) at sigma = --heavy-noise on the image only, touch only, both
   panel_c_masked_L   ground truth, the masked input, every ViTaS-family run (ViTaS and the
                      ablations vitas-block-con-grad / vitas-block-cvae-grad)
   mse_vs_noise_L.png reconstruction MSE against the CLEAN newest frame vs sigma, per target
   recon_mse.md       the MSE tables (masked MSE included) and the captions; recon.json: all values
   MSE: the mean over frames, pixels and channels on the [0, 1] scale. No SSIM (scikit-image is
   not a dependency).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import tyro
from matplotlib.figure import Figure
from torch import Tensor

from vitas.config import check, check_choice, check_float, check_int, run_command
from vitas.device import pick_device
from vitas.envs import make, resolve_options, task_info
from vitas.methods.base import Method
from vitas.methods.baselines.m3l import IMAGE_PATCH, M3L
from vitas.methods.vitas import ViTaSRepresentation
from vitas.rl.agent import obs_to_torch
from vitas.rl.config import TrainConfig
from vitas.rl.evaluate import load_agent, resolve_checkpoint
from vitas.rl.ppo import ActorCritic, ObsNormalizer, clip_action

TARGETS = ("image", "touch", "both")
LATENTS = ("prior", "posterior", "mean")
ACTIONS = ("policy", "zero", "random")
LATENT_LABEL = {
    "prior": "decoded from z ~ N(0, I) (prior)",
    "posterior": "decoded from z ~ q(z | o, c) (posterior sample)",
    "mean": "decoded from z = the posterior mean",
}
TARGET_LABEL = {"image": "image only", "touch": "touch only", "both": "image + touch"}
# panel geometry in inches: a panel of R rows x C frames is (LABEL_W + C*CELL + MARGIN) x
# (TOP_H + R*CELL + MARGIN) at DPI dots per inch
CELL, LABEL_W, TOP_H, MARGIN, DPI = 1.0, 1.6, 0.6, 0.1, 100


# ---------------------------------------------------------------------------------------------
# runs
# ---------------------------------------------------------------------------------------------
@dataclass
class ReconRun:
    """One loaded run: its method (a ViTaS-family method with a CVAE, or M3L) and policy."""

    path: Path
    label: str
    method: Method
    policy: ActorCritic
    cfg: TrainConfig
    obs_norm: ObsNormalizer
    step: int

    @property
    def is_cvae(self) -> bool:
        return isinstance(self.method, ViTaSRepresentation)


def load_run(path: str | Path, device: torch.device) -> ReconRun:
    """The newest checkpoint of a run folder (or a checkpoint), rebuilt in float32 eval mode.

    A method without a reconstruction (neither a ViTaS CVAE nor M3L) is a ValueError."""
    base = resolve_checkpoint(path)
    method, policy, cfg, meta = load_agent(base, device)
    name = meta["method"]
    cvae = isinstance(method, ViTaSRepresentation) and method.cvae is not None
    if not (cvae or isinstance(method, M3L)):
        raise ValueError(
            f"run {path} (method {name!r}) has no reconstruction: the figures need a ViTaS-family "
            "method with a CVAE (not vitas-no-cvae / cnn) or M3L"
        )
    method.set_compute_dtype(None)
    method.eval()
    policy.eval()
    step = int(meta["counters"]["global_step"])
    return ReconRun(Path(path), name, method, policy, cfg, meta["_obs_normalizer"], step)


def _label_runs(runs: list[ReconRun]) -> None:
    """Method names as labels; a repeated name gets its folder name (then its position)."""
    names = [r.label for r in runs]
    for r in runs:
        if names.count(r.label) > 1:
            r.label = f"{r.label} ({r.path.name})"
    labels = [r.label for r in runs]
    for i, r in enumerate(runs):
        if labels.count(r.label) > 1:
            r.label = f"{r.label} #{i + 1}"


def _task_options(task: str, runs: list[ReconRun]) -> dict[str, Any]:
    """The task options every run was trained with (noise aside); ValueError on a mismatch."""
    common: dict[str, Any] | None = None
    for r in runs:
        if r.cfg.task != task:
            raise ValueError(f"run {r.path} was trained on task {r.cfg.task!r}, not {task!r}")
        opts = {k: v for k, v in resolve_options(task, **r.cfg.env_kwargs).items() if k != "noise"}
        if common is None:
            common = opts
        elif opts != common:
            diff = sorted(k for k in set(opts) | set(common) if opts.get(k) != common.get(k))
            raise ValueError(
                f"run {r.path} has other task options than run {runs[0].path} ({diff}); "
                "the figures need the same frames for every run"
            )
    assert common is not None
    if "noise" in resolve_options(task):
        common["noise"] = 0.0  # clean frames: the figures add their own noise
    return common


# ---------------------------------------------------------------------------------------------
# frames, noise, mask
# ---------------------------------------------------------------------------------------------
@dataclass
class Frames:
    """Raw observations of the figure's frames: ``obs[key]`` is [N, T, ...], the T newest steps
    of episode i (oldest first; the reset observation repeated before the start)."""

    obs: dict[str, np.ndarray]
    seeds: list[int]
    steps: list[int]  # steps taken in each episode (K, or fewer when it ended)
    tactile_scale: float

    def stacked(self, frame_stack: int, obs: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """A batch of frame stacks [N, F, ...] (of ``obs``, a noisy / masked copy, if given)."""
        src = self.obs if obs is None else obs
        t = next(iter(src.values())).shape[1]
        if frame_stack > t:
            raise ValueError(f"frame stack {frame_stack} is longer than the {t} frames kept")
        return {k: v[:, t - frame_stack:] for k, v in src.items()}

    @property
    def clean_frame(self) -> np.ndarray:
        """The ground truth: the clean newest rgb frame, float [N, H, W, 3] in [0, 1]."""
        return self.obs["rgb"][:, -1].astype(np.float32) / 255.0


def _window(seq: list[dict[str, np.ndarray]], n: int) -> dict[str, np.ndarray]:
    """The FrameStack of the last ``n`` observations of ``seq`` (reset padding): {key: [n, ...]}."""
    padded = [seq[0]] * max(0, n - len(seq)) + seq[-n:]
    return {k: np.stack([o[k] for o in padded]) for k in seq[0]}


@torch.no_grad()
def _policy_action(run: ReconRun, seq: list[dict[str, np.ndarray]], device: torch.device) -> np.ndarray:
    obs = {k: v[None] for k, v in _window(seq, run.cfg.frame_stack).items()}
    feats = run.method.encode(obs_to_torch(run.obs_norm(obs), device))
    return clip_action(run.policy.dist(feats).mean.cpu().numpy())[0]


def collect_frames(
    task: str, options: dict[str, Any], n_frames: int, seed: int, steps: int, history: int,
    actions: str = "zero", driver: ReconRun | None = None, device: torch.device | None = None,
) -> Frames:
    """Episode i = ``reset(seed=seed+i)`` + ``steps`` steps of ``actions`` (see module doc); keeps
    the last ``history`` raw observations of each. ``driver``: the run whose policy acts."""
    check_choice("actions", actions, ACTIONS)
    if actions == "policy" and driver is None:
        raise ValueError("actions='policy' needs a driver run")
    env = make(task, **options)
    rng = np.random.default_rng([seed, 3])
    episodes, taken = [], []
    try:
        try:
            scale = float(env.get_wrapper_attr("tactile_scale"))
        except AttributeError:
            scale = 1.0
        shape = env.action_space.shape
        for i in range(n_frames):
            obs, _ = env.reset(seed=seed + i)
            seq = [{k: np.array(v) for k, v in obs.items()}]  # copies, as FrameStack keeps them
            while len(seq) <= steps:
                if actions == "policy":
                    assert driver is not None
                    a = _policy_action(driver, seq, device or torch.device("cpu"))
                elif actions == "random":
                    a = rng.uniform(-1.0, 1.0, shape).astype(np.float32)
                else:
                    a = np.zeros(shape, np.float32)
                obs, _, term, trunc, _ = env.step(a)
                seq.append({k: np.array(v) for k, v in obs.items()})
                if term or trunc:
                    break
            episodes.append(_window(seq, history))
            taken.append(len(seq) - 1)
    finally:
        env.close()
    stacked = {k: np.stack([e[k] for e in episodes]) for k in episodes[0]}
    return Frames(stacked, [seed + i for i in range(n_frames)], taken, scale)


def add_noise(
    obs: dict[str, np.ndarray], level: float, target: str, seed: int, tactile_scale: float = 1.0,
) -> dict[str, np.ndarray]:
    """A copy of ``obs`` with ObservationNoise's Gaussian noise of ``level`` on ``target``
    ("image", "touch" or "both"); the draws are fixed by ``seed`` (see module doc)."""
    level = check_float("noise level", level, lo=0.0)
    check_choice("noise target", target, TARGETS)
    out = dict(obs)
    if level == 0.0:
        return out
    if target in ("image", "both"):
        e = np.random.default_rng([seed, 1]).standard_normal(obs["rgb"].shape, dtype=np.float32)
        rgb = obs["rgb"].astype(np.float32) + e * np.float32(level * 255.0)
        out["rgb"] = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    if target in ("touch", "both"):
        tac = obs["tactile"]
        e = np.random.default_rng([seed, 2]).standard_normal(tac.shape, dtype=np.float32)
        out["tactile"] = (tac + e * np.float32(level * tactile_scale)).astype(np.float32)
    return out


def mask_box(height: int, width: int, size: float) -> tuple[int, int, int, int]:
    """(top, left, box height, box width) of the central square-ish box of side ``size`` x H."""
    size = check_float("mask_size", size, lo=0.0, hi=1.0, lo_open=True)
    bh, bw = max(1, round(size * height)), max(1, round(size * width))
    return (height - bh) // 2, (width - bw) // 2, bh, bw


def mask_center(obs: dict[str, np.ndarray], size: float) -> dict[str, np.ndarray]:
    """A copy of ``obs`` with the central box (``mask_box``) of every rgb frame black."""
    h, w = obs["rgb"].shape[-3:-1]
    top, left, bh, bw = mask_box(h, w, size)
    rgb = obs["rgb"].copy()
    rgb[..., top:top + bh, left:left + bw, :] = 0
    return {**obs, "rgb": rgb}


# ---------------------------------------------------------------------------------------------
# reconstructions
# ---------------------------------------------------------------------------------------------
@torch.no_grad()
def cvae_reconstruct(method: ViTaSRepresentation, obs: dict[str, Tensor], latent: str, seed: int) -> Tensor:
    """The CVAE's reconstruction of the newest frame [B, 3, H, W] in ``latent`` mode (module doc)."""
    check_choice("latent", latent, LATENTS)
    if method.cvae is None:
        raise ValueError("this representation has no CVAE (use_cvae=False)")
    dev = next(method.parameters()).device
    if latent == "prior":
        return method.reconstruct(obs, from_prior=True, generator=torch.Generator(dev).manual_seed(seed))
    if latent == "posterior":
        devices = [] if dev.type == "cpu" else [dev.index or 0]
        kind = "cuda" if dev.type == "cpu" else dev.type
        with torch.random.fork_rng(devices=devices, device_type=kind):
            torch.manual_seed(seed)
            return method.reconstruct(obs, from_prior=False)
    v, t = method.embed(obs)
    c = v if t is None else torch.cat([v, t], dim=1)
    cond = method.cvae.projector(c)
    mu, _ = method.cvae.encode(method.current_frame(obs), cond)
    return method.cvae.decode(mu, cond)


def _m3l_visible(method: M3L, b: int, ratio: float, generator: torch.Generator | None,
                 device: torch.device) -> Tensor:
    """``M3L.sample_visible`` for mask ``ratio`` (its proportional split) drawn from ``generator``
    (None: torch's global RNG, then it is M3L's own draw when ratio is its training ratio)."""
    n_mask = int(ratio * method.n_tokens)
    n_mask_img = int(n_mask * method.n_img / method.n_tokens)
    vi = method.n_img - n_mask_img
    vt = method.n_tac - (n_mask - n_mask_img) // method.pads
    idx = [torch.rand(b, method.n_img, generator=generator, device=device).argsort(dim=1)[:, :vi]]
    for p in range(method.pads):
        start = method.n_img + p * method.n_tac
        r = torch.rand(b, method.n_tac, generator=generator, device=device)
        idx.append(r.argsort(dim=1)[:, :vt] + start)
    return torch.cat(idx, dim=1)


@torch.no_grad()
def m3l_image_patches(method: M3L, obs: dict[str, Tensor], mask_ratio: float = 0.0,
                      generator: torch.Generator | None = None) -> Tensor:
    """M3L's MAE decoder output for the image tokens: raw pixel patches [B, N_img, 8*8*3F] (the
    layout of ``m3l.patchify(rgb_stack(rgb), 8)``). ``mask_ratio`` 0: every token visible;
    otherwise a random mask of that ratio as in ``M3L.mae_losses``."""
    ratio = check_float("m3l_mask_ratio", mask_ratio, lo=0.0, hi=1.0, hi_open=True)
    tok, _, _ = method.tokens(obs)
    b, n, d = tok.shape
    if ratio > 0:
        vis = _m3l_visible(method, b, ratio, generator, tok.device)
    else:
        vis = torch.arange(n, device=tok.device).expand(b, n)
    enc = method.encoder(tok.gather(1, vis[..., None].expand(-1, -1, d)))
    dd = method.size.dec_dim
    dec_in = torch.scatter(method.mask_token.expand(b, n, dd), 1,
                           vis[..., None].expand(-1, -1, dd), method.enc_to_dec(enc))
    dec_in = dec_in + method.dec_pos + method.dec_modality(method.modality_ids)[None]
    return method.to_pixels(method.decoder(dec_in)[:, : method.n_img])


def unpatchify(patches: Tensor, p: int, channels: int, height: int, width: int) -> Tensor:
    """The inverse of ``vitas.methods.baselines.m3l.patchify``: [N, (H/p)(W/p), p*p*C] ->
    [N, C, H, W]."""
    n = patches.shape[0]
    x = patches.reshape(n, height // p, width // p, p, p, channels).permute(0, 5, 1, 3, 2, 4)
    return x.reshape(n, channels, height, width)


def m3l_newest_frame(patches: Tensor, frames: int, height: int, width: int) -> Tensor:
    """Image patches of F stacked frames -> the newest frame [N, 3, H, W], clipped to [0, 1]
    (channel f*3 + c of the stack is colour c of frame f, newest last)."""
    img = unpatchify(patches, IMAGE_PATCH, 3 * frames, height, width)
    return img[:, 3 * (frames - 1):].clamp(0.0, 1.0)


def reconstruct(run: ReconRun, obs: dict[str, np.ndarray], latent: str, seed: int,
                m3l_mask_ratio: float = 0.0) -> np.ndarray:
    """The run's reconstruction of the newest frame of a batch of raw frame stacks ``obs``
    ({key: [N, F, ...]}), float [N, H, W, 3] in [0, 1]."""
    dev = next(run.method.parameters()).device
    obs_t = obs_to_torch(run.obs_norm(obs), dev)
    if isinstance(run.method, M3L):
        ratio = check_float("m3l_mask_ratio", m3l_mask_ratio, lo=0.0, hi=1.0, hi_open=True)
        gen = torch.Generator(dev).manual_seed(seed) if ratio > 0 else None
        patches = m3l_image_patches(run.method, obs_t, ratio, gen)
        assert run.method.spec.rgb is not None
        f, h, w, _ = run.method.spec.rgb
        img = m3l_newest_frame(patches, f, h, w)
    else:
        img = cvae_reconstruct(run.method, obs_t, latent, seed).clamp(0.0, 1.0)  # type: ignore[arg-type]
    return img.permute(0, 2, 3, 1).float().cpu().numpy()


# ---------------------------------------------------------------------------------------------
# figures and tables
# ---------------------------------------------------------------------------------------------
def panel_size_px(rows: int, cols: int) -> tuple[int, int]:
    """(height, width) in pixels of a panel's PNG with ``rows`` x ``cols`` images."""
    return (round((TOP_H + rows * CELL + MARGIN) * DPI), round((LABEL_W + cols * CELL + MARGIN) * DPI))


def frame_strip(imgs: np.ndarray) -> np.ndarray:
    """Images [N, H, W, 3] side by side, W // 16 (>= 1) white pixels apart: [H, N*W + gaps, 3]."""
    n, h, w, _ = imgs.shape
    gap = max(1, w // 16)
    strip = np.ones((h, n * w + (n - 1) * gap, 3), np.float32)
    for i in range(n):
        strip[:, i * (w + gap): i * (w + gap) + w] = np.clip(imgs[i], 0.0, 1.0)
    return strip


def grid_figure(rows: list[tuple[str, np.ndarray]], col_titles: list[str], title: str) -> Figure:
    """A panel: one axes per (label, images [N, H, W, 3] in [0, 1]) row, its N images side by
    side (``frame_strip``; one axes per row keeps big panels cheap to draw)."""
    n_rows, n_cols = len(rows), len(col_titles)
    w, h = LABEL_W + n_cols * CELL + MARGIN, TOP_H + n_rows * CELL + MARGIN
    fig = Figure(figsize=(w, h), dpi=DPI)
    fig.subplots_adjust(left=LABEL_W / w, right=1 - MARGIN / w, top=1 - TOP_H / h,
                        bottom=MARGIN / h, hspace=0.04)
    axes = fig.subplots(n_rows, 1, squeeze=False)[:, 0]
    for r, (label, imgs) in enumerate(rows):
        ax = axes[r]
        ax.imshow(frame_strip(imgs), vmin=0.0, vmax=1.0, interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=7)
    fw = rows[0][1].shape[2]
    for c, text in enumerate(col_titles):  # above the first row, centred on each frame
        x = c * (fw + max(1, fw // 16)) + fw / 2
        axes[0].text(x, -1.0, text, ha="center", va="bottom", fontsize=7)
    fig.suptitle(title, fontsize=8, y=1 - 0.04 / h, va="top")  # a fixed 0.04 in from the top
    return fig


def mse_figure(mse: dict[tuple, float], labels: list[str], levels: list[float], latent: str) -> Figure:
    """Reconstruction MSE vs noise level, one subplot per noise target, one line per run."""
    fig = Figure(figsize=(10.0, 3.4), dpi=DPI)
    axes = fig.subplots(1, len(TARGETS), sharey=True)
    for ax, target in zip(axes, TARGETS, strict=True):
        for label in labels:
            ax.plot(levels, [mse[(label, latent, target, lv)] for lv in levels], marker="o",
                    label=label)
        ax.set_title(f"noise on {TARGET_LABEL[target]}", fontsize=9)
        ax.set_xlabel("noise level sigma")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("MSE vs clean frame")
    axes[-1].legend(fontsize=7)
    fig.suptitle(f"Reconstruction MSE, CVAE {LATENT_LABEL[latent]}", fontsize=9)
    fig.tight_layout()
    return fig


@dataclass
class ReconFigures:
    """The reconstructions (``compute_reconstructions``) and what ``write_figures`` made.
    ``recons`` / ``mse`` keys: (run label, latent, target, level) for the noisy observations,
    (run label, latent, "masked", mask_size) for the masked images."""

    runs: list[ReconRun]
    frames: Frames
    settings: dict[str, Any]
    noisy: dict[tuple[str, float], dict[str, np.ndarray]] = field(default_factory=dict)
    masked: dict[str, np.ndarray] = field(default_factory=dict)
    recons: dict[tuple, np.ndarray] = field(default_factory=dict)
    mse: dict[tuple, float] = field(default_factory=dict)
    out: Path | None = None
    figures: dict[str, Figure] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)


def compute_reconstructions(
    runs: list[str | Path], task: str | None = None, noise: tuple[float, ...] = (0.0, 0.1, 0.3, 0.5),
    frames: int = 4, seed: int = 0, steps_into_episode: int = 10, actions: str = "policy",
    latent: tuple[str, ...] = ("prior",), heavy_noise: float = 0.5, mask_size: float = 0.5,
    m3l_mask_ratio: float = 0.0, device: str = "cpu",
) -> ReconFigures:
    """Load the runs, collect the frames, add the noise / mask, reconstruct (module doc)."""
    check(len(runs) > 0, "runs", runs, "one or more run folders")
    check(len(noise) > 0, "noise", noise, "one or more noise levels")
    levels = sorted({check_float("noise level", lv, lo=0.0) for lv in noise})
    heavy = check_float("heavy_noise", heavy_noise, lo=0.0)
    check_int("frames", frames, lo=1)
    check_int("steps_into_episode", steps_into_episode, lo=0)
    check_int("seed", seed, lo=0)
    check_choice("actions", actions, ACTIONS)
    latents = [check_choice("latent", lt, LATENTS) for lt in dict.fromkeys(latent)]
    check(len(latents) > 0, "latent", latent, " | ".join(LATENTS))
    check_float("mask_size", mask_size, lo=0.0, hi=1.0, lo_open=True)
    check_float("m3l_mask_ratio", m3l_mask_ratio, lo=0.0, hi=1.0, hi_open=True)
    if task is not None:
        task_info(task)  # an unknown task fails here, before anything loads
    dev = pick_device(device)
    loaded = [load_run(p, dev) for p in runs]
    _label_runs(loaded)
    task = task or loaded[0].cfg.task
    options = _task_options(task, loaded)
    history = max(r.cfg.frame_stack for r in loaded)
    fr = collect_frames(task, options, frames, seed, steps_into_episode, history, actions,
                        loaded[0], dev)
    h, w = fr.obs["rgb"].shape[2:4]
    for r in loaded:
        want = (r.cfg.frame_stack, h, w, 3)
        if r.method.spec.rgb is not None and tuple(r.method.spec.rgb) != want:
            raise ValueError(f"run {r.path} expects rgb {r.method.spec.rgb}, the task gives {want}")
    settings = {"task": task, "noise": levels, "heavy_noise": heavy, "frames": frames,
                "seed": seed, "steps_into_episode": steps_into_episode, "steps": fr.steps,
                "actions": actions, "latent": latents, "mask_size": mask_size,
                "mask": list(mask_box(h, w, mask_size)), "m3l_mask_ratio": m3l_mask_ratio,
                "runs": [{"label": r.label, "path": str(r.path), "step": r.step} for r in loaded]}
    res = ReconFigures(loaded, fr, settings)
    res.noisy = {(t, lv): add_noise(fr.obs, lv, t, seed, fr.tactile_scale)
                 for t in TARGETS for lv in sorted({*levels, heavy})}
    res.masked = mask_center(fr.obs, mask_size)
    gt = fr.clean_frame
    for r in loaded:
        cases = [((t, lv), obs) for (t, lv), obs in res.noisy.items()]
        cases += [(("masked", mask_size), res.masked)] if r.is_cvae else []
        for lt in latents:
            for key, obs in cases:
                img = reconstruct(r, fr.stacked(r.cfg.frame_stack, obs), lt, seed, m3l_mask_ratio)
                res.recons[(r.label, lt, *key)] = img
                res.mse[(r.label, lt, *key)] = float(np.mean((img - gt) ** 2))
    return res


def _save(res: ReconFigures, name: str, fig: Figure, pdf: bool = True) -> None:
    assert res.out is not None
    res.figures[name] = fig
    for ext in ("png", "pdf") if pdf else ("png",):
        path = res.out / f"{name}.{ext}"
        fig.savefig(path, dpi=DPI)
        res.files.append(path)


def _table(res: ReconFigures, mask: str) -> list[str]:
    levels, latents = res.settings["noise"], res.settings["latent"]
    lines: list[str] = []
    for latent in latents:
        lines += [f"### Reconstruction MSE, CVAE {LATENT_LABEL[latent]}", "",
                  "| run | noise on | " + " | ".join(f"sigma={lv:g}" for lv in levels) + " |",
                  "| --- | --- |" + " --- |" * len(levels)]
        for r in res.runs:
            for target in TARGETS:
                vals = " | ".join(f"{res.mse[(r.label, latent, target, lv)]:.4f}" for lv in levels)
                lines.append(f"| {r.label} | {TARGET_LABEL[target]} | {vals} |")
        lines.append("")
    cvae = [r.label for r in res.runs if r.is_cvae]
    if cvae:
        size = res.settings["mask_size"]
        lines += [f"### Reconstruction MSE of the masked images ({mask})", "",
                  "| run | " + " | ".join(latents) + " |", "| --- |" + " --- |" * len(latents)]
        for label in cvae:
            vals = " | ".join(f"{res.mse[(label, lt, 'masked', size)]:.4f}" for lt in latents)
            lines.append(f"| {label} | {vals} |")
        lines.append("")
    return lines


def write_figures(res: ReconFigures, out: str | Path) -> ReconFigures:
    """Draw and write the panels, the MSE plots, recon_mse.md and recon.json into ``out``."""
    st, fr, runs = res.settings, res.frames, res.runs
    levels, heavy, size = st["noise"], st["heavy_noise"], st["mask_size"]
    res.out = Path(out)
    res.out.mkdir(parents=True, exist_ok=True)
    gt, labels = fr.clean_frame, [r.label for r in runs]
    cvae_runs = [r for r in runs if r.is_cvae]
    vitas_run = next((r for r in cvae_runs if r.label == "vitas"), (cvae_runs or [None])[0])
    if vitas_run is None:
        print("vitas figures: no ViTaS-family run: panels (b) and (c) skipped", file=sys.stderr)
    cols = [f"seed {s}, t={k}" for s, k in zip(fr.seeds, fr.steps, strict=True)]
    _, _, bh, bw = st["mask"]
    h, w = gt.shape[1:3]
    mask_text = f"central {bh} x {bw} px of {h} x {w} black (mask_size {size:g})"
    m3l_text = ("no mask (every token visible)" if st["m3l_mask_ratio"] == 0
                else f"a random mask of ratio {st['m3l_mask_ratio']:g} (seed {st['seed']})")
    rgb = lambda obs: obs["rgb"][:, -1] / 255.0  # the newest rgb frame in [0, 1]
    captions = []
    for lt in st["latent"]:
        rows: list[tuple[str, np.ndarray]] = [("ground truth", gt)]
        for lv in levels:
            rows.append((f"input\nsigma={lv:g}", rgb(res.noisy[("both", lv)])))
            rows += [(f"{r.label}\nsigma={lv:g}", res.recons[(r.label, lt, "both", lv)]) for r in runs]
        _save(res, f"panel_a_noise_{lt}",
              grid_figure(rows, cols, f"(a) noise on image + touch\nCVAE {LATENT_LABEL[lt]}"))
        captions.append(
            f"- `panel_a_noise_{lt}`: ground truth, then for each noise level "
            f"{', '.join(f'{lv:g}' for lv in levels)} (on image and touch) the noisy image input "
            f"and the reconstructions of {', '.join(labels)}; CVAE reconstructions "
            f"{LATENT_LABEL[lt]}; M3L: its MAE decoder output, {m3l_text}."
        )
        if vitas_run is not None:
            rows = [("ground truth", gt)]
            for t in TARGETS:
                rows.append((f"input\n{TARGET_LABEL[t]}", rgb(res.noisy[(t, heavy)])))
                rows.append((f"{vitas_run.label}\n{TARGET_LABEL[t]}",
                             res.recons[(vitas_run.label, lt, t, heavy)]))
            _save(res, f"panel_b_targets_{lt}", grid_figure(
                rows, cols, f"(b) {vitas_run.label}, noise {heavy:g}\nCVAE {LATENT_LABEL[lt]}"))
            captions.append(
                f"- `panel_b_targets_{lt}`: {vitas_run.label} with noise {heavy:g} on the image "
                "only, the touch only and both (each: the rgb input, then the reconstruction)."
            )
            rows = [("ground truth", gt), ("masked input", rgb(res.masked))]
            rows += [(r.label, res.recons[(r.label, lt, "masked", size)]) for r in cvae_runs]
            _save(res, f"panel_c_masked_{lt}", grid_figure(
                rows, cols, f"(c) masked image ({bh}x{bw} px)\nCVAE {LATENT_LABEL[lt]}"))
            captions.append(
                f"- `panel_c_masked_{lt}`: image {mask_text} in every stacked frame, touch clean; "
                f"reconstructions of {', '.join(r.label for r in cvae_runs)}."
            )
        _save(res, f"mse_vs_noise_{lt}", mse_figure(res.mse, labels, levels, lt), pdf=False)
    act = {"policy": f"the deterministic policy of {labels[0]}", "zero": "zero actions",
           "random": f"uniform random actions (seed {st['seed']})"}[st["actions"]]
    header = [
        "# Reconstruction figures (`vitas figures recon`)", "",
        f"Task {st['task']}; frames: episodes with seeds {fr.seeds[0]}..{fr.seeds[-1]}, after "
        f"{st['steps_into_episode']} steps of {act} (steps taken: {fr.steps}); noise draws "
        f"seeded {st['seed']}; masked: {mask_text}. Runs: "
        + ", ".join(f"{r.label} = {r.path} (step {r.step})" for r in runs) + ".",
        ("MSE against the clean newest frame, mean over frames, pixels and channels ([0, 1] "
         "scale)."), "", "## Figures", "", *captions, "", "## Tables", "",
    ]
    md, js = res.out / "recon_mse.md", res.out / "recon.json"
    md.write_text("\n".join(header + _table(res, mask_text)))
    rec = [{"run": k[0], "latent": k[1], "target": k[2], "level": k[3], "mse": v}
           for k, v in res.mse.items()]
    js.write_text(json.dumps({"settings": st, "mse": rec}, indent=1))
    res.files += [md, js]
    return res


def make_recon_figures(runs: list[str | Path], out: str | Path, **options: Any) -> ReconFigures:
    """``compute_reconstructions(runs, **options)`` then ``write_figures(..., out)``."""
    return write_figures(compute_reconstructions(runs, **options), out)


@dataclass
class ReconArgs:
    """The paper's reconstruction figures from run checkpoints (the vitas.figures module)."""

    runs: tuple[str, ...]
    """run folders or checkpoints (the first one drives the frames with --actions policy)"""
    out: str
    """output folder (created; files in it are overwritten)"""
    task: str | None = None
    """task of the frames (default: the first run's); every run must be trained on it"""
    noise: tuple[float, ...] = (0.0, 0.1, 0.3, 0.5)
    """observation noise levels (sigma on the [0, 1] image scale, x tactile_scale on touch)"""
    frames: int = 4
    """number of frames (columns): episodes with seeds SEED, SEED+1, ..."""
    seed: int = 0
    """episode, noise, prior-latent and mask seed"""
    steps_into_episode: int = 10
    """steps taken after each reset before the frame is shown"""
    actions: Literal["policy", "zero", "random"] = "policy"
    """what acts during those steps: the first run's deterministic policy, zeros, or uniform"""
    latent: tuple[Literal["prior", "posterior", "mean"], ...] = ("prior",)
    """CVAE latent: prior z ~ N(0, I) (the paper's), posterior sample, posterior mean"""
    heavy_noise: float = 0.5
    """noise level of panel (b) (image only / touch only / both)"""
    mask_size: float = 0.5
    """side of the central black square of panel (c), as a fraction of the frame side"""
    m3l_mask_ratio: float = 0.0
    """M3L's token mask ratio for its reconstruction (0: none; its training ratio is 0.95)"""
    device: str = "cpu"
    """torch device: cpu, auto, cuda, cuda:N, mps"""


def main(argv: list[str] | None = None) -> int:
    """``vitas figures recon ...``; the exit code (``vitas.config.run_command``)."""
    argv = list(sys.argv[1:] if argv is None else argv)

    def body() -> int:
        args = tyro.extras.subcommand_cli_from_dict(
            {"recon": ReconArgs}, prog="vitas figures", args=argv,
            description="figures of the paper made from checkpoints (recon: reconstructions)",
        )
        opts = {k: v for k, v in vars(args).items() if k not in ("runs", "out")}
        res = make_recon_figures(list(args.runs), args.out, **opts)
        print(json.dumps({"out": str(res.out), "files": [str(f) for f in res.files]}))
        return 0

    return run_command("vitas figures", body)


if __name__ == "__main__":
    raise SystemExit(main())
