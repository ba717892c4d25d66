"""End-to-end: collect -> train-il (each encoder) -> eval-il, and resume of train-il.

The resume test runs on synthetic demos (fast); the full pipeline on the real `stack` task is
marked slow (robosuite scenes render at ~10 steps/s here).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from vitas.checkpoint import list_checkpoints, load_checkpoint
from vitas.il import evaluate as il_eval
from vitas.il import train as il_train
from vitas.il.data import DemoWriter, open_demos

TINY = ["--policy-option", "down_dims=[16,32]", "--policy-option", "camera_feature_dim=8",
        "--policy-option", "horizon=8", "--policy-option", "n_action_steps=4",
        "--policy-option", "num_inference_steps=4"]
TINY_VITAS = ["--vitas-option", "encoder_size=small", "--vitas-option", "cvae_size=small",
              "--vitas-option", "embed_dim=16", "--vitas-option", "k=2"]


def synthetic_demos(path, n_ep=3, t=14, size=16):
    rng = np.random.default_rng(0)
    schema = {"rgb": ((size, size, 3), np.uint8), "rgb_wrist": ((size, size, 3), np.uint8),
              "rgb_side": ((size, size, 3), np.uint8), "tactile": ((6, 8, 8), np.float32),
              "proprio": ((9,), np.float32), "action": ((7,), np.float32)}
    w = DemoWriter(path, schema, attrs={"task": "stack", "tactile_channels": 3,
                                        "env_options": {"image_size": size}})
    for i in range(n_ep):
        ep = {k: (rng.integers(0, 256, (t, *s)).astype(d) if d == np.uint8
                  else rng.uniform(-1, 1, (t, *s)).astype(d)) for k, (s, d) in schema.items()}
        w.add_episode(ep, seed=i)
    return path


def _train(argv):
    assert il_train.main(argv) == 0


def test_resume_continues_exactly(tmp_path):
    """Train 8 updates straight; separately train, 'crash' after the checkpoint at 4 (the
    later checkpoint deleted), resume: the final weights, EMA and metrics must be identical."""
    torch.set_num_threads(1)
    demos = synthetic_demos(tmp_path / "d.zarr")
    common = ["--demos", str(demos), "--encoder", "vitas", "--max-updates", "8", "--batch-size", "8",
              "--log-every", "2", "--checkpoint-every", "4", "--keep-checkpoints", "5", *TINY, *TINY_VITAS]
    _train([*common, "--run-dir", str(tmp_path / "a")])
    _train([*common, "--run-dir", str(tmp_path / "b")])
    ck_b = tmp_path / "b" / "checkpoints"
    assert [p.name for p in list_checkpoints(ck_b)] == [
        "step_0000000000", "step_0000000004", "step_0000000008"]
    for suffix in (".json", ".safetensors"):  # the process "died" before its last checkpoint
        (ck_b / f"step_0000000008{suffix}").unlink()
    _train(["--resume", str(tmp_path / "b")])
    ta, ma = load_checkpoint(tmp_path / "a" / "checkpoints" / "step_0000000008")
    tb, mb = load_checkpoint(ck_b / "step_0000000008")
    assert ma["update"] == mb["update"] == 8
    for k in ta:
        if k.startswith(("model/", "ema/", "optim/")):
            torch.testing.assert_close(ta[k], tb[k], msg=k)
    steps_a, steps_b = ([json.loads(x)["step"] for x in (tmp_path / r / "metrics.jsonl").read_text().splitlines()]
                        for r in ("a", "b"))
    assert steps_a == steps_b == [2, 4, 6, 8]  # nothing duplicated by the resume
    assert (tmp_path / "b" / "curve.png").is_file() and (tmp_path / "b" / "config.json").is_file()


def test_train_il_rejects_bad_options(tmp_path, capsys):
    demos = synthetic_demos(tmp_path / "d.zarr", n_ep=1)
    assert il_train.main(["--demos", str(demos), "--encoder", "resnet"]) == 2
    assert "encoder='resnet'" in capsys.readouterr().err
    assert il_train.main(["--demos", str(tmp_path / "missing.zarr")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.slow
def test_collect_train_eval_each_encoder(tmp_path):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    out = tmp_path / "stack.zarr"
    res = subprocess.run(
        [sys.executable, "-m", "vitas.cli", "collect", "--task", "stack", "--episodes", "2",
         "--out", str(out)], env=env, capture_output=True, text=True, timeout=900,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    report = json.loads(res.stdout.splitlines()[0])
    assert report["kept"] == 2 and 0 < report["success_rate"] <= 1
    buf = open_demos(out, require=("rgb", "rgb_wrist", "rgb_side", "tactile", "proprio", "action"))
    assert buf.n_episodes == 2 and buf.step_shape("rgb") == (64, 64, 3)
    for enc in ("vitas", "cnn", "transformer"):
        run = tmp_path / f"run_{enc}"
        extra = TINY_VITAS if enc == "vitas" else []
        _train(["--demos", str(out), "--encoder", enc, "--max-updates", "3", "--batch-size", "8",
                "--log-every", "1", "--run-dir", str(run), *TINY, *extra])
        assert il_eval.main([str(run), "--episodes", "1", "--max-steps", "8"]) == 0
        rep = json.loads((run / "eval_il.json").read_text())
        assert rep["episodes"] == 1 and rep["encoder"] == enc and rep["mean_steps"] == 8
        assert 0.0 <= rep["ci95"][0] <= rep["success_rate"] <= rep["ci95"][1] <= 1.0
