"""docs/extending.md, proved: a task (with its scripted expert) and a method registered from
outside the package (examples/toy_plugin.py) train with PPO and with Diffusion Policy through
the same commands as the built-in ones."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import toy_plugin

toy_plugin.unregister()  # ... for the tests of this file only (fixture below)

from vitas import envs
from vitas.il import collect as il_collect
from vitas.il import evaluate as il_eval
from vitas.il import train as il_train
from vitas.methods.registry import list_methods, method_info
from vitas.rl import train as rl_train


@pytest.fixture(autouse=True)
def _plugin():
    toy_plugin.register()
    yield
    toy_plugin.unregister()


TINY_DP = ["--policy-options", "down_dims=[16,32]", "horizon=8", "n_action_steps=4",
           "num_inference_steps=4"]


def test_plugin_can_be_removed_again():
    toy_plugin.unregister()
    assert toy_plugin.TASK not in envs.list_tasks() and toy_plugin.METHOD not in list_methods()
    assert f"vitas/{toy_plugin.TASK}-v0" not in __import__("gymnasium").registry


def test_plugin_task_and_method_are_registered_like_the_built_in_ones():
    assert toy_plugin.TASK in envs.list_tasks() and toy_plugin.TASK in envs.expert_tasks()
    assert toy_plugin.METHOD in list_methods("reference")
    assert method_info(toy_plugin.METHOD).preset_options("paper") == {"hidden": 128}
    env = envs.make(toy_plugin.TASK)
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (32, 32, 3) and obs["tactile"].shape == (3, 32, 32)
    expert = envs.make_expert(toy_plugin.TASK)
    expert.reset()
    for _ in range(40):  # the expert solves its task
        obs, _, term, trunc, info = env.step(expert(env))
        if term or trunc:
            break
    assert info["is_success"]
    with pytest.raises(ValueError, match="image_size"):  # the common options' one range
        envs.make(toy_plugin.TASK, image_size=8)


def test_plugin_trains_with_ppo(tmp_path, torch_threads):
    torch_threads(1)
    run = tmp_path / "ppo"
    rc = rl_train.main(["--task", toy_plugin.TASK, "--method", toy_plugin.METHOD,
                        "--total-steps", "256", "--num-envs", "2", "--num-steps", "128",
                        "--minibatch-size", "64", "--update-epochs", "1", "--eval-episodes", "2",
                        "--no-progress", "--run-dir", str(run)])
    assert rc == 0
    rec = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()][-1]
    assert rec["step"] == 256 and np.isfinite(rec["losses/loss_feature_norm"])
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["method"] == toy_plugin.METHOD and cfg["task"] == toy_plugin.TASK


@pytest.mark.slow
def test_plugin_trains_with_diffusion_policy(tmp_path, torch_threads):
    torch_threads(1)
    demos = tmp_path / "toy.zarr"
    assert il_collect.main(["--task", toy_plugin.TASK, "--episodes", "3", "--out", str(demos),
                            "--no-extra-cameras"]) == 0
    run = tmp_path / "dp"
    assert il_train.main(["--demos", str(demos), "--method", toy_plugin.METHOD,
                          "--max-updates", "3", "--batch-size", "8", "--log-every", "1",
                          "--run-dir", str(run), *TINY_DP]) == 0
    rec = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()][-1]
    assert {"losses/loss_diffusion", "losses/loss_feature_norm"} <= set(rec)
    assert il_eval.main([str(run), "--episodes", "1"]) == 0
    rep = json.loads((run / "eval_il.json").read_text())
    assert rep["method"] == toy_plugin.METHOD and rep["episodes"] == 1
