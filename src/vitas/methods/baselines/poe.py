"""PoE and Concat fusion (Lee et al., "Making sense of vision and touch", ICRA 2019 / T-RO 2020),
adapted to joint PPO training.

Both methods encode each modality separately with the project's CNN encoders
(``vitas.nets.encoders.VisionEncoder`` / ``TactileEncoder``, the same ones ViTaS uses, so a
comparison changes the fusion and the objective only) and fuse them into z [B, z_dim]:

- ``poe`` (Lee et al. 2020, stanford-iprl-lab/multimodal_representation models/sensor_fusion.py):
  each encoder outputs a Gaussian expert (mu_i, var_i = softplus(.) + 1e-8); the experts vision,
  touch and a N(0, I) prior are multiplied:  var = 1 / sum_i 1/var_i,  mu = var * sum_i mu_i/var_i,
  and z = mu + sqrt(var) * eps. Loss adds ``kl_weight * KL(N(mu, var) || N(0, I))`` (0.05; summed
  over latent dims, mean over the batch).
- ``concat``: deterministic, z = MLP(concat(vision embedding, tactile embedding)); no KL.

Self-supervision kept (both methods, weights 0.5 each as in the reference):
- pairing BCE: is (image, touch) time-aligned? Positives: the sample's own pair; negatives: the
  image of sample i with the touch of j(i) from another trajectory or >= ``misalign_min_gap`` steps
  away (``BatchInfo``), else the minibatch rolled by one (``_common.misaligned_partners``). The
  per-modality encoders run once: the misaligned z re-fuses the already computed embeddings.
- contact BCE: contact label = tactile normal-channel sum (newest frame, all pads) above
  ``contact_threshold``.

Terms dropped, and why: optical-flow prediction (weight 10) and its flow mask need flow labels,
which the tasks do not provide; the end-effector delta MSE and the action-conditioned (next-step)
contact need the action and the next observation, which a PPO minibatch sample does not carry;
so contact is predicted for the current step. Proprioception is appended to the policy feature
(as for every method here) instead of being a fourth expert.

Policy feature: the posterior mean mu for PoE (a sample would make the PPO ratio noisy, and the
rollout acts on ``encode`` = mu), z for Concat; proprio appended. The heads read the sampled z.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vitas.methods.base import BatchInfo, Method, MethodEntry, MethodOutput
from vitas.methods.baselines._common import (
    bce_accuracy,
    build_config,
    check_choice,
    check_number,
    check_positive,
    contact_labels,
    misaligned_partners,
    mlp,
    proprio_dim,
    require_modalities,
    with_proprio,
)
from vitas.nets.encoders import SIZES, TactileEncoder, VisionEncoder
from vitas.spec import ObsSpec


def product_of_experts(mus: Tensor, variances: Tensor, prior: bool = True) -> tuple[Tensor, Tensor]:
    """Fuse Gaussian experts: mus, variances [B, Z, E] (E experts) -> mu, var [B, Z].

    ``prior=True`` adds the N(0, I) expert. var = 1 / sum_i 1/var_i ; mu = var * sum_i mu_i / var_i.
    """
    if mus.shape != variances.shape or mus.dim() != 3:
        raise ValueError(
            f"mus and variances must both be [B, Z, E], got {tuple(mus.shape)} and "
            f"{tuple(variances.shape)}"
        )
    if prior:
        mus = torch.cat([mus, torch.zeros_like(mus[..., :1])], dim=2)
        variances = torch.cat([variances, torch.ones_like(variances[..., :1])], dim=2)
    precision = 1.0 / variances
    var = 1.0 / precision.sum(dim=2)
    mu = var * (mus * precision).sum(dim=2)
    return mu, var


def kl_normal_standard(mu: Tensor, var: Tensor) -> Tensor:
    """KL(N(mu, var) || N(0, I)) summed over dims [B, Z] -> mean over the batch (scalar)."""
    return (0.5 * (var + mu.pow(2) - 1.0 - var.log())).sum(dim=1).mean()


@dataclass
class ConcatConfig:
    """Options of the Concat baseline (and, with ``kl_weight``, of PoE)."""

    size: str = "small"
    """width preset of the vision / tactile CNN encoders: 'paper' or 'small' (CPU)"""
    z_dim: int = 128
    """size of the fused representation z (Lee et al.: 128)"""
    pair_weight: float = 0.5
    """weight of the paired / unpaired BCE"""
    contact_weight: float = 0.5
    """weight of the contact BCE"""
    contact_threshold: float = 1.0
    """contact label: sum of the newest frame's normal channel over pads and taxels above this"""
    misalign_min_gap: int = 5
    """unpaired partners from the same trajectory must be at least this many steps away"""
    use_proprio: bool = True
    """append the flattened proprioception to the policy feature when the task has it"""

    def __post_init__(self) -> None:
        check_choice("size", self.size, SIZES)
        check_positive("z_dim", self.z_dim, integer=True)
        for n in ("pair_weight", "contact_weight"):
            check_positive(n, getattr(self, n), allow_zero=True)
        check_number("contact_threshold", self.contact_threshold)
        check_positive("misalign_min_gap", self.misalign_min_gap, integer=True)


@dataclass
class PoEConfig(ConcatConfig):
    """Options of the PoE baseline: Concat's plus the KL weight."""

    kl_weight: float = 0.05
    """weight of KL(N(mu, var) || N(0, I)) of the fused posterior"""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("kl_weight", self.kl_weight, allow_zero=True)


class FusionMethod(Method):
    """Shared body of PoE (``fusion='poe'``) and Concat (``fusion='concat'``)."""

    policy_only_prefixes: tuple[str, ...] = ()
    momentum_prefixes: tuple[str, ...] = ()

    def __init__(self, spec: ObsSpec, config: ConcatConfig | PoEConfig, fusion: str):
        super().__init__(spec)
        check_choice("fusion", fusion, ("poe", "concat"))
        if fusion == "poe" and not isinstance(config, PoEConfig):
            raise ValueError("fusion='poe' needs a PoEConfig")
        self.name = fusion
        self.fusion = fusion
        cfg = self.config = config
        require_modalities(spec, fusion, 8, 4)
        assert spec.rgb is not None and spec.tactile is not None
        self.pads, self.channels = spec.tactile_pads, spec.tactile_channels
        z = cfg.z_dim
        out = 2 * z if fusion == "poe" else z  # PoE experts output (mu, pre-softplus variance)
        self.vision = VisionEncoder.from_spec(spec, out, cfg.size)
        self.tactile = TactileEncoder.from_spec(spec, out, cfg.size)
        self.fuse_mlp = mlp([2 * z, 2 * z, z]) if fusion == "concat" else None
        self.pair_head = nn.Linear(z, 1)
        self.contact_head = nn.Linear(z, 1)
        self.proprio_dim = proprio_dim(spec, cfg.use_proprio)
        self.feature_dim = z + self.proprio_dim

    def experts(self, e: Tensor) -> tuple[Tensor, Tensor]:
        """Encoder output [B, 2Z] -> (mu [B, Z], var = softplus + 1e-8 [B, Z])."""
        mu, h = e.chunk(2, dim=1)
        return mu, F.softplus(h) + 1e-8

    def fuse(self, ev: Tensor, et: Tensor) -> tuple[Tensor, Tensor | None]:
        """Modality embeddings -> (mean / deterministic z [B, Z], variance [B, Z] or None)."""
        if self.fuse_mlp is not None:
            return self.fuse_mlp(torch.cat([ev, et], dim=1)), None
        (mv, vv), (mt, vt) = self.experts(ev), self.experts(et)
        return product_of_experts(torch.stack([mv, mt], 2), torch.stack([vv, vt], 2), prior=True)

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        mu, _ = self.fuse(self.vision(obs["rgb"]), self.tactile(obs["tactile"]))
        return with_proprio(mu, obs, self.proprio_dim)

    def forward(self, obs: dict[str, Tensor], info: BatchInfo) -> MethodOutput:
        cfg = self.config
        ev, et = self.vision(obs["rgb"]), self.tactile(obs["tactile"])  # each encoder runs once
        b = ev.shape[0]
        mu, var = self.fuse(ev, et)
        out = MethodOutput(features=with_proprio(mu, obs, self.proprio_dim))
        partner = misaligned_partners(info, b, ev.device, cfg.misalign_min_gap)
        mu_u, var_u = self.fuse(ev, et[partner])  # unpaired: image i with touch j(i)
        if (
            var is not None
        ):  # PoE: reparameterised samples for the heads, KL on the paired posterior
            assert var_u is not None
            z = mu + var.sqrt() * torch.randn_like(mu)
            z_u = mu_u + var_u.sqrt() * torch.randn_like(mu_u)
            kl = kl_normal_standard(mu, var)
            assert isinstance(cfg, PoEConfig)
            out.losses["loss_kl"] = cfg.kl_weight * kl
            out.metrics["raw_loss_kl"] = kl.detach()
        else:
            z, z_u = mu, mu_u
        p_logit = self.pair_head(torch.cat([z, z_u])).squeeze(1)
        p_label = torch.cat([torch.ones(b, device=z.device), torch.zeros(b, device=z.device)])
        pair = F.binary_cross_entropy_with_logits(p_logit, p_label)
        c_label = contact_labels(
            obs["tactile"][:, -1:], self.pads, self.channels, cfg.contact_threshold
        )[:, 0]
        c_logit = self.contact_head(z).squeeze(1)
        contact = F.binary_cross_entropy_with_logits(c_logit, c_label)
        out.losses["loss_pair"] = cfg.pair_weight * pair
        out.losses["loss_contact"] = cfg.contact_weight * contact
        out.metrics.update(
            raw_loss_pair=pair.detach(),
            raw_loss_contact=contact.detach(),
            pair_acc=bce_accuracy(p_logit, p_label),
            contact_acc=bce_accuracy(c_logit, c_label),
            contact_rate=c_label.mean(),
        )
        return out

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.config)


def build_poe(spec: ObsSpec, **options: Any) -> FusionMethod:
    """PoE fusion for ``spec``; options: the fields of ``PoEConfig``."""
    return FusionMethod(spec, build_config(PoEConfig, "poe", options), "poe")


def build_concat(spec: ObsSpec, **options: Any) -> FusionMethod:
    """Concat fusion for ``spec``; options: the fields of ``ConcatConfig``."""
    return FusionMethod(spec, build_config(ConcatConfig, "concat", options), "concat")


_CITATION_POE = (
    "M. A. Lee, Y. Zhu, P. Zachares, M. Tan, K. Srinivasan, S. Savarese, L. Fei-Fei, A. "
    "Garg, J. Bohg. \"Making Sense of Vision and Touch: Learning Multimodal Representations "
    "for Contact-Rich Tasks.\" IEEE T-RO 2020, arXiv:1907.13098."
)

_CITATION_CONCAT = (
    "M. A. Lee, Y. Zhu, K. Srinivasan, P. Shah, S. Savarese, L. Fei-Fei, A. Garg, J. Bohg. "
    "\"Making Sense of Vision and Touch: Self-Supervised Learning of Multimodal "
    "Representations for Contact-Rich Tasks.\" ICRA 2019, arXiv:1810.10191."
)

# registry entry: the cpu preset trains the small size, the paper preset the reference size
# the released ViTaS code stacks 9 frames for VTT, PoE and Concat (4 for the others; its
# train.py, docs/reference/released_code_facts.md Q1); the cpu preset keeps 4
_TRAIN_PRESETS = {"paper": {"frame_stack": 9}}

METHODS: tuple[MethodEntry, ...] = (
    MethodEntry(
        "poe", build_poe, "baseline",
        "PoE: product-of-experts Gaussian fusion with prior, KL 0.05, pairing + contact BCE",
        "Table I, PoE (Lee et al. 2019/2020)",
        presets={"cpu": {"size": "small"}, "paper": {"size": "paper"}},
        train_presets=_TRAIN_PRESETS,
        citation=_CITATION_POE,
    ),
    MethodEntry(
        "concat", build_concat, "baseline",
        "Concat: deterministic MLP fusion of vision + touch, pairing + contact BCE",
        "Table I, Concat (Lee et al. 2019/2020)",
        presets={"cpu": {"size": "small"}, "paper": {"size": "paper"}},
        train_presets=_TRAIN_PRESETS,
        citation=_CITATION_CONCAT,
    ),
)
