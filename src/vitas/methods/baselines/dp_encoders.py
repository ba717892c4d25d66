"""The Diffusion Policy baselines' observation encoders (Table II: "DP w/ CNN", "DP w/ Transformer").

Methods without auxiliary losses: one image encoder per camera, shared over the F stacked frames,
the features of every camera and frame concatenated (+ the flattened proprioception):

  obs[cam]  uint8 [B, F, H, W, 3] for every camera of the spec (``ObsSpec.camera_keys``: the head
            camera ``rgb`` and the extra cameras, e.g. the demonstrations' ``rgb_wrist`` and
            ``rgb_side``), obs["proprio"] float [B, F, D] (already normalised by the trainer)
  ->        features [B, F * (n_cams * feature_dim + D)]

Touch is not used (DP's baselines have none). With Diffusion Policy's three-camera
demonstrations they see three cameras; with a PPO task (one camera) they see that one.

- ``dp-cnn``: DP's image encoder (Chi et al. 2023, from robomimic): a ResNet with GroupNorm in
  place of BatchNorm and a spatial-softmax keypoint pool, then a linear layer to ``feature_dim``.
  ``size="paper"`` is ResNet-18 (7x7 stem + max-pool, stages 64-128-256-512 of two basic blocks,
  32 keypoints, 64 features); ``size="small"`` (default, CPU preset) has a 3x3 stride-2 stem and
  stages 32-64-128 of one block.
- ``dp-transformer``: a ViT per camera (8x8 patches, learned positions, CLS token, pre-LN blocks).
  The ViTaS paper does not say what its "DP w/ Transformer" encoder is; ``size="paper"`` is our
  choice of ViT-Tiny (dim 192, depth 12, 3 heads, MLP 768), ``size="small"`` dim 64, depth 3,
  4 heads, MLP 128.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vitas.config import split_names
from vitas.methods.base import BatchInfo, Method, MethodEntry, MethodOutput
from vitas.methods.baselines._common import (
    build_config,
    check_choice,
    check_positive,
    proprio_dim,
    with_proprio,
)
from vitas.spec import ObsSpec


# ---------------------------------------------------------------------------------------------
# image networks: one frame float [N, 3, H, W] in [0, 1] -> [N, out_dim]
# ---------------------------------------------------------------------------------------------
class SpatialSoftmax(nn.Module):
    """Feature map [B, C, H, W] -> expected (x, y) in [-1, 1] of K learned keypoints [B, 2K]
    (robomimic's SpatialSoftmax: a 1x1 conv to K maps, softmax over the pixels of each)."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(channels, keypoints, 1)

    def forward(self, x: Tensor) -> Tensor:
        b, _, h, w = x.shape
        att = self.proj(x).flatten(2).softmax(-1)  # [B, K, H*W]
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, h, device=x.device), torch.linspace(-1, 1, w, device=x.device),
            indexing="ij",
        )
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # [H*W, 2]
        return (att @ grid).reshape(b, -1)


class _ResBlock2d(nn.Module):
    """ResNet basic block with GroupNorm (8 groups)."""

    def __init__(self, c_in: int, c_out: int, stride: int) -> None:
        super().__init__()
        g = 8
        self.body = nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False), nn.GroupNorm(g, c_out), nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), nn.GroupNorm(g, c_out),
        )
        self.skip = (
            nn.Identity() if (c_in == c_out and stride == 1)
            else nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.GroupNorm(g, c_out))
        )

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.body(x) + self.skip(x))


class SmallResNet(nn.Module):
    """DP's "CNN" image encoder: ResNet with GroupNorm, spatial-softmax keypoints, linear head.

    ``widths`` per stage (the first stage keeps the stem's resolution, each later one halves it),
    ``blocks`` basic blocks per stage; ``resnet18_stem``: 7x7 stride-2 conv + 3x3 max-pool (as
    torchvision's ResNet-18), else one 3x3 stride-2 conv.
    """

    def __init__(self, out_dim: int = 64, widths: tuple[int, ...] = (32, 64, 128), keypoints: int = 32,
                 blocks: int = 1, resnet18_stem: bool = False) -> None:
        super().__init__()
        a = widths[0]
        stem: list[nn.Module] = (
            [nn.Conv2d(3, a, 7, 2, 3, bias=False), nn.GroupNorm(8, a), nn.ReLU(inplace=True),
             nn.MaxPool2d(3, 2, 1)] if resnet18_stem
            else [nn.Conv2d(3, a, 3, 2, 1, bias=False), nn.GroupNorm(8, a), nn.ReLU(inplace=True)]
        )
        stages: list[nn.Module] = []
        c_in = a
        for i, c in enumerate(widths):
            for j in range(blocks):
                stages.append(_ResBlock2d(c_in, c, 2 if (i > 0 and j == 0) else 1))
                c_in = c
        self.net = nn.Sequential(*stem, *stages)
        self.pool = SpatialSoftmax(c_in, keypoints)
        self.head = nn.Linear(2 * keypoints, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.head(self.pool(self.net(x)))


class SmallViT(nn.Module):
    """ViT image encoder: ``patch`` x ``patch`` patches, learned positions, CLS token, pre-LN
    blocks, final LayerNorm of the CLS token, linear head."""

    def __init__(self, image_size: int, out_dim: int = 64, dim: int = 64, depth: int = 3,
                 heads: int = 4, patch: int = 8, mlp: int = 128) -> None:
        super().__init__()
        if image_size % patch:
            raise ValueError(f"image_size={image_size} must be a multiple of the patch size {patch}")
        n = (image_size // patch) ** 2
        self.patch = nn.Conv2d(3, dim, patch, patch)
        self.cls = nn.Parameter(torch.zeros(1, 1, dim))
        self.pos = nn.Parameter(torch.randn(1, n + 1, dim) * 0.02)
        layer = nn.TransformerEncoderLayer(dim, heads, mlp, dropout=0.0, batch_first=True, norm_first=True)
        self.blocks = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        self.head = nn.Linear(dim, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        tok = self.patch(x).flatten(2).transpose(1, 2)  # [N, n, dim]
        tok = torch.cat([self.cls.expand(tok.shape[0], -1, -1), tok], dim=1) + self.pos
        return self.head(self.norm(self.blocks(tok)[:, 0]))


# ---------------------------------------------------------------------------------------------
# the method
# ---------------------------------------------------------------------------------------------
BACKBONES = {"resnet": "dp-cnn", "vit": "dp-transformer"}  # backbone -> method name
SIZES = ("small", "paper")


@dataclass
class DPEncoderConfig:
    """Options of the Diffusion Policy baseline encoders."""

    backbone: str = "resnet"
    """image network per camera: 'resnet' (dp-cnn) or 'vit' (dp-transformer)"""
    size: str = "small"
    """'paper' (ResNet-18 / ViT-Tiny) or 'small' (CPU preset); see the module docstring"""
    feature_dim: int = 64
    """features per camera and frame (DP: 64)"""
    cameras: tuple[str, ...] = ()
    """camera keys to encode; () = every camera of the observation spec"""
    use_proprio: bool = True
    """append the flattened proprioception when the task has it"""

    def __post_init__(self) -> None:
        check_choice("backbone", self.backbone, BACKBONES)
        check_choice("size", self.size, SIZES)
        check_positive("feature_dim", self.feature_dim, integer=True)
        self.cameras = split_names(self.cameras)  # key=value form: cameras=rgb,rgb_wrist
        if not isinstance(self.cameras, (tuple, list)) or not all(isinstance(c, str) for c in self.cameras):
            raise ValueError(f"cameras={self.cameras!r} is invalid; allowed: a list of camera keys")
        self.cameras = tuple(self.cameras)


class DPImageEncoder(Method):
    """Multi-camera image encoder of the Diffusion Policy baselines (see module docstring).

    feature_dim = F * (n_cams * config.feature_dim + D); no auxiliary losses.
    """

    name = "dp-cnn"

    def __init__(self, spec: ObsSpec, config: DPEncoderConfig | None = None) -> None:
        super().__init__(spec)
        cfg = self.config = config or DPEncoderConfig()
        self.name = BACKBONES[cfg.backbone]
        if spec.rgb is None:
            raise ValueError(
                f"method {self.name!r} needs camera observations: the head camera 'rgb' "
                f"(and optionally extra cameras, ObsSpec.cameras), got {spec}"
            )
        cams = cfg.cameras or spec.camera_keys
        missing = [c for c in cams if c not in spec.camera_keys]
        if missing:
            raise ValueError(f"cameras {missing} are not in the observation spec; it has {spec.camera_keys}")
        f, h, w, _ = spec.rgb
        if h != w:
            raise ValueError(f"method {self.name!r} needs square camera frames, got {h}x{w}")
        if cfg.backbone == "vit" and h % 8:
            raise ValueError(f"method {self.name!r} needs an image side divisible by 8 (the patch), got {h}")
        self.frames = f
        self.cameras = tuple(cams)
        self.cams = nn.ModuleDict({c: self._image_net(h) for c in self.cameras})
        self.proprio_dim = proprio_dim(spec, cfg.use_proprio)
        self.feature_dim = f * len(self.cameras) * cfg.feature_dim + self.proprio_dim

    def _image_net(self, image_size: int) -> nn.Module:
        cfg = self.config
        if cfg.backbone == "resnet":
            if cfg.size == "paper":
                return SmallResNet(cfg.feature_dim, (64, 128, 256, 512), 32, blocks=2, resnet18_stem=True)
            return SmallResNet(cfg.feature_dim, (32, 64, 128), 32, blocks=1)
        if cfg.size == "paper":
            return SmallViT(image_size, cfg.feature_dim, dim=192, depth=12, heads=3, mlp=768)
        return SmallViT(image_size, cfg.feature_dim, dim=64, depth=3, heads=4, mlp=128)

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        """[B, feature_dim]: per frame [cam_1 .. cam_n] features, frames in order, then proprio."""
        parts = []
        for cam, net in self.cams.items():
            x = obs[cam]
            if x.dim() != 5 or x.shape[1] != self.frames or x.shape[-1] != 3:
                raise ValueError(f"obs[{cam!r}] must be [B, F={self.frames}, H, W, 3], got {tuple(x.shape)}")
            b, t = x.shape[:2]
            x = x.reshape(b * t, *x.shape[2:]).permute(0, 3, 1, 2).float().div(255.0)
            parts.append(net(x).reshape(b, t, -1))
        feat = torch.cat(parts, dim=-1).flatten(1)  # [B, F * n_cams * feature_dim]
        return with_proprio(feat, obs, self.proprio_dim)

    def forward(self, obs: dict[str, Tensor], info: BatchInfo) -> MethodOutput:
        return MethodOutput(features=self.encode(obs))  # no auxiliary loss

    def config_dict(self) -> dict[str, Any]:
        """The build options (``build_method(self.name, spec, **config_dict())`` rebuilds it; the
        backbone is fixed by the method name)."""
        d = asdict(self.config)
        del d["backbone"]
        d["cameras"] = list(d["cameras"])
        return d


def _builder(name: str, backbone: str):
    def build(spec: ObsSpec, **options: Any) -> DPImageEncoder:
        if "backbone" in options:
            raise ValueError(f"method {name!r} has backbone={backbone!r}; use the other method for the other backbone")
        return DPImageEncoder(spec, build_config(DPEncoderConfig, name, {**options, "backbone": backbone}))

    build.__name__ = build.__qualname__ = f"build_{name.replace('-', '_')}"
    return build


# registry entries: the cpu preset trains the small networks, the paper preset ResNet-18 / ViT-Tiny
METHODS: tuple[MethodEntry, ...] = (
    MethodEntry(
        "dp-cnn", _builder("dp-cnn", "resnet"), "il-baseline",
        "Diffusion Policy's encoder: ResNet (GroupNorm) + spatial softmax per camera, no touch",
        "Table II, DP w/ CNN (Chi et al. 2023)",
        presets={"cpu": {"size": "small"}, "paper": {"size": "paper"}},
    ),
    MethodEntry(
        "dp-transformer", _builder("dp-transformer", "vit"), "il-baseline",
        "ViT per camera (8x8 patches, CLS token), no touch",
        "Table II, DP w/ Transformer",
        presets={"cpu": {"size": "small"}, "paper": {"size": "paper"}},
    ),
)
