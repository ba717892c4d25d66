"""``state``: the policy conditioned on the low-dimensional observation alone (no images, no touch).

  obs["proprio"] float [B, F, D] (already normalised by the trainer)  ->  features [B, F * D]

The features are the flattened proprioception itself, as in Diffusion Policy's low-dimensional
setting (Chi et al. 2023, the state-based rows: the observation is the global condition). With a
robosuite task's ``object_state=True`` option ``proprio`` also holds the objects' poses, so this is
the privileged-state reference point: it separates what the policy and its trainer can do from
what perception can, e.g. a Diffusion Policy that fails from images but succeeds from state has a
perception problem, one that fails from state has a policy or data problem. Not in the paper.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from torch import Tensor

from vitas.methods.base import BatchInfo, Method, MethodEntry, MethodOutput
from vitas.methods.baselines._common import build_config
from vitas.spec import ObsSpec


@dataclass
class StateConfig:
    """Options of the ``state`` method (none yet: the features are the observation)."""


class StateMethod(Method):
    """Identity encoder of the proprioception: ``encode(obs) = obs["proprio"].flatten(1)``.

    feature_dim = F * D; no parameters, no auxiliary losses.
    """

    name = "state"

    def __init__(self, spec: ObsSpec, config: StateConfig | None = None) -> None:
        super().__init__(spec)
        self.config = config or StateConfig()
        if spec.proprio is None:
            raise ValueError(
                f"method 'state' needs a low-dimensional observation 'proprio' (ObsSpec.proprio), got {spec}"
            )
        self.frames, self.dim = spec.proprio
        self.feature_dim = self.frames * self.dim

    def encode(self, obs: dict[str, Tensor]) -> Tensor:
        """[B, F * D]: the frames' proprioception in order."""
        x = obs["proprio"]
        if x.dim() != 3 or tuple(x.shape[1:]) != (self.frames, self.dim):
            raise ValueError(f"obs['proprio'] must be [B, {self.frames}, {self.dim}], got {tuple(x.shape)}")
        return x.float().flatten(1)

    def forward(self, obs: dict[str, Tensor], info: BatchInfo) -> MethodOutput:
        return MethodOutput(features=self.encode(obs))

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.config)


def build_state(spec: ObsSpec, **options: Any) -> StateMethod:
    return StateMethod(spec, build_config(StateConfig, "state", options))


METHODS: tuple[MethodEntry, ...] = (
    MethodEntry(
        "state", build_state, "reference",
        "the low-dimensional observation (proprio; + object poses with object_state=True) as the features",
        "reference point (Diffusion Policy's state-based setting, Chi et al. 2023); not in the paper",
        presets={"cpu": {}, "paper": {}},  # nothing to size
    ),
)
