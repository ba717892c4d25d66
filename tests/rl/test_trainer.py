"""The PPO trainer's rollout rewards (reward scaling, time-limit bootstrap) and its options
``anneal_lr`` and ``max_train_minutes``, on the toy task (tests/rl/_toys.py)."""

import json
import math

import numpy as np
import pytest
import torch

from tests.rl import _toys
from vitas.checkpoint import latest_checkpoint, load_checkpoint
from vitas.rl.agent import obs_to_torch
from vitas.rl.config import preset_config
from vitas.rl.train import Trainer
from vitas.runs import TrainingRun

CPU = torch.device("cpu")


@pytest.fixture(autouse=True)
def _register(torch_threads):
    _toys.register()
    torch_threads(1)


def _cfg(**kw):
    base = {
        "task": _toys.TOY_TASK, "method": _toys.TOY_METHOD, "num_envs": 4, "num_steps": 64,
        "minibatch_size": 64, "update_epochs": 1, "hidden_sizes": (16,), "total_steps": 1024,
        "progress": False, "eval_episodes": 0, "device": "cpu", "torch_threads": 0,
    }
    return preset_config("cpu", **{**base, **kw})


def _records(run: TrainingRun) -> list[dict]:
    return [json.loads(line) for line in run.metrics.path.read_text().splitlines()]


def _train(tmp_path, cfg, clock=None):
    tr = Trainer(cfg, CPU)
    if clock is not None:
        tr.clock = lambda: clock(tr)
    try:
        run = TrainingRun.create(tmp_path / "run", cfg.to_dict(), kind="ppo", keep=4)
        final = tr.train(run)
    finally:
        tr.close()
    return tr, run, final


def test_rollout_rewards_are_scaled_and_truncations_bootstrapped(monkeypatch):
    """Reward of a time-limit truncation = scaled reward + gamma * V(final obs); a termination
    gets no bootstrap. The scale is 1 / sqrt(var + 1e-8) of every discounted return so far."""
    gamma = 0.9
    cfg = _cfg(num_envs=3, num_steps=14, minibatch_size=14, gamma=gamma, norm_reward=True,
               norm_obs_keys=(), env_options=("max_episode_steps=5",))
    tr = Trainer(cfg, CPU)
    steps = []
    real_step = tr.envs.step

    def step(action):
        obs, rew, term, trunc, infos = real_step(action)
        term, trunc = np.array(term, bool), np.array(trunc, bool)
        if trunc[0]:  # env 0's time limits are reported as terminations instead
            term[0], trunc[0] = True, False
        steps.append((np.array(rew, np.float64), term.copy(), trunc.copy(), infos))
        return obs, rew, term, trunc, infos

    monkeypatch.setattr(tr.envs, "step", step)
    try:
        tr._start_episodes()
        tr._rollout()
        got = tr.buf_rew.numpy()
        ret, seen = np.zeros(3), []
        n_boot = 0
        for t, (rew, term, trunc, infos) in enumerate(steps):
            ret = gamma * ret + rew
            seen.append(ret.copy())
            allr = np.concatenate(seen)
            n = allr.size + 1e-4  # the prior: mean 0, var 1, count 1e-4
            mean = allr.sum() / n
            m2 = ((allr - allr.mean()) ** 2).sum() + allr.mean() ** 2 * 1e-4 * allr.size / n
            var = (1e-4 + m2) / n
            expected = rew / math.sqrt(var + 1e-8)
            for i in np.flatnonzero(trunc & ~term):
                fin = {k: v[None] for k, v in infos["final_obs"][i].items()}
                with torch.no_grad():
                    v_fin = float(tr.policy.value(tr.method.encode(obs_to_torch(fin, CPU)))[0])
                assert abs(v_fin) > 1e-3  # the bootstrap is visible
                expected[i] += gamma * v_fin
                n_boot += 1
            np.testing.assert_allclose(got[t], expected, rtol=2e-5, atol=1e-6, err_msg=f"t={t}")
            ret[term | trunc] = 0.0
        assert tr.reward_norm.mean == pytest.approx(mean, rel=1e-9)
        # 5-step episodes in 14 steps: envs 1 and 2 were truncated (bootstrapped), env 0's
        # episode ends were reported as terminations (not bootstrapped)
        assert n_boot >= 2 and sum(int(s[1][0]) for s in steps) >= 1
    finally:
        tr.close()


def test_without_reward_scaling_rollout_rewards_are_the_env_rewards(monkeypatch):
    cfg = _cfg(num_envs=2, num_steps=8, minibatch_size=8, norm_reward=False, norm_obs_keys=(),
               env_options=("max_episode_steps=100",))
    tr = Trainer(cfg, CPU)
    rewards = []
    real_step = tr.envs.step

    def step(action):
        out = real_step(action)
        rewards.append(np.array(out[1], np.float32))
        return out

    monkeypatch.setattr(tr.envs, "step", step)
    try:
        tr._start_episodes()
        tr._rollout()
        np.testing.assert_array_equal(tr.buf_rew.numpy(), np.stack(rewards))
    finally:
        tr.close()


def test_anneal_lr_sets_the_learning_rate_of_each_iteration(tmp_path):
    # 1024 steps / 256 per iteration = 4 iterations: lr_i = (1 - i / 4) * lr, i = 0..3
    _, run, _ = _train(tmp_path, _cfg(anneal_lr=True, learning_rate=1e-3))
    lrs = [r["charts/learning_rate"] for r in _records(run)]
    assert lrs == pytest.approx([1e-3, 0.75e-3, 0.5e-3, 0.25e-3], rel=1e-12)


def test_without_anneal_lr_the_learning_rate_is_constant(tmp_path):
    _, run, _ = _train(tmp_path, _cfg(anneal_lr=False, learning_rate=1e-3, total_steps=512))
    assert [r["charts/learning_rate"] for r in _records(run)] == [1e-3, 1e-3]


def test_max_train_minutes_stops_before_an_iteration_would_pass_the_cap(tmp_path, capsys):
    # a clock that advances 0.1 s per environment step: an iteration (256 steps) takes 25.6 s.
    # Cap 1 minute: after iteration 1 (t = 25.6) the next would end at 51.2 < 60: go on; after
    # iteration 2 (t = 51.2) the next would end at 76.8 >= 60: stop at step 512, then the final
    # checkpoint as usual.
    tr, run, final = _train(
        tmp_path, _cfg(total_steps=2560, max_train_minutes=1.0), clock=lambda t: 0.1 * t.global_step
    )
    assert [r["step"] for r in _records(run)] == [256, 512]
    assert final.name == "step_0000000512" and latest_checkpoint(run.checkpoints_dir) == final
    _, meta = load_checkpoint(final)
    assert meta["final"] is True and meta["counters"]["global_step"] == 512 == tr.global_step
    assert "max_train_minutes=1.0 reached at step 512 of 2560" in capsys.readouterr().err


def test_no_time_cap_trains_to_total_steps(tmp_path):
    tr, run, _ = _train(
        tmp_path, _cfg(total_steps=768, max_train_minutes=None), clock=lambda t: 1e6 * t.global_step
    )
    assert [r["step"] for r in _records(run)] == [256, 512, 768] and tr.global_step == 768


def test_rollout_keeps_the_observations_and_images_in_the_encoder_layout(monkeypatch):
    # The rgb buffer is stored [T, N, H, W, F, 3] behind a [T, N, F, H, W, 3] view: the method
    # must see exactly the stacked frames the environments returned, and a gathered minibatch
    # must convert to a channels-last float tensor equal to the one from a contiguous copy.
    from vitas.nets.encoders import rgb_to_float

    cfg = _cfg(num_envs=3, num_steps=10, minibatch_size=10, env_options=("max_episode_steps=4",))
    tr = Trainer(cfg, CPU)
    seen = []
    real_step = tr.envs.step

    def step(action):
        out = real_step(action)
        seen.append({k: np.array(v) for k, v in out[0].items()})
        return out

    monkeypatch.setattr(tr.envs, "step", step)
    try:
        tr._start_episodes()
        first = {k: np.array(v) for k, v in tr._obs.items()}
        tr._rollout()
        rgb = tr.buf_obs["rgb"]
        assert rgb.shape == (10, 3, 4, 8, 8, 3) and not rgb.is_contiguous()
        np.testing.assert_array_equal(rgb[0].numpy(), first["rgb"])
        for t in range(1, 10):  # row t holds the observation returned by step t - 1
            np.testing.assert_array_equal(rgb[t].numpy(), seen[t - 1]["rgb"])
        flat = rgb.reshape(-1, *rgb.shape[2:])
        assert flat.data_ptr() == rgb.data_ptr()  # flattening the rollout copies nothing
        idx = torch.tensor([7, 0, 29, 3, 12])
        x = rgb_to_float(flat[idx])
        assert x.is_contiguous(memory_format=torch.channels_last)
        torch.testing.assert_close(x, rgb_to_float(flat[idx].contiguous()), rtol=0, atol=0)
        assert x.shape == (5, 12, 8, 8) and x.max() == 1.0  # the toy's white dot is there
    finally:
        tr.close()


def test_a_time_cap_that_stops_short_is_forecast_once_after_the_first_iteration(tmp_path, capsys):
    # 25.6 s per iteration of 256 steps, a 1-minute cap: after iteration 1 (t = 25.6) one more
    # whole iteration fits in the 34.4 s left, so ~512 of 2560 steps (and training does stop
    # at 512, the test above)
    _train(tmp_path, _cfg(total_steps=2560, max_train_minutes=1.0), clock=lambda t: 0.1 * t.global_step)
    err = capsys.readouterr().err
    assert err.count("note: at 10 steps/s this session reaches ~512 of 2,560 steps") == 1
    assert "max_train_minutes=1.0 (encoders in float32)" in err


def test_no_forecast_when_the_cap_leaves_room_for_total_steps(tmp_path, capsys):
    _train(tmp_path / "a", _cfg(total_steps=512, max_train_minutes=1.0), clock=lambda t: 0.1 * t.global_step)
    _train(tmp_path / "b", _cfg(total_steps=768, max_train_minutes=None), clock=lambda t: 1e6 * t.global_step)
    assert "note: at" not in capsys.readouterr().err
