"""The tactile simulation suite: ``make(task, **options)`` and ``list_tasks()``.

Each task family lives in its own module and registers its tasks at import time; those modules
import their simulator (robosuite, Gymnasium-Robotics) only inside the factories, so importing
``vitas.envs`` is cheap.

Observation of one environment step (before frame stacking), a dict:
  "rgb"      uint8   [H, W, 3]          one camera frame (H = W = image_size, default 64)
  "tactile"  float32 [P*C, 32, 32]      P pads of C channels (pad-major: pad 0's C channels first)
  "proprio"  float32 [D]                where the task has it
``info["is_success"]`` is a bool on every step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

# Task families register themselves on import (each keeps its simulator import lazy).
import vitas.envs.block_spin
import vitas.envs.hand
import vitas.envs.insertion
import vitas.envs.insertion_m3l
import vitas.envs.mobile_catch
import vitas.envs.robosuite
from vitas.envs.registry import (
    EXPERT_MAX_STEPS,
    EXPERT_TASKS,
    TaskInfo,
    expert_tasks,
    list_tasks,
    make,
    make_expert,
    register_task,
    resolve_options,
    task_info,
    unregister_task,
)
from vitas.envs.wrappers import FrameStack


def import_simulators() -> dict[str, str]:
    """Import every simulator the task families use, without their import-time chatter
    (robosuite's macro-file / robosuite_models / mink warnings, Gymnasium-Robotics' Adroit
    notice); returns their versions. The set-up runs it to check the installation."""
    import mujoco

    robosuite = vitas.envs.robosuite.patches._import_robosuite()
    vitas.envs.hand._import_gymnasium_robotics()
    import gymnasium_robotics

    return {"mujoco": mujoco.__version__, "robosuite": robosuite.__version__,
            "gymnasium_robotics": gymnasium_robotics.__version__}


def make_env(task: str, frame_stack: int = 4, seed: int | None = None, **options: Any) -> gym.Env:
    """``make(task, **options)`` wrapped in ``FrameStack(frame_stack)``.

    With ``seed``, the action space is seeded and the env is reset once with that seed (later
    ``reset()`` calls without a seed continue the seeded stream). Module-level function: use
    ``functools.partial(make_env, task, seed=i, ...)`` as a gymnasium vector-env thunk.
    """
    env = FrameStack(make(task, **options), num_frames=frame_stack)
    if seed is not None:
        env.action_space.seed(seed)
        env.reset(seed=seed)
    return env


def _gym_entry(task: str, render_mode: str | None = None, **options: Any) -> gym.Env:
    """Entry point behind the gymnasium ids ``vitas/<task>-v0``.

    Every task renders its camera frame with ``render()`` ("rgb_array" mode) whatever the mode.
    """
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"render_mode={render_mode!r} is not supported; valid: None, 'rgb_array'")
    env = make(task, **options)
    if render_mode is not None:
        env.unwrapped.render_mode = render_mode
    return env


__all__ = [
    "EXPERT_MAX_STEPS",
    "EXPERT_TASKS",
    "TaskInfo",
    "expert_tasks",
    "import_simulators",
    "list_tasks",
    "make",
    "make_env",
    "make_expert",
    "register_task",
    "resolve_options",
    "task_info",
    "unregister_task",
]
