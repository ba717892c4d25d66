"""The options every task family has (vitas.envs.options): one range, one message, every family."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import vitas.envs as venvs
from vitas.envs.options import (
    COMMON_OPTIONS,
    IMAGE_SIZE_RANGE,
    MAX_EPISODE_STEPS_RANGE,
    NOISE_RANGE,
    check_common_options,
)

# one task per family; validation happens before any simulator is built
FAMILY_TASKS = {"mujoco": "insertion-easy", "robosuite": "lift", "hand": "egg-rotate"}

BAD = [
    ("image_size", 15, "option image_size=15 is invalid; allowed: an integer in [16, 512]"),
    ("image_size", 513, "option image_size=513 is invalid; allowed: an integer in [16, 512]"),
    ("image_size", 64.0, "option image_size=64.0 is invalid; allowed: an integer in [16, 512]"),
    ("image_size", True, "option image_size=True is invalid; allowed: an integer in [16, 512]"),
    ("noise", -0.1, "option noise=-0.1 is invalid; allowed: a finite number in [0.0, 1.0]"),
    ("noise", 1.5, "option noise=1.5 is invalid; allowed: a finite number in [0.0, 1.0]"),
    ("noise", math.nan, "option noise=nan is invalid; allowed: a finite number in [0.0, 1.0]"),
    ("noise", "0.3", "option noise='0.3' is invalid; allowed: a finite number in [0.0, 1.0]"),
    ("render_camera", 1, "option render_camera=1 is invalid; allowed: True | False"),
    ("render_camera", "yes", "option render_camera='yes' is invalid; allowed: True | False"),
    (
        "max_episode_steps",
        0,
        "option max_episode_steps=0 is invalid; allowed: an integer in [1, 100000]",
    ),
    (
        "max_episode_steps",
        100_001,
        "option max_episode_steps=100001 is invalid; allowed: an integer in [1, 100000]",
    ),
    (
        "max_episode_steps",
        2.5,
        "option max_episode_steps=2.5 is invalid; allowed: an integer in [1, 100000]",
    ),
]


def test_every_family_has_the_common_options():
    # the built-in tasks (tests and examples register plugin tasks of their own)
    builtin = [t for t in venvs.list_tasks() if venvs.task_info(t).factory.startswith("vitas.")]
    for task in builtin:
        assert set(COMMON_OPTIONS) <= set(venvs.task_info(task).defaults), task
    assert {venvs.task_info(t).family for t in builtin} == set(FAMILY_TASKS)


@pytest.mark.parametrize("name, value, message", BAD, ids=[f"{n}={v!r}" for n, v, _ in BAD])
def test_every_family_rejects_the_same_value_with_the_same_message(name, value, message):
    good = {"image_size": 64, "noise": 0.0, "render_camera": True, "max_episode_steps": 10}
    with pytest.raises(ValueError) as ref:
        check_common_options(**{**good, name: value})
    assert str(ref.value) == message
    for task in FAMILY_TASKS.values():
        with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
            venvs.make(task, **{name: value})


def test_range_ends_are_valid_and_values_come_back_plain():
    lo = check_common_options(
        IMAGE_SIZE_RANGE[0], NOISE_RANGE[0], False, MAX_EPISODE_STEPS_RANGE[0]
    )
    assert lo == {"image_size": 16, "noise": 0.0, "render_camera": False, "max_episode_steps": 1}
    hi = check_common_options(
        np.int64(IMAGE_SIZE_RANGE[1]),
        np.float32(NOISE_RANGE[1]),
        np.bool_(True),
        np.int32(MAX_EPISODE_STEPS_RANGE[1]),
    )
    assert hi == {
        "image_size": 512,
        "noise": 1.0,
        "render_camera": True,
        "max_episode_steps": 100_000,
    }
    assert [type(v) for v in hi.values()] == [int, float, bool, int]
    assert check_common_options(64, 1, True, 5)["noise"] == 1.0  # an int level is a number


def test_pinned_options_are_the_recorded_values_whose_default_changed():
    """A run's record (every option as trained) against today's defaults: only the options
    that were not given and whose value differs are pinned, with the recorded value; a recorded
    option the task no longer has is kept (building the task then fails with its name)."""
    from vitas.envs.registry import make, pinned_options, recorded_options

    now = recorded_options("insertion-easy")
    assert pinned_options("insertion-easy", now) == {}
    old = {**now, "image_size": 64, "noise": 0.05, "peg_shapes": list(now["peg_shapes"])}
    assert pinned_options("insertion-easy", old) == {"image_size": 64, "noise": 0.05}
    assert pinned_options("insertion-easy", old, given={"noise": 0.1}) == {"image_size": 64}
    assert pinned_options("insertion-easy", old, given=["image_size", "noise"]) == {}
    # an option added since (insertion-easy's tactile_size, 2026-12-22): a record without it is
    # read with the value the task declares for older runs (32), which differs from today's 16
    before = {k: v for k, v in now.items() if k != "tactile_size"}
    assert pinned_options("insertion-easy", before) == {"tactile_size": 32}
    assert pinned_options("insertion-easy", before, given={"tactile_size": 16}) == {}
    assert pinned_options("insertion-classic", {}) == {}  # its default is the old value
    gone = {**now, "retired_option": 3}
    assert pinned_options("insertion-easy", gone) == {"retired_option": 3}
    with pytest.raises(ValueError, match="retired_option"):
        make("insertion-easy", **pinned_options("insertion-easy", gone))


def test_added_options_must_be_task_options_and_old_runs_without_a_record_get_them():
    from vitas.envs.registry import register_task, task_info, unregister_task
    from vitas.rl.config import pin_task_options

    with pytest.raises(ValueError, match="added options"):
        register_task("tmp-task", "m:f", {"a": 1}, "", "mujoco", added={"b": 2})
    unregister_task("tmp-task")
    assert task_info("insertion-easy").added == {"tactile_size": 32}
    # a run folder from before 2026-12-21 has no option record: camera from its spec, touch 32
    cfg = pin_task_options({"task": "insertion-easy", "env_options": []}, {"rgb": [4, 64, 64, 3]})
    assert cfg["env_options"] == ["image_size=64", "tactile_size=32"]
    cfg = pin_task_options({"task": "insertion-easy", "env_options": ["tactile_size=16"]},
                           {"rgb": [4, 32, 32, 3]})
    assert cfg["env_options"] == ["tactile_size=16", "image_size=32"]
    # where the checkpoint's spec has the touch, its grid is pinned from it (as the camera)
    spec = {"rgb": [4, 32, 32, 3], "tactile": [4, 6, 16, 16]}
    cfg = pin_task_options({"task": "insertion-easy", "env_options": []}, spec)
    assert cfg["env_options"] == ["image_size=32", "tactile_size=16"]
    spec = {"rgb": [4, 64, 64, 3], "tactile": [4, 6, 32, 32]}
    assert pin_task_options({"task": "insertion-easy"}, spec)["env_options"] == [
        "image_size=64", "tactile_size=32"]
    # a task without the option is left alone
    spec = {"rgb": [4, 64, 64, 3], "tactile": [4, 6, 32, 32]}
    assert pin_task_options({"task": "insertion", "env_options": []}, spec)["env_options"] == [
        "image_size=64"]
