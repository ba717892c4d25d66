"""Walks EVERY registered task (mujoco_playground style): the observation contract per task.

Families other than "mujoco" (robosuite, Shadow hand) are marked slow: their scenes take seconds.
"""

from __future__ import annotations

import numpy as np
import pytest

import vitas  # noqa: F401
import vitas.envs as E

N_STEPS = 50


def _params():
    out = []
    for t in E.list_tasks():
        marks = [] if E.task_info(t).family == "mujoco" else [pytest.mark.slow]
        out.append(pytest.param(t, marks=marks, id=t))
    return out


def _check_obs(env, obs, c):
    space = env.observation_space
    assert {"rgb", "tactile"} <= set(obs) and set(obs) <= {"rgb", "tactile", "proprio"}
    assert set(obs) == set(space.spaces)
    rgb, tac = obs["rgb"], obs["tactile"]
    assert (
        rgb.dtype == np.uint8
        and rgb.ndim == 3
        and rgb.shape[2] == 3
        and rgb.shape[0] == rgb.shape[1]
    )
    assert tac.dtype == np.float32 and tac.ndim == 3 and tac.shape[0] % c == 0
    assert np.isfinite(tac).all()
    if "proprio" in obs:
        assert obs["proprio"].dtype == np.float32 and obs["proprio"].ndim == 1
        assert np.isfinite(obs["proprio"]).all()
    for k, v in obs.items():
        assert v.shape == space[k].shape, (k, v.shape, space[k].shape)


@pytest.mark.parametrize("task", _params())
def test_walk_task(task):
    env = E.make(task)
    try:
        c = int(env.get_wrapper_attr("tactile_channels"))
        assert c in (1, 3)
        assert isinstance(env.action_space, __import__("gymnasium").spaces.Box)
        assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
        obs, info = env.reset(seed=7)
        assert type(info["is_success"]) is bool
        _check_obs(env, obs, c)
        assert obs["rgb"].shape[0] == (32 if task == "insertion-easy" else 64)  # its default
        assert obs["tactile"].shape[1:] in ((32, 32), (16, 16))
        rng = np.random.default_rng(0)
        actions = rng.uniform(-1, 1, size=(N_STEPS, *env.action_space.shape)).astype(np.float32)
        first = []
        for t in range(N_STEPS):
            obs, reward, term, trunc, info = env.step(actions[t])
            _check_obs(env, obs, c)
            assert np.isfinite(reward)
            assert type(info["is_success"]) is bool
            assert isinstance(term, (bool, np.bool_)) and isinstance(trunc, (bool, np.bool_))
            if t < 5:
                first.append(obs)
            if term or trunc:
                obs, info = env.reset()
        np.testing.assert_array_equal(env.render(), env.render())
        # same seed -> identical observations
        obs_a, _ = env.reset(seed=11)
        seq_a = [env.step(a)[0] for a in actions[:5]]
        obs_b, _ = env.reset(seed=11)
        seq_b = [env.step(a)[0] for a in actions[:5]]
        for oa, ob in zip([obs_a, *seq_a], [obs_b, *seq_b]):
            for k in oa:
                np.testing.assert_array_equal(
                    oa[k], ob[k], err_msg=f"{task}: key {k} differs for the same seed"
                )
    finally:
        env.close()


@pytest.mark.parametrize("task", _params())
def test_physics_only_mode(task):
    env = E.make(task, render_camera=False, max_episode_steps=5)
    try:
        obs, _ = env.reset(seed=0)
        assert not obs["rgb"].any()
        for _ in range(6):
            obs, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                break
        assert term or trunc  # max_episode_steps honoured
    finally:
        env.close()


def test_unknown_task():
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        E.make("nope")


@pytest.mark.parametrize("task", E.list_tasks())
def test_bad_common_options(task):
    with pytest.raises(ValueError, match="unknown option"):
        E.make(task, not_an_option=1)
    with pytest.raises(ValueError, match="image_size"):
        E.make(task, image_size=0)
    with pytest.raises(ValueError, match="image_size"):
        E.make(task, image_size="64")
    with pytest.raises(ValueError, match="noise"):
        E.make(task, noise=-0.1)
    with pytest.raises(ValueError, match="max_episode_steps"):
        E.make(task, max_episode_steps=0)


def test_cli_list_and_show(tmp_path, capsys):
    from vitas.envs.cli import main

    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for t in E.list_tasks():
        assert t in out
    assert "[mujoco]" in out
    png = tmp_path / "easy.png"
    assert (
        main(
            [
                "show",
                "insertion-easy",
                "--out",
                str(png),
                "--steps",
                "3",
                "--option",
                "peg_shapes=box",
            ]
        )
        == 0
    )
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert main(["show", "insertion", "--out", str(png), "--option", "image_size=-3"]) == 2
    assert "image_size" in capsys.readouterr().err
