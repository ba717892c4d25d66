"""What a Diffusion Policy predicts: the environment's delta actions, or position setpoints.

``action_mode="delta"`` (the default): the policy predicts the environment's own actions, for
the robosuite tasks OSC_POSE deltas (``vitas.envs.robosuite``: translation 1.0 = 5 cm per control
step, in the robot base's frame).

``action_mode="abs_pos"``: the translation part is the **position setpoint** the controller was
given, in world coordinates: ``target_t = eef_t + OSC_POS_SCALE * a_t[:3]`` for the demonstrated
delta ``a_t`` and the end-effector position ``eef_t = proprio_t[:3]`` of the same step (robosuite's
OSC sets its goal to the current position plus the scaled delta, so the setpoint is exactly what
the demonstration commanded). The rest of the action (rotation deltas, gripper) is unchanged.
Executing, every step turns the predicted setpoint back into the delta the environment takes,
``a[:3] = (target - eef_now) / OSC_POS_SCALE``, from the position *at that step*, so an action
chunk is tracked in closed loop instead of replayed as open-loop velocities. This is Diffusion
Policy's position control (Chi et al., RSS 2023, Sec. V-C: position control works better than
velocity control for Diffusion Policy).

Supported where the translation is the action's first three values in a frame aligned with the
world and proprio starts with the end-effector's world position: the single-arm robosuite tasks
(``ABS_POS_TASKS``).
"""

from __future__ import annotations

import numpy as np

ACTION_MODES = ("delta", "abs_pos")
# m of end-effector translation per control step at action 1.0: robosuite's BASIC OSC_POSE
# config (its output_max), the same constant as vitas.envs.robosuite.control.OSC_POS_SCALE
OSC_POS_SCALE = 0.05
# single-arm robosuite tasks (Panda base axes = world axes; proprio[:3] = eef world position)
ABS_POS_TASKS = ("lift", "lift-cap", "lift-can", "stack", "assembly", "door", "wipe")


def check_abs_pos_task(task: str) -> None:
    """ValueError unless ``action_mode="abs_pos"`` is defined for ``task``."""
    if task not in ABS_POS_TASKS:
        raise ValueError(
            f"action_mode='abs_pos' is defined for the single-arm robosuite tasks {ABS_POS_TASKS} "
            f"(translation = the action's first 3 values, proprio[:3] = eef position); got "
            f"task {task!r}. Use action_mode='delta'."
        )


def to_policy_actions(actions: np.ndarray, proprio: np.ndarray, mode: str) -> np.ndarray:
    """Demonstrated env actions [N, A] and the same steps' proprio [N, D] -> what the policy
    learns to predict [N, A] (float32): unchanged for "delta", setpoints for "abs_pos"."""
    if mode not in ACTION_MODES:
        raise ValueError(f"action_mode={mode!r} is invalid; allowed: {ACTION_MODES}")
    out = np.array(actions, dtype=np.float32, copy=True)
    if mode == "delta":
        return out
    p = np.asarray(proprio, dtype=np.float32)
    if out.ndim != 2 or out.shape[1] < 3 or p.ndim != 2 or p.shape[0] != out.shape[0] or p.shape[1] < 3:
        raise ValueError(f"abs_pos needs actions [N, A>=3] and proprio [N, D>=3] of the same N, got "
                         f"{out.shape} and {p.shape}")
    out[:, :3] = p[:, :3] + OSC_POS_SCALE * out[:, :3]
    return out


def to_env_action(action: np.ndarray, proprio: np.ndarray, mode: str) -> np.ndarray:
    """One predicted action [A] and the current step's proprio [D] -> the env action [A] in
    [-1, 1] (float32): the inverse of ``to_policy_actions`` at the current position."""
    a = np.array(action, dtype=np.float32, copy=True).reshape(-1)
    if mode == "abs_pos":
        p = np.asarray(proprio, dtype=np.float32).reshape(-1)
        a[:3] = (a[:3] - p[:3]) / OSC_POS_SCALE
    elif mode != "delta":
        raise ValueError(f"action_mode={mode!r} is invalid; allowed: {ACTION_MODES}")
    return np.clip(a, -1.0, 1.0)
