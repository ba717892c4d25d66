"""Options of the robosuite task family (``vitas.envs.make(task, **options)``)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from vitas.envs.options import check_common_options
from vitas.envs.robosuite.tasks import FRONT_CAMERA, TACTILE_MODELS, RobosuiteTask


@dataclass(frozen=True)
class RobosuiteOptions:
    """Options every task of this family accepts (``vitas.envs.make(task, **options)``)."""

    image_size: int = 64
    """H = W of the rgb observation, in [16, 512]"""
    noise: float = 0.0
    """Gaussian observation noise level (vitas.envs.wrappers.ObservationNoise), in [0, 1]"""
    render_camera: bool = True
    """False: physics-only benchmarking mode, rgb is all zeros and nothing is rendered"""
    max_episode_steps: int = 200
    """episode length in control steps (truncation); task default = the task's horizon"""
    camera: str = FRONT_CAMERA
    """camera name, one of the model's cameras (vitas_front, agentview, frontview, ...)"""
    tactile_model: str = "pad32"
    """"pad32" (simulated 32x32 pad, 3 channels) | "real16" (model of the real 16x16x1 sensor)"""
    terminate_on_success: bool = False
    """end the episode (terminated=True) at the first successful step"""
    reward_shaping: bool = True
    """robosuite's dense shaped reward (False: its sparse reward)"""
    light_robot: bool = True
    """draw arm links / mounts with convex hulls of their collision meshes (~10x fewer
    triangles, much faster on a software renderer) and Wipe's round dirt markers as squares of
    the same area; False: robosuite's full visual meshes and markers"""
    seed: int | None = None
    """seed of robosuite's rng at construction (reset(seed=...) reseeds it)"""
    object_state: bool = False
    """append robosuite's ``object-state`` (object poses and gripper-to-object vectors, e.g.
    Stack: cube A / B position and quaternion, gripper-to-A, gripper-to-B, A-to-B; 23 values) to
    ``proprio``. Privileged simulator state, as in robomimic's low-dim data sets: a diagnostic
    that separates the policy from perception, not the paper's input"""

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> ValueError:
            return ValueError(
                f"option {name}={getattr(self, name)!r} is invalid; allowed: {allowed}"
            )

        check_common_options(
            self.image_size, self.noise, self.render_camera, self.max_episode_steps
        )
        for name in ("terminate_on_success", "reward_shaping", "light_robot", "object_state"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise bad(name, "True or False")
        if not isinstance(self.camera, str) or not self.camera:
            raise bad("camera", "a camera name of the model (checked when the model is built)")
        if self.tactile_model not in TACTILE_MODELS:
            raise bad("tactile_model", " | ".join(TACTILE_MODELS))
        if self.seed is not None and (
            isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer))
        ):
            raise bad("seed", "None or an int")


def _defaults(task: RobosuiteTask) -> dict[str, Any]:
    d = {f.name: f.default for f in fields(RobosuiteOptions)}
    d["max_episode_steps"] = task.horizon
    return d
