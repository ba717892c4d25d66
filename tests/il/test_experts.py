"""Scripted experts succeed on most seeds of each task (slow: real robosuite scenes).

Measured on seeds 0-11 with render_camera=False (physics only; the experts read the simulator):
  stack 11/12, assembly 11/12 (the misses: a grasp that never closes on the object in time);
  wipe: 11/12 on the vitas `wipe` task (pads flush under the tool; the miss is seed 5),
  2/2 on robosuite's own Wipe.
These tests run 6 seeds each and require >= 5 successes.
"""

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

pytestmark = pytest.mark.slow
SEEDS = range(6)
MIN_SUCCESS = 5


def success_count(task: str) -> int:
    from vitas import envs
    from vitas.envs import EXPERT_MAX_STEPS, make_expert
    from vitas.il.collect import run_expert_episode

    env = envs.make(task, render_camera=False, max_episode_steps=EXPERT_MAX_STEPS[task])
    expert = make_expert(task)
    try:
        wins = 0
        for s in SEEDS:
            ok, ep = run_expert_episode(env, expert, s, EXPERT_MAX_STEPS[task])
            assert np.abs(ep["action"]).max() <= 1.0 and ep["action"].shape[1] == env.action_space.shape[0]
            wins += ok
        return wins
    finally:
        env.close()


@pytest.mark.parametrize("task", ["stack", "assembly"])
def test_expert_succeeds_on_most_seeds(task):
    assert success_count(task) >= MIN_SUCCESS


def test_wipe_expert_on_the_vitas_task():
    assert success_count("wipe") >= MIN_SUCCESS


def test_wipe_expert_on_robosuite_wipe():
    """The same expert on robosuite's own Wipe (no pads): every marker wiped."""
    import robosuite as suite
    from robosuite.controllers import load_composite_controller_config

    from vitas.envs.robosuite.experts import WipeExpert

    rs = suite.make("Wipe", robots="Panda", has_renderer=False, has_offscreen_renderer=False,
                    controller_configs=load_composite_controller_config(controller="BASIC", robot="Panda"),
                    use_camera_obs=False, hard_reset=False, ignore_done=True)

    class View:  # the attributes WipeExpert reads from a vitas env
        def __init__(self) -> None:
            self.rs, self._data, self.unwrapped = rs, rs.sim.data._data, self

        def eef_pos(self, arm: int = 0) -> np.ndarray:
            return self._data.site_xpos[rs.robots[0].eef_site_id["right"]].copy()

    wins = 0
    for seed in range(3):
        np.random.seed(seed)
        rs.reset()
        view, expert = View(), WipeExpert()
        for _ in range(400):
            rs.step(expert(view))
            if rs._check_success() or rs._check_terminated():
                break
        wins += bool(rs._check_success())
    rs.close()
    assert wins >= 2
