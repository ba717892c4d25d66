"""Observation spec: each key's modality and shape, declared once (shared by tasks, methods, trainers).

Observation conventions (after the frame-stack wrapper, per environment, no batch dim):
  rgb      uint8   [F, H, W, 3]        F stacked camera frames, channels last (as rendered)
  tactile  float32 [F, P*C, Ht, Wt]    F stacked tactile frames, P pads of C channels each
  proprio  float32 [F, D]              (only for tasks that have it)
  <cam>    uint8   [F, H, W, 3]        extra cameras named in ``cameras`` (same shape as rgb;
                                       e.g. the demonstrations' rgb_wrist / rgb_side)
A batch adds a leading B dimension. Images stay uint8 until the encoder.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym


@dataclass(frozen=True)
class ObsSpec:
    """Shapes of one (frame-stacked) observation, without the batch dimension."""

    rgb: tuple[int, int, int, int] | None  # (F, H, W, 3)
    tactile: tuple[int, int, int, int] | None  # (F, P*C, Ht, Wt)
    tactile_channels: int = 3  # C: channels per pad (3 for simulated pads, 1 for the real 16x16 sensor)
    proprio: tuple[int, int] | None = None  # (F, D)
    cameras: tuple[str, ...] = ()  # extra camera keys, each uint8 (F, H, W, 3) like rgb

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        if self.cameras:
            if self.rgb is None:
                raise ValueError(f"extra cameras {self.cameras} need the head camera 'rgb' (its shape)")
            bad = [c for c in self.cameras if not isinstance(c, str) or c in ("rgb", "tactile", "proprio")]
            if bad or len(set(self.cameras)) != len(self.cameras):
                raise ValueError(f"cameras={self.cameras!r} is invalid; allowed: distinct new key names")
        if self.rgb is not None and (len(self.rgb) != 4 or self.rgb[-1] != 3):
            raise ValueError(f"rgb shape must be (F, H, W, 3), got {self.rgb}")
        if self.tactile is not None:
            if len(self.tactile) != 4:
                raise ValueError(f"tactile shape must be (F, P*C, H, W), got {self.tactile}")
            if self.tactile_channels < 1 or self.tactile[1] % self.tactile_channels:
                raise ValueError(
                    f"tactile channel dim {self.tactile[1]} is not a multiple of "
                    f"tactile_channels={self.tactile_channels}"
                )
        if self.proprio is not None and len(self.proprio) != 2:
            raise ValueError(f"proprio shape must be (F, D), got {self.proprio}")

    @property
    def frames(self) -> int:
        for s in (self.rgb, self.tactile, self.proprio):
            if s is not None:
                return s[0]
        raise ValueError("empty ObsSpec")

    @property
    def camera_keys(self) -> tuple[str, ...]:
        """Every camera key, head camera first: ("rgb", *cameras), or () without rgb."""
        return () if self.rgb is None else ("rgb", *self.cameras)

    @property
    def tactile_pads(self) -> int:
        """P, the number of tactile pads."""
        return 0 if self.tactile is None else self.tactile[1] // self.tactile_channels

    @classmethod
    def from_json(cls, d: dict) -> ObsSpec:
        """From ``asdict(spec)`` as a run folder stores it (JSON: shapes as lists)."""
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})

    @classmethod
    def from_space(cls, space: gym.spaces.Dict, tactile_channels: int = 3) -> ObsSpec:
        """Build from a frame-stacked Dict observation space (keys rgb / tactile / proprio)."""
        if not isinstance(space, gym.spaces.Dict):
            raise ValueError(f"expected a Dict observation space, got {type(space).__name__}")
        shp = {k: tuple(int(d) for d in v.shape) for k, v in space.spaces.items()}
        return cls(
            rgb=shp.get("rgb"),  # type: ignore[arg-type]
            tactile=shp.get("tactile"),  # type: ignore[arg-type]
            tactile_channels=tactile_channels,
            proprio=shp.get("proprio"),  # type: ignore[arg-type]
        )
