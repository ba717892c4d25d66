"""Classic insertion tasks (insertion-classic, insertion-easy; vitas.envs.insertion): solvable by
the scripted controller, right success flag, touch, options. M3L's insertion: test_insertion_m3l."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import vitas  # noqa: F401
import vitas.envs as E
from vitas.envs.insertion import PEG_SHAPES, SUCCESS_DIST, scripted_action


def _run_scripted(env, seed: int, max_steps: int = 150):
    _obs, info = env.reset(seed=seed)
    for t in range(max_steps):
        _obs, reward, term, trunc, info = env.step(scripted_action(env))
        if term or trunc:
            return term, info, reward, t + 1
    return False, info, reward, max_steps


def test_scripted_controller_solves_insertion():
    env = E.make("insertion-classic", render_camera=False)
    try:
        wins, shapes = 0, set()
        for seed in range(5):
            term, info, reward, _steps = _run_scripted(env, seed)
            shapes.add(info["peg_shape"])
            if term:
                # success flag == dist below 4 mm, the episode ends, bonus paid
                assert info["is_success"] is True and info["dist"] < SUCCESS_DIST
                assert reward > 5.0
                wins += 1
        assert wins >= 4, f"scripted controller solved only {wins}/5"
        assert len(shapes) >= 2  # shapes are re-sampled per reset
    finally:
        env.close()


def test_no_success_without_insertion():
    env = E.make("insertion-classic", render_camera=False)
    try:
        _obs, info = env.reset(seed=0)
        assert info["is_success"] is False
        for _ in range(10):  # hover: peg stays ~5 cm above the holder
            _obs, reward, term, _trunc, info = env.step(np.zeros(3, np.float32))
        assert not term and info["is_success"] is False
        assert info["dist"] > 0.05
        assert reward == pytest.approx(-np.log(100 * info["dist"] + 1), rel=1e-6)
    finally:
        env.close()


def test_touch_when_holding_and_zero_without_contact():
    env = E.make("insertion-classic", render_camera=False)
    try:
        obs, _ = env.reset(seed=1)
        u = env.unwrapped
        assert obs["tactile"].shape == (6, 32, 32)
        raw = u.reader.read_raw(u.data)
        for pad in range(2):
            assert raw[3 * pad].sum() > 2.0  # the grip force, N
            assert (raw[3 * pad] > 0).mean() > 0.10  # dense footprint of the peg's face
        # weight of the peg held by friction: shear along the pads' y (= world up) is downward
        assert raw[2].sum() + raw[5].sum() == pytest.approx(-0.05 * 9.81, abs=0.15)
        # take the peg away: no contact, zero touch
        qa = u.model.joint(f"peg_{u.peg_shape}_free").qposadr[0]
        u.data.qpos[qa : qa + 3] = [1.0, 1.0, 1.0]
        mujoco.mj_forward(u.model, u.data)
        assert not u.reader.read(u.data).any()
    finally:
        env.close()


def test_reset_does_not_rebuild_and_randomises():
    env = E.make("insertion-classic", holder_range=0.03, render_camera=False)
    try:
        model = env.unwrapped.model
        holders, shapes = [], set()
        for seed in range(12):
            _, info = env.reset(seed=seed)
            holders.append(env.unwrapped.target_pos()[:2])
            shapes.add(info["peg_shape"])
            assert env.unwrapped.model is model
        holders = np.array(holders)
        assert np.abs(holders).max() <= 0.03 and holders.std(axis=0).min() > 0.005
        assert shapes == set(PEG_SHAPES)
    finally:
        env.close()


def test_camera_obs_and_render():
    env = E.make("insertion-easy")
    try:
        obs, _ = env.reset(seed=0)
        assert obs["rgb"].shape == (32, 32, 3) and obs["rgb"].dtype == np.uint8  # its default
        assert obs["rgb"].std() > 5  # a real picture, not a blank
        np.testing.assert_array_equal(env.render(), obs["rgb"])
        renderer = env.unwrapped._renderer
        env.reset(seed=1)
        assert env.unwrapped._renderer is renderer  # reset re-creates nothing
        assert obs["proprio"].shape == (4,) and obs["proprio"].dtype == np.float32
        assert env.unwrapped.tactile_channels == 3
    finally:
        env.close()


def test_real16_option():
    env = E.make("insertion-classic", tactile_model="real16", render_camera=False)
    try:
        obs, _ = env.reset(seed=0)
        assert env.unwrapped.tactile_channels == 1
        assert obs["tactile"].shape == (2, 16, 16)
        assert obs["tactile"].min() >= 0 and obs["tactile"].max() == pytest.approx(1.0)
        assert env.observation_space["tactile"].shape == (2, 16, 16)
    finally:
        env.close()


def test_tactile_size_coarser_taxels_read_the_same_forces():
    """insertion-easy's 16x16 pads (its default) against tactile_size=32 on the same episode: the
    physics and the camera are identical (the taxel grid is the sensor's, not the contact
    geometry), each channel's total force over a pad is the same (the reader spreads the pad's
    net force over its taxels), and a 16x16 taxel reads about the sum of the 2x2 32x32 taxels
    on its patch (the depth weights come from different meshes: within 20% of the peak)."""
    a, b = E.make("insertion-easy"), E.make("insertion-easy", tactile_size=32)
    try:
        assert a.observation_space["tactile"].shape == (6, 16, 16)
        assert b.observation_space["tactile"].shape == (6, 32, 32)
        oa, _ = a.reset(seed=3)
        ob, _ = b.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(20):
            act = rng.uniform(-1, 1, 3).astype(np.float32)
            oa, *_ = a.step(act)
            ob, *_ = b.step(act)
        np.testing.assert_array_equal(oa["proprio"], ob["proprio"])
        np.testing.assert_array_equal(oa["rgb"], ob["rgb"])
        ra = a.unwrapped.reader.read_raw(a.unwrapped.data)
        rb = b.unwrapped.reader.read_raw(b.unwrapped.data)
        assert ra[0].sum() > 1.0 and ra[3].sum() > 1.0  # both pads hold the peg (newtons)
        np.testing.assert_allclose(ra.reshape(6, -1).sum(1), rb.reshape(6, -1).sum(1),
                                   rtol=1e-4, atol=1e-5)
        pooled = rb.reshape(6, 16, 2, 16, 2).sum((2, 4))
        assert np.abs(pooled - ra).max() < 0.2 * np.abs(ra).max()
        # the noise unit is a firm grasp's reading per taxel: 4x the force on a 4x larger taxel
        scale = a.unwrapped.reader.reference_force[0, 0, 0] / b.unwrapped.reader.reference_force[0, 0, 0]
        assert scale == pytest.approx(4.0)
    finally:
        a.close()
        b.close()


def test_noisy_variant_is_noisy_and_seeded():
    a = E.make("insertion-classic", noise=0.3, render_camera=False)
    b = E.make("insertion-classic", render_camera=False)
    try:
        oa, _ = a.reset(seed=5)
        ob, _ = b.reset(seed=5)
        diff = oa["tactile"] - ob["tactile"]
        # sigma = level x tactile_scale (a taxel at 20 kPa in pad32's newton unit)
        assert diff.std() == pytest.approx(0.3 * a.get_wrapper_attr("tactile_scale"), rel=0.05)
        oa2, _ = a.reset(seed=5)
        np.testing.assert_array_equal(oa["tactile"], oa2["tactile"])
        assert a.get_wrapper_attr("tactile_channels") == 3
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize(
    "option, value",
    [
        ("peg_shapes", ("box", "sphere")),
        ("peg_shapes", ()),
        ("tactile_model", "pad64"),
        ("holder_range", 0.5),
        ("clearance", -0.001),
        ("max_episode_steps", 0),
        ("render_camera", "yes"),
        ("tactile_size", 2),
        ("tactile_size", 16.5),
        ("tactile_size", True),
    ],
)
def test_bad_options(option, value):
    with pytest.raises(ValueError, match=option):
        E.make("insertion-classic", **{option: value})


def test_peg_shapes_string_forms():
    env = E.make("insertion-classic", peg_shapes="box,rect", render_camera=False)
    assert env.unwrapped.peg_shapes == ("box", "rect")
    env.close()


@pytest.mark.slow
def test_easy_random_policy_rarely_succeeds():
    env = E.make("insertion-easy", render_camera=False)
    env.action_space.seed(123)
    wins = 0
    for ep in range(50):
        env.reset(seed=1000 + ep)
        while True:
            _, _, term, trunc, info = env.step(env.action_space.sample())
            if term or trunc:
                break
        wins += info["is_success"]
    env.close()
    assert wins / 50 <= 0.10, f"random policy succeeds {wins}/50 on insertion-easy"


@pytest.mark.slow
def test_scripted_controller_all_shapes_many_seeds():
    env = E.make("insertion-classic", render_camera=False)
    wins = sum(_run_scripted(env, seed)[0] for seed in range(20))
    env.close()
    assert wins >= 18
