"""Scripted experts of the robosuite imitation-learning tasks, written from the simulator state.

Each expert is a small state machine over ``env.unwrapped.sim_state()`` (world frame, metres)
that outputs robosuite OSC_POSE delta actions in [-1, 1] (see ``vitas.envs.robosuite``:
[dx, dy, dz, dax, day, daz, gripper], 1.0 = 5 cm / 0.5 rad per 20 Hz step, gripper +1 closes).

  stack     (Stack)              align yaw with cube A, descend, grasp, lift, carry above cube B,
                                 lower until A rests on B, open, retreat upward.
  wipe      (Wipe)               press the wiping tool on the table and sweep it to the nearest
                                 marker not wiped yet, until every marker is wiped.
  assembly  (NutAssemblySquare)  align the fingers across the nut's handle, grasp, lift above the
                                 peg's top, turn the nut so its square hole matches the peg
                                 (the smallest turn mod 90 deg), centre it over the peg, lower, open.

Each task declares its expert in the task table (``vitas.envs.robosuite.tasks``: ``expert``,
``expert_max_steps``), which registers it with the task; ``vitas.envs.make_expert(task)`` returns
a fresh expert through the task registry; call ``expert.reset()`` after ``env.reset`` and
``expert(env)`` each step. Experts read only the simulator (positions, orientations, contacts),
never the observation the policy gets.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def _unwrap(env: Any) -> Any:
    return env.unwrapped


def _yaw_of_quat(q_xyzw: np.ndarray) -> float:
    """Rotation about world z of an (x, y, z, w) quaternion (the objects here only turn about z)."""
    x, y, z, w = q_xyzw
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _wrap(angle: float, period: float) -> float:
    """``angle`` wrapped to [-period/2, period/2)."""
    return (angle + period / 2) % period - period / 2


def gripper_yaw(env: Any) -> float:
    """World yaw of the fingers' closing axis (the grip site's x axis), in rad."""
    e = _unwrap(env)
    sid = e.rs.robots[0].eef_site_id["right"]
    xaxis = e._data.site_xmat[sid].reshape(3, 3)[:, 0]
    return math.atan2(xaxis[1], xaxis[0])


def _move(target: np.ndarray, eef: np.ndarray, gain: float = 10.0, limit: float = 1.0) -> np.ndarray:
    """OSC delta translation toward ``target``: ~half the remaining distance per step close by."""
    return np.clip(gain * (np.asarray(target) - eef), -limit, limit)


def _turn(dyaw: float, gain: float = 3.0) -> float:
    """OSC delta rotation about world z (positive = counter-clockwise seen from above)."""
    return float(np.clip(gain * dyaw, -1.0, 1.0))


class _Expert:
    """Base: ``reset()`` clears the phase; ``__call__(env) -> action float32 [A]``."""

    def __init__(self) -> None:
        self.phase = "start"
        self.t_phase = 0

    def reset(self) -> None:
        self.phase, self.t_phase = "start", 0

    def _go(self, phase: str) -> None:
        if phase != self.phase:
            self.phase, self.t_phase = phase, 0

    def __call__(self, env: Any) -> np.ndarray:
        a = self.act(env)
        self.t_phase += 1
        return np.asarray(a, dtype=np.float32)

    def act(self, env: Any) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class StackExpert(_Expert):
    """Pick cube A (red, 2 cm half-size) and place it on cube B (green, 2.5 cm half-size)."""

    def act(self, env: Any) -> np.ndarray:
        e = _unwrap(env)
        s = e.sim_state()
        eef = s["eef_pos"][0]
        a_pos, b_pos = s["objects"]["cubeA"]["pos"], s["objects"]["cubeB"]["pos"]
        a_yaw = _yaw_of_quat(s["objects"]["cubeA"]["quat"])
        # fingers across two faces of A: any multiple of 90 deg from A's yaw
        dyaw = _wrap(a_yaw - gripper_yaw(env), math.pi / 2)
        act = np.zeros(7)
        grasped = e.is_grasping("cubeA")
        p = self.phase
        if p == "start":
            self._go("approach")
            p = self.phase
        if p == "approach":  # above A, yaw aligned, open
            act[:3] = _move(a_pos + [0, 0, 0.08], eef)
            act[5] = _turn(dyaw)
            act[6] = -1
            if np.linalg.norm(a_pos[:2] - eef[:2]) < 0.01 and abs(dyaw) < 0.08:
                self._go("descend")
        elif p == "descend":
            act[:3] = _move(a_pos + [0, 0, -0.005], eef)
            act[5] = _turn(dyaw)
            act[6] = -1
            if eef[2] < a_pos[2] + 0.008 or self.t_phase > 40:
                self._go("close")
        elif p == "close":
            act[:3] = _move(a_pos, eef)
            act[6] = 1
            if self.t_phase >= 6:
                self._go("lift" if grasped else "approach")
        elif p == "lift":  # up to clear B, then carry
            act[:3] = _move([eef[0], eef[1], b_pos[2] + 0.12], eef)
            act[6] = 1
            if not grasped:
                self._go("approach")
            elif eef[2] > b_pos[2] + 0.09:
                self._go("carry")
        elif p == "carry":  # keep A's centre above B's centre
            off = a_pos - eef  # the cube hangs in the fingers: steer the cube, not the fingers
            tgt = np.array([b_pos[0], b_pos[1], b_pos[2] + 0.12]) - [off[0], off[1], 0]
            act[:3] = _move(tgt, eef)
            act[6] = 1
            if not grasped:
                self._go("approach")
            elif np.linalg.norm(a_pos[:2] - b_pos[:2]) < 0.006:
                self._go("lower")
        elif p == "lower":  # A's bottom onto B's top (A centre at B centre + 0.025 + 0.02)
            off = a_pos - eef
            # aim 1 cm below resting, so the descent is still ~6 mm a step at the release
            # threshold (aiming at rest itself slows to ~2 mm a step there, and a policy that
            # imitates it hovers just above the threshold without releasing)
            tgt = np.array([b_pos[0], b_pos[1], b_pos[2] + 0.035]) - off
            act[:3] = _move(tgt, eef, gain=8.0, limit=0.4)
            act[6] = 1
            if a_pos[2] < b_pos[2] + 0.05 or self.t_phase > 40:
                self._go("release")
        elif p == "release":
            act[6] = -1
            if self.t_phase >= 5:
                self._go("retreat")
        else:  # retreat: straight up, open
            act[:3] = _move([eef[0], eef[1], b_pos[2] + 0.15], eef)
            act[6] = -1
        return act


class WipeExpert(_Expert):
    """Sweep the pressed-down wiping tool to the nearest marker not yet wiped."""

    press = 0.06  # aim the grip site this far below the marker (keeps the tool on the table)

    def act(self, env: Any) -> np.ndarray:
        e = _unwrap(env)
        rs = e.rs
        eef = e.eef_pos(0)
        left = [m for m in rs.model.mujoco_arena.markers if m not in rs.wiped_markers]
        act = np.zeros(6)
        if not left:
            return act
        pos = np.stack([e._data.xpos[rs.sim.model.body_name2id(m.root_body)] for m in left])
        d = np.linalg.norm(pos[:, :2] - eef[:2], axis=1)
        tgt = pos[int(np.argmin(d))].copy()
        tgt[2] -= self.press
        if self.phase == "start":  # come down at the first marker before sweeping
            self._go("down")
        if self.phase == "down":
            above = tgt + [0, 0, 0.05 + self.press]
            act[:3] = _move(above if np.linalg.norm(tgt[:2] - eef[:2]) > 0.02 else tgt, eef, limit=0.6)
            if abs(eef[2] - tgt[2]) < 0.03 and np.linalg.norm(tgt[:2] - eef[:2]) < 0.02:
                self._go("sweep")
        else:
            act[:3] = _move(tgt, eef, gain=8.0, limit=0.4)
        return act


class AssemblyExpert(_Expert):
    """Put the square nut on the square peg."""

    def __init__(self) -> None:
        super().__init__()
        self.z_hist: list[float] = []

    def reset(self) -> None:
        super().reset()
        self.z_hist = []

    def act(self, env: Any) -> np.ndarray:
        e = _unwrap(env)
        s = e.sim_state()
        eef = s["eef_pos"][0]
        nut = s["objects"]["nut"]["pos"]
        handle = s["objects"]["nut_handle"]["pos"]
        peg = s["objects"]["peg"]["pos"]
        nut_yaw = _yaw_of_quat(s["objects"]["nut"]["quat"])
        table = s["table_height"]
        grasped = e.is_grasping("nut")
        act = np.zeros(7)
        # fingers close across the handle (the handle runs along the nut's local x axis)
        grip_dyaw = _wrap(nut_yaw + math.pi / 2 - gripper_yaw(env), math.pi)
        # the square hole matches the peg (axis-aligned) when nut yaw = 0 mod 90 deg
        nut_dyaw = _wrap(-nut_yaw, math.pi / 2)
        hover = table + 0.20  # nut bottom well above the peg's top
        p = self.phase
        if p == "start":
            self._go("approach")
            p = self.phase
        if p == "approach":
            act[:3] = _move(handle + [0, 0, 0.08], eef)
            act[5] = _turn(grip_dyaw)
            act[6] = -1
            if np.linalg.norm(handle[:2] - eef[:2]) < 0.008 and abs(grip_dyaw) < 0.06:
                self._go("descend")
        elif p == "descend":
            act[:3] = _move(handle + [0, 0, -0.004], eef)
            act[5] = _turn(grip_dyaw)
            act[6] = -1
            if eef[2] < handle[2] + 0.006 or self.t_phase > 40:
                self._go("close")
        elif p == "close":
            act[:3] = _move(handle, eef)
            act[6] = 1
            if self.t_phase >= 6:
                self._go("lift" if grasped else "approach")
        elif p == "lift":
            act[:3] = _move([eef[0], eef[1], hover], eef)
            act[6] = 1
            if not grasped:
                self._go("approach")
            elif eef[2] > hover - 0.04:
                self._go("turn")
        elif p == "turn":  # turn the nut in the air, then centre it over the peg
            off = nut - eef
            act[:3] = _move(np.array([peg[0], peg[1], hover]) - [off[0], off[1], 0], eef, limit=0.8)
            act[5] = _turn(nut_dyaw)
            act[6] = 1
            if not grasped:
                self._go("approach")
            elif abs(nut_dyaw) < 0.02 and np.linalg.norm(nut[:2] - peg[:2]) < 0.003 and self.t_phase > 5:
                self.z_hist = []
                self._go("lower")
        elif p == "lower":
            off = nut - eef
            tgt = np.array([peg[0], peg[1], table + 0.02]) - off
            act[:3] = _move(tgt, eef, gain=8.0, limit=0.3)
            act[5] = _turn(nut_dyaw)
            act[6] = 1
            self.z_hist.append(float(nut[2]))
            stuck = len(self.z_hist) > 8 and self.z_hist[-9] - self.z_hist[-1] < 0.002
            if nut[2] < table + 0.045 or stuck:  # stuck = caught on the peg's top: let go, the
                self._go("release")  # nut levels out and slides down when it is centred
        elif p == "release":
            act[6] = -1
            if self.t_phase >= 8:
                self._go("retreat")
        else:
            act[:3] = _move([eef[0], eef[1], table + 0.2], eef, limit=0.3)
            act[6] = -1
        return act
