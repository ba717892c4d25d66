"""Wrappers shared by every task: observation noise and frame stacking (``vitas.envs.make_env``
applies them).

Observation noise (the paper's "noise level", Sec. IV-B2 / Fig. 6: Gaussian noise on the visual and
tactile observations), with ``level`` = sigma relative to each modality's scale:
  rgb'     = clip(round(rgb + N(0, (level * 255)^2)), 0, 255) as uint8
             (i.e. sigma = level on the [0, 1] image scale the encoders see)
  tactile' = tactile + N(0, (level * s)^2)     s = the env's ``tactile_scale``: what a firm grasp
                                               reads in its tactile unit (docs/envs.md, "Tactile
                                               scale"; 1 if the env declares none)
  proprio  is left unchanged.
Noise is drawn from the wrapper's own generator; ``reset(seed=s)`` re-seeds it from ``s``, so the
same seed gives the same noisy observations.

Frame stacking: every key of the dict observation gets a new leading axis of ``num_frames``
(oldest first, newest last): rgb [F, H, W, 3], tactile [F, P*C, Ht, Wt], proprio [F, D]. ``reset``
fills the stack with copies of the first observation.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import FrameStackObservation

_NOISE_SEED_SALT = 0x5EED


class ObservationNoise(gym.ObservationWrapper):
    """Gaussian noise on ``rgb`` and ``tactile`` (see module docstring for the exact definition)."""

    def __init__(
        self,
        env: gym.Env,
        level: float,
        seed: int | None = None,
        keys: tuple[str, ...] = ("rgb", "tactile"),
    ) -> None:
        """``keys``: which observation keys get noise (a physics-only env passes ("tactile",) so its
        all-zero rgb stays zero)."""
        level = float(level)
        if not np.isfinite(level) or level < 0:
            raise ValueError(f"noise level must be a finite number >= 0, got {level!r}")
        super().__init__(env)
        bad = set(keys) - {"rgb", "tactile"}
        if bad:
            raise ValueError(f"ObservationNoise keys must be 'rgb' and/or 'tactile', got {keys}")
        self.level = level
        self.keys = tuple(keys)
        try:  # sigma of the touch noise = level x a firm grasp's reading, like level x the image range
            self.tactile_scale = float(env.get_wrapper_attr("tactile_scale"))
        except AttributeError:
            self.tactile_scale = 1.0
        space = env.observation_space
        if (
            level > 0
            and "tactile" in self.keys
            and isinstance(space, gym.spaces.Dict)
            and "tactile" in space.spaces
        ):
            tac = space["tactile"]  # noise leaves any bounded range (e.g. real16's [0, 1])
            self.observation_space = gym.spaces.Dict(
                {**space.spaces, "tactile": gym.spaces.Box(-np.inf, np.inf, tac.shape, np.float32)}
            )
        self._rng = np.random.default_rng(None if seed is None else [seed, _NOISE_SEED_SALT])

    @property
    def tactile_channels(self) -> int:
        return int(self.env.get_wrapper_attr("tactile_channels"))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng([seed, _NOISE_SEED_SALT])
        return super().reset(seed=seed, options=options)

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.level == 0.0:
            return observation
        out = dict(observation)
        if "rgb" in out and "rgb" in self.keys:
            rgb = out["rgb"].astype(np.float32)
            rgb += self._rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(
                self.level * 255.0
            )
            out["rgb"] = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
        if "tactile" in out and "tactile" in self.keys:
            tac = out["tactile"]
            noise = self._rng.standard_normal(tac.shape, dtype=np.float32) * np.float32(
                self.level * self.tactile_scale
            )
            out["tactile"] = (tac + noise).astype(np.float32, copy=False)
        return out


def _copy_obs(obs: dict[str, Any]) -> dict[str, np.ndarray]:
    return {k: np.array(v) for k, v in obs.items()}


class FrameStack(FrameStackObservation):
    """Stack the last ``num_frames`` dict observations on a new leading axis per key.

    gymnasium's ``FrameStackObservation`` (``padding_type="reset"``: after a reset every slot
    holds the first observation) over copies of the observations, restricted to Dict
    observations of Box spaces and keeping the ``tactile_channels`` and ``num_frames`` attributes
    callers read. Observation per key [F, *shape], oldest first, keys in the observation space's
    order (gymnasium's Dict space sorts them: proprio, rgb, tactile);
    ``tests/envs/test_wrappers.py`` checks it against an independent reference across resets and
    episode ends, for frame stacks 1 and 4.
    """

    def __init__(self, env: gym.Env, num_frames: int = 4) -> None:
        if isinstance(num_frames, bool) or int(num_frames) != num_frames or num_frames < 1:
            raise ValueError(f"num_frames must be an int >= 1, got {num_frames!r}")
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict):
            raise ValueError(
                f"FrameStack needs a Dict observation space, got {type(space).__name__}"
            )
        for key, sub in space.spaces.items():
            if not isinstance(sub, gym.spaces.Box):
                raise ValueError(f"FrameStack: key {key!r} is not a Box space ({sub})")
        # FrameStackObservation keeps references to the observations it stacks: an env that
        # updates its observation arrays in place would show its newest values in every frame.
        # Stacking copies keeps the frames apart (the in-place case of the equality test).
        super().__init__(
            gym.wrappers.TransformObservation(env, _copy_obs, space),
            stack_size=int(num_frames),
            padding_type="reset",
        )

    @property
    def num_frames(self) -> int:
        return int(self.stack_size)

    @property
    def tactile_channels(self) -> int:
        return int(self.env.get_wrapper_attr("tactile_channels"))
