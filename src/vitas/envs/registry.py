"""Task registry: a name -> (lazy factory, default options, description).

Factories are given as "module:function" strings so that importing ``vitas.envs`` stays cheap
(robosuite / Gymnasium-Robotics are imported only when one of their tasks is made), which also
keeps environments cheap to create in subprocesses.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym


@dataclass(frozen=True)
class TaskInfo:
    name: str
    factory: str  # "package.module:function"; function(**options) -> gymnasium.Env
    defaults: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    family: str = ""  # "mujoco" | "robosuite" | "hand"

    def load_factory(self) -> Callable[..., gym.Env]:
        mod, fn = self.factory.split(":")
        return getattr(importlib.import_module(mod), fn)


_TASKS: dict[str, TaskInfo] = {}


def register_task(
    name: str, factory: str, defaults: dict[str, Any], description: str, family: str
) -> None:
    """Register a task under ``name`` (and as the gymnasium id ``vitas/<name>-v0``)."""
    _TASKS[name] = TaskInfo(name, factory, dict(defaults), description, family)
    gym_id = f"vitas/{name}-v0"
    if gym_id not in gym.registry:
        gym.register(id=gym_id, entry_point="vitas.envs:_gym_entry", kwargs={"task": name})


def list_tasks() -> list[str]:
    """Names of every registered task, sorted."""
    return sorted(_TASKS)


def task_info(task: str) -> TaskInfo:
    if task not in _TASKS:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(list_tasks())}")
    return _TASKS[task]


def resolve_options(task: str, **options: Any) -> dict[str, Any]:
    """Defaults of ``task`` updated by ``options``; unknown option names are a ValueError."""
    info = task_info(task)
    unknown = sorted(set(options) - set(info.defaults))
    if unknown:
        raise ValueError(
            f"unknown option(s) {unknown} for task {task!r}; valid options: "
            f"{', '.join(f'{k}={v!r}' for k, v in info.defaults.items())}"
        )
    return {**info.defaults, **options}


def make(task: str, **options: Any) -> gym.Env:
    """Create one environment of ``task`` (no frame stacking; see ``vitas.envs.wrappers``)."""
    info = task_info(task)
    return info.load_factory()(**resolve_options(task, **options))
