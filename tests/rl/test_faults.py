"""Fault injection: an env that raises / returns NaN mid-rollout, and a non-finite loss."""

import json

import numpy as np
import pytest

from tests.rl import _toys
from vitas.checkpoint import latest_checkpoint, load_checkpoint
from vitas.envs.vector import count_env_errors, make_vector_env, task_env_fns
from vitas.rl.train import main


@pytest.fixture(autouse=True)
def _register():
    _toys.register()


def _records(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_failing_env_is_reset_and_counted_others_unaffected(mode):
    fns = task_env_fns(
        _toys.TOY_TASK,
        3,
        seed=0,
        frame_stack=2,
        options={"fail_mode": "raise", "fail_at": 5, "max_episode_steps": 100},
    )
    fns[1].options = {"max_episode_steps": 100}  # env 1 never fails
    envs = make_vector_env(fns, mode)
    try:
        envs.reset(seed=[0, 1, 2])
        errors = 0
        for t in range(5):
            obs, rew, _term, trunc, infos = envs.step(np.zeros((3, 2), np.float32))
            errors += count_env_errors(infos)
        # the 5th step of envs 0 and 2 raised: their episodes end (truncated), env 1 goes on
        assert errors == 2
        assert trunc.tolist() == [True, False, True] and rew[0] == 0.0 and rew[2] == 0.0
        assert np.isfinite(obs["tactile"]).all()
        for _ in range(3):  # rebuilt envs step normally again
            obs, rew, _term, trunc, infos = envs.step(np.zeros((3, 2), np.float32))
            assert count_env_errors(infos) == 0
    finally:
        envs.close()


@pytest.mark.parametrize("fail_mode", ["raise", "nan"])
def test_training_survives_env_faults(tmp_path, fail_mode):
    run = tmp_path / "run"
    rc = main(
        _toys.TOY_ARGS
        + [
            "--total-steps",
            "1024",
            "--eval-episodes",
            "0",
            "--run-dir",
            str(run),
            "--env-options",
            f"fail_mode={fail_mode}",
            "fail_at=17",
            "fail_every=50",
        ]
    )
    assert rc == 0
    recs = _records(run)
    assert recs[-1]["step"] == 1024
    # 256 steps per env. "nan": the env is reset and fails at its life steps 17, 67, 117, 167,
    # 217 (5 times). "raise": the env is rebuilt (life counter restarts): every 17 steps (15 times)
    expected = 4 * (5 if fail_mode == "nan" else 256 // 17)
    assert recs[-1]["charts/env_errors"] == expected
    assert all(np.isfinite(r["losses/policy_loss"]) for r in recs)


def test_non_finite_loss_stops_naming_the_term_and_keeps_last_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    # 16 minibatch updates per 256-step iteration; NaN from update 40 (iteration 3)
    rc = main(
        _toys.TOY_ARGS
        + [
            "--total-steps",
            "2048",
            "--eval-episodes",
            "0",
            "--run-dir",
            str(run),
            "--checkpoint-every",
            "512",
            "--method-options",
            "nan_at_update=40",
        ]
    )
    assert rc == 3
    err = capsys.readouterr().err
    assert "non-finite loss term 'loss_aux'" in err and "minibatch update 40" in err
    base = latest_checkpoint(run / "checkpoints")
    assert base.name == "step_0000000512"
    _, meta = load_checkpoint(base)  # intact and loadable
    assert meta["counters"]["update_index"] == 32
    assert [r["step"] for r in _records(run)] == [256, 512]
