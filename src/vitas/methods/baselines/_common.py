"""Building blocks shared by the baseline methods (Table I of the paper).

- ``build_config``: option validation (unknown option -> ValueError listing the valid ones).
- ``Transformer`` / ``Block``: pre-LN ViT-style transformer on ``F.scaled_dot_product_attention``.
- ``sincos_2d``: fixed 2-D sine-cosine position encoding (MAE / M3L).
- ``EarlyCNN``: the conv tokeniser of M3L (image: 3 stride-2 convs -> (H/8)x(W/8) tokens;
  tactile pad: 2 stride-2 convs + one stride-1 -> (Ht/4)x(Wt/4) tokens).
- ``split_pads``: tactile [B, F, P*C, H, W] -> per-pad stacks [B, P, F*C, H, W].
- ``contact_labels``: contact = sum of the tactile normal channel above a threshold.
- ``misaligned_partners``: for each sample, the index of another sample of the minibatch whose
  touch makes a misaligned (image_i, touch_j) pair: a different episode/environment, or the same
  episode at least ``min_gap`` steps away, chosen from ``BatchInfo`` when it is available.
- ``random_shift``: DrQ-style random shift augmentation (MViTac's image augmentation).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vitas.config import check_choice, check_float, check_int
from vitas.methods.base import BatchInfo
from vitas.spec import ObsSpec

C = TypeVar("C")

# per-pad channel layout of the simulated pads (vitas.envs contract): (normal, shear_x, shear_y);
# the real 16x16 sensor has one channel, the normal pressure.
NORMAL_CHANNEL = 0


def build_config(cls: type[C], method: str, options: dict[str, Any]) -> C:
    """``cls(**options)`` after checking every option name against the dataclass fields."""
    valid = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(
            f"unknown option(s) {unknown} for method {method!r}; valid: {sorted(valid)}"
        )
    return cls(**options)


def check_positive(name: str, value: Any, integer: bool = False, allow_zero: bool = False) -> None:
    """An int (``integer``) or finite number, > 0 (>= 0 with ``allow_zero``); the shared
    validators of ``vitas.config`` give the message."""
    if integer:
        check_int(name, value, lo=0 if allow_zero else 1)
    else:
        check_float(name, value, lo=0.0, lo_open=not allow_zero)


def check_number(name: str, value: Any) -> None:
    """A finite real number (not a bool)."""
    check_float(name, value)


def require_modalities(
    spec: ObsSpec, method: str, image_multiple: int, tactile_multiple: int = 4
) -> None:
    """Every baseline fuses vision and touch: both must be present with usable sizes."""
    if spec.rgb is None or spec.tactile is None:
        raise ValueError(
            f"method {method!r} needs both 'rgb' and 'tactile' observations, got {spec}"
        )
    _, h, w, _ = spec.rgb
    if h % image_multiple or w % image_multiple:
        raise ValueError(
            f"method {method!r} needs rgb H, W divisible by {image_multiple}, got {h}x{w}"
        )
    _, _, th, tw = spec.tactile
    if th % tactile_multiple or tw % tactile_multiple:
        raise ValueError(
            f"method {method!r} needs tactile Ht, Wt divisible by {tactile_multiple}, got {th}x{tw}"
        )


def proprio_dim(spec: ObsSpec, use_proprio: bool) -> int:
    return spec.proprio[0] * spec.proprio[1] if (use_proprio and spec.proprio is not None) else 0


def with_proprio(feat: Tensor, obs: dict[str, Tensor], dim: int) -> Tensor:
    """Append the flattened proprioception [B, F*D] to the features when ``dim`` > 0."""
    if not dim:
        return feat
    return torch.cat([feat, obs["proprio"].float().flatten(1)], dim=1)


# -- tensors ------------------------------------------------------------------------------------
def rgb_stack(rgb: Tensor) -> Tensor:
    """uint8 [B, F, H, W, 3] (or float in [0, 1]) -> float [B, F*3, H, W] in [0, 1]."""
    if rgb.dim() != 5 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must have shape [B, F, H, W, 3], got {tuple(rgb.shape)}")
    b, f, h, w, _ = rgb.shape
    x = rgb.permute(0, 1, 4, 2, 3).reshape(b, f * 3, h, w)
    return x.float().div(255.0) if x.dtype == torch.uint8 else x.float()


def split_pads(tactile: Tensor, pads: int, channels: int) -> Tensor:
    """tactile [B, F, P*C, H, W] (pad-major) -> [B, P, F*C, H, W]: one frame-stacked map per pad."""
    if tactile.dim() != 5 or tactile.shape[2] != pads * channels:
        raise ValueError(
            f"tactile must have shape [B, F, {pads}*{channels}, H, W], got {tuple(tactile.shape)}"
        )
    b, f, _, h, w = tactile.shape
    x = tactile.float().reshape(b, f, pads, channels, h, w).transpose(1, 2)
    return x.reshape(b, pads, f * channels, h, w)


def contact_labels(tactile: Tensor, pads: int, channels: int, threshold: float) -> Tensor:
    """Contact label per sample and frame: float [B, F] in {0, 1}.

    1 where the sum over pads and taxels of the normal channel (channel 0 of each pad, in the
    observation's units, e.g. pad32's symlog newtons) exceeds ``threshold``. This replaces VTT's "force norm above a
    threshold" and Lee et al.'s contact flag, which come from a force/torque sensor here absent.
    """
    b, f, _, h, w = tactile.shape
    normal = tactile.float().reshape(b, f, pads, channels, h, w)[:, :, :, NORMAL_CHANNEL]
    return (normal.sum(dim=(2, 3, 4)) > threshold).float()


def misaligned_partners(
    info: BatchInfo,
    b: int,
    device: torch.device,
    min_gap: int,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Index j(i) != i for each sample i, so that (image_i, touch_j) is a misaligned pair. Long [B].

    With ``info.env_index``, ``info.episode_id`` and ``info.time_step`` set, j is drawn uniformly
    from the samples of ANOTHER trajectory (environment or episode) or of the SAME trajectory at
    least ``min_gap`` steps away (the "other times" of VTT / Lee et al.). Without them (or for a
    row with no valid partner) the touch is rolled by one position within the minibatch, which in a
    shuffled PPO minibatch is a sample from another time step or environment.
    """
    if b < 2:
        raise ValueError(f"misaligned pairs need a minibatch of at least 2 samples, got {b}")
    roll = torch.roll(torch.arange(b, device=device), shifts=-1)
    if info.env_index is None or info.time_step is None or info.episode_id is None:
        return roll
    env, ts, ep = (
        x.to(device).reshape(b).long() for x in (info.env_index, info.time_step, info.episode_id)
    )
    same_traj = (env[:, None] == env[None, :]) & (ep[:, None] == ep[None, :])
    far = (ts[:, None] - ts[None, :]).abs() >= max(int(min_gap), 1)
    valid = ~same_traj | far  # the diagonal is never valid (same trajectory, gap 0)
    score = torch.rand(b, b, device=device, generator=generator).masked_fill(~valid, -1.0)
    best = score.argmax(dim=1)
    return torch.where(valid.any(dim=1), best, roll)


def random_shift(x: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """DrQ random shift: replicate-pad by ``pad`` and crop back at a random integer offset.

    x: float [B, C, H, W] (all channels of a sample, i.e. all stacked frames, share one shift).
    """
    if pad <= 0:
        return x
    b, c, h, w = x.shape
    padded = F.pad(x, (pad, pad, pad, pad), mode="replicate")
    ox = torch.randint(0, 2 * pad + 1, (b,), device=x.device, generator=generator)
    oy = torch.randint(0, 2 * pad + 1, (b,), device=x.device, generator=generator)
    rows = oy[:, None] + torch.arange(h, device=x.device)[None, :]  # [B, H]
    cols = ox[:, None] + torch.arange(w, device=x.device)[None, :]  # [B, W]
    idx_r = rows[:, None, :, None].expand(b, c, h, w + 2 * pad)
    out = padded.gather(2, idx_r)  # [B, C, H, W + 2p]
    idx_c = cols[:, None, None, :].expand(b, c, h, w)
    return out.gather(3, idx_c)


# -- position encodings -------------------------------------------------------------------------
def sincos_1d(n: int, dim: int) -> Tensor:
    """Fixed sine-cosine encoding [n, dim] (dim even) of positions 0..n-1."""
    if dim % 2:
        raise ValueError(f"sin-cos encoding needs an even dim, got {dim}")
    omega = 1.0 / 10000 ** (torch.arange(dim // 2, dtype=torch.float64) / (dim / 2))
    ang = torch.arange(n, dtype=torch.float64)[:, None] * omega[None, :]
    return torch.cat([ang.sin(), ang.cos()], dim=1).float()


def sincos_2d(h: int, w: int, dim: int) -> Tensor:
    """Fixed 2-D sine-cosine position encoding [h*w, dim] (MAE): half the dims encode the row,
    half the column; row-major token order like ``flatten(2)`` of a conv map."""
    if dim % 4:
        raise ValueError(f"2-D sin-cos encoding needs dim divisible by 4, got {dim}")
    row = sincos_1d(h, dim // 2)[:, None, :].expand(h, w, dim // 2)
    col = sincos_1d(w, dim // 2)[None, :, :].expand(h, w, dim // 2)
    return torch.cat([row, col], dim=2).reshape(h * w, dim)


# -- networks -----------------------------------------------------------------------------------
class Attention(nn.Module):
    """Multi-head self-attention, inner size heads * dim_head. x: [N, L, dim] -> [N, L, dim]."""

    def __init__(self, dim: int, heads: int, dim_head: int, qkv_bias: bool = False):
        super().__init__()
        self.heads, self.dim_head = heads, dim_head
        inner = heads * dim_head
        self.qkv = nn.Linear(dim, 3 * inner, bias=qkv_bias)
        self.proj = nn.Linear(inner, dim)

    def forward(self, x: Tensor) -> Tensor:
        n, length, _ = x.shape
        q, k, v = (
            self.qkv(x).reshape(n, length, 3, self.heads, self.dim_head).permute(2, 0, 3, 1, 4)
        )
        out = F.scaled_dot_product_attention(q, k, v)  # softmax(q k^T / sqrt(dim_head)) v
        return self.proj(out.transpose(1, 2).reshape(n, length, self.heads * self.dim_head))


class Block(nn.Module):
    """Pre-LN transformer block: x + Attn(LN(x)), then x + MLP(LN(x)) with GELU."""

    def __init__(self, dim: int, heads: int, dim_head: int, mlp_dim: int, qkv_bias: bool = False):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attention(dim, heads, dim_head, qkv_bias)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_dim), nn.GELU(), nn.Linear(mlp_dim, dim))

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class Transformer(nn.Module):
    """``depth`` pre-LN blocks followed by a final LayerNorm (as vit-pytorch's Transformer)."""

    def __init__(
        self, dim: int, depth: int, heads: int, dim_head: int, mlp_dim: int, qkv_bias: bool = False
    ):
        super().__init__()
        self.blocks = nn.ModuleList(
            Block(dim, heads, dim_head, mlp_dim, qkv_bias) for _ in range(depth)
        )
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: Tensor) -> Tensor:
        for blk in self.blocks:
            x = blk(x)
        return self.norm(x)


class EarlyCNN(nn.Module):
    """M3L's conv tokeniser. x [N, in_ch, H, W] -> tokens [N, L, dim] (row-major grid).

    kind="image": Conv(k4 s2) x 3 -> L = (H/8)(W/8); kind="tactile": Conv(k4 s2) x 2 + Conv(k3 s1)
    -> L = (H/4)(W/4). Widths dim/8, dim/4, dim/2, then a 1x1 conv to dim; ReLU in between.
    """

    def __init__(self, in_ch: int, dim: int, kind: str):
        super().__init__()
        check_choice("kind", kind, ("image", "tactile"))
        c1, c2, c3 = max(dim // 8, 1), max(dim // 4, 1), max(dim // 2, 1)
        last = nn.Conv2d(c2, c3, 4, 2, 1) if kind == "image" else nn.Conv2d(c2, c3, 3, 1, 1)
        self.net = nn.Sequential(
            nn.Conv2d(in_ch, c1, 4, 2, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c1, c2, 4, 2, 1),
            nn.ReLU(inplace=True),
            last,
            nn.ReLU(inplace=True),
            nn.Conv2d(c3, dim, 1),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x).flatten(2).transpose(1, 2)


def mlp(sizes: list[int], act: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers of the given sizes with ``act`` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


def bce_accuracy(logits: Tensor, labels: Tensor) -> Tensor:
    """Fraction of ``logits > 0`` that match the {0, 1} ``labels`` (a logging metric)."""
    with torch.no_grad():
        return ((logits > 0).float() == labels).float().mean()
