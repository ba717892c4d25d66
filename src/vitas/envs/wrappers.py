"""Wrappers shared by every task: observation noise, frame stacking, and ``make_env``.

Observation noise (the paper's "noise level", Sec. 5 / Fig. 5: Gaussian noise on the visual and
tactile observations), with ``level`` = sigma relative to each modality's scale:
  rgb'     = clip(round(rgb + N(0, (level * 255)^2)), 0, 255) as uint8
             (i.e. sigma = level on the [0, 1] image scale the encoders see)
  tactile' = tactile + N(0, level^2)           (in the symlog units of the observation)
  proprio  is left unchanged.
Noise is drawn from the wrapper's own generator; ``reset(seed=s)`` re-seeds it from ``s``, so the
same seed gives the same noisy observations.

Frame stacking: every key of the dict observation gets a new leading axis of ``num_frames``
(oldest first, newest last): rgb [F, H, W, 3], tactile [F, P*C, Ht, Wt], proprio [F, D]. ``reset``
fills the stack with copies of the first observation.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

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
            noise = self._rng.standard_normal(tac.shape, dtype=np.float32) * np.float32(self.level)
            out["tactile"] = (tac + noise).astype(np.float32, copy=False)
        return out


class FrameStack(gym.Wrapper):
    """Stack the last ``num_frames`` dict observations on a new leading axis per key."""

    def __init__(self, env: gym.Env, num_frames: int = 4) -> None:
        if int(num_frames) != num_frames or num_frames < 1:
            raise ValueError(f"num_frames must be an int >= 1, got {num_frames!r}")
        super().__init__(env)
        space = env.observation_space
        if not isinstance(space, gym.spaces.Dict):
            raise ValueError(
                f"FrameStack needs a Dict observation space, got {type(space).__name__}"
            )
        self.num_frames = int(num_frames)
        spaces = {}
        for key, sub in space.spaces.items():
            if not isinstance(sub, gym.spaces.Box):
                raise ValueError(f"FrameStack: key {key!r} is not a Box space ({sub})")
            low = np.repeat(sub.low[None], self.num_frames, axis=0)
            high = np.repeat(sub.high[None], self.num_frames, axis=0)
            spaces[key] = gym.spaces.Box(low=low, high=high, dtype=sub.dtype)
        self.observation_space = gym.spaces.Dict(spaces)
        self._frames: dict[str, deque] = {}

    @property
    def tactile_channels(self) -> int:
        return int(self.env.get_wrapper_attr("tactile_channels"))

    def _stacked(self) -> dict[str, np.ndarray]:
        return {k: np.stack(list(q), axis=0) for k, q in self._frames.items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._frames = {
            k: deque([np.array(v) for _ in range(self.num_frames)], maxlen=self.num_frames)
            for k, v in obs.items()
        }
        return self._stacked(), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        for k, v in obs.items():
            self._frames[k].append(np.array(v))
        return self._stacked(), reward, terminated, truncated, info


def make_env(task: str, frame_stack: int = 4, seed: int | None = None, **options: Any) -> gym.Env:
    """``vitas.envs.make(task, **options)`` wrapped in ``FrameStack(frame_stack)``.

    With ``seed``, the action space is seeded and the env is reset once with that seed (later
    ``reset()`` calls without a seed continue the seeded stream). Module-level function: use
    ``functools.partial(make_env, task, seed=i, ...)`` as a gymnasium vector-env thunk.
    """
    from vitas.envs import make

    env = FrameStack(make(task, **options), num_frames=frame_stack)
    if seed is not None:
        env.action_space.seed(seed)
        env.reset(seed=seed)
    return env
