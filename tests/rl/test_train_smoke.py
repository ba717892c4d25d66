"""Smoke: `vitas train` a few hundred steps of ViTaS on the real tactile task insertion-easy
(subprocess, as a user runs it), every loss term finite in metrics.jsonl, then `vitas eval`."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

VITAS = [sys.executable, "-m", "vitas.cli"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _run(args, timeout=400):
    return subprocess.run(
        VITAS + args, check=False, env=ENV, capture_output=True, text=True, timeout=timeout
    )


def test_train_then_eval_insertion_easy(tmp_path):
    run = tmp_path / "run"
    p = _run(
        [
            "train",
            "--task",
            "insertion-easy",
            "--method",
            "vitas",
            "--seed",
            "3",
            "--total-steps",
            "256",
            "--num-envs",
            "2",
            "--num-steps",
            "128",
            "--minibatch-size",
            "64",
            "--update-epochs",
            "1",
            "--run-dir",
            str(run),
            "--eval-episodes",
            "0",
            "--no-progress",
        ]
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "run folder:" in p.stderr and "curve:" in p.stderr and "checkpoint:" in p.stderr
    summary = json.loads(p.stdout)
    assert summary["steps"] == 256 and Path(summary["curve"]).is_file()

    recs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == [256]
    rec = recs[0]
    # PPO's terms and every named term of the ViTaS representation (Eq. 8)
    for key in (
        "losses/policy_loss",
        "losses/value_loss",
        "losses/entropy",
        "losses/loss_con",
        "losses/loss_recon",
        "losses/loss_kl",
        "losses/total_loss",
        "sps",
        "charts/env_errors",
    ):
        assert key in rec and math.isfinite(rec[key]), key
    assert "charts/episodic_return" in rec and "charts/success_rate" in rec
    assert rec["update_index"] == 4 and rec["charts/env_errors"] == 0
    assert json.loads((run / "config.json").read_text())["method_kwargs"]["encoder_size"] == "small"
    assert any((run / "tb").iterdir())

    gif = tmp_path / "ep.gif"
    p = _run(["eval", str(run), "--episodes", "2", "--video", str(gif)])
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.loads(p.stdout)
    assert res["episodes"] == 2 and 0.0 <= res["success_rate"] <= 1.0
    assert res["ci95"][0] <= res["success_rate"] <= res["ci95"][1]
    assert math.isfinite(res["mean_return"]) and res["step"] == 256
    assert gif.stat().st_size > 1000


def test_eval_of_a_corrupt_checkpoint_is_a_clear_error(tmp_path):
    (tmp_path / "step_0000000001.json").write_text("{not json")
    p = _run(["eval", str(tmp_path / "step_0000000001.json")], timeout=60)
    assert p.returncode == 2 and "corrupt" in p.stderr


@pytest.mark.slow
@pytest.mark.parametrize("records", ["task_options", "before_2026_12_21"])
def test_a_run_from_before_a_default_camera_change_resumes_and_evaluates(tmp_path, records):
    """A task default can change after a run was trained (insertion-easy's camera went 64 -> 32).
    Simulated: a run trained at 16 px whose records then lose the given ``image_size=16``, as if
    16 had been the default. With the record of every task option (config.json and checkpoints,
    since 2026-12-21) it resumes and evaluates at 16; a run from before the record at the size
    of its checkpoints' observation spec."""
    from vitas.envs.registry import recorded_options

    run = tmp_path / "run"
    base = ["--task", "insertion-easy", "--num-envs", "1", "--num-steps", "128",
            "--minibatch-size", "64", "--update-epochs", "1", "--eval-episodes", "0", "--no-progress"]
    p = _run(["train", *base, "--total-steps", "128", "--run-dir", str(run),
              "--env-options", "image_size=16", "max_episode_steps=20"])
    assert p.returncode == 0, p.stderr[-3000:]
    want = recorded_options("insertion-easy", image_size=16, max_episode_steps=20)
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["task_options"] == want
    cfg["env_options"] = ["max_episode_steps=20"]
    if records != "task_options":
        del cfg["task_options"]
    (run / "config.json").write_text(json.dumps(cfg))
    for ck in (run / "checkpoints").glob("*.json"):
        rec = json.loads(ck.read_text())
        assert rec["meta"]["spec"]["rgb"][1] == 16 and rec["meta"]["task_options"] == want
        rec["meta"]["config"]["env_options"] = ["max_episode_steps=20"]
        if records != "task_options":
            del rec["meta"]["task_options"]
        else:  # a method default changed too: the run was "trained" with tau 0.2 (default 0.1)
            assert rec["meta"]["method_config"]["tau"] == 0.1
            rec["meta"]["method_config"]["tau"] = 0.2
        ck.write_text(json.dumps(rec))
    p = _run(["train", "--resume", str(run), "--total-steps", "256", "--no-progress"])
    assert p.returncode == 0, p.stderr[-3000:]
    assert json.loads(p.stdout)["steps"] == 256
    if records == "task_options":  # resumed with the recorded tau, and the new checkpoint says so
        newest = json.loads(max((run / "checkpoints").glob("*.json")).read_text())["meta"]
        assert newest["counters"]["global_step"] == 256 and newest["method_config"]["tau"] == 0.2
        assert "tau=0.2" in newest["config"]["method_options"]
    p = _run(["eval", str(run), "--episodes", "1"])
    assert p.returncode == 0, p.stderr[-3000:]
    assert json.loads(p.stdout)["episodes"] == 1
