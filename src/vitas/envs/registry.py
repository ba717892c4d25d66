"""Task registry: a name -> (lazy factory, default options, description, scripted expert).

Factories are given as "module:function" strings so that importing ``vitas.envs`` stays cheap
(robosuite / Gymnasium-Robotics are imported only when one of their tasks is made), which also
keeps environments cheap to create in subprocesses. A task's scripted expert, where it has one,
is declared with the task the same way (``expert="module:Factory"``, ``Factory() -> expert``
with ``expert.reset()`` after ``env.reset`` and ``expert(env) -> action`` each step) with its
episode budget ``expert_max_steps``; ``vitas collect`` finds it here (``make_expert``).
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable, Iterator, Mapping, Sequence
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
    expert: str | None = None  # "package.module:Factory" of the scripted expert, or None
    expert_max_steps: int | None = None  # the expert's episode budget (collection), with expert
    # options added after runs were recorded, with the value that runs recorded without the
    # option ran with (where it differs from today's default, those runs are rebuilt with it)
    added: dict[str, Any] = field(default_factory=dict)

    def load_factory(self) -> Callable[..., gym.Env]:
        return _load(self.factory)

    def load_expert(self) -> Callable[[], Any]:
        if self.expert is None:
            raise ValueError(
                f"task={self.name!r} has no scripted expert; allowed: {', '.join(expert_tasks())}"
            )
        return _load(self.expert)


def _load(ref: str) -> Any:
    mod, name = ref.split(":")
    return getattr(importlib.import_module(mod), name)


_TASKS: dict[str, TaskInfo] = {}


def register_task(
    name: str,
    factory: str,
    defaults: dict[str, Any],
    description: str,
    family: str,
    expert: str | None = None,
    expert_max_steps: int | None = None,
    added: dict[str, Any] | None = None,
) -> None:
    """Register a task under ``name`` (and as the gymnasium id ``vitas/<name>-v0``).

    ``expert`` ("module:Factory") declares the task's scripted expert, ``expert_max_steps`` its
    episode budget (an int >= 1, required with an expert, not allowed without one). ``added``:
    options added to the task after runs were recorded, {option: the value those runs had}
    (each must be an option in ``defaults``); a run record without the option is read as
    having that value (``legacy_options``).
    """
    unknown = sorted(set(added or {}) - set(defaults))
    if unknown:
        raise ValueError(f"task {name!r}: added options {unknown} are not in its defaults")
    for ref, what in ((factory, "factory"), (expert, "expert")):
        if ref is not None and (not isinstance(ref, str) or ref.count(":") != 1):
            raise ValueError(f"{what}={ref!r} is invalid; allowed: 'package.module:name'")
    if expert is None and expert_max_steps is not None:
        raise ValueError(f"task {name!r}: expert_max_steps without an expert")
    if expert is not None and (
        isinstance(expert_max_steps, bool)
        or not isinstance(expert_max_steps, int)
        or expert_max_steps < 1
    ):
        raise ValueError(
            f"expert_max_steps={expert_max_steps!r} is invalid for task {name!r}; "
            "allowed: an integer >= 1 (required with an expert)"
        )
    _TASKS[name] = TaskInfo(
        name, factory, dict(defaults), description, family, expert, expert_max_steps,
        dict(added or {}),
    )
    gym_id = f"vitas/{name}-v0"
    if gym_id not in gym.registry:
        gym.register(id=gym_id, entry_point="vitas.envs:_gym_entry", kwargs={"task": name})


def unregister_task(name: str) -> None:
    """Remove task ``name`` and its gymnasium id (for tests and plugins that register
    temporary tasks); unknown names are ignored."""
    if _TASKS.pop(name, None) is not None:
        gym.registry.pop(f"vitas/{name}-v0", None)


def list_tasks() -> list[str]:
    """Names of every registered task, sorted."""
    return sorted(_TASKS)


def expert_tasks() -> tuple[str, ...]:
    """Names of the tasks that declare a scripted expert, sorted."""
    return tuple(t for t in list_tasks() if _TASKS[t].expert is not None)


def make_expert(task: str) -> Any:
    """A fresh scripted expert of ``task`` (ValueError naming the tasks that have one)."""
    return task_info(task).load_expert()()


class _ExpertTasks(Sequence[str]):
    """Live, read-only view: the tasks with a scripted expert (``expert_tasks()``)."""

    def __getitem__(self, i: Any) -> Any:
        return expert_tasks()[i]

    def __len__(self) -> int:
        return len(expert_tasks())

    def __repr__(self) -> str:
        return repr(expert_tasks())


class _ExpertMaxSteps(Mapping[str, int]):
    """Live, read-only view: task -> its expert's episode budget, for tasks with an expert."""

    def __getitem__(self, task: str) -> int:
        info = task_info(task)
        if info.expert_max_steps is None:
            raise KeyError(task)
        return info.expert_max_steps

    def __iter__(self) -> Iterator[str]:
        return iter(expert_tasks())

    def __len__(self) -> int:
        return len(expert_tasks())

    def __repr__(self) -> str:
        return repr(dict(self))


EXPERT_TASKS: Sequence[str] = _ExpertTasks()
EXPERT_MAX_STEPS: Mapping[str, int] = _ExpertMaxSteps()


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


def recorded_options(task: str, **options: Any) -> dict[str, Any]:
    """``resolve_options`` as a run folder records it: the JSON form (tuples as lists), every
    option of the task with its value, defaults included. A run that keeps this record is
    rebuilt with the same task when a default changes later (``vitas.rl.config.pin_task_options``)."""
    return json.loads(json.dumps(resolve_options(task, **options)))


def pinned_options(task: str, recorded: dict[str, Any], given: Any = ()) -> dict[str, Any]:
    """The options that rebuild the task a run recorded (``recorded_options``), today: every
    recorded option not in ``given`` (names chosen explicitly) whose value differs from the
    task's default now, with its recorded value. Unchanged defaults are left out. A recorded
    option the task no longer has is kept, so that building the task fails with its name
    instead of silently running another task. Used by resume / eval / export of PPO runs
    (``vitas.rl.config.pin_task_options``) and by ``vitas eval-il``."""
    now = recorded_options(task)
    missing = object()
    recorded = legacy_options(task, recorded)
    return {k: v for k, v in recorded.items() if k not in given and now.get(k, missing) != v}


def legacy_options(task: str, recorded: dict[str, Any]) -> dict[str, Any]:
    """A run's option record completed with the options added to the task since it was
    written (``register_task(added=...)``), each with the value such runs had: e.g. a record of
    insertion-easy from before 2026-12-22 has no ``tactile_size``, and those runs had 32."""
    added = json.loads(json.dumps(task_info(task).added))
    return {**{k: v for k, v in added.items() if k not in recorded}, **recorded}


def make(task: str, **options: Any) -> gym.Env:
    """Create one environment of ``task`` (no frame stacking; see ``vitas.envs.wrappers``)."""
    info = task_info(task)
    return info.load_factory()(**resolve_options(task, **options))
