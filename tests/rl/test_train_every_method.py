"""`vitas train --method NAME` smoke run for every registered method (issue 5): a few hundred
steps on the real tactile task insertion-easy, each method's own named loss terms present and
finite in metrics.jsonl; and one iteration of each under `--preset paper` (issue 12: the paper
sizes, frame stacks and PPO settings build and train). Slow (one subprocess per run); CI runs it
with -m slow."""

import json
import math
import os
import subprocess
import sys

import pytest

from vitas.methods.registry import list_methods, method_info

# families whose methods have no auxiliary loss (vitas.methods.base.FAMILIES): the plain CNN
# reference and the Diffusion Policy baselines' encoders
NO_AUX_FAMILIES = ("reference", "il-baseline")

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["cpu", "paper"])
@pytest.mark.parametrize("method", list_methods())
def test_train_smoke_every_method(method, preset, tmp_path):
    run = tmp_path / "run"
    # paper sizes (VTT: 9 frames through a transformer, ~4 min per 64 steps on a loaded core):
    # one iteration of 2 x 16 steps
    steps, per_env = (256, 64) if preset == "cpu" else (32, 16)
    args = [
        "train", "--task", "insertion-easy", "--method", method, "--seed", "0",
        "--preset", preset, "--total-steps", str(steps), "--num-envs", "2",
        "--num-steps", str(per_env), "--minibatch-size", str(per_env), "--update-epochs", "1",
        "--torch-threads", "1",
        "--run-dir", str(run), "--eval-episodes", "0", "--no-progress",
    ]
    p = subprocess.run([sys.executable, "-m", "vitas.cli", *args], env=ENV, check=False,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    recs = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == list(range(2 * per_env, steps + 1, 2 * per_env))
    assert json.loads((run / "config.json").read_text())["preset"] == preset
    loss_keys = [k for k in recs[-1] if k.startswith("losses/loss_")]
    for k in ("losses/policy_loss", "losses/value_loss", *loss_keys):
        assert math.isfinite(recs[-1][k]), k
    if method_info(method).family not in NO_AUX_FAMILIES:
        assert loss_keys, f"{method} logged no auxiliary loss term"
