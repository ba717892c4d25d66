"""Task registry: scripted experts declared with their tasks, gymnasium ids vitas/<task>-v0."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import vitas.envs as venvs
from vitas.envs.registry import register_task
from vitas.envs.robosuite import TASKS as ROBOSUITE_TASKS
from vitas.envs.wrappers import ObservationNoise


# ---------------------------------------------------------------------------------- experts
def test_tasks_with_experts_are_exactly_those_declared():
    declared = {t.name for t in ROBOSUITE_TASKS.values() if t.expert is not None}
    assert declared == {"stack", "wipe", "assembly"}  # the IL tasks of Table II
    assert set(venvs.expert_tasks()) == declared
    assert list(venvs.EXPERT_TASKS) == sorted(declared)
    assert dict(venvs.EXPERT_MAX_STEPS) == {"stack": 160, "wipe": 300, "assembly": 320}
    for task in venvs.list_tasks():
        info = venvs.task_info(task)
        assert (info.expert is None) == (task not in declared), task
        assert (info.expert_max_steps is None) == (info.expert is None), task


@pytest.mark.parametrize("task", ["stack", "wipe", "assembly"])
def test_make_expert_gives_a_fresh_expert_of_the_declared_class(task):
    from vitas.envs.robosuite import experts

    cls = {
        "stack": experts.StackExpert,
        "wipe": experts.WipeExpert,
        "assembly": experts.AssemblyExpert,
    }[task]
    a, b = venvs.make_expert(task), venvs.make_expert(task)
    assert type(a) is cls and a is not b
    assert callable(a) and callable(a.reset)


def test_task_without_expert_is_a_clear_error():
    with pytest.raises(
        ValueError, match=r"task='lift' has no scripted expert; allowed: assembly, stack, wipe"
    ):
        venvs.make_expert("lift")
    with pytest.raises(KeyError):
        venvs.EXPERT_MAX_STEPS["lift"]
    with pytest.raises(ValueError, match="unknown task"):
        venvs.make_expert("nope")


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"expert": "no_colon"}, "expert="),
        ({"expert": "m:F"}, "expert_max_steps=None"),
        ({"expert": "m:F", "expert_max_steps": 0}, "expert_max_steps=0"),
        ({"expert_max_steps": 10}, "without an expert"),
    ],
)
def test_register_task_rejects_bad_expert_declarations(kwargs, word):
    with pytest.raises(ValueError, match=word):
        register_task("toy-bad", "m:f", {}, "toy", "mujoco", **kwargs)
    assert "toy-bad" not in venvs.list_tasks()


# ------------------------------------------------------------------------- gymnasium ids
def _identity(env: gym.Env, task: str) -> tuple:
    """What tells the tasks of a family apart, read from a made environment."""
    family, inner = venvs.task_info(task).family, env.unwrapped
    noise, e = 0.0, env
    while isinstance(e, gym.Wrapper):
        if isinstance(e, ObservationNoise):
            noise = e.level
        e = e.env
    if family == "robosuite":
        return (inner.task.name, noise)
    if task == "block-spin":
        return (inner.config.axis, inner.config.success_angle, noise)
    if family == "hand":
        return (inner.config.object, inner.config.random_target, noise)
    if task == "mobile-catch":
        return (inner.objects, inner.max_episode_steps, noise)
    return (inner.peg_shapes, inner.max_episode_steps, inner.clearance, noise)


M3L_SHAPES = ("square", "triangle", "horizontal", "vertical", "trapezoidal", "rhombus")
EXPECTED_IDENTITY = {
    "insertion": (M3L_SHAPES, 300, 0.00125, 0.0),
    "insertion-noisy": (M3L_SHAPES, 300, 0.00125, 0.3),
    "insertion-classic": (("box", "cylinder", "hexagon", "rect"), 300, 0.0015, 0.0),
    "insertion-easy": (("box",), 120, 0.004, 0.0),
    "egg-rotate": ("egg", False, 0.0),
    "block-rotate": ("block", False, 0.0),
    "pen-rotate": ("pen", False, 0.0),
    "pen-rotate-random": ("pen", True, 0.0),
    **{t: (t, 0.0) for t in ROBOSUITE_TASKS},
    "mobile-catch": (("box", "cylinder", "sphere", "ellipsoid", "capsule"), 63, 0.0),
    "block-spin": ("z", math.pi, 0.0),
}


def test_every_task_has_a_gymnasium_id():
    # other test modules register a test-only task (tests/rl/_toys.py) in the same process
    from tests.rl._toys import TOY_TASK

    tasks = set(venvs.list_tasks()) - {TOY_TASK}
    assert set(EXPECTED_IDENTITY) == tasks
    ids = {i for i in gym.registry if i.startswith("vitas/")} - {f"vitas/{TOY_TASK}-v0"}
    assert ids == {f"vitas/{t}-v0" for t in tasks}


@pytest.mark.parametrize("task", sorted(EXPECTED_IDENTITY))
def test_gymnasium_make_makes_that_task(task):
    env = gym.make(f"vitas/{task}-v0", render_camera=False)
    try:
        assert env.spec.id == f"vitas/{task}-v0"
        assert _identity(env, task) == EXPECTED_IDENTITY[task]
        assert env.get_wrapper_attr("tactile_channels") in (1, 3)
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        assert isinstance(info["is_success"], bool)
        assert not obs["rgb"].any()  # the option reached the task: physics only
    finally:
        env.close()


def test_gymnasium_make_rejects_a_render_mode_it_cannot_give():
    with pytest.raises(ValueError, match="render_mode='human'"):
        gym.make("vitas/insertion-easy-v0", render_mode="human")
    env = gym.make("vitas/insertion-easy-v0", render_mode="rgb_array", image_size=32)
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (32, 32, 3) and frame.dtype == np.uint8 and frame.any()
    finally:
        env.close()
