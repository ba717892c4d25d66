"""Shadow-hand rotation tasks (vitas.envs.hand): contract, goals/success, tactile layout, options."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import gymnasium_robotics  # noqa: F401  (a hard dependency: a broken install fails here)
import mujoco
import numpy as np
import pytest

import vitas.envs as venvs
from vitas.envs import hand

TASKS = ["egg-rotate", "block-rotate", "pen-rotate", "pen-rotate-random"]


def _make(task: str, **options):
    return venvs.make(task, **options)


def _open_hand_action(env: hand.ShadowHandRotateEnv) -> np.ndarray:
    """Fingers straight (flexion joints at their 0 rad limit), no abduction, thumb centred."""
    a = np.zeros(20)
    for i in range(env.model.nu):
        name = env.model.actuator(i).name.removeprefix("robot0:A_")
        if name[:2] != "TH" and name[2:] in ("J2", "J1", "J4"):
            a[i] = -1.0
    return a


def _move_object_away(env: hand.ShadowHandRotateEnv) -> None:
    """Put the object on the (invisible) floor, far from the hand."""
    env.set_object_pose([1.5, 0.5, 0.05], [1.0, 0.0, 0.0, 0.0])


# ------------------------------------------------------------------------------ contract
@pytest.mark.parametrize("task", TASKS)
def test_contract_and_determinism(task):
    env, env2 = _make(task), _make(task)
    try:
        assert venvs.task_info(task).family == "hand"
        assert env.tactile_channels == 3
        d_prop = 49 if task == "pen-rotate-random" else 48
        assert env.observation_space["rgb"].shape == (64, 64, 3)
        assert env.observation_space["tactile"].shape == (3, 32, 32)
        assert env.observation_space["proprio"].shape == (d_prop,)
        assert env.action_space.shape == (20,)
        assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)

        obs, info = env.reset(seed=3)
        obs2, _ = env2.reset(seed=3)
        assert isinstance(info["is_success"], bool)
        rng = np.random.default_rng(0)
        for t in range(6):
            for o in (obs, obs2):
                assert o["rgb"].shape == (64, 64, 3) and o["rgb"].dtype == np.uint8
                assert o["tactile"].shape == (3, 32, 32) and o["tactile"].dtype == np.float32
                assert o["proprio"].shape == (d_prop,) and o["proprio"].dtype == np.float32
                assert np.isfinite(o["tactile"]).all() and np.isfinite(o["proprio"]).all()
                assert o in env.observation_space
            for k in obs:  # same seed, same actions -> identical observations
                np.testing.assert_array_equal(obs[k], obs2[k], err_msg=f"{k} at step {t}")
            a = rng.uniform(-1, 1, 20)
            obs, r, term, trunc, info = env.step(a)
            obs2, r2, *_ = env2.step(a)
            assert isinstance(info["is_success"], bool) and isinstance(r, float) and r == r2
            assert term is False and trunc is False
            # reward = -d_rot + 100 * success
            assert r == pytest.approx(-info["rot_error"] + 100.0 * info["is_success"])
        assert obs["rgb"].std() > 5  # a real picture, not a constant frame

        # a different seed starts from a (slightly) different state
        o3, _ = env2.reset(seed=4)
        o1, _ = env.reset(seed=3)
        assert not np.array_equal(o1["proprio"], o3["proprio"])
    finally:
        env.close()
        env2.close()


def test_episode_length_and_physics_only_mode():
    env = _make("block-rotate", max_episode_steps=3, render_camera=False)
    try:
        obs, _ = env.reset(seed=0)
        assert not obs["rgb"].any()
        truncs = [env.step(np.zeros(20))[3] for _ in range(3)]
        assert truncs == [False, False, True]
        assert env._renderer is None  # physics-only mode never created a renderer
        frame = env.render()  # render() still works on demand
        assert frame.shape == (64, 64, 3) and frame.std() > 5
    finally:
        env.close()


def test_image_size_option():
    env = _make("pen-rotate", image_size=32)
    try:
        obs, _ = env.reset(seed=0)
        assert obs["rgb"].shape == (32, 32, 3)
    finally:
        env.close()


def test_noise_option_uses_observation_noise_wrapper():
    env = _make("egg-rotate", noise=0.2)
    clean = _make("egg-rotate")
    try:
        assert env.tactile_channels == 3
        o, _ = env.reset(seed=1)
        c, _ = clean.reset(seed=1)
        np.testing.assert_array_equal(o["proprio"], c["proprio"])  # proprio is not noised
        # sigma = level x tactile_scale (a firm 1 N zone contact after symlog = log 2)
        assert env.get_wrapper_attr("tactile_scale") == pytest.approx(np.log(2.0))
        assert (o["tactile"] - c["tactile"]).std() == pytest.approx(0.2 * np.log(2.0), rel=0.1)
        assert np.abs(o["rgb"].astype(int) - c["rgb"].astype(int)).mean() > 10
    finally:
        env.close()
        clean.close()


# ------------------------------------------------------------------------------ goal / success
@pytest.mark.parametrize("task", ["egg-rotate", "block-rotate", "pen-rotate"])
def test_goal_is_fixed_rotation_about_z(task):
    env = _make(task)
    try:
        for seed in (0, 1):
            _, info = env.reset(seed=seed)
            assert info["goal_angle"] == pytest.approx(math.pi / 2)
            a = env._obj_qpos
            q0 = env.data.qpos[a + 3 : a + 7].copy()
            goal = env.goal
            np.testing.assert_allclose(goal[:3], env.data.qpos[a : a + 3])  # goal position = start
            np.testing.assert_allclose(
                goal[3:], hand.quat_mul(hand.quat_z(math.pi / 2), q0), atol=1e-12
            )
            assert info["is_success"] is False
            if task == "pen-rotate":  # pen: angle between long axes, slightly under the z rotation
                assert 1.3 < info["rot_error"] <= math.pi / 2 + 1e-9
            else:
                assert info["rot_error"] == pytest.approx(math.pi / 2, abs=1e-6)
    finally:
        env.close()


@pytest.mark.parametrize("task", ["egg-rotate", "block-rotate", "pen-rotate"])
def test_success_at_goal_pose_and_failure_when_wrong(task):
    env = _make(task, render_camera=False)
    try:
        env.reset(seed=2)
        a = env._obj_qpos
        goal = env.goal
        # Object at the goal orientation -> success, reward = 100 - d_rot.
        env.data.qpos[a + 3 : a + 7] = goal[3:]
        mujoco.mj_forward(env.model, env.data)
        reward, d_rot, success = env.evaluate()
        assert success is True and d_rot < 1e-6 and reward == pytest.approx(100.0, abs=1e-5)
        # Just inside / outside the 0.1 rad threshold: a tilt about an axis perpendicular to the
        # object's body z axis (so that the pen's long axis turns by the full angle too).
        u = np.cross(hand.quat_z_axis(goal[3:]), [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        for angle, expected in ((0.09, True), (0.11, False)):
            tilt = np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * u])
            q = hand.quat_mul(tilt, goal[3:])
            env.data.qpos[a + 3 : a + 7] = q
            mujoco.mj_forward(env.model, env.data)
            assert env.evaluate()[2] is expected, angle
        # Clearly wrong: the goal turned by a further 1 rad about z.
        env.data.qpos[a + 3 : a + 7] = hand.quat_mul(hand.quat_z(1.0), goal[3:])
        mujoco.mj_forward(env.model, env.data)
        reward, d_rot, success = env.evaluate()
        assert success is False and d_rot > 0.5 and reward == pytest.approx(-d_rot)
    finally:
        env.close()


def test_zero_target_angle_is_success_through_step():
    env = _make("block-rotate", target_angle=0.0, render_camera=False)
    try:
        _, info = env.reset(seed=0)
        assert info["is_success"] is True and info["rot_error"] < 1e-9
        _, reward, _, _, info = env.step(np.zeros(20))  # zero action = the settling pose
        assert info["is_success"] is True and reward > 99.0
    finally:
        env.close()


def test_pen_axis_metric_ignores_spin_about_the_pen():
    env = _make("pen-rotate", target_angle=0.0, render_camera=False)
    try:
        env.reset(seed=0)
        a = env._obj_qpos
        q = env.data.qpos[a + 3 : a + 7].copy()
        body_z_1rad = np.array([math.cos(0.5), 0.0, 0.0, math.sin(0.5)])
        spin = hand.quat_mul(q, body_z_1rad)  # a 1 rad spin about the pen's own axis
        env.data.qpos[a + 3 : a + 7] = spin
        assert env.rotation_error() < 1e-6
        assert hand.quat_angle(spin, env.goal[3:]) == pytest.approx(1.0)
    finally:
        env.close()


def test_pen_rotate_random_goals():
    env = _make("pen-rotate-random", render_camera=False)
    narrow = _make("pen-rotate-random", render_camera=False, angle_range=0.5)
    try:
        angles = []
        for seed in range(8):
            obs, info = env.reset(seed=seed)
            theta = info["goal_angle"]
            assert -math.pi <= theta <= math.pi
            assert obs["proprio"][-1] == pytest.approx(theta, abs=1e-6)  # visible to the policy
            a = env._obj_qpos
            q0 = env.data.qpos[a + 3 : a + 7]
            np.testing.assert_allclose(
                env.goal[3:], hand.quat_mul(hand.quat_z(theta), q0), atol=1e-12
            )
            angles.append(theta)
        assert len(set(np.round(angles, 6))) == 8  # different seeds, different goals
        assert max(angles) - min(angles) > 2.0  # spread over the wide range
        assert env.reset(seed=5)[1]["goal_angle"] == angles[5]  # seeded
        narrow_angles = [narrow.reset(seed=s)[1]["goal_angle"] for s in range(8)]
        assert all(abs(t) <= 0.5 for t in narrow_angles) and len(set(narrow_angles)) == 8
    finally:
        env.close()
        narrow.close()


# ------------------------------------------------------------------------------ tactile
def test_tactile_layout_known_answer():
    env = _make("egg-rotate", render_camera=False)
    try:
        env.reset(seed=0)
        values = np.arange(1, hand.N_TOUCH + 1, dtype=np.float64) * 0.5
        env.data.sensordata[env._touch_adr] = values
        canvas = env.tactile()
        by_name = dict(zip(env.touch_sensor_names, values))
        # Cells from the table in docs/envs.md (Shadow-hand section) (row, col), channel 0.
        expected = {
            "robot0:TS_fftip_tip": (5, 21),
            "robot0:TS_thtip_back_left": (7, 27),
            "robot0:TS_lfmiddle_front_right": (12, 4),
            "robot0:TS_mfproximal_front_left_bottom": (19, 14),
            "robot0:TS_rfproximal_front_right_top": (17, 10),
            "robot0:TS_ffproximal_back_left": (18, 20),
            "robot0:TS_thproximal_tip": (17, 28),
            "robot0:TS_lfmetacarpal_front": (24, 3),
            "robot0:TS_palm_fl": (23, 14),
            "robot0:TS_palm_bm": (24, 15),
            "robot0:TS_palm_b0": (25, 15),
            "robot0:TS_palm_b1": (25, 14),
        }
        for name, (r, c) in expected.items():
            assert canvas[0, r, c] == pytest.approx(math.log1p(by_name[name])), name
            assert hand.tactile_cell(name) == (r, c)
        assert not canvas[1:].any()  # no shear channels for scalar touch sensors
        assert np.count_nonzero(canvas) == hand.N_TOUCH  # every sensor in its own cell
        assert np.expm1(canvas[0]).sum() == pytest.approx(values.sum(), rel=1e-5)  # symlog inverse
        # every sensor lies inside its body's 3x3 block
        for name in env.touch_sensor_names:
            r, c = hand.tactile_cell(name)
            assert any(
                r0 <= r < r0 + 3 and c0 <= c < c0 + 3 for r0, c0 in hand.TACTILE_BLOCKS.values()
            )
        # symlog keeps the sign (negative values only appear with observation noise)
        env.data.sensordata[env._touch_adr] = -values
        assert env.tactile()[0, 5, 21] == pytest.approx(-math.log1p(by_name["robot0:TS_fftip_tip"]))
    finally:
        env.close()


@pytest.mark.parametrize("task", ["egg-rotate", "block-rotate", "pen-rotate"])
def test_tactile_zero_without_contact_and_on_when_object_rests(task):
    env = _make(task, render_camera=False)
    try:
        obs, _ = env.reset(seed=0)
        palm_r, palm_c = hand.TACTILE_BLOCKS["palm"]
        # the object rests on the palm after the reset
        assert obs["tactile"][0, palm_r : palm_r + 3, palm_c : palm_c + 3].sum() > 0.05
        assert env.touch_readings().sum() > 1.0  # newtons
        # object far away and the fingers straight: nothing touches any sensor
        _move_object_away(env)
        for _ in range(10):
            obs, *_ = env.step(_open_hand_action(env))
        assert np.abs(env.touch_readings()).max() < 1e-9
        assert not obs["tactile"].any()
    finally:
        env.close()


# ------------------------------------------------------------------------------ options
@pytest.mark.parametrize(
    "task, options, needle",
    [
        ("egg-rotate", {"image_size": 0}, "image_size=0"),
        ("egg-rotate", {"image_size": 64.5}, "image_size=64.5"),
        ("egg-rotate", {"image_size": True}, "image_size=True"),
        ("block-rotate", {"noise": -0.1}, "noise=-0.1"),
        ("block-rotate", {"noise": float("nan")}, "noise=nan"),
        ("pen-rotate", {"render_camera": "yes"}, "render_camera='yes'"),
        ("pen-rotate", {"max_episode_steps": 0}, "max_episode_steps=0"),
        ("pen-rotate", {"target_angle": 4.0}, "target_angle=4.0"),
        ("pen-rotate-random", {"angle_range": 0.0}, "angle_range=0.0"),
        ("pen-rotate-random", {"angle_range": 3.5}, "angle_range=3.5"),
        ("pen-rotate-random", {"target_angle": 1.0}, "target_angle"),  # not an option there
        ("egg-rotate", {"angle_range": 1.0}, "angle_range"),  # not an option there
    ],
)
def test_bad_options(task, options, needle):
    with pytest.raises(ValueError, match=None) as exc:
        _make(task, **options)
    assert needle in str(exc.value)


def test_bad_action_shape():
    env = _make("egg-rotate", render_camera=False)
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(19))
    finally:
        env.close()


# ------------------------------------------------------------------------------ picture
def test_picture_hand_and_object_visible(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(10, 6.5))
    for j, task in enumerate(["egg-rotate", "block-rotate", "pen-rotate"]):
        env = _make(task)
        try:
            obs, _ = env.reset(seed=1)
            rgb = obs["rgb"]
            # the hand (light grey / white) fills a good part of the 64x64 frame
            grey = (rgb.min(-1) > 90) & (rgb.max(-1).astype(int) - rgb.min(-1) < 30)
            assert grey.mean() > 0.1, task
            # the object is in view: removing it changes many pixels
            _move_object_away(env)
            without = env.render()
            changed = np.abs(rgb.astype(int) - without.astype(int)).max(-1) > 30
            assert changed.sum() > 40, (task, changed.sum())
        finally:
            env.close()
        axes[0, j].imshow(rgb, interpolation="nearest")
        axes[0, j].set_title(f"{task}: rgb 64x64")
        im = axes[1, j].imshow(obs["tactile"][0], cmap="hot", interpolation="nearest", vmin=0)
        axes[1, j].set_title("tactile ch0 (symlog N)")
        fig.colorbar(im, ax=axes[1, j], fraction=0.046)
    fig.tight_layout()
    out = os.path.join(os.environ.get("VITAS_PICTURE_DIR", str(tmp_path)), "hand_tasks.png")
    fig.savefig(out, dpi=80)
    plt.close(fig)
    assert os.path.getsize(out) > 10_000


# ------------------------------------------------------------------------------ benchmark helper
def test_benchmark_reports_consistent_figures():
    # Speed itself is measured in benchmarks/ (no timing assertion here): the helper runs the
    # requested number of steps (resets included) and its figures are consistent with each other.
    r = hand.benchmark("egg-rotate", steps=30, image_size=16, render_camera=False)
    assert r["steps"] == 30.0
    assert r["steps_per_s"] > 0 and r["cpu_steps_per_s"] > 0
    assert r["ms_per_step"] * r["steps_per_s"] == pytest.approx(1e3, rel=1e-9)
