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
from vitas.envs.wrappers import FrameStack, ObservationNoise, make_env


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
        assert obs["rgb"].shape == (4, 64, 64, 3)
        assert obs["tactile"].shape == (4, 6, 32, 32)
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
        obs, info = vec.reset(seed=[1, 2])
        assert obs["tactile"].shape == (2, 2, 6, 32, 32)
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
