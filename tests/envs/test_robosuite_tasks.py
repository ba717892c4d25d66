"""robosuite task family: contract, tactile pads, scripted lift expert, options, resets.

Default part: ~30-50 s on a loaded 2-core machine (robosuite import ~1.5 s, each env build
0.2-1 s, each step 10-40 ms). Slow part: success rates over more seeds and the lift variants.
"""

from __future__ import annotations

import os
import subprocess
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest

from vitas.envs import make, task_info
from vitas.envs.robosuite import (
    TASKS,
    RobosuiteOptions,
    pos_action,
    rot_action,
    scripted_lift_action,
)
from vitas.envs.robosuite.visuals import LIGHT_SUFFIX

# task -> (pads P, action dim, proprio dim)
EXPECTED = {
    "lift": (2, 7, 9),
    "lift-cap": (2, 7, 9),
    "lift-can": (2, 7, 9),
    "door": (2, 6, 9),
    "dual-arm-lift": (4, 14, 18),
    "stack": (2, 7, 9),
    "wipe": (2, 6, 7),
    "assembly": (2, 7, 9),
}


@pytest.fixture(scope="module")
def lift_env():
    env = make("lift")
    yield env
    env.close()


def test_all_tasks_registered_in_family():
    assert set(TASKS) == set(EXPECTED)
    for name, task in TASKS.items():
        info = task_info(name)
        assert info.family == "robosuite"
        assert info.defaults["max_episode_steps"] == task.horizon
        assert info.defaults["image_size"] == 64 and info.defaults["render_camera"] is True


def test_module_import_does_not_import_robosuite():
    code = (
        "import sys, vitas.envs, vitas.envs.robosuite, vitas.envs.robosuite.control, "
        "vitas.envs.robosuite.experts; "
        "assert 'robosuite' not in sys.modules, 'robosuite imported at module import'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("task", list(EXPECTED))
def test_task_contract(task):
    pads, n_act, n_prop = EXPECTED[task]
    env = make(task)
    try:
        assert env.tactile_channels == 3
        assert env.action_space == gym.spaces.Box(-1.0, 1.0, (n_act,), np.float32)
        obs, info = env.reset(seed=0)
        assert info["is_success"] is False
        rng = np.random.default_rng(0)
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(rng.uniform(-0.3, 0.3, n_act))
            assert isinstance(info["is_success"], bool)
            assert isinstance(reward, float) and np.isfinite(reward)
            assert isinstance(terminated, bool) and isinstance(truncated, bool)
        assert obs["rgb"].shape == (64, 64, 3) and obs["rgb"].dtype == np.uint8
        assert obs["tactile"].shape == (pads * 3, 32, 32) and obs["tactile"].dtype == np.float32
        assert obs["proprio"].shape == (n_prop,) and obs["proprio"].dtype == np.float32
        assert env.observation_space.contains(obs)
        assert np.isfinite(obs["tactile"]).all() and np.isfinite(obs["proprio"]).all()
        assert obs["rgb"].std() > 5, "camera frame is (nearly) constant"
        np.testing.assert_array_equal(env.render(), obs["rgb"])
        state = env.unwrapped.sim_state()
        assert state["eef_pos"].shape == (len(TASKS[task].robots), 3)
        # proprio starts with robot0's eef position
        np.testing.assert_allclose(obs["proprio"][:3], state["eef_pos"][0], atol=1e-5)
    finally:
        env.close()


def test_zero_touch_without_contact_and_scripted_lift_holds_with_touch(lift_env):
    env = lift_env
    obs, _ = env.reset(seed=0)
    assert not obs["tactile"].any(), "tactile must be zero without contact"
    held = None
    for _ in range(80):
        obs, _, _, _, info = env.step(scripted_lift_action(env))
        if info["is_success"]:
            held = obs
            break
    assert held is not None, "scripted lift did not succeed on seed 0"
    assert env.unwrapped.is_grasping("cube")
    normal = held["tactile"][[0, 3]]  # normal channel of both finger pads
    assert (normal > 0).any(axis=(1, 2)).all(), "both finger pads must sense the held cube"


def test_scripted_lift_success_rate():
    env = make("lift", render_camera=False)
    try:
        wins = 0
        for seed in range(3):
            env.reset(seed=seed)
            for _ in range(80):
                _, _, _, _, info = env.step(scripted_lift_action(env))
                if info["is_success"]:
                    wins += 1
                    break
        assert wins >= 2, f"scripted lift succeeded on {wins}/3 seeds"
    finally:
        env.close()


def test_reset_keeps_model_and_seed_is_deterministic(lift_env):
    env = lift_env.unwrapped
    model = env._model
    env.reset(seed=5)
    a = env.sim_state()["objects"]["cube"]["pos"]
    for _ in range(2):
        env.step(np.zeros(7))
    env.reset(seed=5)
    b = env.sim_state()["objects"]["cube"]["pos"]
    env.reset(seed=6)
    c = env.sim_state()["objects"]["cube"]["pos"]
    assert env._model is model and env.rs.sim.model._model is model  # no recompilation
    np.testing.assert_allclose(a, b, atol=1e-9)
    assert np.abs(a - c).max() > 1e-4


def test_truncation_at_max_episode_steps():
    env = make("lift", render_camera=False, max_episode_steps=3)
    try:
        env.reset(seed=0)
        flags = [env.step(np.zeros(7))[3] for _ in range(3)]
        assert flags == [False, False, True]
        obs, _ = env.reset(seed=0)
        assert not obs["rgb"].any(), "render_camera=False must give an all-zero frame"
    finally:
        env.close()


def test_pad_normals_point_at_the_other_finger(lift_env):
    env = lift_env.unwrapped
    env.reset(seed=0)
    m, d = env._model, env._data
    left, right = (m.geom(f"robot0_{s}_finger_pad").id for s in ("left", "right"))
    for a, b in ((left, right), (right, left)):
        normal = d.geom_xmat[a].reshape(3, 3)[:, 2]  # pad +z
        to_other = d.geom_xpos[b] - d.geom_xpos[a]
        assert normal @ to_other / np.linalg.norm(to_other) > 0.99


def _world_vertices(m, d, geom: int) -> np.ndarray:
    mesh = m.geom_dataid[geom]
    v = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
    return d.geom_xpos[geom] + v @ d.geom_xmat[geom].reshape(3, 3).T


def test_light_robot_twins_match_collision_geoms_and_keep_mass():
    light, full = make("lift", seed=0), make("lift", seed=0, light_robot=False)
    try:
        m, d = light.unwrapped._model, light.unwrapped._data
        twins = [m.geom(i).name for i in range(m.ngeom) if m.geom(i).name.endswith(LIGHT_SUFFIX)]
        assert len(twins) >= 8
        hulls = 0
        for name in twins:
            t, c = m.geom(name).id, m.geom(name[: -len(LIGHT_SUFFIX)]).id
            assert m.geom_group[t] == 1 and m.geom_contype[t] == 0 and m.geom_conaffinity[t] == 0
            if m.geom_type[t] == 7 and m.geom_dataid[t] != m.geom_dataid[c]:
                # drawn with a convex hull of the collision mesh: every hull vertex is one of
                # the collision mesh's vertices, in the world
                hulls += 1
                vt, vc = _world_vertices(m, d, t), _world_vertices(m, d, c)
                assert m.mesh_facenum[m.geom_dataid[t]] < m.mesh_facenum[m.geom_dataid[c]]
                dist = np.linalg.norm(vt[:, None, :] - vc[None, :, :], axis=2).min(axis=1)
                assert dist.max() < 1e-6
            else:
                np.testing.assert_allclose(d.geom_xpos[t], d.geom_xpos[c], atol=1e-9)
                np.testing.assert_allclose(d.geom_xmat[t], d.geom_xmat[c], atol=1e-9)
        assert hulls >= 1  # Panda link1's 12.5k-face collision mesh
        np.testing.assert_allclose(m.body_mass, full.unwrapped._model.body_mass, rtol=1e-9)
        np.testing.assert_allclose(m.body_inertia, full.unwrapped._model.body_inertia, rtol=1e-9)
    finally:
        light.close()
        full.close()


def test_real16_tactile_model():
    env = make("lift", tactile_model="real16", render_camera=False)
    try:
        obs, _ = env.reset(seed=0)
        assert env.tactile_channels == 1 and obs["tactile"].shape == (2, 16, 16)
    finally:
        env.close()


def test_noise_option_wraps_env():
    env = make("lift", noise=0.1, render_camera=False)
    try:
        assert env.tactile_channels == 3
        obs, _ = env.reset(seed=0)
        # noise on the (zero) tactile image: sigma = level x tactile_scale
        scale = env.get_wrapper_attr("tactile_scale")
        assert obs["tactile"].std() == pytest.approx(0.1 * scale, rel=0.1)
    finally:
        env.close()


@pytest.mark.parametrize(
    "option, value",
    [
        ("image_size", 8),
        ("image_size", 64.0),
        ("noise", -0.1),
        ("noise", float("nan")),
        ("render_camera", "yes"),
        ("max_episode_steps", 0),
        ("tactile_model", "gelsight"),
        ("camera", ""),
        ("seed", 1.5),
        ("object_state", 1),
    ],
)
def test_bad_option_values(option, value):
    with pytest.raises(ValueError, match=option):
        RobosuiteOptions(**{option: value})


def test_bad_camera_and_unknown_option():
    with pytest.raises(ValueError, match="camera='nope'.*agentview"):
        make("lift", camera="nope")
    with pytest.raises(ValueError, match="unknown option"):
        make("lift", colour=True)


def test_object_state_appends_the_object_poses_to_proprio():
    plain, priv = make("stack", render_camera=False), make("stack", render_camera=False, object_state=True)
    try:
        o, _ = plain.reset(seed=3)
        p, _ = priv.reset(seed=3)
        assert priv.observation_space["proprio"].shape == (9 + 23,) and p["proprio"].shape == (32,)
        np.testing.assert_array_equal(p["proprio"][:9], o["proprio"])  # the usual part is unchanged
        objects = priv.unwrapped.sim_state()["objects"]
        # robosuite's Stack object-state starts with cube A's pos + quat, then cube B's
        np.testing.assert_allclose(p["proprio"][9:12], objects["cubeA"]["pos"], atol=1e-6)
        np.testing.assert_allclose(p["proprio"][16:19], objects["cubeB"]["pos"], atol=1e-6)
        p2, *_ = priv.step(np.zeros(7, np.float32))
        assert p2["proprio"].shape == (32,)
    finally:
        plain.close()
        priv.close()


def test_door_keeps_gripper_closed():
    env = make("door", render_camera=False)
    try:
        env.reset(seed=0)
        for _ in range(5):
            obs, *_ = env.step(np.zeros(6))
        assert np.abs(env.unwrapped.gripper_qpos()).max() < 0.01  # closed fingers
        assert not obs["tactile"].any(), "closed pads must not feel each other (contact excluded)"
    finally:
        env.close()


def test_pos_action_reaches_targets_in_each_robot_base_frame():
    # the two opposed Pandas have bases rotated by -+90 deg about z: a world-frame command
    # would send robot1 the wrong way
    env = make("dual-arm-lift", render_camera=False)
    try:
        env.reset(seed=0)
        e = env.unwrapped
        targets = [e.eef_pos(i) + np.array([0.05, 0.03, 0.04]) for i in range(2)]
        for _ in range(15):
            action = np.zeros(14)
            for i in range(2):
                action[7 * i : 7 * i + 3] = pos_action(env, targets[i], arm=i)
            env.step(action)
        for i in range(2):  # from 7.1 cm away
            assert np.linalg.norm(e.eef_pos(i) - targets[i]) < 0.015
    finally:
        env.close()


def test_rot_action_turns_to_target_orientation(lift_env):
    import mujoco

    env = lift_env
    env.reset(seed=0)
    e = env.unwrapped
    start_pos, q = e.eef_pos(), np.roll(e.eef_quat(), 1)  # wxyz
    turned = np.zeros(4)
    mujoco.mju_mulQuat(turned, np.array([np.cos(0.2), 0.0, 0.0, np.sin(0.2)]), q)  # +0.4 rad z
    target = np.roll(turned, -1)  # xyzw

    def angle(a, b):
        return 2 * np.arccos(min(1.0, abs(float(np.dot(a, b)))))

    assert angle(e.eef_quat(), target) == pytest.approx(0.4, abs=1e-6)
    for _ in range(20):
        action = np.zeros(7)
        action[:3] = pos_action(env, start_pos)
        action[3:6] = rot_action(env, target)
        env.step(action)
    assert angle(e.eef_quat(), target) < 0.08
    assert np.linalg.norm(e.eef_pos() - start_pos) < 0.01


def test_wipe_pads_feel_the_table_and_robosuite_sensors_stay_fresh():
    # sensors are disabled in the physics substeps and evaluated once per control step:
    # robosuite's Wipe reads its eef force sensor (contact reward) after the substeps
    env = make("wipe", render_camera=False)
    try:
        obs, _ = env.reset(seed=0)
        assert not obs["tactile"].any()
        rs = env.unwrapped.rs
        forces_seen_by_reward = []
        reward_fn = rs.reward

        def spy(action=None):  # robosuite calls reward() inside _post_action
            forces_seen_by_reward.append(np.linalg.norm(rs.robots[0].ee_force["right"]))
            return reward_fn(action)

        rs.reward = spy
        action = np.zeros(6)
        action[2] = -0.3  # press down
        after_step = []
        for _ in range(80):
            obs, _, terminated, _, _ = env.step(action)
            after_step.append(np.linalg.norm(rs.robots[0].ee_force["right"]))
            if obs["tactile"].reshape(2, 3, 32, 32)[:, 0].any(axis=(1, 2)).all():
                break
        # the reward saw this step's force (not the previous step's)
        np.testing.assert_allclose(forces_seen_by_reward, after_step, rtol=1e-9, atol=1e-9)
        assert not terminated
        assert obs["tactile"].reshape(2, 3, 32, 32)[:, 0].any(axis=(1, 2)).all()
        assert rs._has_gripper_contact
        assert forces_seen_by_reward[-1] > 1.0  # fresh when robosuite computes its reward
    finally:
        env.close()


def test_wipe_tool_with_pads_still_wipes_markers():
    # robosuite wipes a marker only if it lies above the plane of the tool's corner geoms: pads
    # standing proud of the surface (or with friction 1 instead of the tool's 0.001) broke that
    env = make("wipe", render_camera=False)
    try:
        env.reset(seed=0)
        e = env.unwrapped
        rs = e.rs
        for _ in range(80):
            left = [m for m in rs.model.mujoco_arena.markers if m not in rs.wiped_markers]
            pos = np.stack([e._data.xpos[rs.sim.model.body_name2id(m.root_body)] for m in left])
            eef = e.eef_pos()
            target = pos[np.argmin(np.linalg.norm(pos[:, :2] - eef[:2], axis=1))].copy()
            target[2] += 0.05 if np.linalg.norm(target[:2] - eef[:2]) > 0.02 else -0.06
            action = np.zeros(6)
            action[:3] = pos_action(env, target, gain=0.4)
            env.step(action)
        assert e.sim_state()["markers_left"] <= 95
    finally:
        env.close()


def test_pads_take_robosuite_contact_parameters():
    for task, template in (
        ("lift", "gripper0_right_finger1_pad_collision"),
        ("wipe", "gripper0_right_wiping_surface1a"),
    ):
        env = make(task, render_camera=False)
        try:
            m = env.unwrapped._model
            pad = m.geom(f"{env.unwrapped._pads[0].name}_pad")
            ref = m.geom(template)
            np.testing.assert_array_equal(pad.friction, ref.friction)
            np.testing.assert_array_equal(pad.solref, ref.solref)
            np.testing.assert_array_equal(pad.solimp, ref.solimp)
        finally:
            env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", ["lift", "lift-cap", "lift-can"])
def test_scripted_lift_success_rate_10_seeds(task):
    env = make(task, render_camera=False)
    try:
        wins = 0
        for seed in range(10):
            env.reset(seed=seed)
            for _ in range(120):
                _, _, _, _, info = env.step(scripted_lift_action(env))
                if info["is_success"]:
                    wins += 1
                    break
        assert wins >= 8, f"{task}: scripted lift succeeded on {wins}/10 seeds"
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", list(EXPECTED))
def test_full_episode_random_actions(task):
    env = make(task, max_episode_steps=40)
    try:
        env.reset(seed=1)
        rng = np.random.default_rng(1)
        for _ in range(40):
            action = rng.uniform(-1, 1, env.action_space.shape)
            obs, _, terminated, truncated, _ = env.step(action)
            assert np.isfinite(obs["tactile"]).all() and np.isfinite(obs["proprio"]).all()
            if terminated:
                break
        assert terminated or truncated
    finally:
        env.close()
