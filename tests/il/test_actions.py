"""Position-setpoint actions (``action_mode="abs_pos"``, vitas.il.actions): known answers, the
inverse at execution, the dataset's conversion with each step's own proprio, the evaluation
loop converting from the position at the executed step, and the refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vitas.il.actions import (
    OSC_POS_SCALE,
    check_abs_pos_task,
    to_env_action,
    to_policy_actions,
)
from vitas.il.data import DemoSequenceDataset, open_demos

from .test_data import write


def test_setpoints_known_answer_and_inverse():
    acts = np.array([[0.2, -0.4, 1.0, 0.3, 1.0], [0.0, 0.0, -1.0, -0.3, -1.0]], np.float32)
    prop = np.array([[1.0, 2.0, 3.0, 9.0], [0.5, 0.5, 0.5, 9.0]], np.float32)
    abs_ = to_policy_actions(acts, prop, "abs_pos")
    np.testing.assert_allclose(abs_[0], [1.01, 1.98, 3.05, 0.3, 1.0], rtol=1e-6)
    np.testing.assert_allclose(abs_[1], [0.5, 0.5, 0.45, -0.3, -1.0], rtol=1e-6)
    for a, t, p in zip(acts, abs_, prop):  # executed at the same position: the demo's action
        np.testing.assert_allclose(to_env_action(t, p, "abs_pos"), a, atol=2e-6)
    # from another position the delta points at the setpoint, clipped to the action space
    np.testing.assert_allclose(to_env_action(abs_[0], [1.0, 2.0, 3.04, 0], "abs_pos")[:3],
                               [0.2, -0.4, 0.2], atol=2e-5)
    assert to_env_action(abs_[0], [0.0, 2.0, 3.0, 0], "abs_pos")[0] == 1.0
    # delta mode: unchanged (clipped), and the input is not modified
    np.testing.assert_array_equal(to_policy_actions(acts, None, "delta"), acts)
    np.testing.assert_allclose(to_env_action([1.5, -0.2], None, "delta"), [1.0, -0.2], rtol=1e-6)
    assert OSC_POS_SCALE == 0.05


def test_scale_is_the_robosuite_controllers():
    from vitas.envs.robosuite.control import OSC_POS_SCALE as ROBOSUITE_SCALE

    assert OSC_POS_SCALE == ROBOSUITE_SCALE


def test_abs_pos_tasks_are_the_single_arm_robosuite_tasks():
    """A new single-arm robosuite task must be added to ABS_POS_TASKS (after checking that its
    base axes are the world's and proprio[:3] is the eef position) or this test fails."""
    from vitas.envs.robosuite import TASKS
    from vitas.il.actions import ABS_POS_TASKS

    single_arm = {name for name, t in TASKS.items() if len(t.robots) == 1}
    assert set(ABS_POS_TASKS) == single_arm


def test_bad_modes_and_tasks():
    with pytest.raises(ValueError, match="action_mode='velocity' is invalid"):
        to_policy_actions(np.zeros((2, 3)), np.zeros((2, 3)), "velocity")
    with pytest.raises(ValueError, match="action_mode='velocity' is invalid"):
        to_env_action(np.zeros(3), np.zeros(3), "velocity")
    with pytest.raises(ValueError, match="same N"):
        to_policy_actions(np.zeros((2, 3)), np.zeros((3, 3)), "abs_pos")
    with pytest.raises(ValueError, match="single-arm robosuite tasks"):
        check_abs_pos_task("insertion-easy")
    check_abs_pos_task("stack")
    from vitas.il.policy import DiffusionPolicyConfig

    with pytest.raises(ValueError, match="action_mode"):
        DiffusionPolicyConfig(action_mode="velocity")


def test_dataset_turns_each_step_into_its_setpoint(tmp_path):
    write(tmp_path / "d.zarr", [5, 9])  # proprio = 100 i + step, action = (100 i + step) / 1000
    buf = open_demos(tmp_path / "d.zarr")
    delta = DemoSequenceDataset(buf, ("proprio",), horizon=4, n_obs_steps=2, n_action_steps=3)
    ds = DemoSequenceDataset(buf, ("proprio",), horizon=4, n_obs_steps=2, n_action_steps=3,
                             action_mode="abs_pos")
    steps = np.array([0, 0, 1, 2], np.float32)  # the first window: step 0 repeated at the front
    np.testing.assert_allclose(ds[0]["action"][:, 0].numpy(), steps + OSC_POS_SCALE * steps / 1000,
                               rtol=1e-6)
    np.testing.assert_allclose(delta[0]["action"][:, 0].numpy(), steps / 1000, rtol=1e-6)
    assert ds.normalizer_data()["action"].shape == (14, 3)
    # episode 1: its own positions (100 + step), not episode 0's
    first1 = int(np.flatnonzero(ds.index[:, 0] == 1)[0])
    assert ds[first1]["action"][0, 0].item() == pytest.approx(100 + OSC_POS_SCALE * 0.1, rel=1e-6)


def test_evaluation_converts_from_the_position_at_each_executed_step():
    """A stub env whose eef moves by what it is told; the policy predicts fixed setpoints: every
    executed delta must point from the current position (not the chunk's first) to the target."""
    from vitas.il.evaluate import rollout
    from vitas.il.policy import DiffusionPolicyConfig

    class Env:
        def __init__(self):
            self.pos, self.sent = np.zeros(3, np.float32), []

        def _obs(self):
            return {"proprio": np.concatenate([self.pos, [0.0]]).astype(np.float32)}

        def reset(self, seed=None):
            self.pos[:] = 0.0
            return self._obs(), {"is_success": False}

        def step(self, a):
            self.sent.append(np.array(a))
            self.pos += 0.5 * OSC_POS_SCALE * np.asarray(a[:3], np.float32)  # half the way
            return self._obs(), 0.0, False, False, {"is_success": False}

    class Policy:
        config = DiffusionPolicyConfig(method="cnn", n_action_steps=2, action_mode="abs_pos")
        obs_keys = ("proprio",)

        def predict_action(self, batch, generator=None, **kw):
            return torch.tensor([[[0.01, 0.0, 0.0, 1.0]] * 2])  # setpoint x = 1 cm

        def env_action(self, a, proprio):
            return to_env_action(a, proprio, self.config.action_mode)

    env = Env()
    out = rollout(env, Policy(), seed=0, max_steps=3)
    assert out["steps"] == 3
    xs = [a[0] for a in env.sent]  # 0.2, then 0.1 (from x = 0.5 cm), then 0.05 (from 0.75 cm)
    np.testing.assert_allclose(xs, [0.2, 0.1, 0.05], rtol=1e-4)
    assert all(a[3] == 1.0 for a in env.sent)


def test_an_abs_pos_policy_is_not_bundled(tmp_path):
    from vitas.il.policy import DiffusionPolicy, DiffusionPolicyConfig, PolicyShapes
    from vitas.policy import BundleError, save_diffusion_bundle

    shapes = PolicyShapes(action_dim=3, image_size=16, tactile=None, proprio_dim=4, cameras=())
    pol = DiffusionPolicy(DiffusionPolicyConfig(method="state", action_mode="abs_pos"), shapes)
    with pytest.raises(BundleError, match="cannot be bundled"):
        save_diffusion_bundle(pol, tmp_path / "b")
    assert not (tmp_path / "b").exists()


def test_the_setpoint_is_the_goal_robosuites_controller_was_given():
    """stack: after env.step(a) the OSC goal (base frame) is proprio[:3] + OSC_POS_SCALE a[:3]
    of the step before, in world coordinates; the base axes are the world's."""
    from vitas.envs import make

    env = make("stack", render_camera=False)
    try:
        obs, _ = env.reset(seed=3)
        e = env.unwrapped
        assert np.allclose(e.base_rotation(0), np.eye(3), atol=1e-6)
        a = np.zeros(env.action_space.shape, np.float32)
        a[:3] = [0.4, -0.2, 0.3]
        setpoint = to_policy_actions(a[None], obs["proprio"][None], "abs_pos")[0, :3]
        env.step(a)
        robot = e.rs.robots[0]
        sid = e.rs.sim.model.site_name2id(f"{robot.robot_model.naming_prefix}right_center")
        goal_world = np.asarray(robot.part_controllers["right"].goal_pos) + e._data.site_xpos[sid]
        np.testing.assert_allclose(goal_world, setpoint, atol=1e-5)
    finally:
        env.close()
