"""VTT, Visuo-Tactile Transformers for Manipulation (Chen et al., CoRL 2022), adapted to joint PPO.

Faithful to the VTT code (slac/network/encoder.py) where it applies:

- Per frame: the image [3, H, W] -> Conv(3 -> dim, k=s=image_patch) -> (H/p)(W/p) image tokens;
  learned alignment and contact tokens are prepended; a learned position embedding is added;
  ``depth`` pre-LN transformer blocks (paper: 6 blocks, dim 384, 8 heads, MLP ratio 4, no qkv bias),
  then LayerNorm.
- Feature per frame: per-token Linear dim -> dim/4 -> dim/12 (LeakyReLU 0.2), flattened,
  Linear -> 640 -> 288 (LeakyReLU 0.2). Policy feature: the F per-frame features of the stack,
  concatenated [B, F*288] (the SLAC actor also reads the per-frame features of a short history);
  proprio appended.
- Alignment BCE (aligned = 1, misaligned = 0) from the alignment token, contact BCE from the contact
  token. Weights 1.

Adaptations (documented in docs/methods.md):

1. Tactile maps instead of a 6-D force/torque: each pad [C, Ht, Wt] of a frame is tokenised with a
   patch embedding Conv(C -> dim, k=s=(Ht/g, Wt/g)) into a g x g grid (g = ``tactile_grid``: 4 for
   "paper", 2 for "small"), instead of VTT's Linear(6 -> 2 tokens).
2. The SLAC latent model (sequential ELBO with prior/posterior KL, image reconstruction, reward
   prediction) needs action sequences and rewards in temporal order; a shuffled PPO minibatch has
   neither, and PPO learns the value itself. It is replaced by a reconstruction term: a deconv
   decoder reconstructs the newest image frame from its 288-d feature (SLAC's image decoder) and
   a linear head reconstructs the newest tactile frame (``tactile_recon_weight``, 0 disables it).
   The KL and reward terms are dropped.
3. Misaligned pairs: the newest image frame of sample i with the newest tactile frame of sample
   j(i), drawn from another trajectory or the same trajectory >= ``misalign_min_gap`` steps away
   when ``BatchInfo`` carries env_index / episode_id / time_step, else the minibatch rolled by one
   (see ``_common.misaligned_partners``). The alignment BCE is balanced: B aligned newest frames
   (label 1) and B misaligned ones (label 0), run through the transformer in the same call.
4. Contact label (no force sensor here): a frame is in contact when the sum of its tactile normal
   channel over pads and taxels exceeds ``contact_threshold`` (``_common.contact_labels``); the
   contact BCE runs over all B*F aligned frames.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vitas.methods.base import BatchInfo, Method, MethodEntry, MethodOutput
from vitas.methods.baselines._common import (
    Block,
    bce_accuracy,
    build_config,
    check_choice,
    check_number,
    check_positive,
    contact_labels,
    misaligned_partners,
    proprio_dim,
    require_modalities,
    rgb_stack,
    with_proprio,
)
from vitas.spec import ObsSpec


@dataclass(frozen=True)
class VTTSize:
    dim: int
    depth: int
    heads: int
    mlp_ratio: int
    image_patch: int  # pixels per image token side
    tactile_grid: int  # tactile tokens per pad side
    compress: tuple[int, int]  # per-token Linear widths (dim/4, dim/12 in VTT)
    hidden: int  # flattened tokens -> hidden -> out
    out: int  # per-frame feature size (VTT: 288)
    decoder: tuple[int, int, int, int]  # deconv widths of the image decoder


VTT_SIZES: dict[str, VTTSize] = {
    "paper": VTTSize(384, 6, 8, 4, 8, 4, (96, 32), 640, 288, (256, 128, 64, 32)),
    "small": VTTSize(64, 2, 4, 4, 16, 2, (16, 4), 128, 64, (32, 32, 16, 16)),
}


@dataclass
class VTTConfig:
    """Options of the VTT baseline."""

    size: str = "small"
    """model size: 'paper' (VTT's transformer) or 'small' (CPU preset)"""
    align_weight: float = 1.0
    """weight of the alignment BCE"""
    contact_weight: float = 1.0
    """weight of the contact BCE"""
    recon_weight: float = 1.0
    """weight of the image reconstruction MSE (replaces the SLAC ELBO)"""
    tactile_recon_weight: float = 1.0
    """weight of the tactile reconstruction MSE (0 disables it)"""
    contact_threshold: float = 1.0
    """contact label: sum of the normal channel over pads and taxels above this (observation units)"""
    misalign_min_gap: int = 5
    """misaligned partners from the same trajectory must be at least this many steps away"""
    use_proprio: bool = True
    """append the flattened proprioception to the policy feature when the task has it"""

    def __post_init__(self) -> None:
        check_choice("size", self.size, VTT_SIZES)
        for n in ("align_weight", "contact_weight", "recon_weight", "tactile_recon_weight"):
            check_positive(n, getattr(self, n), allow_zero=True)
        check_number("contact_threshold", self.contact_threshold)
        check_positive("misalign_min_gap", self.misalign_min_gap, integer=True)


class VTT(Method):
    """Visuo-tactile transformer (see module docstring). feature_dim = F*out (+ F*D proprio)."""

    name = "vtt"
    policy_only_prefixes: tuple[str, ...] = ()  # every parameter is trained by the aux losses
    momentum_prefixes: tuple[str, ...] = ()

    def __init__(self, spec: ObsSpec, config: VTTConfig | None = None):
        super().__init__(spec)
        cfg = self.config = config or VTTConfig()
        s = self.size = VTT_SIZES[cfg.size]
        require_modalities(spec, self.name, max(s.image_patch, 16), 4)
        assert spec.rgb is not None and spec.tactile is not None
        f, h, w, _ = spec.rgb
        _, _, th, tw = spec.tactile
        if th % s.tactile_grid or tw % s.tactile_grid:
            raise ValueError(f"tactile {th}x{tw} is not divisible by tactile_grid={s.tactile_grid}")
        self.frames, self.h, self.w = f, h, w
        self.pads, self.channels = spec.tactile_pads, spec.tactile_channels
        self.n_img = (h // s.image_patch) * (w // s.image_patch)
        self.n_tac = self.pads * s.tactile_grid**2
        self.n_tokens = 2 + self.n_img + self.n_tac

        self.image_embed = nn.Conv2d(3, s.dim, s.image_patch, s.image_patch)
        tp = (th // s.tactile_grid, tw // s.tactile_grid)
        self.tactile_embed = nn.Conv2d(self.channels, s.dim, tp, tp)  # shared by pads
        self.align_token = nn.Parameter(torch.zeros(1, 1, s.dim))
        self.contact_token = nn.Parameter(torch.zeros(1, 1, s.dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, self.n_tokens, s.dim))
        for p in (self.align_token, self.contact_token, self.pos_embed):
            nn.init.trunc_normal_(p, std=0.02)
        self.blocks = nn.Sequential(
            *(Block(s.dim, s.heads, s.dim // s.heads, s.dim * s.mlp_ratio) for _ in range(s.depth))
        )
        self.norm = nn.LayerNorm(s.dim)
        c1, c2 = s.compress
        self.compress_tokens = nn.Sequential(
            nn.Linear(s.dim, c1), nn.LeakyReLU(0.2), nn.Linear(c1, c2)
        )
        self.compress_frame = nn.Sequential(
            nn.Linear(self.n_tokens * c2, s.hidden), nn.LeakyReLU(0.2), nn.Linear(s.hidden, s.out)
        )
        self.align_head = nn.Linear(s.dim, 1)
        self.contact_head = nn.Linear(s.dim, 1)
        # reconstruction of the newest frame from its feature (replaces the SLAC decoder/ELBO)
        d0 = s.decoder[0]
        self.side = (h // 16, w // 16)
        self.decoder_in = nn.Linear(s.out, d0 * self.side[0] * self.side[1])
        layers: list[nn.Module] = []
        widths = list(s.decoder) + [3]
        for i in range(4):
            layers.append(nn.ConvTranspose2d(widths[i], widths[i + 1], 4, 2, 1))
            layers.append(nn.LeakyReLU(0.2) if i < 3 else nn.Sigmoid())
        self.image_decoder = nn.Sequential(*layers)
        self.tactile_decoder = (
            nn.Linear(s.out, self.pads * self.channels * th * tw)
            if cfg.tactile_recon_weight > 0
            else None
        )
        self.proprio_dim = proprio_dim(spec, cfg.use_proprio)
        self.feature_dim = f * s.out + self.proprio_dim

    # -- networks -------------------------------------------------------------------------------
    def frame_tokens(self, img: Tensor, tac: Tensor) -> Tensor:
        """img [N, 3, H, W] in [0,1], tac [N, P*C, Ht, Wt] -> tokens [N, 2 + N_img + N_tac, dim]."""
        n = img.shape[0]
        ti = self.image_embed(img).flatten(2).transpose(1, 2)
        ht, wt = tac.shape[-2:]
        tt = self.tactile_embed(tac.reshape(n * self.pads, self.channels, ht, wt))
        tt = tt.flatten(2).transpose(1, 2).reshape(n, self.n_tac, -1)
        x = torch.cat(
            [self.align_token.expand(n, -1, -1), self.contact_token.expand(n, -1, -1), ti, tt],
            dim=1,
        )
        return x + self.pos_embed

    def run(self, img: Tensor, tac: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Transformer over frames -> per-frame feature [N, out], align / contact logits [N]."""
        x = self.norm(self.blocks(self.frame_tokens(img, tac)))
        feat = self.compress_frame(self.compress_tokens(x).flatten(1))
        return feat, self.align_head(x[:, 0]).squeeze(1), self.contact_head(x[:, 1]).squeeze(1)

    def _frames(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """-> images [B, F, 3, H, W] in [0, 1], tactile [B, F, P*C, Ht, Wt]."""
        img = rgb_stack(obs["rgb"])
        b = img.shape[0]
        tac = obs["tactile"].float()
        if (
            tac.dim() != 5
            or tac.shape[1] != self.frames
            or tac.shape[2] != self.pads * self.channels
        ):
            raise ValueError(
                f"tactile shape {tuple(tac.shape)} does not match the spec {self.spec.tactile}"
            )
        return img.reshape(b, self.frames, 3, self.h, self.w), tac

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        img, tac = self._frames(obs)
        b = img.shape[0]
        feat, _, _ = self.run(img.flatten(0, 1), tac.flatten(0, 1))
        return with_proprio(feat.reshape(b, -1), obs, self.proprio_dim)

    def forward(self, obs: dict[str, Tensor], info: BatchInfo) -> MethodOutput:
        cfg = self.config
        img, tac = self._frames(obs)
        b, f = img.shape[:2]
        partner = misaligned_partners(info, b, img.device, cfg.misalign_min_gap)
        # one transformer call: B*F aligned frames + B misaligned newest frames (img_i, touch_j(i))
        all_img = torch.cat([img.flatten(0, 1), img[:, -1]])
        all_tac = torch.cat([tac.flatten(0, 1), tac[partner, -1]])
        feat, align_logit, contact_logit = self.run(all_img, all_tac)
        n = b * f
        frame_feat = feat[:n].reshape(b, f, -1)
        out = MethodOutput(features=with_proprio(frame_feat.flatten(1), obs, self.proprio_dim))

        # alignment: aligned newest frames (label 1) vs misaligned (label 0), balanced
        newest = torch.arange(b, device=img.device) * f + (f - 1)
        a_logit = torch.cat([align_logit[newest], align_logit[n:]])
        a_label = torch.cat([torch.ones(b, device=img.device), torch.zeros(b, device=img.device)])
        align = F.binary_cross_entropy_with_logits(a_logit, a_label)
        # contact: every aligned frame, label from its own normal channel
        c_label = contact_labels(tac, self.pads, self.channels, cfg.contact_threshold).flatten()
        contact = F.binary_cross_entropy_with_logits(contact_logit[:n], c_label)
        # reconstruction of the newest frame from its feature
        z = frame_feat[:, -1]
        rec = self.image_decoder(self.decoder_in(z).reshape(b, -1, *self.side))
        recon = F.mse_loss(rec, img[:, -1])
        out.losses["loss_align"] = cfg.align_weight * align
        out.losses["loss_contact"] = cfg.contact_weight * contact
        out.losses["loss_recon_image"] = cfg.recon_weight * recon
        out.metrics.update(
            raw_loss_align=align.detach(),
            raw_loss_contact=contact.detach(),
            raw_loss_recon_image=recon.detach(),
            align_acc=bce_accuracy(a_logit, a_label),
            contact_acc=bce_accuracy(contact_logit[:n], c_label),
            contact_rate=c_label.mean(),
        )
        if self.tactile_decoder is not None:
            trec = F.mse_loss(self.tactile_decoder(z), tac[:, -1].flatten(1))
            out.losses["loss_recon_tactile"] = cfg.tactile_recon_weight * trec
            out.metrics["raw_loss_recon_tactile"] = trec.detach()
        return out

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.config)


def build_vtt(spec: ObsSpec, **options: Any) -> VTT:
    """VTT for ``spec``; options: the fields of ``VTTConfig``."""
    return VTT(spec, build_config(VTTConfig, "vtt", options))


_CITATION_VTT = (
    "Y. Chen, A. Sipos, M. Van der Merwe, N. Fazeli. \"Visuo-Tactile Transformers for "
    "Manipulation.\" CoRL 2022, arXiv:2210.00121."
)

# registry entry: the cpu preset trains the small size, the paper preset the reference size
# the released ViTaS code stacks 9 frames for VTT, PoE and Concat (4 for the others; its
# train.py, docs/reference/released_code_facts.md Q1); the cpu preset keeps 4
_TRAIN_PRESETS = {"paper": {"frame_stack": 9}}

METHODS: tuple[MethodEntry, ...] = (
    MethodEntry(
        "vtt", build_vtt, "baseline",
        "VTT: visuo-tactile transformer with alignment + contact BCE and reconstruction",
        "Table I, VTT (Chen et al., CoRL 2022)",
        presets={"cpu": {"size": "small"}, "paper": {"size": "paper"}},
        train_presets=_TRAIN_PRESETS,
        citation=_CITATION_VTT,
    ),
)
