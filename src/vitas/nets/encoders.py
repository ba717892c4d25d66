"""Vision and tactile CNN encoders (separate per modality, as in the paper's Fig. 2).

Both map a frame-stacked observation to an embedding [B, embed_dim]; the policy feature is the
concatenation of the two (plus proprioception where a task has it, see vitas.methods.vitas).

Size presets (channels of the strided conv stack):
  "paper": the released code's encoders (image 32-64-128 + 1x1 to 256, tactile 32-64-128).
  "small": a CPU preset (16-32-64 + 1x1 to 32): ~8x fewer FLOPs, used by the cpu training preset.
  "lite":  "small" with a stride-2 last tactile conv (8x8 -> 4x4 pad maps): the tactile encoder
           computes ~2.5x fewer FLOPs and its head reads a 4x smaller weight matrix
           (docs/benchmarks.md, "The float32 path").
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from vitas.spec import ObsSpec


@dataclass(frozen=True)
class EncoderSize:
    channels: tuple[int, int, int]  # conv stack widths
    token_dim: int  # 1x1 conv width of the image token map (the released code: 256)
    token_act: bool  # ReLU after the 1x1 token conv (the released code has none)
    tactile_stride: int = 1  # stride of the tactile encoder's last conv (k3)


SIZES: dict[str, EncoderSize] = {
    # as released (models/pretrain_models.py CNNEncoder, 'ppo' branch): 1x1 conv, no activation
    "paper": EncoderSize(channels=(32, 64, 128), token_dim=256, token_act=False),
    # the CPU preset keeps the ReLU its measured main-job results were trained with
    "small": EncoderSize(channels=(16, 32, 64), token_dim=32, token_act=True),
    "lite": EncoderSize(channels=(16, 32, 64), token_dim=32, token_act=True, tactile_stride=2),
}


def get_size(name: str) -> EncoderSize:
    if name not in SIZES:
        raise ValueError(f"encoder size must be one of {sorted(SIZES)}, got {name!r}")
    return SIZES[name]


def rgb_to_float(rgb: Tensor) -> Tensor:
    """uint8 [B, F, H, W, 3] -> float [B, F*3, H, W] in [0, 1] (frames stacked on channels:
    channel f*3 + c is colour c of frame f).

    The result is stored channels-last (``torch.channels_last``: the frames' own H, W, colour
    order, so the uint8 data is copied once and never transposed to planes). oneDNN's CPU
    convolutions take channels-last input directly; with planar input the first conv (12 input
    channels) costs ~2.3x more forward + backward (docs/benchmarks.md, "channels-last").
    """
    if rgb.dim() != 5 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must have shape [B, F, H, W, 3], got {tuple(rgb.shape)}")
    b, f, h, w, _ = rgb.shape
    x = rgb.permute(0, 2, 3, 1, 4).reshape(b, h, w, f * 3).permute(0, 3, 1, 2)
    return x.float().div_(255.0) if x.dtype == torch.uint8 else x.float()


def _flat_dim(net: nn.Module, shape: tuple[int, ...]) -> int:
    with torch.no_grad():
        return int(net(torch.zeros(1, *shape)).flatten(1).shape[1])


class VisionEncoder(nn.Module):
    """CNN over F stacked RGB frames.

    Input rgb uint8 [B, F, H, W, 3] (or float in [0, 1]); output [B, embed_dim].
    Conv(k4, s2) x 3 with ReLU -> 1x1 conv (ReLU after it for size "small" only, as the
    released code has none) -> flatten -> Linear -> LayerNorm.
    """

    def __init__(self, frames: int, image_size: int, embed_dim: int = 128, size: str = "paper"):
        super().__init__()
        es = get_size(size)
        c1, c2, c3 = es.channels
        self.frames, self.image_size = frames, image_size
        self.trunk = nn.Sequential(
            nn.Conv2d(3 * frames, c1, 4, 2, 1), nn.ReLU(inplace=True),
            nn.Conv2d(c1, c2, 4, 2, 1), nn.ReLU(inplace=True),
            nn.Conv2d(c2, c3, 4, 2, 1), nn.ReLU(inplace=True),
            nn.Conv2d(c3, es.token_dim, 1), *([nn.ReLU(inplace=True)] if es.token_act else []),
        )
        flat = _flat_dim(self.trunk, (3 * frames, image_size, image_size))
        self.head = nn.Sequential(nn.Linear(flat, embed_dim), nn.LayerNorm(embed_dim))

    @classmethod
    def from_spec(cls, spec: ObsSpec, embed_dim: int, size: str) -> VisionEncoder:
        """The encoder for ``spec.rgb`` (F, S, S, 3); non-square frames are a ValueError."""
        if spec.rgb is None:
            raise ValueError("this encoder needs an 'rgb' observation")
        f, h, w, _ = spec.rgb
        if h != w:
            raise ValueError(f"rgb frames must be square, got {h}x{w}")
        return cls(f, h, embed_dim, size)

    def forward(self, rgb: Tensor) -> Tensor:
        return self.head(self.trunk(rgb_to_float(rgb)).flatten(1))


class TactileEncoder(nn.Module):
    """CNN over F stacked tactile frames of P pads, each pad C x H x W, weights shared by pads.

    Input tactile float [B, F, P*C, H, W]; each pad's F*C channels go through the same conv
    stack (Conv k4 s2, Conv k4 s2, Conv k3 with the size's ``tactile_stride``), the pad maps are concatenated, flattened and
    projected: output [B, embed_dim].
    """

    def __init__(
        self, frames: int, pads: int, channels: int, height: int, width: int,
        embed_dim: int = 128, size: str = "paper",
    ):
        super().__init__()
        if pads < 1 or channels < 1:
            raise ValueError(f"need pads >= 1 and channels >= 1, got pads={pads}, channels={channels}")
        es = get_size(size)
        c1, c2, c3 = es.channels
        self.frames, self.pads, self.channels = frames, pads, channels
        self.trunk = nn.Sequential(
            nn.Conv2d(frames * channels, c1, 4, 2, 1), nn.ReLU(inplace=True),
            nn.Conv2d(c1, c2, 4, 2, 1), nn.ReLU(inplace=True),
            nn.Conv2d(c2, c3, 3, es.tactile_stride, 1), nn.ReLU(inplace=True),
        )
        flat = pads * _flat_dim(self.trunk, (frames * channels, height, width))
        self.head = nn.Sequential(nn.Linear(flat, embed_dim), nn.LayerNorm(embed_dim))

    @classmethod
    def from_spec(cls, spec: ObsSpec, embed_dim: int, size: str) -> TactileEncoder:
        """The encoder for ``spec.tactile`` (F, P*C, Ht, Wt) with C = spec.tactile_channels."""
        if spec.tactile is None:
            raise ValueError("this encoder needs a 'tactile' observation")
        f, _, th, tw = spec.tactile
        return cls(f, spec.tactile_pads, spec.tactile_channels, th, tw, embed_dim, size)

    def per_pad(self, tactile: Tensor) -> Tensor:
        """[B, F, P*C, H, W] -> [B*P, F*C, H, W] (pad-major channel layout, see vitas.envs)."""
        if tactile.dim() != 5:
            raise ValueError(f"tactile must have shape [B, F, P*C, H, W], got {tuple(tactile.shape)}")
        b, f, pc, h, w = tactile.shape
        if pc != self.pads * self.channels or f != self.frames:
            raise ValueError(
                f"tactile shape {tuple(tactile.shape)} does not match the encoder "
                f"(F={self.frames}, P*C={self.pads}*{self.channels})"
            )
        x = tactile.float().reshape(b, f, self.pads, self.channels, h, w).transpose(1, 2)
        return x.reshape(b * self.pads, f * self.channels, h, w)

    def forward(self, tactile: Tensor) -> Tensor:
        b = tactile.shape[0]
        return self.head(self.trunk(self.per_pad(tactile)).reshape(b, -1))


class SharedEncoder(nn.Module):
    """A weight-shared two-branch encoder (method ``vitas-shared-encoder``; before 2026-12-16 this
    was ablation "U"): ONE set of weights, applied to image and touch separately.

    The image stack [B, F*3, H, W] and every tactile pad [B*P, F*C, Ht, Wt] (resized to H x W,
    channels zero-padded to F*3 if C < 3) go through the same VisionEncoder; the tactile
    embedding is the mean over pads. Returns (vision [B, D], tactile [B, D]).
    """

    def __init__(self, frames: int, image_size: int, pads: int, channels: int, embed_dim: int, size: str):
        super().__init__()
        if channels > 3:
            raise ValueError(f"unified encoder needs <= 3 tactile channels per pad, got {channels}")
        self.enc = VisionEncoder(frames, image_size, embed_dim, size)
        self.frames, self.pads, self.channels, self.image_size = frames, pads, channels, image_size

    def forward(self, rgb: Tensor, tactile: Tensor) -> tuple[Tensor, Tensor]:
        b, f, _, h, w = tactile.shape
        x = tactile.float().reshape(b, f, self.pads, self.channels, h, w).transpose(1, 2)
        x = x.reshape(b * self.pads, f, self.channels, h, w)
        if self.channels < 3:
            x = torch.cat([x, x.new_zeros(b * self.pads, f, 3 - self.channels, h, w)], dim=2)
        x = nn.functional.interpolate(
            x.reshape(b * self.pads, f * 3, h, w), size=(self.image_size,) * 2, mode="nearest"
        )
        head = self.enc.head
        v = self.enc(rgb)
        t = head(self.enc.trunk(x).flatten(1)).reshape(b, self.pads, -1).mean(1)
        return v, t


class EarlyFusionEncoder(nn.Module):
    """Ablation "U" as the paper defines it (Table V): "visual and tactile inputs are directly
    concatenated and processed by a shared encoder".

    Every tactile pad map [B, F, P*C, Ht, Wt] is resampled to the image grid (bilinear, H x W)
    and stacked with the image channels: input [B, F*3 + F*P*C, H, W] (image channel f*3 + c,
    then touch channel F*3 + f*P*C + j); one VisionEncoder trunk + head -> ONE embedding
    [B, embed_dim] of both modalities.
    """

    def __init__(
        self, frames: int, image_size: int, pads: int, channels: int, embed_dim: int, size: str
    ):
        super().__init__()
        if pads < 1 or channels < 1:
            raise ValueError(f"need pads >= 1 and channels >= 1, got pads={pads}, channels={channels}")
        self.frames, self.pads, self.channels, self.image_size = frames, pads, channels, image_size
        self.enc = VisionEncoder(frames, image_size, embed_dim, size)
        in_ch = frames * (3 + pads * channels)
        first = self.enc.trunk[0]
        assert isinstance(first, nn.Conv2d)
        self.enc.trunk[0] = nn.Conv2d(
            in_ch, first.out_channels, first.kernel_size, first.stride, first.padding
        )

    def fuse(self, rgb: Tensor, tactile: Tensor) -> Tensor:
        """The encoder's input [B, F*3 + F*P*C, H, W] (channels-last)."""
        if tactile.dim() != 5 or tactile.shape[1] != self.frames or tactile.shape[2] != self.pads * self.channels:
            raise ValueError(
                f"tactile must have shape [B, {self.frames}, {self.pads * self.channels}, Ht, Wt], "
                f"got {tuple(tactile.shape)}"
            )
        img = rgb_to_float(rgb)
        b, f, pc, h, w = tactile.shape
        touch = nn.functional.interpolate(
            tactile.float().reshape(b, f * pc, h, w), size=img.shape[-2:], mode="bilinear",
            align_corners=False,
        )
        return torch.cat([img, touch.to(img.dtype)], dim=1).contiguous(
            memory_format=torch.channels_last
        )

    def forward(self, rgb: Tensor, tactile: Tensor) -> Tensor:
        """rgb uint8 [B, F, H, W, 3], tactile [B, F, P*C, Ht, Wt] -> embedding [B, embed_dim]."""
        return self.enc.head(self.enc.trunk(self.fuse(rgb, tactile)).flatten(1))
