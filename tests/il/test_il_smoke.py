"""End-to-end: collect -> train-il (ViTaS, the M3L baseline, the DP CNN encoder, all through the
method registry) -> eval-il, and resume of train-il.

The resume and registry tests run on synthetic demos (fast); the full pipeline on the real `stack`
task is marked slow (robosuite scenes render at ~10 steps/s here).
"""

import json
import os
import subprocess
import sys

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

from vitas.checkpoint import list_checkpoints, load_checkpoint
from vitas.envs.registry import recorded_options
from vitas.il import evaluate as il_eval
from vitas.il import train as il_train
from vitas.il.data import DemoWriter, open_demos

TINY = ["--policy-options", "down_dims=[16,32]", "horizon=8", "n_action_steps=4", "num_inference_steps=4"]
# per method: options that make it tiny (over the cpu preset)
TINY_METHOD = {
    "vitas": ["--method-options", "embed_dim=16", "k=2", "latent_dim=8"],
    "m3l": [],
    "dp-cnn": ["--method-options", "feature_dim=8"],
}


def synthetic_demos(path, n_ep=3, t=14, size=16, **attrs):
    rng = np.random.default_rng(0)
    schema = {"rgb": ((size, size, 3), np.uint8), "rgb_wrist": ((size, size, 3), np.uint8),
              "rgb_side": ((size, size, 3), np.uint8), "tactile": ((6, 8, 8), np.float32),
              "proprio": ((9,), np.float32), "action": ((7,), np.float32)}
    w = DemoWriter(path, schema, attrs={"task": "stack", "tactile_channels": 3,
                                        "env_options": {"image_size": size}, **attrs})
    for i in range(n_ep):
        ep = {k: (rng.integers(0, 256, (t, *s)).astype(d) if d == np.uint8
                  else rng.uniform(-1, 1, (t, *s)).astype(d)) for k, (s, d) in schema.items()}
        w.add_episode(ep, seed=i)
    return path


def _train(argv):
    assert il_train.main(argv) == 0


def test_resume_continues_exactly(tmp_path, torch_threads):
    """Train 8 updates straight; separately train, 'crash' after the checkpoint at 4 (the
    later checkpoint deleted), resume: the final weights, EMA and metrics must be identical."""
    torch_threads(1)
    demos = synthetic_demos(tmp_path / "d.zarr")
    common = ["--demos", str(demos), "--method", "vitas", "--max-updates", "8", "--batch-size", "8",
              "--log-every", "2", "--checkpoint-every", "4", "--keep-checkpoints", "5", *TINY,
              *TINY_METHOD["vitas"]]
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


def test_eval_il_rebuilds_the_task_the_demos_were_recorded_with(tmp_path, torch_threads, monkeypatch):
    """`vitas collect` records every task option (defaults included); train-il keeps the record
    (given options on top) in its checkpoints, and eval-il pins each recorded option whose
    default has changed since, so an old run is evaluated on the task it learned. Options given
    to eval-il win; unchanged defaults are not repeated. Stores without a record: today's."""
    torch_threads(1)
    now = recorded_options("stack", image_size=16)
    old = {**now, "camera": "frontview", "noise": 0.01}  # two defaults "changed" since
    demos = synthetic_demos(tmp_path / "d.zarr", task_options=old)
    run = tmp_path / "run"
    _train(["--demos", str(demos), "--method", "dp-cnn", "--max-updates", "1", "--batch-size", "4",
            "--torch-threads", "1", "--run-dir", str(run), "--env-options", "max_episode_steps=9",
            *TINY, *TINY_METHOD["dp-cnn"]])
    meta = load_checkpoint(list_checkpoints(run / "checkpoints")[-1])[1]
    assert meta["task_options"] == {**old, "max_episode_steps": 9}
    built = []

    def fake_make(task, **opts):
        built.append((task, opts))
        raise RuntimeError("stop here")

    monkeypatch.setattr(il_eval.envs, "make", fake_make)
    with pytest.raises(RuntimeError, match="stop here"):
        il_eval.evaluate(list_checkpoints(run / "checkpoints")[-1], 1, env_options={"noise": 0.2})
    assert built == [("stack", {"image_size": 16, "max_episode_steps": 9, "noise": 0.2,
                                "camera": "frontview"})]
    # a store from before the record: the options as they resolve at training time
    plain = synthetic_demos(tmp_path / "p.zarr")
    _train(["--demos", str(plain), "--method", "dp-cnn", "--max-updates", "1", "--batch-size", "4",
            "--torch-threads", "1", "--run-dir", str(tmp_path / "run2"), *TINY, *TINY_METHOD["dp-cnn"]])
    assert load_checkpoint(list_checkpoints(tmp_path / "run2" / "checkpoints")[-1])[1]["task_options"] == now


@pytest.mark.parametrize("method", ["m3l", "dp-cnn"])
def test_train_il_trains_any_registered_method(tmp_path, torch_threads, method):
    """A baseline of Table I (m3l: its MAE losses join L_diffusion) and a DP encoder (none) train
    through the registry; the checkpoint records the method so load_policy rebuilds it."""
    torch_threads(1)
    demos = synthetic_demos(tmp_path / "d.zarr")
    run = tmp_path / "run"
    _train(["--demos", str(demos), "--method", method, "--max-updates", "2", "--batch-size", "4",
            "--log-every", "1", "--run-dir", str(run), *TINY, *TINY_METHOD[method]])
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    want = {"m3l": {"loss_recon_image", "loss_recon_tactile"}, "dp-cnn": set()}[method]
    got = {k.removeprefix("losses/") for k in recs[-1] if k.startswith("losses/loss_")}
    assert got == {"loss_diffusion"} | want
    total = sum(recs[-1][f"losses/{n}"] for n in got)
    assert recs[-1]["losses/total"] == pytest.approx(total, rel=1e-5)
    _, meta = load_checkpoint(run / "checkpoints" / "step_0000000002")
    assert meta["method"] == method == meta["policy"]["config"]["method"]
    policy = il_eval.load_policy(str(run / "checkpoints" / "step_0000000002"))
    assert policy.method.name == method
    if method == "dp-cnn":  # the three cameras of the demos, no touch
        assert policy.obs_keys == ("rgb", "rgb_wrist", "rgb_side", "proprio")
        assert meta["method_options"] == {"size": "small", "feature_dim": 8}  # cpu preset + user


def _exit_code(argv) -> int:
    """train-il's exit status: main's return, or the SystemExit code of a flag that tyro refused
    (bad flags and bad config values both exit with 2)."""
    try:
        return il_train.main(argv)
    except SystemExit as e:
        return int(e.code)


def test_train_il_rejects_bad_options(tmp_path, capsys):
    demos = synthetic_demos(tmp_path / "d.zarr", n_ep=1)
    cases = [
        (["--method", "resnet"], "unknown method 'resnet'; valid methods: cnn, concat"),
        (["--method", "dp-cnn", "--method-options", "widths=3"], "unknown option(s) ['widths'] for method 'dp-cnn'"),
        (["--policy-options", "encoder=cnn"], "unknown policy option(s) ['encoder']"),
        (["--policy-options", "horizon"], "'horizon' is not of the form key=value"),
        (["--batch-size", "0"], "batch_size=0 is invalid; allowed: an integer >= 1"),
        (["--encoder", "cnn"], "--encoder"),  # the old flag: unknown
    ]
    for extra, message in cases:
        assert _exit_code(["--demos", str(demos), *extra]) == 2, extra
        err = " ".join(capsys.readouterr().err.split())  # tyro wraps its messages
        assert message in err, (extra, err)
    assert _exit_code(["--demos", str(tmp_path / "missing.zarr")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_train_il_stops_with_exit_3_on_a_non_finite_loss(tmp_path, capsys, monkeypatch, torch_threads):
    torch_threads(1)
    demos = synthetic_demos(tmp_path / "d.zarr", n_ep=1)

    def nan_loss(self, batch, update_index=1):
        return torch.tensor(float("nan"), requires_grad=True), {"losses/loss_diffusion": float("nan")}

    monkeypatch.setattr(il_train.DiffusionPolicy, "compute_loss", nan_loss)
    argv = ["--demos", str(demos), "--method", "dp-cnn", "--max-updates", "2", "--batch-size", "4",
            "--run-dir", str(tmp_path / "run"), *TINY, *TINY_METHOD["dp-cnn"]]
    assert il_train.main(argv) == 3
    err = capsys.readouterr().err
    assert "non-finite loss at update 0" in err and "--resume" in err


@pytest.mark.slow
def test_collect_train_eval_each_method(tmp_path):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    out = tmp_path / "stack.zarr"
    res = subprocess.run(
        [sys.executable, "-m", "vitas.cli", "collect", "--task", "stack", "--episodes", "2",
         "--out", str(out)], check=False, env=env, capture_output=True, text=True, timeout=900,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    report = json.loads(res.stdout.splitlines()[0])
    assert report["kept"] == 2 and 0 < report["success_rate"] <= 1
    buf = open_demos(out, require=("rgb", "rgb_wrist", "rgb_side", "tactile", "proprio", "action"))
    assert buf.n_episodes == 2 and buf.step_shape("rgb") == (64, 64, 3)
    for method in ("m3l", "vitas", "dp-cnn"):
        run = tmp_path / f"run_{method}"
        _train(["--demos", str(out), "--method", method, "--max-updates", "3", "--batch-size", "8",
                "--log-every", "1", "--torch-threads", "1", "--run-dir", str(run), *TINY,
                *TINY_METHOD[method]])
        video = ["--video-dir", str(run / "video")] if method == "vitas" else []
        report = run / "eval_il.json" if method != "dp-cnn" else run / "halves" / "first.json"
        out_flag = ["--out", str(report)] if method == "dp-cnn" else []  # --out: one report per process
        assert il_eval.main([str(run), "--episodes", "1", "--env-options", "max_episode_steps=8", *video, *out_flag]) == 0
        assert (run / "eval_il.json").exists() == (method != "dp-cnn")
        rep = json.loads(report.read_text())
        if video:  # 8 steps: a failed episode, its 9 head-camera frames 4x enlarged
            assert set(rep["videos"]) == {"failure", "failure_seed"}
            frames = imageio.mimread(rep["videos"]["failure"])
            assert len(frames) == 9 and frames[0].shape[:2] == (256, 256)
        assert rep["episodes"] == 1 and rep["method"] == method and rep["mean_steps"] == 8
        assert rep["env_options"]["max_episode_steps"] == 8
        assert 0.0 <= rep["ci95"][0] <= rep["success_rate"] <= rep["ci95"][1] <= 1.0


def test_val_episodes_hold_out_demos_and_score_them_reproducibly(tmp_path, torch_threads):
    """--val-episodes N: the last N demos are not trained on; their score is the same number
    for the same weights (fixed noise) and does not move the training RNG stream (so a run with
    held-out scoring trains exactly as the same split would without it)."""
    torch_threads(1)
    demos = synthetic_demos(tmp_path / "d.zarr", n_ep=4)
    cfg = il_train.TrainILConfig(
        demos=str(demos), max_updates=2, batch_size=4, val_episodes=1,
        policy_options=tuple(TINY[1:]), method_options=tuple(TINY_METHOD["vitas"][1:]),
    )
    tr = il_train.ILTrainer(cfg, torch.device("cpu"))
    assert set(tr.dataset.ep_ids) == {0, 1, 2}
    assert tr.val_batches and all(set(b["episode"].tolist()) == {3} for b in tr.val_batches)
    rng_before = torch.random.get_rng_state()
    a, b = tr.val_loss(), tr.val_loss()
    assert a == b and np.isfinite(a)
    assert torch.equal(torch.random.get_rng_state(), rng_before)
    assert tr.policy.training  # back in training mode
    with pytest.raises(ValueError, match="val_episodes"):
        il_train.ILTrainer(
            il_train.TrainILConfig(demos=str(demos), val_episodes=4, policy_options=tuple(TINY[1:])),
            torch.device("cpu"),
        )
    run = tmp_path / "run"
    _train(["--demos", str(demos), "--method", "vitas", "--max-updates", "2", "--batch-size", "4",
            "--log-every", "1", "--val-episodes", "1", "--run-dir", str(run), *TINY, *TINY_METHOD["vitas"]])
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert all(np.isfinite(r["val/loss_diffusion"]) for r in recs) and len(recs) == 2


@pytest.mark.slow
def test_diffusion_loss_on_held_out_stack_demos_falls(tmp_path):
    """Real `stack` demos (4 scripted episodes, one held out), DP w/ ViTaS at the cpu preset's
    networks, 150 updates: the diffusion loss on the held-out episode's windows (fixed noise)
    falls clearly below its value after the first 10 (an untrained network predicts the noise
    with MSE ~1). Measured on an AMD EPYC: 1.00 at 10 updates, 0.79 at 60, 0.66 at 150."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    out = tmp_path / "stack.zarr"
    res = subprocess.run(
        [sys.executable, "-m", "vitas.cli", "collect", "--task", "stack", "--episodes", "4",
         "--no-extra-cameras", "--out", str(out)], check=False, env=env, capture_output=True, text=True, timeout=900,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    run = tmp_path / "run"
    _train(["--demos", str(out), "--method", "vitas", "--max-updates", "150", "--batch-size", "32",
            "--log-every", "10", "--val-episodes", "1", "--torch-threads", "1", "--run-dir", str(run)])
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    val = [r["val/loss_diffusion"] for r in recs]
    assert val[0] > 0.8, val  # after 10 updates: still near the untrained ~1
    assert val[-1] < 0.8 * val[0], val
    assert val[-1] < val[len(val) // 2], val  # still falling in the second half
