"""The method contract: encoders + policy feature + the method's own named auxiliary losses.

The trainers (PPO in ``vitas.rl``, Diffusion Policy in ``vitas.il``) know nothing method-specific:
they call ``method.encode(obs)`` for acting and ``method(obs, info)`` once per minibatch, add
``sum(out.losses.values())`` to their policy loss, and log ``out.metrics`` under ``losses/<name>``.

Observation batches are dicts of tensors on the method's device (see ``vitas.spec``):
  rgb uint8 [B, F, H, W, 3], tactile float32 [B, F, P*C, Ht, Wt], proprio float32 [B, F, D].
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import torch
from torch import Tensor, nn

from vitas.spec import ObsSpec


@dataclass
class BatchInfo:
    """What a method may know about a minibatch besides the observations."""

    update_index: int = 1  # 1-based minibatch update counter; drives the T_switch phases (Eq. 5)
    env_index: Tensor | None = None  # [B] long: which environment each sample came from
    time_step: Tensor | None = None  # [B] long: step index within its episode
    episode_id: Tensor | None = None  # [B] long: episode counter of that environment


@dataclass
class MethodOutput:
    """Result of one training forward pass of a method.

    features: [B, feature_dim] policy features (gradients flow into the encoders).
    losses:   named scalar loss terms, already weighted; the trainer minimises their sum.
              Names start with ``loss_`` (e.g. ``loss_con``, ``loss_recon``, ``loss_kl``).
    metrics:  named scalars for logging only (unweighted copies ``raw_loss_*``, accuracies...).
    """

    features: Tensor
    losses: dict[str, Tensor] = field(default_factory=dict)
    metrics: dict[str, Tensor] = field(default_factory=dict)

    @property
    def total_aux_loss(self) -> Tensor:
        if not self.losses:
            return self.features.new_zeros(())
        return torch.stack(list(self.losses.values())).sum()


class Method(nn.Module):
    """Base class of every representation method. Subclasses set ``feature_dim``.

    Mixed precision: a method whose class sets ``supports_autocast = True`` runs its encoder
    networks under ``self.autocast()`` (bfloat16 when the trainer calls
    ``set_compute_dtype(torch.bfloat16)``) and returns float32 features and losses; the others
    always compute in float32.
    """

    # --- the contract every method fulfils (tests/methods check each registered method) -----
    name: str = "base"
    """registry name (the factory sets it to the name the method was built under)"""
    feature_dim: int
    """size of the policy feature ``encode`` returns (set in ``__init__``)"""
    supports_autocast: bool = False
    """whether the encoders honour ``set_compute_dtype(torch.bfloat16)``"""
    config: Any = None
    """the method's typed config dataclass (``config_dict()`` is its JSON form)"""

    def __init__(self, spec: ObsSpec) -> None:
        super().__init__()
        self.spec = spec
        self.compute_dtype: torch.dtype | None = None  # None: float32 everywhere

    def set_compute_dtype(self, dtype: torch.dtype | None) -> bool:
        """Ask for autocast of the encoders in ``dtype`` (None: float32). Returns whether the
        method honours it (False, and float32 stays, when ``supports_autocast`` is False)."""
        if dtype is not None and not self.supports_autocast:
            self.compute_dtype = None
            return False
        self.compute_dtype = dtype
        return True

    def autocast(self) -> torch.autocast:
        """Autocast context for the encoder networks (disabled unless a compute dtype is set)."""
        try:
            dev = next(self.parameters()).device.type
        except StopIteration:
            dev = "cpu"
        dtype = self.compute_dtype
        return torch.autocast(device_type=dev, dtype=dtype, enabled=dtype is not None)

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        """Policy features [B, feature_dim] for acting (no auxiliary losses)."""
        raise NotImplementedError

    def forward(self, obs: dict[str, Tensor], info: BatchInfo) -> MethodOutput:
        """Features plus named auxiliary losses, from ONE encoder forward pass."""
        raise NotImplementedError

    def config_dict(self) -> dict[str, Any]:
        """JSON-serialisable constructor arguments (saved in run folders / checkpoints)."""
        return {}

    def minibatch_segment(self) -> int:
        """Length of the contiguous trajectory segments (one environment, consecutive steps)
        that trainers must build this method's minibatches from; 0 (the default): any samples
        (PPO shuffles them). The time-contrastive ablation needs its temporal neighbours in the
        same minibatch."""
        return 0

    def check_minibatch_size(self, minibatch_size: int) -> None:
        """Raise ValueError if this method cannot train on minibatches of ``minibatch_size``
        samples (e.g. ViTaS needs K <= minibatch size). Trainers call it before training."""
        if minibatch_size < 1:
            raise ValueError(f"minibatch_size={minibatch_size} is invalid; allowed: >= 1")


# the families a method declares (``vitas methods list`` groups by them)
FAMILIES = {
    "vitas": "ViTaS and its named variants (paper default; released-code behaviour)",
    "ablation": "ViTaS ablations (Table V)",
    "baseline": "the paper's comparison methods (Table I)",
    "il-baseline": "the Diffusion Policy baselines' encoders (Table II)",
    "reference": "reference points without auxiliary losses",
}


@dataclass(frozen=True)
class MethodEntry:
    """Everything the registry knows about a method, declared next to its implementation.

    ``build(spec, **options) -> Method`` validates its options (ValueError). ``presets`` maps a
    training preset name (``cpu``, ``paper``) to the options that preset gives this method; the
    ``paper`` preset gives every method its paper size. Family modules list their entries in a
    module-level ``METHODS`` tuple, which ``vitas.methods.registry`` collects.
    """

    name: str
    build: Callable[..., Method]
    family: str
    description: str
    reference: str
    presets: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    citation: str = ""
    """the paper to cite for this method (authors, title, venue/year, arXiv id)"""
    train_presets: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """training settings (``TrainConfig`` fields) a preset gives a run of this method, under the
    user's flags; e.g. the released code stacks 9 frames for VTT, PoE and Concat:
    ``{"paper": {"frame_stack": 9}}``"""

    def __post_init__(self) -> None:
        if not self.name or any(c.isspace() for c in self.name):
            raise ValueError(f"method name {self.name!r} is invalid; allowed: a non-empty word")
        if self.family not in FAMILIES:
            raise ValueError(f"family={self.family!r} of method {self.name!r} is invalid; allowed: "
                             f"{' | '.join(FAMILIES)}")
        for attr in ("presets", "train_presets"):
            frozen = {k: MappingProxyType(dict(v)) for k, v in getattr(self, attr).items()}
            object.__setattr__(self, attr, MappingProxyType(frozen))

    def preset_options(self, preset: str) -> dict[str, Any]:
        """The options training preset ``preset`` passes to ``build`` (a copy; {} if none)."""
        return dict(self.presets.get(preset, {}))

    def preset_train_options(self, preset: str) -> dict[str, Any]:
        """The training settings preset ``preset`` gives runs of this method (a copy)."""
        return dict(self.train_presets.get(preset, {}))
