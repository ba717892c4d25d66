"""The reward and observation normalisers against a reference running mean/var: numpy over the
whole stream seen so far (with the normalisers' prior: mean 0, var 1, count 1e-4)."""

import math

import numpy as np
import pytest

from vitas.rl.ppo import ObsNormalizer, RewardNormalizer

PRIOR = 1e-4


def _ref_mean_var(stream: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of the prior (count 1e-4, mean 0, var 1) pooled with ``stream`` [n, D]."""
    n = stream.shape[0]
    m, v = stream.mean(0), stream.var(0)
    tot = n + PRIOR
    mean = m * n / tot
    var = (PRIOR * 1.0 + n * v + m**2 * PRIOR * n / tot) / tot
    return mean, var


def test_reward_normalizer_divides_by_the_std_of_all_discounted_returns_so_far():
    rng = np.random.default_rng(0)
    T, N, gamma = 40, 3, 0.9
    rewards = rng.normal(2.0, 3.0, (T, N))
    dones = rng.random((T, N)) < 0.15
    norm = RewardNormalizer(N, gamma)
    ret = np.zeros(N)
    seen = []
    for t in range(T):
        ret = gamma * ret + rewards[t]  # the discounted return of each env's current episode
        seen.append(ret.copy())
        _, var = _ref_mean_var(np.concatenate(seen)[:, None])
        expected = rewards[t] / math.sqrt(var[0] + 1e-8)
        out = norm(rewards[t], dones[t])
        assert out.dtype == np.float32
        np.testing.assert_allclose(out, expected, rtol=1e-6)
        ret[dones[t]] = 0.0  # a new episode starts a new return
    assert dones.any() and norm.count == pytest.approx(T * N + PRIOR)


def test_reward_normalizer_state_round_trip_continues_identically():
    rng = np.random.default_rng(1)
    a = RewardNormalizer(2, 0.99)
    for _ in range(5):
        a(rng.normal(size=2), np.array([False, True]))
    b = RewardNormalizer(2, 0.99)
    b.load_state_dict(a.state_dict())
    r, d = rng.normal(size=2), np.array([True, False])
    np.testing.assert_array_equal(a(r, d), b(r, d))
    with pytest.raises(ValueError, match="state has 2 envs, this run 3"):
        RewardNormalizer(3, 0.99).load_state_dict(a.state_dict())


def test_obs_normalizer_per_feature_over_envs_and_frames_and_clipped():
    rng = np.random.default_rng(2)
    D = 3
    norm = ObsNormalizer(("proprio",), {"proprio": D, "rgb": 3})
    scale = np.array([0.01, 1.0, 50.0])  # features of very different scales
    seen = []
    for t in range(6):
        obs = {
            "proprio": (rng.normal(size=(4, 2, D)) * scale + [0.5, -1.0, 10.0]).astype(np.float32),
            "rgb": rng.integers(0, 255, (4, 2, 8, 8, 3), dtype=np.uint8),
        }
        norm.update(obs)
        seen.append(obs["proprio"].reshape(-1, D).astype(np.float64))
        mean, var = _ref_mean_var(np.concatenate(seen))
        np.testing.assert_allclose(norm.stats["proprio"][0], mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(norm.stats["proprio"][1], var, rtol=1e-9)
        out = norm(obs)
        z = (obs["proprio"].astype(np.float64) - mean) / np.sqrt(var + 1e-8)
        np.testing.assert_allclose(out["proprio"], np.clip(z, -10, 10), rtol=1e-5, atol=1e-6)
        assert out["proprio"].dtype == np.float32 and out["rgb"] is obs["rgb"]  # images untouched
    # an outlier is clipped to +-10 standard deviations
    far = {"proprio": np.full((1, 1, D), 1e6, np.float32), "rgb": obs["rgb"][:1]}
    np.testing.assert_array_equal(norm(far)["proprio"], np.full((1, 1, D), 10.0, np.float32))


def test_obs_normalizer_without_keys_is_the_identity_and_state_round_trips():
    obs = {"proprio": np.ones((2, 1, 3), np.float32)}
    ident = ObsNormalizer((), {"proprio": 3})
    ident.update(obs)
    assert ident(obs)["proprio"] is obs["proprio"]
    a = ObsNormalizer(("proprio",), {"proprio": 3})
    a.update({"proprio": np.arange(6, dtype=np.float32).reshape(2, 1, 3)})
    b = ObsNormalizer(("proprio",), {"proprio": 3})
    b.load_state_dict(a.state_dict())
    np.testing.assert_array_equal(a(obs)["proprio"], b(obs)["proprio"])


def test_reward_normalizer_continues_from_a_loaded_nonzero_state():
    """Known answer by hand from a loaded state with non-zero returns and a large eps (so that
    both the sign of the return update and the eps term show): gamma 0.5, returns (2, -1),
    mean 0.5, var 4, count 10, eps 0.5; rewards (1, 3), env 1 ends its episode."""
    norm = RewardNormalizer(2, 0.5, eps=0.5)
    norm.load_state_dict({"returns": [2.0, -1.0], "mean": 0.5, "var": 4.0, "count": 10.0,
                          "gamma": 0.5})
    out = norm(np.array([1.0, 3.0]), np.array([False, True]))
    # returns: 0.5 * 2 + 1 = 2, 0.5 * (-1) + 3 = 2.5; pooled with (mean 0.5, var 4, count 10)
    ret = np.array([2.0, 2.5])
    tot = 10 + 2
    mean = (10 * 0.5 + ret.sum()) / tot
    var = (10 * (4.0 + 0.5**2) + (ret**2).sum()) / tot - mean**2  # E[x^2] - E[x]^2
    assert mean == pytest.approx(0.7916666666666666) and var == pytest.approx(3.7690972222222222)
    np.testing.assert_allclose(out, np.array([1.0, 3.0]) / math.sqrt(var + 0.5), rtol=1e-6)
    assert norm.state_dict() == {"returns": [2.0, 0.0],  # env 1's return restarts at 0
                                 "mean": pytest.approx(mean), "var": pytest.approx(var),
                                 "count": 12.0, "gamma": 0.5}
    assert norm.returns.dtype == np.float64


def test_obs_normalizer_state_is_per_feature_from_the_start():
    s = ObsNormalizer(("proprio",), {"proprio": 3}, clip=5.0).state_dict()
    assert s == {"keys": ["proprio"], "clip": 5.0,
                 "stats": {"proprio": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], 1e-4]}}


def test_obs_normalizer_clips_both_sides_and_loads_its_clip():
    norm = ObsNormalizer(("proprio",), {"proprio": 2})
    norm.load_state_dict({"keys": ["proprio"], "clip": 3.0,
                          "stats": {"proprio": [[1.0, -2.0], [4.0, 0.25], 5.0]}})
    obs = {"proprio": np.array([[[-1e6, 1e6]], [[3.0, -1.5]]], np.float32)}  # [B=2, F=1, D=2]
    out = norm(obs)["proprio"]
    # (x - mean) / sqrt(var + 1e-8): (3 - 1) / 2 = 1, (-1.5 + 2) / 0.5 = 1; outliers at -+3
    np.testing.assert_allclose(out, [[[-3.0, 3.0]], [[1.0, 1.0]]], rtol=1e-6)


def test_obs_normalizer_refuses_a_state_with_other_keys():
    a = ObsNormalizer(("rgb",), {"rgb": 3})
    b = ObsNormalizer(("proprio",), {"proprio": 3})
    with pytest.raises(ValueError, match=r"keys \['rgb'\] differ from \['proprio'\]"):
        b.load_state_dict(a.state_dict())


def test_reward_clip_is_sb3_vecnormalize_clip_reward():
    # VecNormalize: r' = clip(r / sqrt(var(ret) + 1e-8), -clip_reward, clip_reward); the running
    # statistics are the same with and without the clip
    rn = RewardNormalizer(2, 0.9, clip=1.5)
    free = RewardNormalizer(2, 0.9)
    rewards = [np.array([10.0, -0.1]), np.array([-40.0, 0.2]), np.array([0.5, 30.0])]
    for r in rewards:
        done = np.array([False, False])
        a, b = rn(r, done), free(r, done)
        np.testing.assert_allclose(a, np.clip(b, -1.5, 1.5), rtol=1e-6)
        assert rn.var == free.var and rn.mean == free.mean
    assert np.abs(free(np.array([-400.0, 0.0]), np.zeros(2, bool))).max() > 1.5  # it did clip
    with pytest.raises(ValueError, match="reward clip=0"):
        RewardNormalizer(1, 0.9, clip=0)
