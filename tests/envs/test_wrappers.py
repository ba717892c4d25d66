"""FrameStack, ObservationNoise, make_env, and the offscreen-GL backend selection."""

from __future__ import annotations

import functools
import os
import pickle

import gymnasium as gym
import numpy as np
import pytest

import vitas  # noqa: F401
from vitas import _gl
from vitas.envs import make_env
from vitas.envs.wrappers import FrameStack, ObservationNoise


class _Counter(gym.Env):
    """Toy dict env: every key holds the step count (rgb a constant 128 image at reset)."""

    tactile_channels = 3

    def __init__(self):
        self.observation_space = gym.spaces.Dict(
            {
                "rgb": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8),
                "tactile": gym.spaces.Box(-np.inf, np.inf, (6, 32, 32), np.float32),
                "proprio": gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        self.t = 0

    def _obs(self):
        return {
            "rgb": np.full((8, 8, 3), 128 if self.t == 0 else self.t, np.uint8),
            "tactile": np.full((6, 32, 32), self.t, np.float32),
            "proprio": np.full(4, self.t, np.float32),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {"is_success": False}

    def step(self, action):
        self.t += 1
        return self._obs(), 0.0, False, False, {"is_success": False}


def test_framestack_shapes_and_order():
    env = FrameStack(_Counter(), num_frames=4)
    assert env.observation_space["rgb"].shape == (4, 8, 8, 3)
    assert env.observation_space["tactile"].shape == (4, 6, 32, 32)
    assert env.observation_space["proprio"].shape == (4, 4)
    obs, _ = env.reset()
    assert obs["proprio"][:, 0].tolist() == [0, 0, 0, 0]  # filled with copies of the first obs
    for _ in range(2):
        obs, *_ = env.step(env.action_space.sample())
    assert obs["proprio"][:, 0].tolist() == [0, 0, 1, 2]  # oldest first, newest last
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    assert obs["tactile"][:, 0, 0, 0].tolist() == [2, 3, 4, 5]
    assert obs["rgb"].dtype == np.uint8 and obs["rgb"][-1, 0, 0, 0] == 5
    assert env.observation_space.contains(obs)
    assert env.tactile_channels == 3
    obs, _ = env.reset()
    assert obs["proprio"][:, 0].tolist() == [0, 0, 0, 0]
    with pytest.raises(ValueError, match="num_frames"):
        FrameStack(_Counter(), num_frames=0)


class _Mutating(_Counter):
    """Like _Counter but returns the SAME arrays every step, updated in place (a stack that keeps
    references instead of copies would show the newest values in every frame)."""

    def _obs(self):
        if not hasattr(self, "_buf"):
            self._buf = _Counter._obs(self)
        for v in self._buf.values():
            v[...] = 128 if (self.t == 0 and v.dtype == np.uint8) else self.t
        return self._buf


def _reference_stacks(frames: list[dict], resets: list[int], n: int) -> list[dict]:
    """Independent reference: the stacked observation after each of ``frames`` (raw observations
    of one run, ``resets`` = indices where an episode starts): the last ``n`` frames of the
    current episode, oldest first, padded at the front with copies of its first frame."""
    out = []
    for i in range(len(frames)):
        start = max(r for r in resets if r <= i)
        idx = [max(start, j) for j in range(i - n + 1, i + 1)]
        out.append({k: np.stack([frames[j][k] for j in idx]) for k in frames[i]})
    return out


@pytest.mark.parametrize("num_frames", [1, 4])
@pytest.mark.parametrize(
    "make_inner",
    [
        pytest.param(lambda: __import__("vitas.envs").envs.make(
            "insertion-easy", image_size=16, max_episode_steps=5), id="insertion-easy"),
        pytest.param(lambda: __import__("vitas.envs").envs.make(
            "lift", image_size=16, max_episode_steps=5, seed=0), id="lift"),  # seed: cube size
        pytest.param(lambda: __import__("vitas.envs").envs.make(
            "egg-rotate", image_size=16, max_episode_steps=5), id="egg-rotate"),
        pytest.param(_Mutating, id="in-place-arrays"),
    ],
)
def test_framestack_matches_a_reference_across_resets_and_episode_ends(make_inner, num_frames):
    """FrameStack (gymnasium's FrameStackObservation underneath) against an independent reference
    on the Dict observations: two identical envs with the same seed and actions, one stacked."""
    stacked, raw = FrameStack(make_inner(), num_frames=num_frames), make_inner()
    rng = np.random.default_rng(0)
    frames, resets, got = [], [], []
    try:
        for episode, seed in enumerate([3, None, 5]):  # reset with a seed, without, with another
            resets.append(len(frames))
            o_s, _ = stacked.reset(seed=seed)
            o_r, _ = raw.reset(seed=seed)
            got.append(o_s)
            frames.append({k: np.array(v) for k, v in o_r.items()})
            for _ in range(7 if episode < 2 else 2):  # runs past the 5-step episode end
                a = rng.uniform(-1, 1, raw.action_space.shape).astype(np.float32)
                o_s, _, term, trunc, _ = stacked.step(a)
                o_r, *_ = raw.step(a)
                got.append(o_s)
                frames.append({k: np.array(v) for k, v in o_r.items()})
                if term or trunc:
                    break
    finally:
        stacked.close()
        raw.close()
    want = _reference_stacks(frames, resets, num_frames)
    assert len(got) == len(want) >= 10
    for g, w in zip(got, want):
        assert set(g) == set(w)
        assert list(g) == list(stacked.observation_space.spaces)  # the space's key order
        for k in w:
            assert g[k].dtype == w[k].dtype and g[k].shape == w[k].shape
            np.testing.assert_array_equal(g[k], w[k])
        assert stacked.observation_space.contains(g)
    assert stacked.get_wrapper_attr("tactile_channels") == raw.get_wrapper_attr("tactile_channels")


def test_observation_noise_statistics():
    env = ObservationNoise(_Counter(), level=0.1, seed=0)
    obs, _ = env.reset()
    rgb = obs["rgb"].astype(np.float64)
    big = ObservationNoise(_Counter(), level=0.1, seed=1)
    tac = np.concatenate([big.reset()[0]["tactile"].ravel() for _ in range(3)])
    assert tac.mean() == pytest.approx(0.0, abs=0.005)
    assert tac.std() == pytest.approx(0.1, rel=0.03)
    # rgb: sigma = level * 255 around 128 (192 values: loose bound), clipped uint8
    assert obs["rgb"].dtype == np.uint8
    assert rgb.std() == pytest.approx(25.5, rel=0.25)
    assert abs(rgb.mean() - 128) < 6
    assert obs["proprio"].tolist() == [0, 0, 0, 0]  # proprio untouched
    # same reset seed -> same noise; a different seed -> different noise
    a = env.reset(seed=3)[0]["tactile"]
    b = env.reset(seed=3)[0]["tactile"]
    c = env.reset(seed=4)[0]["tactile"]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert env.tactile_channels == 3


def test_observation_noise_on_touch_is_relative_to_a_firm_grasp():
    """tactile sigma = level x the env's tactile_scale (a firm grasp's reading), as rgb's sigma is
    level x the image range; an env without tactile_scale gets scale 1 (the test above)."""
    inner = _Counter()
    inner.tactile_scale = 0.02  # e.g. pad32's newton unit: a firm grasp reads ~0.014-0.02
    env = ObservationNoise(inner, level=0.3, seed=0)
    assert env.tactile_scale == 0.02
    tac = np.concatenate([env.reset()[0]["tactile"].ravel() for _ in range(3)])
    assert tac.std() == pytest.approx(0.3 * 0.02, rel=0.03)
    real = make_env("insertion-easy", frame_stack=1, noise=0.3, render_camera=False)
    try:
        scale = real.get_wrapper_attr("tactile_scale")
        area = 4 * 0.012 * 0.014 / 256  # the insertion pads: 24 x 28 mm, insertion-easy 16 x 16 taxels
        assert scale == pytest.approx(float(np.log1p(20e3 * area)), rel=1e-5)
    finally:
        real.close()


def test_observation_noise_level_zero_and_negative():
    env = ObservationNoise(_Counter(), level=0.0)
    obs, _ = env.reset()
    assert (obs["tactile"] == 0).all() and (obs["rgb"] == 128).all()
    with pytest.raises(ValueError, match="noise level"):
        ObservationNoise(_Counter(), level=-0.1)


def test_make_env_insertion_and_vector_thunks():
    env = make_env("insertion-easy", frame_stack=4, seed=0)
    try:
        obs, _ = env.reset(seed=1)
        assert obs["rgb"].shape == (4, 32, 32, 3)  # insertion-easy: 32x32 camera
        assert obs["tactile"].shape == (4, 6, 16, 16)  # and 16x16 pads (32x32 before 2026-12-22)
        assert obs["proprio"].shape == (4, 4)
        assert env.get_wrapper_attr("tactile_channels") == 3
    finally:
        env.close()
    thunk = functools.partial(
        make_env, "insertion-easy", frame_stack=2, seed=3, render_camera=False
    )
    thunk = pickle.loads(pickle.dumps(thunk))
    vec = gym.vector.SyncVectorEnv([thunk, thunk])
    try:
        obs, _info = vec.reset(seed=[1, 2])
        assert obs["tactile"].shape == (2, 2, 6, 16, 16)
        obs, *_ = vec.step(np.zeros((2, 3), np.float32))
        assert obs["proprio"].shape == (2, 2, 4)
    finally:
        vec.close()


# -- offscreen GL selection (vitas._gl) ---------------------------------------------------------
@pytest.fixture
def clean_gl_env(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    return monkeypatch


def test_gl_prefers_egl(clean_gl_env):
    clean_gl_env.setattr(_gl, "probe_egl", lambda: True)
    assert _gl.configure_offscreen_gl() == "egl"
    assert os.environ["MUJOCO_GL"] == "egl" and os.environ["PYOPENGL_PLATFORM"] == "egl"


def test_gl_falls_back_to_osmesa(clean_gl_env):
    clean_gl_env.setattr(_gl, "probe_egl", lambda: False)
    clean_gl_env.setattr(_gl, "probe_osmesa", lambda: True)
    assert _gl.configure_offscreen_gl() == "osmesa"
    assert os.environ["MUJOCO_GL"] == "osmesa"


def test_gl_neither_leaves_env_alone(clean_gl_env):
    clean_gl_env.setattr(_gl, "probe_egl", lambda: False)
    clean_gl_env.setattr(_gl, "probe_osmesa", lambda: False)
    assert _gl.configure_offscreen_gl() == ""
    assert "MUJOCO_GL" not in os.environ


def test_gl_probe_exception_never_raises(clean_gl_env):
    def boom():
        raise OSError("broken driver")

    clean_gl_env.setattr(_gl, "probe_egl", boom)
    assert _gl.configure_offscreen_gl() == ""


def test_gl_keeps_user_choice(clean_gl_env):
    clean_gl_env.setenv("MUJOCO_GL", "osmesa")
    clean_gl_env.setattr(_gl, "probe_egl", lambda: True)
    assert _gl.configure_offscreen_gl() == "osmesa"


def test_gl_single_threaded_llvmpipe_by_default(clean_gl_env):
    clean_gl_env.delenv("LP_NUM_THREADS", raising=False)
    clean_gl_env.setattr(_gl, "probe_egl", lambda: True)
    _gl.configure_offscreen_gl()
    assert os.environ["LP_NUM_THREADS"] == "0"
    clean_gl_env.setenv("LP_NUM_THREADS", "3")  # the user's value wins
    _gl.configure_offscreen_gl()
    assert os.environ["LP_NUM_THREADS"] == "3"


def test_gl_real_probe_runs():
    assert isinstance(_gl.probe_egl(), bool) and isinstance(_gl.probe_osmesa(), bool)
